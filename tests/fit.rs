//! Fitting real simulated scans with the committed generic model.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use facesynth::fit::generic::{GenericModel, TruthMap};
use facesynth::fit::{report, FitParams, Fitter, ScanInput, LEVELS};
use facesynth::mesh::Mesh;
use nalgebra::{Isometry3, Point3, Vector3};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A two-subject population, built once for all tests of this file.
fn population() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("pop");
        let out = Command::new(env!("CARGO_BIN_EXE_facesynth"))
            .current_dir(root())
            .args(["population", "--count", "2", "--seed", "3", "--out"])
            .arg(&dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        (tmp, dir)
    })
    .1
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
    let r = report::evaluate(fitter, &fit, &population().join("S001"), Some(&truth_map)).unwrap();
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

    write_landmarks(all);
    let mesh = Mesh::read_ply(&dir.join("scan.ply")).unwrap();
    Mesh { triangles: vec![], ..mesh }.write_ply(&dir.join("scan.ply")).unwrap();
    let e = err("a scan without triangles");
    assert!(e.contains("S042") && e.contains("no triangles"), "{e}");
}
