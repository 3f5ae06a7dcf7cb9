//! Model fitting (paper §5): every scan brought into full correspondence with the
//! generic head. Per subject: rigid pose normalization, the global RBF warp on the 86
//! feature points (§5.1, eq. 1–2), closest-point local deformation (§5.2), normal meshes
//! to level 2 (§5.3), and the cylindrical texture (§7, eq. 9).
//!
//! Two additions put the featureless cap in correspondence, which the face's feature
//! points cannot: cranial anchors give the first warp a rough cap, and semilandmarks
//! (`semilandmarks`) then slide over the scan from there to the least-bending
//! deformation and replace the anchors in a second warp, with the spline whose bending
//! the sliding minimized; the neck border slides along the scan's lower edge.

pub mod generic;
pub mod report;
pub mod semilandmarks;
pub mod surface;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use image::RgbImage;
use nalgebra::{DMatrix, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::json;

use crate::mesh::{Hierarchy, Mesh};
use crate::rbf::{Kernel, Rbf};
use crate::texture::CylindricalMap;
use generic::{GenericModel, Region};
use semilandmarks::{Semilandmarks, Slide};
use surface::{ScanSurface, SurfacePoint};

/// Normal-mesh levels (the paper uses level 2: 36,384 triangles from 2,274).
pub const LEVELS: usize = 2;

/// One scan as the pipeline sees it: the surface, its colour image and the tagged
/// feature points. Nothing of the ground truth.
pub struct ScanInput {
    pub id: String,
    pub mesh: Mesh,
    pub texture: RgbImage,
    /// Feature points in the generic model's order.
    pub landmarks: Vec<Point3<f64>>,
}

/// The names a subject's scan may have, in the order they are looked for.
pub const SCAN_FILES: [&str; 2] = ["scan.ply", "scan.obj"];
/// The names its colour image may have.
pub const TEXTURE_FILES: [&str; 3] = ["texture.png", "texture.jpg", "texture.jpeg"];

/// The one file of a subject folder among `names`: an error names the subject when there
/// is none, or more than one (which of two scans to fit is not for the fitter to guess).
fn one_of(dir: &Path, id: &str, names: &[&str], what: &str) -> Result<PathBuf> {
    let present: Vec<&str> = names.iter().copied().filter(|n| dir.join(n).is_file()).collect();
    match present.as_slice() {
        [one] => Ok(dir.join(one)),
        [] => bail!("subject {id}: no {what} in {} (looked for {})", dir.display(), names.join(", ")),
        several => bail!("subject {id}: {} in {}; keep one {what}", several.join(" and "), dir.display()),
    }
}

/// A subject's scan and colour image: `scan.ply` (binary little-endian) or `scan.obj`,
/// and `texture.png` or `texture.jpg` (docs/own-scans.md).
pub fn scan_files(dir: &Path, id: &str) -> Result<(PathBuf, PathBuf)> {
    Ok((one_of(dir, id, &SCAN_FILES, "scan")?, one_of(dir, id, &TEXTURE_FILES, "texture image")?))
}

/// Where a PLY scan's texture coordinates start. PLY has no rule: `facesynth population`
/// writes t down the image from its top row (as glTF has it), Blender and MeshLab write v
/// up from its bottom row (as OBJ and OpenGL have it). A database says which with
/// `"ply_uv_origin"` in its `population.json`; nothing in a file tells them apart, and a
/// guess would flip every texture without a word. OBJ is always bottom-left.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum PlyUvOrigin {
    #[default]
    TopLeft,
    BottomLeft,
}

impl PlyUvOrigin {
    /// The declaration of a population folder: its `population.json`'s `"ply_uv_origin"`
    /// (`"top-left"`, the default, or `"bottom-left"`).
    pub fn of_population(dir: &Path) -> Result<PlyUvOrigin> {
        let file = dir.join("population.json");
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?)
                .with_context(|| format!("{} is not valid JSON", file.display()))?;
        match manifest.get("ply_uv_origin") {
            None => Ok(PlyUvOrigin::TopLeft),
            Some(v) if v == "top-left" => Ok(PlyUvOrigin::TopLeft),
            Some(v) if v == "bottom-left" => Ok(PlyUvOrigin::BottomLeft),
            Some(v) => bail!(
                "{}: \"ply_uv_origin\" is {v}; it is \"top-left\" (t down the image, as facesynth writes PLY) or \
                 \"bottom-left\" (v up, as Blender and MeshLab write it)",
                file.display()
            ),
        }
    }
}

/// Reads a scan file by its extension (see `scan_files`), a PLY's texture coordinates
/// from `ply_uv_origin`.
pub fn read_scan(path: &Path, ply_uv_origin: PlyUvOrigin) -> Result<Mesh> {
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("obj")) {
        return Mesh::read_obj_scan(path);
    }
    let mut mesh = Mesh::read_ply(path)?;
    if let (PlyUvOrigin::BottomLeft, Some(uvs)) = (ply_uv_origin, mesh.uvs.as_mut()) {
        uvs.iter_mut().for_each(|uv| uv[1] = 1.0 - uv[1]);
    }
    Ok(mesh)
}

impl ScanInput {
    /// Reads the scan and its colour image (`scan_files`) and `dir/landmarks.json`,
    /// checking the landmarks against the generic model's names. Errors name the subject
    /// and the fault.
    pub fn load(dir: &Path, id: &str, names: &[&str]) -> Result<ScanInput> {
        ScanInput::load_as(dir, id, names, PlyUvOrigin::default())
    }

    /// `load`, for a database that declares where its PLY texture coordinates start.
    pub fn load_as(dir: &Path, id: &str, names: &[&str], ply_uv_origin: PlyUvOrigin) -> Result<ScanInput> {
        let (scan_path, texture_path) = scan_files(dir, id)?;
        let file = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mesh = read_scan(&scan_path, ply_uv_origin)
            .with_context(|| format!("subject {id}: reading {}", file(&scan_path)))?;
        if mesh.triangles.is_empty() {
            bail!("subject {id}: the scan has no triangles");
        }
        if mesh.uvs.is_none() {
            bail!("subject {id}: {} has no texture coordinates", file(&scan_path));
        }
        let texture = image::open(&texture_path)
            .with_context(|| format!("subject {id}: reading {}", file(&texture_path)))?
            .to_rgb8();
        let text = std::fs::read(dir.join("landmarks.json"))
            .with_context(|| format!("subject {id}: reading landmarks.json"))?;
        let landmarks = parse_landmarks(&text, names).with_context(|| format!("subject {id}: landmarks.json"))?;
        Ok(ScanInput { id: id.to_string(), mesh, texture, landmarks })
    }
}

/// Parses `{"landmarks": [{"name", "position": [x, y, z]}, …]}` into `names` order.
pub fn parse_landmarks(text: &[u8], names: &[&str]) -> Result<Vec<Point3<f64>>> {
    let value: serde_json::Value = serde_json::from_slice(text).context("not valid JSON")?;
    let list = value["landmarks"].as_array().context("no \"landmarks\" array")?;
    let mut by_name: HashMap<&str, Point3<f64>> = HashMap::new();
    for (i, entry) in list.iter().enumerate() {
        let name = entry["name"].as_str().with_context(|| format!("landmark #{i} has no name"))?;
        let p: [f64; 3] = serde_json::from_value(entry["position"].clone())
            .with_context(|| format!("landmark {name} has no [x, y, z] position"))?;
        if p.iter().any(|c| !c.is_finite()) {
            bail!("landmark {name} has a non-finite coordinate");
        }
        if !names.contains(&name) {
            bail!("unknown landmark '{name}'");
        }
        if by_name.insert(name, Point3::from(p)).is_some() {
            bail!("landmark {name} is given twice");
        }
    }
    if list.len() != names.len() {
        let missing: Vec<&str> = names.iter().filter(|n| !by_name.contains_key(*n)).copied().collect();
        bail!("{} landmarks given, {} expected; missing: {}", list.len(), names.len(), missing.join(", "));
    }
    Ok(names.iter().map(|n| by_name[n]).collect())
}

/// The rigid motion taking `from` onto `to` in the least-squares sense (Kabsch): the
/// scan's pose normalization into the generic model's standard posture.
pub fn rigid_alignment(from: &[Point3<f64>], to: &[Point3<f64>]) -> Isometry3<f64> {
    let n = from.len() as f64;
    let cf = from.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let ct = to.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut h = Matrix3::zeros();
    for (f, t) in from.iter().zip(to) {
        h += (f.coords - cf) * (t.coords - ct).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let translation = ct - rotation * cf;
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// The global warp (§5.1): RBF displacements on the feature points plus an affine part,
/// applied to every vertex of the generic mesh.
pub fn global_warp(
    kernel: Kernel,
    generic_points: &[Point3<f64>],
    targets: &[Point3<f64>],
    vertices: &[Point3<f64>],
) -> Result<Vec<Point3<f64>>> {
    let centres = crate::rbf::matrix_from_points(generic_points);
    let displacements = DMatrix::from_fn(targets.len(), 3, |i, c| targets[i][c] - generic_points[i][c]);
    let rbf = Rbf::fit(kernel, centres, &displacements, true).map_err(|e| anyhow::anyhow!("global warp: {e}"))?;
    Ok(vertices
        .iter()
        .map(|v| {
            let d = rbf.eval(v.coords.as_slice());
            v + Vector3::new(d[0], d[1], d[2])
        })
        .collect())
}

/// Knobs of the local steps.
#[derive(Debug, Clone)]
pub struct FitParams {
    pub kernel: Kernel,
    /// A vertex attaches to its closest scan point only within this distance (mm).
    pub max_attach_mm: f64,
    /// …and only if the scan's normal there agrees with the vertex normal this well
    /// (cosine); this keeps vertices off the far side of an ear or a lip.
    pub min_normal_agreement: f64,
    /// Add the cranial anchors to the warp (see `Fitter::warp_correspondences`); off,
    /// the warp uses the paper's 86 feature points alone.
    pub cranial_anchors: bool,
    /// Semilandmarks on the cap and neck, slid to the least bending (see
    /// `semilandmarks`) from where the first warp puts them, then warped on in place of
    /// the anchors; 0 keeps the first warp. The count is of the surface semilandmarks;
    /// the neck border's (`neck_edge`) come on top.
    pub semilandmarks: usize,
    /// The kernel of that second warp. The biharmonic one is the spline whose bending
    /// energy the sliding minimized, so between the semilandmarks the warp follows the
    /// deformation the sliding chose (186 subjects: correspondence 2.115 → 2.109 mm,
    /// feature regions 0.762 → 0.731 mm, against the multiquadric).
    pub slide_kernel: Kernel,
    /// The generic's neck border slides along the scan's lower edge as curve
    /// semilandmarks (see `Semilandmarks::new`) and stays on it. Right for scans cut
    /// where the generic is cut (true of the population); off, the border follows its
    /// neighbours, and a nearly cylindrical neck lets the fit slide up or down it. It
    /// is part of the sliding, so with `semilandmarks` 0 it does nothing.
    pub neck_edge: bool,
    /// Each feature-point vertex of the base mesh stays on its tagged landmark instead of
    /// moving to the closest scan point (`Fitter::landmark_pins`). A tagger marks the
    /// skin where the scanner may have bridged it: on the default population the inner
    /// eye corners lie 4.5 mm behind the scan surface, the outer ones 1.9 mm.
    pub pin_feature_points: bool,
}

/// A scan's feature points may spread at most this many times more (or less) than the
/// generic model's (see `Fitter::check_plausible`).
const MAX_SCALE_RATIO: f64 = 2.0;

/// The median feature point lies at most this far (mm) from the scan's surface, and each
/// at most `MAX_LANDMARK_OFF_SURFACE_MM` (see `Fitter::check_plausible`).
const MAX_MEDIAN_OFF_SURFACE_MM: f64 = 3.0;
const MAX_LANDMARK_OFF_SURFACE_MM: f64 = 40.0;

/// Each facial feature must be at least this well covered by the scan (`Coverage`).
/// Whole-head scans of the default population cover 74.6–100 % of each (a cylindrical
/// scanner misses under the nose and the chin), face-only cuts of them as much; a scan
/// cut off above the mouth covers a few per cent of it.
const MIN_FEATURE_COVERAGE: f64 = 0.5;

/// A neck-border vertex starts on the scan's lower edge if the first fit left it within
/// this distance (mm) of it (it is typically 2–8 mm off); farther, it slides freely.
const NECK_EDGE_REACH_MM: f64 = 20.0;

/// Semilandmarks are generic vertices of the rest of the head at least this far (mm) from
/// every feature point, so no two warp centres (nearly) coincide.
const SEMILANDMARK_CLEARANCE_MM: f64 = 10.0;

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            kernel: Kernel::Multiquadric,
            max_attach_mm: 8.0,
            min_normal_agreement: 0.3,
            cranial_anchors: true,
            semilandmarks: 300,
            slide_kernel: Kernel::Biharmonic,
            neck_edge: true,
            pin_feature_points: true,
        }
    }
}

/// A fitted subject in the standard posture.
pub struct Fit {
    pub id: String,
    /// Scan coordinates → standard posture.
    pub pose: Isometry3<f64>,
    /// The point pairs of the global warp (generic → standard-posture scan).
    pub warp_centres: Vec<Point3<f64>>,
    pub warp_targets: Vec<Point3<f64>>,
    /// Level-0 vertices after the global warp alone.
    pub warped: Vec<Point3<f64>>,
    /// Level-0 vertices after local deformation (the base mesh).
    pub base: Vec<Point3<f64>>,
    /// The level-`LEVELS` normal mesh.
    pub fine: Vec<Point3<f64>>,
    /// Scan texture coordinates of each fine vertex, where it found the scan.
    pub scan_uvs: Vec<Option<[f64; 2]>>,
    pub texture: RgbImage,
    pub attached_base: usize,
    pub attached_fine: usize,
    /// Of each region's generic vertices, the fraction that found the scan (level 0).
    pub coverage: Coverage,
}

/// How much of each region of the generic head found the scan: the fraction of its
/// level-0 vertices that attached in the local deformation. A whole-head scan covers
/// nearly all of every region; a face-only scan (a frontal scanner's) covers the four
/// feature regions and a part of the rest, which the warp then fills.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Coverage {
    pub eyes: f64,
    pub nose: f64,
    pub mouth: f64,
    pub chin: f64,
    pub rest: f64,
}

impl Coverage {
    fn of(found: &[bool], regions: &[Region]) -> Coverage {
        let fraction = |region: Region| {
            let (found, total) = found
                .iter()
                .zip(regions)
                .filter(|(_, &r)| r == region)
                .fold((0usize, 0usize), |(f, t), (&h, _)| (f + h as usize, t + 1));
            found as f64 / total.max(1) as f64
        };
        Coverage {
            eyes: fraction(Region::Eyes),
            nose: fraction(Region::Nose),
            mouth: fraction(Region::Mouth),
            chin: fraction(Region::Chin),
            rest: fraction(Region::Rest),
        }
    }

    /// Refuses a fit whose scan misses a facial feature: that feature's shape would be
    /// the warp's guess and its texture the neighbours' colour, and both would enter its
    /// PCA as if measured. The rest of the head may be missing (a face-only scan): it is
    /// the warp's, and `build` fills its colours from the examples that show them.
    fn check_features(&self, id: &str, max_attach_mm: f64) -> Result<()> {
        let missing: Vec<String> = Region::FEATURES
            .into_iter()
            .filter(|&r| self.of_region(r) < MIN_FEATURE_COVERAGE)
            .map(|r| format!("the {} ({:.0} %)", r.name(), 100.0 * self.of_region(r)))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        bail!(
            "subject {id}: the scan does not cover {} (the share of the feature's generic vertices that \
             found the scan's surface within {max_attach_mm} mm; at least {:.0} % must): is that part of the \
             face missing from the scan, or are its feature points misplaced?",
            missing.join(" and "),
            100.0 * MIN_FEATURE_COVERAGE
        )
    }

    pub fn of_region(&self, region: Region) -> f64 {
        match region {
            Region::Eyes => self.eyes,
            Region::Nose => self.nose,
            Region::Mouth => self.mouth,
            Region::Chin => self.chin,
            Region::Rest => self.rest,
        }
    }
}

/// What stays the same for every subject: the generic model, its hierarchy and its
/// texture map.
pub struct Fitter {
    pub generic: GenericModel,
    pub hierarchy: Hierarchy,
    pub texture_map: CylindricalMap,
    pub params: FitParams,
    /// Directions of the cranial anchors and where each meets the generic from its
    /// braincase centre (see `warp_correspondences`).
    cranial_rays: Vec<CranialRay>,
    braincase_offset: Vector3<f64>,
    semilandmarks: Option<Semilandmarks>,
}

impl Fitter {
    pub fn new(generic: GenericModel, params: FitParams) -> Result<Fitter> {
        let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, LEVELS);
        let texture_map = CylindricalMap::new(&generic.mesh, &hierarchy, LEVELS);
        let (braincase_offset, cranial_rays) = cranial_rays(&generic);
        let semilandmarks = if params.semilandmarks > 0 {
            let fixed = generic.feature_positions(&generic.mesh.positions);
            let positions = &generic.mesh.positions;
            let edge =
                if params.neck_edge { crate::mesh::boundary_vertices(&generic.mesh.triangles) } else { Vec::new() };
            let candidates: Vec<u32> = (0..positions.len() as u32)
                .filter(|&v| generic.regions[v as usize] == Region::Rest)
                .filter(|&v| fixed.iter().all(|f| (f - positions[v as usize]).norm() > SEMILANDMARK_CLEARANCE_MM))
                .collect();
            Some(
                Semilandmarks::new(&fixed, positions, &candidates, params.semilandmarks, &edge)
                    .context("generic model")?,
            )
        } else {
            None
        };
        Ok(Fitter { generic, hierarchy, texture_map, params, cranial_rays, braincase_offset, semilandmarks })
    }

    /// Feature points of the undeformed generic model.
    pub fn generic_points(&self) -> Vec<Point3<f64>> {
        self.generic.feature_positions(&self.generic.mesh.positions)
    }

    /// Fits one scan.
    pub fn fit(&self, scan: &ScanInput) -> Result<Fit> {
        let id = &scan.id;
        let generic_points = self.generic_points();
        if scan.landmarks.len() != generic_points.len() {
            bail!("subject {id}: {} landmarks, the generic model has {}", scan.landmarks.len(), generic_points.len());
        }
        if !crate::rbf::spans_affinely(&crate::rbf::matrix_from_points(&scan.landmarks)) {
            bail!("subject {id}: the feature points are degenerate (collinear or coplanar), so the scan's pose is not determined");
        }
        let pose = rigid_alignment(&scan.landmarks, &generic_points);
        let mut posed = scan.mesh.clone().moved(&pose);
        face_outward(&mut posed);
        let surface = ScanSurface::new(&posed).with_context(|| format!("subject {id}"))?;
        self.check_plausible(id, &scan.landmarks, &generic_points, &pose, &surface)?;
        let (mut centres, mut targets) = self.warp_correspondences(&scan.landmarks, &pose, &surface);
        let mut warped = global_warp(self.params.kernel, &centres, &targets, &self.generic.mesh.positions)
            .with_context(|| format!("subject {id}"))?;
        let fixed_targets: Vec<Point3<f64>> = scan.landmarks.iter().map(|p| pose * p).collect();
        let landmark_pins = self.landmark_pins(&surface, &fixed_targets);
        let (mut hits, mut base) = self.deform_locally(&surface, &warped, &landmark_pins);
        if let Some(semis) = &self.semilandmarks {
            // The first warp and its local deformation place the cap roughly; the
            // semilandmarks slide from there to the least bending and replace the anchors
            // in a second warp.
            let edge = (semis.edge_start < semis.vertices.len()).then(|| surface.lower_edge()).flatten();
            let start: Vec<Slide> = semis
                .vertices
                .iter()
                .enumerate()
                .map(|(k, &v)| {
                    let p = base[v as usize];
                    if k >= semis.edge_start {
                        let on_edge =
                            edge.as_ref().map(|e| e.closest(&p)).filter(|q| (q - p).norm() <= NECK_EDGE_REACH_MM);
                        on_edge.map_or(Slide::Free(p), Slide::Edge)
                    } else {
                        Some(surface.closest(&p)).filter(|q| !q.on_border).map_or(Slide::Free(p), Slide::Surface)
                    }
                })
                .collect();
            let slid = semis.slide(&fixed_targets, &start, &surface, edge.as_ref());
            centres = self.generic_points();
            centres.extend(semis.vertices.iter().map(|&v| self.generic.mesh.positions[v as usize]));
            targets = fixed_targets;
            targets.extend(slid.iter().map(Slide::position));
            warped = global_warp(self.params.slide_kernel, &centres, &targets, &self.generic.mesh.positions)
                .with_context(|| format!("subject {id}"))?;
            // The border stays on the scan's edge: closest points there are border points,
            // which the local deformation otherwise (rightly, for holes) refuses.
            let mut pins: Vec<(u32, SurfacePoint)> = semis
                .vertices
                .iter()
                .zip(&slid)
                .filter_map(|(&v, s)| match s {
                    Slide::Edge(p) => Some((v, SurfacePoint { position: *p, ..surface.closest(p) })),
                    _ => None,
                })
                .collect();
            pins.extend(landmark_pins.iter().copied());
            (hits, base) = self.deform_locally(&surface, &warped, &pins);
        }
        // A held landmark counts as found only where the scan is near it: one tagged over
        // a hole says nothing of how much of its feature the scan covers.
        let mut found: Vec<bool> = hits.iter().map(Option::is_some).collect();
        for (v, _) in &landmark_pins {
            found[*v as usize] = self.near_skin(&surface, &base[*v as usize]);
        }
        let attached_base = found.iter().filter(|&&f| f).count();
        let coverage = Coverage::of(&found, &self.generic.regions);
        coverage.check_features(id, self.params.max_attach_mm)?;

        // §5.3: normal meshes, one level at a time.
        let mut positions = base.clone();
        let mut scan_points = hits;
        for level in 1..=LEVELS {
            let normals = Mesh::new(positions.clone(), self.hierarchy.triangles[level - 1].clone()).vertex_normals();
            let mut added_positions = Vec::new();
            let mut added_hits = Vec::new();
            for &[a, b] in &self.hierarchy.split_edges[level] {
                let (pa, pb) = (positions[a as usize], positions[b as usize]);
                let mid = nalgebra::center(&pa, &pb);
                let n = (normals[a as usize] + normals[b as usize]).try_normalize(1e-12).unwrap_or(Vector3::z());
                let reach = (pa - pb).norm().max(1.0);
                let hit = surface
                    .along(&mid, &n, reach)
                    .filter(|h| !h.on_border && h.normal.dot(&n) >= self.params.min_normal_agreement)
                    .or_else(|| self.attach(&surface, &mid, &n, 0.5 * reach));
                added_positions.push(hit.map_or(mid, |h| h.position));
                added_hits.push(hit);
            }
            positions.extend(added_positions);
            scan_points.extend(added_hits);
        }
        let attached_fine = scan_points.iter().filter(|h| h.is_some()).count();
        let scan_uvs: Vec<Option<[f64; 2]>> =
            scan_points.iter().map(|h| h.as_ref().and_then(|h| surface.uv(h))).collect();
        let scan_charts: Vec<Option<u32>> = scan_points.iter().map(|h| h.as_ref().map(|h| surface.chart(h))).collect();
        let triangles = &self.hierarchy.triangles[LEVELS];
        let own_point = |t: u32, barycentric: [f64; 3]| {
            let corners = triangles[t as usize].map(|v| positions[v as usize].coords);
            let p =
                Point3::from(corners[0] * barycentric[0] + corners[1] * barycentric[1] + corners[2] * barycentric[2]);
            Some(surface.closest(&p)).filter(|q| !q.on_border).and_then(|q| surface.uv(&q))
        };
        let texture = self.texture_map.resample(triangles, &scan_uvs, &scan_charts, &scan.texture, own_point);
        Ok(Fit {
            id: id.clone(),
            pose,
            warp_centres: centres,
            warp_targets: targets,
            warped,
            base,
            fine: positions,
            scan_uvs,
            texture,
            attached_base,
            attached_fine,
            coverage,
        })
    }

    /// Refuses a scan that cannot be the head its feature points describe, before it is
    /// fitted: the fit would otherwise "succeed" and its absurd shape would enter the
    /// statistics (a scan in metres, or with one landmark typed 5 m off, once gave a
    /// bundle whose average head was kilometres tall). Three checks, in this order so
    /// that one stray point is named rather than blamed on the scale:
    /// - on the scan: the median feature point lies within `MAX_MEDIAN_OFF_SURFACE_MM` of
    ///   the scan's surface, as points tagged on it do;
    /// - none far off: each lies within `MAX_LANDMARK_OFF_SURFACE_MM`. Not closer: a point
    ///   over a hole is as far from the scan as the hole is wide (the menton, under the
    ///   chin where the scanner does not see, lies 10–14 mm from the population's scans);
    /// - scale: the feature points' RMS spread about their centroid is within a factor
    ///   `MAX_SCALE_RATIO` of the generic model's (heads differ by far less; millimetres
    ///   against metres differ by 1000).
    fn check_plausible(
        &self,
        id: &str,
        landmarks: &[Point3<f64>],
        generic_points: &[Point3<f64>],
        pose: &Isometry3<f64>,
        surface: &ScanSurface,
    ) -> Result<()> {
        let names = self.generic.feature_names();
        let mut off: Vec<(f64, &str)> = landmarks
            .iter()
            .zip(&names)
            .map(|(p, &name)| {
                let q = pose * p;
                ((surface.closest(&q).position - q).norm(), name)
            })
            .collect();
        off.sort_by(|a, b| b.0.total_cmp(&a.0));
        let median = off[off.len() / 2].0;
        if median > MAX_MEDIAN_OFF_SURFACE_MM {
            bail!(
                "subject {id}: the feature points lie {median:.1} mm from the scan's surface (the median), more \
                 than {MAX_MEDIAN_OFF_SURFACE_MM} mm: they must be tagged on this scan"
            );
        }
        let far: Vec<String> = off
            .iter()
            .filter(|(d, _)| *d > MAX_LANDMARK_OFF_SURFACE_MM)
            .map(|(d, name)| format!("{name} {d:.1} mm"))
            .collect();
        if !far.is_empty() {
            bail!(
                "subject {id}: {} of the feature points lie more than {MAX_LANDMARK_OFF_SURFACE_MM} mm from the \
                 scan's surface ({}); feature points must be tagged on the scan",
                far.len(),
                far.join(", ")
            );
        }
        let (_, spread) = centroid_and_spread(landmarks);
        let (_, generic_spread) = centroid_and_spread(generic_points);
        let ratio = spread / generic_spread;
        if !(1.0 / MAX_SCALE_RATIO..=MAX_SCALE_RATIO).contains(&ratio) {
            bail!(
                "subject {id}: the feature points spread {spread:.4} (RMS distance from their centroid), the generic \
                 model's {generic_spread:.1} mm: {ratio:.3} times as large, so the scan is not a head in millimetres"
            );
        }
        Ok(())
    }

    /// The feature-point vertices held on their landmarks (`targets`, standard posture)
    /// through the local deformation, each with the scan point closest to it for its
    /// texture. The warp interpolates the landmarks exactly (eq. 1), so this only stops
    /// the closest-point step from pulling them off again, onto the scanner's bridge over
    /// a crease the tagger saw into. A feature point inside a triangle of the generic
    /// (not at one of its vertices) has no vertex to hold.
    fn landmark_pins(&self, surface: &ScanSurface, targets: &[Point3<f64>]) -> Vec<(u32, SurfacePoint)> {
        if !self.params.pin_feature_points {
            return Vec::new();
        }
        self.generic
            .feature_points
            .iter()
            .zip(targets)
            .filter_map(|(fp, target)| {
                let k = fp.barycentric.iter().position(|&w| w > 1.0 - 1e-9)?;
                let vertex = self.generic.mesh.triangles[fp.triangle as usize][k];
                Some((vertex, SurfacePoint { position: *target, ..surface.closest(target) }))
            })
            .collect()
    }

    /// §5.2: each vertex of the warped mesh to its closest scan point, where that point is
    /// real skin; the others follow their neighbours (`fill_unattached`).
    /// `pinned` vertices take the given scan point instead.
    fn deform_locally(
        &self,
        surface: &ScanSurface,
        warped: &[Point3<f64>],
        pinned: &[(u32, SurfacePoint)],
    ) -> (Vec<Option<SurfacePoint>>, Vec<Point3<f64>>) {
        let tris0 = &self.hierarchy.triangles[0];
        let normals = Mesh::new(warped.to_vec(), tris0.clone()).vertex_normals();
        let mut hits: Vec<Option<SurfacePoint>> =
            warped.iter().zip(&normals).map(|(p, n)| self.attach(surface, p, n, self.params.max_attach_mm)).collect();
        for &(v, point) in pinned {
            hits[v as usize] = Some(point);
        }
        let base = fill_unattached(warped, &hits, tris0);
        (hits, base)
    }

    /// The point pairs the global warp interpolates: the 86 feature points, plus cranial
    /// anchors. The paper's feature mask covers only the face, so eq. 1's affine part,
    /// fitted to a face some 60 mm deep, swings the back of the head by centimetres
    /// (a mean correspondence error of 7 mm over the rest of the head, 45 mm at worst).
    /// Each anchor pairs the generic and scan surface points on one fixed ray from the
    /// braincase centre, over the back, top and sides of the cap; radial correspondence
    /// is exact for a cap scaled about that centre and close for one stretched a little
    /// more in one direction. (An affine ICP of the cap did worse: the back of a head is
    /// nearly a vertical cylinder, along which ICP slides freely.) Anchors whose ray
    /// finds a hole in the scan are left out.
    pub fn warp_correspondences(
        &self,
        landmarks: &[Point3<f64>],
        pose: &Isometry3<f64>,
        surface: &ScanSurface,
    ) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
        let mut centres = self.generic_points();
        let mut targets: Vec<Point3<f64>> = landmarks.iter().map(|p| pose * p).collect();
        if !self.params.cranial_anchors {
            return (centres, targets);
        }
        let origin = braincase_centre(&targets, &self.braincase_offset);
        for (dir, generic_point) in &self.cranial_rays {
            if let Some(hit) = surface.ray(&origin, dir, 250.0).filter(|h| !h.on_border) {
                centres.push(*generic_point);
                targets.push(hit.position);
            }
        }
        (centres, targets)
    }

    /// Whether real skin (not a hole's rim) lies within the attachment distance of `p`.
    fn near_skin(&self, surface: &ScanSurface, p: &Point3<f64>) -> bool {
        skin_within(&surface.closest(p), p, self.params.max_attach_mm)
    }

    /// The closest scan point to `p` if it is a trustworthy correspondence: near, on
    /// skin (not a hole's rim) and facing the same way.
    fn attach(
        &self,
        surface: &ScanSurface,
        p: &Point3<f64>,
        n: &Vector3<f64>,
        max_distance: f64,
    ) -> Option<SurfacePoint> {
        let q = surface.closest(p);
        let ok = skin_within(&q, p, max_distance) && q.normal.dot(n) >= self.params.min_normal_agreement;
        ok.then_some(q)
    }

    /// The fitted level-`level` mesh (standard posture) with the generic's cylindrical
    /// texture coordinates (eq. 9), ready to be written or rendered with the texture.
    pub fn textured_mesh(&self, fit: &Fit, level: usize) -> Mesh {
        let n = self.hierarchy.vertex_counts[level];
        let mut mesh = Mesh::new(fit.fine[..n].to_vec(), self.hierarchy.triangles[level].clone());
        if level == LEVELS {
            mesh.uvs = Some(self.texture_map.vertex_uvs.iter().map(|&[u, v]| [u as f32, v as f32]).collect());
        }
        mesh
    }
}

/// A cranial anchor's direction from the braincase centre and the generic surface point
/// on it.
type CranialRay = (Vector3<f64>, Point3<f64>);

/// Directions (azimuth from the front, elevation; degrees) of the cranial anchors: the
/// back and the top of the cap and the temples above the ears, away from the face, the
/// ears and the neck.
const CRANIAL_DIRECTIONS: [(f64, f64); 22] = [
    (120.0, 0.0),
    (150.0, 0.0),
    (180.0, 0.0),
    (210.0, 0.0),
    (240.0, 0.0),
    (120.0, 25.0),
    (150.0, 25.0),
    (180.0, 25.0),
    (210.0, 25.0),
    (240.0, 25.0),
    (150.0, 50.0),
    (180.0, 50.0),
    (210.0, 50.0),
    (60.0, 40.0),
    (90.0, 40.0),
    (270.0, 40.0),
    (300.0, 40.0),
    (0.0, 65.0),
    (90.0, 70.0),
    (180.0, 75.0),
    (270.0, 70.0),
    (135.0, -20.0),
];

/// The braincase centre of a head from its feature points, as an offset from their
/// centroid, in units of their RMS spread. The offset is fixed once on the generic model
/// (25 mm above its tragions' midpoint), so the centre moves and scales with each head
/// and its anchors with it; the centroid of 86 points is steadier than any one of them
/// (the ears, say, which MakeHuman moves on their own).
/// Whether `q`, the scan point closest to `p`, is skin (not a hole's rim) within
/// `max_distance` of it.
fn skin_within(q: &SurfacePoint, p: &Point3<f64>, max_distance: f64) -> bool {
    !q.on_border && (q.position - p).norm() <= max_distance
}

fn braincase_centre(points: &[Point3<f64>], offset: &Vector3<f64>) -> Point3<f64> {
    let (centroid, spread) = centroid_and_spread(points);
    centroid + offset * spread
}

fn centroid_and_spread(points: &[Point3<f64>]) -> (Point3<f64>, f64) {
    let n = points.len().max(1) as f64;
    let centroid = Point3::from(points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n);
    let spread = (points.iter().map(|p| (p - centroid).norm_squared()).sum::<f64>() / n).sqrt();
    (centroid, spread.max(1e-9))
}

/// The generic head's braincase centre, 25 mm above the midpoint of its tragions (None
/// if the model lacks either tragion): where the cranial anchors' rays start.
pub fn generic_braincase_centre(generic: &GenericModel) -> Option<Point3<f64>> {
    let points = generic.feature_positions(&generic.mesh.positions);
    let names = generic.feature_names();
    let find = |n: &str| names.iter().position(|m| *m == n).map(|i| points[i]);
    find("t_l").zip(find("t_r")).map(|(l, r)| nalgebra::center(&l, &r) + Vector3::new(0.0, 25.0, 0.0))
}

/// The braincase offset and the cranial rays of the generic model, with the surface
/// point each meets. Rays that
/// meet the generic within 8 mm of a feature point are dropped, so no two warp centres
/// (nearly) coincide.
fn cranial_rays(generic: &GenericModel) -> (Vector3<f64>, Vec<CranialRay>) {
    let points = generic.feature_positions(&generic.mesh.positions);
    let (centroid, spread) = centroid_and_spread(&points);
    let Some(centre) = generic_braincase_centre(generic) else {
        return (Vector3::zeros(), Vec::new());
    };
    let offset = (centre - centroid) / spread;
    let Ok(surface) = ScanSurface::new(&generic.mesh) else { return (offset, Vec::new()) };
    let rays = CRANIAL_DIRECTIONS
        .iter()
        .filter_map(|&(azimuth, elevation)| {
            let (a, e) = (f64::to_radians(azimuth), f64::to_radians(elevation));
            let dir = Vector3::new(a.sin() * e.cos(), e.sin(), a.cos() * e.cos());
            surface.ray(&centre, &dir, 250.0).map(|hit| (dir, hit.position))
        })
        .filter(|(_, p)| points.iter().all(|f| (f - p).norm() > 8.0))
        .collect();
    (offset, rays)
}

/// Turns a scan whose triangles are wound inside out (clockwise seen from outside, as
/// some exporters write them) the right way round. The fit trusts a closest point only
/// where the scan's normal agrees with the vertex's (so that no vertex lands on the far
/// side of an ear or a lip), and an inside-out scan would have almost none: it "fitted"
/// with 0.2 % of its vertices attached, the rest left where the warp put them. A head
/// is nearly convex, so its triangles' area-weighted normals point away from its
/// centroid on the whole, with holes or without; when they point towards it, every
/// triangle is flipped.
fn face_outward(mesh: &mut Mesh) {
    let corners = |t: &[u32; 3]| t.map(|i| mesh.positions[i as usize]);
    let (mut centroid, mut area) = (Vector3::zeros(), 0.0);
    for t in &mesh.triangles {
        let [a, b, c] = corners(t);
        let twice_area = (b - a).cross(&(c - a)).norm();
        centroid += (a.coords + b.coords + c.coords) / 3.0 * twice_area;
        area += twice_area;
    }
    if area <= 0.0 {
        return;
    }
    let centroid = Point3::from(centroid / area);
    let outward: f64 = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = corners(t);
            (b - a).cross(&(c - a)).dot(&((a.coords + b.coords + c.coords) / 3.0 - centroid.coords))
        })
        .sum();
    if outward < 0.0 {
        mesh.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    }
}

/// Vertices that found no trustworthy scan point keep the warp and take the average
/// correction of their neighbours (harmonic fill of the displacement field), so a hole
/// in the scan leaves a smooth patch rather than a dent or a spike.
fn fill_unattached(warped: &[Point3<f64>], hits: &[Option<SurfacePoint>], triangles: &[[u32; 3]]) -> Vec<Point3<f64>> {
    let n = warped.len();
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            neighbours[a as usize].push(b);
            neighbours[b as usize].push(a);
        }
    }
    let mut displacement: Vec<Vector3<f64>> =
        (0..n).map(|i| hits[i].map_or(Vector3::zeros(), |h| h.position - warped[i])).collect();
    let free: Vec<usize> = (0..n).filter(|&i| hits[i].is_none()).collect();
    for _ in 0..200 {
        for &i in &free {
            let nb = &neighbours[i];
            if !nb.is_empty() {
                displacement[i] =
                    nb.iter().fold(Vector3::zeros(), |a, &j| a + displacement[j as usize]) / nb.len() as f64;
            }
        }
    }
    (0..n).map(|i| warped[i] + displacement[i]).collect()
}

#[derive(Debug, Clone)]
pub struct FitOptions {
    pub population: PathBuf,
    pub out: PathBuf,
    pub generic: PathBuf,
    pub force: bool,
    pub params: FitParams,
}

/// Outcome of one subject of a batch.
pub struct SubjectOutcome {
    pub id: String,
    pub result: Result<report::SubjectReport>,
}

impl SubjectOutcome {
    /// Why the subject failed, without the leading `subject ID: ` that most errors carry
    /// (the callers name the subject themselves); `None` when it was fitted.
    pub fn reason(&self) -> Option<String> {
        let e = format!("{:#}", self.result.as_ref().err()?);
        let prefix = format!("subject {}: ", self.id);
        Some(e.strip_prefix(&prefix).map_or(e.clone(), str::to_string))
    }
}

/// Fits every subject of a population folder into `opts.out` (per subject: `base.ply`,
/// `level2.ply`, `texture.png`, `fit.json`; and `report.json`). A subject that fails is
/// reported by name and does not stop the others. Like `population`, the output goes to
/// a staging folder that is renamed into place when complete; when no subject could be
/// fitted it is an error and the staging folder is thrown away, so an earlier output at
/// `opts.out` is kept as it was.
pub fn fit_population(opts: &FitOptions) -> Result<(Vec<SubjectOutcome>, report::PopulationReport)> {
    let generic = GenericModel::load(&opts.generic)?;
    let truth_map = generic::TruthMap::load(&opts.generic).ok();
    let ids = crate::population::subject_ids(&opts.population)?;
    let ply_uv_origin = PlyUvOrigin::of_population(&opts.population)?;
    let fitter = Fitter::new(generic, opts.params.clone())?;
    let names = fitter.generic.feature_names();
    let target = crate::output::Target {
        out: &opts.out,
        force: opts.force,
        command: "fit",
        marker: "report.json",
        inputs: &[("--population", &opts.population), ("--generic", &opts.generic)],
    };
    crate::output::staged_dir(&target, |dir| {
        let outcomes: Vec<SubjectOutcome> = ids
            .par_iter()
            .map(|id| {
                let result = (|| {
                    let scan = ScanInput::load_as(&opts.population.join(id), id, &names, ply_uv_origin)?;
                    let fit = fitter.fit(&scan)?;
                    write_fit(&fitter, &fit, &dir.join(id))?;
                    report::evaluate(&fitter, &fit, &scan, &opts.population.join(id), truth_map.as_ref())
                })();
                SubjectOutcome { id: id.clone(), result }
            })
            .collect();
        if outcomes.iter().all(|o| o.result.is_err()) {
            let reasons: Vec<String> =
                outcomes.iter().filter_map(|o| o.reason().map(|why| format!("  subject {}: {why}", o.id))).collect();
            bail!(
                "no subject of {} could be fitted ({} failed), so nothing was written{}:\n{}",
                opts.population.display(),
                outcomes.len(),
                if opts.out.exists() {
                    format!(" and {} is left as it was", opts.out.display())
                } else {
                    String::new()
                },
                reasons.join("\n")
            );
        }
        let report = report::population_report(&outcomes);
        std::fs::write(dir.join("report.json"), serde_json::to_vec_pretty(&report)?)?;
        Ok((outcomes, report))
    })
}

fn write_fit(fitter: &Fitter, fit: &Fit, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    Mesh::new(fit.base.clone(), fitter.hierarchy.triangles[0].clone()).write_ply(&dir.join("base.ply"))?;
    fitter.textured_mesh(fit, LEVELS).write_ply(&dir.join("level2.ply"))?;
    fit.texture.save(dir.join("texture.png")).with_context(|| format!("writing {} texture", fit.id))?;
    let (r, t) = (fit.pose.rotation.to_rotation_matrix(), fit.pose.translation.vector);
    let fit_json = json!({
        "subject": fit.id,
        "pose": {"rotation": r.matrix().row_iter().map(|row| row.iter().copied().collect::<Vec<f64>>()).collect::<Vec<_>>(), "translation_mm": [t.x, t.y, t.z]},
        "attached": {"base": fit.attached_base, "base_total": fit.base.len(), "level2": fit.attached_fine, "level2_total": fit.fine.len()},
        "coverage": fit.coverage,
    });
    std::fs::write(dir.join("fit.json"), serde_json::to_vec_pretty(&fit_json)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kabsch_recovers_a_rigid_motion() {
        let pts: Vec<Point3<f64>> = (0..20)
            .map(|i| Point3::new((i as f64).sin() * 50.0, i as f64 * 3.0, (i as f64 * 0.7).cos() * 40.0))
            .collect();
        let motion = Isometry3::new(Vector3::new(3.0, -4.0, 5.0), Vector3::new(0.05, -0.08, 0.03));
        let moved: Vec<Point3<f64>> = pts.iter().map(|p| motion * p).collect();
        let found = rigid_alignment(&pts, &moved);
        for (p, q) in pts.iter().zip(&moved) {
            assert!((found * p - q).norm() < 1e-9);
        }
    }

    #[test]
    fn the_warp_reproduces_every_feature_point() {
        let generic: Vec<Point3<f64>> = (0..86)
            .map(|i| {
                let a = i as f64 * 0.37;
                Point3::new(60.0 * a.sin(), (i as f64 - 43.0) * 2.5, 60.0 * a.cos())
            })
            .collect();
        let targets: Vec<Point3<f64>> = generic
            .iter()
            .enumerate()
            .map(|(i, p)| p + Vector3::new((i as f64).sin() * 3.0, 1.0, -(i as f64 * 0.3).cos() * 2.0))
            .collect();
        for kernel in [Kernel::Multiquadric, Kernel::Gaussian, Kernel::ThinPlate, Kernel::Biharmonic] {
            let warped = global_warp(kernel, &generic, &targets, &generic).unwrap();
            for (w, t) in warped.iter().zip(&targets) {
                assert!((w - t).norm() <= 1e-6 * t.coords.norm(), "{kernel:?}: {}", (w - t).norm());
            }
        }
    }

    #[test]
    fn collinear_feature_points_are_refused() {
        let line: Vec<Point3<f64>> = (0..86).map(|i| Point3::new(i as f64, 2.0 * i as f64, 0.5 * i as f64)).collect();
        let err = global_warp(Kernel::Multiquadric, &line, &line, &line).unwrap_err();
        assert!(err.to_string().contains("collinear"), "{err}");
    }

    #[test]
    fn landmark_files_are_checked_by_name_and_count() {
        let names = ["a", "b"];
        let ok = br#"{"landmarks":[{"name":"b","position":[1,2,3]},{"name":"a","position":[4,5,6]}]}"#;
        assert_eq!(parse_landmarks(ok, &names).unwrap()[0], Point3::new(4.0, 5.0, 6.0));
        let missing = br#"{"landmarks":[{"name":"a","position":[1,2,3]}]}"#;
        assert!(parse_landmarks(missing, &names).unwrap_err().to_string().contains("missing: b"));
        let unnamed = br#"{"landmarks":[{"position":[1,2,3]},{"name":"a","position":[1,2,3]}]}"#;
        assert!(parse_landmarks(unnamed, &names).unwrap_err().to_string().contains("no name"));
        let unknown = br#"{"landmarks":[{"name":"zz","position":[1,2,3]},{"name":"a","position":[1,2,3]}]}"#;
        assert!(parse_landmarks(unknown, &names).unwrap_err().to_string().contains("unknown landmark 'zz'"));
        let nan = br#"{"landmarks":[{"name":"a","position":[1,2,"x"]},{"name":"b","position":[1,2,3]}]}"#;
        assert!(parse_landmarks(nan, &names).is_err());
    }
}
