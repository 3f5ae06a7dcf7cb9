//! The shape side of the synthesis core on a real (small) fitted population.

use std::path::Path;
use std::process::Command;

use facesynth::anthropometry::MEASUREMENTS;
use facesynth::fit::generic::{GenericModel, Region};
use facesynth::mesh::{Hierarchy, Mesh};
use facesynth::synth::{build_shape_model, measure, FeatureEdit, ShapeModel};

struct Built {
    generic: GenericModel,
    hierarchy: Hierarchy,
    examples: Vec<Vec<nalgebra::Point3<f64>>>,
    model: ShapeModel,
    textures: Vec<image::RgbImage>,
    attributes: nalgebra::DMatrix<f64>,
}

fn build() -> Built {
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
    let textures: Vec<image::RgbImage> =
        (1..=24).map(|i| image::open(fits.join(format!("S{i:03}")).join("texture.png")).unwrap().to_rgb8()).collect();
    let ids: Vec<&str> = facesynth::population::paint::ATTRIBUTES.iter().map(|a| a.id).collect();
    let attributes = nalgebra::DMatrix::from_fn(24, ids.len(), |i, j| {
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(pop.join(format!("S{:03}", i + 1)).join("attributes.json")).unwrap())
                .unwrap();
        v["attributes"][ids[j]].as_f64().unwrap()
    });
    Built { generic, hierarchy, examples, model, textures, attributes }
}

#[test]
fn shape_and_texture_synthesis_interpolate_examples_complete_and_refuse_bad_input() {
    let Built { generic, hierarchy, examples, model, textures, attributes } = build();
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

    // Texture: an example's own attributes give back its mouth texture as the PCA keeps
    // it; a darker upper mustache darkens the mouth; other features' pixels never change.
    let fitter = facesynth::fit::Fitter::new(generic.clone(), facesynth::fit::FitParams::default());
    let regions = facesynth::blend::regions_at_level(&generic.regions, &hierarchy, 2);
    let pixel_regions = facesynth::blend::pixel_regions(&fitter.texture_map, &hierarchy.triangles[2], &regions);
    let texture_model = facesynth::synth::build_texture_model(&pixel_regions, &textures, &attributes).unwrap();
    let mouth = texture_model.features.iter().find(|f| f.region == Region::Mouth).unwrap();
    let own = facesynth::synth::TextureEdit {
        attributes: mouth.attributes.iter().enumerate().map(|(k, &j)| (k, attributes[(i, j)])).collect(),
    };
    let out = texture_model.synthesize(&texture_model.mean, &[(Region::Mouth, own)]).unwrap();
    let x = nalgebra::DVector::from_iterator(
        mouth.pixels.len() * 3,
        mouth
            .pixels
            .iter()
            .flat_map(|&p| (0..3).map(move |c| (p, c)))
            .map(|(p, c)| textures[i].as_raw()[3 * p as usize + c] as f64),
    );
    let kept = mouth.pca.reconstruct(&mouth.pca.project(&x));
    let worst = mouth
        .pixels
        .iter()
        .enumerate()
        .flat_map(|(k, &p)| (0..3).map(move |c| (k, p, c)))
        .map(|(k, p, c)| (out[p as usize][c] as f64 - kept[3 * k + c].clamp(0.0, 255.0)).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.01, "the example's mouth texture came back {worst} off");
    let mustache = mouth
        .attributes
        .iter()
        .position(|&j| facesynth::population::paint::ATTRIBUTES[j].id == "mouth_mustache_upper")
        .unwrap();
    let luminance = |t: &[[f32; 3]]| {
        mouth
            .pixels
            .iter()
            .map(|&p| {
                let c = t[p as usize];
                0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
            })
            .sum::<f32>()
    };
    let light = texture_model
        .synthesize(
            &texture_model.mean,
            &[(Region::Mouth, facesynth::synth::TextureEdit { attributes: vec![(mustache, 0.05)] })],
        )
        .unwrap();
    let dark = texture_model
        .synthesize(
            &texture_model.mean,
            &[(Region::Mouth, facesynth::synth::TextureEdit { attributes: vec![(mustache, 0.95)] })],
        )
        .unwrap();
    assert!(luminance(&dark) < luminance(&light), "a darker mustache must darken the mouth");
    for (p, r) in pixel_regions.iter().enumerate() {
        if matches!(r, Some(Region::Eyes | Region::Nose | Region::Chin)) {
            assert_eq!(dark[p], texture_model.mean[p], "pixel {p} of another feature changed");
        }
    }
    assert!(texture_model
        .synthesize(
            &texture_model.mean,
            &[(Region::Mouth, facesynth::synth::TextureEdit { attributes: vec![(0, 0.0)] })]
        )
        .is_err());
}
