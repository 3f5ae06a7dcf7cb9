//! A statistical face model served from a memory-mapped bundle (design §4): the runtime
//! side of the synthesis core (paper §6.3, §7, appendices B–C).
//!
//! Opening maps the file and parses its manifest; the large arrays (the average head, the
//! examples' meshes and textures, every eigenmesh and eigentexture) stay in the mapping
//! and are read in place on every request. Only the small tables are decoded once at
//! load: the RBF weights, the Gaussians, the blend tables (a few MB in all).
//!
//! A request is first *compiled* into a plan per feature (what its shape and texture
//! become), checking every name and number and naming the offending field by JSON
//! pointer; then the plan is *executed*: eq. 3 reconstructions in the feature regions,
//! appendix B blending of the shape into the surrounding skin, appendix C blending of
//! the texture. Everything is deterministic: same bundle and request → same bytes.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use nalgebra::{DMatrix, DVector, Point3, Vector3};
use rand::SeedableRng;
use rand_distr::Distribution;
use serde::Deserialize;
use serde_json::{json, Value};

use crate::anthropometry::MEASUREMENTS;
use crate::blend::{ShapeBlend, ShapeBlendArrays, TextureBlend, TextureBlends};
use crate::bundle::{Bundle, BundleError};
use crate::fit::generic::{FeaturePoint, GenericModel, Region};
use crate::mesh::{Hierarchy, Mesh};
use crate::population::paint::ATTRIBUTES;
use crate::rbf::{Kernel, Rbf};
use crate::stats::Gaussian;
use crate::synth::build::PRIOR_WEIGHT;
use crate::synth::compile::{joint_limit, typical_limit, ACCEPTED_SDS};
use crate::synth::request::{
    feature_index, pointer_token, short_number, FaceRequest, FeatureRequest, OutputOptions, RequestError,
    SynthesizeRequest, TransferMode, TransferRequest, AVERAGE,
};
use crate::texture::{HEIGHT, WIDTH};

/// Where `facesynth serve` and `facesynth build` put the default model.
pub const DEFAULT_BUNDLE: &str = "models/default.facesynth";
/// The smallest accepted texture attribute value (attributes are defined on (0, 1]).
pub const ATTRIBUTE_FLOOR: f64 = 0.001;
/// The largest accepted caricature factor: beyond it the eigen-coefficients leave the
/// population so far that the shape folds over itself.
pub const MAX_CARICATURE: f64 = 4.0;
const GENERATOR: &str = concat!("facesynth ", env!("CARGO_PKG_VERSION"));

/// Why a bundle cannot serve as a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Bundle(#[from] BundleError),
    #[error("bundle {path}: {reason}; it was not written by this version's `facesynth build`: rebuild it")]
    Invalid { path: String, reason: String },
}

/// One level's triangles with the texture seam split (vertices duplicated where a
/// triangle crosses u = 0/1).
pub struct LevelMesh {
    pub level: u8,
    /// Vertices of the level (before the seam split).
    pub vertex_count: usize,
    pub triangles: Vec<[u32; 3]>,
    pub split: crate::gltf::SeamSplit,
}

/// A synthesized head.
pub struct Face {
    pub level: u8,
    /// One position per vertex of the level, mm, standard posture (+Y up, face towards +Z).
    pub positions: Vec<[f32; 3]>,
    /// The 800 × 505 cylindrical texture.
    pub texture: image::RgbImage,
    /// `asset.extras.facesynth`: bundle id, canonical request, resolved parameters.
    pub provenance: Value,
    /// Wall time of each synthesis stage, seconds.
    pub timings: Vec<(&'static str, f64)>,
}

/// Population statistics and the accepted range of one control.
#[derive(Debug, Clone)]
struct Control {
    id: &'static str,
    unit: &'static str,
    min: f64,
    max: f64,
}

struct ShapeFeature {
    region: Region,
    /// Indices into `MEASUREMENTS`.
    measurements: Vec<usize>,
    controls: Vec<Control>,
    maxima: Vec<f64>,
    gaussian: Gaussian,
    map: Rbf,
    /// 52 × k: ∂ every measurement / ∂ this feature's coefficients at the average head
    /// (a feature moves some of its neighbours' measurements too).
    jacobian: DMatrix<f64>,
    measured_at_mean: DVector<f64>,
    mode_sd: Vec<f64>,
    modes: usize,
    vertices: Vec<u32>,
    blend: ShapeBlend,
    /// Sorted vertices the blend may move.
    blend_zone: Vec<u32>,
    /// The examples' lowest and highest value of each measurement: a box around the
    /// examples, beyond which the control map surely extrapolates.
    seen: Vec<(f64, f64)>,
}

struct TextureFeature {
    region: Region,
    /// Indices into `ATTRIBUTES`.
    attributes: Vec<usize>,
    controls: Vec<Control>,
    gaussian: Gaussian,
    map: Rbf,
    modes: usize,
}

struct PresetInfo {
    feature: usize,
    measurements: Vec<f64>,
    attributes: Vec<f64>,
    row: usize,
}

/// What `Model::from_bundle` derives from the manifest and the small tables (on a thread
/// of its own, beside the meshes).
struct Statistics {
    shape: Vec<ShapeFeature>,
    texture: Vec<TextureFeature>,
    texture_blends: TextureBlends,
    presets: HashMap<String, PresetInfo>,
    joint: Gaussian,
    examples: Vec<Value>,
    example_index: HashMap<String, usize>,
    regions: Vec<Vec<(Vec<u32>, Vec<u32>)>>,
    description: Value,
}

/// What a feature's shape becomes.
#[derive(Debug, Clone, PartialEq)]
enum ShapePlan {
    Base,
    /// Eigen-coefficients (eq. 3), then the correction step towards the specified
    /// (local index, value) measurements, then the caricature factor. `about` is set when
    /// an example's own feature is edited: the coefficients the control map gives for the
    /// example's own measurements. The feature is then the example's own plus the change
    /// from `about` to `a` (see [`Model::shape_origin`]), not the map's answer alone, so
    /// what the PCA and the map miss of that person is kept.
    Coefficients {
        a: DVector<f64>,
        specified: Vec<(usize, f64)>,
        eta: f64,
        about: Option<DVector<f64>>,
    },
    /// The base's own feature, exaggerated about the mean: mean + η (x − mean).
    Caricature(f64),
    /// An example's fitted vertices.
    Exact(usize),
}

#[derive(Debug, Clone, PartialEq)]
enum TexturePlan {
    Base,
    /// Eigen-coefficients (eq. 3); `about`, as for [`ShapePlan::Coefficients`], when an
    /// example's own texture is edited: its pixels plus the change from `about` to `b`.
    Coefficients {
        b: DVector<f64>,
        about: Option<DVector<f64>>,
    },
    Exact(usize),
}

/// A feature the correction step solves for (`Model::correct`): its anchor a₀ (its
/// control map's answer, or zero for a kept neighbour: the base's own shape), its (local
/// index, value) targets (the measurements asked of it, or a kept neighbour's own), its
/// caricature factor and the origin its coefficients are added to
/// ([`Model::shape_origin`], or a kept neighbour's base positions).
struct Unknown<'p> {
    fi: usize,
    anchor: &'p DVector<f64>,
    specified: &'p [(usize, f64)],
    eta: f64,
    origin: Vec<f32>,
    /// How much its targets count: 1 for what the request specifies,
    /// [`KEPT_TARGET_WEIGHT`] for a neighbour keeping its own ([`Model::kept_neighbours`]).
    weight: f64,
    /// The features whose vertices its blend leaves alone: for a kept neighbour, the
    /// exactly transferred ones (see `Model::execute_shape`).
    spares: [bool; 4],
}

/// The weight of a kept neighbour's residuals in the correction step (0.09 of the
/// objective's), against 1 for the specified ones: where the two pull against each other
/// (the nasal root's slope runs from the eyes' inner corner), what was asked wins. Its
/// targets include measurements on the skin and along the surface: they too would
/// otherwise move with the edit.
const KEPT_TARGET_WEIGHT: f64 = 0.3;

/// An unedited feature that keeps its measurements beside an edit
/// ([`Model::kept_neighbours`]): its targets (local index, the base's value), its
/// anchor (zero: the base's own shape) and origin (the base's positions).
struct KeptNeighbour {
    fi: usize,
    targets: Vec<(usize, f64)>,
    anchor: DVector<f64>,
    origin: Vec<f32>,
}

/// What was asked of a feature's shape, for [`Model::check_plausible`]'s answer: the
/// specified (local index, value) measurements, the request they came in and its pointer,
/// and an example base's id with its own measurements' coefficients.
#[derive(Clone, Copy)]
struct Asked<'a> {
    specified: &'a [(usize, f64)],
    request: Option<&'a FeatureRequest>,
    at: &'a str,
    person: Option<(&'a str, &'a DVector<f64>)>,
}

/// A feature's measurements completed from some of them (local index, value).
type Completion<'a> = dyn Fn(&[(usize, f64)]) -> Result<DVector<f64>, RequestError> + 'a;

#[derive(Debug, Clone)]
struct FeaturePlan {
    shape: ShapePlan,
    texture: TexturePlan,
    /// How the feature's texture and the head's skin tone go together.
    skin: SkinPlan,
    resolved: Value,
}

/// How a feature's texture and the head's skin tone (`crate::skin_tone`) go together.
#[derive(Debug, Clone, PartialEq)]
enum SkinPlan {
    /// The feature's texture moves with the head's tone: the base's, or edited for
    /// other attributes than skin colour (a darker lip on a darker head is darker still).
    Follows,
    /// A skin colour is given: the feature's texture carries it, and the head follows.
    /// Its skin attributes (the given ones and those completed beside them) as (index
    /// into `ATTRIBUTES`, value − the base's value).
    Gives(Vec<(usize, f64)>),
    /// Transferred: the feature is brought as it is, and leaves the head's colour alone.
    Brought,
}

impl SkinPlan {
    fn changes(&self) -> &[(usize, f64)] {
        match self {
            SkinPlan::Gives(changes) => changes,
            SkinPlan::Follows | SkinPlan::Brought => &[],
        }
    }
}

/// A request checked and resolved against the model, ready to be made
/// ([`Model::resolve_synthesis`], [`Model::make`]).
pub struct Resolved {
    base: Base,
    plans: Vec<FeaturePlan>,
    output: OutputOptions,
    canonical: Value,
    resolve_seconds: f64,
}

impl Resolved {
    /// Resolved now, having begun at `started` (the provenance's `resolve` time).
    fn since(
        started: Instant,
        base: Base,
        plans: Vec<FeaturePlan>,
        output: OutputOptions,
        canonical: Value,
    ) -> Resolved {
        Resolved { base, plans, output, canonical, resolve_seconds: started.elapsed().as_secs_f64() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Base {
    Average,
    Example(usize),
}

pub struct Model {
    bundle: Arc<Bundle>,
    description: Value,
    generic: GenericModel,
    hierarchy: Hierarchy,
    levels: Vec<LevelMesh>,
    shape: Vec<ShapeFeature>,
    texture: Vec<TextureFeature>,
    /// Appendix C's rings of the four features, in their order.
    texture_blends: TextureBlends,
    /// The examples' 52 measurements and 30 attributes together, for random faces.
    joint: Gaussian,
    examples: Vec<Value>,
    example_index: HashMap<String, usize>,
    presets: HashMap<String, PresetInfo>,
    /// Per level, per feature: the region's vertices and the blend zone.
    regions: Vec<Vec<(Vec<u32>, Vec<u32>)>>,
    measurements: DMatrix<f64>,
    attributes: DMatrix<f64>,
    /// Whether the correction step runs (off only to measure what it adds).
    correction: bool,
    /// Re-measures level-2 heads (the correction step, `measure_positions`).
    measurer: crate::anthropometry::Measurer,
    /// Per measurement, where its landmarks lie.
    landmark_places: Vec<crate::anthropometry::LandmarkPlaces>,
    /// `reaches[f][g]`: feature f's shape blend moves some of feature g's vertices (its
    /// border), so that an edit of f left alone would change g's measurements there.
    reaches: [[bool; 4]; 4],
    /// Per level-2 vertex, the feature it belongs to (`Region::FEATURES` index), if any.
    feature_of_vertex: Vec<Option<u8>>,
    /// The mean texture rounded to bytes (1.2 MB), the average head's texture as served.
    mean_texels: Vec<u8>,
}

/// See `Model::execute_texture`: the texture change buffer and the set of pixels a request
/// touched, reused by each worker thread.
#[derive(Default)]
struct TextureScratch {
    /// Per pixel, the colour change; zero outside the pixels being written.
    delta: Vec<[f32; 3]>,
    /// One bit per pixel (row-major), set on the pixels being written.
    touched: Vec<u64>,
}

thread_local! {
    static TEXTURE_SCRATCH: std::cell::RefCell<TextureScratch> = std::cell::RefCell::new(TextureScratch::default());
}

/// Gauss–Newton rounds of the correction step. Three left the nasal root's slope (a
/// path along the surface) 5.4 % of its range off at its 90th percentile; a fourth
/// brought it to 4.3 % (8.9 % since 0.9.0, where the unedited eyes keep their own
/// measurements beside it), and more change nothing that `facesynth validate` shows
/// (six: the same). Like [`PRIOR_WEIGHT`], it is not in the bundle: changing it changes
/// responses for the same bundle, so the crate version (in the cache key) changes with it.
pub const CORRECTION_ROUNDS: usize = 4;

/// A requested value in a message: as given when its magnitude is ordinary (so a value
/// just past a bound does not print as the bound), else short (`1e308`, not 309 digits).
fn shown(x: f64) -> String {
    if (1e-3..1e6).contains(&x.abs()) {
        x.to_string()
    } else {
        short_number(x)
    }
}

/// `lo–hi` to 4 decimals, or to as many more as it takes for `value`, which lies
/// outside, to read outside too (17.78592 against a minimum of 17.785942…: "17.78594–…").
fn range(lo: f64, hi: f64, value: f64) -> String {
    let shown = shown(value).parse::<f64>().unwrap_or(value);
    let decimals = (4..=15)
        .find(|&d| {
            let (l, h) = (format!("{lo:.d$}"), format!("{hi:.d$}"));
            !(l.parse::<f64>().unwrap_or(lo)..=h.parse::<f64>().unwrap_or(hi)).contains(&shown)
        })
        .unwrap_or(15);
    format!("{lo:.decimals$}–{hi:.decimals$}")
}

fn feature_list() -> String {
    Region::FEATURES.iter().map(|r| r.name()).collect::<Vec<_>>().join(", ")
}

impl Model {
    /// Opens (and verifies) a bundle and prepares the model; no large array is copied.
    pub fn open(path: &Path) -> Result<Model, ModelError> {
        Model::from_bundle(Bundle::open(path)?)
    }

    pub fn from_bundle(bundle: Bundle) -> Result<Model, ModelError> {
        let path = bundle.path().display().to_string();
        let bad = |reason: String| ModelError::Invalid { path: path.clone(), reason };
        let bundle = Arc::new(bundle);
        let manifest = bundle.manifest();
        let f64s = |name: &str| -> Result<(Vec<usize>, Vec<f64>), ModelError> {
            let (s, d) = bundle.f64(name)?;
            Ok((s.to_vec(), d.to_vec()))
        };
        let matrix = |name: &str| -> Result<DMatrix<f64>, ModelError> {
            let (s, d) = f64s(name)?;
            if s.len() != 2 {
                return Err(bad(format!("array {name} has shape {s:?}, expected a matrix")));
            }
            Ok(DMatrix::from_row_slice(s[0], s[1], &d))
        };
        let u32s = |name: &str| -> Result<Vec<u32>, ModelError> { Ok(bundle.u32(name)?.1.to_vec()) };

        // The generic head: its mesh, regions and feature points, for the hierarchy and
        // the landmarks of the measurements.
        let positions: Vec<Point3<f64>> =
            bundle.f64("generic/positions")?.1.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect();
        let triangles: Vec<[u32; 3]> =
            bundle.u32("generic/triangles")?.1.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        if triangles.iter().flatten().any(|&v| v as usize >= positions.len()) {
            return Err(bad("the generic triangles refer to missing vertices".into()));
        }
        let regions: Vec<Region> = bundle
            .u32("generic/regions")?
            .1
            .iter()
            .map(|&r| Region::ALL.get(r as usize).copied().ok_or_else(|| bad(format!("region index {r}"))))
            .collect::<Result<_, _>>()?;
        let feature_points = Vec::<FeaturePoint>::deserialize(&manifest["feature_points"])
            .map_err(|e| bad(format!("feature points: {e}")))?;
        let generic = GenericModel { mesh: Mesh::new(positions, triangles), feature_points, regions };
        let levels_count = manifest["levels"].as_array().map_or(0, Vec::len);
        if levels_count != crate::synth::compile::LEVELS + 1 {
            return Err(bad(format!("{levels_count} mesh levels, expected {}", crate::synth::compile::LEVELS + 1)));
        }
        let hierarchy =
            Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, crate::synth::compile::LEVELS);
        for (l, info) in manifest["levels"].as_array().into_iter().flatten().enumerate() {
            if info["vertices"].as_u64() != Some(hierarchy.vertex_counts[l] as u64) {
                return Err(bad(format!("level {l} vertex count does not match its subdivision")));
            }
        }
        let n = *hierarchy.vertex_counts.last().expect("levels");
        let m = manifest["examples"].as_array().map_or(0, Vec::len);
        let check_shape = |name: &str, expected: &[usize]| -> Result<(), ModelError> {
            let (found, _) = match bundle.f32(name) {
                Ok(v) => (v.0.to_vec(), ()),
                Err(_) => (bundle.u8(name)?.0.to_vec(), ()),
            };
            if found != expected {
                return Err(bad(format!("array {name} has shape {found:?}, expected {expected:?}")));
            }
            Ok(())
        };
        check_shape("shape/mean", &[n, 3])?;
        check_shape("shape/examples", &[m, n, 3])?;
        check_shape("texture/mean", &[HEIGHT, WIDTH, 3])?;
        check_shape("texture/examples", &[m, HEIGHT, WIDTH, 3])?;
        Self::skin_tone_arrays(&bundle)?.check().map_err(bad)?;
        let measurements = matrix("measurements/examples")?;
        let attributes = matrix("attributes/examples")?;
        if measurements.shape() != (m, MEASUREMENTS.len()) || attributes.shape() != (m, ATTRIBUTES.len()) {
            return Err(bad("example measurement or attribute tables have the wrong size".into()));
        }

        // The rest is two independent halves of one to two milliseconds each, run on two
        // threads: the features' statistics, the examples and the description (small tables
        // and the manifest) on a second one; the level meshes, the measurer's adjacency and
        // the rounded mean texture (the hierarchy and the large arrays, mostly fresh memory)
        // here, which measured faster than the other way round. Errors are still reported in
        // the order one thread would meet them: levels, statistics, mean texture.
        let derived = || {
            let levels = (0..=crate::synth::compile::LEVELS)
                .map(|l| {
                    let flat = bundle.f32(&format!("level{l}/uvs"))?.1;
                    let uvs: &[[f32; 2]] = bytemuck::cast_slice(&flat[..flat.len() / 2 * 2]);
                    if uvs.len() != hierarchy.vertex_counts[l] {
                        return Err(bad(format!("level {l} has {} texture coordinates", uvs.len())));
                    }
                    let triangles = hierarchy.triangles[l].clone();
                    let split = crate::gltf::SeamSplit::new(&triangles, uvs);
                    Ok(LevelMesh { level: l as u8, vertex_count: uvs.len(), triangles, split })
                })
                .collect::<Result<Vec<_>, ModelError>>();
            let measurer = crate::anthropometry::Measurer::new(&generic, &hierarchy, crate::synth::compile::LEVELS);
            let level_regions =
                crate::blend::regions_at_level(&generic.regions, &hierarchy, crate::synth::compile::LEVELS);
            let landmark_places = crate::anthropometry::measurement_landmark_places(
                &generic,
                &hierarchy,
                crate::synth::compile::LEVELS,
                &level_regions,
            );
            let mean_texels = bundle.f32("texture/mean").map(|(_, v)| round_texels(v));
            (levels, (measurer, landmark_places), mean_texels)
        };
        let statistics = || -> Result<Statistics, ModelError> {
            let control = |v: &Value, id: &'static str, unit: &'static str| -> Result<Control, ModelError> {
                let num = |x: &Value, what: &str| x.as_f64().ok_or_else(|| bad(format!("{id}: no {what}")));
                Ok(Control {
                    id,
                    unit,
                    min: num(&v["accepted"]["min"], "accepted min")?,
                    max: num(&v["accepted"]["max"], "accepted max")?,
                })
            };
            let features = manifest["features"].as_array().map_or(&[][..], Vec::as_slice);
            if features.len() != Region::FEATURES.len() {
                return Err(bad(format!("{} features, expected {}", features.len(), Region::FEATURES.len())));
            }
            let rbf = |prefix: &str| -> Result<Rbf, ModelError> {
                let affine = matrix(&format!("{prefix}/rbf_affine"))?;
                Rbf::from_parts(
                    Kernel::Multiquadric,
                    matrix(&format!("{prefix}/rbf_centres"))?,
                    f64s(&format!("{prefix}/rbf_rho"))?.1,
                    matrix(&format!("{prefix}/rbf_weights"))?,
                    (affine.nrows() > 0).then_some(affine),
                )
                .map_err(|e| bad(format!("{prefix} control map: {e}")))
            };
            let mut shape = Vec::new();
            let mut texture = Vec::new();
            let mut blends = Vec::new();
            let mut region_pixels = Vec::new();
            let mut presets = HashMap::new();
            for (fi, &region) in Region::FEATURES.iter().enumerate() {
                let info = &features[fi];
                if info["id"] != region.name() {
                    return Err(bad(format!("feature {fi} is {}, expected {}", info["id"], region.name())));
                }
                let name = region.name();
                let sp = format!("shape/{name}");
                let indices: Vec<usize> =
                    (0..MEASUREMENTS.len()).filter(|&j| MEASUREMENTS[j].feature == region).collect();
                let listed = info["measurements"].as_array().map_or(&[][..], Vec::as_slice);
                if listed.len() != indices.len() {
                    return Err(bad(format!("{name} has {} measurements, expected {}", listed.len(), indices.len())));
                }
                let controls = indices
                    .iter()
                    .zip(listed)
                    .map(|(&j, v)| control(v, MEASUREMENTS[j].id, MEASUREMENTS[j].unit.symbol()))
                    .collect::<Result<Vec<_>, _>>()?;
                let raw = DMatrix::from_fn(m, indices.len(), |i, q| measurements[(i, indices[q])]);
                let gaussian = Gaussian::fit(&raw).map_err(|e| bad(format!("{name}: {e}")))?;
                let map = rbf(&sp)?;
                let vertices = u32s(&format!("{sp}/vertices"))?;
                if bundle.f32(&format!("{sp}/mean"))?.1.len() != vertices.len() * 3 {
                    return Err(bad(format!("{sp}/mean does not match the region's {} vertices", vertices.len())));
                }
                let (bshape, basis) = bundle.f32(&format!("{sp}/basis"))?;
                let modes = bshape[0];
                if bshape != [modes, vertices.len() * 3] || basis.len() != modes * vertices.len() * 3 {
                    return Err(bad(format!("{sp}/basis has shape {bshape:?}")));
                }
                if map.weights().ncols() != modes || map.dimension() != indices.len() {
                    return Err(bad(format!("{name} control map does not match its PCA")));
                }
                let jacobian = matrix(&format!("{sp}/jacobian"))?;
                if jacobian.shape() != (MEASUREMENTS.len(), modes) {
                    return Err(bad(format!(
                        "{sp}/jacobian is {} × {}, expected {} × {modes} (every measurement by every mode)",
                        jacobian.nrows(),
                        jacobian.ncols(),
                        MEASUREMENTS.len()
                    )));
                }
                let measured_at_mean = DVector::from_vec(f64s(&format!("{sp}/measured_at_mean"))?.1);
                let mode_sd = f64s(&format!("{sp}/mode_sd"))?.1;
                if measured_at_mean.len() != indices.len() || mode_sd.len() != modes {
                    return Err(bad(format!(
                        "{sp}: {} measurements at the mean and {} mode SDs, expected {} and {modes}",
                        measured_at_mean.len(),
                        mode_sd.len(),
                        indices.len()
                    )));
                }
                let blend = ShapeBlend::from_arrays(
                    region,
                    &ShapeBlendArrays {
                        vertices: bundle.u32(&format!("{sp}/blend_vertices"))?.1.to_vec(),
                        feature_vertices: bundle.u32(&format!("{sp}/blend_sources"))?.1.to_vec(),
                        weights: bundle.f32(&format!("{sp}/blend_weights"))?.1.to_vec(),
                    },
                )
                .map_err(|e| bad(format!("{e}")))?;
                if vertices.iter().any(|&v| v as usize >= n) {
                    return Err(bad(format!("{name} region vertex out of range")));
                }
                // The blend table numbers feature vertices by their place in this list.
                if !vertices.windows(2).all(|w| w[0] < w[1]) {
                    return Err(bad(format!("{name} region vertices are not in ascending order")));
                }
                blend.check(n, &vertices).map_err(|e| bad(format!("{name} shape blend: {e}")))?;
                let blend_zone = blend.zone();
                // Eq. 4 divides each measurement by its maximum before the map sees it.
                let maxima = f64s(&format!("{sp}/maxima"))?.1;
                if maxima.len() != indices.len() || maxima.iter().any(|m| !(m.is_finite() && *m > 0.0)) {
                    return Err(bad(format!(
                        "{sp}/maxima must be {} positive numbers, one per measurement",
                        indices.len()
                    )));
                }
                shape.push(ShapeFeature {
                    region,
                    measurements: indices,
                    controls,
                    maxima,
                    gaussian,
                    map,
                    jacobian,
                    measured_at_mean,
                    mode_sd,
                    modes,
                    vertices,
                    blend,
                    blend_zone,
                    seen: raw.column_iter().map(|c| (c.min(), c.max())).collect(),
                });

                let tp = format!("texture/{name}");
                let attr_indices: Vec<usize> =
                    (0..ATTRIBUTES.len()).filter(|&j| ATTRIBUTES[j].feature.name() == name).collect();
                let listed = info["attributes"].as_array().map_or(&[][..], Vec::as_slice);
                if listed.len() != attr_indices.len() {
                    return Err(bad(format!(
                        "{name} has {} attributes, expected {}",
                        listed.len(),
                        attr_indices.len()
                    )));
                }
                let controls = attr_indices
                    .iter()
                    .zip(listed)
                    .map(|(&j, v)| control(v, ATTRIBUTES[j].id, ""))
                    .collect::<Result<Vec<_>, _>>()?;
                let raw = DMatrix::from_fn(m, attr_indices.len(), |i, q| attributes[(i, attr_indices[q])]);
                let gaussian = Gaussian::fit(&raw).map_err(|e| bad(format!("{name} attributes: {e}")))?;
                let map = rbf(&tp)?;
                let pixels = bundle.u32(&format!("{tp}/pixels"))?.1;
                if bundle.f32(&format!("{tp}/mean"))?.1.len() != pixels.len() * 3 {
                    return Err(bad(format!("{tp}/mean does not match the region's {} pixels", pixels.len())));
                }
                let (bshape, _) = bundle.f32(&format!("{tp}/basis"))?;
                let tmodes = bshape[0];
                if bshape != [tmodes, pixels.len() * 3] || map.weights().ncols() != tmodes {
                    return Err(bad(format!("{tp}/basis has shape {bshape:?}")));
                }
                if map.dimension() != attr_indices.len() {
                    return Err(bad(format!(
                        "{name} texture control map takes {} inputs, the feature has {} attributes",
                        map.dimension(),
                        attr_indices.len()
                    )));
                }
                if pixels.iter().any(|&p| p as usize >= WIDTH * HEIGHT) {
                    return Err(bad(format!("{name} texture pixel out of range")));
                }
                // Eq. 13's profile is 1 at the boundary and 0 at ring N only for N ≥ 1 and
                // κ > 0; anything else would blend with NaN and paint the rings black.
                let rings = manifest["texture"]["rings"].as_u64().filter(|&r| r >= 1).map(|r| r as usize);
                let kappa = manifest["texture"]["kappa"].as_f64().filter(|k| k.is_finite() && *k > 0.0);
                let (Some(rings), Some(kappa)) = (rings, kappa) else {
                    return Err(bad(format!(
                        "the manifest's texture blending needs rings ≥ 1 and a finite kappa > 0, it has {} and {}",
                        manifest["texture"]["rings"], manifest["texture"]["kappa"]
                    )));
                };
                let blend = TextureBlend::from_arrays(
                    region,
                    WIDTH,
                    HEIGHT,
                    rings,
                    kappa,
                    bundle.u32(&format!("{tp}/blend_pixels"))?.1,
                    bundle.u32(&format!("{tp}/blend_ring_starts"))?.1,
                    bundle.u32(&format!("{tp}/blend_neighbor_starts"))?.1,
                    bundle.u32(&format!("{tp}/blend_neighbors"))?.1,
                    bundle.f32(&format!("{tp}/blend_factors"))?.1,
                )
                .map_err(|e| bad(format!("{e}")))?;
                blends.push(blend);
                region_pixels.push(pixels);
                texture.push(TextureFeature {
                    region,
                    attributes: attr_indices,
                    controls,
                    gaussian,
                    map,
                    modes: tmodes,
                });

                let shape_rows = matrix(&format!("presets/{name}/shape"))?;
                let texture_rows = matrix(&format!("presets/{name}/texture"))?;
                for (row, p) in info["presets"].as_array().into_iter().flatten().enumerate() {
                    let id = p["id"].as_str().ok_or_else(|| bad(format!("{name} preset {row} has no id")))?.to_string();
                    let values = |key: &str, ids: Vec<&str>| -> Result<Vec<f64>, ModelError> {
                        ids.iter()
                            .map(|k| p[key][k].as_f64().ok_or_else(|| bad(format!("preset {id} has no {key} {k}"))))
                            .collect()
                    };
                    let mids: Vec<&str> = shape[fi].measurements.iter().map(|&j| MEASUREMENTS[j].id).collect();
                    let aids: Vec<&str> = texture[fi].attributes.iter().map(|&j| ATTRIBUTES[j].id).collect();
                    if row >= shape_rows.nrows() || row >= texture_rows.nrows() {
                        return Err(bad(format!("preset {id} has no coefficients")));
                    }
                    let info = PresetInfo {
                        feature: fi,
                        measurements: values("measurements", mids)?,
                        attributes: values("attributes", aids)?,
                        row,
                    };
                    presets.insert(id, info);
                }
            }
            let joint = Gaussian::fit(&DMatrix::from_fn(m, MEASUREMENTS.len() + ATTRIBUTES.len(), |i, j| {
                if j < MEASUREMENTS.len() {
                    measurements[(i, j)]
                } else {
                    attributes[(i, j - MEASUREMENTS.len())]
                }
            }))
            .map_err(|e| bad(format!("joint statistics: {e}")))?;

            let examples: Vec<Value> = manifest["examples"].as_array().cloned().unwrap_or_default();
            let example_index: HashMap<String, usize> = examples
                .iter()
                .enumerate()
                .filter_map(|(i, e)| e["id"].as_str().map(|id| (id.to_string(), i)))
                .collect();
            if example_index.contains_key(AVERAGE) {
                return Err(bad(format!("an example is called {AVERAGE}")));
            }
            let regions_by_level = (0..=crate::synth::compile::LEVELS)
                .map(|l| {
                    let count = hierarchy.vertex_counts[l] as u32;
                    shape
                        .iter()
                        .map(|f| {
                            let keep = |v: &Vec<u32>| v.iter().copied().filter(|&x| x < count).collect::<Vec<u32>>();
                            (keep(&f.vertices), keep(&f.blend_zone))
                        })
                        .collect()
                })
                .collect();
            // The manifest without the feature points (never copied), plus the bundle's identity.
            let mut description = match manifest.as_object() {
                Some(obj) => Value::Object(
                    obj.iter().filter(|(k, _)| *k != "feature_points").map(|(k, v)| (k.clone(), v.clone())).collect(),
                ),
                None => manifest.clone(),
            };
            if let Some(obj) = description.as_object_mut() {
                obj.insert("bundle".into(), json!(bundle.id()));
                obj.insert("format_version".into(), json!(crate::bundle::FORMAT_VERSION));
            }
            let texture_blends =
                TextureBlends::new(blends, &region_pixels).map_err(|e| bad(format!("texture blends: {e}")))?;
            Ok(Statistics {
                shape,
                texture,
                texture_blends,
                presets,
                joint,
                examples,
                example_index,
                regions: regions_by_level,
                description,
            })
        };
        let ((levels, (measurer, landmark_places), mean_texels), statistics) = std::thread::scope(|scope| {
            match std::thread::Builder::new().name("model-statistics".into()).spawn_scoped(scope, statistics) {
                Ok(thread) => {
                    let derived = derived();
                    (derived, thread.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
                }
                // No thread to be had: both halves here, one after the other.
                Err(_) => (derived(), statistics()),
            }
        });
        let levels = levels?;
        let Statistics {
            shape,
            texture,
            texture_blends,
            presets,
            joint,
            examples,
            example_index,
            regions,
            description,
        } = statistics?;
        let mean_texels = mean_texels?;
        let mut feature_of_vertex = vec![None; levels[crate::synth::compile::LEVELS].vertex_count];
        for (fi, f) in shape.iter().enumerate() {
            for &v in &f.vertices {
                feature_of_vertex[v as usize] = Some(fi as u8);
            }
        }
        let reaches = std::array::from_fn(|f| {
            std::array::from_fn(|g| {
                f != g && shape[f].blend_zone.iter().any(|v| shape[g].vertices.binary_search(v).is_ok())
            })
        });
        Ok(Model {
            bundle,
            description,
            generic,
            hierarchy,
            levels,
            shape,
            texture,
            texture_blends,
            joint,
            examples,
            example_index,
            presets,
            regions,
            measurements,
            attributes,
            correction: true,
            measurer,
            landmark_places,
            reaches,
            feature_of_vertex,
            mean_texels,
        })
    }

    /// Turns the correction step off (or on again): `facesynth validate` reports the
    /// control accuracy of the RBF alone beside the corrected one.
    pub fn set_correction(&mut self, on: bool) {
        self.correction = on;
    }

    /// A face as a renderable mesh (positions, triangles and texture coordinates).
    pub fn mesh(&self, face: &Face) -> Mesh {
        let l = face.level as usize;
        let positions = face.positions.iter().map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
        let mut mesh = Mesh::new(positions, self.levels[l].triangles.clone());
        let uvs = self.bundle.f32(&format!("level{l}/uvs")).expect("checked at load").1;
        mesh.uvs = Some(uvs.chunks_exact(2).map(|c| [c[0], c[1]]).collect());
        mesh
    }

    pub fn bundle_id(&self) -> &str {
        self.bundle.id()
    }

    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// The `GET /v1/model` body.
    pub fn description(&self) -> &Value {
        &self.description
    }

    pub fn example_ids(&self) -> Vec<&str> {
        self.examples.iter().filter_map(|e| e["id"].as_str()).collect()
    }

    /// The `GET /v1/examples/{id}` body, `None` for an unknown id.
    pub fn example(&self, id: &str) -> Option<Value> {
        let &i = self.example_index.get(id)?;
        let mut v = self.examples[i].clone();
        v["measurements"] = MEASUREMENTS
            .iter()
            .enumerate()
            .map(|(j, d)| (d.id.to_string(), json!(self.measurements[(i, j)])))
            .collect::<serde_json::Map<_, _>>()
            .into();
        v["attributes"] = ATTRIBUTES
            .iter()
            .enumerate()
            .map(|(j, d)| (d.id.to_string(), json!(self.attributes[(i, j)])))
            .collect::<serde_json::Map<_, _>>()
            .into();
        Some(v)
    }

    /// The mesh of a level (0, 1, 2). Panics on another level (requests are checked).
    pub fn level(&self, level: u8) -> &LevelMesh {
        &self.levels[level as usize]
    }

    /// The vertices of a feature's region at a level (`None` for an unknown feature).
    pub fn region_vertices(&self, level: u8, feature: &str) -> Option<&[u32]> {
        Some(&self.regions.get(level as usize)?.get(feature_index(feature)?)?.0)
    }

    /// Where the landmarks of measurement `index` (into `MEASUREMENTS`) lie: in which
    /// features (`Region::FEATURES` order: eyes, nose, mouth, chin), and whether on the
    /// skin outside them.
    pub fn landmark_places(&self, index: usize) -> Option<crate::anthropometry::LandmarkPlaces> {
        self.landmark_places.get(index).copied()
    }

    /// The vertices outside the region that the feature's blend (appendix B) may move.
    pub fn blend_zone(&self, level: u8, feature: &str) -> Option<&[u32]> {
        Some(&self.regions.get(level as usize)?.get(feature_index(feature)?)?.1)
    }

    /// The 52 measurements (`anthropometry::MEASUREMENTS` order) of a level-2 head (mm),
    /// by the reference implementation (`anthropometry::measure_all`, which locates every
    /// landmark by search), not the correction step's shortcut: tests and `validate` check
    /// the correction with an independent measurement.
    pub fn measure_positions(&self, positions: &[[f32; 3]]) -> anyhow::Result<Vec<f64>> {
        let n = *self.hierarchy.vertex_counts.last().expect("levels");
        anyhow::ensure!(positions.len() == n, "{} positions for a level-2 head of {n} vertices", positions.len());
        let p: Vec<Point3<f64>> =
            positions.iter().map(|q| Point3::new(q[0] as f64, q[1] as f64, q[2] as f64)).collect();
        crate::synth::build::measure(&self.generic, &self.hierarchy, &p)
    }

    /// A strong validator of the response to a request: the program version, bundle id
    /// and the canonical request, hashed. Equal keys ⇒ byte-identical bodies.
    pub fn cache_key(&self, canonical_request: &Value) -> String {
        let mut h = blake3::Hasher::new();
        h.update(GENERATOR.as_bytes());
        h.update(b"\0");
        h.update(self.bundle.id().as_bytes());
        h.update(b"\0");
        h.update(serde_json::to_string(canonical_request).expect("JSON values serialize").as_bytes());
        h.finalize().to_hex().to_string()
    }

    pub fn synthesize(&self, request: &SynthesizeRequest) -> Result<Face, RequestError> {
        self.make(self.resolve_synthesis(request)?)
    }

    pub fn transfer(&self, request: &TransferRequest) -> Result<Face, RequestError> {
        self.make(self.resolve_transfer(request)?)
    }

    /// Checks and resolves a synthesize request: every id found, every value in range,
    /// the random draws made. All that can refuse a request happens here, in about
    /// 0.1 ms, so the service does it before taking a synthesis slot: a request that can
    /// never succeed is answered 4xx under load as it is when idle.
    pub fn resolve_synthesis(&self, request: &SynthesizeRequest) -> Result<Resolved, RequestError> {
        let started = Instant::now();
        request.output.check()?;
        let (base, plans) = self.compile_face(&request.face(), "")?;
        Ok(Resolved::since(started, base, plans, request.output, request.canonical()))
    }

    /// Makes the face a resolved request describes.
    pub fn make(&self, resolved: Resolved) -> Result<Face, RequestError> {
        let Resolved { base, plans, output, canonical, resolve_seconds } = resolved;
        self.execute(base, plans, &output, canonical, resolve_seconds)
    }

    /// [`Model::resolve_synthesis`] for a transfer request.
    pub fn resolve_transfer(&self, request: &TransferRequest) -> Result<Resolved, RequestError> {
        let started = Instant::now();
        let (base, mut plans) = self.compile_face(&request.source, "/source")?;
        let mut seen = [false; 4];
        for (i, item) in request.features.iter().enumerate() {
            let at = format!("/features/{i}");
            let fi = feature_index(&item.feature).ok_or_else(|| {
                RequestError::invalid(
                    format!("{at}/feature"),
                    format!("unknown feature {:?}; the features are {}", item.feature, feature_list()),
                )
            })?;
            if std::mem::replace(&mut seen[fi], true) {
                return Err(RequestError::invalid(
                    format!("{at}/feature"),
                    format!("{} is transferred twice; give each feature once", item.feature),
                ));
            }
            if !item.shape && !item.texture {
                return Err(RequestError::invalid(at, "neither shape nor texture is transferred; set one to true"));
            }
            let source = match (&item.from.example, &item.from.preset) {
                (Some(e), None) => Source::Example(self.example_index.get(e).copied().ok_or_else(|| {
                    RequestError::not_found(format!("{at}/from/example"), format!("no example {e:?} in this model"))
                })?),
                (None, Some(p)) => {
                    let preset = self.presets.get(p).ok_or_else(|| {
                        RequestError::not_found(format!("{at}/from/preset"), format!("no preset {p:?} in this model"))
                    })?;
                    if preset.feature != fi {
                        return Err(RequestError::invalid(
                            format!("{at}/from/preset"),
                            format!(
                                "{p} is a {} preset, not a {} one",
                                Region::FEATURES[preset.feature].name(),
                                item.feature
                            ),
                        ));
                    }
                    Source::Preset(preset)
                }
                _ => {
                    return Err(RequestError::invalid(
                        format!("{at}/from"),
                        "give exactly one of `example` and `preset`",
                    ))
                }
            };
            let plan = &mut plans[fi];
            let (sf, tf) = (&self.shape[fi], &self.texture[fi]);
            if item.shape {
                plan.shape = match (item.mode, &source) {
                    (TransferMode::Exact, Source::Example(e)) => ShapePlan::Exact(*e),
                    (TransferMode::Exact, Source::Preset(p)) => ShapePlan::Coefficients {
                        a: self.preset_row(p, "shape"),
                        specified: Vec::new(),
                        eta: 1.0,
                        about: None,
                    },
                    (TransferMode::Measurements, _) => {
                        let values = source.measurements(self, fi);
                        let specified: Vec<(usize, f64)> = values.iter().copied().enumerate().collect();
                        let a = self.shape_coefficients(sf, &DVector::from_vec(values));
                        ShapePlan::Coefficients { a, specified, eta: 1.0, about: None }
                    }
                };
                plan.resolved["shape"] = json!(item.mode);
                plan.resolved["measurements"] = named(&sf.controls, &source.measurements(self, fi));
                plan.resolved["specified"] = json!(sf.controls.iter().map(|c| c.id).collect::<Vec<_>>());
                plan.resolved["caricature"] = json!(1.0);
            }
            if item.texture {
                plan.skin = SkinPlan::Brought;
                plan.texture = match (item.mode, &source) {
                    (TransferMode::Exact, Source::Example(e)) => TexturePlan::Exact(*e),
                    (TransferMode::Exact, Source::Preset(p)) => {
                        TexturePlan::Coefficients { b: self.preset_row(p, "texture"), about: None }
                    }
                    (TransferMode::Measurements, _) => {
                        TexturePlan::Coefficients { b: tf.map.eval(&source.attributes(self, fi)), about: None }
                    }
                };
                plan.resolved["texture"] = json!(item.mode);
                plan.resolved["attributes"] = named(&tf.controls, &source.attributes(self, fi));
                // All given, by the source, as `specified` says of the measurements.
                plan.resolved["specified_attributes"] = json!(tf.controls.iter().map(|c| c.id).collect::<Vec<_>>());
            }
            plan.resolved["from"] = serde_json::to_value(&item.from).expect("serializes");
        }
        request.output.check()?;
        Ok(Resolved::since(started, base, plans, request.output, request.canonical()))
    }

    fn preset_row(&self, preset: &PresetInfo, kind: &str) -> DVector<f64> {
        let name = format!("presets/{}/{kind}", Region::FEATURES[preset.feature].name());
        let (shape, data) = self.bundle.f64(&name).expect("checked at load");
        DVector::from_column_slice(&data[preset.row * shape[1]..(preset.row + 1) * shape[1]])
    }

    /// Eq. 4–8: real-unit measurements → normalized → the RBF's eigen-coefficients.
    fn shape_coefficients(&self, f: &ShapeFeature, resolved: &DVector<f64>) -> DVector<f64> {
        let q: Vec<f64> = resolved.iter().zip(&f.maxima).map(|(v, m)| v / m).collect();
        f.map.eval(&q)
    }

    /// The correction step. The control maps follow the examples, not the measurements
    /// asked, so a requested measurement is otherwise met only roughly (docs/validation.md
    /// has both). A few Gauss–Newton rounds pull the *specified* measurements of every
    /// feature onto their targets (residuals in population SDs), solving for the
    /// coefficients of all the features asked at once: some measurements reach into a
    /// neighbour (the nasolabial angle ends on the mouth's labrale superius, the mouth's
    /// heights start at the nose and end on the chin), and features corrected one after
    /// the other pull against each other. Each round re-measures the whole head (with the
    /// shared topology and located landmarks that is a fraction of a millisecond) and
    /// steps with the specified rows of the 52 × Σk Jacobian at the average head. The PCA prior
    /// w Σ ((a − a₀)_k / sd_k)² anchors every feature at its map's answer a₀, so many
    /// specified measurements that the features cannot all meet exactly do not drag them
    /// away; a step that does not lower the objective is halved, so a measurement that is
    /// not smooth in the coefficients cannot throw the shape away. The unedited
    /// neighbours an edit reaches are unknowns too ([`Model::kept_neighbours`]), anchored
    /// at the base's own shape, their own measurements their targets.
    ///
    /// `fixed` is the head with every other feature placed (blends are additive:
    /// appendix B, eq. 11), `rest` the base before any edit. Returns each unknown's
    /// coefficients (before η) and, when the step ran, `fixed` with the unknowns placed
    /// at them (at η = 1), which it measured last.
    fn correct(
        &self,
        rest: &[Point3<f64>],
        fixed: &[Point3<f64>],
        unknowns: &[Unknown],
    ) -> (Vec<DVector<f64>>, Option<Vec<Point3<f64>>>) {
        let split = |a: &DVector<f64>| -> Vec<DVector<f64>> {
            let mut offset = 0;
            unknowns
                .iter()
                .map(|u| {
                    let k = self.shape[u.fi].modes;
                    offset += k;
                    a.rows(offset - k, k).into_owned()
                })
                .collect()
        };
        let a0 = DVector::from_iterator(
            unknowns.iter().map(|u| u.anchor.len()).sum(),
            unknowns.iter().flat_map(|u| u.anchor.iter().copied()),
        );
        if !self.correction {
            return (split(&a0), None);
        }
        // One row per specified measurement: its index among the 52, its target and the
        // inverse of its population SD (millimetres and degrees do not compare, and a
        // measurement with a narrow range must count as much as one with a wide one).
        let rows: Vec<(usize, f64, f64)> = unknowns
            .iter()
            .flat_map(|u| {
                let f = &self.shape[u.fi];
                u.specified
                    .iter()
                    .map(move |&(q, target)| (f.measurements[q], target, u.weight / f.gaussian.sd(q).max(1e-9)))
            })
            .collect();
        let indices: Vec<usize> = rows.iter().map(|r| r.0).collect();
        let columns: Vec<(usize, usize)> =
            unknowns.iter().flat_map(|u| (0..self.shape[u.fi].modes).map(move |c| (u.fi, c))).collect();
        let js = DMatrix::from_fn(rows.len(), columns.len(), |r, c| {
            let (fi, mode) = columns[c];
            self.shape[fi].jacobian[(rows[r].0, mode)] * rows[r].2
        });
        let prior = DMatrix::from_diagonal(&DVector::from_iterator(
            columns.len(),
            columns.iter().map(|&(fi, c)| PRIOR_WEIGHT / (self.shape[fi].mode_sd[c].powi(2)).max(1e-12)),
        ));
        let Some(solver) = (js.transpose() * &js + &prior).cholesky() else { return (split(&a0), None) };
        let mut scratch = Mesh::new(fixed.to_vec(), self.levels[crate::synth::compile::LEVELS].triangles.clone());
        let residual_at = |a: &DVector<f64>, scratch: &mut Mesh| -> Option<DVector<f64>> {
            scratch.positions.copy_from_slice(fixed);
            for (u, coefficients) in unknowns.iter().zip(split(a)) {
                let region = self.shape_at(u.fi, &u.origin, &coefficients, 1.0);
                self.place(u.fi, rest, &mut scratch.positions, &region, &u.spares);
            }
            let now = self.measurer.measure(scratch, &indices).ok()?;
            Some(DVector::from_iterator(rows.len(), rows.iter().zip(now).map(|(&(_, target, w), v)| (target - v) * w)))
        };
        // The objective: Σ_j (r_j(a) / sd_j)² + w Σ_k ((a − a₀)_k / sd_k)².
        let objective = |r: &DVector<f64>, a: &DVector<f64>| r.norm_squared() + (a - &a0).dot(&(&prior * (a - &a0)));
        let mut a = a0.clone();
        let Some(mut residual) = residual_at(&a, &mut scratch) else { return (split(&a0), None) };
        // The head at `a`, kept so that the caller need not place the features again.
        let mut placed = fixed.to_vec();
        std::mem::swap(&mut placed, &mut scratch.positions);
        let mut scale = 1.0;
        for _ in 0..CORRECTION_ROUNDS {
            let gradient = js.transpose() * &residual - &prior * (&a - &a0);
            let trial = &a + solver.solve(&gradient) * scale;
            match residual_at(&trial, &mut scratch) {
                Some(r) if objective(&r, &trial) < objective(&residual, &a) => {
                    a = trial;
                    residual = r;
                    std::mem::swap(&mut placed, &mut scratch.positions);
                }
                _ => scale *= 0.5,
            }
        }
        (split(&a), Some(placed))
    }

    /// Adds feature `fi`'s change from `rest` (the base before any edit) to `region` to
    /// `head`, and blends it into the skin and the nearby features' borders around it
    /// (appendix B). Every feature's change and blend add up (eq. 11), so the features
    /// may be placed in any order, each once.
    /// The blend leaves the vertices of the features `spares` names alone.
    fn place(
        &self,
        fi: usize,
        rest: &[Point3<f64>],
        head: &mut [Point3<f64>],
        region: &[Point3<f64>],
        spares: &[bool; 4],
    ) {
        let f = &self.shape[fi];
        let displacement: Vec<Vector3<f64>> =
            f.vertices.iter().zip(region).map(|(&v, p)| p - rest[v as usize]).collect();
        for (&v, d) in f.vertices.iter().zip(&displacement) {
            head[v as usize] += d;
        }
        if spares.iter().any(|&s| s) {
            f.blend.apply_where(&displacement, head, |v| {
                self.feature_of_vertex[v as usize].is_none_or(|g| !spares[g as usize])
            });
        } else {
            f.blend.apply(&displacement, head);
        }
    }

    /// Checks a face request and turns it into a plan per feature.
    fn compile_face(&self, face: &FaceRequest, pointer: &str) -> Result<(Base, Vec<FeaturePlan>), RequestError> {
        // The canonical face, so that requests with one canonical form (one ETag) resolve
        // to the same provenance: a random feature with every measurement given is
        // synthesized, not random. It rewrites only valid parts, so errors still point
        // into the caller's request.
        let face = &face.normalized();
        let base = if face.base == AVERAGE {
            Base::Average
        } else {
            Base::Example(*self.example_index.get(&face.base).ok_or_else(|| {
                RequestError::not_found(
                    format!("{pointer}/base"),
                    format!("no example {:?} in this model; use \"average\" or an id from /v1/model", face.base),
                )
            })?)
        };
        for name in face.features.keys() {
            if feature_index(name).is_none() {
                return Err(RequestError::invalid(
                    format!("{pointer}/features/{}", pointer_token(name)),
                    format!("unknown feature {name:?}; the features are {}", feature_list()),
                ));
            }
        }
        let mut random = [false; 4];
        if let Some(r) = &face.random {
            match &r.features {
                None => random = [true; 4],
                Some(list) => {
                    for (i, name) in list.iter().enumerate() {
                        let fi = feature_index(name).ok_or_else(|| {
                            RequestError::invalid(
                                format!("{pointer}/random/features/{i}"),
                                format!("unknown feature {name:?}; the features are {}", feature_list()),
                            )
                        })?;
                        random[fi] = true;
                    }
                }
            }
        }
        // Every specified control, in joint (measurement, then attribute) numbering.
        let empty = FeatureRequest::default();
        let mut specified_measurements: Vec<Vec<(usize, f64)>> = Vec::new();
        let mut specified_attributes: Vec<Vec<(usize, f64)>> = Vec::new();
        let mut joint_known: Vec<(usize, f64)> = Vec::new();
        for (fi, region) in Region::FEATURES.iter().enumerate() {
            let fr = face.features.get(region.name()).unwrap_or(&empty);
            let at = format!("{pointer}/features/{}", region.name());
            let (sm, sa) = self.check_feature(fi, fr, &at)?;
            for &(q, v) in &sm {
                joint_known.push((self.shape[fi].measurements[q], v));
            }
            for &(q, v) in &sa {
                joint_known.push((MEASUREMENTS.len() + self.texture[fi].attributes[q], v));
            }
            specified_measurements.push(sm);
            specified_attributes.push(sa);
        }
        // Random faces: the unspecified controls of the random features drawn jointly.
        let mut drawn: HashMap<usize, f64> = HashMap::new();
        // Nothing to draw (no random feature, or every control of them given) draws
        // nothing, not even a conditioning that could fail: a `random` naming no feature
        // has the canonical form of no `random`, and must get the same answer.
        let anything_random = face.random.is_some()
            && (0..4).any(|fi| random[fi] && specified_measurements[fi].len() < self.shape[fi].measurements.len());
        if let Some(r) = face.random.as_ref().filter(|_| anything_random) {
            let mut unknown: Vec<usize> = Vec::new();
            for fi in (0..4).filter(|&fi| random[fi]) {
                for (q, &j) in self.shape[fi].measurements.iter().enumerate() {
                    if !specified_measurements[fi].iter().any(|s| s.0 == q) {
                        unknown.push(j);
                    }
                }
            }
            joint_known.sort_by_key(|k| k.0);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(r.seed);
            let values = self
                .joint
                .sample_conditional(&joint_known, &unknown, || rand_distr::StandardNormal.sample(&mut rng))
                .map_err(|e| RequestError::invalid(format!("{pointer}/random"), format!("{e}")))?;
            drawn = unknown.into_iter().zip(values).collect();
        }

        let mut plans = Vec::new();
        for (fi, region) in Region::FEATURES.iter().enumerate() {
            let at = format!("{pointer}/features/{}", region.name());
            let fr = face.features.get(region.name());
            let (sf, tf) = (&self.shape[fi], &self.texture[fi]);
            let sm = &specified_measurements[fi];
            let sa = &specified_attributes[fi];
            let eta = fr.and_then(|f| f.caricature).unwrap_or(1.0);
            let mut resolved = json!({"random": random[fi]});
            // An example's feature that is edited (not drawn) starts from the example: its
            // unspecified controls from its own values, its shape and texture from its own
            // (`about`). The average head has no person to keep: its completion is the
            // conditional mean, its feature the map's answer.
            let person = match base {
                Base::Example(_) if !random[fi] => Some(base),
                _ => None,
            };
            // Shape.
            let (shape_plan, measured) = if !sm.is_empty() || random[fi] {
                let origin = match person {
                    Some(b) => DVector::from_vec(self.base_measurements(b, fi)),
                    None => sf.gaussian.mean.clone(),
                };
                let complete = |known: &[(usize, f64)]| -> Result<DVector<f64>, RequestError> {
                    let completed = sf
                        .gaussian
                        .complete_from(&origin, known)
                        .map_err(|e| RequestError::invalid(format!("{at}/measurements"), format!("{e}")))?;
                    // Held to the accepted range, as the draws are: a large change on an
                    // example near the edge of it could carry a correlated control beyond.
                    Ok(DVector::from_iterator(
                        completed.len(),
                        completed.iter().zip(&sf.controls).map(|(v, c)| v.clamp(c.min, c.max)),
                    ))
                };
                let values = if random[fi] {
                    let draw = DVector::from_iterator(
                        sf.measurements.len(),
                        sf.measurements
                            .iter()
                            .enumerate()
                            // A draw far in the tail is held to the accepted range, so that
                            // the resolved values can be posted back as they are.
                            .map(|(q, &j)| {
                                let c = &sf.controls[q];
                                sm.iter()
                                    .find(|s| s.0 == q)
                                    .map(|s| s.1)
                                    .unwrap_or_else(|| drawn[&j].clamp(c.min, c.max))
                            }),
                    );
                    let (values, drawn_at) = self.pull_in_draw(fi, draw, || complete(sm))?;
                    resolved["drawn_at"] = json!(drawn_at);
                    values
                } else {
                    complete(sm)?
                };
                let a = self.shape_coefficients(sf, &values);
                let about =
                    person.map(|b| self.shape_coefficients(sf, &DVector::from_vec(self.base_measurements(b, fi))));
                let own = match (base, &about) {
                    (Base::Example(i), Some(about)) => Some((self.examples[i]["id"].as_str().unwrap_or("?"), about)),
                    _ => None,
                };
                let asked = Asked { specified: sm, request: fr, at: &at, person: own };
                self.check_plausible(fi, &a, &asked, &complete)?;
                resolved["shape"] = json!(if random[fi] { "random" } else { "synthesized" });
                (
                    ShapePlan::Coefficients { a, specified: sm.clone(), eta, about },
                    values.iter().copied().collect::<Vec<f64>>(),
                )
            } else if eta != 1.0 {
                resolved["shape"] = json!("caricature");
                (ShapePlan::Caricature(eta), self.base_measurements(base, fi))
            } else {
                resolved["shape"] = json!("base");
                (ShapePlan::Base, self.base_measurements(base, fi))
            };
            resolved["measurements"] = named(&sf.controls, &measured);
            resolved["specified"] = json!(sm.iter().map(|s| sf.controls[s.0].id).collect::<Vec<_>>());
            resolved["caricature"] = json!(eta);
            // Texture.
            // Random faces draw shapes only (issue: "measurements drawn from the
            // Gaussian"): random skin colours in the features alone would show as patches
            // against the base's skin around them. Attributes are synthesized when given.
            //
            // On an example, the attributes not given keep the example's own values, and
            // are not carried along by the population's regression as its measurements
            // are: the attributes' correlations are mostly those of skin colour with
            // ancestry, so the regression would turn a dark-skinned nose pale to make it
            // redder. On the average head they are completed by their conditional mean.
            let mut skin = SkinPlan::Follows;
            let (texture_plan, attrs) = if !sa.is_empty() {
                let own = match base {
                    Base::Example(_) => Some(self.base_attributes(base, fi)),
                    Base::Average => None,
                };
                let c = match &own {
                    Some(own) => {
                        let mut c = DVector::from_vec(own.clone());
                        for &(q, v) in sa {
                            c[q] = v;
                        }
                        c
                    }
                    None => tf
                        .gaussian
                        .complete(sa)
                        .map_err(|e| RequestError::invalid(format!("{at}/texture"), format!("{e}")))?,
                };
                let values: Vec<f64> = c.iter().map(|v| v.clamp(ATTRIBUTE_FLOOR, 1.0)).collect();
                // A skin colour given moves the feature's other skin colours with it (their
                // completion, on the average head): the head follows all of them, as the
                // feature does.
                let is_skin = |q: usize| crate::skin_tone::kind_of(tf.attributes[q]).is_some();
                if sa.iter().any(|&(q, _)| is_skin(q)) {
                    let own_values = own.clone().unwrap_or_else(|| self.base_attributes(base, fi));
                    skin = SkinPlan::Gives(
                        (0..values.len())
                            .filter(|&q| is_skin(q))
                            .map(|q| (tf.attributes[q], values[q] - own_values[q].clamp(ATTRIBUTE_FLOOR, 1.0)))
                            .collect(),
                    );
                }
                resolved["texture"] = json!("synthesized");
                let about = own.map(|o| tf.map.eval(&o));
                (TexturePlan::Coefficients { b: tf.map.eval(&values), about }, values)
            } else {
                resolved["texture"] = json!("base");
                (TexturePlan::Base, self.base_attributes(base, fi))
            };
            resolved["attributes"] = named(&tf.controls, &attrs);
            resolved["specified_attributes"] = json!(sa.iter().map(|s| tf.controls[s.0].id).collect::<Vec<_>>());
            plans.push(FeaturePlan { shape: shape_plan, texture: texture_plan, skin, resolved });
        }
        Ok((base, plans))
    }

    /// A random feature's drawn measurements; when the map's shape for them is one
    /// [`check_plausible`](Self::check_plausible) refuses, pulled towards `end` (the
    /// feature's own completion of what was specified, about the examples' mean) until
    /// the shape is as near the mean as a typical draw's ([`typical_limit`]) and every
    /// measurement lies within its range over the examples (beyond it the control map
    /// surely extrapolates), or as near as `end` when that is further out. Returned with
    /// the fraction of the way from `end` to the draw kept (1: the draw, unchanged).
    ///
    /// The draw is conditioned on every control given, through the joint Gaussian:
    /// attributes far from the examples' (a feature's all at their maximum, dark and
    /// pale skin at once) pull the measurements of every feature with them, to values
    /// each within range whose shape lies beyond anything seen, and the face would be
    /// refused for measurements its client never gave. Pulled in only to the accepted
    /// limit, such a face sat at the edge of what a request may ask, with measurements
    /// beyond every example's (in the tests' bundle, a mandible 121 mm wide, the widest
    /// example's 116 mm), where the map extrapolates: it is a random face, and should
    /// look like one of the population. Specified values are the same at both ends and
    /// stay exact; the steps between are held to the accepted ranges against rounding,
    /// so that they can be posted back. When even `end` is refused, it is returned, and
    /// the check blames the client's own measurements, as without `random`.
    fn pull_in_draw(
        &self,
        fi: usize,
        draw: DVector<f64>,
        end: impl FnOnce() -> Result<DVector<f64>, RequestError>,
    ) -> Result<(DVector<f64>, f64), RequestError> {
        const STEPS: u32 = 8;
        let sf = &self.shape[fi];
        let limit = joint_limit(sf.modes);
        let distance = |values: &DVector<f64>| self.shape_distance_squared(fi, &self.shape_coefficients(sf, values));
        if distance(&draw) <= limit {
            return Ok((draw, 1.0));
        }
        let end = end()?;
        let from_end = distance(&end);
        if from_end > limit {
            return Ok((end, 0.0));
        }
        let target = typical_limit(sf.modes).max(from_end);
        let seen = |values: &DVector<f64>| {
            values.iter().zip(&end).zip(&sf.seen).all(|((v, e), &(lo, hi))| (lo.min(*e)..=hi.max(*e)).contains(v))
        };
        for step in (1..STEPS).rev() {
            let t = f64::from(step) / f64::from(STEPS);
            let values = DVector::from_iterator(
                draw.len(),
                draw.iter().zip(&end).zip(&sf.controls).map(|((d, e), c)| (e + (d - e) * t).clamp(c.min, c.max)),
            );
            if seen(&values) && distance(&values) <= target {
                return Ok((values, t));
            }
        }
        Ok((end, 0.0))
    }

    /// Squared Mahalanobis distance of a feature's shape coefficients from the examples'
    /// mean: Σ (a_k / sd_k)² over its eigenmeshes, which PCA makes uncorrelated.
    fn shape_distance_squared(&self, fi: usize, a: &DVector<f64>) -> f64 {
        a.iter().zip(&self.shape[fi].mode_sd).map(|(a, sd)| (a / sd.max(1e-12)).powi(2)).sum()
    }

    /// Refuses the shape a feature's specified measurements ask for (its control map's
    /// coefficients `a`) when it lies further from the examples' mean than [`joint_limit`]
    /// lets a new face lie. Each measurement within its range is not enough: values that
    /// contradict each other (a long mandible half-length with a short mandibular arc)
    /// make the completion and the map extrapolate, to a chin 100 mm tall. The check is
    /// on the shape, not on the measurements' own Mahalanobis distance: measurements are
    /// far from Gaussian (left out of the 186 examples one at a time, 7 of their 744 full
    /// sets of a feature's measurements were beyond the same limit), the shape's
    /// eigen-coefficients much less, and the map's answer for a real face is nearer the
    /// mean than the face itself. The error names the measurement whose leaving out
    /// brings the shape nearest the examples, and an example base's own distance.
    fn check_plausible(
        &self,
        fi: usize,
        a: &DVector<f64>,
        asked: &Asked,
        complete: &Completion,
    ) -> Result<(), RequestError> {
        let Asked { specified, request, at, person } = *asked;
        let sf = &self.shape[fi];
        let limit = joint_limit(sf.modes);
        let d2 = self.shape_distance_squared(fi, a);
        if d2 <= limit {
            return Ok(());
        }
        let given: Vec<&str> = specified.iter().map(|&(q, _)| sf.controls[q].id).collect();
        let mut detail = format!(
            "the {} measurements given ({}) ask for a shape {:.2} SD from the examples' mean (Mahalanobis \
             distance over the feature's {} eigenmeshes), where {:.2} SD is accepted (the χ² tail of ±{ACCEPTED_SDS} \
             SD for one)",
            sf.region.name(),
            given.join(", "),
            d2.sqrt(),
            sf.modes,
            limit.sqrt()
        );
        if let Some((id, own)) = person {
            let own = self.shape_distance_squared(fi, own).sqrt();
            detail += &format!(", and {id}'s own {} is {own:.1} SD away", sf.region.name());
        }
        let pointer_of = |q: usize| {
            let id = sf.controls[q].id;
            let key = match request {
                Some(r) if r.normalized.contains_key(id) => "normalized",
                _ => "measurements",
            };
            format!("{at}/{key}/{}", pointer_token(id))
        };
        let mut pointer = match specified {
            [(q, _)] => pointer_of(*q),
            _ => format!("{at}/measurements"),
        };
        if specified.len() >= 2 {
            let mut best: Option<(usize, f64)> = None;
            for skip in 0..specified.len() {
                let rest: Vec<(usize, f64)> =
                    specified.iter().enumerate().filter(|&(i, _)| i != skip).map(|(_, &m)| m).collect();
                let d2_rest = self.shape_distance_squared(fi, &self.shape_coefficients(sf, &complete(&rest)?));
                if best.is_none_or(|(_, b)| d2_rest < b) {
                    best = Some((skip, d2_rest));
                }
            }
            let (worst, d2_rest) = best.expect("two or more");
            let (q, value) = specified[worst];
            let id = sf.controls[q].id;
            pointer = pointer_of(q);
            let without = if d2_rest <= limit {
                "without it the shape is accepted".to_string()
            } else {
                format!("without it the shape is still {:.1} SD away", d2_rest.sqrt())
            };
            detail += &format!(
                ": they contradict each other; {id} = {} {} is the most at odds with the rest ({without}); give \
                 fewer, or values nearer each other's proportions",
                shown(value),
                sf.controls[q].unit
            );
        }
        Err(RequestError::out_of_range(pointer, detail))
    }

    /// The specified measurements (local index, real units) and attributes of one
    /// feature, every name and value checked.
    #[allow(clippy::type_complexity)]
    fn check_feature(
        &self,
        fi: usize,
        fr: &FeatureRequest,
        at: &str,
    ) -> Result<(Vec<(usize, f64)>, Vec<(usize, f64)>), RequestError> {
        let (sf, tf) = (&self.shape[fi], &self.texture[fi]);
        let feature = sf.region.name();
        let mut measurements = Vec::new();
        for (key, map, normalized) in [("measurements", &fr.measurements, false), ("normalized", &fr.normalized, true)]
        {
            for (id, &value) in map {
                let here = format!("{at}/{key}/{}", pointer_token(id));
                let q = sf.controls.iter().position(|c| c.id == id).ok_or_else(|| {
                    let owner = crate::anthropometry::by_id(id).map(|d| d.feature.name());
                    RequestError::invalid(
                        here.clone(),
                        match owner {
                            Some(o) => format!("{id} is a measurement of the {o}, not of the {feature}"),
                            None => match ATTRIBUTES.iter().find(|a| a.id == id) {
                                Some(a) => format!(
                                    "{id} is a texture attribute of the {f}: give it under /features/{f}/texture, \
                                     not `{key}`",
                                    f = a.feature.name()
                                ),
                                None => format!("unknown measurement {id:?}; /v1/model lists the {feature}'s"),
                            },
                        },
                    )
                })?;
                if !value.is_finite() {
                    return Err(RequestError::out_of_range(here, format!("{id} must be a finite number")));
                }
                // A normalized value is checked against the range divided by the maximum, the
                // way a client computes it from /v1/model: multiplied back, the range's own
                // ends could round past it by an ulp and be refused.
                let c = &sf.controls[q];
                let (lo, hi) = if normalized { (c.min / sf.maxima[q], c.max / sf.maxima[q]) } else { (c.min, c.max) };
                if !(lo..=hi).contains(&value) {
                    let unit = if normalized { String::new() } else { format!(" {}", c.unit) };
                    return Err(RequestError::out_of_range(
                        here,
                        format!(
                            "{id} = {}{unit} is outside the accepted range {}{unit}",
                            shown(value),
                            range(lo, hi, value)
                        ),
                    ));
                }
                if measurements.iter().any(|&(p, _)| p == q) {
                    return Err(RequestError::invalid(
                        here,
                        format!("{id} is given both in real units and normalized"),
                    ));
                }
                let real = if normalized { (value * sf.maxima[q]).clamp(c.min, c.max) } else { value };
                measurements.push((q, real));
            }
        }
        measurements.sort_by_key(|m| m.0);
        let mut attributes = Vec::new();
        for (id, &value) in &fr.texture {
            let here = format!("{at}/texture/{}", pointer_token(id));
            let q = tf.controls.iter().position(|c| c.id == id).ok_or_else(|| {
                let owner = ATTRIBUTES.iter().find(|a| a.id == id).map(|a| a.feature.name());
                RequestError::invalid(
                    here.clone(),
                    match owner {
                        Some(o) => format!("{id} is a texture attribute of the {o}, not of the {feature}"),
                        None => match crate::anthropometry::by_id(id) {
                            Some(d) => format!(
                                "{id} is a measurement of the {f}: give it under /features/{f}/measurements (or \
                                 normalized), not `texture`",
                                f = d.feature.name()
                            ),
                            None => format!("unknown texture attribute {id:?}; /v1/model lists the {feature}'s"),
                        },
                    },
                )
            })?;
            let c = &tf.controls[q];
            if !(value.is_finite() && (c.min..=c.max).contains(&value)) {
                return Err(RequestError::out_of_range(
                    here,
                    format!("{id} = {} is outside the accepted range {}–{}", shown(value), c.min, c.max),
                ));
            }
            attributes.push((q, value));
        }
        if let Some(eta) = fr.caricature {
            if !(eta.is_finite() && eta > 0.0 && eta <= MAX_CARICATURE) {
                return Err(RequestError::out_of_range(
                    format!("{at}/caricature"),
                    format!("the caricature factor must be in (0, {MAX_CARICATURE}], got {}", shown(eta)),
                ));
            }
        }
        Ok((measurements, attributes))
    }

    fn base_measurements(&self, base: Base, fi: usize) -> Vec<f64> {
        let f = &self.shape[fi];
        match base {
            Base::Average => f.measured_at_mean.iter().copied().collect(),
            Base::Example(i) => f.measurements.iter().map(|&j| self.measurements[(i, j)]).collect(),
        }
    }

    fn base_attributes(&self, base: Base, fi: usize) -> Vec<f64> {
        let f = &self.texture[fi];
        match base {
            Base::Average => f.gaussian.mean.iter().copied().collect(),
            Base::Example(i) => f.attributes.iter().map(|&j| self.attributes[(i, j)]).collect(),
        }
    }

    /// The skin tone's arrays, read in place (`crate::skin_tone`).
    fn skin_tone_arrays(bundle: &Bundle) -> Result<crate::skin_tone::ToneArrays<'_>, crate::bundle::BundleError> {
        Ok(crate::skin_tone::ToneArrays {
            slopes: bundle.f32("texture/skin_tone/slopes")?.1,
            skin_cell: bundle.u32("texture/skin_tone/skin_cell")?.1,
            other_cell: bundle.u32("texture/skin_tone/other_cell")?.1,
        })
    }

    fn f32_array(&self, name: &str) -> &[f32] {
        self.bundle.f32(name).expect("checked at load").1
    }

    fn base_positions(&self, base: Base) -> Vec<Point3<f64>> {
        let n = *self.hierarchy.vertex_counts.last().expect("levels");
        let data = match base {
            Base::Average => self.f32_array("shape/mean"),
            Base::Example(i) => &self.f32_array("shape/examples")[i * n * 3..(i + 1) * n * 3],
        };
        data.chunks_exact(3).map(|c| Point3::new(c[0] as f64, c[1] as f64, c[2] as f64)).collect()
    }

    /// The base's texture as bytes: the average's rounded mean, or the example's own.
    fn base_texels(&self, base: Base) -> &[u8] {
        match base {
            Base::Average => &self.mean_texels,
            Base::Example(i) => {
                let size = WIDTH * HEIGHT * 3;
                &self.bundle.u8("texture/examples").expect("checked at load").1[i * size..(i + 1) * size]
            }
        }
    }

    /// The base's colour channels as numbers (the average's unrounded mean), read in place.
    fn base_colour(&self, base: Base) -> impl Fn(usize) -> f32 + '_ {
        let mean = self.f32_array("texture/mean");
        let texels = self.base_texels(base);
        move |i| if base == Base::Average { mean[i] } else { texels[i] as f32 }
    }

    /// Runs the plans: shapes (eq. 3 + appendix B), textures (eq. 3 + appendix C).
    fn execute(
        &self,
        base: Base,
        plans: Vec<FeaturePlan>,
        output: &OutputOptions,
        canonical: Value,
        resolve_seconds: f64,
    ) -> Result<Face, RequestError> {
        // Shape and texture depend on the plans alone, not on each other. They run one
        // after the other on this thread: run side by side (rayon::join on the service's
        // pool), a worker waiting for the stolen half could start another queued request
        // and hold this one's answer until that finished, lengthening the tail under
        // load for no gain in throughput.
        let t0 = Instant::now();
        let head = self.execute_shape(base, &plans);
        let t1 = Instant::now();
        let texture = self.execute_texture(base, &plans);
        let (shape_seconds, texture_seconds) = ((t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64());
        let count = self.levels[output.level as usize].vertex_count;
        let positions: Vec<[f32; 3]> = head[..count].iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect();
        let resolved: serde_json::Map<String, Value> =
            Region::FEATURES.iter().zip(plans).map(|(r, plan)| (r.name().to_string(), plan.resolved)).collect();
        let (kind, request) = canonical.as_object().and_then(|o| o.iter().next()).expect("tagged request");
        let provenance = json!({
            "bundle": self.bundle.id(),
            "generator": GENERATOR,
            "kind": kind,
            "request": request,
            "resolved": {
                "base": match base { Base::Average => json!(AVERAGE), Base::Example(i) => self.examples[i]["id"].clone() },
                "features": resolved,
            },
        });
        Ok(Face {
            level: output.level,
            positions,
            texture,
            provenance,
            timings: vec![("resolve", resolve_seconds), ("shape", shape_seconds), ("texture", texture_seconds)],
        })
    }

    /// The head's level-2 positions: eq. 3 per edited feature, placed with appendix B's
    /// blend; the features asked for measurements solved together (the correction step).
    fn execute_shape(&self, base: Base, plans: &[FeaturePlan]) -> Vec<Point3<f64>> {
        let rest = self.base_positions(base);
        let mut head = rest.clone();
        let n = rest.len();
        let kept = self.kept_neighbours(&rest, plans);
        // A kept neighbour's blend moves the skin and the features around it like any
        // blend, but for an exactly transferred feature, which stays exact. (Cut off at every
        // feature outside the correction step, its blend left a step at their edges.)
        let exact: [bool; 4] = std::array::from_fn(|fi| matches!(plans[fi].shape, ShapePlan::Exact(_)));
        // Every feature whose shape is fixed is placed first; the features with specified
        // measurements are then solved for together (the correction step) and placed,
        // with the unedited neighbours an edit reaches, which keep their measurements.
        let mut unknowns: Vec<Unknown> = kept
            .iter()
            .map(|k| Unknown {
                fi: k.fi,
                anchor: &k.anchor,
                specified: &k.targets,
                eta: 1.0,
                origin: k.origin.clone(),
                weight: KEPT_TARGET_WEIGHT,
                spares: exact,
            })
            .collect();
        for (fi, plan) in plans.iter().enumerate() {
            let f = &self.shape[fi];
            let region: Vec<Point3<f64>> = match &plan.shape {
                ShapePlan::Base => continue,
                ShapePlan::Coefficients { a, specified, eta, about } if !specified.is_empty() => {
                    let origin = self.shape_origin(fi, &rest, about.as_ref());
                    unknowns.push(Unknown {
                        fi,
                        anchor: a,
                        specified,
                        eta: *eta,
                        origin,
                        weight: 1.0,
                        spares: [false; 4],
                    });
                    continue;
                }
                ShapePlan::Coefficients { a, eta, about, .. } => {
                    self.shape_at(fi, &self.shape_origin(fi, &rest, about.as_ref()), a, *eta)
                }
                ShapePlan::Caricature(eta) => {
                    let mean = self.f32_array(&format!("shape/{}/mean", f.region.name()));
                    f.vertices
                        .iter()
                        .enumerate()
                        .map(|(q, &v)| {
                            let m = Point3::new(mean[3 * q] as f64, mean[3 * q + 1] as f64, mean[3 * q + 2] as f64);
                            m + (rest[v as usize] - m) * *eta
                        })
                        .collect()
                }
                ShapePlan::Exact(e) => {
                    let all = self.f32_array("shape/examples");
                    f.vertices
                        .iter()
                        .map(|&v| {
                            let o = (e * n + v as usize) * 3;
                            Point3::new(all[o] as f64, all[o + 1] as f64, all[o + 2] as f64)
                        })
                        .collect()
                }
            };
            self.place(fi, &rest, &mut head, &region, &[false; 4]);
        }
        // A caricatured feature (η ≠ 1) meets its own measurements before η scales it, so
        // it is corrected alone and placed at c·η first; the others are then solved
        // together beside it as the head will have it (a neighbour's measurement may reach
        // into it). The caricatured feature's own correction sees those others at the base.
        let (alone, together): (Vec<Unknown>, Vec<Unknown>) = unknowns.into_iter().partition(|u| u.eta != 1.0);
        for u in &alone {
            let (solved, _) = self.correct(&rest, &head, std::slice::from_ref(u));
            self.place(u.fi, &rest, &mut head, &self.shape_at(u.fi, &u.origin, &solved[0], u.eta), &u.spares);
        }
        if !together.is_empty() {
            match self.correct(&rest, &head, &together) {
                (_, Some(placed)) => head = placed,
                (solved, None) => {
                    for (u, c) in together.iter().zip(solved) {
                        self.place(u.fi, &rest, &mut head, &self.shape_at(u.fi, &u.origin, &c, 1.0), &u.spares);
                    }
                }
            }
        }
        head
    }

    /// The features whose shape the request leaves as the base's but an edited feature's
    /// blend reaches (appendix B runs on over a near neighbour's border: the nose's root
    /// is ~5 mm from the eyes' inner corners). Each keeps its measurements: the correction
    /// step solves for its coefficients too, about the base's own shape (coefficients 0,
    /// origin the base's positions), with every measurement of it a target at the base's
    /// value. So the neighbour's shape gives way smoothly where the edit meets it. Until
    /// 0.9.0 the blend instead fell to zero at the neighbour's landmarks, a pin in moving
    /// skin: a spike at the nasion when an example's eyes were transferred, a crease across
    /// the nasal root at a small intercanthal width (`docs/blend-pins-0.8.1.png`). Left
    /// to move with the blend, the eyes' fissure inclination followed a nasal root's slope
    /// asked at P90 by half its range.
    fn kept_neighbours(&self, rest: &[Point3<f64>], plans: &[FeaturePlan]) -> Vec<KeptNeighbour> {
        let edited: [bool; 4] = std::array::from_fn(|fi| !matches!(plans[fi].shape, ShapePlan::Base));
        // A kept neighbour's own blend reaches on (the mouth's, giving way beside a nose
        // edit, reaches the chin), so the neighbours it reaches are kept too.
        let mut spreads = edited;
        let mut kept_here = [false; 4];
        while let Some(g) = (0..4).find(|&g| !spreads[g] && (0..4).any(|f| spreads[f] && self.reaches[f][g])) {
            kept_here[g] = true;
            spreads[g] = true;
        }
        let kept: Vec<usize> = (0..4).filter(|&g| kept_here[g]).collect();
        if kept.is_empty() || !self.correction {
            return Vec::new();
        }
        // A measurement that ends on an edited feature (the nasolabial angle on the upper
        // lip) changes with the edit by its nature: it is not kept.
        let keeps = |j: usize| (0..4).all(|f| !(edited[f] && self.landmark_places[j].features[f]));
        let indices: Vec<usize> =
            kept.iter().flat_map(|&g| self.shape[g].measurements.iter().copied().filter(|&j| keeps(j))).collect();
        let head = Mesh::new(rest.to_vec(), self.levels[crate::synth::compile::LEVELS].triangles.clone());
        let Ok(measured) = self.measurer.measure(&head, &indices) else { return Vec::new() };
        let mut measured = measured.into_iter();
        kept.into_iter()
            .map(|g| {
                let f = &self.shape[g];
                KeptNeighbour {
                    fi: g,
                    targets: (0..f.measurements.len())
                        .filter(|&q| keeps(f.measurements[q]))
                        .zip(measured.by_ref())
                        .collect(),
                    anchor: DVector::zeros(f.modes),
                    origin: f.vertices.iter().flat_map(|&v| (0..3).map(move |c| rest[v as usize][c] as f32)).collect(),
                }
            })
            .collect()
    }

    /// The 800 × 505 texture: eq. 3 per edited feature's region, appendix C's rings
    /// around it, the base's bytes elsewhere, moved by the head's skin tone when skin
    /// colours are given.
    fn execute_texture(&self, base: Base, plans: &[FeaturePlan]) -> image::RgbImage {
        // Unless the request changes the skin's tone, only the edited regions and their
        // blend rings change: the rest of the texture is the base's bytes, copied; colours
        // are computed for the touched pixels alone. A change of tone moves every pixel
        // (`crate::skin_tone`): the base then becomes base + the tone's field, and the
        // features are edited and blended against that.
        let mut texels = self.base_texels(base).to_vec();
        let edited: Vec<usize> = (0..plans.len()).filter(|&fi| plans[fi].texture != TexturePlan::Base).collect();
        let tone = crate::skin_tone::SkinTone::tone_change(plans.iter().flat_map(|p| p.skin.changes().iter().copied()));
        let follows = tone.iter().any(|&t| t != 0.0);
        if !edited.is_empty() || follows {
            let base_colour = self.base_colour(base);
            // A full-image scratch buffer per worker thread, zero outside the pixels the last
            // request touched (which are zeroed again below): a fresh 4.8 MB buffer per
            // request cost more in page faults than the blending itself.
            let TextureScratch { mut delta, mut touched } = TEXTURE_SCRATCH.take();
            let head = follows.then(|| {
                let example = match base {
                    Base::Average => None,
                    Base::Example(_) => Some(self.base_texels(base)),
                };
                let arrays = Self::skin_tone_arrays(&self.bundle).expect("checked at load");
                crate::skin_tone::Field::new(arrays, &tone, example)
            });
            delta.resize(WIDTH * HEIGHT, [0.0; 3]);
            touched.resize((WIDTH * HEIGHT).div_ceil(64), 0);
            let mut touch = |pixels: &[u32]| {
                for &p in pixels {
                    touched[p as usize / 64] |= 1 << (p % 64);
                }
            };
            let mut textures_edited = [false; 4];
            for &fi in &edited {
                let f = &self.texture[fi];
                let pixels = self.bundle.u32(&format!("texture/{}/pixels", f.region.name())).expect("checked").1;
                // What the region's colours are taken against: the base moved by the tone
                // where the feature gives or brings its own skin colour, the base alone
                // where its change goes on top of the tone's.
                let against = head.as_ref().filter(|_| plans[fi].skin != SkinPlan::Follows);
                let head_at = |p: usize| against.map_or([0.0; 3], |field| field.at(p));
                match &plans[fi].texture {
                    TexturePlan::Base => unreachable!("filtered"),
                    TexturePlan::Coefficients { b, about } => {
                        let colours = self.texture_at(fi, base, pixels, b, about.as_ref());
                        for (q, &p) in pixels.iter().enumerate() {
                            let (p, head) = (p as usize, head_at(p as usize));
                            for c in 0..3 {
                                delta[p][c] = colours[3 * q + c] - base_colour(3 * p + c) - head[c];
                            }
                        }
                    }
                    TexturePlan::Exact(e) => {
                        let size = WIDTH * HEIGHT * 3;
                        let all = &self.bundle.u8("texture/examples").expect("checked").1[e * size..(e + 1) * size];
                        for &p in pixels {
                            let (p, head) = (p as usize, head_at(p as usize));
                            for c in 0..3 {
                                delta[p][c] = all[3 * p + c] as f32 - base_colour(3 * p + c) - head[c];
                            }
                        }
                    }
                }
                touch(pixels);
                touch(&self.texture_blends.blend(fi).pixels);
                textures_edited[fi] = true;
            }
            self.texture_blends.apply(&textures_edited, &mut delta);
            // Round half up; the value is clamped to [0, 255] (NaN to 0).
            let byte = |colour: f32| {
                #[allow(clippy::manual_clamp, reason = "clamp keeps NaN, which the conversion below must never see")]
                let rounded = colour.max(0.0).min(255.0) + 0.5;
                // SAFETY: `rounded` lies in 0.5..=255.5 for every input (max and min map NaN
                // to 0), where the conversion truncates as `as` would. The saturating `as`
                // kept the loops over every pixel from being vectorized: nine instructions
                // a channel against one.
                (unsafe { rounded.to_int_unchecked::<i32>() }) as u8
            };
            if let Some(head) = &head {
                // Every pixel, a row at a time: the base's colour (the average's unrounded
                // mean, an example's bytes) + the tone's change + the features' (zero off
                // the touched pixels, so only those are read).
                let mean = match base {
                    Base::Average => Some(self.f32_array("texture/mean")),
                    Base::Example(_) => None,
                };
                let mut row = [[0.0f32; 3]; WIDTH];
                for y in 0..HEIGHT {
                    let start = y * WIDTH;
                    let channels = 3 * start..3 * (start + WIDTH);
                    head.row(y, &mut row);
                    let values = row.as_flattened_mut();
                    match mean {
                        Some(mean) => values.iter_mut().zip(&mean[channels.clone()]).for_each(|(v, m)| *v += m),
                        None => values.iter_mut().zip(&texels[channels.clone()]).for_each(|(v, &t)| *v += t as f32),
                    }
                    let words = start / 64..(start + WIDTH).div_ceil(64);
                    for (w, &word) in words.clone().zip(&touched[words]) {
                        let mut bits = word;
                        while bits != 0 {
                            let p = w * 64 + bits.trailing_zeros() as usize;
                            bits &= bits - 1;
                            if (start..start + WIDTH).contains(&p) {
                                for c in 0..3 {
                                    row[p - start][c] += delta[p][c];
                                }
                            }
                        }
                    }
                    texels[channels].iter_mut().zip(row.as_flattened()).for_each(|(t, &v)| *t = byte(v));
                }
            }
            // The touched pixels in image order (each once, and memory in order), written
            // (unless all were, above) and then cleared for the next request.
            for (w, word) in touched.iter_mut().enumerate() {
                let mut bits = std::mem::take(word);
                while bits != 0 {
                    let p = w * 64 + bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    if head.is_none() {
                        for c in 0..3 {
                            texels[3 * p + c] = byte(base_colour(3 * p + c) + delta[p][c]);
                        }
                    }
                    delta[p] = [0.0; 3];
                }
            }
            TEXTURE_SCRATCH.set(TextureScratch { delta, touched });
        }
        image::RgbImage::from_raw(WIDTH as u32, HEIGHT as u32, texels).expect("sized")
    }

    /// The shape zero coefficients give a feature (x, y, z per region vertex). For the
    /// average head it is the PCA mean of eq. 3. For an example whose feature is edited it
    /// is o = x_e − U·a(q_e): the example's own feature x_e (its `rest` positions) less the
    /// change that the coefficients `about` = a(q_e), its own measurements' answer, make.
    /// Then o + U·a(q_e) is the example exactly, and o + U·a(q) is the example changed by
    /// as much as the map says the measurements' change changes a face: what the PCA and
    /// the map miss of that person (their detail beyond the kept modes, their distance from
    /// the map's answer) stays theirs.
    fn shape_origin(&self, fi: usize, rest: &[Point3<f64>], about: Option<&DVector<f64>>) -> Vec<f32> {
        let f = &self.shape[fi];
        let name = f.region.name();
        let mean = self.f32_array(&format!("shape/{name}/mean"));
        let Some(about) = about else { return mean.to_vec() };
        let fitted = reconstruct(mean, self.f32_array(&format!("shape/{name}/basis")), about);
        f.vertices
            .iter()
            .enumerate()
            .flat_map(|(q, &v)| {
                let p = rest[v as usize];
                let (fitted, mean) = (&fitted, mean);
                (0..3).map(move |c| p[c] as f32 - (fitted[3 * q + c] - mean[3 * q + c]))
            })
            .collect()
    }

    /// Eq. 3 from `origin` ([`Model::shape_origin`]): o + Σ a_k e_k over the feature's
    /// region vertices, exaggerated about the mean by the caricature factor η (§6.3):
    /// mean + η (o + U a − mean).
    fn shape_at(&self, fi: usize, origin: &[f32], a: &DVector<f64>, eta: f64) -> Vec<Point3<f64>> {
        let name = self.shape[fi].region.name();
        let x = reconstruct(origin, self.f32_array(&format!("shape/{name}/basis")), a);
        let point = |c: &[f32]| Point3::new(c[0] as f64, c[1] as f64, c[2] as f64);
        if eta == 1.0 {
            return x.chunks_exact(3).map(point).collect();
        }
        let mean = self.f32_array(&format!("shape/{name}/mean"));
        x.chunks_exact(3).zip(mean.chunks_exact(3)).map(|(x, m)| point(m) + (point(x) - point(m)) * eta).collect()
    }

    /// Eq. 3 for a feature's texture over its region `pixels`: mean + Σ b_k e_k; for an
    /// example whose texture is edited (`about` = the map's answer for its own
    /// attributes) its own pixels + Σ (b − about)_k e_k, as [`Model::shape_origin`] says
    /// of shapes: raising one attribute of a dark-skinned example's nose keeps the nose
    /// theirs and dark, rather than painting the population's nose on their face.
    fn texture_at(
        &self,
        fi: usize,
        base: Base,
        pixels: &[u32],
        b: &DVector<f64>,
        about: Option<&DVector<f64>>,
    ) -> Vec<f32> {
        let name = self.texture[fi].region.name();
        let (mean, basis) =
            (self.f32_array(&format!("texture/{name}/mean")), self.f32_array(&format!("texture/{name}/basis")));
        let Some(about) = about else { return reconstruct(mean, basis, b) };
        let own = &self.base_colour(base);
        let change = reconstruct(&vec![0.0; mean.len()], basis, &(b - about));
        pixels
            .iter()
            .flat_map(|&p| (0..3).map(move |c| own(3 * p as usize + c)))
            .zip(change)
            .map(|(own, change)| own + change)
            .collect()
    }

    /// Number of (shape, texture) eigenmodes per feature.
    pub fn modes(&self) -> Vec<(&'static str, usize, usize)> {
        self.shape.iter().zip(&self.texture).map(|(s, t)| (s.region.name(), s.modes, t.modes)).collect()
    }

    /// The pixels a feature's texture blend may change outside its region (appendix C's
    /// rings; they may reach into a neighbouring feature's region).
    pub fn texture_blend_zone(&self, feature: &str) -> Option<&[u32]> {
        let blend = self.texture_blends.blend(feature_index(feature)?);
        Some(&blend.pixels[blend.ring_starts[1] as usize..])
    }

    /// Region pixels of a feature's texture.
    pub fn texture_pixels(&self, feature: &str) -> Option<&[u32]> {
        let f = &self.texture[feature_index(feature)?];
        Some(self.bundle.u32(&format!("texture/{}/pixels", f.region.name())).ok()?.1)
    }
}

/// Colours to bytes: clamped to [0, 255], rounded half away from zero, exactly as
/// `v.clamp(0.0, 255.0).round() as u8` (NaN: 0).
///
/// That expression costs a library call (`roundf`) and a saturating conversion per texel,
/// 4 ms for the mean texture at every load. Here everything is exact f32 arithmetic and
/// bit operations, which the compiler vectorizes: adding 2²³ rounds x to the nearest
/// integer (ties to even) and leaves that integer in the low mantissa bits; a tie that
/// went down to the even side is the one case `round` differs, put back by one.
fn round_texels(colours: &[f32]) -> Vec<u8> {
    const SHIFT: f32 = 8_388_608.0;
    colours
        .iter()
        .map(|&v| {
            // NaN fails the comparison and becomes 0, as `as u8` makes it.
            let x = if v > 0.0 { v.min(255.0) } else { 0.0 };
            let shifted = x + SHIFT;
            let nearest_even = shifted - SHIFT;
            (shifted.to_bits() as u8).wrapping_add(u8::from(x - nearest_even == 0.5))
        })
        .collect()
}

/// mean + Σ_k a_k · basis_k, the basis stored mode-major (k rows of d).
///
/// Four modes per pass over `x`: the eyes' texture basis alone is 5 MB, and one pass per
/// mode moved `x` through the cache fifty times. Each element still adds its terms one
/// by one in mode order, so the sums are the same to the bit.
fn reconstruct(mean: &[f32], basis: &[f32], a: &DVector<f64>) -> Vec<f32> {
    let mut x = mean.to_vec();
    let rows: Vec<&[f32]> = basis.chunks_exact(mean.len()).collect();
    let weights: Vec<f32> = (0..rows.len()).map(|k| a[k] as f32).collect();
    let mut blocks = rows.chunks_exact(4).zip(weights.chunks_exact(4));
    for (r, w) in blocks.by_ref() {
        for ((((xi, b0), b1), b2), b3) in x.iter_mut().zip(r[0]).zip(r[1]).zip(r[2]).zip(r[3]) {
            let mut v = *xi;
            v += w[0] * b0;
            v += w[1] * b1;
            v += w[2] * b2;
            v += w[3] * b3;
            *xi = v;
        }
    }
    let done = rows.len() - rows.len() % 4;
    for (row, &w) in rows[done..].iter().zip(&weights[done..]) {
        for (xi, b) in x.iter_mut().zip(*row) {
            *xi += w * b;
        }
    }
    x
}

fn named(controls: &[Control], values: &[f64]) -> Value {
    controls.iter().zip(values).map(|(c, v)| (c.id.to_string(), json!(v))).collect::<serde_json::Map<_, _>>().into()
}

/// Where a transferred feature comes from.
enum Source<'a> {
    Example(usize),
    Preset(&'a PresetInfo),
}

impl Source<'_> {
    fn measurements(&self, model: &Model, fi: usize) -> Vec<f64> {
        match self {
            Source::Example(i) => model.base_measurements(Base::Example(*i), fi),
            Source::Preset(p) => p.measurements.clone(),
        }
    }
    fn attributes(&self, model: &Model, fi: usize) -> Vec<f64> {
        match self {
            Source::Example(i) => model.base_attributes(Base::Example(*i), fi),
            Source::Preset(p) => p.attributes.clone(),
        }
    }
}

/// Builds the default bundle (population of 186, seed 1, fitted, modelled) into `out`,
/// reporting progress on stderr; `reason` says why (it is missing, or in another format).
pub fn build_default_bundle(out: &Path, reason: &str) -> anyhow::Result<()> {
    let started = Instant::now();
    eprintln!("{} is {reason}: building it (population of 186, fit, model; a few minutes)", out.display());
    let opts = crate::synth::compile::BuildOptions {
        population: None,
        fits: None,
        count: 186,
        seed: 1,
        generic: std::path::PathBuf::from("models/generic"),
        out: out.to_path_buf(),
        exclude: Vec::new(),
    };
    let mut step = 0;
    let report = crate::synth::compile::build(&opts, &mut |stage| {
        step += 1;
        eprintln!("[{:>6.1} s] {step}. {stage}", started.elapsed().as_secs_f64());
    })?;
    eprintln!(
        "[{:>6.1} s] wrote {} ({:.0} MB, id {})",
        started.elapsed().as_secs_f64(),
        out.display(),
        report.bytes as f64 / 1e6,
        &report.id[..16]
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{range, round_texels};

    #[test]
    fn a_value_just_outside_the_range_reads_outside_it() {
        assert_eq!(range(17.785942, 51.869901, 90.0), "17.7859–51.8699");
        assert_eq!(range(17.785942, 51.869901, 17.78592), "17.78594–51.86990");
        assert_eq!(range(17.785942, 51.869901, 51.86991), "17.7859–51.8699");
        assert_eq!(range(17.785942, 51.869951, 51.86996), "17.78594–51.86995");
        assert_eq!(range(0.25, 0.75, 1e308), "0.2500–0.7500");
    }

    /// Exactly the bytes of `v.clamp(0.0, 255.0).round() as u8`: at and beside every half
    /// integer up to 256, on special values, and on a sample of all 2³² bit patterns (the
    /// whole range was compared once, with no difference).
    #[test]
    fn round_texels_is_clamp_round() {
        let mut values = vec![f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -0.0, 0.0, f32::MIN_POSITIVE];
        values.extend([f32::MAX, f32::MIN, 0.499_999_97, 0.500_000_06, 254.499_98, 254.5, 255.0, 255.5, 256.0]);
        for k in 0..=512u32 {
            let bits = (k as f32 * 0.5).to_bits();
            values.extend([bits.wrapping_sub(1), bits, bits + 1].map(f32::from_bits));
        }
        values.extend((0..=u32::MAX).step_by(9_973).map(f32::from_bits));
        let expected: Vec<u8> = values.iter().map(|v| v.clamp(0.0, 255.0).round() as u8).collect();
        assert_eq!(round_texels(&values), expected);
    }
}
