//! From a fitted example database to one model bundle (design §4): reads the examples,
//! builds the statistics of every feature (`build`), finds the presets, and writes the
//! manifest and the arrays that [`crate::synth::Model`] serves from.
//!
//! The bundle is a pure function of its inputs: same population, fits and program →
//! byte-identical file (the arrays are written in name order, the manifest in canonical
//! key order, and nothing here depends on time, thread scheduling or hash-map order).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use nalgebra::{DMatrix, Point3};
use rayon::prelude::*;
use serde_json::{json, Value};

use crate::anthropometry::MEASUREMENTS;
use crate::bundle::BundleWriter;
use crate::fit::generic::{GenericModel, Region};
use crate::mesh::{Hierarchy, Mesh};
use crate::population::paint::ATTRIBUTES;
use crate::stats::{ControlChoice, ControlFit};
use crate::synth::build::{build_shape_model, build_texture_model, measure, FeatureShape, FeatureTexture};
use crate::synth::presets::{find_presets, Preset};
use crate::texture::{CylindricalMap, HEIGHT, WIDTH};

/// Levels of the served meshes (0, 1, 2), as in the fit.
pub const LEVELS: usize = crate::fit::LEVELS;
/// How many standard deviations around the population mean a request may ask for.
/// Wider than any example (the examples span about ±3 SD), narrow enough that the RBF is
/// not extrapolated into nonsense.
pub const ACCEPTED_SDS: f64 = 4.0;

/// The largest squared Mahalanobis distance from the examples' mean accepted in `k`
/// dimensions (a feature's eigen-coefficients, `Model::check_plausible`): the χ²_k
/// quantile with the tail of ±[`ACCEPTED_SDS`] SD in one dimension, 16 for k = 1.
///
/// Not Hotelling's predictive limit, which counts the error of a covariance estimated
/// from m examples (F(k, m − k)): with the 24 examples of a small database it lets the
/// eyes of a contradicting request move by 32 mm, and with 186 it is only 10–20 % wider.
pub fn joint_limit(k: usize) -> f64 {
    chi_squared_with_the_tail_of(k, ACCEPTED_SDS)
}

/// How far from the mean, in standard deviations in one dimension, a typical draw lies.
pub const TYPICAL_SDS: f64 = 2.0;

/// The squared Mahalanobis distance in `k` dimensions within which a typical draw of the
/// examples' Gaussian lies: the χ²_k quantile with the tail of ±[`TYPICAL_SDS`] SD in one
/// dimension (95.4 %), 4 for k = 1. A random draw pulled in from beyond
/// [`joint_limit`] is brought within it, or within the distance of the completion of
/// what was specified when that is further (`Model::pull_in_draw`), so that it looks
/// like a face of the population, not one at the edge of what a request may ask.
pub fn typical_limit(k: usize) -> f64 {
    chi_squared_with_the_tail_of(k, TYPICAL_SDS)
}

/// The χ²_k quantile whose upper tail is that of ±`sds` SD of one standard normal.
fn chi_squared_with_the_tail_of(k: usize, sds: f64) -> f64 {
    use statrs::distribution::{ChiSquared, ContinuousCDF, Normal};
    if k == 0 {
        return 0.0;
    }
    let tail = 2.0 * Normal::new(0.0, 1.0).expect("standard normal").sf(sds);
    ChiSquared::new(k as f64).expect("k > 0").inverse_cdf(1.0 - tail)
}

/// One fitted example: who it is, its level-2 mesh in standard posture, its cylindrical
/// texture and its 30 texture attributes (`ATTRIBUTES` order).
#[derive(Clone)]
pub struct Example {
    pub id: String,
    /// Demographics, from the subject's `subject.json`; `None` without one (a database of
    /// real scans may not record them, and nothing in the model is learned from them:
    /// they only label the examples in `GET /v1/model`).
    pub demographics: Option<Demographics>,
    pub positions: Vec<Point3<f64>>,
    pub texture: image::RgbImage,
    pub attributes: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Demographics {
    pub sex: String,
    pub age: f64,
    pub ancestry: String,
}

/// Refuses a `what` folder (`population`, `fit`) given as `path` that is not there.
fn require_folder(path: &Path, what: &str, flag: &str) -> Result<()> {
    if !path.exists() {
        bail!("the {what} folder {} ({flag}) does not exist", path.display());
    }
    if !path.is_dir() {
        bail!("the {what} folder {} ({flag}) is not a folder", path.display());
    }
    Ok(())
}

/// Reads every subject of `population` that `fits` holds a fit for, in id order, except
/// `exclude`, each of which must be one of them.
pub fn load_examples(population: &Path, fits: &Path, exclude: &[String]) -> Result<Vec<Example>> {
    require_folder(population, "population", "--population")?;
    require_folder(fits, "fit", "--fits")?;
    let mut ids: Vec<String> = std::fs::read_dir(fits)
        .with_context(|| format!("reading the fit folder {}", fits.display()))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("level2.ply").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    ids.sort();
    ensure!(!ids.is_empty(), "{} holds no fitted subject (no */level2.ply); run `facesynth fit` first", fits.display());
    if let Some(unknown) = exclude.iter().find(|x| !ids.contains(x)) {
        bail!(
            "--exclude {unknown}: there is no such example; the {} fitted examples in {} are {} to {}",
            ids.len(),
            fits.display(),
            ids[0],
            ids[ids.len() - 1]
        );
    }
    ids.retain(|id| !exclude.contains(id));
    ids.par_iter()
        .map(|id| {
            let subject = population.join(id);
            let read_json = |name: &str| -> Result<Value> {
                let path = subject.join(name);
                serde_json::from_slice(&std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?)
                    .with_context(|| format!("parsing {}", path.display()))
            };
            // All three when the file is there, so that a misspelt key is named rather than
            // read as unknown.
            let demographics = if subject.join("subject.json").is_file() {
                let info = read_json("subject.json")?;
                let text = |key: &str| {
                    info[key].as_str().map(str::to_string).with_context(|| format!("{id}: subject.json has no {key}"))
                };
                Some(Demographics {
                    sex: text("sex")?,
                    age: info["age"].as_f64().with_context(|| format!("{id}: subject.json has no age"))?,
                    ancestry: text("ancestry")?,
                })
            } else {
                None
            };
            let attrs = read_json("attributes.json")?;
            let attributes = ATTRIBUTES
                .iter()
                .map(|a| {
                    attrs["attributes"][a.id]
                        .as_f64()
                        .with_context(|| format!("{id}: attributes.json has no attribute {}", a.id))
                })
                .collect::<Result<Vec<f64>>>()?;
            let mesh_path = fits.join(id).join("level2.ply");
            let positions = Mesh::read_ply(&mesh_path)?.positions;
            let texture_path = fits.join(id).join("texture.png");
            let texture =
                image::open(&texture_path).with_context(|| format!("reading {}", texture_path.display()))?.to_rgb8();
            ensure!(
                texture.dimensions() == (WIDTH as u32, HEIGHT as u32),
                "{} is not {WIDTH} × {HEIGHT}",
                texture_path.display()
            );
            Ok(Example { id: id.clone(), demographics, positions, texture, attributes })
        })
        .collect()
}

/// What a build produced.
#[derive(Debug, Clone)]
pub struct BuildReport {
    pub id: String,
    pub bytes: u64,
    pub examples: usize,
    /// (feature, shape modes, texture modes).
    pub modes: Vec<(Region, usize, usize)>,
    pub seconds: f64,
}

/// Population statistics of one control (a measurement or an attribute) over the examples.
fn control_stats(values: &[f64], maximum: Option<f64>, lower_bound: f64, upper_bound: f64) -> Value {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let percentile = |p: f64| {
        let x = p * (sorted.len() - 1) as f64;
        let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
        sorted[lo] + (sorted[hi] - sorted[lo]) * (x - lo as f64)
    };
    let mut v = json!({
        "min": sorted[0],
        "max": sorted[sorted.len() - 1],
        "mean": mean,
        "sd": sd,
        "p10": percentile(0.1),
        "p90": percentile(0.9),
        "accepted": {
            "min": (mean - ACCEPTED_SDS * sd).max(lower_bound),
            "max": (mean + ACCEPTED_SDS * sd).min(upper_bound),
        },
    });
    if let Some(m) = maximum {
        v["maximum"] = json!(m);
    }
    v
}

fn f32s(values: impl IntoIterator<Item = f64>) -> Vec<f32> {
    values.into_iter().map(|v| v as f32).collect()
}

/// Mode-major (k × d) f32 copy of a d × k basis, so that a reconstruction walks each
/// eigenvector contiguously.
fn mode_major(basis: &DMatrix<f64>) -> Vec<f32> {
    basis.column_iter().flat_map(|c| c.iter().map(|&v| v as f32).collect::<Vec<_>>()).collect()
}

fn row_major(m: &DMatrix<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

fn add_rbf(w: &mut BundleWriter, prefix: &str, rbf: &crate::rbf::Rbf) {
    let (n, d) = rbf.centres().shape();
    let k = rbf.weights().ncols();
    w.add_f64(&format!("{prefix}/rbf_centres"), &[n, d], &row_major(rbf.centres()));
    w.add_f64(&format!("{prefix}/rbf_rho"), &[n], rbf.rho());
    w.add_f64(&format!("{prefix}/rbf_weights"), &[n, k], &row_major(rbf.weights()));
    // The paper's control maps (eq. 5–8) have no affine part; an empty array says so.
    match rbf.affine() {
        Some(a) => w.add_f64(&format!("{prefix}/rbf_affine"), &[d + 1, k], &row_major(a)),
        None => w.add_f64(&format!("{prefix}/rbf_affine"), &[0, k], &[]),
    }
}

fn shape_arrays(
    w: &mut BundleWriter,
    feature: &FeatureShape,
    samples_coefficients: &DMatrix<f64>,
    mean_measured: &[f64],
) {
    let p = format!("shape/{}", feature.region.name());
    let d3 = feature.pca.mean.len();
    let k = feature.pca.modes();
    w.add_u32(&format!("{p}/vertices"), &[feature.vertices.len()], &feature.vertices);
    w.add_f32(&format!("{p}/mean"), &[d3], &f32s(feature.pca.mean.iter().copied()));
    w.add_f32(&format!("{p}/basis"), &[k, d3], &mode_major(&feature.pca.basis));
    w.add_f64(&format!("{p}/mode_sd"), &[k], &feature.mode_sd);
    w.add_f64(&format!("{p}/maxima"), &[feature.maxima.len()], &feature.maxima);
    w.add_f64(&format!("{p}/jacobian"), &[feature.jacobian.nrows(), k], &row_major(&feature.jacobian));
    w.add_f64(&format!("{p}/measured_at_mean"), &[mean_measured.len()], mean_measured);
    w.add_f64(&format!("{p}/coefficients"), &[samples_coefficients.nrows(), k], &row_major(samples_coefficients));
    add_rbf(w, &p, &feature.map);
    let blend = feature.blend.to_arrays();
    w.add_u32(&format!("{p}/blend_vertices"), &[blend.vertices.len()], &blend.vertices);
    w.add_u32(&format!("{p}/blend_sources"), &[blend.feature_vertices.len()], &blend.feature_vertices);
    w.add_f32(&format!("{p}/blend_weights"), &[blend.weights.len()], &blend.weights);
}

fn texture_arrays(w: &mut BundleWriter, feature: &FeatureTexture, samples_coefficients: &DMatrix<f64>) {
    let p = format!("texture/{}", feature.region.name());
    let d3 = feature.pca.mean.len();
    let k = feature.pca.modes();
    w.add_u32(&format!("{p}/pixels"), &[feature.pixels.len()], &feature.pixels);
    w.add_f32(&format!("{p}/mean"), &[d3], &f32s(feature.pca.mean.iter().copied()));
    w.add_f32(&format!("{p}/basis"), &[k, d3], &mode_major(&feature.pca.basis));
    w.add_f64(&format!("{p}/coefficients"), &[samples_coefficients.nrows(), k], &row_major(samples_coefficients));
    add_rbf(w, &p, &feature.map);
    let b = feature.blend.to_arrays();
    w.add_u32(&format!("{p}/blend_pixels"), &[b.pixels.len()], &b.pixels);
    w.add_u32(&format!("{p}/blend_ring_starts"), &[b.ring_starts.len()], &b.ring_starts);
    w.add_u32(&format!("{p}/blend_neighbor_starts"), &[b.neighbor_starts.len()], &b.neighbor_starts);
    w.add_u32(&format!("{p}/blend_neighbors"), &[b.neighbors.len()], &b.neighbors);
    w.add_f32(&format!("{p}/blend_factors"), &[b.factors.len()], &b.factors);
}

/// How much of the head follows the skin tone (`crate::skin_tone`), for the manifest:
/// the share of the regression cells followed fully and in part.
fn skin_tone_manifest(r2: &[f64], examples: usize) -> Value {
    let (ignored, trusted) = crate::skin_tone::r2_thresholds(examples);
    let share = |keep: &dyn Fn(f64) -> bool| r2.iter().filter(|&&r| keep(r)).count() as f64 / r2.len().max(1) as f64;
    json!({
        "cell": crate::skin_tone::CELL,
        "r2_ignored": ignored,
        "r2_trusted": trusted,
        "followed": share(&|r| r >= trusted),
        "followed_in_part": share(&|r| r > ignored && r < trusted),
    })
}

/// How a control map was fitted, for the manifest (`facesynth inspect` shows it).
fn control_manifest(c: &ControlChoice) -> Value {
    json!({
        "fit": if c.smoothing > 0.0 { "smoothed" } else if c.affine { "exact, affine" } else { "exact" },
        "affine": c.affine,
        "ridge": c.smoothing,
        "loo_rms": c.loo_rms,
        "paper_loo_rms": c.paper_loo_rms,
    })
}

fn region_index(r: Region) -> u32 {
    Region::ALL.iter().position(|&x| x == r).expect("a region") as u32
}

/// Builds the model of `examples` and writes it to `out` (atomically). `source` is
/// recorded in the manifest (how the examples were made).
pub fn write_bundle(
    generic: &GenericModel,
    examples: &[Example],
    source: Value,
    fit: ControlFit,
    out: &Path,
    progress: &mut dyn FnMut(&str),
) -> Result<BuildReport> {
    let started = Instant::now();
    let m = examples.len();
    ensure!(m >= 10, "a model needs at least 10 examples, got {m}");
    let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, LEVELS);
    let n = hierarchy.vertex_counts[LEVELS];
    let map = CylindricalMap::new(&generic.mesh, &hierarchy, LEVELS);
    // Whole-head examples are used as they are; a partial scan's are completed (copied).
    let completed: Vec<(Example, usize)> = examples
        .par_iter()
        .filter_map(|e| {
            map.fill_unscanned(&e.texture).map(|(texture, filled)| (Example { texture, ..e.clone() }, filled))
        })
        .collect();
    let examples: Vec<&Example> = if completed.is_empty() {
        examples.iter().collect()
    } else {
        progress(&format!(
            "{} examples' textures completed beyond their scans' reach ({} pixels in all)",
            completed.len(),
            completed.iter().map(|c| c.1).sum::<usize>()
        ));
        examples.iter().map(|e| completed.iter().find(|c| c.0.id == e.id).map_or(e, |c| &c.0)).collect()
    };
    let shapes: Vec<Vec<Point3<f64>>> = examples.iter().map(|e| e.positions.clone()).collect();
    progress("shape statistics (PCA, measurements, control maps, blends)");
    let shape = build_shape_model(generic, &hierarchy, &shapes, fit)?;
    progress("texture statistics (PCA, attribute maps, blends)");
    let regions2 = crate::blend::regions_at_level(&generic.regions, &hierarchy, LEVELS);
    let pixel_regions = crate::blend::pixel_regions(&map, &hierarchy.triangles[LEVELS], &regions2);
    let textures: Vec<image::RgbImage> = examples.iter().map(|e| e.texture.clone()).collect();
    let attributes = DMatrix::from_fn(m, ATTRIBUTES.len(), |i, j| examples[i].attributes[j]);
    let texture = build_texture_model(&pixel_regions, &textures, &attributes, fit)?;
    drop(textures);
    let mean_measured = measure(generic, &hierarchy, &shape.mean)?;

    progress("presets");
    let shape_coefficients: Vec<DMatrix<f64>> = shape
        .features
        .iter()
        .map(|f| {
            DMatrix::from_fn(m, f.pca.modes(), |i, k| {
                let x =
                    f.vertices.iter().flat_map(|&v| shapes[i][v as usize].coords.iter().copied().collect::<Vec<_>>());
                let x = nalgebra::DVector::from_iterator(f.vertices.len() * 3, x);
                f.pca.basis.column(k).dot(&(x - &f.pca.mean))
            })
        })
        .collect();
    let texture_coefficients: Vec<DMatrix<f64>> = texture
        .features
        .iter()
        .map(|f| {
            DMatrix::from_fn(m, f.pca.modes(), |i, k| {
                let x = f.pixels.iter().flat_map(|&p| {
                    let px = examples[i].texture.as_raw();
                    (0..3).map(move |c| px[3 * p as usize + c] as f64)
                });
                let x = nalgebra::DVector::from_iterator(f.pixels.len() * 3, x);
                f.pca.basis.column(k).dot(&(x - &f.pca.mean))
            })
        })
        .collect();
    let presets: Vec<Vec<Preset>> = Region::FEATURES
        .iter()
        .enumerate()
        .map(|(fi, &region)| {
            find_presets(
                region,
                &shape.features[fi],
                &shape.measurements,
                &texture.features[fi],
                &attributes,
                &shape_coefficients[fi],
                &texture_coefficients[fi],
            )
        })
        .collect::<Result<_>>()?;

    progress("writing the bundle");
    let mut manifest_features = Vec::new();
    for (fi, &region) in Region::FEATURES.iter().enumerate() {
        let (fs, ft) = (&shape.features[fi], &texture.features[fi]);
        let measurements: Vec<Value> = fs
            .measurements
            .iter()
            .enumerate()
            .map(|(k, &j)| {
                let def = &MEASUREMENTS[j];
                let values: Vec<f64> = (0..m).map(|i| shape.measurements[(i, j)]).collect();
                // Distances are positive; the signed depths (axial-z: a receding chin is
                // a negative prominence) may be anything; a 3-D angle at a landmark lies
                // in [0°, 180°], an inclination in [−180°, 180°].
                use crate::anthropometry::Kind;
                let (lower, upper) = match def.kind {
                    Kind::Angle => (0.0, 180.0),
                    Kind::Inclination => (-180.0, 180.0),
                    Kind::AxialZ => (f64::NEG_INFINITY, f64::INFINITY),
                    _ => (0.0, f64::INFINITY),
                };
                let mut v = control_stats(&values, Some(fs.maxima[k]), lower, upper);
                v["id"] = json!(def.id);
                v["label"] = json!(def.label);
                v["landmarks"] = json!(def.landmarks);
                v["kind"] = json!(def.kind.name());
                v["unit"] = json!(def.unit);
                v["mirrored"] = json!(def.mirrored);
                v
            })
            .collect();
        let attrs: Vec<Value> = ft
            .attributes
            .iter()
            .map(|&j| {
                let values: Vec<f64> = (0..m).map(|i| attributes[(i, j)]).collect();
                let mut v = control_stats(&values, None, 0.0, 1.0);
                // Attributes are defined on (0, 1] and the whole of it is accepted.
                v["accepted"] = json!({"min": crate::synth::model::ATTRIBUTE_FLOOR, "max": 1.0});
                v["id"] = json!(ATTRIBUTES[j].id);
                v["label"] = json!(ATTRIBUTES[j].label);
                v
            })
            .collect();
        manifest_features.push(json!({
            "id": region.name(),
            "shape_modes": fs.pca.modes(),
            "shape_explained": fs.pca.explained,
            "texture_modes": ft.pca.modes(),
            "texture_explained": ft.pca.explained,
            "shape_control": control_manifest(&fs.control),
            "texture_control": control_manifest(&ft.control),
            "region_vertices": fs.vertices.len(),
            "region_pixels": ft.pixels.len(),
            "blend_vertices": fs.blend.zone().len(),
            "blend_entries": fs.blend.entries.len(),
            "measurements": measurements,
            "attributes": attrs,
            "presets": presets[fi].iter().map(|p| p.manifest()).collect::<Vec<_>>(),
        }));
    }
    let manifest = json!({
        "generator": concat!("facesynth ", env!("CARGO_PKG_VERSION")),
        "source": source,
        "units": "mm",
        "frame": "standard posture: +Y up, face towards +Z, subject's left = +X",
        "levels": (0..=LEVELS).map(|l| json!({"level": l, "vertices": hierarchy.vertex_counts[l],
            "triangles": hierarchy.triangles[l].len()})).collect::<Vec<_>>(),
        "texture": {"width": WIDTH, "height": HEIGHT, "rings": crate::blend::TEXTURE_RINGS,
            "kappa": crate::blend::TEXTURE_KAPPA, "skin_tone": skin_tone_manifest(&texture.skin_tone_r2, m)},
        "accepted_sds": ACCEPTED_SDS,
        "features": manifest_features,
        "examples": examples.iter().map(|e| {
            let d = e.demographics.as_ref();
            json!({"id": e.id, "sex": d.map(|d| &d.sex), "age": d.map(|d| d.age), "ancestry": d.map(|d| &d.ancestry)})
        }).collect::<Vec<_>>(),
        "feature_points": generic.feature_points,
    });
    let mut w = BundleWriter::new(manifest);
    let flat: Vec<f64> = generic.mesh.positions.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    w.add_f64("generic/positions", &[generic.mesh.vertex_count(), 3], &flat);
    let tris: Vec<u32> = generic.mesh.triangles.iter().flatten().copied().collect();
    w.add_u32("generic/triangles", &[generic.mesh.triangle_count(), 3], &tris);
    let regions: Vec<u32> = generic.regions.iter().map(|&r| region_index(r)).collect();
    w.add_u32("generic/regions", &[regions.len()], &regions);
    for level in 0..=LEVELS {
        let uvs: Vec<f32> =
            hierarchy.midpoints(&generic.mesh.positions, level).iter().flat_map(|p| f32s(map.grid.uv(p))).collect();
        w.add_f32(&format!("level{level}/uvs"), &[hierarchy.vertex_counts[level], 2], &uvs);
    }
    w.add_f32("shape/mean", &[n, 3], &f32s(shape.mean.iter().flat_map(|p| [p.x, p.y, p.z])));
    w.add_f32("shape/examples", &[m, n, 3], &f32s(shapes.iter().flatten().flat_map(|p| [p.x, p.y, p.z])));
    w.add_f64("measurements/examples", &[m, MEASUREMENTS.len()], &row_major(&shape.measurements));
    w.add_f64("attributes/examples", &[m, ATTRIBUTES.len()], &row_major(&attributes));
    let mean_texture: Vec<f32> = texture.mean.iter().flatten().copied().collect();
    w.add_f32("texture/mean", &[HEIGHT, WIDTH, 3], &mean_texture);
    let all: Vec<u8> = examples.iter().flat_map(|e| e.texture.as_raw().iter().copied()).collect();
    w.add_u8("texture/examples", &[m, HEIGHT, WIDTH, 3], &all);
    {
        use crate::skin_tone::{COLUMNS, KINDS, ROWS};
        let tone = texture.skin_tone.arrays();
        w.add_f32("texture/skin_tone/slopes", &[ROWS, COLUMNS, 3, KINDS.len()], tone.slopes);
        w.add_u32("texture/skin_tone/skin_cell", &[ROWS, COLUMNS], tone.skin_cell);
        w.add_u32("texture/skin_tone/other_cell", &[ROWS, COLUMNS], tone.other_cell);
    }
    drop(all);
    for (fi, feature) in shape.features.iter().enumerate() {
        let own: Vec<f64> = feature.measurements.iter().map(|&j| mean_measured[j]).collect();
        shape_arrays(&mut w, feature, &shape_coefficients[fi], &own);
        texture_arrays(&mut w, &texture.features[fi], &texture_coefficients[fi]);
        for (kind, rows) in [
            ("shape", presets[fi].iter().map(|p| p.shape_coefficients.clone()).collect::<Vec<_>>()),
            ("texture", presets[fi].iter().map(|p| p.texture_coefficients.clone()).collect::<Vec<_>>()),
        ] {
            let k = rows.first().map_or(0, Vec::len);
            let flat: Vec<f64> = rows.into_iter().flatten().collect();
            w.add_f64(&format!("presets/{}/{kind}", feature.region.name()), &[presets[fi].len(), k], &flat);
        }
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let id = w.write(out)?;
    let bytes = std::fs::metadata(out)?.len();
    Ok(BuildReport {
        id,
        bytes,
        examples: m,
        modes: Region::FEATURES
            .iter()
            .enumerate()
            .map(|(fi, &r)| (r, shape.features[fi].pca.modes(), texture.features[fi].pca.modes()))
            .collect(),
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// What `facesynth build` starts from.
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// A population folder; `None` generates one (`count`, `seed`).
    pub population: Option<PathBuf>,
    /// Its fits; `None` fits the population first.
    pub fits: Option<PathBuf>,
    pub count: usize,
    pub seed: u64,
    pub generic: PathBuf,
    pub out: PathBuf,
    /// Example ids left out of the model (cross-validation).
    pub exclude: Vec<String>,
}

/// The file `build` puts in the `<out>.work/` folder it makes: only a folder holding it is
/// reused and removed.
pub const WORK_MARKER: &str = ".facesynth-build-work";

/// The whole build: population (if not given), fit (if not given), model, bundle.
/// Intermediate folders go into `<out>.work/` next to the bundle and are removed after a
/// successful build, so an interrupted build leaves no half-written bundle (the bundle
/// itself is renamed into place). Only a bundle is ever overwritten, never an input, and
/// only a `<out>.work/` this command made (it holds [`WORK_MARKER`]) is used and removed.
pub fn build(opts: &BuildOptions, progress: &mut dyn FnMut(&str)) -> Result<BuildReport> {
    if opts.out.is_dir() {
        bail!("{} is a folder; pass the bundle's file name, e.g. models/default.facesynth", opts.out.display());
    }
    if let Some(p) = &opts.population {
        require_folder(p, "population", "--population")?;
    }
    if let Some(f) = &opts.fits {
        require_folder(f, "fit", "--fits")?;
    }
    let mut inputs: Vec<(&str, &Path)> = vec![("--generic", &opts.generic)];
    inputs.extend(opts.population.as_deref().map(|p| ("--population", p)));
    inputs.extend(opts.fits.as_deref().map(|f| ("--fits", f)));
    crate::output::refuse_overlap(&opts.out, &inputs)?;
    if opts.out.symlink_metadata().is_ok() {
        // Only a regular file is replaced: the bundle is written beside it and renamed
        // over it, which would turn a device such as /dev/null into a regular file.
        if !opts.out.metadata().is_ok_and(|m| m.is_file()) {
            bail!(
                "{} exists and is not a regular file, so `build` will not replace it: choose another --out",
                opts.out.display()
            );
        }
        match crate::bundle::looks_like_bundle(&opts.out) {
            Ok(true) => {}
            Ok(false) => bail!(
                "{} exists and is not a facesynth bundle, so `build` will not overwrite it: \
                 choose another --out, or move the file away yourself",
                opts.out.display()
            ),
            Err(e) => bail!("{} exists and cannot be read ({e}), so `build` will not overwrite it", opts.out.display()),
        }
    }
    let work = PathBuf::from(format!("{}.work", opts.out.display()));
    let uses_work = opts.population.is_none() || opts.fits.is_none();
    if uses_work {
        crate::output::refuse_overlap(&work, &inputs)?;
        prepare_work(&work)?;
    }
    let population = match &opts.population {
        Some(p) => p.clone(),
        None => {
            let dir = work.join("population");
            progress(&format!("generating the population ({} subjects, seed {})", opts.count, opts.seed));
            crate::population::build_population(&crate::population::PopulationOptions {
                count: opts.count,
                seed: opts.seed,
                out: dir.clone(),
                force: true,
                hold_at_mean: Vec::new(),
            })?;
            dir
        }
    };
    let fits = match &opts.fits {
        Some(f) => f.clone(),
        None => {
            let dir = work.join("fit");
            progress("fitting the generic head to every scan (paper §5)");
            let (outcomes, _) = crate::fit::fit_population(&crate::fit::FitOptions {
                population: population.clone(),
                out: dir.clone(),
                generic: opts.generic.clone(),
                force: true,
                params: crate::fit::FitParams::default(),
            })?;
            for o in outcomes.iter().filter(|o| o.result.is_err()) {
                if let Err(e) = &o.result {
                    progress(&format!("subject {} could not be fitted and is left out: {e:#}", o.id));
                }
            }
            dir
        }
    };
    progress("reading the fitted examples");
    let examples = load_examples(&population, &fits, &opts.exclude)?;
    let generic = GenericModel::load(&opts.generic)?;
    let source = json!({
        "population": if opts.population.is_some() { json!("given") } else {
            json!({"count": opts.count, "seed": opts.seed,
                   "generator_version": crate::population::GENERATOR_VERSION}) },
        "fit": if opts.fits.is_some() { json!("given") } else { json!("facesynth fit (default parameters)") },
        "excluded": opts.exclude,
    });
    let report = write_bundle(&generic, &examples, source, ControlFit::Smoothed, &opts.out, progress)?;
    if uses_work {
        std::fs::remove_dir_all(&work).with_context(|| format!("removing {}", work.display()))?;
    }
    Ok(report)
}

/// Makes `work` with its marker, or reuses the one an interrupted build left; refuses a
/// folder (or file) there that `build` did not make, since it is removed at the end.
fn prepare_work(work: &Path) -> Result<()> {
    if work.symlink_metadata().is_ok() {
        if !work.is_dir() || !work.join(WORK_MARKER).is_file() {
            bail!(
                "{} exists and was not made by `facesynth build` (it holds no {WORK_MARKER}); the build keeps its \
                 scratch files there and removes the folder when done, so it will not use it: move it away, or \
                 choose another --out",
                work.display()
            );
        }
        return Ok(());
    }
    std::fs::create_dir_all(work).with_context(|| format!("creating {}", work.display()))?;
    std::fs::write(
        work.join(WORK_MARKER),
        "Scratch folder of `facesynth build`, removed when the build finishes; safe to delete.\n",
    )
    .with_context(|| format!("writing {}", work.join(WORK_MARKER).display()))
}

/// The `facesynth inspect` text: what a bundle holds, from its manifest alone.
pub fn summary(bundle: &crate::bundle::Bundle, open_seconds: f64) -> String {
    use std::fmt::Write;
    let m = bundle.manifest();
    let mut out = String::new();
    let bytes = bundle.bytes().len();
    let _ = writeln!(out, "bundle    {}", bundle.path().display());
    let _ = writeln!(out, "id        {}", bundle.id());
    let _ = writeln!(out, "format    {} (verified in {:.0} ms)", crate::bundle::FORMAT_VERSION, open_seconds * 1e3);
    let _ = writeln!(out, "size      {:.1} MB in {} arrays", bytes as f64 / 1e6, bundle.names().len());
    let _ = writeln!(out, "generator {}", m["generator"].as_str().unwrap_or("?"));
    let _ = writeln!(out, "source    {}", m["source"]);
    let examples = m["examples"].as_array().map_or(0, Vec::len);
    let _ = writeln!(out, "examples  {examples}");
    for l in m["levels"].as_array().into_iter().flatten() {
        let _ = writeln!(out, "level {}   {} vertices, {} triangles", l["level"], l["vertices"], l["triangles"]);
    }
    let _ = writeln!(out, "texture   {} × {}", m["texture"]["width"], m["texture"]["height"]);
    let tone = &m["texture"]["skin_tone"];
    let share = |k: &str| tone[k].as_f64().unwrap_or(0.0) * 100.0;
    let _ = writeln!(
        out,
        "skin tone {:.1} % of the {}-px cells follow the skin attributes, {:.1} % in part",
        share("followed"),
        tone["cell"],
        share("followed_in_part")
    );
    let _ = writeln!(out, "features:");
    for f in m["features"].as_array().into_iter().flatten() {
        let count = |k: &str| f[k].as_array().map_or(0, Vec::len);
        let _ = writeln!(
            out,
            "  {:<6} {:>2} measurements, {:>2} attributes; {:>2} shape modes ({:.1} %), {:>2} texture modes ({:.1} %); {} region vertices, {} region pixels",
            f["id"].as_str().unwrap_or("?"),
            count("measurements"),
            count("attributes"),
            f["shape_modes"],
            f["shape_explained"].as_f64().unwrap_or(0.0) * 100.0,
            f["texture_modes"],
            f["texture_explained"].as_f64().unwrap_or(0.0) * 100.0,
            f["region_vertices"],
            f["region_pixels"],
        );
        for kind in ["shape", "texture"] {
            let c = &f[format!("{kind}_control")];
            if c.is_object() {
                let _ = writeln!(
                    out,
                    "         {kind:<7} control map: {}, ridge {:.3e}, leave-one-out error {:.2} (the paper's exact map: {:.2}; root-sum-square over the region)",
                    if c["affine"] == true { "affine + multiquadric" } else { "multiquadric" },
                    c["ridge"].as_f64().unwrap_or(0.0),
                    c["loo_rms"].as_f64().unwrap_or(f64::NAN),
                    c["paper_loo_rms"].as_f64().unwrap_or(f64::NAN),
                );
            }
        }
        for p in f["presets"].as_array().into_iter().flatten() {
            let _ = writeln!(
                out,
                "         preset {:<8} {} ({} examples)",
                p["id"].as_str().unwrap_or("?"),
                p["name"].as_str().unwrap_or("?"),
                p["members"]
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_joint_limit_is_the_one_dimensional_range_for_one_and_grows_with_the_count() {
        assert!((joint_limit(1) - ACCEPTED_SDS * ACCEPTED_SDS).abs() < 1e-6, "{}", joint_limit(1));
        // χ²₂'s tail is e^{−x/2}: the limit is where it equals ±4 SD's tail, 6.334e-5.
        assert!((joint_limit(2) + 2.0 * 6.334248366623996e-5f64.ln()).abs() < 1e-6, "{}", joint_limit(2));
        assert!((1..20).all(|k| joint_limit(k + 1) > joint_limit(k)));
        assert_eq!(joint_limit(0), 0.0);
    }
}
