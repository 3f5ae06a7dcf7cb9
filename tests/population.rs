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
