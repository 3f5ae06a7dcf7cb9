//! The generic head model (paper §4, Fig. 3; design §3 step 1): a low-resolution head
//! mesh of about 1,100 vertices / 2,200 triangles, open only at the neck, tagged with the
//! 86 feature points (barycentric on triangles), the appendix A landmarks and a region
//! label per vertex (eyes, nose, mouth, chin, rest; Fig. 9 and 15).
//!
//! It is a *remesh* of the population's mean head, never the MakeHuman topology: the
//! mean refined head is wrapped by a radial height field seen from a head centre (which
//! shrink-wraps the ears, closes the lips and bridges the eye fissures), sampled by
//! weighted farthest-point sampling (denser around the eyes, nose and mouth;
//! mirror-symmetric about the midplane), triangulated as a spherical Delaunay
//! triangulation (planar Delaunay of the stereographic projection from the neck), and
//! relaxed (spring smoothing kept symmetric, re-projection onto the wrap, edge flips).
//! The 86 mean landmarks are vertices of the mesh, so every feature point lies exactly on
//! its mean landmark.
//!
//! Beside the model we store a [`TruthMap`] for the reports only: each generic vertex's
//! closest point on the mean refined head as (triangle, barycentric) of the generator's
//! topology, i.e. its true home on every subject.

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use nalgebra::{Point2, Point3, Vector3};
use parry3d_f64::query::{PointQueryWithLocation, Ray, RayCast};
use parry3d_f64::shape::{FeatureId, TriMesh};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use spade::{ConstrainedDelaunayTriangulation, Triangulation};

use crate::assets::Assets;
use crate::mesh::{barycentric, segment_distance, Mesh};
use crate::population::head::HeadModel;
use crate::population::landmarks::{FeatureGroup, FEATURE_POINTS};
use crate::population::{sampling, Generator};

/// File names inside the model folder.
pub const MESH_FILE: &str = "generic.ply";
pub const TAGS_FILE: &str = "generic.json";
pub const TRUTH_FILE: &str = "truth-map.json";
/// Format version of `generic.json`.
pub const FORMAT_VERSION: u32 = 1;

/// Target vertex count (the paper's generic model has 1,092).
const TARGET_VERTICES: usize = 1100;
/// Angular step of the radial wrap grid (degrees).
const GRID_STEP_DEG: f64 = 0.5;
/// Half-width (grid cells) of the morphological closing that bridges narrow gaps
/// (the lip fissure of the slightly open mouth, eye corners, nostril slits).
const CLOSE_CELLS: usize = 4;
/// Edge length near the eyes, nose and mouth relative to the cranium.
const FEATURE_SIZE_RATIO: f64 = 0.58;
/// Sizing transition: full density within `NEAR` mm of a feature landmark, cranium
/// density beyond `FAR` mm.
const NEAR_MM: f64 = 12.0;
const FAR_MM: f64 = 35.0;
const RELAX_ROUNDS: usize = 12;
/// Ear shrink-wrap: closing and blur half-widths (cells) and the blend radii around
/// the tragion landmarks (mm).
const EAR_CLOSE_CELLS: usize = 12;
const EAR_BLUR_CELLS: usize = 4;
const EAR_INNER_MM: f64 = 30.0;
const EAR_OUTER_MM: f64 = 50.0;
/// Moving-average half-width (rim samples, one per grid column) of the neck rim.
const RIM_SMOOTH: usize = 6;

/// The facial regions of the local shape spaces (§6.1, Fig. 9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Region {
    Eyes,
    Nose,
    Mouth,
    Chin,
    Rest,
}

impl Region {
    pub const FEATURES: [Region; 4] = [Region::Eyes, Region::Nose, Region::Mouth, Region::Chin];
    pub const ALL: [Region; 5] = [Region::Eyes, Region::Nose, Region::Mouth, Region::Chin, Region::Rest];

    pub fn name(self) -> &'static str {
        match self {
            Region::Eyes => "eyes",
            Region::Nose => "nose",
            Region::Mouth => "mouth",
            Region::Chin => "chin",
            Region::Rest => "rest",
        }
    }

    pub fn from_name(name: &str) -> Option<Region> {
        Region::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// One feature point tagged on the generic mesh.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FeaturePoint {
    pub name: String,
    pub triangle: u32,
    pub barycentric: [f64; 3],
    pub appendix_a: bool,
}

/// The generic model: level-0 mesh (mm, canonical frame = standard posture), the 86
/// feature points in `FEATURE_POINTS` order, and a region per vertex.
#[derive(Debug, Clone)]
pub struct GenericModel {
    pub mesh: Mesh,
    pub feature_points: Vec<FeaturePoint>,
    pub regions: Vec<Region>,
}

/// What `generic.json` holds (the mesh itself is in `generic.ply`).
#[derive(Debug, Serialize, Deserialize)]
struct TagsFile {
    format_version: u32,
    made_by: String,
    units: String,
    frame: String,
    vertices: usize,
    triangles: usize,
    #[serde(default)]
    stats: serde_json::Value,
    feature_points: Vec<FeaturePoint>,
    /// Run-length encoded regions in vertex order: `["rest", 120]` = 120 vertices.
    regions: Vec<(Region, usize)>,
}

impl GenericModel {
    /// Reads `generic.ply` and `generic.json` from `dir`, checking that they agree.
    pub fn load(dir: &Path) -> Result<GenericModel> {
        let ply = dir.join(MESH_FILE);
        let tags_path = dir.join(TAGS_FILE);
        if !ply.is_file() {
            bail!("generic model mesh {} is missing: run `facesynth generic` or check the path", ply.display());
        }
        if !tags_path.is_file() {
            bail!("generic model tags {} are missing: run `facesynth generic` or check the path", tags_path.display());
        }
        let mesh = Mesh::read_ply(&ply)?;
        let text = std::fs::read_to_string(&tags_path).with_context(|| format!("reading {}", tags_path.display()))?;
        let tags: TagsFile = serde_json::from_str(&text).with_context(|| format!("parsing {}", tags_path.display()))?;
        let ctx = || format!("generic model {}", dir.display());
        if tags.format_version != FORMAT_VERSION {
            bail!("{}: format version {} (expected {FORMAT_VERSION})", ctx(), tags.format_version);
        }
        if tags.vertices != mesh.vertex_count() || tags.triangles != mesh.triangle_count() {
            bail!(
                "{}: {TAGS_FILE} says {} vertices / {} triangles but {MESH_FILE} has {} / {}",
                ctx(),
                tags.vertices,
                tags.triangles,
                mesh.vertex_count(),
                mesh.triangle_count()
            );
        }
        let regions: Vec<Region> = tags.regions.iter().flat_map(|&(r, n)| std::iter::repeat_n(r, n)).collect();
        if regions.len() != mesh.vertex_count() {
            bail!("{}: regions cover {} vertices but the mesh has {}", ctx(), regions.len(), mesh.vertex_count());
        }
        if tags.feature_points.len() != FEATURE_POINTS.len() {
            bail!("{}: {} feature points (expected {})", ctx(), tags.feature_points.len(), FEATURE_POINTS.len());
        }
        for (fp, def) in tags.feature_points.iter().zip(FEATURE_POINTS.iter()) {
            if fp.name != def.name {
                bail!(
                    "{}: feature point '{}' where '{}' was expected (order of FEATURE_POINTS)",
                    ctx(),
                    fp.name,
                    def.name
                );
            }
            if fp.triangle as usize >= mesh.triangle_count() {
                bail!(
                    "{}: feature point {} on triangle {} but the mesh has {}",
                    ctx(),
                    fp.name,
                    fp.triangle,
                    mesh.triangle_count()
                );
            }
            let sum: f64 = fp.barycentric.iter().sum();
            if fp.barycentric.iter().any(|w| !w.is_finite() || *w < -1e-6) || (sum - 1.0).abs() > 1e-6 {
                bail!("{}: feature point {} has invalid barycentric {:?}", ctx(), fp.name, fp.barycentric);
            }
        }
        Ok(GenericModel { mesh, feature_points: tags.feature_points, regions })
    }

    /// Writes `generic.ply` and `generic.json` into `dir` (created if needed).
    pub fn save(&self, dir: &Path) -> Result<()> {
        self.save_with(dir, &default_made_by(), serde_json::Value::Null)
    }

    fn save_with(&self, dir: &Path, made_by: &str, stats: serde_json::Value) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        self.mesh.write_ply(&dir.join(MESH_FILE))?;
        let mut regions: Vec<(Region, usize)> = Vec::new();
        for &r in &self.regions {
            match regions.last_mut() {
                Some((last, n)) if *last == r => *n += 1,
                _ => regions.push((r, 1)),
            }
        }
        let tags = TagsFile {
            format_version: FORMAT_VERSION,
            made_by: made_by.to_string(),
            units: "mm".into(),
            frame: "canonical (standard posture): +Y up, face towards +Z, subject's left = +X".into(),
            vertices: self.mesh.vertex_count(),
            triangles: self.mesh.triangle_count(),
            stats,
            feature_points: self.feature_points.clone(),
            regions,
        };
        let order = [
            "format_version",
            "made_by",
            "units",
            "frame",
            "vertices",
            "triangles",
            "regions",
            "stats",
            "feature_points",
        ];
        write_text(&dir.join(TAGS_FILE), &compact_pretty(&serde_json::to_value(&tags)?, Some(&order)))
    }

    /// Feature point positions on a deformed copy of the mesh (same topology).
    pub fn feature_positions(&self, positions: &[Point3<f64>]) -> Vec<Point3<f64>> {
        self.feature_points
            .iter()
            .map(|fp| interpolate(positions, self.mesh.triangles[fp.triangle as usize], fp.barycentric))
            .collect()
    }

    pub fn feature_names(&self) -> Vec<&str> {
        self.feature_points.iter().map(|f| f.name.as_str()).collect()
    }

    /// Vertex indices of one region.
    pub fn region_vertices(&self, region: Region) -> Vec<u32> {
        (0..self.regions.len() as u32).filter(|&v| self.regions[v as usize] == region).collect()
    }
}

/// Report-only: for each generic vertex, its true home on the generator's refined head
/// (triangle index, barycentric) — the same on every subject.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TruthMap {
    pub homes: Vec<(u32, [f64; 3])>,
}

impl TruthMap {
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(TRUTH_FILE);
        if !path.is_file() {
            bail!("truth map {} is missing: run `facesynth generic`", path.display());
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        let homes = value.get("homes").cloned().with_context(|| format!("{} has no 'homes'", path.display()))?;
        let map = TruthMap {
            homes: serde_json::from_value(homes).with_context(|| format!("parsing homes in {}", path.display()))?,
        };
        for (i, (_, w)) in map.homes.iter().enumerate() {
            if w.iter().any(|x| !x.is_finite()) || (w.iter().sum::<f64>() - 1.0).abs() > 1e-6 {
                bail!("{}: home of vertex {i} has invalid barycentric {w:?}", path.display());
            }
        }
        Ok(map)
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut text = String::from(
            "{\n  \"about\": \"Reports only, never read by the pipeline: for each generic vertex (in order), its home on the population generator's refined head as [triangle, [barycentric]]; the same on every subject's true surface.\",\n  \"homes\": [\n",
        );
        for (i, (t, w)) in self.homes.iter().enumerate() {
            let sep = if i + 1 < self.homes.len() { "," } else { "" };
            text.push_str(&format!("    [{t}, {}]{sep}\n", serde_json::to_string(w)?));
        }
        text.push_str("  ]\n}\n");
        write_text(&dir.join(TRUTH_FILE), &text)
    }

    /// Each generic vertex's true position on a surface with the generator's topology.
    pub fn homes_on(&self, surface: &Mesh) -> Vec<Point3<f64>> {
        self.homes.iter().map(|&(t, w)| interpolate(&surface.positions, surface.triangles[t as usize], w)).collect()
    }
}

/// Options of `facesynth generic`.
#[derive(Debug, Clone)]
pub struct GenericOptions {
    pub count: usize,
    pub seed: u64,
    pub out: PathBuf,
    /// Replace an earlier generic model at `out` (a folder holding `generic.json`).
    pub force: bool,
}

impl Default for GenericOptions {
    fn default() -> Self {
        GenericOptions { count: 186, seed: 1, out: PathBuf::from("models/generic"), force: false }
    }
}

impl GenericOptions {
    /// The command line that makes this model.
    pub fn command(&self) -> String {
        format!("facesynth generic --count {} --seed {} --out {}", self.count, self.seed, self.out.display())
    }
}

fn default_made_by() -> String {
    GenericOptions::default().command()
}

/// Mesh quality figures.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Quality {
    pub min_angle_deg: f64,
    /// 1st percentile of the per-triangle minimum angle.
    pub p1_min_angle_deg: f64,
    pub mean_min_angle_deg: f64,
    pub max_angle_deg: f64,
    /// Longest edge / shortest altitude × √3/2 (1 for equilateral).
    pub max_aspect: f64,
    pub mean_aspect: f64,
    pub min_edge_mm: f64,
    pub max_edge_mm: f64,
    pub mean_edge_mm: f64,
    /// The largest angle between the normals of two triangles that share an edge. Past
    /// 90° the surface folds back on itself: a slit that renders as a dark crease.
    pub max_crease_deg: f64,
}

/// Triangle quality statistics.
pub fn quality(mesh: &Mesh) -> Quality {
    let mut min_angles = Vec::with_capacity(mesh.triangle_count());
    let (mut max_angle, mut max_aspect, mut sum_aspect) = (0.0f64, 0.0f64, 0.0);
    let (mut min_e, mut max_e, mut sum_e, mut ne) = (f64::MAX, 0.0f64, 0.0, 0usize);
    for t in 0..mesh.triangle_count() {
        let p = mesh.corners(t);
        let angles = triangle_angles(&p);
        min_angles.push(angles.iter().cloned().fold(f64::MAX, f64::min));
        max_angle = max_angle.max(angles.iter().cloned().fold(0.0, f64::max));
        let e = [(p[1] - p[0]).norm(), (p[2] - p[1]).norm(), (p[0] - p[2]).norm()];
        let longest = e.iter().cloned().fold(0.0, f64::max);
        let area2 = (p[1] - p[0]).cross(&(p[2] - p[0])).norm();
        let aspect = if area2 > 0.0 { longest * longest / area2 * (3f64.sqrt() / 2.0) } else { f64::INFINITY };
        max_aspect = max_aspect.max(aspect);
        sum_aspect += aspect;
        for l in e {
            min_e = min_e.min(l);
            max_e = max_e.max(l);
            sum_e += l;
            ne += 1;
        }
    }
    let n = min_angles.len().max(1);
    let mean_min = min_angles.iter().sum::<f64>() / n as f64;
    let mut sorted = min_angles.clone();
    sorted.sort_by(f64::total_cmp);
    Quality {
        min_angle_deg: sorted.first().copied().unwrap_or(0.0).to_degrees(),
        p1_min_angle_deg: sorted.get(n / 100).copied().unwrap_or(0.0).to_degrees(),
        mean_min_angle_deg: mean_min.to_degrees(),
        max_angle_deg: max_angle.to_degrees(),
        max_aspect,
        mean_aspect: sum_aspect / n as f64,
        min_edge_mm: min_e,
        max_edge_mm: max_e,
        mean_edge_mm: sum_e / ne.max(1) as f64,
        max_crease_deg: edge_creases(mesh).into_iter().map(|(_, deg)| deg).fold(0.0, f64::max),
    }
}

/// The triangles on each edge (smaller vertex first).
fn edge_triangles(triangles: &[[u32; 3]]) -> HashMap<(u32, u32), Vec<usize>> {
    let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (t, tri) in triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push(t);
        }
    }
    edges
}

/// Every interior edge with the angle (degrees) between the normals of its two
/// triangles.
fn edge_creases(mesh: &Mesh) -> Vec<([u32; 2], f64)> {
    let normals: Vec<Vector3<f64>> = (0..mesh.triangle_count())
        .map(|t| {
            let [a, b, c] = mesh.corners(t);
            (b - a).cross(&(c - a)).try_normalize(0.0).unwrap_or_else(Vector3::zeros)
        })
        .collect();
    let mut creases: Vec<([u32; 2], f64)> = edge_triangles(&mesh.triangles)
        .into_iter()
        .filter(|(_, ts)| ts.len() == 2)
        .map(|((a, b), ts)| ([a, b], normals[ts[0]].dot(&normals[ts[1]]).clamp(-1.0, 1.0).acos().to_degrees()))
        .collect();
    creases.sort_unstable_by_key(|(e, _)| *e);
    creases
}

/// Builds the mean head of the population (the average of `canonical_surface` over the
/// subjects sampled with `count`/`seed`, the same people as the default population),
/// remeshes it, tags it, writes `generic.ply`, `generic.json` and `truth-map.json` into
/// `opts.out` (all or nothing, like every output folder: see [`crate::output`]) and
/// returns the model.
pub fn build_generic(opts: &GenericOptions) -> Result<(GenericModel, TruthMap)> {
    let target =
        crate::output::Target { out: &opts.out, force: opts.force, command: "generic", marker: TAGS_FILE, inputs: &[] };
    crate::output::staged_dir(&target, |dir| {
        let (model, truth, stats) = make_generic(opts)?;
        model.save_with(dir, &opts.command(), stats)?;
        truth.save(dir)?;
        Ok((model, truth))
    })
}

/// Everything `build_generic` does except writing files; also returns the statistics
/// written into `generic.json`.
fn make_generic(opts: &GenericOptions) -> Result<(GenericModel, TruthMap, serde_json::Value)> {
    if opts.count == 0 {
        bail!("--count must be at least 1");
    }
    let started = Instant::now();
    let mut assets = Assets::open_default()?;
    let generator = Generator::new(&mut assets)?;
    let head = HeadModel::load(&mut assets, &[])?;
    let specs = sampling::sample_population(opts.count, opts.seed, generator.axes());
    let mean = mean_surface(&generator, &specs)?;
    let landmark_vertices: Vec<usize> = FEATURE_POINTS
        .iter()
        .map(|d| {
            head.local(d.vertex).map(|v| v as usize).with_context(|| format!("landmark {} is not on the head", d.name))
        })
        .collect::<Result<_>>()?;
    let landmarks: Vec<Point3<f64>> = landmark_vertices.iter().map(|&v| mean.positions[v]).collect();
    let mean_done = started.elapsed().as_secs_f64();

    let remeshed = remesh(&mean, &landmarks)?;
    let mut mesh = remeshed.mesh;
    // The PLY stores f32: tag the positions that will be read back.
    for p in &mut mesh.positions {
        *p = p.map(|c| c as f32 as f64);
    }
    check_topology(&mesh, &remeshed.centre)?;
    let feature_points = tag_feature_points(&mesh, &landmarks);
    let regions = assign_regions(&mesh, &landmarks, &remeshed.centre);
    // Number the vertices region by region (top to bottom within each), so that the
    // region list is five runs and vertex numbers read naturally.
    let (mesh, regions) = renumber_by_region(&mesh, &regions);
    let feature_points =
        tag_feature_points(&mesh, &landmarks).into_iter().zip(feature_points).map(|(a, _)| a).collect();
    let truth = truth_map(&mean, &mesh);
    let model = GenericModel { mesh, feature_points, regions };
    let q = quality(&model.mesh);
    let counts: serde_json::Map<String, serde_json::Value> =
        Region::ALL.iter().map(|&r| (r.name().to_string(), json!(model.region_vertices(r).len()))).collect();
    let feature_error = model
        .feature_positions(&model.mesh.positions)
        .iter()
        .zip(&landmarks)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    let truth_dist =
        truth.homes_on(&mean).iter().zip(&model.mesh.positions).map(|(a, b)| (a - b).norm()).collect::<Vec<f64>>();
    let stats = json!({
        "source": format!("mean of {} subjects' canonical_surface (population seed {})", opts.count, opts.seed),
        "generator_version": crate::population::GENERATOR_VERSION,
        "centre_mm": [r3(remeshed.centre.x), r3(remeshed.centre.y), r3(remeshed.centre.z)],
        "region_vertices": counts,
        "quality": {
            "min_angle_deg": r3(q.min_angle_deg), "p1_min_angle_deg": r3(q.p1_min_angle_deg),
            "mean_min_angle_deg": r3(q.mean_min_angle_deg), "max_angle_deg": r3(q.max_angle_deg),
            "max_aspect": r3(q.max_aspect), "mean_aspect": r3(q.mean_aspect),
            "max_crease_deg": r3(q.max_crease_deg),
            "edge_mm": {"min": r3(q.min_edge_mm), "mean": r3(q.mean_edge_mm), "max": r3(q.max_edge_mm)},
        },
        "max_feature_point_error_mm": r3(feature_error),
        "distance_to_mean_head_mm": {
            "mean": r3(truth_dist.iter().sum::<f64>() / truth_dist.len().max(1) as f64),
            "max": r3(truth_dist.iter().cloned().fold(0.0, f64::max)),
        },
    });
    eprintln!(
        "generic: {} vertices, {} triangles; mean head {:.1} s, total {:.1} s; min angle {:.1}°, mean min angle {:.1}°",
        model.mesh.vertex_count(),
        model.mesh.triangle_count(),
        mean_done,
        started.elapsed().as_secs_f64(),
        q.min_angle_deg,
        q.mean_min_angle_deg
    );
    Ok((model, truth, stats))
}

fn r3(x: f64) -> f64 {
    sampling::round(x, 3)
}

/// The average of the subjects' canonical true surfaces (same topology as the generator).
fn mean_surface(generator: &Generator, specs: &[sampling::SubjectSpec]) -> Result<Mesh> {
    let chunk = specs.len().div_ceil(rayon::current_num_threads().max(1) * 4).max(1);
    let partial: Vec<(Vec<Vector3<f64>>, Mesh)> = specs
        .par_chunks(chunk)
        .map(|group| {
            let mut sum: Option<(Vec<Vector3<f64>>, Mesh)> = None;
            for spec in group {
                let (surface, _) = generator.canonical_surface(spec).with_context(|| format!("subject {}", spec.id))?;
                match &mut sum {
                    None => {
                        let acc = surface.positions.iter().map(|p| p.coords).collect();
                        sum = Some((acc, surface));
                    }
                    Some((acc, _)) => {
                        for (a, p) in acc.iter_mut().zip(&surface.positions) {
                            *a += p.coords;
                        }
                    }
                }
            }
            sum.context("empty chunk")
        })
        .collect::<Result<_>>()?;
    let mut iter = partial.into_iter();
    let (mut acc, mut mesh) = iter.next().context("no subjects")?;
    for (part, _) in iter {
        for (a, p) in acc.iter_mut().zip(part) {
            *a += p;
        }
    }
    let n = specs.len() as f64;
    mesh.positions = acc.into_iter().map(|a| Point3::from(a / n)).collect();
    Ok(mesh)
}

fn interpolate(values: &[Point3<f64>], tri: [u32; 3], w: [f64; 3]) -> Point3<f64> {
    Point3::from(
        values[tri[0] as usize].coords * w[0]
            + values[tri[1] as usize].coords * w[1]
            + values[tri[2] as usize].coords * w[2],
    )
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Pretty JSON, but short arrays of numbers/strings on one line (readable and small).
fn compact_pretty(value: &serde_json::Value, order: Option<&[&str]>) -> String {
    fn go(v: &serde_json::Value, indent: usize, out: &mut String) {
        let pad = "  ".repeat(indent + 1);
        match v {
            serde_json::Value::Object(map) if !map.is_empty() => {
                if map.len() <= 4
                    && map.values().all(|x| !x.is_object() && !x.is_array() || is_flat(x))
                    && v.to_string().len() < 110
                {
                    out.push_str(&v.to_string());
                    return;
                }
                out.push_str("{\n");
                for (i, (k, x)) in map.iter().enumerate() {
                    out.push_str(&pad);
                    out.push_str(&serde_json::to_string(k).unwrap_or_default());
                    out.push_str(": ");
                    go(x, indent + 1, out);
                    out.push_str(if i + 1 < map.len() { ",\n" } else { "\n" });
                }
                out.push_str(&"  ".repeat(indent));
                out.push('}');
            }
            serde_json::Value::Array(items) if !items.is_empty() && !is_flat(v) => {
                out.push_str("[\n");
                for (i, x) in items.iter().enumerate() {
                    out.push_str(&pad);
                    go(x, indent + 1, out);
                    out.push_str(if i + 1 < items.len() { ",\n" } else { "\n" });
                }
                out.push_str(&"  ".repeat(indent));
                out.push(']');
            }
            _ => out.push_str(&v.to_string()),
        }
    }
    fn is_flat(v: &serde_json::Value) -> bool {
        match v {
            serde_json::Value::Array(items) => {
                items.len() <= 8 && items.iter().all(|x| !x.is_object() && (!x.is_array() || is_flat(x)))
            }
            _ => false,
        }
    }
    let mut out = String::new();
    match (value, order) {
        (serde_json::Value::Object(map), Some(order)) => {
            // Top level in the given order (serde_json's map would sort it).
            out.push_str("{\n");
            let keys: Vec<&String> = order
                .iter()
                .filter_map(|k| map.get_key_value(*k).map(|(k, _)| k))
                .chain(map.keys().filter(|k| !order.contains(&k.as_str())))
                .collect();
            for (i, k) in keys.iter().enumerate() {
                out.push_str(&format!("  {}: ", serde_json::Value::String((*k).clone())));
                go(&map[*k], 1, &mut out);
                out.push_str(if i + 1 < keys.len() { ",\n" } else { "\n" });
            }
            out.push('}');
        }
        _ => go(value, 0, &mut out),
    }
    out.push('\n');
    out
}

/// The picture for docs/generic.png: top row the shaded model (front, profile); bottom
/// row its triangles coloured by region with the feature points as black dots.
pub fn render_sheet(model: &GenericModel, height: u32) -> image::RgbImage {
    use crate::render::{contact_sheet, render_front_and_profile, render_front_and_profile_colored, RenderOptions};
    let opts = RenderOptions { height, textured: false, background: [255, 255, 255] };
    let shaded = render_front_and_profile(&model.mesh, None, &opts);
    let (wire, colors) = region_wireframe(model);
    let colored = render_front_and_profile_colored(&wire, &colors, &opts);
    contact_sheet(&[shaded, colored], 1, 8, [255, 255, 255])
}

/// Region colours (eyes, nose, mouth, chin, rest).
pub fn region_color(region: Region) -> [u8; 3] {
    match region {
        Region::Eyes => [70, 120, 215],
        Region::Nose => [215, 70, 60],
        Region::Mouth => [205, 80, 190],
        Region::Chin => [60, 170, 80],
        Region::Rest => [215, 205, 190],
    }
}

/// Every triangle drawn flat in its region colour (majority of its corners) inside a
/// dark rim, so the triangles show; the feature points as small black octahedra.
fn region_wireframe(model: &GenericModel) -> (Mesh, Vec<[u8; 3]>) {
    let m = &model.mesh;
    let (mut pos, mut tris, mut colors) = (Vec::new(), Vec::new(), Vec::new());
    let line = [70, 70, 70];
    for tri in &m.triangles {
        let r = tri.map(|v| model.regions[v as usize]);
        let region = if r[1] == r[2] { r[1] } else { r[0] };
        let p = tri.map(|v| m.positions[v as usize]);
        let c = Point3::from((p[0].coords + p[1].coords + p[2].coords) / 3.0);
        let inner = p.map(|q| c + (q - c) * 0.8);
        let base = pos.len() as u32;
        pos.extend(p);
        pos.extend(inner);
        pos.extend(inner);
        colors.extend([line; 6]);
        colors.extend([region_color(region); 3]);
        for k in 0..3u32 {
            let k1 = (k + 1) % 3;
            tris.push([base + k, base + k1, base + 3 + k1]);
            tris.push([base + k, base + 3 + k1, base + 3 + k]);
        }
        tris.push([base + 6, base + 7, base + 8]);
    }
    let normals = m.vertex_normals();
    for fp in &model.feature_points {
        let t = m.triangles[fp.triangle as usize];
        let p = interpolate(&m.positions, t, fp.barycentric);
        let n =
            t.iter().zip(fp.barycentric).fold(Vector3::zeros(), |a, (&v, w)| a + normals[v as usize] * w).normalize();
        let centre = p + n * 0.8;
        let base = pos.len() as u32;
        let size = 1.6;
        for axis in [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y(), Vector3::z(), -Vector3::z()] {
            pos.push(centre + axis * size);
            colors.push([0, 0, 0]);
        }
        for [a, b, c] in [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]] {
            tris.push([base + a, base + b, base + c]);
        }
    }
    (Mesh::new(pos, tris), colors)
}

// ---------------------------------------------------------------------------------------
// Remeshing
// ---------------------------------------------------------------------------------------

struct Remeshed {
    mesh: Mesh,
    centre: Point3<f64>,
}

/// The outer surface of the dense head as a radial height field r(θ, φ) around `centre`
/// (θ from +Y, φ = atan2(x, z)), closed over narrow gaps; `None` = the neck opening.
struct Wrap {
    centre: Point3<f64>,
    rows: usize,
    cols: usize,
    step: f64,
    radius: Vec<Option<f64>>,
}

impl Wrap {
    fn direction(&self, i: usize, j: usize) -> Vector3<f64> {
        let theta = (i as f64 + 0.5) * self.step;
        let phi = -std::f64::consts::PI + (j as f64 + 0.5) * self.step;
        Vector3::new(theta.sin() * phi.sin(), theta.cos(), theta.sin() * phi.cos())
    }

    fn point(&self, i: usize, j: usize) -> Option<Point3<f64>> {
        self.radius[i * self.cols + j].map(|r| self.centre + self.direction(i, j) * r)
    }

    /// The wrap as a triangle mesh (grid quads with four valid corners), plus the rim
    /// (the last valid cell of each column, going down from the crown).
    fn mesh(&self) -> (Mesh, Vec<Point3<f64>>) {
        let mut index = vec![u32::MAX; self.radius.len()];
        let mut positions = Vec::new();
        for i in 0..self.rows {
            for j in 0..self.cols {
                if let Some(p) = self.point(i, j) {
                    index[i * self.cols + j] = positions.len() as u32;
                    positions.push(p);
                }
            }
        }
        let mut triangles = Vec::new();
        for i in 0..self.rows - 1 {
            for j in 0..self.cols {
                let j1 = (j + 1) % self.cols;
                let [a, b, c, d] = [
                    index[i * self.cols + j],
                    index[i * self.cols + j1],
                    index[(i + 1) * self.cols + j1],
                    index[(i + 1) * self.cols + j],
                ];
                if [a, b, c, d].contains(&u32::MAX) {
                    continue;
                }
                // Outward: θ grows downwards, φ grows towards the subject's left.
                triangles.push([a, d, c]);
                triangles.push([a, c, b]);
            }
        }
        let mut rim = Vec::new();
        for j in 0..self.cols {
            let mut last = None;
            for i in 0..self.rows {
                if self.radius[i * self.cols + j].is_none() {
                    break;
                }
                last = Some(i);
            }
            if let Some(i) = last {
                rim.extend(self.point(i, j));
            }
        }
        (Mesh::new(positions, triangles), rim)
    }
}

fn trimesh(mesh: &Mesh) -> Result<TriMesh> {
    TriMesh::new(mesh.positions.clone(), mesh.triangles.clone()).map_err(|e| anyhow::anyhow!("building a BVH: {e:?}"))
}

/// Closest point on `mesh` (through its BVH): (triangle, barycentric, point).
fn closest(bvh: &TriMesh, mesh: &Mesh, p: &Point3<f64>) -> (u32, [f64; 3], Point3<f64>) {
    let (proj, (t, _)) = bvh.project_local_point_and_get_location(p, false);
    let [a, b, c] = mesh.corners(t as usize);
    let mut w = barycentric(&proj.point, &a, &b, &c).map(|x| x.max(0.0));
    let s: f64 = w.iter().sum();
    if s > 0.0 {
        w = w.map(|x| x / s);
    } else {
        w = [1.0, 0.0, 0.0];
    }
    (t, w, proj.point)
}

fn build_wrap(dense: &Mesh, centre: Point3<f64>, ears: &[Point3<f64>]) -> Result<Wrap> {
    let bvh = trimesh(dense)?;
    let step = GRID_STEP_DEG.to_radians();
    let rows = (std::f64::consts::PI / step).round() as usize;
    let cols = 2 * rows;
    let far = 600.0;
    let mut wrap = Wrap { centre, rows, cols, step, radius: vec![None; rows * cols] };
    let ntri = dense.triangle_count() as u32;
    // (radius, front-facing) of the outermost hit along each direction.
    let hits: Vec<Option<(f64, bool)>> = (0..rows * cols)
        .into_par_iter()
        .map(|k| {
            let d = wrap.direction(k / cols, k % cols);
            let ray = Ray::new(centre + d * far, -d);
            let hit = bvh.cast_local_ray_and_get_normal(&ray, far - 1.0, false)?;
            let t = match hit.feature {
                FeatureId::Face(t) => t % ntri,
                _ => return Some((far - hit.time_of_impact, true)),
            };
            let [a, b, c] = dense.corners(t as usize);
            let n = (b - a).cross(&(c - a));
            Some((far - hit.time_of_impact, n.dot(&d) > 0.0))
        })
        .collect();
    // The opening is the region of missing or back-facing hits connected to the
    // bottom row; anything else (a stray back face) counts as surface.
    let mut opening = vec![false; rows * cols];
    let mut queue: VecDeque<usize> = VecDeque::new();
    for j in 0..cols {
        let k = (rows - 1) * cols + j;
        if !matches!(hits[k], Some((_, true))) {
            opening[k] = true;
            queue.push_back(k);
        }
    }
    while let Some(k) = queue.pop_front() {
        let (i, j) = (k / cols, k % cols);
        let mut nb = vec![i * cols + (j + 1) % cols, i * cols + (j + cols - 1) % cols];
        if i > 0 {
            nb.push(k - cols);
        }
        if i + 1 < rows {
            nb.push(k + cols);
        }
        for n in nb {
            if !opening[n] && !matches!(hits[n], Some((_, true))) {
                opening[n] = true;
                queue.push_back(n);
            }
        }
    }
    let mut radius: Vec<Option<f64>> =
        (0..rows * cols).map(|k| if opening[k] { None } else { hits[k].map(|h| h.0) }).collect();
    // Holes not connected to the neck (should not happen): fill from neighbours.
    for _ in 0..8 {
        let missing: Vec<usize> = (0..rows * cols).filter(|&k| !opening[k] && radius[k].is_none()).collect();
        if missing.is_empty() {
            break;
        }
        for k in missing {
            let (i, j) = (k / cols, k % cols);
            let nb = [
                i.checked_sub(1).map(|i| i * cols + j),
                (i + 1 < rows).then(|| (i + 1) * cols + j),
                Some(i * cols + (j + 1) % cols),
                Some(i * cols + (j + cols - 1) % cols),
            ];
            let vals: Vec<f64> = nb.iter().flatten().filter_map(|&n| radius[n]).collect();
            if !vals.is_empty() {
                radius[k] = Some(vals.iter().sum::<f64>() / vals.len() as f64);
            }
        }
    }
    let missing = radius.iter().zip(&opening).filter(|(r, o)| r.is_none() && !**o).count();
    ensure!(missing == 0, "the radial wrap of the mean head has {missing} unfilled cells");
    let closed = close_field(&radius, rows, cols, CLOSE_CELLS);
    // Ears: shrink-wrap them harder (wide closing, then a blur) so the low-resolution
    // mesh sees a smooth bump instead of a thin, jagged flap.
    let wide = box_blur(&close_field(&radius, rows, cols, EAR_CLOSE_CELLS), rows, cols, EAR_BLUR_CELLS);
    wrap.radius = closed;
    for (k, b) in wide.iter().enumerate() {
        let (Some(a), Some(b)) = (wrap.radius[k], *b) else { continue };
        let p = centre + wrap.direction(k / cols, k % cols) * a;
        let d = ears.iter().map(|e| (e - p).norm()).fold(f64::MAX, f64::min);
        let t = ((EAR_OUTER_MM - d) / (EAR_OUTER_MM - EAR_INNER_MM)).clamp(0.0, 1.0);
        let w = t * t * (3.0 - 2.0 * t);
        wrap.radius[k] = Some(a * (1.0 - w) + b.max(a) * w);
    }
    Ok(wrap)
}

/// Box blur (mean over a (2k+1)² window) of the valid cells.
fn box_blur(r: &[Option<f64>], rows: usize, cols: usize, k: usize) -> Vec<Option<f64>> {
    let mut horiz = r.to_vec();
    for i in 0..rows {
        for j in 0..cols {
            if r[i * cols + j].is_none() {
                continue;
            }
            let vals: Vec<f64> = (0..=2 * k).filter_map(|d| r[i * cols + (j + cols + d - k) % cols]).collect();
            horiz[i * cols + j] = Some(vals.iter().sum::<f64>() / vals.len() as f64);
        }
    }
    let mut out = horiz.clone();
    for i in 0..rows {
        for j in 0..cols {
            if horiz[i * cols + j].is_none() {
                continue;
            }
            let vals: Vec<f64> =
                (i.saturating_sub(k)..(i + k + 1).min(rows)).filter_map(|ii| horiz[ii * cols + j]).collect();
            out[i * cols + j] = Some(vals.iter().sum::<f64>() / vals.len() as f64);
        }
    }
    out
}

/// Morphological closing (max filter then min filter over a (2k+1)² window) of the
/// valid cells: fills valleys narrower than the window, keeps steps and ridges.
fn close_field(r: &[Option<f64>], rows: usize, cols: usize, k: usize) -> Vec<Option<f64>> {
    let filter = |input: &[Option<f64>], max: bool| -> Vec<Option<f64>> {
        let pick = |a: f64, b: f64| if max { a.max(b) } else { a.min(b) };
        let mut horiz = input.to_vec();
        for i in 0..rows {
            for j in 0..cols {
                let Some(mut v) = input[i * cols + j] else {
                    continue;
                };
                for dj in 1..=k {
                    for jj in [(j + dj) % cols, (j + cols - dj % cols) % cols] {
                        if let Some(x) = input[i * cols + jj] {
                            v = pick(v, x);
                        }
                    }
                }
                horiz[i * cols + j] = Some(v);
            }
        }
        let mut out = horiz.clone();
        for i in 0..rows {
            for j in 0..cols {
                let Some(mut v) = horiz[i * cols + j] else {
                    continue;
                };
                for ii in i.saturating_sub(k)..(i + k + 1).min(rows) {
                    if let Some(x) = horiz[ii * cols + j] {
                        v = pick(v, x);
                    }
                }
                out[i * cols + j] = Some(v);
            }
        }
        out
    };
    filter(&filter(r, true), false)
}

/// Edge length factor at `p`: `FEATURE_SIZE_RATIO` near the eye, nose and mouth
/// landmarks, 1 on the cranium.
fn sizing(p: &Point3<f64>, features: &[Point3<f64>]) -> f64 {
    let d = features.iter().map(|f| (f - p).norm()).fold(f64::MAX, f64::min);
    let t = ((d - NEAR_MM) / (FAR_MM - NEAR_MM)).clamp(0.0, 1.0);
    let s = t * t * (3.0 - 2.0 * t);
    FEATURE_SIZE_RATIO + (1.0 - FEATURE_SIZE_RATIO) * s
}

/// A sample's mirror image across the head's midplane (x = 0).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mirror {
    /// A pin (a landmark or the neck rim): held where it is.
    Pinned,
    /// On the midplane: its own image.
    Midline,
    /// Without an image: the image would have come too near a pin or an earlier sample
    /// (the neck rim's pins are not symmetric, nor is the mean of a few heads).
    Unpaired,
    /// The sample (index into the mesh's vertices) that is its image.
    Partner(u32),
}

fn mirrored(p: &Point3<f64>) -> Point3<f64> {
    Point3::new(-p.x, p.y, p.z)
}

/// Weighted farthest-point sampling of about `count` new points from `candidates` (each
/// as far as it can be from the `seeds` and the points chosen before it), made
/// mirror-symmetric: each chosen point comes with its image across the midplane,
/// projected onto `wrap`, or, when that image would lie within half the current spacing
/// of it, is moved onto the midplane alone. Unmirrored sampling put the two sides'
/// samples in unrelated places, so one inner eye corner got a fold and the other none,
/// and the nose region came within one edge of the left eye but not of the right.
/// Returns the points, each one's `Mirror` (partners as indices into the returned
/// points) and the final covering radius (in units of the sizing field).
fn farthest_points(
    candidates: &[Point3<f64>],
    weights: &[f64],
    seeds: &[Point3<f64>],
    count: usize,
    wrap: &TriMesh,
) -> (Vec<Point3<f64>>, Vec<Mirror>, f64) {
    let mut dist: Vec<f64> = candidates
        .par_iter()
        .zip(weights)
        .map(|(c, w)| seeds.iter().map(|p| (p - c).norm()).fold(f64::MAX, f64::min) * w)
        .collect();
    let onto_wrap = |p: &Point3<f64>| wrap.project_local_point_and_get_location(p, false).0.point;
    let mut chosen = Vec::new();
    let mut mirrors = Vec::new();
    let mut radius = 0.0;
    while chosen.len() < count {
        let (best, &d) = dist.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).expect("candidates");
        radius = d;
        let p = candidates[best];
        let crowded = |q: &Point3<f64>| {
            seeds.iter().chain(&chosen).map(|x| (x - q).norm()).fold(f64::MAX, f64::min) * weights[best] < d / 2.0
        };
        let new = if 2.0 * p.x.abs() * weights[best] < d / 2.0 {
            mirrors.push(Mirror::Midline);
            vec![onto_wrap(&Point3::new(0.0, p.y, p.z))]
        } else {
            let image = onto_wrap(&mirrored(&p));
            if crowded(&image) {
                mirrors.push(Mirror::Unpaired);
                vec![p]
            } else {
                let k = chosen.len() as u32;
                mirrors.extend([Mirror::Partner(k + 1), Mirror::Partner(k)]);
                vec![p, image]
            }
        };
        for q in new {
            chosen.push(q);
            dist.par_iter_mut().zip(candidates.par_iter().zip(weights)).for_each(|(di, (c, w))| {
                let x = (c - q).norm() * w;
                if x < *di {
                    *di = x;
                }
            });
        }
    }
    (chosen, mirrors, radius)
}

/// Resamples a closed polyline at roughly `spacing`.
fn resample_loop(points: &[Point3<f64>], spacing: f64) -> Vec<Point3<f64>> {
    let n = points.len();
    let total: f64 = (0..n).map(|k| (points[(k + 1) % n] - points[k]).norm()).sum();
    let count = ((total / spacing).round() as usize).max(8);
    let step = total / count as f64;
    let mut out = Vec::with_capacity(count);
    let (mut k, mut acc) = (0usize, 0.0);
    for s in 0..count {
        let target = s as f64 * step;
        while acc + (points[(k + 1) % n] - points[k]).norm() < target && k < n - 1 {
            acc += (points[(k + 1) % n] - points[k]).norm();
            k += 1;
        }
        let seg = points[(k + 1) % n] - points[k];
        let f = if seg.norm() > 0.0 { ((target - acc) / seg.norm()).clamp(0.0, 1.0) } else { 0.0 };
        out.push(points[k] + seg * f);
    }
    out
}

/// The neck rim moved onto the mean head's own open border below the chin (the neck
/// cut the scans share). The wrap's rim is the last radial cell above the opening,
/// 3–4 mm above the cut; on the cut, the generic ends where every scan ends, and its
/// border vertices have homes on every scan's lower edge, which the fit can then use
/// (`FitParams::neck_edge`).
fn on_neck_cut(dense: &Mesh, rim_pins: &[Point3<f64>], menton: Point3<f64>) -> Result<Vec<Point3<f64>>> {
    let below_chin = |v: u32| dense.positions[v as usize].y < menton.y;
    let cut: Vec<[Point3<f64>; 2]> = crate::mesh::boundary_edges(&dense.triangles)
        .into_iter()
        .filter(|e| e.iter().all(|&v| below_chin(v)))
        .map(|[a, b]| [dense.positions[a as usize], dense.positions[b as usize]])
        .collect();
    ensure!(!cut.is_empty(), "the mean head has no open border below the chin (no neck cut)");
    Ok(rim_pins
        .iter()
        .map(|p| {
            cut.iter()
                .map(|[a, b]| crate::mesh::closest_on_segment(p, a, b))
                .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
                .expect("a non-empty cut")
        })
        .collect())
}

fn remesh(dense: &Mesh, landmarks: &[Point3<f64>]) -> Result<Remeshed> {
    let by = |name: &str| -> Point3<f64> {
        landmarks[FEATURE_POINTS.iter().position(|d| d.name == name).expect("known landmark")]
    };
    // Head centre: between the tragions, halfway between the face and the back of the
    // head at that height.
    let (t_l, t_r) = (by("t_l"), by("t_r"));
    let cy = (t_l.y + t_r.y) / 2.0;
    let band: Vec<f64> =
        dense.positions.iter().filter(|p| (p.y - cy).abs() < 15.0 && p.x.abs() < 20.0).map(|p| p.z).collect();
    ensure!(!band.is_empty(), "mean head has no vertices at ear height");
    let (zmin, zmax) = band.iter().fold((f64::MAX, f64::MIN), |(a, b), &z| (a.min(z), b.max(z)));
    let centre = Point3::new(0.0, cy, (zmin + zmax) / 2.0);
    let wrap = build_wrap(dense, centre, &[t_l, t_r])?;
    let (wrap_mesh, rim) = wrap.mesh();
    let wrap_bvh = trimesh(&wrap_mesh)?;

    let features: Vec<Point3<f64>> = FEATURE_POINTS
        .iter()
        .zip(landmarks)
        .filter(|(d, _)| {
            matches!(d.group, FeatureGroup::Eyes | FeatureGroup::Nose | FeatureGroup::Mouth)
                || d.name.starts_with("brow")
                || d.name.starts_with("sci")
        })
        .map(|(_, p)| *p)
        .collect();
    let h: Vec<f64> = wrap_mesh.positions.par_iter().map(|p| sizing(p, &features)).collect();
    let w: Vec<f64> = h.iter().map(|x| 1.0 / x).collect();
    // The samples are drawn from the wrap, but some landmarks lie inside it: the inner
    // eye corners sit 5–6 mm deep under the bridge the closing lays over the canthus.
    // Measured from the landmark itself, a sample can land on the wrap straight in
    // front of it, at almost the same direction from the centre, and the triangulation
    // then folds a slit between the two. Seeding the sampling with the landmarks'
    // projections onto the wrap as well keeps every sample a full spacing away from
    // where a landmark is seen from the centre.
    let mut seeds: Vec<Point3<f64>> = landmarks.to_vec();
    seeds.extend(landmarks.iter().map(|p| wrap_bvh.project_local_point_and_get_location(p, false).0.point));
    // Pass 1 finds the spacing for the neck rim; pass 2 samples with the rim pinned.
    let (_, _, radius) =
        farthest_points(&wrap_mesh.positions, &w, &seeds, TARGET_VERTICES - landmarks.len(), &wrap_bvh);
    let rim_spacing = radius * 1.6;
    // The per-column rim of the wrap flickers by a cell or two: smooth it first.
    let n = rim.len();
    let rim: Vec<Point3<f64>> = (0..n)
        .map(|k| {
            let sum = (0..=2 * RIM_SMOOTH).fold(Vector3::zeros(), |a, d| a + rim[(k + n + d - RIM_SMOOTH) % n].coords);
            Point3::from(sum / (2 * RIM_SMOOTH + 1) as f64)
        })
        .collect();
    let rim_pins = resample_loop(&rim, rim_spacing);
    seeds.extend(&rim_pins);
    let mut pins: Vec<Point3<f64>> = landmarks.to_vec();
    pins.extend(&rim_pins);
    let (samples, sample_mirrors, _) =
        farthest_points(&wrap_mesh.positions, &w, &seeds, TARGET_VERTICES - pins.len(), &wrap_bvh);
    let fixed = pins.len();
    let rim_range = landmarks.len()..fixed;
    let mut mirror = vec![Mirror::Pinned; fixed];
    mirror.extend(sample_mirrors.into_iter().map(|m| match m {
        Mirror::Partner(k) => Mirror::Partner(k + fixed as u32),
        other => other,
    }));
    let mut positions = pins;
    positions.extend(samples);

    // Spherical Delaunay: planar Delaunay of the stereographic projection from the neck.
    let neck = rim_pins.iter().fold(Vector3::zeros(), |a, p| a + (p - centre).normalize()).normalize();
    let triangles = spherical_delaunay(&positions, &centre, &neck, &rim_range)?;
    let mut mesh = Mesh::new(positions, triangles);
    orient_outward(&mut mesh, &centre);

    // Relaxation: springs with rest lengths from the sizing field, projection back onto
    // the wrap, and edge flips that raise the minimum angle.
    let h_at = |p: &Point3<f64>| sizing(p, &features);
    for round in 0..RELAX_ROUNDS {
        relax(&mut mesh, &mirror, &h_at, &wrap_bvh);
        flip_edges(&mut mesh);
        if round == RELAX_ROUNDS - 1 {
            break;
        }
    }
    let on_cut = on_neck_cut(dense, &mesh.positions[rim_range.clone()], by("me"))?;
    mesh.positions[rim_range].copy_from_slice(&on_cut);
    Ok(Remeshed { mesh, centre })
}

/// Spherical Delaunay triangulation of the samples' directions from `centre`: the
/// planar Delaunay triangulation of their stereographic projection from the neck
/// direction, constrained to the neck rim (`rim`, consecutive samples in loop order);
/// the triangles outside the rim polygon (the neck cap) are dropped.
fn spherical_delaunay(
    positions: &[Point3<f64>],
    centre: &Point3<f64>,
    neck: &Vector3<f64>,
    rim: &std::ops::Range<usize>,
) -> Result<Vec<[u32; 3]>> {
    let e1 = neck.cross(&Vector3::z()).normalize();
    let e2 = neck.cross(&e1);
    let mut dt: ConstrainedDelaunayTriangulation<spade::Point2<f64>> = ConstrainedDelaunayTriangulation::new();
    let mut index_of: HashMap<usize, u32> = HashMap::new();
    let mut handles = Vec::with_capacity(positions.len());
    let mut plane = Vec::with_capacity(positions.len());
    for (k, p) in positions.iter().enumerate() {
        let u = (p - centre).normalize();
        let s = 1.0 - u.dot(neck);
        ensure!(s > 1e-6, "a sample lies in the neck direction");
        let q = Point2::new(u.dot(&e1) / s, u.dot(&e2) / s);
        let handle =
            dt.insert(spade::Point2::new(q.x, q.y)).map_err(|e| anyhow::anyhow!("Delaunay insertion: {e:?}"))?;
        ensure!(
            index_of.insert(handle.index(), k as u32).is_none(),
            "two samples project to the same point (vertex {k})"
        );
        handles.push(handle);
        plane.push(q);
    }
    for k in rim.clone() {
        let next = if k + 1 == rim.end { rim.start } else { k + 1 };
        dt.add_constraint(handles[k], handles[next]);
    }
    ensure!(dt.num_vertices() == positions.len(), "the neck rim constraints intersect");
    let polygon: Vec<Point2<f64>> = plane[rim.clone()].to_vec();
    let mut tris = Vec::new();
    for face in dt.inner_faces() {
        let [a, b, c] = face.vertices().map(|v| index_of[&v.fix().index()]);
        let centroid =
            Point2::from((plane[a as usize].coords + plane[b as usize].coords + plane[c as usize].coords) / 3.0);
        if point_in_polygon(&centroid, &polygon) {
            tris.push([a, b, c]);
        }
    }
    Ok(tris)
}

/// Even-odd point-in-polygon test.
fn point_in_polygon(q: &Point2<f64>, polygon: &[Point2<f64>]) -> bool {
    let mut inside = false;
    let n = polygon.len();
    for k in 0..n {
        let (a, b) = (polygon[k], polygon[(k + 1) % n]);
        if (a.y > q.y) != (b.y > q.y) && q.x < a.x + (q.y - a.y) / (b.y - a.y) * (b.x - a.x) {
            inside = !inside;
        }
    }
    inside
}

/// Flips every triangle if most of them face the centre.
fn orient_outward(mesh: &mut Mesh, centre: &Point3<f64>) {
    let score: f64 = (0..mesh.triangle_count())
        .map(|t| {
            let [a, b, c] = mesh.corners(t);
            (b - a).cross(&(c - a)).dot(&(Point3::from((a.coords + b.coords + c.coords) / 3.0) - centre)).signum()
        })
        .sum();
    if score < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
}

fn neighbours(mesh: &Mesh) -> Vec<Vec<u32>> {
    crate::mesh::vertex_neighbours(mesh.vertex_count(), &mesh.triangles)
}

/// One round of spring relaxation (DistMesh-like) of the free vertices, tangential to
/// the surface, then projection onto the wrap; the moved samples are then made
/// symmetric again (`mirror`): each pair meets halfway between one and the other's
/// image, and a midline sample returns to the midplane.
fn relax(mesh: &mut Mesh, mirror: &[Mirror], h_at: &dyn Fn(&Point3<f64>) -> f64, wrap: &TriMesh) {
    let nb = neighbours(mesh);
    let normals = mesh.vertex_normals();
    let h: Vec<f64> = mesh.positions.iter().map(h_at).collect();
    // Scale rest lengths so that they match the current edges on average.
    let (mut sl, mut sh) = (0.0, 0.0);
    for (i, n) in nb.iter().enumerate() {
        for &j in n {
            sl += (mesh.positions[j as usize] - mesh.positions[i]).norm_squared();
            sh += ((h[i] + h[j as usize]) / 2.0).powi(2);
        }
    }
    let scale = (sl / sh.max(1e-12)).sqrt();
    let moved: Vec<Point3<f64>> = (0..mesh.vertex_count())
        .into_par_iter()
        .map(|i| {
            let p = mesh.positions[i];
            if mirror[i] == Mirror::Pinned || nb[i].is_empty() {
                return p;
            }
            let mut force = Vector3::zeros();
            for &j in &nb[i] {
                let e = p - mesh.positions[j as usize];
                let len = e.norm();
                if len < 1e-9 {
                    continue;
                }
                let rest = scale * (h[i] + h[j as usize]) / 2.0;
                force += e / len * (rest - len);
            }
            let n = normals[i];
            let tangential = force - n * force.dot(&n);
            let step = tangential * (0.25 / nb[i].len() as f64 * 4.0).min(0.35);
            let target = p + step;
            let (proj, _) = wrap.project_local_point_and_get_location(&target, false);
            proj.point
        })
        .collect();
    let onto_wrap = |p: Point3<f64>| wrap.project_local_point_and_get_location(&p, false).0.point;
    mesh.positions = (0..moved.len())
        .into_par_iter()
        .map(|i| match mirror[i] {
            Mirror::Pinned | Mirror::Unpaired => moved[i],
            Mirror::Midline => onto_wrap(Point3::new(0.0, moved[i].y, moved[i].z)),
            Mirror::Partner(j) => onto_wrap(nalgebra::center(&moved[i], &mirrored(&moved[j as usize]))),
        })
        .collect();
}

fn triangle_angles(p: &[Point3<f64>; 3]) -> [f64; 3] {
    let angle = |a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>| {
        let (u, v) = (b - a, c - a);
        let (nu, nv) = (u.norm(), v.norm());
        if nu == 0.0 || nv == 0.0 {
            0.0
        } else {
            (u.dot(&v) / (nu * nv)).clamp(-1.0, 1.0).acos()
        }
    };
    [angle(&p[0], &p[1], &p[2]), angle(&p[1], &p[2], &p[0]), angle(&p[2], &p[0], &p[1])]
}

fn min_angle(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> f64 {
    triangle_angles(&[*a, *b, *c]).iter().cloned().fold(f64::MAX, f64::min)
}

/// Flips interior edges where that raises the smaller minimum angle of the two
/// triangles, without folding the surface. Repeats until nothing changes.
fn flip_edges(mesh: &mut Mesh) {
    for _ in 0..10 {
        let edge_tris = edge_triangles(&mesh.triangles);
        let mut edges: Vec<(u32, u32)> = edge_tris.iter().filter(|(_, v)| v.len() == 2).map(|(e, _)| *e).collect();
        edges.sort_unstable();
        let mut touched = vec![false; mesh.triangle_count()];
        // Edges made by this pass's flips: two quads may share a diagonal-to-be (on a
        // mirror-symmetric head, across the midline), and flipping both would give that
        // edge four triangles.
        let mut made: HashSet<(u32, u32)> = HashSet::new();
        let mut flips = 0;
        for e in edges {
            let ts = &edge_tris[&e];
            let (t1, t2) = (ts[0], ts[1]);
            if touched[t1] || touched[t2] {
                continue;
            }
            // Orient: t1 = [a, b, c], t2 = [b, a, d].
            let tri1 = mesh.triangles[t1];
            let k = (0..3).find(|&k| {
                let (x, y) = (tri1[k], tri1[(k + 1) % 3]);
                (x.min(y), x.max(y)) == e
            });
            let Some(k) = k else { continue };
            let (a, b, c) = (tri1[k], tri1[(k + 1) % 3], tri1[(k + 2) % 3]);
            let tri2 = mesh.triangles[t2];
            let Some(&d) = tri2.iter().find(|&&v| v != a && v != b) else {
                continue;
            };
            if c == d || edge_tris.contains_key(&(c.min(d), c.max(d))) || made.contains(&(c.min(d), c.max(d))) {
                continue;
            }
            let p = |v: u32| mesh.positions[v as usize];
            let before = min_angle(&p(a), &p(b), &p(c)).min(min_angle(&p(b), &p(a), &p(d)));
            let after = min_angle(&p(a), &p(d), &p(c)).min(min_angle(&p(d), &p(b), &p(c)));
            if after <= before + 1e-3 {
                continue;
            }
            let n = |x: u32, y: u32, z: u32| (p(y) - p(x)).cross(&(p(z) - p(x)));
            let old = n(a, b, c).normalize() + n(b, a, d).normalize();
            let (n1, n2) = (n(a, d, c), n(d, b, c));
            if n1.norm() < 1e-12 || n2.norm() < 1e-12 {
                continue;
            }
            let (n1, n2) = (n1.normalize(), n2.normalize());
            if n1.dot(&old) < 0.5 || n2.dot(&old) < 0.5 || n1.dot(&n2) < 0.3 {
                continue;
            }
            mesh.triangles[t1] = [a, d, c];
            mesh.triangles[t2] = [d, b, c];
            made.insert((c.min(d), c.max(d)));
            touched[t1] = true;
            touched[t2] = true;
            flips += 1;
        }
        if flips == 0 {
            break;
        }
    }
}

/// Boundary loops (as vertex cycles) and manifoldness checks.
fn boundary_loops(mesh: &Mesh) -> Result<Vec<Vec<u32>>> {
    let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
    let mut undirected: HashMap<(u32, u32), usize> = HashMap::new();
    for tri in &mesh.triangles {
        ensure!(tri[0] != tri[1] && tri[1] != tri[2] && tri[0] != tri[2], "triangle {tri:?} repeats a vertex");
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            *directed.entry((a, b)).or_default() += 1;
            *undirected.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    if let Some((e, n)) = undirected.iter().find(|(_, &n)| n > 2) {
        bail!("edge {e:?} is used by {n} triangles");
    }
    if let Some((e, _)) = directed.iter().find(|(_, &n)| n > 1) {
        bail!("edge {e:?} is used twice in the same direction: inconsistent orientation");
    }
    // Boundary half-edges: (a, b) without (b, a).
    let mut next: HashMap<u32, u32> = HashMap::new();
    for &(a, b) in directed.keys() {
        if !directed.contains_key(&(b, a)) {
            ensure!(next.insert(a, b).is_none(), "vertex {a} is on the boundary twice (non-manifold)");
        }
    }
    let mut loops = Vec::new();
    let mut seen = HashSet::new();
    let mut starts: Vec<u32> = next.keys().copied().collect();
    starts.sort_unstable();
    for s in starts {
        if seen.contains(&s) {
            continue;
        }
        let mut cycle = vec![s];
        seen.insert(s);
        let mut v = next[&s];
        while v != s {
            ensure!(seen.insert(v), "boundary does not close at vertex {v}");
            cycle.push(v);
            v = *next.get(&v).with_context(|| format!("boundary breaks at vertex {v}"))?;
        }
        loops.push(cycle);
    }
    Ok(loops)
}

/// The generic mesh must be a manifold disc-with-head: one boundary loop (the neck),
/// every vertex used, no degenerate triangles, outward orientation.
fn check_topology(mesh: &Mesh, centre: &Point3<f64>) -> Result<()> {
    let loops = boundary_loops(mesh)?;
    ensure!(loops.len() == 1, "the generic mesh has {} boundary loops (expected only the neck)", loops.len());
    let mut used = vec![false; mesh.vertex_count()];
    for t in &mesh.triangles {
        for &v in t {
            used[v as usize] = true;
        }
    }
    if let Some(v) = used.iter().position(|u| !u) {
        bail!("vertex {v} of the generic mesh is in no triangle");
    }
    for t in 0..mesh.triangle_count() {
        let [a, b, c] = mesh.corners(t);
        ensure!((b - a).cross(&(c - a)).norm() > 1e-6, "triangle {t} is degenerate");
    }
    ensure!(signed_volume(mesh, centre) > 0.0, "the generic mesh faces inwards");
    Ok(())
}

/// Volume enclosed by the mesh closed by a fan from `centre` (positive when outward).
fn signed_volume(mesh: &Mesh, centre: &Point3<f64>) -> f64 {
    (0..mesh.triangle_count())
        .map(|t| {
            let [a, b, c] = mesh.corners(t).map(|p| p - centre);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

/// Feature points: the closest point of the generic mesh to each mean landmark.
fn tag_feature_points(mesh: &Mesh, landmarks: &[Point3<f64>]) -> Vec<FeaturePoint> {
    let bvh = trimesh(mesh).expect("non-empty generic mesh");
    FEATURE_POINTS
        .iter()
        .zip(landmarks)
        .map(|(def, p)| {
            let (t, w, _) = closest(&bvh, mesh, p);
            let w = round_barycentric(w, 6);
            FeaturePoint { name: def.name.to_string(), triangle: t, barycentric: w, appendix_a: def.appendix_a }
        })
        .collect()
}

fn renumber_by_region(mesh: &Mesh, regions: &[Region]) -> (Mesh, Vec<Region>) {
    let rank = |r: Region| Region::ALL.iter().position(|&x| x == r).unwrap_or(0);
    let mut order: Vec<usize> = (0..mesh.vertex_count()).collect();
    order.sort_by(|&a, &b| {
        let (p, q) = (mesh.positions[a], mesh.positions[b]);
        rank(regions[a]).cmp(&rank(regions[b])).then(q.y.total_cmp(&p.y)).then(p.x.total_cmp(&q.x)).then(a.cmp(&b))
    });
    let mut new_index = vec![0u32; order.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old] = new as u32;
    }
    let positions = order.iter().map(|&v| mesh.positions[v]).collect();
    let triangles = mesh.triangles.iter().map(|t| t.map(|v| new_index[v as usize])).collect();
    (Mesh::new(positions, triangles), order.iter().map(|&v| regions[v]).collect())
}

/// Rounds barycentric coordinates to `digits` decimals (short, exactly re-readable
/// JSON), giving the largest one the remainder so that they still sum to 1.
fn round_barycentric(w: [f64; 3], digits: i32) -> [f64; 3] {
    let mut r = w.map(|x| sampling::round(x.max(0.0), digits));
    let k = (0..3).max_by(|&a, &b| r[a].total_cmp(&r[b])).unwrap_or(0);
    r[k] = sampling::round(1.0 - (0..3).filter(|&i| i != k).map(|i| r[i]).sum::<f64>(), digits);
    r
}

/// Each generic vertex's closest point on the mean refined head.
fn truth_map(mean: &Mesh, generic: &Mesh) -> TruthMap {
    let bvh = trimesh(mean).expect("non-empty mean head");
    let homes = generic
        .positions
        .par_iter()
        .map(|p| {
            let (t, w, _) = closest(&bvh, mean, p);
            (t, round_barycentric(w, 7))
        })
        .collect();
    TruthMap { homes }
}

// ---------------------------------------------------------------------------------------
// Regions
// ---------------------------------------------------------------------------------------

/// Convex hull (2D, x/y of the front view) of points, grown by `margin` mm.
struct FrontPolygon {
    hull: Vec<Point2<f64>>,
    margin: f64,
    /// Only vertices at least this far forward (z) belong.
    min_z: f64,
}

impl FrontPolygon {
    fn new(points: &[Point3<f64>], margin: f64, depth: f64) -> FrontPolygon {
        let pts: Vec<Point2<f64>> = points.iter().map(|p| Point2::new(p.x, p.y)).collect();
        let min_z = points.iter().map(|p| p.z).fold(f64::MAX, f64::min) - depth;
        FrontPolygon { hull: convex_hull_2d(&pts), margin, min_z }
    }

    /// Signed distance to the hull in the front view (negative inside).
    fn distance(&self, p: &Point3<f64>) -> f64 {
        let q = Point2::new(p.x, p.y);
        let n = self.hull.len();
        let mut inside = true;
        let mut best = f64::MAX;
        for k in 0..n {
            let (a, b) = (self.hull[k], self.hull[(k + 1) % n]);
            let e = b - a;
            let cross = e.x * (q.y - a.y) - e.y * (q.x - a.x);
            if cross < 0.0 {
                inside = false;
            }
            let t = ((q - a).dot(&e) / e.norm_squared().max(1e-12)).clamp(0.0, 1.0);
            best = best.min((a + e * t - q).norm());
        }
        if inside {
            -best
        } else {
            best
        }
    }

    fn contains(&self, p: &Point3<f64>) -> bool {
        p.z >= self.min_z && self.distance(p) <= self.margin
    }
}

/// Counter-clockwise convex hull (monotone chain).
fn convex_hull_2d(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross =
        |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
    let mut hull: Vec<Point2<f64>> = Vec::new();
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> =
            if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for p in iter {
            while hull.len() >= start + 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

/// Region labels from the mean landmarks: nose (root to base and alae), mouth (lips and
/// philtrum up to below the nose, a bit beyond the mouth corners), eyes (both eyes and
/// brows, joined over the glabella), chin (below the labiomental sulcus to under the
/// chin, between the front jaw points, and a band along the jaw line to both gonions),
/// rest; each region made one connected piece.
fn assign_regions(mesh: &Mesh, landmarks: &[Point3<f64>], centre: &Point3<f64>) -> Vec<Region> {
    let by = |name: &str| -> Point3<f64> {
        landmarks[FEATURE_POINTS.iter().position(|d| d.name == name).expect("known landmark")]
    };
    let both = |names: &[&str]| -> Vec<Point3<f64>> {
        names
            .iter()
            .flat_map(|n| {
                if FEATURE_POINTS.iter().any(|d| d.name == *n) {
                    vec![by(n)]
                } else {
                    vec![by(&format!("{n}_l")), by(&format!("{n}_r"))]
                }
            })
            .collect()
    };
    let sn = by("sn");
    let nose = FrontPolygon::new(
        &both(&["n", "mf", "se", "nose_ridge", "supratip", "prn", "c", "sn", "al", "ac", "sbal"]),
        2.5,
        25.0,
    );
    let mut mouth_pts = both(&[
        "ch",
        "cph",
        "ls_lat",
        "ls",
        "li",
        "sto",
        "upper_lip_lateral",
        "lower_lip_medial",
        "lower_lip_lateral",
        "fissure",
    ]);
    // Philtrum up to just below the nose, and a little beyond the corners.
    mouth_pts.push(sn + Vector3::new(0.0, -2.0, 0.0));
    for s in ["sbal_l", "sbal_r"] {
        mouth_pts.push(by(s) + Vector3::new(0.0, -2.5, 0.0));
    }
    for s in ["ch_l", "ch_r"] {
        let ch = by(s);
        mouth_pts.push(ch + Vector3::new(ch.x.signum() * 5.0, 0.0, -2.0));
    }
    let li = by("li");
    let sl = by("sl");
    mouth_pts.push(Point3::new(0.0, (li.y + sl.y) / 2.0, li.z));
    let mouth = FrontPolygon::new(&mouth_pts, 1.5, 20.0);
    let eyes = FrontPolygon::new(
        &both(&[
            "en",
            "ex",
            "ps",
            "pi",
            "or",
            "fz",
            "sci",
            "brow_medial",
            "brow_mid_lateral",
            "brow_lateral",
            "eye_upper_medial",
            "eye_upper_lateral",
            "eye_lower_medial",
            "eye_lower_lateral",
            "g",
        ]),
        4.0,
        30.0,
    );
    let (me, gn) = (by("me"), by("gn"));
    let (jf_l, jf_r) = (by("jaw_front_l"), by("jaw_front_r"));
    let chin_top = (li.y + sl.y) / 2.0;
    let chin_bottom = me.y.min(gn.y) - 6.0;
    let chin_back = me.z - 28.0;
    let chin = |p: &Point3<f64>| {
        // Between the front jaw points, tapering slightly upwards, from below the lower
        // lip down to under the chin.
        let half = (jf_l.x - jf_r.x).abs() / 2.0 + 2.0;
        p.y <= chin_top && p.y >= chin_bottom && p.x.abs() <= half && p.z >= chin_back && p.z > centre.z
    };
    // The chin region runs back along the jaw line to both gonions: the chin's mandible
    // width, half-length and arc are measured there, and a feature can only control what
    // its region moves.
    let mouth_corner_y = by("ch_l").y.max(by("ch_r").y);
    let jaw_line: Vec<(Point3<f64>, Point3<f64>)> = ["l", "r"]
        .iter()
        .flat_map(|side| {
            let chain = [
                gn,
                by(&format!("jaw_front_{side}")),
                by(&format!("go_lat_{side}")),
                by(&format!("jaw_{side}")),
                by(&format!("go_{side}")),
            ];
            chain.windows(2).map(|w| (w[0], w[1])).collect::<Vec<_>>()
        })
        .collect();
    let near_jaw = |p: &Point3<f64>| {
        p.y <= mouth_corner_y - 2.0 && jaw_line.iter().any(|(a, b)| segment_distance(p, a, b) <= JAW_BAND_MM)
    };
    let mut regions: Vec<Region> = mesh
        .positions
        .iter()
        .map(|p| {
            if nose.contains(p) {
                Region::Nose
            } else if mouth.contains(p) && p.y < sn.y {
                Region::Mouth
            } else if eyes.contains(p) {
                Region::Eyes
            } else if chin(p) || near_jaw(p) {
                Region::Chin
            } else {
                Region::Rest
            }
        })
        .collect();
    // Feature points always carry their own region.
    for (def, p) in FEATURE_POINTS.iter().zip(landmarks) {
        let region = match def.group {
            FeatureGroup::Eyes => Some(Region::Eyes),
            FeatureGroup::Nose => Some(Region::Nose),
            FeatureGroup::Mouth => Some(Region::Mouth),
            _ => None,
        };
        if let Some(r) = region {
            if let Some(v) = mesh.positions.iter().position(|q| (q - p).norm() < 1e-3) {
                regions[v] = r;
            }
        }
    }
    make_contiguous(mesh, &mut regions);
    regions
}

/// Half-width (mm) of the band along the jaw line that belongs to the chin region.
const JAW_BAND_MM: f64 = 12.0;

/// Keeps the largest connected piece of each region; smaller pieces join the region
/// most of their neighbours have.
fn make_contiguous(mesh: &Mesh, regions: &mut [Region]) {
    let nb = neighbours(mesh);
    for _ in 0..4 {
        let mut changed = false;
        for region in Region::ALL {
            let mut comp = vec![usize::MAX; regions.len()];
            let mut pieces: Vec<Vec<usize>> = Vec::new();
            for s in 0..regions.len() {
                if regions[s] != region || comp[s] != usize::MAX {
                    continue;
                }
                let id = pieces.len();
                let mut piece = vec![s];
                comp[s] = id;
                let mut k = 0;
                while k < piece.len() {
                    let v = piece[k];
                    k += 1;
                    for &u in &nb[v] {
                        let u = u as usize;
                        if regions[u] == region && comp[u] == usize::MAX {
                            comp[u] = id;
                            piece.push(u);
                        }
                    }
                }
                pieces.push(piece);
            }
            if pieces.len() <= 1 {
                continue;
            }
            let largest = (0..pieces.len()).max_by_key(|&i| pieces[i].len()).unwrap_or(0);
            for (i, piece) in pieces.iter().enumerate() {
                if i == largest {
                    continue;
                }
                let mut votes: HashMap<Region, usize> = HashMap::new();
                for &v in piece {
                    for &u in &nb[v] {
                        if regions[u as usize] != region {
                            *votes.entry(regions[u as usize]).or_default() += 1;
                        }
                    }
                }
                let target = Region::ALL
                    .into_iter()
                    .filter(|r| *r != region)
                    .max_by_key(|r| votes.get(r).copied().unwrap_or(0))
                    .unwrap_or(Region::Rest);
                for &v in piece {
                    regions[v] = target;
                }
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::OnceLock;

    struct Built {
        model: GenericModel,
        truth: TruthMap,
        /// Mean landmarks and mean head, recomputed independently through the generator.
        landmarks: Vec<Point3<f64>>,
        mean: Mesh,
        centre: Point3<f64>,
    }

    /// One build shared by the tests: the committed model's recipe (about 8 s in release).
    fn built() -> &'static Built {
        static BUILT: OnceLock<Built> = OnceLock::new();
        BUILT.get_or_init(|| {
            let opts = GenericOptions::default();
            let (model, truth, stats) = make_generic(&opts).expect("generic model builds");
            let c =
                stats["centre_mm"].as_array().expect("centre").iter().map(|x| x.as_f64().unwrap()).collect::<Vec<_>>();
            let mut assets = Assets::open_default().unwrap();
            let generator = Generator::new(&mut assets).unwrap();
            let head = HeadModel::load(&mut assets, &[]).unwrap();
            let specs = sampling::sample_population(opts.count, opts.seed, generator.axes());
            let mut sum: Vec<Vector3<f64>> = Vec::new();
            let mut mean = Mesh::default();
            for spec in &specs {
                let (s, _) = generator.canonical_surface(spec).unwrap();
                if sum.is_empty() {
                    sum = vec![Vector3::zeros(); s.vertex_count()];
                }
                for (a, p) in sum.iter_mut().zip(&s.positions) {
                    *a += p.coords;
                }
                mean = s;
            }
            mean.positions = sum.into_iter().map(|v| Point3::from(v / specs.len() as f64)).collect();
            let landmarks =
                FEATURE_POINTS.iter().map(|d| mean.positions[head.local(d.vertex).unwrap() as usize]).collect();
            Built { model, truth, landmarks, mean, centre: Point3::new(c[0], c[1], c[2]) }
        })
    }

    /// The generic ends where the scans end: every border vertex lies on the mean head's
    /// own neck cut (the PLY's f32 aside), so its true home is on every scan's lower edge.
    #[test]
    fn the_neck_border_lies_on_the_mean_heads_cut() {
        let Built { model, mean, .. } = built();
        let cut: Vec<[Point3<f64>; 2]> = crate::mesh::boundary_edges(&mean.triangles)
            .into_iter()
            .map(|[a, b]| [mean.positions[a as usize], mean.positions[b as usize]])
            .collect();
        let loops = boundary_loops(&model.mesh).expect("manifold");
        for &v in &loops[0] {
            let p = model.mesh.positions[v as usize];
            let d = cut
                .iter()
                .map(|[a, b]| (crate::mesh::closest_on_segment(&p, a, b) - p).norm())
                .fold(f64::MAX, f64::min);
            assert!(d < 1e-3, "neck border vertex {v} at {p} is {d} mm off the mean head's cut");
        }
    }

    #[test]
    fn built_model_has_the_papers_size_and_is_a_clean_open_head() {
        let Built { model, centre, .. } = built();
        let m = &model.mesh;
        assert!((1000..=1250).contains(&m.vertex_count()), "{} vertices", m.vertex_count());
        assert!((2000..=2500).contains(&m.triangle_count()), "{} triangles", m.triangle_count());
        let loops = boundary_loops(m).expect("manifold, consistently oriented");
        assert_eq!(loops.len(), 1, "only the neck is open");
        // The open border is the neck: below the mouth all round, well below the chin in
        // front, and no feature point on it.
        let at = |name: &str| {
            model.feature_positions(&m.positions)[FEATURE_POINTS.iter().position(|d| d.name == name).unwrap()]
        };
        let (sl, me) = (at("sl"), at("me"));
        for &v in &loops[0] {
            let p = m.positions[v as usize];
            assert!(p.y < sl.y, "neck border vertex {v} at {p} is above the mouth");
            if p.z > me.z - 40.0 {
                assert!(p.y < me.y - 15.0, "neck border vertex {v} at {p} is not below the chin");
            }
        }
        let on_border: HashSet<u32> = loops[0].iter().copied().collect();
        for fp in &model.feature_points {
            let t = m.triangles[fp.triangle as usize];
            for (v, w) in t.iter().zip(fp.barycentric) {
                assert!(w < 0.5 || !on_border.contains(v), "{} is on the neck border", fp.name);
            }
        }
        check_topology(m, centre).expect("topology");
        let outward = (0..m.triangle_count())
            .filter(|&t| {
                let [a, b, c] = m.corners(t);
                (b - a).cross(&(c - a)).dot(&(Point3::from((a.coords + b.coords + c.coords) / 3.0) - centre)) > 0.0
            })
            .count();
        assert!(
            outward as f64 > 0.97 * m.triangle_count() as f64,
            "{outward} of {} triangles face away from the centre",
            m.triangle_count()
        );
        let q = quality(m);
        assert!(q.min_angle_deg > 10.0, "{q:?}");
        assert!(q.mean_min_angle_deg > 40.0, "{q:?}");
    }

    /// The head is sampled mirror-symmetrically: every vertex off the neck border has an
    /// image across the midplane within the mean head's own asymmetry (about 0.1 mm),
    /// in the same region.
    #[test]
    fn the_generic_is_mirror_symmetric_in_vertices_and_regions() {
        let Built { model, .. } = built();
        let m = &model.mesh;
        let border: HashSet<u32> = crate::mesh::boundary_vertices(&m.triangles).into_iter().collect();
        for (v, p) in m.positions.iter().enumerate() {
            if border.contains(&(v as u32)) {
                continue;
            }
            let image = mirrored(p);
            let (w, d) = m
                .positions
                .iter()
                .enumerate()
                .map(|(w, q)| (w, (q - image).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("vertices");
            assert!(d < 0.5, "vertex {v} at {p}: the nearest to its mirror image is {d:.2} mm away");
            assert_eq!(model.regions[v], model.regions[w], "vertex {v} at {p} and its image {w}");
        }
    }

    /// A landmark deep inside the wrap (the inner eye corners) once had a sample on the
    /// wrap straight in front of it; the two were joined by a slit whose walls faced each
    /// other, a dark crease on every head. Past a right angle a crease is a fold; the
    /// only ones left are where the shrink-wrapped ear meets the head behind it.
    #[test]
    fn no_fold_outside_the_ears_and_every_landmark_vertex_is_surrounded() {
        let Built { model, landmarks, .. } = built();
        let m = &model.mesh;
        let at = |name: &str| landmarks[FEATURE_POINTS.iter().position(|d| d.name == name).unwrap()];
        let tragia = [at("t_l"), at("t_r")];
        for ([a, b], deg) in edge_creases(m) {
            let mid = Point3::from((m.positions[a as usize].coords + m.positions[b as usize].coords) / 2.0);
            let to_ear = tragia.iter().map(|t| (t - mid).norm()).fold(f64::MAX, f64::min);
            assert!(deg < 90.0 || to_ear < EAR_OUTER_MM, "edge {a}-{b} at {mid} folds by {deg:.0}°");
        }
        let mut valence = vec![0usize; m.vertex_count()];
        for &v in m.triangles.iter().flatten() {
            valence[v as usize] += 1;
        }
        for fp in &model.feature_points {
            let tri = m.triangles[fp.triangle as usize];
            if let Some(k) = fp.barycentric.iter().position(|&w| w > 0.999) {
                let v = tri[k] as usize;
                assert!(valence[v] >= 4, "{} (vertex {v}) has only {} triangles", fp.name, valence[v]);
            }
        }
    }

    #[test]
    fn feature_points_sit_on_the_mean_landmarks() {
        let Built { model, landmarks, .. } = built();
        assert_eq!(model.feature_points.len(), 86);
        assert_eq!(model.feature_names(), FEATURE_POINTS.iter().map(|d| d.name).collect::<Vec<_>>());
        for fp in &model.feature_points {
            assert!((fp.barycentric.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{fp:?}");
            assert!(fp.barycentric.iter().all(|&w| w >= 0.0));
        }
        assert_eq!(
            model.feature_points.iter().filter(|f| f.appendix_a).count(),
            FEATURE_POINTS.iter().filter(|d| d.appendix_a).count()
        );
        for ((p, q), def) in
            model.feature_positions(&model.mesh.positions).iter().zip(landmarks).zip(FEATURE_POINTS.iter())
        {
            assert!((p - q).norm() < 1.0, "{} is {:.2} mm from the mean landmark", def.name, (p - q).norm());
        }
    }

    #[test]
    fn regions_are_non_empty_contiguous_and_sensible() {
        let Built { model, .. } = built();
        assert_eq!(model.regions.len(), model.mesh.vertex_count());
        let nb = neighbours(&model.mesh);
        for r in Region::FEATURES {
            let verts = model.region_vertices(r);
            assert!(verts.len() >= 15, "{} has {} vertices", r.name(), verts.len());
            // Connected.
            let set: HashSet<u32> = verts.iter().copied().collect();
            let mut seen = HashSet::from([verts[0]]);
            let mut stack = vec![verts[0]];
            while let Some(v) = stack.pop() {
                for &u in &nb[v as usize] {
                    if set.contains(&u) && seen.insert(u) {
                        stack.push(u);
                    }
                }
            }
            assert_eq!(seen.len(), verts.len(), "{} is not contiguous", r.name());
        }
        let region_of = |name: &str| {
            let fp = &model.feature_points[FEATURE_POINTS.iter().position(|d| d.name == name).unwrap()];
            let t = model.mesh.triangles[fp.triangle as usize];
            let k = (0..3).max_by(|&a, &b| fp.barycentric[a].total_cmp(&fp.barycentric[b])).unwrap();
            model.regions[t[k] as usize]
        };
        assert_eq!(region_of("prn"), Region::Nose);
        assert_eq!(region_of("en_l"), Region::Eyes);
        assert_eq!(region_of("sto"), Region::Mouth);
        assert_eq!(region_of("pg"), Region::Chin);
        assert_eq!(region_of("t_l"), Region::Rest);
    }

    #[test]
    fn truth_map_points_lie_near_the_generic_vertices() {
        let Built { model, truth, mean, .. } = built();
        assert_eq!(truth.homes.len(), model.mesh.vertex_count());
        for (_, w) in &truth.homes {
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-6);
        }
        // The homes on the mean head are the generic vertices themselves, except where
        // the generic surface bridges a gap (closed lips, shrink-wrapped ears).
        let d: Vec<f64> = truth.homes_on(mean).iter().zip(&model.mesh.positions).map(|(a, b)| (a - b).norm()).collect();
        let close = d.iter().filter(|&&x| x < 1.0).count();
        assert!(close as f64 > 0.95 * d.len() as f64, "only {close} of {} vertices within 1 mm of their home", d.len());
        assert!(d.iter().cloned().fold(0.0, f64::max) < 10.0);
    }

    #[test]
    fn save_and_load_round_trip() {
        let Built { model, truth, .. } = built();
        let dir = tempfile::tempdir().unwrap();
        model.save(dir.path()).unwrap();
        truth.save(dir.path()).unwrap();
        let back = GenericModel::load(dir.path()).unwrap();
        assert_eq!(back.mesh, model.mesh);
        assert_eq!(back.feature_points, model.feature_points);
        assert_eq!(back.regions, model.regions);
        assert_eq!(&TruthMap::load(dir.path()).unwrap(), truth);
        let text = std::fs::read_to_string(dir.path().join(TAGS_FILE)).unwrap();
        assert!(text.contains("facesynth generic --count 186 --seed 1 --out models/generic"));
    }

    #[test]
    fn load_refuses_missing_and_inconsistent_files() {
        let Built { model, .. } = built();
        let dir = tempfile::tempdir().unwrap();
        let err = GenericModel::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("missing"), "{err}");
        model.save(dir.path()).unwrap();
        let path = dir.path().join(TAGS_FILE);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut value: serde_json::Value = serde_json::from_str(&text).unwrap();
        value["feature_points"][3]["triangle"] = json!(1_000_000);
        std::fs::write(&path, value.to_string()).unwrap();
        let err = GenericModel::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("triangle"), "{err}");
        value["feature_points"].as_array_mut().unwrap().pop();
        std::fs::write(&path, value.to_string()).unwrap();
        let err = GenericModel::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("85 feature points"), "{err}");
    }

    /// Makes the committed model and its picture (until the CLI runs it):
    /// `cargo test --release --lib fit::generic::tests::make_committed_model -- --ignored`
    #[test]
    #[ignore]
    fn make_committed_model() {
        let started = Instant::now();
        let (model, _) = build_generic(&GenericOptions { force: true, ..GenericOptions::default() }).unwrap();
        eprintln!("built in {:.1} s", started.elapsed().as_secs_f64());
        std::fs::create_dir_all("docs").unwrap();
        render_sheet(&model, 480).save("docs/generic.png").unwrap();
    }

    #[test]
    fn closing_fills_narrow_valleys_and_keeps_steps() {
        let (rows, cols) = (3, 40);
        let mut r: Vec<Option<f64>> =
            (0..rows * cols).map(|k| Some(if k % cols < 20 { 100.0 } else { 110.0 })).collect();
        for i in 0..rows {
            r[i * cols + 8] = Some(90.0);
        }
        let closed = close_field(&r, rows, cols, 2);
        assert_eq!(closed[cols + 8], Some(100.0));
        assert_eq!(closed[cols + 19], Some(100.0));
        assert_eq!(closed[cols + 20], Some(110.0));
    }

    #[test]
    fn region_names_round_trip() {
        for r in Region::ALL {
            assert_eq!(Region::from_name(r.name()), Some(r));
            assert_eq!(serde_json::to_string(&r).unwrap(), format!("\"{}\"", r.name()));
        }
    }
}
