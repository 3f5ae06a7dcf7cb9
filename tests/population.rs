//! The population command end to end, through the real binary and the real assets.

use std::path::{Path, PathBuf};
use std::process::Command;

use facesynth::mesh::Mesh;
use facesynth::population::landmarks::FEATURE_POINTS;

fn facesynth() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_facesynth"));
    cmd.current_dir(env!("CARGO_MANIFEST_DIR"));
    cmd
}

fn build(out: &Path, count: usize, seed: u64) -> std::process::Output {
    facesynth()
        .args(["population", "--count", &count.to_string(), "--seed", &seed.to_string(), "--out"])
        .arg(out)
        .output()
        .expect("run facesynth")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_small_population_is_complete_deterministic_and_seed_dependent() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, c) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("c"));
    for (dir, seed) in [(&a, 7), (&b, 7), (&c, 8)] {
        let out = build(dir, 3, seed);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let listing = files(&a);
    for id in ["S001", "S002", "S003"] {
        for f in [
            "scan.ply",
            "texture.png",
            "landmarks.json",
            "attributes.json",
            "subject.json",
            "truth/surface.ply",
            "truth/landmarks.json",
        ] {
            assert!(listing.contains(&Path::new(id).join(f)), "{id}/{f} missing");
        }
    }
    assert!(listing.contains(&PathBuf::from("population.json")));
    assert_eq!(listing, files(&b));
    for f in &listing {
        assert!(
            std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap(),
            "{} differs between two runs with one seed",
            f.display()
        );
    }
    let scan_a = std::fs::read(a.join("S001/scan.ply")).unwrap();
    let scan_c = std::fs::read(c.join("S001/scan.ply")).unwrap();
    assert_ne!(scan_a, scan_c, "another seed must give other subjects");

    // The scan: a PLY with texture coordinates, of the size of a Cyberware head scan.
    let scan = Mesh::read_ply(&a.join("S001/scan.ply")).unwrap();
    assert!((60_000..130_000).contains(&scan.vertex_count()), "{} points", scan.vertex_count());
    assert!(scan.triangle_count() > scan.vertex_count());
    assert!(scan.uvs.as_ref().unwrap().iter().all(|uv| (0.0..=1.0).contains(&uv[0]) && (0.0..=1.0).contains(&uv[1])));
    let texture = image::open(a.join("S001/texture.png")).unwrap();
    assert_eq!((texture.width(), texture.height()), (360, 524));

    // 86 landmarks with every appendix A name, lying on (near) the true surface.
    let truth = Mesh::read_ply(&a.join("S001/truth/surface.ply")).unwrap();
    let lm: serde_json::Value = serde_json::from_slice(&std::fs::read(a.join("S001/landmarks.json")).unwrap()).unwrap();
    let names: Vec<&str> = lm["landmarks"].as_array().unwrap().iter().map(|l| l["name"].as_str().unwrap()).collect();
    assert_eq!(names.len(), 86);
    for def in FEATURE_POINTS.iter().filter(|d| d.appendix_a) {
        assert!(names.contains(&def.name), "{} missing", def.name);
    }
    for l in lm["landmarks"].as_array().unwrap() {
        let p: [f64; 3] = serde_json::from_value(l["position"].clone()).unwrap();
        let nearest = truth
            .positions
            .iter()
            .map(|q| ((q.x - p[0]).powi(2) + (q.y - p[1]).powi(2) + (q.z - p[2]).powi(2)).sqrt())
            .fold(f64::MAX, f64::min);
        assert!(nearest < 3.0, "{} is {nearest:.2} mm from the surface", l["name"]);
    }
}

#[test]
fn bad_requests_are_refused_with_a_clear_message_and_leave_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let zero = build(&tmp.path().join("zero"), 0, 1);
    assert!(!zero.status.success());
    assert!(String::from_utf8_lossy(&zero.stderr).contains("--count"));
    assert!(!tmp.path().join("zero").exists());

    let full = tmp.path().join("full");
    std::fs::create_dir(&full).unwrap();
    std::fs::write(full.join("keep.txt"), "precious").unwrap();
    let refused = build(&full, 1, 1);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--force"));
    assert_eq!(std::fs::read_to_string(full.join("keep.txt")).unwrap(), "precious");

    let corrupt = tmp.path().join("corrupt.whl");
    std::fs::write(&corrupt, b"PK\x03\x04 definitely not the wheel").unwrap();
    let out = facesynth()
        .env("FACESYNTH_ASSETS", &corrupt)
        .args(["population", "--count", "1", "--out"])
        .arg(tmp.path().join("pop"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("SHA-256") && err.lines().count() == 1, "{err}");
    assert!(!tmp.path().join("pop").exists());
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn raising_the_mustache_darkens_the_mouth_region_and_nothing_else() {
    use facesynth::population::{sampling, Generator};
    let mut assets = facesynth::assets::Assets::open_default().unwrap();
    let generator = Generator::new(&mut assets).unwrap();
    let spec = sampling::sample_population(3, 11, generator.axes())
        .into_iter()
        .find(|s| s.sex == sampling::Sex::Male)
        .unwrap();
    let base = generator.subject(&spec, None).unwrap();
    let mut low = base.attributes.clone();
    let mut high = base.attributes.clone();
    assert!(low.set("mouth_mustache_upper", 0.2) && high.set("mouth_mustache_upper", 0.9));
    let a = generator.subject(&spec, Some(low)).unwrap();
    let b = generator.subject(&spec, Some(high)).unwrap();
    assert_eq!(a.scan.mesh, b.scan.mesh, "texture attributes must not change the geometry");

    // The mouth area in the range image: around the mouth corners, from the nose base to
    // the labiomental sulcus, with a 10 mm margin.
    let grid = &generator.scanner.grid;
    let cell = |name: &str| {
        let p = b.truth_landmarks.iter().find(|(n, _)| n == name).unwrap().1;
        let [u, v] = grid.uv(&p);
        (u * grid.columns as f64, v * grid.rows as f64)
    };
    let corners = ["ch_l", "ch_r", "sn", "sl", "al_l", "al_r"].map(cell);
    let margin_cols = 10.0 / (2.0 * std::f64::consts::PI * 90.0 / grid.columns as f64);
    let margin_rows = 10.0 / grid.row_pitch;
    let (c0, c1) = (
        corners.iter().map(|c| c.0).fold(f64::MAX, f64::min) - margin_cols,
        corners.iter().map(|c| c.0).fold(f64::MIN, f64::max) + margin_cols,
    );
    let (r0, r1) = (
        corners.iter().map(|c| c.1).fold(f64::MAX, f64::min) - margin_rows,
        corners.iter().map(|c| c.1).fold(f64::MIN, f64::max) + margin_rows,
    );
    let luma = |p: &image::Rgb<u8>| 0.3 * p[0] as f64 + 0.59 * p[1] as f64 + 0.11 * p[2] as f64;
    let mut changed = 0;
    let mut darker = 0.0;
    for (x, y, pa) in a.scan.texture.enumerate_pixels() {
        let pb = b.scan.texture.get_pixel(x, y);
        if pa != pb {
            changed += 1;
            darker += luma(pa) - luma(pb);
            let (col, row) = (x as f64 + 0.5, y as f64 + 0.5);
            assert!(
                (c0..=c1).contains(&col) && (r0..=r1).contains(&row),
                "pixel ({x}, {y}) outside the mouth area changed"
            );
        }
    }
    assert!(changed > 50, "only {changed} pixels changed");
    assert!(
        darker / changed as f64 > 5.0,
        "the mustache did not darken its region (mean {:.1})",
        darker / changed as f64
    );
}

#[test]
fn an_ablation_holds_exactly_the_named_axes_at_their_mean_and_keeps_every_other_draw() {
    use facesynth::population::{sampling, Generator};
    let mut assets = facesynth::assets::Assets::open_default().unwrap();
    let patterns = vec!["forehead-nubian".to_string(), "ear-trans".to_string()];
    let full = Generator::new(&mut assets).unwrap();
    let ablated = Generator::holding_at_mean(&mut assets, &patterns).unwrap();
    let held: Vec<&sampling::Axis> = ablated.axes().iter().filter(|a| a.held_at_mean).collect();
    assert_eq!(held.len(), 3, "forehead-nubian and the ears' two translations");
    assert!(held.iter().all(|a| patterns.iter().any(|p| a.matches(p))));
    assert!(ablated.axes().iter().filter(|a| !a.held_at_mean).all(|a| !patterns.iter().any(|p| a.matches(p))));

    let named = |target: &str| patterns.iter().any(|p| target.contains(p.as_str()));
    let before = sampling::sample_population(40, 5, full.axes());
    let after = sampling::sample_population(40, 5, ablated.axes());
    let mut varied = 0;
    for (b, a) in before.iter().zip(&after) {
        // Paired: everything but the held axes is the same, subject by subject.
        let keep = |s: &sampling::SubjectSpec| -> Vec<(String, f64)> {
            s.local_targets.iter().filter(|(n, _)| !named(n)).map(|(n, w)| (n.clone(), *w)).collect()
        };
        assert_eq!(keep(b), keep(a), "{}", b.id);
        assert_eq!((b.pose, b.seed, b.age), (a.pose, a.seed, a.age), "{}", b.id);
        // The held axes sit at their mean, which is 0 for these: no weight at all.
        assert!(a.local_targets.keys().all(|n| !named(n)), "{}: {:?}", a.id, a.local_targets);
        varied += b.local_targets.keys().filter(|n| named(n)).count();
    }
    assert!(varied > 40, "the full population varies the named axes ({varied} weights)");

    for bad in ["nose-no-such-target", "", " "] {
        let err = Generator::holding_at_mean(&mut assets, &[bad.to_string()]).err().unwrap().to_string();
        let named =
            if bad.trim().is_empty() { err.contains("empty pattern") } else { err.contains(&format!("'{bad}'")) };
        assert!(named, "{bad:?}: {err}");
    }
}
