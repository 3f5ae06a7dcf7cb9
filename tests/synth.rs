//! The shape side of the synthesis core on a real (small) fitted population.

use std::path::Path;
use std::process::Command;

use facesynth::anthropometry::MEASUREMENTS;
use facesynth::fit::generic::{GenericModel, Region};
use facesynth::mesh::{Hierarchy, Mesh};
use facesynth::synth::{build_shape_model, measure, FeatureEdit, ShapeModel};

fn model() -> (GenericModel, Hierarchy, Vec<Vec<nalgebra::Point3<f64>>>, ShapeModel) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let (pop, fits) = (tmp.path().join("pop"), tmp.path().join("fit"));
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_facesynth")).current_dir(root).args(args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    run(&["population", "--count", "24", "--seed", "5", "--out", pop.to_str().unwrap()]);
    run(&["fit", "--population", pop.to_str().unwrap(), "--out", fits.to_str().unwrap()]);
    let generic = GenericModel::load(&root.join("models/generic")).unwrap();
    let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, 2);
    let examples: Vec<Vec<nalgebra::Point3<f64>>> = (1..=24)
        .map(|i| Mesh::read_ply(&fits.join(format!("S{i:03}")).join("level2.ply")).unwrap().positions)
        .collect();
    let model = build_shape_model(&generic, &hierarchy, &examples).unwrap();
    (generic, hierarchy, examples, model)
}

#[test]
fn shape_synthesis_interpolates_examples_completes_and_refuses_bad_input() {
    let (generic, hierarchy, examples, model) = model();
    assert_eq!(model.features.len(), 4);

    // Feeding an example's own measurements gives back its feature as the PCA keeps it.
    let nose = model.features.iter().find(|f| f.region == Region::Nose).unwrap();
    let i = 7;
    let edit = FeatureEdit {
        measurements: nose.measurements.iter().enumerate().map(|(k, &j)| (k, model.measurements[(i, j)])).collect(),
        eta: None,
    };
    let out = model.synthesize(&model.mean, &[(Region::Nose, edit)]).unwrap();
    let x = nalgebra::DVector::from_iterator(
        nose.vertices.len() * 3,
        nose.vertices.iter().flat_map(|&v| examples[i][v as usize].coords.iter().copied().collect::<Vec<_>>()),
    );
    let kept = nose.pca.reconstruct(&nose.pca.project(&x));
    for (k, &v) in nose.vertices.iter().enumerate() {
        let p = out[v as usize];
        let d =
            ((p.x - kept[3 * k]).powi(2) + (p.y - kept[3 * k + 1]).powi(2) + (p.z - kept[3 * k + 2]).powi(2)).sqrt();
        assert!(d < 1e-6, "vertex {v} is {d} mm from the example's nose");
    }
    // Locality: no vertex of another feature moves; the skin around the nose follows it
    // (appendix B), falling off with distance.
    for other in model.features.iter().filter(|f| f.region != Region::Nose) {
        assert!(
            other.vertices.iter().all(|&v| out[v as usize] == model.mean[v as usize]),
            "{} moved",
            other.region.name()
        );
    }
    let moved: Vec<f64> =
        nose.blend.entries.iter().map(|&(j, _, _)| (out[j as usize] - model.mean[j as usize]).norm()).collect();
    assert!(moved.iter().any(|&d| d > 0.05), "the blend zone did not follow the nose");
    let untouched = (0..out.len())
        .filter(|&v| !nose.vertices.contains(&(v as u32)) && !nose.blend.entries.iter().any(|e| e.0 as usize == v))
        .all(|v| out[v] == model.mean[v]);
    assert!(untouched, "a vertex outside the nose and its blend zone moved");

    // Nothing specified: the measurements are completed to their mean.
    let resolved = nose.resolve(&FeatureEdit::default()).unwrap();
    assert!((resolved - &nose.gaussian.mean).amax() < 1e-12);
    // One specified: kept exactly, the others move with it.
    let sd = nose.gaussian.sd(0);
    let one = nose.resolve(&FeatureEdit { measurements: vec![(0, nose.gaussian.mean[0] + sd)], eta: None }).unwrap();
    assert_eq!(one[0], nose.gaussian.mean[0] + sd);

    // The synthesized head measures like a head.
    let values = measure(&generic, &hierarchy, &out).unwrap();
    assert_eq!(values.len(), MEASUREMENTS.len());
    assert!(values.iter().all(|v| v.is_finite()));

    // Control accuracy: ask for a nose width of mean + 1 SD; the RBF alone only
    // interpolates the examples, the correction step must land within 5 % of the range.
    let (k, j) = nose
        .measurements
        .iter()
        .enumerate()
        .find(|(_, &j)| MEASUREMENTS[j].id == "nose_width")
        .map(|(k, &j)| (k, j))
        .unwrap();
    let column: Vec<f64> = (0..examples.len()).map(|i| model.measurements[(i, j)]).collect();
    let range = column.iter().cloned().fold(f64::MIN, f64::max) - column.iter().cloned().fold(f64::MAX, f64::min);
    let target = nose.gaussian.mean[k] + nose.gaussian.sd(k);
    let edit = FeatureEdit { measurements: vec![(k, target)], eta: None };
    let corrected = model.synthesize_corrected(&generic, &hierarchy, &model.mean, &[(Region::Nose, edit)]).unwrap();
    let got = measure(&generic, &hierarchy, &corrected).unwrap()[j];
    assert!((got - target).abs() <= 0.05 * range, "asked {target:.2} mm, got {got:.2} (range {range:.2})");

    // Bad input is refused, naming what is wrong.
    let bad_eta =
        model.synthesize(&model.mean, &[(Region::Nose, FeatureEdit { measurements: vec![], eta: Some(0.0) })]);
    assert!(bad_eta.unwrap_err().to_string().contains("η"));
    let bad_index =
        model.synthesize(&model.mean, &[(Region::Nose, FeatureEdit { measurements: vec![(99, 1.0)], eta: None })]);
    assert!(bad_index.unwrap_err().to_string().contains("out of range"));
    let nan =
        model.synthesize(&model.mean, &[(Region::Nose, FeatureEdit { measurements: vec![(0, f64::NAN)], eta: None })]);
    assert!(nan.is_err());
}
