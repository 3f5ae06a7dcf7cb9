//! Fitting real simulated scans with the committed generic model.

use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use facesynth::anthropometry;
use facesynth::fit::generic::{GenericModel, TruthMap};
use facesynth::fit::{report, Fit, FitParams, Fitter, ScanInput, LEVELS};
use facesynth::mesh::Mesh;
use nalgebra::{Isometry3, Point3, Vector3};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Cargo's per-target scratch folder for this file's shared fixtures, replaced on every
/// run (`--force`): a `tempfile` folder held in a static is never dropped, so each run
/// would leave one in /tmp.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fit-tests");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A two-subject population, built once for all tests of this file.
fn population() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("pop");
        let out = Command::new(env!("CARGO_BIN_EXE_facesynth"))
            .current_dir(root())
            .args(["population", "--count", "2", "--seed", "3", "--force", "--out"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        dir
    })
}

fn fitter() -> &'static Fitter {
    static FITTER: OnceLock<Fitter> = OnceLock::new();
    FITTER.get_or_init(|| {
        Fitter::new(GenericModel::load(&root().join("models/generic")).unwrap(), FitParams::default()).unwrap()
    })
}

fn scan(id: &str) -> ScanInput {
    ScanInput::load(&population().join(id), id, &fitter().generic.feature_names()).unwrap()
}

#[test]
fn a_real_subject_fits_within_the_targets() {
    let fitter = fitter();
    let scan = scan("S001");
    let fit = fitter.fit(&scan).unwrap();
    assert_eq!(fit.fine.len(), fitter.hierarchy.vertex_counts[LEVELS]);
    let truth_map = TruthMap::load(&root().join("models/generic")).unwrap();
    let r = report::evaluate(fitter, &fit, &scan, &population().join("S001"), Some(&truth_map)).unwrap();
    assert!(r.fit.surface_mm.mean <= 0.3, "surface mean {}", r.fit.surface_mm.mean);
    assert!(r.fit.surface_mm.p95 <= 1.0, "surface p95 {}", r.fit.surface_mm.p95);
    assert!(r.feature_points_mm.mean <= 1.5, "feature points {}", r.feature_points_mm.mean);
    let c = r.fit.correspondence_mm.unwrap();
    assert!(c.features.mean <= 1.5, "correspondence in the feature regions {}", c.features.mean);
    let texture = &fit.texture;
    assert_eq!((texture.width(), texture.height()), (800, 505));
}

fn moved(scan: &ScanInput, motion: &Isometry3<f64>, scale: f64) -> ScanInput {
    let f = |p: &Point3<f64>| motion * Point3::from(p.coords * scale);
    let mut mesh = scan.mesh.clone();
    mesh.positions.iter_mut().for_each(|p| *p = f(p));
    ScanInput {
        id: scan.id.clone(),
        mesh,
        texture: scan.texture.clone(),
        landmarks: scan.landmarks.iter().map(f).collect(),
    }
}

#[test]
fn a_rigidly_moved_scan_fits_to_the_same_result_and_a_scaled_one_to_the_scaled_result() {
    let fitter = fitter();
    let original = scan("S002");
    let reference = fitter.fit(&original).unwrap();
    let motion = Isometry3::new(Vector3::new(40.0, -25.0, 12.0), Vector3::new(0.2, -0.35, 0.1));
    let rigid = fitter.fit(&moved(&original, &motion, 1.0)).unwrap();
    let worst = reference.fine.iter().zip(&rigid.fine).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "a rigid motion changed the fit by {worst} mm");

    // Scaled by s: the pose normalization is rigid, so the result is the reference
    // scaled by s about the centroid of the feature points.
    let s = 1.05;
    let scaled = fitter.fit(&moved(&original, &motion, s)).unwrap();
    let points = fitter.generic_points();
    let c = Point3::from(points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64);
    let diffs: Vec<f64> = reference.base.iter().zip(&scaled.base).map(|(a, b)| (c + (a - c) * s - b).norm()).collect();
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    assert!(mean < 0.05, "scaled fit differs by {mean} mm on average");
}

/// Writes `mesh` as OBJ with its texture atlas cut in two down the middle of the face:
/// the texture coordinates are written twice, as two charts, and the triangles right of
/// x = 0 take theirs from the second chart. With `two_copies` the image is taken to be
/// two copies of the scan's, one above the other (`stacked`), the first chart addressing
/// the upper copy and the second the lower one (stacked, not side by side: a cylindrical
/// scan's triangles across its back wrap round in u); without, both charts have the same
/// values. Either way the surface and its colours are the scan's; only the file has a
/// seam.
fn write_obj_with_seam(mesh: &Mesh, path: &Path, two_copies: bool) {
    use std::fmt::Write;
    let uvs = mesh.uvs.as_ref().unwrap();
    let n = mesh.positions.len();
    let mut text = String::from("# a scan whose texture atlas has a seam down the face\n");
    for p in &mesh.positions {
        writeln!(text, "v {} {} {}", p.x as f32, p.y as f32, p.z as f32).unwrap();
    }
    for chart in 0..2 {
        for [s, t] in uvs {
            let t = if two_copies { (t + chart as f32) / 2.0 } else { *t };
            // OBJ's v runs up the image.
            writeln!(text, "vt {s} {}", 1.0 - t).unwrap();
        }
    }
    for t in &mesh.triangles {
        let chart = if t.iter().all(|&i| mesh.positions[i as usize].x > 0.0) { n } else { 0 };
        let corners: Vec<String> = t.iter().map(|&i| format!("{}/{}", i + 1, i as usize + 1 + chart)).collect();
        writeln!(text, "f {}", corners.join(" ")).unwrap();
    }
    std::fs::write(path, text).unwrap();
}

/// A scan as photogrammetry exports it, an OBJ with a JPEG, fits as the same scan does
/// from PLY and PNG. The OBJ's atlas has a seam down the face (`write_obj_with_seam`), so
/// reading it makes two copies of every vertex on the seam, one per chart; the fit must
/// join them again, or the seam would be a hole's rim down the nose and the lips, which
/// the fit refuses to attach to.
/// Two copies of an image, one above the other.
fn stacked(image: &image::RgbImage) -> image::RgbImage {
    let h = image.height();
    image::RgbImage::from_fn(image.width(), 2 * h, |x, y| *image.get_pixel(x, y % h))
}

/// S001's scan as an OBJ with a seam (`write_obj_with_seam`) in a folder of its own,
/// with its feature points and its colour image saved as `texture` (two copies stacked
/// with `two_copies`), loaded; beside it the fit of the PLY scan and the PLY mesh.
fn seamed_s001(two_copies: bool, texture: &str) -> (tempfile::TempDir, ScanInput, Fit, Mesh) {
    let id = "S001";
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let source = population().join(id);
    std::fs::copy(source.join("landmarks.json"), dir.join("landmarks.json")).unwrap();
    let image = image::open(source.join("texture.png")).unwrap().to_rgb8();
    if two_copies { stacked(&image) } else { image }.save(dir.join(texture)).unwrap();
    let ply = Mesh::read_ply(&source.join("scan.ply")).unwrap();
    write_obj_with_seam(&ply, &dir.join("scan.obj"), two_copies);
    let obj = ScanInput::load(dir, id, &fitter().generic.feature_names()).unwrap();
    (tmp, obj, fitter().fit(&scan(id)).unwrap(), ply)
}

#[test]
fn an_obj_scan_with_a_texture_seam_and_a_jpeg_fits_as_its_ply_does() {
    let (tmp, obj, reference, ply) = seamed_s001(false, "texture.jpg");
    let (dir, id, source) = (tmp.path(), "S001", population().join("S001"));
    let copies = obj.mesh.positions.len() - ply.positions.len();
    assert!(copies > 100, "the seam made {copies} copies");
    let fit = fitter().fit(&obj).unwrap();
    let worst = reference.fine.iter().zip(&fit.fine).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "the OBJ scan fitted up to {worst} mm from the PLY one");
    assert_eq!((fit.attached_base, fit.attached_fine), (reference.attached_base, reference.attached_fine));
    let uv_gap = reference
        .scan_uvs
        .iter()
        .zip(&fit.scan_uvs)
        .map(|(a, b)| match (a, b) {
            (Some(a), Some(b)) => (a[0] - b[0]).abs().max((a[1] - b[1]).abs()),
            (None, None) => 0.0,
            _ => f64::INFINITY,
        })
        .fold(0.0, f64::max);
    assert!(uv_gap < 1e-5, "texture coordinates differ by up to {uv_gap}");
    // JPEG is lossy: the resampled texture is close to the PNG's, not equal.
    let (a, b) = (reference.texture.as_raw(), fit.texture.as_raw());
    let mean = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len() as f64;
    eprintln!("{copies} seam copies; fit within {worst:.1e} mm; texture mean difference {mean:.2} levels");
    assert!(mean < 4.0, "the texture from the JPEG differs by {mean:.2} levels on average");

    // Two scans in one folder: which to fit is not for the fitter to guess.
    std::fs::copy(source.join("scan.ply"), dir.join("scan.ply")).unwrap();
    let e = format!("{:#}", ScanInput::load(dir, id, &fitter().generic.feature_names()).err().expect("two scans"));
    assert!(e.contains(id) && e.contains("scan.ply and scan.obj"), "{e}");
}

/// A scan wound inside out (clockwise triangles, as some exporters write them) fits as
/// the scan does: the fit turns it round rather than trusting almost none of its closest
/// points, whose normals would all disagree with the vertices'.
#[test]
fn an_inside_out_scan_fits_as_the_scan_does() {
    let original = scan("S002");
    let reference = fitter().fit(&original).unwrap();
    let mut inside_out = moved(&original, &Isometry3::identity(), 1.0);
    inside_out.mesh.triangles.iter_mut().for_each(|t| t.swap(0, 2));
    let fit = fitter().fit(&inside_out).unwrap();
    assert_eq!((fit.attached_base, fit.attached_fine), (reference.attached_base, reference.attached_fine));
    let worst = reference.fine.iter().zip(&fit.fine).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "the inside-out scan fitted up to {worst} mm from the scan");
}

/// An atlas whose two charts address different parts of the image: the generic's
/// triangles that straddle the seam must not blend the charts' coordinates (the blend
/// points between them, at an unrelated part of the image) but look up their own points
/// on the scan. The image holds the scan's colours twice, so the texture is the
/// cylindrical scan's.
#[test]
fn an_atlas_seam_does_not_mix_the_charts_colours() {
    let (_tmp, atlas, reference, _) = seamed_s001(true, "texture.png");
    let fit = fitter().fit(&atlas).unwrap();
    let off = reference
        .texture
        .pixels()
        .zip(fit.texture.pixels())
        .filter(|(a, b)| a.0.iter().zip(b.0).any(|(x, y)| x.abs_diff(y) > 40))
        .count();
    eprintln!("{off} pixels more than 40 levels off the cylindrical scan's texture");
    assert!(off < 20, "{off} pixels took their colour from the wrong chart");
}

/// `scan` with only the triangles `keep` accepts (every corner's position), and no
/// vertex left unused.
fn cut(scan: &ScanInput, keep: impl Fn(&Point3<f64>) -> bool) -> ScanInput {
    let mesh = &scan.mesh;
    let kept: Vec<[u32; 3]> =
        mesh.triangles.iter().copied().filter(|t| t.iter().all(|&v| keep(&mesh.positions[v as usize]))).collect();
    let mut index = vec![u32::MAX; mesh.positions.len()];
    let mut cut = Mesh { positions: Vec::new(), triangles: Vec::new(), uvs: mesh.uvs.as_ref().map(|_| Vec::new()) };
    for &v in kept.iter().flatten() {
        if index[v as usize] == u32::MAX {
            index[v as usize] = cut.positions.len() as u32;
            cut.positions.push(mesh.positions[v as usize]);
            if let (Some(to), Some(from)) = (cut.uvs.as_mut(), mesh.uvs.as_ref()) {
                to.push(from[v as usize]);
            }
        }
    }
    cut.triangles = kept.iter().map(|t| t.map(|v| index[v as usize])).collect();
    ScanInput { mesh: cut, ..moved(scan, &Isometry3::identity(), 1.0) }
}

fn landmark(scan: &ScanInput, name: &str) -> Point3<f64> {
    let names = fitter().generic.feature_names();
    scan.landmarks[names.iter().position(|n| *n == name).unwrap_or_else(|| panic!("no {name}"))]
}

/// A tagger marks the inner eye corner in the crease, where the scanner bridged it:
/// the closest-point step would pull the corner 3–5 mm out onto the bridge, and every
/// measurement that ends there (intercanthal width, the fissure's length and depth) with
/// it. The feature-point vertices stay on their landmarks.
#[test]
fn the_eye_corners_stay_on_their_landmarks_where_the_scan_bridges_them() {
    let scan = scan("S001");
    let names = fitter().generic.feature_names();
    let text = std::fs::read(population().join("S001/truth/landmarks.json")).unwrap();
    let truth = facesynth::fit::parse_landmarks(&text, &names).unwrap();
    let unpinned =
        Fitter::new(fitter().generic.clone(), FitParams { pin_feature_points: false, ..FitParams::default() }).unwrap();
    let error = |fitter: &Fitter, name: &str| {
        let fit = fitter.fit(&scan).unwrap();
        let k = names.iter().position(|n| *n == name).unwrap();
        let fp = &fitter.generic.feature_points[k];
        let at = fitter.generic.mesh.triangles[fp.triangle as usize]
            .iter()
            .zip(fp.barycentric)
            .fold(Vector3::zeros(), |a, (&v, w)| a + fit.base[v as usize].coords * w);
        (Point3::from(at) - fit.pose * truth[k]).norm()
    };
    for name in ["en_l", "en_r"] {
        let (held, pulled) = (error(fitter(), name), error(&unpinned, name));
        assert!(held < 1.5, "{name} is {held:.2} mm from its true place");
        assert!(
            pulled > held + 1.0,
            "{name}: {pulled:.2} mm unpinned, {held:.2} mm pinned; no bridge to pull it onto?"
        );
    }
}

/// A head and its mirror image have the same 52 measurements: each one of a left and a
/// right landmark is their mean, and the rest lie on the midline. The nasal root's slope
/// once broke this: its section plane passes through the inner eye corner, a vertex at the
/// bottom of a crease, and which side of the plane that vertex counted as flipped between
/// the left and the right, so one side was walked and the other fell back to the longer
/// path on the edge graph (on 155 of the 186 fitted heads).
#[test]
fn a_fitted_head_and_its_mirror_image_measure_the_same() {
    for id in ["S001", "S002"] {
        a_head_and_its_mirror_image_measure_the_same(&fitter().fit(&scan(id)).unwrap());
    }
}

fn a_head_and_its_mirror_image_measure_the_same(fit: &Fit) {
    let fitter = fitter();
    let names = fitter.generic.feature_names();
    let measure = |positions: &[Point3<f64>], triangles: &[[u32; 3]], landmarks: &[Point3<f64>]| {
        anthropometry::measure_all(&names, landmarks, &Mesh::new(positions.to_vec(), triangles.to_vec())).unwrap()
    };
    let triangles = &fitter.hierarchy.triangles[LEVELS];
    let on = |positions: &[Point3<f64>]| {
        anthropometry::landmarks_on_level(&fitter.generic, &fitter.hierarchy, LEVELS, positions)
    };
    let original = measure(&fit.fine, triangles, &on(&fit.fine));
    // The image: x negated, every triangle wound the other way so that it faces out, and
    // each left landmark the image of the right one (the landmarks are found on the
    // original winding, which they are recorded in).
    let image: Vec<Point3<f64>> = fit.fine.iter().map(|p| Point3::new(-p.x, p.y, p.z)).collect();
    let rewound: Vec<[u32; 3]> = triangles.iter().map(|&[a, b, c]| [a, c, b]).collect();
    let found = on(&image);
    let partner = |name: &str| {
        let other = match name.rsplit_once('_') {
            Some((stem, "l")) => format!("{stem}_r"),
            Some((stem, "r")) => format!("{stem}_l"),
            _ => name.to_string(),
        };
        names.iter().position(|n| *n == other).unwrap_or_else(|| panic!("no {other}"))
    };
    let swapped: Vec<Point3<f64>> = names.iter().map(|n| found[partner(n)]).collect();
    let mirrored = measure(&image, &rewound, &swapped);
    for (k, d) in anthropometry::MEASUREMENTS.iter().enumerate() {
        let (a, b) = (original[k], mirrored[k]);
        assert!(
            (a - b).abs() < 1e-6 * a.abs().max(1.0),
            "{} of {}: {a} on the head, {b} on its mirror image",
            d.id,
            fit.id
        );
    }
}

/// The face alone, as a frontal scanner sees it: what lies more than 10 mm in front of
/// the tragia.
fn face_only(scan: &ScanInput) -> ScanInput {
    let (left, right) = (landmark(scan, "t_l"), landmark(scan, "t_r"));
    let ears = nalgebra::center(&left, &right);
    let across = (left - right).normalize();
    let forward = landmark(scan, "prn") - ears;
    let forward = (forward - across * forward.dot(&across)).normalize();
    cut(scan, |p| (p - ears).dot(&forward) > 10.0)
}

/// A face-only scan (FaceScape's, a frontal scanner's) fits its four features as its
/// whole-head scan does; the rest of the head is the warp's, and the report says how much
/// of it the scan covered rather than counting the back of the head as an error.
#[test]
fn a_scan_of_the_face_alone_fits_its_features_as_the_whole_head_does() {
    let whole = scan("S001");
    let face = face_only(&whole);
    assert!(face.mesh.triangles.len() < whole.mesh.triangles.len() / 2, "the cut kept too much");
    let truth_map = TruthMap::load(&root().join("models/generic")).unwrap();
    let subject = population().join("S001");
    let (whole_fit, face_fit) = (fitter().fit(&whole).unwrap(), fitter().fit(&face).unwrap());
    let against_truth = |scan: &ScanInput, fit: &Fit| {
        report::evaluate(fitter(), fit, scan, &subject, Some(&truth_map)).unwrap().fit.correspondence_mm.unwrap()
    };
    let (whole_error, face_error) = (against_truth(&whole, &whole_fit), against_truth(&face, &face_fit));
    assert!(
        face_error.features.mean < whole_error.features.mean + 0.1,
        "feature regions {} mm from the face alone, {} mm from the whole head",
        face_error.features.mean,
        whole_error.features.mean
    );
    let coverage = face_fit.coverage;
    assert!(coverage.rest < 0.6 && whole_fit.coverage.rest > 0.9, "{coverage:?}, whole {:?}", whole_fit.coverage);
    for region in facesynth::fit::generic::Region::FEATURES {
        assert!(coverage.of_region(region) >= 0.7, "{region:?}: {coverage:?}");
    }
    // Measured against the scan, the back of the head (beyond its edge) is not counted.
    let no_truth = tempfile::tempdir().unwrap();
    let r = report::evaluate(fitter(), &face_fit, &face, no_truth.path(), None).unwrap();
    assert_eq!(r.against, report::Reference::Scan);
    assert!(r.fit.surface_mm.p95 < 0.05, "{:?}", r.fit.surface_mm);
    assert!(r.fit.surface_measured < 0.8, "the back of the head measured: {}", r.fit.surface_measured);
}

/// A scan with a hole where a feature is would give that feature the warp's shape and its
/// neighbours' colours; it is refused, naming the feature, rather than fitted.
#[test]
fn a_scan_missing_a_feature_is_refused_naming_it() {
    let whole = scan("S001");
    let mouth = landmark(&whole, "sto");
    let holed = cut(&whole, |p| (p - mouth).norm() > 25.0);
    let e = format!("{:#}", fitter().fit(&holed).err().expect("a scan without its mouth fitted"));
    assert!(e.contains("S001") && e.contains("does not cover the mouth ("), "{e}");
    assert!(!e.contains("the nose") && !e.contains("the eyes"), "{e}");
}

#[test]
fn subdivision_quadruples_the_triangles_at_each_level() {
    let h = &fitter().hierarchy;
    let t0 = h.triangles[0].len();
    assert_eq!(h.triangles[1].len(), 4 * t0);
    assert_eq!(h.triangles[2].len(), 16 * t0);
    // Each level adds one vertex per edge: V1 = V0 + E0, with E0 = (3·T0 + B0) / 2.
    let boundary = facesynth::mesh::boundary_edges(&h.triangles[0]).len();
    assert_eq!(h.vertex_counts[1], h.vertex_counts[0] + (3 * t0 + boundary) / 2);
}

#[test]
fn bad_scans_are_refused_naming_the_subject_and_the_fault() {
    let names = fitter().generic.feature_names();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for f in ["scan.ply", "texture.png", "landmarks.json"] {
        std::fs::copy(population().join("S001").join(f), dir.join(f)).unwrap();
    }
    let lm: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("landmarks.json")).unwrap()).unwrap();
    let write_landmarks = |list: Vec<serde_json::Value>| {
        std::fs::write(dir.join("landmarks.json"), serde_json::to_vec(&serde_json::json!({"landmarks": list})).unwrap())
            .unwrap()
    };
    let all: Vec<serde_json::Value> = lm["landmarks"].as_array().unwrap().clone();
    let err = |what: &str| {
        format!("{:#}", ScanInput::load(dir, "S042", &names).err().unwrap_or_else(|| panic!("{what} accepted")))
    };

    write_landmarks(all[1..].to_vec());
    let e = err("a missing landmark");
    assert!(e.contains("S042") && e.contains("missing") && e.contains(names[0]), "{e}");

    let mut unnamed = all.clone();
    unnamed[3].as_object_mut().unwrap().remove("name");
    write_landmarks(unnamed);
    assert!(err("an unnamed landmark").contains("no name"));

    let mut extra = all.clone();
    extra.push(serde_json::json!({"name": "nose_tip_2", "position": [0, 0, 0]}));
    write_landmarks(extra);
    assert!(err("an extra landmark").contains("unknown landmark 'nose_tip_2'"));

    // Collinear feature points: every landmark on one line.
    let line: Vec<serde_json::Value> = all
        .iter()
        .enumerate()
        .map(|(i, l)| serde_json::json!({"name": l["name"], "position": [i as f64, 2.0 * i as f64, 3.0 * i as f64]}))
        .collect();
    write_landmarks(line);
    let degenerate = ScanInput::load(dir, "S042", &names).unwrap();
    let e = format!("{:#}", fitter().fit(&degenerate).err().expect("collinear landmarks accepted"));
    assert!(e.contains("S042") && (e.contains("collinear") || e.contains("coincide")), "{e}");

    // Absurd but well-formed scans, which would otherwise fit and poison the statistics.
    let fits = |what: &str, scan: &ScanInput| {
        format!("{:#}", fitter().fit(scan).err().unwrap_or_else(|| panic!("{what} fitted")))
    };
    write_landmarks(all.clone());
    let good = ScanInput::load(dir, "S042", &names).unwrap();
    fitter().fit(&good).expect("the unchanged scan fits");
    let metres = moved(&good, &Isometry3::identity(), 0.001);
    let e = fits("a scan in metres", &metres);
    assert!(e.contains("S042") && e.contains("not a head in millimetres"), "{e}");
    let mut one_off = good.landmarks.clone();
    one_off[5] += Vector3::new(0.0, 0.0, 5000.0);
    let e = fits("a landmark 5 m off", &ScanInput { landmarks: one_off, ..moved(&good, &Isometry3::identity(), 1.0) });
    assert!(e.contains("S042") && e.contains(&format!("({} ", names[5])) && e.contains("more than 40 mm"), "{e}");
    let shifted: Vec<Point3<f64>> = good.landmarks.iter().map(|p| p + Vector3::new(0.0, 0.0, 30.0)).collect();
    let e = fits(
        "landmarks of another scan",
        &ScanInput { landmarks: shifted, ..moved(&good, &Isometry3::identity(), 1.0) },
    );
    assert!(e.contains("S042") && e.contains("(the median)"), "{e}");

    write_landmarks(all);
    let mesh = Mesh::read_ply(&dir.join("scan.ply")).unwrap();
    Mesh { triangles: vec![], ..mesh }.write_ply(&dir.join("scan.ply")).unwrap();
    let e = err("a scan without triangles");
    assert!(e.contains("S042") && e.contains("no triangles"), "{e}");
}

// ---------------------------------------------------------------------------------------
// The `fit` and `build` commands on this population: what an operator sees on bad input.

fn facesynth(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facesynth")).current_dir(root()).args(args).output().unwrap()
}

/// Runs `facesynth fit --population POP --out OUT [extra]`.
fn fit_cli(pop: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args: Vec<&std::ffi::OsStr> = vec!["fit".as_ref(), "--population".as_ref(), pop.as_os_str()];
    args.extend(["--out".as_ref(), out.as_os_str()]);
    args.extend(extra.iter().map(std::ffi::OsStr::new));
    facesynth(&args)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

/// The fits of [`population`] made by `facesynth fit`, once for all tests of this file.
fn fits() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("fit");
        let out = fit_cli(population(), &dir, &["--force"]);
        assert!(out.status.success(), "{}", stderr(&out));
        dir
    })
}

/// The population copied to `to`, with the landmarks of `broken` subjects made unreadable.
fn broken_population(to: &Path, broken: &[&str]) {
    copy_dir(population(), to);
    for id in broken {
        std::fs::write(to.join(id).join("landmarks.json"), "{}").unwrap();
    }
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

/// H1: `--force` never deletes an input, nor a folder that is not an earlier fit.
#[test]
fn fit_refuses_an_output_that_holds_or_is_inside_its_input() {
    let tmp = tempfile::tempdir().unwrap();
    let anc = tmp.path().join("anc");
    let pop = anc.join("data/pop");
    copy_dir(population(), &pop);
    for (out, how) in [(anc.clone(), "contains"), (pop.join("fits"), "lies inside"), (pop.clone(), "is")] {
        let run = fit_cli(&pop, &out, &["--force"]);
        let e = stderr(&run);
        assert_eq!(run.status.code(), Some(1), "{e}");
        assert!(e.contains(how) && e.contains(&out.display().to_string()), "{e}");
        assert!(e.contains(&pop.display().to_string()) && e.contains("--population"), "{e}");
        assert!(pop.join("population.json").is_file() && pop.join("S001/scan.ply").is_file(), "the input was touched");
    }
    // A folder of someone else's is not replaced with --force, and kept as it was.
    let theirs = tmp.path().join("theirs");
    std::fs::create_dir(&theirs).unwrap();
    std::fs::write(theirs.join("thesis.tex"), "mine").unwrap();
    let run = fit_cli(&pop, &theirs, &["--force"]);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains("theirs") && e.contains("report.json") && e.contains("facesynth fit"), "{e}");
    assert_eq!(names_in(&theirs), ["thesis.tex"]);
    assert_eq!(names_in(tmp.path()), ["anc", "theirs"], "a staging folder was left");
}

/// H3: when no subject can be fitted, it is an error and an earlier output stays whole.
#[test]
fn fit_with_every_subject_failing_keeps_the_earlier_output() {
    let tmp = tempfile::tempdir().unwrap();
    let pop = tmp.path().join("pop");
    broken_population(&pop, &["S001", "S002"]);
    let out = tmp.path().join("fit");
    copy_dir(fits(), &out);
    let before = names_in(&out);
    let run = fit_cli(&pop, &out, &["--force"]);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains("no subject of") && e.contains("could be fitted"), "{e}");
    assert!(e.contains("subject S001") && e.contains("subject S002"), "the reasons are not given: {e}");
    assert_eq!(names_in(&out), before, "the earlier fits were replaced");
    assert!(out.join("S001/level2.ply").is_file());
    assert_eq!(names_in(tmp.path()), ["fit", "pop"], "a staging folder was left");
}

/// H3: a population with no subjects is an error naming its population.json; nothing is written.
#[test]
fn fit_of_an_empty_population_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let pop = tmp.path().join("pop");
    copy_dir(population(), &pop);
    let manifest = pop.join("population.json");
    let mut m: serde_json::Value = serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    m["subjects"] = serde_json::json!([]);
    std::fs::write(&manifest, serde_json::to_vec(&m).unwrap()).unwrap();
    let out = tmp.path().join("fit");
    let run = fit_cli(&pop, &out, &[]);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains(&manifest.display().to_string()) && e.contains("no subjects"), "{e}");
    assert!(!out.exists());
    assert_eq!(names_in(tmp.path()), ["pop"]);
}

/// M3: some subjects failing is exit status 3, with the others written and a last line
/// saying how many failed.
#[test]
fn fit_with_some_subjects_failing_writes_the_others_and_exits_3() {
    let tmp = tempfile::tempdir().unwrap();
    let pop = tmp.path().join("pop");
    broken_population(&pop, &["S001"]);
    let out = tmp.path().join("fit");
    let run = fit_cli(&pop, &out, &[]);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(3), "{e}");
    assert!(e.contains("subject S001 failed"), "{e}");
    let last = e.lines().last().unwrap();
    assert!(last.contains("1 of 2 subjects could not be fitted") && last.contains("reasons are above"), "{e}");
    assert!(out.join("S002/level2.ply").is_file() && out.join("report.json").is_file());
    assert!(!out.join("S001").exists());
}

#[test]
fn fit_help_documents_the_exit_status() {
    let help = facesynth(&["fit".as_ref(), "--help".as_ref()]);
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(text.contains("Exit status") && text.contains("3 when some were not"), "{text}");
}

fn build_cli(extra: &[&std::ffi::OsStr]) -> std::process::Output {
    let mut args: Vec<&std::ffi::OsStr> = vec!["build".as_ref()];
    args.extend_from_slice(extra);
    facesynth(&args)
}

/// M4: `build --out` overwrites only a bundle, never a file of an input.
#[test]
fn build_refuses_to_overwrite_an_input_or_a_file_that_is_not_a_bundle() {
    let tmp = tempfile::tempdir().unwrap();
    let pop = tmp.path().join("pop");
    copy_dir(population(), &pop);
    let landmarks = pop.join("S001/landmarks.json");
    let before = std::fs::read(&landmarks).unwrap();
    let args = |out: &Path| {
        build_cli(&[
            "--population".as_ref(),
            pop.as_os_str(),
            "--fits".as_ref(),
            fits().as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
    };
    let run = args(&landmarks);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains("lies inside the input") && e.contains(&pop.display().to_string()), "{e}");
    let notes = tmp.path().join("notes.txt");
    std::fs::write(&notes, "mine").unwrap();
    let run = args(&notes);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains("notes.txt") && e.contains("is not a facesynth bundle"), "{e}");
    assert_eq!(std::fs::read(&landmarks).unwrap(), before);
    assert_eq!(std::fs::read(&notes).unwrap(), b"mine");
    // What is not a regular file is never renamed over (a device such as /dev/null would
    // become a regular file): here a named pipe, and a link to it.
    let fifo = tmp.path().join("pipe.facesynth");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let link = tmp.path().join("link.facesynth");
    std::os::unix::fs::symlink(&fifo, &link).unwrap();
    for out in [&fifo, &link] {
        let run = args(out);
        let e = stderr(&run);
        assert_eq!(run.status.code(), Some(1), "{e}");
        assert!(e.contains("is not a regular file"), "{e}");
    }
    assert!(fifo.symlink_metadata().unwrap().file_type().is_fifo());
    assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
}

/// M4: without --fits, a `<out>.work/` folder that `build` did not make is neither used nor removed.
#[test]
fn build_refuses_a_work_folder_it_did_not_make() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.facesynth");
    let work = tmp.path().join("m.facesynth.work");
    std::fs::create_dir(&work).unwrap();
    std::fs::write(work.join("mine.txt"), "mine").unwrap();
    let run = build_cli(&["--population".as_ref(), population().as_os_str(), "--out".as_ref(), out.as_os_str()]);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains(&work.display().to_string()) && e.contains("not made by `facesynth build`"), "{e}");
    assert_eq!(names_in(&work), ["mine.txt"]);
}

/// 8c, 8d: a missing population folder is named as missing, and an unknown --exclude id is refused.
#[test]
fn build_and_validate_name_a_missing_population_and_an_unknown_exclusion() {
    let nope = Path::new("/nonexistent/pop");
    for command in ["build", "validate"] {
        let run = facesynth(&[
            command.as_ref(),
            "--population".as_ref(),
            nope.as_os_str(),
            "--fits".as_ref(),
            fits().as_os_str(),
        ]);
        let e = stderr(&run);
        assert_eq!(run.status.code(), Some(1), "{e}");
        assert!(e.contains("the population folder /nonexistent/pop (--population) does not exist"), "{command}: {e}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.facesynth");
    let run = build_cli(&[
        "--population".as_ref(),
        population().as_os_str(),
        "--fits".as_ref(),
        fits().as_os_str(),
        "--exclude".as_ref(),
        "S002,S999".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let e = stderr(&run);
    assert_eq!(run.status.code(), Some(1), "{e}");
    assert!(e.contains("--exclude S999") && e.contains("S001 to S002"), "{e}");
    assert!(!out.exists());
}

/// Real scans come without a truth: a population folder laid out as docs/own-scans.md
/// says (a manifest of ids, no `truth/`, one scan as OBJ with a JPEG) fits, and the report
/// measures each fit against its own scan and tagged feature points, with no
/// correspondence error, instead of failing for want of a truth.
#[test]
fn scans_without_a_truth_fit_and_are_measured_against_the_scan() {
    let tmp = tempfile::tempdir().unwrap();
    let (pop, out) = (tmp.path().join("scans"), tmp.path().join("fits"));
    let ids = ["S001", "S002"];
    for id in ids {
        let (from, to) = (population().join(id), pop.join(id));
        std::fs::create_dir_all(&to).unwrap();
        for f in ["landmarks.json", "attributes.json", "subject.json"] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
        if id == "S001" {
            write_obj_with_seam(&Mesh::read_ply(&from.join("scan.ply")).unwrap(), &to.join("scan.obj"), false);
            image::open(from.join("texture.png")).unwrap().to_rgb8().save(to.join("texture.jpg")).unwrap();
        } else {
            std::fs::copy(from.join("scan.ply"), to.join("scan.ply")).unwrap();
            std::fs::copy(from.join("texture.png"), to.join("texture.png")).unwrap();
        }
    }
    let manifest =
        serde_json::json!({"subjects": ids.iter().map(|id| serde_json::json!({"id": id})).collect::<Vec<_>>()});
    std::fs::write(pop.join("population.json"), serde_json::to_vec(&manifest).unwrap()).unwrap();
    let (summary, sheet) = (tmp.path().join("fitting.md"), tmp.path().join("fitting.png"));
    let run = fit_cli(&pop, &out, &["--report", summary.to_str().unwrap(), "--sheet", sheet.to_str().unwrap()]);
    assert!(run.status.success(), "{}", stderr(&run));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["overall"]["against"], "scan", "{report:#}");
    for subject in report["subjects"].as_array().unwrap() {
        assert_eq!(subject["against"], "scan");
        assert!(subject["fit"]["correspondence_mm"].is_null(), "a correspondence error without a truth");
        // Attached vertices lie on the scan; the tagged points carry 0.5 mm of noise.
        let (surface, points) = (&subject["fit"]["surface_mm"], &subject["feature_points_mm"]);
        assert!(surface["p95"].as_f64().unwrap() < 0.05, "{surface}");
        assert!(points["mean"].as_f64().unwrap() < 1.5, "{points}");
    }
    let md = std::fs::read_to_string(&summary).unwrap();
    assert!(md.contains("level-2 vertices → scan surface") && !md.contains("NaN"), "{md}");
    let sheet = image::open(&sheet).unwrap();
    assert!(sheet.width() > 0 && sheet.height() > 0);
}

/// The whole path for a database of real scans: no truth and no demographics, and half
/// of the scans of the face alone. Ten subjects (a model needs ten) laid out as
/// docs/own-scans.md says, without `subject.json`, are fitted and built, and the bundle
/// lists its examples with null demographics rather than refusing them. The face-only
/// examples' textures are completed round the back of the head, leaving every pixel
/// their scans showed as it was.
#[test]
fn scans_without_a_truth_or_demographics_build_a_model() {
    let tmp = tempfile::tempdir().unwrap();
    let (generated, pop, fits) = (tmp.path().join("generated"), tmp.path().join("scans"), tmp.path().join("fits"));
    let bundle = tmp.path().join("scans.facesynth");
    let out = facesynth(&[
        "population".as_ref(),
        "--count".as_ref(),
        "10".as_ref(),
        "--seed".as_ref(),
        "4".as_ref(),
        "--out".as_ref(),
        generated.as_os_str(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let ids = facesynth::population::subject_ids(&generated).unwrap();
    let names = fitter().generic.feature_names();
    for (k, id) in ids.iter().enumerate() {
        let (from, to) = (generated.join(id), pop.join(id));
        std::fs::create_dir_all(&to).unwrap();
        for f in ["scan.ply", "texture.png", "landmarks.json", "attributes.json"] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
        if k % 2 == 1 {
            face_only(&ScanInput::load(&from, id, &names).unwrap()).mesh.write_ply(&to.join("scan.ply")).unwrap();
        }
    }
    let manifest =
        serde_json::json!({"subjects": ids.iter().map(|id| serde_json::json!({"id": id})).collect::<Vec<_>>()});
    std::fs::write(pop.join("population.json"), serde_json::to_vec(&manifest).unwrap()).unwrap();
    let run = fit_cli(&pop, &fits, &[]);
    assert!(run.status.success(), "{}", stderr(&run));
    let build = |out: &Path| {
        facesynth(&[
            "build".as_ref(),
            "--population".as_ref(),
            pop.as_os_str(),
            "--fits".as_ref(),
            fits.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
    };
    let out = build(&bundle);
    assert!(out.status.success(), "{}", stderr(&out));
    let model = facesynth::synth::Model::open(&bundle).unwrap();
    let examples = model.description()["examples"].as_array().unwrap().clone();
    assert_eq!(examples.len(), ids.len());
    for e in &examples {
        assert!(e["sex"].is_null() && e["age"].is_null() && e["ancestry"].is_null(), "{e}");
    }
    let generic = fitter();
    let head: Vec<usize> = generic.texture_map.covered().collect();
    let textures = model.bundle().u8("texture/examples").unwrap().1;
    let size = 800 * 505 * 3;
    for (k, id) in ids.iter().enumerate() {
        let fitted = image::open(fits.join(id).join("texture.png")).unwrap().to_rgb8();
        let built = &textures[k * size..(k + 1) * size];
        let texel = |image: &[u8], p: usize| [image[3 * p], image[3 * p + 1], image[3 * p + 2]];
        let unscanned = head.iter().filter(|&&p| texel(fitted.as_raw(), p) == [0; 3]).count();
        assert_eq!(unscanned > 20_000, k % 2 == 1, "{id}: {unscanned} head pixels without colour in its fit");
        let black = head.iter().filter(|&&p| texel(built, p) == [0; 3]).count();
        let changed = head
            .iter()
            .filter(|&&p| texel(fitted.as_raw(), p) != [0; 3])
            .filter(|&&p| texel(fitted.as_raw(), p) != texel(built, p))
            .count();
        assert_eq!((black, changed), (0, 0), "{id}: black head pixels and changed scanned ones in the bundle");
    }
    // A subject.json that is there but lacks a field is named, not read as unknown.
    std::fs::write(pop.join(&ids[0]).join("subject.json"), br#"{"sex": "female", "age": 30}"#).unwrap();
    let out = build(&tmp.path().join("again.facesynth"));
    assert!(!out.status.success());
    assert!(stderr(&out).contains(&format!("{}: subject.json has no ancestry", ids[0])), "{}", stderr(&out));
}

/// PLY has no rule for where texture coordinates start. A database whose PLY scans run v
/// up the image (Blender, MeshLab) declares `"ply_uv_origin": "bottom-left"` and fits to
/// the texture of the same scan written as facesynth writes it; undeclared, its texture
/// comes out upside down; a value that is neither is refused, naming the key.
#[test]
fn a_database_declares_where_its_ply_texture_coordinates_start() {
    let id = "S001";
    let reference = fitter().fit(&scan(id)).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let pop = tmp.path().join("scans");
    let (from, to) = (population().join(id), pop.join(id));
    std::fs::create_dir_all(&to).unwrap();
    for f in ["texture.png", "landmarks.json"] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
    let mut v_up = Mesh::read_ply(&from.join("scan.ply")).unwrap();
    v_up.uvs.as_mut().unwrap().iter_mut().for_each(|uv| uv[1] = 1.0 - uv[1]);
    v_up.write_ply(&to.join("scan.ply")).unwrap();
    let far_off = |origin: Option<&str>| -> Result<usize, String> {
        let mut manifest = serde_json::json!({"subjects": [{"id": id}]});
        if let Some(origin) = origin {
            manifest["ply_uv_origin"] = origin.into();
        }
        std::fs::write(pop.join("population.json"), serde_json::to_vec(&manifest).unwrap()).unwrap();
        let out = tmp.path().join(format!("fit-{}", origin.unwrap_or("undeclared")));
        let run = fit_cli(&pop, &out, &[]);
        if !run.status.success() {
            return Err(stderr(&run));
        }
        let texture = image::open(out.join(id).join("texture.png")).unwrap().to_rgb8();
        Ok(reference
            .texture
            .pixels()
            .zip(texture.pixels())
            .filter(|(a, b)| a.0.iter().zip(b.0).any(|(x, y)| x.abs_diff(y) > 40))
            .count())
    };
    let declared = far_off(Some("bottom-left")).unwrap();
    let undeclared = far_off(None).unwrap();
    eprintln!("pixels more than 40 levels off: {declared} declared, {undeclared} undeclared");
    assert!(declared < 20, "{declared} pixels off with the origin declared");
    assert!(undeclared > 10_000, "only {undeclared} pixels off with the texture upside down");
    let e = far_off(Some("upside-down")).unwrap_err();
    assert!(e.contains("ply_uv_origin") && e.contains("bottom-left"), "{e}");
}
