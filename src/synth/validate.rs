//! `facesynth validate`: the paper's cross-validation (§8, Table 4) and a control-accuracy
//! table, written as Markdown, with a contact sheet of synthesized faces.
//!
//! Cross-validation: ten examples, evenly spread over the ids, are left out; the model is
//! rebuilt from the others; each left-out example's own 52 measurements and 30 attributes
//! are fed to the average head, and the synthesized feature regions are compared with the
//! example's (vertex to corresponding vertex; pixel to pixel, Euclidean RGB).
//!
//! Control accuracy: on the full model, every measurement in turn is asked at its 10th and
//! 90th population percentile (the rest completed), the synthesized head is re-measured,
//! and the error is reported as a fraction of the measurement's population range, with
//! and without the correction step.

use std::fmt::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use image::RgbImage;
use serde_json::{json, Value};

use crate::anthropometry::MEASUREMENTS;
use crate::fit::generic::{GenericModel, Region};
use crate::mesh::Hierarchy;
use crate::population::paint::ATTRIBUTES;
use crate::stats::ControlFit;
use crate::synth::compile::{load_examples, write_bundle, Example, LEVELS};
use crate::synth::{Face, Model, SynthesizeRequest, TransferRequest};
use crate::texture::{HEIGHT, WIDTH};

/// Table 4 of the paper: (average max, mean, RMS) shape error in mm, then texture error.
const PAPER_SHAPE: [[f64; 3]; 4] = [[3.85, 1.37, 1.93], [3.55, 1.62, 2.23], [6.58, 2.04, 2.84], [4.46, 2.57, 3.62]];
const PAPER_TEXTURE: [[f64; 3]; 4] = [[18.3, 7.8, 10.6], [15.9, 7.2, 10.1], [23.5, 11.7, 15.8], [25.7, 9.4, 13.1]];
/// Table 3 of the paper: shape and texture eigenmodes.
const PAPER_MODES: [(usize, usize); 4] = [(23, 32), (26, 21), (20, 26), (18, 17)];
/// Measurements of two features asked together where one reaches into the other's
/// region: the nasolabial angle ends on the mouth's labrale superius and the upper lip's
/// inclination starts at the nose's subnasale; the lower lip's measurements end on the
/// chin's sublabiale and pogonion.
const ACROSS_FEATURES: [(&str, &str); 3] = [
    ("nasolabial_angle", "upper_lip_inclination"),
    ("cutaneous_lower_lip_height", "chin_height"),
    ("labiomental_angle", "chin_height"),
];
/// The control-accuracy tolerance, as a fraction of the population range.
const TOLERANCE: f64 = 0.05;

pub struct ValidateOptions {
    pub population: PathBuf,
    pub fits: PathBuf,
    pub generic: PathBuf,
    /// How many examples the cross-validation leaves out.
    pub excluded: usize,
    /// Scratch folder for the two bundles.
    pub work: PathBuf,
    pub sheet: Option<PathBuf>,
}

/// Another feature's measurement changed by an edit: its id and the change as a
/// percentage of its range ("0.0 %" alone when nothing moved by a visible amount).
fn shown_change((k, fraction): (usize, f64)) -> String {
    if fraction < 0.0005 {
        "0.0 %".to_string()
    } else {
        format!("`{}` {:.1} %", MEASUREMENTS[k].id, 100.0 * fraction)
    }
}

/// (max, mean, RMS) of a set of errors.
fn summary(errors: &[f64]) -> [f64; 3] {
    let n = errors.len().max(1) as f64;
    [
        errors.iter().copied().fold(0.0, f64::max),
        errors.iter().sum::<f64>() / n,
        (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
    ]
}

fn diagonal(positions: &[[f32; 3]]) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c] as f64);
            hi[c] = hi[c].max(p[c] as f64);
        }
    }
    ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt()
}

/// The request that feeds an example's every measurement and attribute to the average.
fn request_for(measured: &[f64], attributes: &[f64]) -> SynthesizeRequest {
    let mut features = serde_json::Map::new();
    for region in Region::FEATURES {
        let m: serde_json::Map<String, Value> = MEASUREMENTS
            .iter()
            .enumerate()
            .filter(|(_, d)| d.feature == region)
            .map(|(j, d)| (d.id.to_string(), json!(measured[j])))
            .collect();
        let t: serde_json::Map<String, Value> = ATTRIBUTES
            .iter()
            .enumerate()
            .filter(|(_, a)| a.feature.name() == region.name())
            .map(|(j, a)| (a.id.to_string(), json!(attributes[j])))
            .collect();
        features.insert(region.name().into(), json!({"measurements": m, "texture": t}));
    }
    serde_json::from_value(json!({ "features": features })).expect("a valid request")
}

pub fn validate(opts: &ValidateOptions, progress: &mut dyn FnMut(&str)) -> Result<String> {
    std::fs::create_dir_all(&opts.work).with_context(|| format!("creating {}", opts.work.display()))?;
    let generic = GenericModel::load(&opts.generic)?;
    let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, LEVELS);
    progress("reading the examples");
    let all = load_examples(&opts.population, &opts.fits, &[])?;
    let m = all.len();
    anyhow::ensure!(opts.excluded >= 1 && m >= opts.excluded + 10, "{m} examples cannot leave {} out", opts.excluded);
    let left_out: Vec<usize> = (0..opts.excluded).map(|i| (2 * i + 1) * m / (2 * opts.excluded)).collect();
    let test: Vec<&Example> = left_out.iter().map(|&i| &all[i]).collect();
    let train: Vec<Example> =
        all.iter().enumerate().filter(|(i, _)| !left_out.contains(i)).map(|(_, e)| e.clone()).collect();
    progress(&format!("building the model without {} examples", test.len()));
    let cv_path = opts.work.join("cross-validation.facesynth");
    write_bundle(
        &generic,
        &train,
        json!({"cross_validation": "training set"}),
        ControlFit::Smoothed,
        &cv_path,
        progress,
    )?;
    progress("building it again with the paper's exact control maps");
    let paper_path = opts.work.join("cross-validation-paper.facesynth");
    write_bundle(
        &generic,
        &train,
        json!({"cross_validation": "training set"}),
        ControlFit::Paper,
        &paper_path,
        progress,
    )?;
    drop(train);
    let mut cv = Model::open(&cv_path)?;
    let mut paper = Model::open(&paper_path)?;
    // Both without the correction step, which is reported beside them.
    cv.set_correction(false);
    paper.set_correction(false);

    progress("synthesizing the left-out examples");
    // The baseline: the average head itself, before any control is applied.
    let average_head = cv.synthesize(&SynthesizeRequest::default()).map_err(|err| anyhow::anyhow!("{err}"))?;
    let mut baseline_shape_rows = vec![Vec::new(); 4];
    let mut baseline_texture_rows = vec![Vec::new(); 4];
    let mut shape_rows = vec![Vec::new(); 4];
    let mut texture_rows = vec![Vec::new(); 4];
    let mut corrected_rows = vec![Vec::new(); 4];
    let mut paper_shape_rows = vec![Vec::new(); 4];
    let mut paper_texture_rows = vec![Vec::new(); 4];
    let mut diagonals = Vec::new();
    for e in &test {
        let measured = crate::synth::measure(&generic, &hierarchy, &e.positions)?;
        let ask = request_for(&measured, &e.attributes);
        let face = cv.synthesize(&ask).map_err(|err| anyhow::anyhow!("{err}"))?;
        cv.set_correction(true);
        let corrected = cv.synthesize(&ask).map_err(|err| anyhow::anyhow!("{err}"))?;
        cv.set_correction(false);
        let exact = paper.synthesize(&ask).map_err(|err| anyhow::anyhow!("{err}"))?;
        // Vertex to corresponding vertex over a feature region.
        let shape_errors = |face: &Face, region: Region| -> Vec<f64> {
            cv.region_vertices(2, region.name())
                .expect("a feature")
                .iter()
                .map(|&v| {
                    let (p, q) = (face.positions[v as usize], e.positions[v as usize]);
                    ((p[0] as f64 - q.x).powi(2) + (p[1] as f64 - q.y).powi(2) + (p[2] as f64 - q.z).powi(2)).sqrt()
                })
                .collect()
        };
        diagonals.push(diagonal(&face.positions));
        let texture_errors = |face: &Face, region: Region| -> Vec<f64> {
            let (a, b) = (face.texture.as_raw(), e.texture.as_raw());
            cv.texture_pixels(region.name())
                .expect("a feature")
                .iter()
                .map(|&p| {
                    let p = 3 * p as usize;
                    (0..3).map(|c| (a[p + c] as f64 - b[p + c] as f64).powi(2)).sum::<f64>().sqrt()
                })
                .collect()
        };
        for (fi, region) in Region::FEATURES.iter().enumerate() {
            corrected_rows[fi].push(summary(&shape_errors(&corrected, *region)));
            shape_rows[fi].push(summary(&shape_errors(&face, *region)));
            texture_rows[fi].push(summary(&texture_errors(&face, *region)));
            paper_shape_rows[fi].push(summary(&shape_errors(&exact, *region)));
            paper_texture_rows[fi].push(summary(&texture_errors(&exact, *region)));
            baseline_shape_rows[fi].push(summary(&shape_errors(&average_head, *region)));
            baseline_texture_rows[fi].push(summary(&texture_errors(&average_head, *region)));
        }
    }
    let average = |rows: &[[f64; 3]], k: usize| rows.iter().map(|r| r[k]).sum::<f64>() / rows.len() as f64;
    let diag = diagonals.iter().sum::<f64>() / diagonals.len() as f64;
    drop(cv);
    drop(paper);

    progress("building the full model for the control accuracy");
    let full_path = opts.work.join("full.facesynth");
    write_bundle(&generic, &all, json!({"validation": "all examples"}), ControlFit::Smoothed, &full_path, progress)?;
    let mut full = Model::open(&full_path)?;
    progress("control accuracy (52 measurements × P10, P90, with and without correction)");
    let statistics = MEASUREMENTS
        .iter()
        .map(|def| {
            full.description()["features"]
                .as_array()
                .and_then(|fs| fs.iter().find(|f| f["id"] == def.feature.name()))
                .and_then(|f| f["measurements"].as_array())
                .and_then(|ms| ms.iter().find(|x| x["id"] == def.id))
                .cloned()
                .with_context(|| format!("measurement {} missing from the manifest", def.id))
        })
        .collect::<Result<Vec<Value>>>()?;
    let num = |j: usize, k: &str| statistics[j][k].as_f64().unwrap_or(f64::NAN);
    let ranges: Vec<f64> = (0..MEASUREMENTS.len()).map(|j| num(j, "max") - num(j, "min")).collect();
    let on_average = full.measure_positions(
        &full.synthesize(&SynthesizeRequest::default()).map_err(|err| anyhow::anyhow!("{err}"))?.positions,
    )?;
    let mut accuracy = Vec::new();
    // Per measurement and end, with the correction step: the other features' measurement
    // that the edit changed most (a blend runs on over a nearby feature's border), and by
    // how much, as a fraction of its range.
    let mut drift = Vec::new();
    for (j, def) in MEASUREMENTS.iter().enumerate() {
        let feature = def.feature.name();
        let range = ranges[j];
        let mut errors = [[0.0; 2]; 2];
        let mut changed = [(j, 0.0); 2];
        for (end, target) in [num(j, "p10"), num(j, "p90")].into_iter().enumerate() {
            for (c, on) in [false, true].into_iter().enumerate() {
                full.set_correction(on);
                let r: SynthesizeRequest =
                    serde_json::from_value(json!({"features": {feature: {"measurements": {def.id: target}}}}))?;
                let face = full.synthesize(&r).map_err(|err| anyhow::anyhow!("{err}"))?;
                let got = full.measure_positions(&face.positions)?;
                errors[c][end] = (got[j] - target).abs() / range;
                if on {
                    changed[end] = (0..MEASUREMENTS.len())
                        .filter(|&k| MEASUREMENTS[k].feature != def.feature)
                        .map(|k| (k, (got[k] - on_average[k]).abs() / ranges[k]))
                        .fold((j, 0.0), |a, b| if b.1 > a.1 { b } else { a });
                }
            }
        }
        full.set_correction(true);
        accuracy.push((def, range, num(j, "p10"), num(j, "p90"), errors));
        drift.push(changed);
    }

    progress("control accuracy across features (pairs asked together, with correction)");
    full.set_correction(true);
    let mut pairs = Vec::new();
    for (a, b) in ACROSS_FEATURES {
        let find = |id: &str| {
            accuracy
                .iter()
                .position(|x| x.0.id == id)
                .with_context(|| format!("no measurement {id}"))
                .map(|j| (j, &accuracy[j]))
        };
        let ((ja, ma), (jb, mb)) = (find(a)?, find(b)?);
        for end in 0..2 {
            // Both at P10, then both at P90.
            let (ta, tb) = if end == 0 { (ma.2, mb.2) } else { (ma.3, mb.3) };
            let mut features = serde_json::Map::new();
            for (def, t) in [(ma.0, ta), (mb.0, tb)] {
                let entry = features.entry(def.feature.name()).or_insert_with(|| json!({"measurements": {}}));
                entry["measurements"][def.id] = json!(t);
            }
            let r: SynthesizeRequest = serde_json::from_value(json!({ "features": features }))?;
            let face = full.synthesize(&r).map_err(|err| anyhow::anyhow!("{err}"))?;
            let got = full.measure_positions(&face.positions)?;
            pairs.push((a, b, end, (got[ja] - ta).abs() / ma.1, (got[jb] - tb).abs() / mb.1));
        }
    }

    if let Some(sheet) = &opts.sheet {
        progress("rendering the contact sheet");
        contact_sheet(&full)?.save(sheet).with_context(|| format!("writing {}", sheet.display()))?;
    }

    let mut md = String::new();
    let _ = writeln!(md, "# Validation\n");
    let _ = writeln!(
        md,
        "Made by `facesynth validate --population {} --fits {}` on {m} fitted examples.\n",
        opts.population.display(),
        opts.fits.display()
    );
    let _ = writeln!(md, "## Cross-validation (paper §8, Table 4)\n");
    let ids: Vec<&str> = test.iter().map(|e| e.id.as_str()).collect();
    let _ = writeln!(
        md,
        "Left out: {} ({} examples); model rebuilt from the other {}. Each left-out example's 52 measurements and \
         30 attributes were fed to the average head; errors are over each feature region at level 2 (vertex to \
         corresponding vertex) and over its texture pixels (Euclidean RGB, 0–255), averaged over the left-out \
         examples. Percentages are of the output head's bounding-box diagonal ({diag:.0} mm). facesynth's control \
         maps are smoothed (an affine part and a ridge chosen by leave-one-out error, `stats::control_map`); the \
         paper's exact interpolation is shown beside them on the same training set, as is the correction step, \
         which pulls the specified measurements onto their targets.\n",
        ids.join(", "),
        ids.len(),
        m - ids.len()
    );
    let _ = writeln!(md, "| | | Eyes | Nose | Mouth | Chin |\n|---|---|---|---|---|---|");
    for (k, name) in ["max", "mean", "RMS"].iter().enumerate() {
        let ours: Vec<String> = (0..4)
            .map(|fi| {
                let v = average(&shape_rows[fi], k);
                format!("{v:.2} ({:.2} %)", 100.0 * v / diag)
            })
            .collect();
        let paper: Vec<String> = (0..4).map(|fi| format!("{:.2}", PAPER_SHAPE[fi][k])).collect();
        let corrected: Vec<String> = (0..4).map(|fi| format!("{:.2}", average(&corrected_rows[fi], k))).collect();
        let exact: Vec<String> = (0..4).map(|fi| format!("{:.2}", average(&paper_shape_rows[fi], k))).collect();
        let _ =
            writeln!(md, "| shape, average {name} (mm) | facesynth (smoothed control maps) | {} |", ours.join(" | "));
        let _ = writeln!(md, "| | facesynth with the paper's exact RBF | {} |", exact.join(" | "));
        let baseline: Vec<String> = (0..4).map(|fi| format!("{:.2}", average(&baseline_shape_rows[fi], k))).collect();
        let _ = writeln!(md, "| | facesynth with the correction step | {} |", corrected.join(" | "));
        let _ = writeln!(md, "| | the average head alone (baseline) | {} |", baseline.join(" | "));
        let _ = writeln!(md, "| | paper | {} |", paper.join(" | "));
    }
    for (k, name) in ["max", "mean", "RMS"].iter().enumerate() {
        let ours: Vec<String> = (0..4).map(|fi| format!("{:.1}", average(&texture_rows[fi], k))).collect();
        let paper: Vec<String> = (0..4).map(|fi| format!("{:.1}", PAPER_TEXTURE[fi][k])).collect();
        let baseline: Vec<String> = (0..4).map(|fi| format!("{:.1}", average(&baseline_texture_rows[fi], k))).collect();
        let exact: Vec<String> = (0..4).map(|fi| format!("{:.1}", average(&paper_texture_rows[fi], k))).collect();
        let _ = writeln!(md, "| texture, average {name} | facesynth (smoothed control maps) | {} |", ours.join(" | "));
        let _ = writeln!(md, "| | facesynth with the paper's exact RBF | {} |", exact.join(" | "));
        let _ = writeln!(md, "| | the average head alone (baseline) | {} |", baseline.join(" | "));
        let _ = writeln!(md, "| | paper | {} |", paper.join(" | "));
    }
    let misses: Vec<String> = (0..4)
        .flat_map(|fi| {
            let name = Region::FEATURES[fi].name();
            let mut v = Vec::new();
            if average(&shape_rows[fi], 1) > PAPER_SHAPE[fi][1] {
                v.push(format!("{name} shape"));
            }
            if average(&texture_rows[fi], 1) > PAPER_TEXTURE[fi][1] {
                v.push(format!("{name} texture"));
            }
            v
        })
        .collect();
    let _ = writeln!(
        md,
        "\nMean errors above the paper's: {}.\n",
        if misses.is_empty() { "none".to_string() } else { misses.join(", ") }
    );
    let _ = writeln!(md, "## Eigenmodes kept (98 % of the variance; for texture at least one per attribute) beside the paper's Table 3\n");
    let _ = writeln!(
        md,
        "| | shape (facesynth) | shape (paper) | texture (facesynth) | texture (paper) |\n|---|---|---|---|---|"
    );
    for (fi, (name, s, t)) in full.modes().into_iter().enumerate() {
        let _ = writeln!(md, "| {name} | {s} | {} | {t} | {} |", PAPER_MODES[fi].0, PAPER_MODES[fi].1);
    }
    let _ = writeln!(md, "\n## Control accuracy\n");
    let worst_drift = drift
        .iter()
        .zip(&accuracy)
        .flat_map(|(changed, a)| [(changed[0], a.0.id, "P10"), (changed[1], a.0.id, "P90")])
        .fold(((0, 0.0), "", ""), |w, c| if c.0 .1 > w.0 .1 { c } else { w });
    let within = |c: usize| accuracy.iter().filter(|a| a.4[c][0] <= TOLERANCE && a.4[c][1] <= TOLERANCE).count();
    let _ = writeln!(
        md,
        "Each measurement asked alone at its 10th and 90th population percentile on the average head, the rest \
         completed by their conditional mean; the synthesized head re-measured. Error = |measured − asked| as a \
         percentage of the population range (max − min). Within {:.0} % at both ends: **{} of {}** with the control maps alone, \
         **{} of {}** with the correction step.\n\nThe edited feature's change fades over at least {} mm, over a \
         nearby feature's border and its landmarks there where that is nearer (the nose's root is ~5 mm from \
         the eyes), so an edit may change a measurement of a feature left as it was. The last column gives the \
         other features' measurement that changed most from the average head's (corrected head), as a \
         percentage of its range. The largest: {} (`{}` asked at its {}).\n",
        TOLERANCE * 100.0,
        within(0),
        accuracy.len(),
        within(1),
        accuracy.len(),
        crate::blend::SHAPE_MIN_SPAN_MM,
        shown_change(worst_drift.0),
        worst_drift.1,
        worst_drift.2,
    );
    let _ = writeln!(md, "| measurement | feature | range | P10 → error maps alone / corrected | P90 → error maps alone / corrected | another feature's largest change, P10 / P90 |\n|---|---|---|---|---|---|");
    for ((def, range, p10, p90, e), changed) in accuracy.iter().zip(&drift) {
        let unit = def.unit.symbol();
        let mark = |a: f64, b: f64| if a.max(b) <= TOLERANCE { "" } else { " ✗" };
        let _ = writeln!(
            md,
            "| `{}` | {} | {range:.1} {unit} | {p10:.1} → {:.1} % / {:.1} %{} | {p90:.1} → {:.1} % / {:.1} %{} | {} / {} |",
            def.id,
            def.feature.name(),
            100.0 * e[0][0],
            100.0 * e[1][0],
            mark(e[1][0], 0.0),
            100.0 * e[0][1],
            100.0 * e[1][1],
            mark(e[1][1], 0.0),
            shown_change(changed[0]),
            shown_change(changed[1]),
        );
    }
    let _ = writeln!(
        md,
        "\n### Measurements of two features asked together\n\nPairs where one measurement reaches into the other \
         feature's region, both asked at their 10th (or both at their 90th) percentile, with the correction step \
         (it solves for both features' coefficients at once, with each measurement's derivatives by the other \
         feature's modes too).\n\n| measurements | percentile | error of the first | error of the second |\n|---|---|---|---|"
    );
    for (a, b, end, ea, eb) in &pairs {
        let _ = writeln!(
            md,
            "| `{a}` + `{b}` | {} | {:.1} % | {:.1} % |",
            if *end == 0 { "P10" } else { "P90" },
            100.0 * ea,
            100.0 * eb
        );
    }
    if opts.sheet.is_some() {
        let _ = writeln!(md, "\n## Contact sheet\n\n![synthesized faces](synthesis.png)\n\n{SHEET_CAPTION}");
    }
    Ok(md)
}

const SHEET_CAPTION: &str = "Row by row, each tile front and profile: the average head; nose width at P10 and P90; \
mouth width at P10 and P90; soft-tissue chin prominence at P10 and P90; intercanthal width at P10 and P90; the \
nasolabial angle with the upper lip's inclination, both at P10 and both at P90, and the labiomental angle with the \
chin's height, both at P90 (measurements that reach into each other's feature, corrected jointly); three \
random faces (seeds 1, 2, 3); example 1 and its caricature (η = 1.8 on every feature); the average head with \
example 2's nose transferred exactly (shape and texture).";

/// A request asking each (feature, measurement) at the population's `key` percentile.
fn percentile_request(model: &Model, asked: &[(&str, &str)], key: &str) -> Result<SynthesizeRequest> {
    let mut features = serde_json::Map::new();
    for &(feature, id) in asked {
        let value = model.description()["features"]
            .as_array()
            .and_then(|fs| fs.iter().find(|f| f["id"] == feature))
            .and_then(|f| f["measurements"].as_array())
            .and_then(|ms| ms.iter().find(|x| x["id"] == id))
            .and_then(|x| x[key].as_f64())
            .with_context(|| format!("no {key} of {id}"))?;
        features.insert(feature.into(), json!({"measurements": {id: value}}));
    }
    Ok(serde_json::from_value(json!({ "features": features }))?)
}

/// The faces of docs/synthesis.png (see [`SHEET_CAPTION`]).
fn contact_sheet(model: &Model) -> Result<RgbImage> {
    let err = |e: crate::synth::RequestError| anyhow::anyhow!("{e}");
    let mut faces: Vec<Face> = vec![model.synthesize(&SynthesizeRequest::default()).map_err(err)?];
    for (feature, id) in
        [("nose", "nose_width"), ("mouth", "mouth_width"), ("chin", "chin_prominence"), ("eyes", "intercanthal_width")]
    {
        for key in ["p10", "p90"] {
            let r = percentile_request(model, &[(feature, id)], key)?;
            faces.push(model.synthesize(&r).map_err(err)?);
        }
    }
    let coupled = [
        (&[("nose", "nasolabial_angle"), ("mouth", "upper_lip_inclination")][..], "p10"),
        (&[("nose", "nasolabial_angle"), ("mouth", "upper_lip_inclination")][..], "p90"),
        (&[("mouth", "labiomental_angle"), ("chin", "chin_height")][..], "p90"),
    ];
    for (asked, key) in coupled {
        faces.push(model.synthesize(&percentile_request(model, asked, key)?).map_err(err)?);
    }
    for seed in 1..=3 {
        let r: SynthesizeRequest = serde_json::from_value(json!({"random": {"seed": seed}}))?;
        faces.push(model.synthesize(&r).map_err(err)?);
    }
    let ids = model.example_ids();
    let (first, second) = (ids[0].to_string(), ids[1].to_string());
    faces.push(model.synthesize(&serde_json::from_value(json!({"base": first}))?).map_err(err)?);
    let all: serde_json::Map<String, Value> =
        Region::FEATURES.iter().map(|r| (r.name().to_string(), json!({"caricature": 1.8}))).collect();
    faces.push(model.synthesize(&serde_json::from_value(json!({"base": first, "features": all}))?).map_err(err)?);
    let t: TransferRequest = serde_json::from_value(json!({"features": [
        {"feature": "nose", "from": {"example": second}, "mode": "exact"}]}))?;
    faces.push(model.transfer(&t).map_err(err)?);
    let opts = crate::render::RenderOptions { height: 240, textured: true, ..Default::default() };
    let tiles: Vec<RgbImage> = faces
        .iter()
        .map(|f| crate::render::render_front_and_profile(&model.mesh(f), Some(&f.texture), &opts))
        .collect();
    debug_assert!(faces.iter().all(|f| f.texture.dimensions() == (WIDTH as u32, HEIGHT as u32)));
    Ok(crate::render::contact_sheet(&tiles, 3, 6, [255, 255, 255]))
}
