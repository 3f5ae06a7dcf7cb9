//! The synthesis core on a real (small) model: a 24-subject population generated,
//! fitted and built into a bundle by the CLI, then served by `Model`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use facesynth::anthropometry::MEASUREMENTS;
use facesynth::synth::{
    FeatureRequest, Model, RequestErrorKind, SynthesizeRequest, TransferFrom, TransferItem, TransferMode,
    TransferRequest,
};
use serde_json::json;

struct Fixture {
    bundle: PathBuf,
}

fn run(args: &[&str]) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_facesynth")).current_dir(root).args(args).output().unwrap();
    assert!(out.status.success(), "facesynth {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    // Under cargo's per-target scratch folder, rebuilt (replaced) on every run: a
    // `tempfile` folder held in a static is never dropped, so it would be left in /tmp by
    // every run (42 MB each).
    FIXTURE.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("synth-tests");
        std::fs::create_dir_all(&dir).unwrap();
        let bundle = dir.join("small.facesynth");
        run(&["build", "--count", "24", "--seed", "5", "--out", bundle.to_str().unwrap()]);
        Fixture { bundle }
    })
}

fn model() -> Model {
    Model::open(&fixture().bundle).unwrap()
}

fn request(value: serde_json::Value) -> SynthesizeRequest {
    serde_json::from_value(value).unwrap()
}

fn stat(model: &Model, feature: &str, id: &str, key: &str) -> f64 {
    let f = model.description()["features"].as_array().unwrap().iter().find(|f| f["id"] == feature).unwrap();
    let m = f["measurements"].as_array().unwrap().iter().find(|m| m["id"] == id).unwrap();
    m[key].as_f64().unwrap()
}

/// The level-2 vertices an edit of `feature` alone may move: its region and blend zone,
/// and the region and blend zone of every neighbour a moving feature's zone reaches (on
/// and on), which keeps its measurements by giving way (the correction step solves for
/// it too).
fn reach_of(model: &Model, feature: &str) -> Vec<u32> {
    let names = ["eyes", "nose", "mouth", "chin"];
    let mut moving = vec![feature];
    while let Some(next) = names.into_iter().find(|&g| {
        !moving.contains(&g) && {
            let region = model.region_vertices(2, g).unwrap();
            moving.iter().any(|&f| region.iter().any(|v| model.blend_zone(2, f).unwrap().binary_search(v).is_ok()))
        }
    }) {
        moving.push(next);
    }
    let mut reach: Vec<u32> = moving
        .iter()
        .flat_map(|&f| model.region_vertices(2, f).unwrap().iter().chain(model.blend_zone(2, f).unwrap()))
        .copied()
        .collect();
    reach.sort_unstable();
    reach.dedup();
    reach
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() as f64
}

#[test]
fn the_average_head_at_every_level_and_its_provenance() {
    let model = model();
    for level in 0..=2u8 {
        let face = model.synthesize(&request(json!({"output": {"level": level}}))).unwrap();
        let info = &model.description()["levels"][level as usize];
        assert_eq!(face.positions.len() as u64, info["vertices"].as_u64().unwrap());
        assert_eq!(model.level(level).triangles.len() as u64, info["triangles"].as_u64().unwrap());
        assert_eq!(face.texture.dimensions(), (800, 505));
    }
    let face = model.synthesize(&SynthesizeRequest::default()).unwrap();
    assert_eq!(face.provenance["bundle"], model.bundle_id());
    let nose = &face.provenance["resolved"]["features"]["nose"];
    assert_eq!(nose["shape"], "base");
    assert_eq!(nose["measurements"].as_object().unwrap().len(), 20);
}

#[test]
fn an_example_measurements_give_back_its_feature_and_move_only_what_it_reaches() {
    let model = model();
    let id = model.example_ids()[7].to_string();
    let example = model.example(&id).unwrap();
    let nose_ids: Vec<&str> = MEASUREMENTS.iter().filter(|m| m.feature.name() == "nose").map(|m| m.id).collect();
    let measurements: serde_json::Map<String, serde_json::Value> =
        nose_ids.iter().map(|&k| (k.to_string(), example["measurements"][k].clone())).collect();
    let average = model.synthesize(&SynthesizeRequest::default()).unwrap();
    let own = model.synthesize(&request(json!({"base": id}))).unwrap();
    let nose = model.region_vertices(2, "nose").unwrap();
    let mean_error = |face: &facesynth::synth::Face| {
        nose.iter().map(|&v| distance(face.positions[v as usize], own.positions[v as usize])).sum::<f64>()
            / nose.len() as f64
    };
    let ask = request(json!({"features": {"nose": {"measurements": measurements}}}));
    // The RBF interpolates its centres: the example's own measurements give back its nose
    // as the PCA keeps it (98 % of the variance).
    let mut rbf_only = Model::open(&fixture().bundle).unwrap();
    rbf_only.set_correction(false);
    let exact = mean_error(&rbf_only.synthesize(&ask).unwrap());
    assert!(exact < 0.5, "the RBF gave the example's nose back {exact:.2} mm off on average");
    // The correction step then pulls on all 20 measurements at once, some of which
    // (the nasofrontal angle, the nasal root) also depend on the average head's eyes
    // around the nose; the PCA prior keeps it from dragging the nose far.
    let face = model.synthesize(&ask).unwrap();
    let corrected = mean_error(&face);
    assert!(corrected < 2.0, "the corrected nose is {corrected:.2} mm from the example's on average");
    // Locality (appendix B): the zone runs on over the borders of the eyes and the mouth,
    // which are nearer the nose than the blend's shortest fade, landmarks there included
    // (the inner eye corners). The eyes and the mouth, left as the average's, keep their
    // measurements by giving way (the correction step solves for them too) within their
    // own regions and zones; nothing else moves, and the chin's measurements change little.
    let may_move = reach_of(&model, "nose");
    for v in 0..face.positions.len() as u32 {
        if may_move.binary_search(&v).is_err() {
            assert_eq!(face.positions[v as usize], average.positions[v as usize], "vertex {v} moved");
        }
    }
    let zone = model.blend_zone(2, "nose").unwrap();
    let eyes = model.region_vertices(2, "eyes").unwrap();
    assert!(eyes.iter().any(|v| zone.contains(v)), "the nose's blend stops at the eyes' border");
    let (now, before) =
        (model.measure_positions(&face.positions).unwrap(), model.measure_positions(&average.positions).unwrap());
    let mut kept = 0;
    for (k, def) in MEASUREMENTS.iter().enumerate() {
        let places = model.landmark_places(k).unwrap();
        if places.features != [false, false, false, true] || places.skin {
            continue;
        }
        // Beyond the nose's reach, the chin is reached by the mouth giving way, and keeps
        // its measurements as the correction step can (its prominence moves 0.44 mm; left
        // to move with the mouth's blend, 1.0 mm).
        let range = stat(&model, "chin", def.id, "max") - stat(&model, "chin", def.id, "min");
        let change = (now[k] - before[k]).abs() / range;
        assert!(change < 0.1, "{}: {} → {} ({change:.3} of its range) with the nose edited", def.id, before[k], now[k]);
        kept += 1;
    }
    assert!(kept >= 5, "only {kept} measurements of the chin checked");
    // The texture is the base's: only shape was asked.
    assert_eq!(face.texture, average.texture);
}

#[test]
fn a_requested_nose_width_is_met_within_five_percent_of_the_range() {
    let model = model();
    let j = MEASUREMENTS.iter().position(|m| m.id == "nose_width").unwrap();
    let (mean, sd) = (stat(&model, "nose", "nose_width", "mean"), stat(&model, "nose", "nose_width", "sd"));
    let range = stat(&model, "nose", "nose_width", "max") - stat(&model, "nose", "nose_width", "min");
    for target in [mean - sd, mean + sd] {
        let face = model
            .synthesize(&request(json!({"features": {"nose": {"measurements": {"nose_width": target}}}})))
            .unwrap();
        let got = model.measure_positions(&face.positions).unwrap()[j];
        assert!((got - target).abs() <= 0.05 * range, "asked {target:.2} mm, got {got:.2} (range {range:.2})");
        let resolved = &face.provenance["resolved"]["features"]["nose"];
        assert_eq!(resolved["measurements"]["nose_width"].as_f64().unwrap(), target);
        assert_eq!(resolved["specified"], json!(["nose_width"]));
    }
    // Normalized (eq. 4) means the same thing.
    let maximum = stat(&model, "nose", "nose_width", "maximum");
    let a = model.synthesize(&request(json!({"features": {"nose": {"measurements": {"nose_width": mean + sd}}}})));
    let b = model
        .synthesize(&request(json!({"features": {"nose": {"normalized": {"nose_width": (mean + sd) / maximum}}}})));
    let (a, b) = (a.unwrap(), b.unwrap());
    let worst = a.positions.iter().zip(&b.positions).map(|(p, q)| distance(*p, *q)).fold(0.0, f64::max);
    assert!(worst < 1e-3, "normalized and real units differ by {worst} mm");
}

/// An edit's blend runs on over a near neighbour's border (the nose's root is ~5 mm
/// from the eyes' inner corners). The neighbour, left as the base's, keeps its
/// measurements by giving way smoothly: the correction step solves for it too. With the
/// correction off (the nose not corrected either), the eyes simply move with the blend
/// and follow a deepened nasal root.
#[test]
fn an_unedited_neighbour_keeps_its_measurements_beside_an_edit() {
    let (model, mut unkept) = (model(), model());
    unkept.set_correction(false);
    let average = model.measure_positions(&model.synthesize(&request(json!({}))).unwrap().positions).unwrap();
    let (mut worst_kept, mut worst_unkept) = (0.0f64, 0.0f64);
    for (id, end) in [("nasal_root_depth", "p90"), ("nasal_root_width", "p10"), ("nasal_root_slope", "p90")] {
        let body = json!({"features": {"nose": {"measurements": {id: stat(&model, "nose", id, end)}}}});
        let kept = model.measure_positions(&model.synthesize(&request(body.clone())).unwrap().positions).unwrap();
        let moved = unkept.measure_positions(&unkept.synthesize(&request(body.clone())).unwrap().positions).unwrap();
        for (k, def) in MEASUREMENTS.iter().enumerate() {
            let places = model.landmark_places(k).unwrap();
            if def.feature.name() != "eyes" || places.features[1] {
                continue;
            }
            let range = stat(&model, "eyes", def.id, "max") - stat(&model, "eyes", def.id, "min");
            let (a, b) = ((kept[k] - average[k]).abs() / range, (moved[k] - average[k]).abs() / range);
            worst_kept = worst_kept.max(a);
            worst_unkept = worst_unkept.max(b);
        }
    }
    // Measured: 18.4 % at most kept (the intercanthal width, 5 mm from the nasal root's
    // width, which wins), 40.3 % with the correction off (the fissure inclination).
    assert!(worst_kept < 0.5 * worst_unkept, "kept {worst_kept:.3} of the range, moved {worst_unkept:.3}");
    assert!(worst_kept < 0.2, "an eyes measurement moved {:.1} % of its range", worst_kept * 100.0);
}

/// A client builds a normalized slider from /v1/model as the accepted range divided by
/// the maximum: each end must mean what the real end means, for every measurement (five
/// ends, multiplied back, rounded past the range and were refused as outside it). An end
/// may still be refused as implausible on the average head, in either form alike.
#[test]
fn the_normalized_ends_of_every_accepted_range_mean_the_real_ends() {
    let model = model();
    for feature in model.description()["features"].as_array().unwrap() {
        let name = feature["id"].as_str().unwrap();
        for m in feature["measurements"].as_array().unwrap() {
            let (id, maximum) = (m["id"].as_str().unwrap(), m["maximum"].as_f64().unwrap());
            for end in ["min", "max"] {
                let real_end = m["accepted"][end].as_f64().unwrap();
                let real = json!({"features": {name: {"measurements": {id: real_end}}}});
                let normalized = json!({"features": {name: {"normalized": {id: real_end / maximum}}}});
                match (model.synthesize(&request(real.clone())), model.synthesize(&request(normalized.clone()))) {
                    (Ok(a), Ok(b)) => {
                        let got = b.provenance["resolved"]["features"][name]["measurements"][id].as_f64().unwrap();
                        assert!((got - real_end).abs() <= 1e-9 * real_end.abs(), "{normalized} resolved to {got}");
                        assert_eq!(a.positions, b.positions, "{normalized} made another head than {real}");
                    }
                    (Err(a), Err(b)) => assert_eq!(
                        (a.kind, a.detail.replace("normalized", "measurements")),
                        (b.kind, b.detail.replace("normalized", "measurements")),
                        "{real} and {normalized} refused differently"
                    ),
                    (a, b) => panic!("{real}: {:?}; {normalized}: {:?}", a.err(), b.err()),
                }
            }
        }
    }
}

/// Some measurements end on a neighbouring feature's landmark: the labiomental angle
/// (mouth) on the chin's pogonion, the nasolabial angle (nose) on the mouth's labrale
/// superius, whose upper-lip inclination in turn starts at the nose's subnasale. Asked
/// together, both must be met: the correction step solves for both features at once.
/// On this 24-subject model, corrected one feature after the other with a second pass
/// (0.4.0), the nasolabial angle missed by 6.8–10 % of its range at ±½ SD (15–20 % at
/// ±1 SD); solved jointly, 1.6–2.3 % (3.1–5.4 % at ±1 SD, where the PCA prior holds it
/// back; 3.6–4.5 % at P10 and P90 on the full model, docs/validation.md).
#[test]
fn measurements_reaching_into_each_others_features_are_met_when_both_are_asked() {
    let model = model();
    let index = |id: &str| MEASUREMENTS.iter().position(|m| m.id == id).unwrap();
    let labiomental = [("mouth", "labiomental_angle"), ("chin", "chin_height")];
    let nasolabial = [("nose", "nasolabial_angle"), ("mouth", "upper_lip_inclination")];
    // Each pair with both at −½ SD and both at +½ SD; the labiomental pair also at opposite
    // full SDs.
    let cases = [
        (labiomental, [-0.5, -0.5]),
        (labiomental, [0.5, 0.5]),
        (labiomental, [-1.0, 1.0]),
        (nasolabial, [-0.5, -0.5]),
        (nasolabial, [0.5, 0.5]),
    ];
    for (pair, signs) in cases {
        let target = |q: usize| {
            let (feature, id) = pair[q];
            stat(&model, feature, id, "mean") + signs[q] * stat(&model, feature, id, "sd")
        };
        let mut features = serde_json::Map::new();
        for (q, (feature, id)) in pair.into_iter().enumerate() {
            features.insert(feature.into(), json!({"measurements": {id: target(q)}}));
        }
        let face = model.synthesize(&request(json!({ "features": features }))).unwrap();
        let measured = model.measure_positions(&face.positions).unwrap();
        for (q, (feature, id)) in pair.into_iter().enumerate() {
            let range = stat(&model, feature, id, "max") - stat(&model, feature, id, "min");
            let (asked, got) = (target(q), measured[index(id)]);
            assert!(
                (got - asked).abs() <= 0.05 * range,
                "{id} with {pair:?} at {signs:?} SD: asked {asked:.2}, got {got:.2} (range {range:.2})"
            );
        }
    }
}

/// A caricatured feature is scaled after its own correction; a neighbour's measurement
/// that reaches into it (the upper lip's inclination starts at the nose's subnasale) must
/// be met beside the caricatured feature the head ends up with (solved beside the
/// uncaricatured nose, it missed by 11.6 % here; now 0.4 %).
#[test]
fn a_neighbours_measurement_is_met_beside_a_caricatured_feature() {
    let model = model();
    let index = |id: &str| MEASUREMENTS.iter().position(|m| m.id == id).unwrap();
    let (id, feature) = ("upper_lip_inclination", "mouth");
    let asked = stat(&model, feature, id, "mean") + 0.5 * stat(&model, feature, id, "sd");
    let range = stat(&model, feature, id, "max") - stat(&model, feature, id, "min");
    let width = stat(&model, "nose", "nose_width", "p10");
    let face = model
        .synthesize(&request(json!({"features": {
            "nose": {"measurements": {"nose_width": width}, "caricature": 3.0},
            "mouth": {"measurements": {id: asked}},
        }})))
        .unwrap();
    let got = model.measure_positions(&face.positions).unwrap()[index(id)];
    assert!((got - asked).abs() <= 0.05 * range, "{id}: asked {asked:.2}, got {got:.2} (range {range:.2})");
}

/// Every example's own 52 measurements (GET /v1/examples/{id}) are accepted when asked
/// back, the signed ones too (a receding chin has a negative prominence).
#[test]
fn every_examples_own_measurements_are_accepted() {
    let model = model();
    for id in model.example_ids() {
        let example = model.example(id).unwrap();
        let mut features = serde_json::Map::new();
        for def in &MEASUREMENTS {
            let value = example["measurements"][def.id].as_f64().unwrap();
            assert!(value.is_finite(), "{id} {}", def.id);
            let entry = features.entry(def.feature.name()).or_insert_with(|| json!({"measurements": {}}));
            entry["measurements"][def.id] = json!(value);
        }
        let face = model.synthesize(&request(json!({ "features": features })));
        assert!(face.is_ok(), "{id}'s own measurements refused: {:?}", face.err());
    }
    // The signed depths are not floored at 0 like distances: their accepted range is the
    // population's mean ± 4 SD whatever its sign.
    for def in MEASUREMENTS.iter().filter(|d| d.kind == facesynth::anthropometry::Kind::AxialZ) {
        let f = def.feature.name();
        let description = model.description();
        let m = description["features"].as_array().unwrap().iter().find(|x| x["id"] == f).unwrap()["measurements"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["id"] == def.id)
            .unwrap()
            .clone();
        let want =
            stat(&model, f, def.id, "mean") - facesynth::synth::compile::ACCEPTED_SDS * stat(&model, f, def.id, "sd");
        let got = m["accepted"]["min"].as_f64().unwrap();
        assert!((got - want).abs() < 1e-9, "{}: accepted from {got}, want {want}", def.id);
    }
    // A 3-D angle at a landmark cannot pass 180° (nor an inclination ±180°), however wide
    // the population's spread: mean + 4 SD of the nasofrontal angle is about 185°.
    use facesynth::anthropometry::Kind;
    let description = model.description();
    for feature in description["features"].as_array().unwrap() {
        for m in feature["measurements"].as_array().unwrap() {
            let (min, max) = (m["accepted"]["min"].as_f64().unwrap(), m["accepted"]["max"].as_f64().unwrap());
            let def = MEASUREMENTS.iter().find(|d| d.id == m["id"]).unwrap();
            let (floor, ceiling) = match def.kind {
                Kind::Angle => (0.0, 180.0),
                Kind::Inclination => (-180.0, 180.0),
                _ => (f64::NEG_INFINITY, f64::INFINITY),
            };
            assert!(floor <= min && max <= ceiling, "{}: accepted {min}..{max}", def.id);
        }
    }
    let too_wide = request(json!({"features": {"nose": {"measurements": {"nasofrontal_angle": 180.5}}}}));
    let e = model.synthesize(&too_wide).err().expect("an angle over 180° accepted");
    assert!(format!("{e:?}").contains("nasofrontal_angle"), "{e:?}");
}

#[test]
fn random_faces_are_seeded_plausible_and_differ_by_seed() {
    let model = model();
    let one = model.synthesize(&request(json!({"random": {"seed": 11}}))).unwrap();
    let again = model.synthesize(&request(json!({"random": {"seed": 11}}))).unwrap();
    let other = model.synthesize(&request(json!({"random": {"seed": 12}}))).unwrap();
    assert_eq!(one.positions, again.positions);
    assert_eq!(one.texture, again.texture);
    assert_ne!(one.positions, other.positions);
    // Drawn with the covariance: every drawn measurement within 4 SD of its mean.
    for (feature, resolved) in one.provenance["resolved"]["features"].as_object().unwrap() {
        assert_eq!(resolved["shape"], "random");
        for (id, v) in resolved["measurements"].as_object().unwrap() {
            let (mean, sd) = (stat(&model, feature, id, "mean"), stat(&model, feature, id, "sd"));
            assert!((v.as_f64().unwrap() - mean).abs() <= 4.0 * sd, "{id} = {v} is implausible");
        }
    }
    // Only the chosen features are random; a specified value is honoured.
    let some = model
        .synthesize(&request(json!({"random": {"seed": 3, "features": ["mouth"]},
            "features": {"mouth": {"measurements": {"mouth_width": stat(&model, "mouth", "mouth_width", "mean")}}}})))
        .unwrap();
    let r = &some.provenance["resolved"]["features"];
    assert_eq!(r["eyes"]["shape"], "base");
    assert_eq!(r["mouth"]["shape"], "random");
    assert_eq!(
        r["mouth"]["measurements"]["mouth_width"].as_f64().unwrap(),
        stat(&model, "mouth", "mouth_width", "mean")
    );
}

#[test]
fn random_faces_stay_plausible_beside_attributes_far_from_the_examples() {
    // The draw is conditioned on every control given, through the joint Gaussian; a
    // feature's attributes all at the population's maximum (dark and pale skin at once)
    // pull the drawn measurements of every feature beyond anything seen. The draw must
    // still give a face, keep what was specified exactly, and give resolved
    // measurements that can be posted back.
    let model = model();
    let features = model.description()["features"].as_array().unwrap().clone();
    let (mut pulled_in, mut pulled_in_beside_a_given_one) = (0, 0);
    for f in &features {
        let feature = f["id"].as_str().unwrap();
        let texture: serde_json::Map<String, serde_json::Value> = f["attributes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| (a["id"].as_str().unwrap().to_string(), a["max"].clone()))
            .collect();
        // On odd seeds, one measurement of the feature is given too (its mean).
        let given = f["measurements"][0]["id"].as_str().unwrap();
        let given_value = stat(&model, feature, given, "mean");
        for seed in 0..8 {
            let mut asked = json!({"random": {"seed": seed}, "features": {feature: {"texture": texture}}});
            if seed % 2 == 1 {
                asked["features"][feature]["measurements"] = json!({given: given_value});
            }
            let face = model.synthesize(&request(asked.clone())).unwrap_or_else(|e| panic!("{asked}: {}", e.detail));
            let resolved = &face.provenance["resolved"]["features"];
            if seed % 2 == 1 {
                assert_eq!(resolved[feature]["measurements"][given].as_f64(), Some(given_value), "{asked}");
                pulled_in_beside_a_given_one +=
                    usize::from(resolved[feature]["drawn_at"].as_f64().is_some_and(|t| t < 1.0));
            }
            let mut back = serde_json::Map::new();
            for g in &features {
                let id = g["id"].as_str().unwrap();
                assert_eq!(resolved[id]["shape"], "random", "{asked}");
                let drawn_at = resolved[id]["drawn_at"].as_f64().unwrap_or_else(|| panic!("{asked}: no drawn_at"));
                assert!((0.0..=1.0).contains(&drawn_at), "{asked}: drawn_at {drawn_at}");
                pulled_in += usize::from(drawn_at < 1.0);
                // Pulled in towards the mean (nothing of the feature given), a draw ends
                // where examples lie, measurement by measurement.
                if drawn_at < 1.0 && (seed % 2 == 0 || id != feature) {
                    for m in g["measurements"].as_array().unwrap() {
                        let v = resolved[id]["measurements"][m["id"].as_str().unwrap()].as_f64().unwrap();
                        let (lo, hi) = (m["min"].as_f64().unwrap(), m["max"].as_f64().unwrap());
                        assert!((lo..=hi).contains(&v), "{asked}: {} = {v}, examples {lo}..{hi}", m["id"]);
                    }
                }
                back.insert(id.to_string(), json!({"measurements": resolved[id]["measurements"]}));
            }
            let back = json!({"features": back});
            model.synthesize(&request(back.clone())).unwrap_or_else(|e| panic!("{asked} posted back: {}", e.detail));
        }
    }
    assert!(pulled_in > 0, "no draw needed pulling in: the case is not exercised");
    assert!(pulled_in_beside_a_given_one > 0, "no draw beside a given measurement needed pulling in");
}

#[test]
fn texture_attributes_caricature_and_transfer() {
    let model = model();
    let average = model.synthesize(&SynthesizeRequest::default()).unwrap();
    let luminance = |face: &facesynth::synth::Face| {
        let pixels = model.texture_pixels("mouth").unwrap();
        pixels
            .iter()
            .map(|&p| {
                let c = face.texture.as_raw();
                0.3 * c[3 * p as usize] as f64
                    + 0.59 * c[3 * p as usize + 1] as f64
                    + 0.11 * c[3 * p as usize + 2] as f64
            })
            .sum::<f64>()
    };
    let light = model.synthesize(&request(json!({"features": {"mouth": {"texture": {"mouth_mustache_upper": 0.05}}}})));
    let dark = model.synthesize(&request(json!({"features": {"mouth": {"texture": {"mouth_mustache_upper": 0.95}}}})));
    let (light, dark) = (light.unwrap(), dark.unwrap());
    assert!(luminance(&dark) < luminance(&light), "a darker mustache must darken the mouth");
    // Outside the mouth and its blend rings nothing changes (the rings may reach into a
    // neighbouring feature's region, so that no hard edge shows there).
    let zone = model.texture_blend_zone("mouth").unwrap();
    let mouth = model.texture_pixels("mouth").unwrap();
    for feature in ["eyes", "nose", "chin"] {
        for &p in model.texture_pixels(feature).unwrap().iter().filter(|p| !zone.contains(p) && !mouth.contains(p)) {
            let p = p as usize;
            assert_eq!(dark.texture.as_raw()[3 * p..3 * p + 3], average.texture.as_raw()[3 * p..3 * p + 3]);
        }
    }
    assert_eq!(dark.positions, average.positions, "a texture edit moved the shape");

    // Caricature of an example exaggerates its nose away from the mean nose.
    let id = model.example_ids()[3].to_string();
    let own = model.synthesize(&request(json!({"base": id}))).unwrap();
    let more = model.synthesize(&request(json!({"base": id, "features": {"nose": {"caricature": 1.5}}}))).unwrap();
    let nose = model.region_vertices(2, "nose").unwrap();
    let spread = |f: &facesynth::synth::Face| {
        nose.iter().map(|&v| distance(f.positions[v as usize], average.positions[v as usize])).sum::<f64>()
    };
    assert!((spread(&more) / spread(&own) - 1.5).abs() < 0.01, "η = 1.5 scales the difference from the mean");

    // Exact transfer: the nose region is the example's; the rest of the source stays.
    let donor = model.example_ids()[5].to_string();
    let transfer = TransferRequest {
        features: vec![TransferItem {
            feature: "nose".into(),
            from: TransferFrom { example: Some(donor.clone()), preset: None },
            shape: true,
            texture: true,
            mode: TransferMode::Exact,
        }],
        ..Default::default()
    };
    let moved = model.transfer(&transfer).unwrap();
    // The provenance says which controls the donor gave: all of both kinds.
    let nose_resolved = &moved.provenance["resolved"]["features"]["nose"];
    for (listed, values) in [("specified", "measurements"), ("specified_attributes", "attributes")] {
        let mut given: Vec<&str> =
            nose_resolved[listed].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        let mut all: Vec<&str> = nose_resolved[values].as_object().unwrap().keys().map(String::as_str).collect();
        given.sort_unstable();
        all.sort_unstable();
        assert!(!all.is_empty() && given == all, "{listed}: {given:?}, {values}: {all:?}");
    }
    let donor_face = model.synthesize(&request(json!({"base": donor}))).unwrap();
    for &v in nose {
        assert!(distance(moved.positions[v as usize], donor_face.positions[v as usize]) < 0.1);
    }
    let may_move = reach_of(&model, "nose");
    for v in 0..moved.positions.len() as u32 {
        if may_move.binary_search(&v).is_err() {
            assert_eq!(moved.positions[v as usize], average.positions[v as usize]);
        }
    }
    for &p in model.texture_pixels("nose").unwrap() {
        let p = p as usize;
        assert_eq!(moved.texture.as_raw()[3 * p..3 * p + 3], donor_face.texture.as_raw()[3 * p..3 * p + 3]);
    }
    // A preset in the paper's mode re-synthesizes through the model.
    let preset = model.description()["features"][1]["presets"][0]["id"].as_str().unwrap().to_string();
    let t = TransferRequest {
        features: vec![TransferItem {
            feature: "nose".into(),
            from: TransferFrom { example: None, preset: Some(preset) },
            shape: true,
            texture: false,
            mode: TransferMode::Measurements,
        }],
        ..Default::default()
    };
    let with_preset = model.transfer(&t).unwrap();
    assert_ne!(with_preset.positions, average.positions);
}

/// Mean luminance of `pixels` (row-major indices) in a face's texture.
fn mean_luminance(face: &facesynth::synth::Face, pixels: &[usize]) -> f64 {
    let c = face.texture.as_raw();
    pixels.iter().map(|&p| 0.3 * c[3 * p] as f64 + 0.59 * c[3 * p + 1] as f64 + 0.11 * c[3 * p + 2] as f64).sum::<f64>()
        / pixels.len() as f64
}

/// The skin around the features (a band of pixels just outside every feature's region and
/// blend rings), and the features' regions.
fn skin_around_the_features(model: &Model) -> (Vec<usize>, Vec<usize>) {
    use facesynth::texture::{HEIGHT, WIDTH};
    let mut covered = vec![false; WIDTH * HEIGHT];
    let mut regions = Vec::new();
    for feature in ["eyes", "nose", "mouth", "chin"] {
        for &p in model.texture_pixels(feature).unwrap() {
            covered[p as usize] = true;
            regions.push(p as usize);
        }
        for &p in model.texture_blend_zone(feature).unwrap() {
            covered[p as usize] = true;
        }
    }
    let reach = 5i64;
    let band = (0..WIDTH * HEIGHT)
        .filter(|&p| !covered[p])
        .filter(|&p| {
            let (x, y) = ((p % WIDTH) as i64, (p / WIDTH) as i64);
            (-reach..=reach).any(|dy| {
                (-reach..=reach).any(|dx| {
                    let (nx, ny) = (x + dx, y + dy);
                    (0..WIDTH as i64).contains(&nx)
                        && (0..HEIGHT as i64).contains(&ny)
                        && covered[(ny * WIDTH as i64 + nx) as usize]
                })
            })
        })
        .collect();
    (band, regions)
}

/// Asked for dark (or white) skin on every feature, the whole head's skin follows, not
/// the features alone (which left a dark mask on a pale head); the cap keeps its colour;
/// other texture attributes still change their feature alone (the mustache above).
#[test]
fn skin_colour_on_every_feature_colours_the_whole_head() {
    let model = model();
    let (band, regions) = skin_around_the_features(&model);
    let everywhere = |skin: &[(&str, f64)], base: Option<&str>| {
        let features: serde_json::Map<String, serde_json::Value> = ["eyes", "nose", "mouth", "chin"]
            .iter()
            .map(|f| {
                let texture: serde_json::Map<String, serde_json::Value> =
                    skin.iter().map(|(kind, value)| (format!("{f}_skin_{kind}"), json!(value))).collect();
                (f.to_string(), json!({"texture": texture}))
            })
            .collect();
        let mut body = json!({"features": features});
        if let Some(base) = base {
            body["base"] = json!(base);
        }
        model.synthesize(&request(body)).unwrap()
    };
    // The crown, below the black margin above the head: the cap on every example.
    let cap_rows: Vec<usize> = (12 * facesynth::texture::WIDTH..40 * facesynth::texture::WIDTH).collect();
    // The largest change of a colour channel, and the pixel (x, y) where it is.
    let largest_change = |a: &facesynth::synth::Face, b: &facesynth::synth::Face, pixels: &[usize]| {
        let (a, b) = (a.texture.as_raw(), b.texture.as_raw());
        let (change, p) = pixels
            .iter()
            .flat_map(|&p| (0..3).map(move |c| ((a[3 * p + c] as i32 - b[3 * p + c] as i32).abs(), p)))
            .max()
            .unwrap();
        (change, (p % facesynth::texture::WIDTH, p / facesynth::texture::WIDTH))
    };

    // The features' skin changed by at least `least` in luminance (either way), the skin
    // around them by at least 60 % of that, the same way; the crown's cap not at all.
    let follows = |name: &str, before: &facesynth::synth::Face, after: &facesynth::synth::Face, least: f64| {
        let change = |pixels: &[usize]| mean_luminance(after, pixels) - mean_luminance(before, pixels);
        let (features, around) = (change(&regions), change(&band));
        assert!(features.abs() > least, "{name}: the features' skin changed by {features:.1} only");
        assert!(
            around / features > 0.6,
            "{name}: the skin around the features changed by {around:.1}, the features by {features:.1}"
        );
        let (change, at) = largest_change(before, after, &cap_rows);
        assert!(change <= 1, "{name}: the crown's cap changed colour by {change} at {at:?}");
    };
    let average = model.synthesize(&SynthesizeRequest::default()).unwrap();
    follows("the average made dark", &average, &everywhere(&[("dark", 0.9)], None), 20.0);

    // A feature edited for another attribute beside a skin colour given elsewhere moves
    // with the head: a darker lip on the darker head, not on the old skin.
    let lips = |eyes: serde_json::Value| {
        let mut features = json!({"mouth": {"texture": {"mouth_lip_dark": 0.8}}});
        if !eyes.is_null() {
            features["eyes"] = eyes;
        }
        model.synthesize(&request(json!({"features": features}))).unwrap()
    };
    let (lips_alone, lips_and_eyes) =
        (lips(serde_json::Value::Null), lips(json!({"texture": {"eyes_skin_dark": 0.9}})));
    let mouth: Vec<usize> = model.texture_pixels("mouth").unwrap().iter().map(|&p| p as usize).collect();
    let darker = |pixels: &[usize]| mean_luminance(&lips_alone, pixels) - mean_luminance(&lips_and_eyes, pixels);
    assert!(darker(&band) > 2.0, "dark skin round the eyes moved the head by {:.1} only", darker(&band));
    assert!(
        darker(&mouth) > 0.5 * darker(&band),
        "the edited mouth darkened by {:.1} with the head, the skin round the features by {:.1}",
        darker(&mouth),
        darker(&band)
    );

    // The darkest-skinned example made pale: its own cap stays as it was.
    let darkest = (0..model.example_ids().len())
        .max_by(|&a, &b| {
            let dark = |i: usize| {
                model.example(model.example_ids()[i]).unwrap()["attributes"]["eyes_skin_dark"].as_f64().unwrap()
            };
            dark(a).total_cmp(&dark(b))
        })
        .unwrap();
    let id = model.example_ids()[darkest].to_string();
    let own = model.synthesize(&request(json!({"base": id}))).unwrap();
    let pale = everywhere(&[("dark", 0.05), ("white", 0.95)], Some(&id));
    follows(&format!("{id} made pale"), &own, &pale, 10.0);
}

#[test]
fn editing_an_example_keeps_what_was_not_asked_of_that_person() {
    let model = model();
    // The example with the darkest nose: the population's completion would lighten it.
    let ids: Vec<String> = model.example_ids().iter().map(|s| s.to_string()).collect();
    let attribute = |id: &str, a: &str| model.example(id).unwrap()["attributes"][a].as_f64().unwrap();
    let id =
        ids.iter().max_by(|a, b| attribute(a, "nose_skin_dark").total_cmp(&attribute(b, "nose_skin_dark"))).unwrap();
    let own = model.synthesize(&request(json!({"base": id}))).unwrap();
    let pixels = model.texture_pixels("nose").unwrap();
    let mean_rgb = |face: &facesynth::synth::Face| {
        let raw = face.texture.as_raw();
        let mut sum = [0.0; 3];
        for &p in pixels {
            for (c, s) in sum.iter_mut().enumerate() {
                *s += raw[3 * p as usize + c] as f64;
            }
        }
        sum.map(|s| s / pixels.len() as f64)
    };

    // Its own value asked back changes nothing, shape or texture.
    let redness = attribute(id, "nose_redness");
    let same =
        model.synthesize(&request(json!({"base": id, "features": {"nose": {"texture": {"nose_redness": redness}}}})));
    let same = same.unwrap();
    assert_eq!(same.texture, own.texture, "asking an example's own nose redness repainted its nose");
    let resolved = &same.provenance["resolved"]["features"]["nose"]["attributes"];
    for a in ["nose_skin_dark", "nose_skin_white", "nose_shine"] {
        assert_eq!(resolved[a].as_f64().unwrap(), attribute(id, a), "{a} was not kept");
    }
    let width = model.example(id).unwrap()["measurements"]["nose_width"].as_f64().unwrap();
    let same =
        model.synthesize(&request(json!({"base": id, "features": {"nose": {"measurements": {"nose_width": width}}}})));
    let same = same.unwrap();
    let moved = same.positions.iter().zip(&own.positions).map(|(a, b)| distance(*a, *b)).fold(0.0, f64::max);
    assert!(moved < 0.01, "asking an example's own nose width moved its head by up to {moved:.3} mm");

    // A redder nose stays that person's nose. The population's nose with that redness
    // (what completing the other attributes by their conditional mean would paint) is far
    // lighter than this one; the edit keeps the example's skin, changing it by what the
    // texture map says redness changes.
    let redder = json!({"nose": {"texture": {"nose_redness": (redness + 0.4).min(1.0)}}});
    let red = model.synthesize(&request(json!({"base": id, "features": redder}))).unwrap();
    let population = model.synthesize(&request(json!({"features": redder}))).unwrap();
    assert_ne!(red.texture, own.texture, "the edit changed nothing");
    let luminance = |f: &facesynth::synth::Face| {
        let c = mean_rgb(f);
        0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
    };
    let (before, after, replaced) = (luminance(&own), luminance(&red), luminance(&population));
    assert!(
        (after - before).abs() < 0.5 * (replaced - before).abs(),
        "the nose's luminance went from {before:.1} to {after:.1}; the population's nose is {replaced:.1}"
    );

    // A wider nose: the width is met, and the nose is the example's, widened.
    let range = stat(&model, "nose", "nose_width", "max") - stat(&model, "nose", "nose_width", "min");
    let wider = model
        .synthesize(&request(json!({"base": id, "features": {"nose": {"measurements": {"nose_width": width + 3.0}}}})));
    let wider = wider.unwrap();
    let measured = model.measure_positions(&wider.positions).unwrap();
    let index = MEASUREMENTS.iter().position(|m| m.id == "nose_width").unwrap();
    assert!(
        (measured[index] - (width + 3.0)).abs() < 0.05 * range,
        "asked {:.1}, measured {:.1}",
        width + 3.0,
        measured[index]
    );
    let nose = model.region_vertices(2, "nose").unwrap();
    let mean_moved =
        nose.iter().map(|&v| distance(wider.positions[v as usize], own.positions[v as usize])).sum::<f64>()
            / nose.len() as f64;
    let average_nose =
        model.synthesize(&request(json!({"features": {"nose": {"measurements": {"nose_width": width + 3.0}}}})));
    let replaced = average_nose.unwrap();
    let mean_replaced =
        nose.iter().map(|&v| distance(replaced.positions[v as usize], own.positions[v as usize])).sum::<f64>()
            / nose.len() as f64;
    // (Completing from the population, as the average head does, makes the two the same
    // nose: a ratio of 1. On the fixture it is about 0.7: the width's regression carries
    // the correlated measurements along by the same amounts on either head.)
    assert!(
        mean_moved < 0.8 * mean_replaced,
        "the widened nose moved {mean_moved:.2} mm on average from the example's, the average head's nose of that \
         width is {mean_replaced:.2} mm from it"
    );
}

#[test]
fn measurements_that_contradict_each_other_are_refused_and_what_is_served_can_be_posted_back() {
    let model = model();
    let ids = model.example_ids();
    let (mut refused, mut served) = (0, 0);
    for feature in ["eyes", "nose", "mouth", "chin"] {
        let names: Vec<&str> = MEASUREMENTS.iter().filter(|m| m.feature.name() == feature).map(|m| m.id).collect();
        let column = |id: &str| -> Vec<f64> {
            ids.iter().map(|e| model.example(e).unwrap()["measurements"][id].as_f64().unwrap()).collect()
        };
        let columns: Vec<Vec<f64>> = names.iter().map(|n| column(n)).collect();
        let correlation = |a: &[f64], b: &[f64]| {
            let n = a.len() as f64;
            let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
            let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
            let (va, vb): (f64, f64) =
                (a.iter().map(|x| (x - ma).powi(2)).sum(), b.iter().map(|y| (y - mb).powi(2)).sum());
            cov / (va * vb).sqrt()
        };
        let accepted = |id: &str| {
            let f = model.description()["features"].as_array().unwrap().iter().find(|f| f["id"] == feature).unwrap();
            let m = &f["measurements"].as_array().unwrap().iter().find(|m| m["id"] == id).unwrap()["accepted"];
            (m["min"].as_f64().unwrap(), m["max"].as_f64().unwrap())
        };
        let at = |id: &str, sds: f64| {
            let (mean, sd) = (stat(&model, feature, id, "mean"), stat(&model, feature, id, "sd"));
            let (lo, hi) = accepted(id);
            (mean + sds * sd).clamp(lo, hi)
        };
        for i in 0..names.len() {
            for j in i + 1..names.len() {
                let rho = correlation(&columns[i], &columns[j]);
                if rho.abs() < 0.6 {
                    continue;
                }
                let (a, b) = (names[i], names[j]);
                // Each 3.5 SD out, against their correlation: each within its range.
                let against =
                    json!({"features": {feature: {"measurements": {a: at(a, 3.5), b: at(b, -3.5 * rho.signum())}}}});
                match model.synthesize(&request(against.clone())) {
                    Err(err) => {
                        refused += 1;
                        assert_eq!(err.kind, RequestErrorKind::OutOfRange, "{}", err.detail);
                        assert!(
                            [a, b].iter().any(|id| err.pointer == format!("/features/{feature}/measurements/{id}")),
                            "{}: {}",
                            err.pointer,
                            err.detail
                        );
                        assert!(err.detail.contains(a) && err.detail.contains(b), "{}", err.detail);
                        assert!(err.detail.contains("contradict"), "{}", err.detail);
                        // Drawn at random around them, the feature is served only as drawn
                        // (the draw's own shape passed); a draw that fails cannot be pulled
                        // in towards a completion that is itself refused, and the request is
                        // refused the same way.
                        let mut random = against.clone();
                        random["random"] = json!({"seed": 1});
                        match model.synthesize(&request(random.clone())) {
                            Ok(face) => assert_eq!(
                                face.provenance["resolved"]["features"][feature]["drawn_at"], 1.0,
                                "{random}"
                            ),
                            Err(again) => {
                                assert_eq!((&again.pointer, &again.detail), (&err.pointer, &err.detail), "{random}")
                            }
                        }
                    }
                    Ok(_) => served += 1,
                }
                // With their correlation, the same distances are a face, and everything
                // served can be posted back: every completed value is in its range, and
                // all of them together are accepted.
                let along =
                    json!({"features": {feature: {"measurements": {a: at(a, 3.0), b: at(b, 3.0 * rho.signum())}}}});
                let face =
                    model.synthesize(&request(along.clone())).unwrap_or_else(|e| panic!("{along}: {}", e.detail));
                let resolved = face.provenance["resolved"]["features"][feature]["measurements"].clone();
                for (id, v) in resolved.as_object().unwrap() {
                    let (lo, hi) = accepted(id);
                    let v = v.as_f64().unwrap();
                    assert!((lo..=hi).contains(&v), "{along}: {id} completed to {v}, outside its accepted range");
                }
                let back = json!({"features": {feature: {"measurements": resolved}}});
                model.synthesize(&request(back)).unwrap_or_else(|e| panic!("{along} posted back: {}", e.detail));
            }
        }
    }
    eprintln!("contradicting pairs: {refused} refused, {served} served");
    assert!(refused > 0, "no contradicting pair was refused");
}

#[test]
fn bad_input_is_refused_with_the_field_named() {
    let model = model();
    let mean = stat(&model, "nose", "nose_width", "mean");
    let cases: Vec<(serde_json::Value, RequestErrorKind, &str)> = vec![
        (json!({"features": {"ears": {}}}), RequestErrorKind::InvalidField, "/features/ears"),
        (
            json!({"features": {"nose": {"measurements": {"nose_widht": 30.0}}}}),
            RequestErrorKind::InvalidField,
            "/features/nose/measurements/nose_widht",
        ),
        (
            json!({"features": {"eyes": {"measurements": {"nose_width": 30.0}}}}),
            RequestErrorKind::InvalidField,
            "/features/eyes/measurements/nose_width",
        ),
        (
            json!({"features": {"nose": {"measurements": {"nose_width": 400.0}}}}),
            RequestErrorKind::OutOfRange,
            "/features/nose/measurements/nose_width",
        ),
        (json!({"features": {"nose": {"caricature": 0.0}}}), RequestErrorKind::OutOfRange, "/features/nose/caricature"),
        (
            json!({"features": {"nose": {"caricature": -1.0}}}),
            RequestErrorKind::OutOfRange,
            "/features/nose/caricature",
        ),
        (
            json!({"features": {"nose": {"texture": {"nose_redness": 1.5}}}}),
            RequestErrorKind::OutOfRange,
            "/features/nose/texture/nose_redness",
        ),
        (
            json!({"features": {"nose": {"measurements": {"nose_width": mean}, "normalized": {"nose_width": 0.9}}}}),
            RequestErrorKind::InvalidField,
            "/features/nose/normalized/nose_width",
        ),
        (json!({"base": "S999"}), RequestErrorKind::NotFound, "/base"),
        (
            json!({"random": {"seed": 1, "features": ["nose", "ear"]}}),
            RequestErrorKind::InvalidField,
            "/random/features/1",
        ),
        (json!({"output": {"level": 3}}), RequestErrorKind::OutOfRange, "/output/level"),
    ];
    for (body, kind, pointer) in cases {
        let err = model.synthesize(&request(body.clone())).err().unwrap_or_else(|| panic!("{body} was accepted"));
        assert_eq!((err.kind, err.pointer.as_str()), (kind, pointer), "{body}: {}", err.detail);
        assert!(!err.detail.is_empty());
    }
    // A name in the wrong place is named for what it is, and where it belongs.
    for (body, says) in [
        (json!({"features": {"eyes": {"measurements": {"nose_width": 30.0}}}}), "a measurement of the nose"),
        (json!({"features": {"nose": {"texture": {"eyes_wrinkles": 0.5}}}}), "a texture attribute of the eyes"),
        (
            json!({"features": {"nose": {"measurements": {"nose_redness": 0.5}}}}),
            "a texture attribute of the nose: give it under /features/nose/texture, not `measurements`",
        ),
        (
            json!({"features": {"nose": {"normalized": {"nose_redness": 0.5}}}}),
            "under /features/nose/texture, not `normalized`",
        ),
        (
            json!({"features": {"nose": {"texture": {"nose_width": 30.0}}}}),
            "a measurement of the nose: give it under /features/nose/measurements (or normalized), not `texture`",
        ),
    ] {
        let err = model.synthesize(&request(body.clone())).err().unwrap_or_else(|| panic!("{body} was accepted"));
        assert_eq!(err.kind, RequestErrorKind::InvalidField, "{body}");
        assert!(err.detail.contains(says), "{body}: {}", err.detail);
    }
    // Non-finite numbers cannot come through JSON but can through the library.
    let mut r = SynthesizeRequest::default();
    for v in [f64::NAN, f64::INFINITY] {
        let mut f = FeatureRequest::default();
        f.measurements.insert("nose_width".into(), v);
        r.features.insert("nose".into(), f);
        let err = model.synthesize(&r).err().unwrap();
        assert_eq!(err.kind, RequestErrorKind::OutOfRange);
        assert_eq!(err.pointer, "/features/nose/measurements/nose_width");
    }
    // Transfer: an unknown example is a 404-kind error at its pointer; a preset of
    // another feature is refused.
    let t = |from: TransferFrom, feature: &str| TransferRequest {
        features: vec![TransferItem {
            feature: feature.into(),
            from,
            shape: true,
            texture: true,
            mode: TransferMode::Exact,
        }],
        ..Default::default()
    };
    let e = model.transfer(&t(TransferFrom { example: Some("nobody".into()), preset: None }, "nose")).err().unwrap();
    assert_eq!((e.kind, e.pointer.as_str()), (RequestErrorKind::NotFound, "/features/0/from/example"));
    let e = model.transfer(&t(TransferFrom { example: None, preset: Some("eyes-1".into()) }, "nose")).err().unwrap();
    assert_eq!((e.kind, e.pointer.as_str()), (RequestErrorKind::InvalidField, "/features/0/from/preset"));
    let e = model.transfer(&t(TransferFrom::default(), "nose")).err().unwrap();
    assert_eq!(e.pointer, "/features/0/from");
}

#[test]
fn the_bundle_is_deterministic_and_damage_is_refused() {
    let fx = fixture();
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("again.facesynth");
    run(&["build", "--count", "24", "--seed", "5", "--out", again.to_str().unwrap()]);
    assert!(std::fs::read(&fx.bundle).unwrap() == std::fs::read(&again).unwrap(), "same inputs, different bundle");
    // Truncated and corrupted copies are refused at open with a clear message.
    let bytes = std::fs::read(&again).unwrap();
    let cut = dir.path().join("cut.facesynth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = Model::open(&cut).err().unwrap().to_string();
    assert!(err.contains("truncated"), "{err}");
    let mut flipped = bytes.clone();
    let at = bytes.len() - 1000;
    flipped[at] ^= 0x40;
    let bad = dir.path().join("bad.facesynth");
    std::fs::write(&bad, &flipped).unwrap();
    let err = Model::open(&bad).err().unwrap().to_string();
    assert!(err.contains("corrupt"), "{err}");
    // `inspect` prints the summary.
    let out =
        Command::new(env!("CARGO_BIN_EXE_facesynth")).args(["inspect", again.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("24") && text.contains("nose") && text.contains("preset"), "{text}");
}

/// Requests that ask for the same face in different words (explicit defaults, a list in
/// another order) give the same face, and record the same canonical request in the
/// provenance, so the .glb and its ETag are the same too.
#[test]
fn requests_for_the_same_face_in_other_words_give_the_same_face_and_provenance() {
    let model = model();
    let synthesized = |body: serde_json::Value| model.synthesize(&request(body)).unwrap();
    let same = |a: serde_json::Value, b: serde_json::Value| {
        let (fa, fb) = (synthesized(a.clone()), synthesized(b.clone()));
        assert_eq!(fa.positions, fb.positions, "{a} and {b}: the meshes differ");
        assert_eq!(fa.texture, fb.texture, "{a} and {b}: the textures differ");
        assert_eq!(fa.provenance, fb.provenance, "{a} and {b}: the provenance differs");
    };
    let nose = json!({"measurements": {"nose_width": 38.0}});
    same(
        json!({"features": {"nose": nose}}),
        json!({"features": {"nose": {"measurements": {"nose_width": 38}, "caricature": 1}, "eyes": {}}}),
    );
    same(json!({}), json!({"random": {"seed": 3, "features": []}}));
    same(
        json!({"random": {"seed": 3}}),
        json!({"random": {"seed": 3, "features": ["nose", "chin", "eyes", "mouth", "chin"]}}),
    );
    same(
        json!({"random": {"seed": 3, "features": ["nose", "eyes"]}}),
        json!({"random": {"seed": 3, "features": ["eyes", "nose", "nose"]}}),
    );
    // A random feature with every measurement given: nothing of it is drawn.
    let all_nose: serde_json::Map<String, serde_json::Value> = facesynth::anthropometry::MEASUREMENTS
        .iter()
        .filter(|m| m.feature == facesynth::fit::generic::Region::Nose)
        .map(|m| (m.id.to_string(), json!(stat(&model, "nose", m.id, "mean"))))
        .collect();
    let nose_given = json!({"nose": {"measurements": all_nose}});
    same(
        json!({"features": nose_given, "random": {"seed": 3, "features": ["mouth"]}}),
        json!({"features": nose_given, "random": {"seed": 3, "features": ["nose", "mouth"]}}),
    );
    same(json!({"features": nose_given}), json!({"features": nose_given, "random": {"seed": 3, "features": ["nose"]}}));
    // …and a different face is a different face.
    assert_ne!(
        synthesized(json!({"random": {"seed": 3, "features": ["nose"]}})).positions,
        synthesized(json!({"random": {"seed": 3}})).positions
    );

    let transfer = |items: serde_json::Value| {
        model.transfer(&serde_json::from_value::<TransferRequest>(json!({"features": items})).unwrap()).unwrap()
    };
    let nose_from = json!({"feature": "nose", "from": {"example": "S003"}});
    let eyes_from = json!({"feature": "eyes", "from": {"example": "S007"}, "mode": "exact"});
    let (a, b) = (transfer(json!([nose_from, eyes_from])), transfer(json!([eyes_from, nose_from])));
    assert_eq!(a.positions, b.positions);
    assert_eq!(a.texture, b.texture);
    assert_eq!(a.provenance, b.provenance);
}
