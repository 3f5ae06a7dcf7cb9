//! Blending a synthesized feature into the rest of the head (paper §6.3 last paragraphs,
//! §7, Fig. 12 and 15, appendices B and C).
//!
//! Everything here is split into an offline part, computed once from the undeformed
//! generic model when the bundle is built, and a cheap runtime part:
//!
//! * [`regions_at_level`]: region labels of the subdivided generic mesh.
//! * [`ShapeBlend`] (appendix B, eq. 10–11): each non-feature vertex follows the
//!   displacement *vector* of its nearest feature vertex (nearest in the cylindrical image
//!   plane of the undeformed generic mesh), weighted by `exp(−d/α)`. Eq. 11 prints the
//!   displacement's norm; that is a typo (a norm cannot be added to a position). Here the
//!   single nearest vertex is replaced by a smoothed assignment, a weighted mean of nearby
//!   feature vertices ([`SHAPE_SMOOTHING_ROUNDS`]): the nearest vertex switches abruptly
//!   along lines fanning out from the corners of the mouth and the eyes, and an edit that
//!   moves a corner and the middle differently creased the skin along them.
//! * [`TextureBlend`] (appendix C, eq. 12–13): the colour change of a feature's boundary
//!   pixels propagated ring by ring over `N` rings of the cylindrical texture, with the
//!   static ratios `W^j / s_k^j` precomputed (the paper keeps them in the mask's alpha
//!   channel); [`TextureBlends::apply`] averages the contributions where two features'
//!   rings overlap (the green zones of Fig. 15).
//!
//! Locality contract for shape (between appendix B, whose exponential reaches into every
//! neighbouring feature, and a blend that stops dead at the neighbour): a feature's
//! change fades over at least [`SHAPE_MIN_SPAN_MM`] and never past 2.5 α. Where another
//! feature is farther than that span, the blend falls to exactly zero, smoothly, before
//! the other feature begins, and the other feature stays exactly still. Where the gap is
//! narrower (the nose's root is ~5 mm from the eyes, the upper lip ~7 mm from the nose,
//! the lower lip ~6 mm from the chin), the fade runs on over the other feature's border
//! to the span's end: stopped within 5 mm, a deepened nasal root left a crease across
//! the glabella. The other feature's landmarks on that border move with it, edited or
//! not (the correction step, which measures the blended head, still meets whatever is
//! specified, and keeps an unedited neighbour's measurements by solving for its shape
//! too: `Model::kept_neighbours`). Until 0.9.0 the blend fell to zero at an unedited feature's landmarks
//! (the corners of their triangles), so that it kept every measurement; but a landmark
//! 4–7 mm from the edited feature (the nasion beside the eyes, the subnasale above the
//! mouth, the lower lip's above the chin) was then a pin in skin that moved all around
//! it: a spike at the nasion when an example's eyes were transferred, a crease across
//! the nasal root at an intercanthal width of −1.3 SD, a notch in the lower lip from a
//! chin edit (`docs/blend-pins-0.8.1.png`). Blends add (eq. 11): each feature's
//! blend carries its own displacement only, so the order features are placed in does not
//! matter. Texture stops at an *edited* neighbour instead: a colour change stopped dead
//! at a neighbouring feature's edge would show as a line, so the rings run on into an
//! *unedited* neighbour, and an edited one keeps its own colours.
//!
//! * Shape: the weight of feature F at a vertex outside F is
//!   `w = exp(−d_F/α) · h(d_F / c)`, where `d_F` is the cylindrical distance to the nearest
//!   vertex of F, `d_O` the one to the nearest vertex of any *other* feature (0 on one),
//!   `c = min(2.5 α, max(S, d_F + d_O))` the cutoff with S = [`SHAPE_MIN_SPAN_MM`], and
//!   `h(t) = 1 − 3t² + 2t³` a C¹ taper (h(0) = 1, h(1) = 0, h'(0) = h'(1) = 0).
//!   `d_F + d_O` is, by the triangle inequality, the place where another region begins on
//!   the way from F, so the weight reaches 0 with zero slope exactly at the other region
//!   when that is S or more from F, at S (inside the other region) when it is nearer, and
//!   at 2.5 α where nothing is in the way.
//! * Texture: a pixel belongs to F's region when all three vertices of its level-2
//!   triangle are labelled F (strict rule, so the pixel region is exactly the union of the
//!   generic mesh's all-F triangles, the surface the feature's shape PCA owns). Rings
//!   grow over every covered pixel outside F, other features' included; where two
//!   features are edited, [`TextureBlends::apply`] keeps each one's own region, and in
//!   overlaps the contributions are combined by a compactly supported inverse-ring-distance
//!   average that tends to the nearer feature's own change next to its region.

use anyhow::{bail, ensure, Result};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::fit::generic::Region;
use crate::mesh::Hierarchy;
use crate::texture::CylindricalMap;

// ---------------------------------------------------------------------------------------
// Region labels
// ---------------------------------------------------------------------------------------

/// Region labels of the level-`level` vertices of the normal-mesh hierarchy: level-0
/// vertices keep the generic model's label; a vertex added on an edge takes the edge's
/// region when both ends share it, and is `Rest` otherwise.
pub fn regions_at_level(generic_regions: &[Region], hierarchy: &Hierarchy, level: usize) -> Vec<Region> {
    assert!(level <= hierarchy.levels(), "level {level} > hierarchy depth {}", hierarchy.levels());
    assert_eq!(generic_regions.len(), hierarchy.vertex_counts[0], "one region per level-0 vertex");
    let mut regions = generic_regions.to_vec();
    for edges in &hierarchy.split_edges[1..=level] {
        let added: Vec<Region> = edges
            .iter()
            .map(|&[a, b]| {
                let (ra, rb) = (regions[a as usize], regions[b as usize]);
                if ra == rb {
                    ra
                } else {
                    Region::Rest
                }
            })
            .collect();
        regions.extend(added);
    }
    regions
}

// ---------------------------------------------------------------------------------------
// Shape blending (appendix B)
// ---------------------------------------------------------------------------------------

/// Radius (mm) that turns the eq. 9 angle into a length along the circumference, so that
/// distances in the cylindrical image plane are roughly isotropic on the face (the
/// generic's level-2 feature vertices sit 82–104 mm from the axis, eyes 95 mm).
pub const CYLINDER_RADIUS_MM: f64 = 95.0;
/// Length (mm) of the cylindrical image plane's u axis: u wraps with this period.
pub const CYLINDER_PERIOD_MM: f64 = std::f64::consts::TAU * CYLINDER_RADIUS_MM;
/// Farthest reach of a feature's blend zone, in units of α.
pub const SHAPE_CUTOFF_ALPHAS: f64 = 2.5;
/// The shortest distance (mm, in the cylindrical image plane) over which a feature's
/// change fades out: where another feature is nearer than this, the blend runs on over
/// its border (see the module documentation).
pub const SHAPE_MIN_SPAN_MM: f64 = 20.0;

/// Eq. 9 cylindrical coordinates in millimetres: `[atan2(x, z) · R, y]` with
/// R = [`CYLINDER_RADIUS_MM`]; the first coordinate wraps with [`CYLINDER_PERIOD_MM`]
/// (the seam is at the back of the head).
pub fn cylinder_coords(positions: &[Point3<f64>]) -> Vec<[f64; 2]> {
    positions.iter().map(|p| [p.x.atan2(p.z) * CYLINDER_RADIUS_MM, p.y]).collect()
}

/// α of eq. 11: a tenth of the diagonal of the head's bounding box.
pub fn shape_alpha(positions: &[Point3<f64>]) -> f64 {
    let Some(first) = positions.first() else { return 0.0 };
    let (lo, hi) = positions.iter().fold((*first, *first), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    (hi - lo).norm() / 10.0
}

/// Distance of eq. 10 between two points of the cylindrical image plane, across the seam
/// when that is shorter.
pub fn cylinder_distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    let du = (a[0] - b[0]).abs().rem_euclid(CYLINDER_PERIOD_MM);
    let du = du.min(CYLINDER_PERIOD_MM - du);
    du.hypot(a[1] - b[1])
}

/// The C¹ taper `1 − 3t² + 2t³` on [0, 1] (1 at 0, 0 at 1, flat at both ends).
fn taper(t: f64) -> f64 {
    if t <= 0.0 {
        1.0
    } else if t >= 1.0 {
        0.0
    } else {
        1.0 - t * t * (3.0 - 2.0 * t)
    }
}

/// The blend weight of a feature at a vertex outside it whose cylindrical distances to
/// the feature and to the nearest other feature (0 on another feature) are `d_f` and
/// `d_other`, fading over at least `min_span` ([`SHAPE_MIN_SPAN_MM`]; see the module
/// documentation).
pub fn shape_weight(d_f: f64, d_other: f64, alpha: f64, min_span: f64) -> f64 {
    let cutoff = (SHAPE_CUTOFF_ALPHAS * alpha).min(min_span.max(d_f + d_other));
    if cutoff <= 0.0 {
        return 0.0;
    }
    (-d_f / alpha).exp() * taper(d_f / cutoff)
}

/// The undeformed generic mesh at the level being blended, as the shape blend needs it.
#[derive(Debug, Clone, Copy)]
pub struct BlendMesh<'a> {
    /// Region label per vertex ([`regions_at_level`]).
    pub regions: &'a [Region],
    /// Eq. 9 coordinates per vertex, in mm ([`cylinder_coords`]).
    pub cylinder_coords: &'a [[f64; 2]],
    pub triangles: &'a [[u32; 3]],
    /// α of eq. 11 ([`shape_alpha`]).
    pub alpha: f64,
}

/// How a shape blend table is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeBlendOptions {
    /// Rounds of smoothing of the assignment ([`SHAPE_SMOOTHING_ROUNDS`]; 0 is appendix
    /// B's nearest vertex).
    pub smoothing_rounds: usize,
    /// The shortest fade, mm ([`SHAPE_MIN_SPAN_MM`]; 0 stops every blend at the next
    /// feature).
    pub min_span: f64,
}

impl Default for ShapeBlendOptions {
    /// What `facesynth build` uses.
    fn default() -> Self {
        ShapeBlendOptions { smoothing_rounds: SHAPE_SMOOTHING_ROUNDS, min_span: SHAPE_MIN_SPAN_MM }
    }
}

/// One entry of a shape blend table: vertex `vertex`, outside the feature, follows the
/// feature's vertex `source` with `weight`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlendEntry {
    pub vertex: u32,
    /// The feature vertex's place among the feature's vertices in ascending vertex order
    /// (the order of the feature's shape PCA), so that a blend reads the feature's own
    /// displacement, not the head's.
    pub source: u32,
    pub weight: f32,
}

/// Precomputed shape blending of one feature: for every vertex outside the feature inside
/// its blend zone (skin, and the borders of nearby features), the feature vertices it
/// follows and their weights.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeBlend {
    pub feature: Region,
    /// Sorted by vertex then source: a vertex's entries are its weight w_jF spread over
    /// the feature vertices it follows.
    pub entries: Vec<BlendEntry>,
}

/// [`ShapeBlend`] as the plain arrays a bundle stores.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeBlendArrays {
    pub vertices: Vec<u32>,
    pub feature_vertices: Vec<u32>,
    pub weights: Vec<f32>,
}

/// Rounds of neighbour averaging applied offline to a shape blend table
/// ([`smooth_assignment`]).
pub const SHAPE_SMOOTHING_ROUNDS: usize = 10;
/// Shares of a smoothed assignment below this are dropped ([`smooth_assignment`]).
const SHAPE_MIN_SHARE: f64 = 1e-2;

/// Appendix B lets each skin vertex follow its single nearest feature vertex. That
/// assignment is piecewise constant: where it switches from one feature vertex to
/// another (the edges of the nearest-vertex cells, which fan out from the corners of the
/// mouth and the eyes), the displacement field has a kink, and an edit that moves the
/// corners and the middle of a feature differently shows it as a crease running out from
/// the corner. So the assignment is smoothed here, not the weight: each skin vertex of
/// the zone starts with its nearest feature vertex (a distribution with all its mass on
/// one vertex), and `SHAPE_SMOOTHING_ROUNDS` rounds replace every distribution by the
/// mean of itself and of its mesh neighbours' (a feature vertex's being itself), over
/// the neighbours in the zone or in the feature. The entry weights are then the vertex's
/// weight `w` of the module documentation times that distribution. The taper, the reach
/// and the locality are exactly as before (a vertex's entries sum to its `w`), but each
/// skin vertex follows a weighted mean of nearby feature vertices whose weights vary
/// smoothly from vertex to vertex, and skin next to the feature follows the feature's
/// edge beside it.
fn smooth_assignment(
    feature: Region,
    regions: &[Region],
    triangles: &[[u32; 3]],
    nearest: Vec<(u32, u32, f64)>,
    rounds: usize,
) -> Vec<(u32, u32, f32)> {
    let n = regions.len();
    let neighbours = crate::mesh::vertex_neighbours(n, triangles);
    let mut slot = vec![usize::MAX; n];
    for (z, &(j, _, _)) in nearest.iter().enumerate() {
        slot[j as usize] = z;
    }
    let zone: Vec<u32> = nearest.iter().map(|e| e.0).collect();
    let mut rows: Vec<Vec<(u32, f64)>> = nearest.iter().map(|&(_, k, _)| vec![(k, 1.0)]).collect();
    for _ in 0..rounds {
        rows = zone
            .par_iter()
            .enumerate()
            .map(|(z, &j)| {
                let around: Vec<u32> = neighbours[j as usize]
                    .iter()
                    .copied()
                    .filter(|&m| regions[m as usize] == feature || slot[m as usize] != usize::MAX)
                    .collect();
                if around.is_empty() {
                    return rows[z].clone();
                }
                let share = 0.5 / around.len() as f64;
                let mut acc: Vec<(u32, f64)> = rows[z].iter().map(|&(k, p)| (k, 0.5 * p)).collect();
                for m in around {
                    if regions[m as usize] == feature {
                        acc.push((m, share));
                    } else {
                        acc.extend(rows[slot[m as usize]].iter().map(|&(k, p)| (k, p * share)));
                    }
                }
                // A stable sort: equal keys are summed in the order they were pushed, so
                // the weights do not depend on the sort's implementation.
                acc.sort_by_key(|e| e.0);
                let mut merged: Vec<(u32, f64)> = Vec::with_capacity(acc.len());
                for (k, p) in acc {
                    match merged.last_mut() {
                        Some(last) if last.0 == k => last.1 += p,
                        _ => merged.push((k, p)),
                    }
                }
                merged
            })
            .collect();
    }
    // Drop the negligible tail of each distribution (never its largest share) and rescale
    // the rest to sum to 1, so that the vertex's entries still sum to its weight.
    nearest
        .iter()
        .zip(rows)
        .flat_map(|(&(j, _, w), row)| {
            let largest = row.iter().map(|e| e.1).fold(0.0, f64::max);
            let kept: Vec<(u32, f64)> = row.into_iter().filter(|e| e.1 >= SHAPE_MIN_SHARE.min(largest)).collect();
            let total: f64 = kept.iter().map(|e| e.1).sum();
            kept.into_iter().map(move |(k, p)| (j, k, (w * p / total) as f32))
        })
        .collect()
}

impl ShapeBlend {
    /// Offline, on the undeformed generic mesh at the level being blended
    /// ([`BlendMesh`]), with the table's `options`.
    pub fn new(feature: Region, mesh: &BlendMesh, options: &ShapeBlendOptions) -> ShapeBlend {
        let BlendMesh { regions, cylinder_coords, triangles, alpha } = *mesh;
        assert_ne!(feature, Region::Rest, "blending is per feature");
        assert_eq!(regions.len(), cylinder_coords.len(), "one region per vertex");
        assert!(alpha > 0.0, "alpha must be positive");
        let inside: Vec<u32> = (0..regions.len() as u32).filter(|&i| regions[i as usize] == feature).collect();
        let others: Vec<u32> = (0..regions.len() as u32)
            .filter(|&i| !matches!(regions[i as usize], Region::Rest) && regions[i as usize] != feature)
            .collect();
        if inside.is_empty() {
            return ShapeBlend { feature, entries: Vec::new() };
        }
        let reach = SHAPE_CUTOFF_ALPHAS * alpha;
        // (vertex, nearest feature vertex, weight).
        let nearest: Vec<(u32, u32, f64)> = (0..regions.len() as u32)
            .into_par_iter()
            .filter(|&j| regions[j as usize] != feature)
            .filter_map(|j| {
                let x = cylinder_coords[j as usize];
                let (d_f, k) = inside
                    .iter()
                    .map(|&i| (cylinder_distance(x, cylinder_coords[i as usize]), i))
                    .fold((f64::INFINITY, u32::MAX), |a, b| if b.0 < a.0 { b } else { a });
                if d_f >= reach {
                    return None;
                }
                let d_other = if regions[j as usize] == Region::Rest {
                    others
                        .iter()
                        .map(|&i| cylinder_distance(x, cylinder_coords[i as usize]))
                        .fold(f64::INFINITY, f64::min)
                } else {
                    0.0
                };
                let w = shape_weight(d_f, d_other, alpha, options.min_span);
                (w > 0.0).then_some((j, k, w))
            })
            .collect();
        let mut place = vec![u32::MAX; regions.len()];
        for (q, &v) in inside.iter().enumerate() {
            place[v as usize] = q as u32;
        }
        let entries = smooth_assignment(feature, regions, triangles, nearest, options.smoothing_rounds)
            .into_iter()
            .map(|(j, k, w)| BlendEntry { vertex: j, source: place[k as usize], weight: w })
            .collect();
        ShapeBlend { feature, entries }
    }

    /// Runtime: `displacement` is the feature's own change per feature vertex (in the
    /// order of the entries' `source`), `head` the mesh; each vertex of the blend zone
    /// gets `w · displacement_k` added. The blends of several features sum, in any order
    /// (eq. 11), because each reads its own feature's displacement and never the head.
    pub fn apply(&self, displacement: &[Vector3<f64>], head: &mut [Point3<f64>]) {
        self.apply_where(displacement, head, |_| true);
    }

    /// [`ShapeBlend::apply`] to the vertices `moves` says may move only.
    pub fn apply_where(&self, displacement: &[Vector3<f64>], head: &mut [Point3<f64>], moves: impl Fn(u32) -> bool) {
        for e in self.entries.iter().filter(|e| moves(e.vertex)) {
            head[e.vertex as usize] += displacement[e.source as usize] * e.weight as f64;
        }
    }

    /// The vertices the blend moves (skin, and other features' borders), sorted, each once.
    pub fn zone(&self) -> Vec<u32> {
        let mut zone: Vec<u32> = self.entries.iter().map(|e| e.vertex).collect();
        zone.sort_unstable();
        zone.dedup();
        zone
    }

    /// Checks the table against a mesh of `vertex_count` vertices whose feature region
    /// is `feature_vertices` (ascending).
    pub fn check(&self, vertex_count: usize, feature_vertices: &[u32]) -> Result<()> {
        for e in &self.entries {
            let (j, k) = (e.vertex, e.source);
            ensure!((j as usize) < vertex_count, "blend entry moves vertex {j}, beyond the mesh's {vertex_count}");
            ensure!(
                (k as usize) < feature_vertices.len(),
                "blend entry follows feature vertex {k}, beyond the feature's {}",
                feature_vertices.len()
            );
            ensure!(feature_vertices.binary_search(&j).is_err(), "blend entry moves vertex {j} of its own feature");
            let w = e.weight;
            ensure!(w.is_finite() && (0.0..=1.0).contains(&w), "blend weight {w} outside [0, 1]");
        }
        Ok(())
    }

    pub fn to_arrays(&self) -> ShapeBlendArrays {
        ShapeBlendArrays {
            vertices: self.entries.iter().map(|e| e.vertex).collect(),
            feature_vertices: self.entries.iter().map(|e| e.source).collect(),
            weights: self.entries.iter().map(|e| e.weight).collect(),
        }
    }

    pub fn from_arrays(feature: Region, arrays: &ShapeBlendArrays) -> Result<Self> {
        let n = arrays.vertices.len();
        if arrays.feature_vertices.len() != n || arrays.weights.len() != n {
            bail!(
                "shape blend arrays of {}: {n} vertices, {} feature vertices, {} weights",
                feature.name(),
                arrays.feature_vertices.len(),
                arrays.weights.len()
            );
        }
        let entries = (0..n)
            .map(|i| BlendEntry {
                vertex: arrays.vertices[i],
                source: arrays.feature_vertices[i],
                weight: arrays.weights[i],
            })
            .collect();
        Ok(ShapeBlend { feature, entries })
    }
}

// ---------------------------------------------------------------------------------------
// Texture blending (appendix C)
// ---------------------------------------------------------------------------------------

/// Number of blending rings. Appendix C uses 10; on the 800 × 505 texture a ring is
/// about 0.7 mm of skin, and 10 rings (7 mm) still showed a hard edge where a transferred
/// feature's skin tone differs from the base's, so the change fades over 20.
pub const TEXTURE_RINGS: usize = 20;
/// κ of eq. 13.
pub const TEXTURE_KAPPA: f64 = 0.2;

/// Eq. 13's attenuation profile `f(x) = (e^{−κx} − e^{−κN}) / (1 − e^{−κN})`:
/// 1 at the region boundary (x = 0), 0 at ring N.
pub fn ring_profile(x: f64, n: usize, kappa: f64) -> f64 {
    let floor = (-kappa * n as f64).exp();
    ((-kappa * x).exp() - floor) / (1.0 - floor)
}

/// `W^j = f(j) / f(j − 1)` of eq. 13.
pub fn ring_weight(j: usize, n: usize, kappa: f64) -> f64 {
    ring_profile(j as f64, n, kappa) / ring_profile(j as f64 - 1.0, n, kappa)
}

/// The region of each pixel of the cylindrical texture: `None` where the head is not
/// seen, else the region of the level-`map.level` triangle it shows when all three of its
/// vertices share it, `Rest` otherwise. `triangles` are the level-`map.level` triangles
/// (`Hierarchy::triangles[map.level]`), `regions` the labels from [`regions_at_level`].
pub fn pixel_regions(map: &CylindricalMap, triangles: &[[u32; 3]], regions: &[Region]) -> Vec<Option<Region>> {
    let count = map.grid.columns * map.grid.rows;
    (0..count)
        .map(|p| {
            map.hit(p).map(|hit| {
                let [a, b, c] = triangles[hit.triangle as usize].map(|v| regions[v as usize]);
                if a == b && b == c {
                    a
                } else {
                    Region::Rest
                }
            })
        })
        .collect()
}

/// The 8-neighbours of pixel `p` of a `width × height` image that wraps in u (columns)
/// and not in v (rows).
fn neighbours8(p: usize, width: usize, height: usize) -> impl Iterator<Item = usize> {
    let (col, row) = ((p % width) as i64, (p / width) as i64);
    let (w, h) = (width as i64, height as i64);
    (-1i64..=1).flat_map(|dr| (-1i64..=1).map(move |dc| (dr, dc))).filter(|&(dr, dc)| dr != 0 || dc != 0).filter_map(
        move |(dr, dc)| {
            let r = row + dr;
            // A one-column image has no distinct horizontal neighbours.
            ((0..h).contains(&r) && (dc == 0 || w > 1)).then(|| (r * w + (col + dc).rem_euclid(w)) as usize)
        },
    )
}

/// Precomputed texture blending of one feature (appendix C).
#[derive(Debug, Clone, PartialEq)]
pub struct TextureBlend {
    pub feature: Region,
    pub width: usize,
    pub height: usize,
    /// N, the number of rings.
    pub rings: usize,
    pub kappa: f64,
    /// Pixel indices (row · width + column) in wave order: the boundary set P⁰ (the
    /// region's outermost ring, inside the region), then rings P¹ … P^N.
    pub pixels: Vec<u32>,
    /// Where each ring starts in `pixels` (N + 2 entries, the last = `pixels.len()`).
    pub ring_starts: Vec<u32>,
    /// For the ring pixels (from `ring_starts[1]` on), CSR offsets into `neighbors`
    /// (one more entry than there are ring pixels).
    pub neighbor_starts: Vec<u32>,
    /// Positions in `pixels` of each ring pixel's 8-neighbours in the previous ring.
    pub neighbors: Vec<u32>,
    /// `W^j / s_k^j` per ring pixel: the values the paper codes into the mask's alpha.
    pub factors: Vec<f32>,
}

/// [`TextureBlend`] as plain arrays for the bundle (the scalars go in the manifest).
#[derive(Debug, Clone, PartialEq)]
pub struct TextureBlendArrays {
    pub pixels: Vec<u32>,
    pub ring_starts: Vec<u32>,
    pub neighbor_starts: Vec<u32>,
    pub neighbors: Vec<u32>,
    pub factors: Vec<f32>,
}

impl TextureBlend {
    /// Offline: `pixel_region` per pixel (from [`pixel_regions`]), `n` rings, `kappa` of
    /// eq. 13. Rings grow by 8-adjacency with the u wrap over the covered pixels outside
    /// the feature, the neighbouring features' regions included: a feature region that
    /// touches another (the nose the eyes) would otherwise meet it in a hard edge. When
    /// the neighbour is edited too, its own colours win there ([`TextureBlends::apply`]
    /// leaves every edited region's pixels as the caller set them).
    pub fn new(
        feature: Region,
        pixel_region: &[Option<Region>],
        width: usize,
        height: usize,
        n: usize,
        kappa: f64,
    ) -> TextureBlend {
        assert_ne!(feature, Region::Rest, "blending is per feature");
        assert_eq!(pixel_region.len(), width * height, "one region per pixel");
        assert!(n >= 1 && kappa > 0.0, "need at least one ring and κ > 0");
        const UNSET: u32 = u32::MAX;
        // ring_of[p]: 0 for P⁰, j for ring j, UNSET otherwise.
        let mut ring_of = vec![UNSET; pixel_region.len()];
        let in_region = |p: usize| pixel_region[p] == Some(feature);
        let mut pixels: Vec<u32> = (0..pixel_region.len())
            .filter(|&p| in_region(p) && neighbours8(p, width, height).any(|q| !in_region(q)))
            .map(|p| p as u32)
            .collect();
        for &p in &pixels {
            ring_of[p as usize] = 0;
        }
        let mut ring_starts = vec![0u32, pixels.len() as u32];
        let mut neighbor_starts = vec![0u32];
        let mut neighbors = Vec::new();
        let mut factors = Vec::new();
        let mut position = vec![UNSET; pixel_region.len()];
        for (i, &p) in pixels.iter().enumerate() {
            position[p as usize] = i as u32;
        }
        for j in 1..=n {
            let (start, end) = (ring_starts[j - 1] as usize, ring_starts[j] as usize);
            let mut ring: Vec<u32> = Vec::new();
            for &p in &pixels[start..end] {
                for q in neighbours8(p as usize, width, height) {
                    if ring_of[q] == UNSET && pixel_region[q].is_some_and(|r| r != feature) {
                        ring_of[q] = j as u32;
                        ring.push(q as u32);
                    }
                }
            }
            ring.sort_unstable();
            let w = ring_weight(j, n, kappa);
            for &q in &ring {
                position[q as usize] = pixels.len() as u32;
                pixels.push(q);
                let before = neighbors.len();
                neighbors.extend(
                    neighbours8(q as usize, width, height)
                        .filter(|&r| ring_of[r] == (j - 1) as u32)
                        .map(|r| position[r]),
                );
                let s = neighbors.len() - before;
                debug_assert!(s > 0, "a ring pixel touches the previous ring");
                neighbor_starts.push(neighbors.len() as u32);
                factors.push((w / s as f64) as f32);
            }
            ring_starts.push(pixels.len() as u32);
        }
        TextureBlend {
            feature,
            width,
            height,
            rings: n,
            kappa,
            pixels,
            ring_starts,
            neighbor_starts,
            neighbors,
            factors,
        }
    }

    /// Number of pixels of P⁰ (j = 0) or of ring j.
    pub fn ring_len(&self, j: usize) -> usize {
        (self.ring_starts[j + 1] - self.ring_starts[j]) as usize
    }

    /// The pixels of P⁰ (j = 0) or of ring j.
    pub fn ring(&self, j: usize) -> &[u32] {
        &self.pixels[self.ring_starts[j] as usize..self.ring_starts[j + 1] as usize]
    }

    /// Eq. 12 in wave order: the colour change of every pixel of `pixels`, P⁰ read from
    /// `delta`, rings computed from the ring before.
    pub fn propagate(&self, delta: &[[f32; 3]]) -> Vec<[f32; 3]> {
        let first_ring = self.ring_starts[1] as usize;
        let mut values: Vec<[f32; 3]> = self.pixels[..first_ring].iter().map(|&p| delta[p as usize]).collect();
        values.reserve(self.pixels.len() - first_ring);
        for (i, &factor) in self.factors.iter().enumerate() {
            let (a, b) = (self.neighbor_starts[i] as usize, self.neighbor_starts[i + 1] as usize);
            let mut sum = [0.0f32; 3];
            for &l in &self.neighbors[a..b] {
                let v = values[l as usize];
                for c in 0..3 {
                    sum[c] += v[c];
                }
            }
            values.push(sum.map(|s| s * factor));
        }
        values
    }

    /// Runtime, one feature alone: `delta` is the per-pixel colour change (C' − C), set on
    /// the region's pixels and zero elsewhere; the ring pixels are overwritten with their
    /// eq. 12 change. For several features use [`TextureBlends::apply`], which averages
    /// the overlaps.
    pub fn apply(&self, delta: &mut [[f32; 3]]) {
        let values = self.propagate(delta);
        let first_ring = self.ring_starts[1] as usize;
        for (&p, v) in self.pixels[first_ring..].iter().zip(&values[first_ring..]) {
            delta[p as usize] = *v;
        }
    }

    pub fn to_arrays(&self) -> TextureBlendArrays {
        TextureBlendArrays {
            pixels: self.pixels.clone(),
            ring_starts: self.ring_starts.clone(),
            neighbor_starts: self.neighbor_starts.clone(),
            neighbors: self.neighbors.clone(),
            factors: self.factors.clone(),
        }
    }

    /// Rebuilds a blend from bundle arrays, checking that they are consistent (so a
    /// corrupt bundle is refused instead of panicking in `apply`).
    #[allow(clippy::too_many_arguments)]
    pub fn from_arrays(
        feature: Region,
        width: usize,
        height: usize,
        rings: usize,
        kappa: f64,
        pixels: &[u32],
        ring_starts: &[u32],
        neighbor_starts: &[u32],
        neighbors: &[u32],
        factors: &[f32],
    ) -> Result<TextureBlend> {
        let name = feature.name();
        ensure!(
            ring_starts.len() == rings + 2,
            "{name} texture blend: {} ring starts for {rings} rings",
            ring_starts.len()
        );
        ensure!(
            ring_starts[0] == 0
                && ring_starts.windows(2).all(|w| w[0] <= w[1])
                && *ring_starts.last().unwrap() as usize == pixels.len(),
            "{name} texture blend: ring starts do not partition the pixels"
        );
        ensure!(pixels.iter().all(|&p| (p as usize) < width * height), "{name} texture blend: pixel out of the image");
        let ring_pixels = pixels.len() - ring_starts[1] as usize;
        ensure!(
            factors.len() == ring_pixels && neighbor_starts.len() == ring_pixels + 1,
            "{name} texture blend: {} factors and {} neighbour offsets for {ring_pixels} ring pixels",
            factors.len(),
            neighbor_starts.len()
        );
        ensure!(
            neighbor_starts[0] == 0
                && neighbor_starts.windows(2).all(|w| w[0] <= w[1])
                && *neighbor_starts.last().unwrap() as usize == neighbors.len(),
            "{name} texture blend: neighbour offsets do not partition the neighbours"
        );
        // Every neighbour must come earlier in wave order (the previous ring).
        for i in 0..ring_pixels {
            let here = ring_starts[1] as usize + i;
            let (a, b) = (neighbor_starts[i] as usize, neighbor_starts[i + 1] as usize);
            ensure!(
                neighbors[a..b].iter().all(|&l| (l as usize) < here),
                "{name} texture blend: ring pixel {here} refers forwards"
            );
        }
        ensure!(factors.iter().all(|f| f.is_finite()), "{name} texture blend: non-finite factor");
        Ok(TextureBlend {
            feature,
            width,
            height,
            rings,
            kappa,
            pixels: pixels.to_vec(),
            ring_starts: ring_starts.to_vec(),
            neighbor_starts: neighbor_starts.to_vec(),
            neighbors: neighbors.to_vec(),
            factors: factors.to_vec(),
        })
    }
}

/// The features' texture blends together, with what else covers each ring pixel, so
/// that a request does the overlap arithmetic of [`TextureBlends::apply`] only where the
/// rings of two edited features meet (Fig. 15's green zones: about a seventh of the ring
/// pixels), and never blends a pixel whose value an edited feature's region keeps.
#[derive(Debug, Clone, PartialEq)]
pub struct TextureBlends {
    blends: Vec<TextureBlend>,
    /// Per blend, per ring pixel (`pixels[ring_starts[1]..]`): bit g set when blend g's
    /// rings hold the pixel too (g another blend), bit 4 + g when it lies in blend g's
    /// region.
    cover: Vec<Vec<u8>>,
}

impl TextureBlends {
    /// `regions[g]` lists the region pixels of `blends[g]`'s feature; at most four
    /// blends (a ring pixel's cover is two 4-bit sets).
    pub fn new(blends: Vec<TextureBlend>, regions: &[&[u32]]) -> Result<TextureBlends> {
        ensure!(
            blends.len() <= 4 && regions.len() == blends.len(),
            "{} blends, {} regions",
            blends.len(),
            regions.len()
        );
        let Some(first) = blends.first() else { return Ok(TextureBlends { blends, cover: Vec::new() }) };
        let size = first.width * first.height;
        ensure!(blends.iter().all(|b| b.width * b.height == size), "blends over images of different sizes");
        let mut covered = vec![0u8; size];
        for (g, (blend, region)) in blends.iter().zip(regions).enumerate() {
            for &p in &blend.pixels[blend.ring_starts[1] as usize..] {
                // Each ring pixel once: `apply` writes a pixel that only one blend's rings
                // hold with that ring's value, where a repeat would need averaging.
                ensure!(covered[p as usize] & (1 << g) == 0, "{:?} ring pixel {p} listed twice", blend.feature);
                covered[p as usize] |= 1 << g;
            }
            for &p in region.iter() {
                let p = p as usize;
                ensure!(p < size, "{:?} region pixel {p} outside the image", blend.feature);
                covered[p] |= 1 << (4 + g);
            }
        }
        let cover = blends
            .iter()
            .enumerate()
            .map(|(g, b)| {
                b.pixels[b.ring_starts[1] as usize..].iter().map(|&p| covered[p as usize] & !(1 << g)).collect()
            })
            .collect();
        Ok(TextureBlends { blends, cover })
    }

    pub fn blend(&self, g: usize) -> &TextureBlend {
        &self.blends[g]
    }

    /// Runtime: `delta` holds the colour change of every edited feature's region pixels
    /// (`edited[g]` for blend g; zero elsewhere); each edited feature's change is
    /// propagated by eq. 12 and the ring pixels get the combination below, written in
    /// place.
    ///
    /// A pixel in the rings of one edited feature only gets exactly eq. 12's value.
    /// Where rings of several overlap (Fig. 15's green zones) the contributions are
    /// averaged: with `B_F = Δ_F / f(j_F)` the boundary change feature F carried to the
    /// pixel, the result is `A · Σ ω_F B_F / Σ ω_F` with weights `ω_F = 1/j_F − 1/N`
    /// (largest next to F, 0 at its last ring, so no step at the edge of the overlap) and
    /// amplitude `A = 1 − Π (1 − f(j_F))` (= f(j_F) for one feature, never above 1). Next
    /// to another feature's region its own change dominates, so nothing steps there
    /// either.
    ///
    /// Rings may run into a neighbouring feature's region (see [`TextureBlend::new`]); an
    /// edited feature's region pixels keep the caller's change, so an edited neighbour
    /// keeps its own colours.
    pub fn apply(&self, edited: &[bool], delta: &mut [[f32; 3]]) {
        let chosen: Vec<usize> = (0..self.blends.len()).filter(|&g| edited[g]).collect();
        let rings_edited = chosen.iter().fold(0u8, |bits, &g| bits | 1 << g);
        let regions_edited = rings_edited << 4;
        let propagated: Vec<Vec<[f32; 3]>> = chosen.par_iter().map(|&g| self.blends[g].propagate(delta)).collect();
        for (&g, values) in chosen.iter().zip(&propagated) {
            let first_ring = self.blends[g].ring_starts[1] as usize;
            let ring = self.blends[g].pixels[first_ring..].iter().zip(&values[first_ring..]);
            for ((&p, v), &cover) in ring.zip(&self.cover[g]) {
                if cover & (rings_edited | regions_edited) == 0 {
                    delta[p as usize] = *v;
                }
            }
        }
        thread_local! {
            static SLOTS: std::cell::RefCell<Vec<u32>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        SLOTS.with_borrow_mut(|slot| {
            if slot.len() < delta.len() {
                slot.resize(delta.len(), u32::MAX);
            }
            self.blend_overlaps(&chosen, &propagated, slot, delta);
        });
    }

    /// The overlaps of [`TextureBlends::apply`], pixels outside every edited region that
    /// two or more of the `chosen` blends' rings hold. Dense slots instead of a hash map:
    /// the slot table (one entry per texel, 1.6 MB) is kept per thread and only its
    /// touched entries are reset, so a request neither allocates nor page-faults it
    /// afresh; stale entries are recognized, not trusted.
    fn blend_overlaps(&self, chosen: &[usize], propagated: &[Vec<[f32; 3]>], slot: &mut [u32], delta: &mut [[f32; 3]]) {
        #[derive(Clone, Copy)]
        struct Acc {
            weighted: [f64; 3],
            weight: f64,
            keep: f64,
        }
        let empty = Acc { weighted: [0.0; 3], weight: 0.0, keep: 1.0 };
        let rings_edited = chosen.iter().fold(0u8, |bits, &g| bits | 1 << g);
        let regions_edited = rings_edited << 4;
        let mut acc: Vec<(u32, Acc)> = Vec::new();
        for (&g, values) in chosen.iter().zip(propagated) {
            let blend = &self.blends[g];
            let (n, first_ring) = (blend.rings, blend.ring_starts[1] as usize);
            for j in 1..=n {
                let f = ring_profile(j as f64, n, blend.kappa);
                let omega = 1.0 / j as f64 - 1.0 / n as f64;
                let (a, b) = (blend.ring_starts[j] as usize, blend.ring_starts[j + 1] as usize);
                let cover = &self.cover[g][a - first_ring..b - first_ring];
                for ((&p, v), &cover) in blend.pixels[a..b].iter().zip(&values[a..b]).zip(cover) {
                    if cover & rings_edited == 0 || cover & regions_edited != 0 {
                        continue;
                    }
                    // A slot is this call's only if it points at an entry for this pixel: a
                    // panic that unwound out of an earlier call on this thread (the pool
                    // catches it and keeps the thread) can have left others set.
                    let s = slot[p as usize] as usize;
                    if acc.get(s).is_none_or(|entry| entry.0 != p) {
                        slot[p as usize] = acc.len() as u32;
                        acc.push((p, empty));
                    }
                    let e = &mut acc[slot[p as usize] as usize].1;
                    e.keep *= 1.0 - f;
                    if f > 0.0 && omega > 0.0 {
                        for (acc_c, &v_c) in e.weighted.iter_mut().zip(v) {
                            *acc_c += omega * v_c as f64 / f;
                        }
                        e.weight += omega;
                    }
                }
            }
        }
        for (p, e) in acc {
            slot[p as usize] = u32::MAX;
            delta[p as usize] = if e.weight > 0.0 {
                let amplitude = 1.0 - e.keep;
                e.weighted.map(|w| (amplitude * w / e.weight) as f32)
            } else {
                [0.0; 3]
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::generic::GenericModel;
    use rand::{Rng, SeedableRng};
    use std::path::Path;

    struct Level2 {
        hierarchy: Hierarchy,
        positions: Vec<Point3<f64>>,
        regions: Vec<Region>,
        coords: Vec<[f64; 2]>,
        alpha: f64,
        generic: GenericModel,
        landmark_triangles: Vec<[u32; 3]>,
    }

    impl Level2 {
        /// Feature `f`'s shape blend table, made with `options`.
        fn table(&self, f: Region, options: ShapeBlendOptions) -> ShapeBlend {
            let mesh = BlendMesh {
                regions: &self.regions,
                cylinder_coords: &self.coords,
                triangles: &self.hierarchy.triangles[2],
                alpha: self.alpha,
            };
            ShapeBlend::new(f, &mesh, &options)
        }
    }

    fn level2() -> Level2 {
        let generic = GenericModel::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models/generic")).unwrap();
        let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, 2);
        let positions = hierarchy.midpoints(&generic.mesh.positions, 2);
        let regions = regions_at_level(&generic.regions, &hierarchy, 2);
        let coords = cylinder_coords(&positions);
        let alpha = shape_alpha(&generic.mesh.positions);
        let landmark_triangles = crate::anthropometry::measured_landmark_triangles(&generic, &hierarchy, 2);
        Level2 { hierarchy, positions, regions, coords, alpha, generic, landmark_triangles }
    }

    fn edges(triangles: &[[u32; 3]]) -> Vec<[u32; 2]> {
        let mut e: Vec<[u32; 2]> = triangles
            .iter()
            .flat_map(|t| (0..3).map(move |k| [t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3])]))
            .collect();
        e.sort_unstable();
        e.dedup();
        e
    }

    #[test]
    fn new_vertices_take_their_edges_region_only_when_both_ends_agree() {
        let h = Hierarchy::new(3, &[[0, 1, 2]], 2);
        let r = regions_at_level(&[Region::Nose, Region::Nose, Region::Rest], &h, 1);
        assert_eq!(&r[..3], &[Region::Nose, Region::Nose, Region::Rest]);
        for (k, &[a, b]) in h.split_edges[1].iter().enumerate() {
            let want = if [a, b] == [0, 1] { Region::Nose } else { Region::Rest };
            assert_eq!(r[3 + k], want, "edge {a}-{b}");
        }
        assert_eq!(regions_at_level(&[Region::Eyes; 3], &h, 2), vec![Region::Eyes; h.vertex_counts[2]]);
    }

    #[test]
    fn every_level2_vertex_of_the_generic_is_labelled_and_every_feature_present() {
        let l = level2();
        assert_eq!(regions_at_level(&l.generic.regions, &l.hierarchy, 0), l.generic.regions);
        assert_eq!(l.regions.len(), l.hierarchy.vertex_counts[2]);
        for level in 1..=2 {
            let r = regions_at_level(&l.generic.regions, &l.hierarchy, level);
            let counts: Vec<(Region, usize)> =
                Region::ALL.iter().map(|&g| (g, r.iter().filter(|&&x| x == g).count())).collect();
            eprintln!("level {level}: {counts:?}");
            for (g, n) in counts {
                assert!(n > 0, "{g:?} empty at level {level}");
                // A region at least keeps its level-0 vertices.
                assert!(n >= l.generic.regions.iter().filter(|&&x| x == g).count());
            }
        }
        // Feature regions that touch at level 0 are separated by Rest at level 2.
        for [a, b] in edges(&l.hierarchy.triangles[2]) {
            let (ra, rb) = (l.regions[a as usize], l.regions[b as usize]);
            assert!(ra == rb || ra == Region::Rest || rb == Region::Rest, "{ra:?} next to {rb:?}");
        }
    }

    #[test]
    fn seam_distance_wraps_and_weight_tapers_to_zero() {
        let back = CYLINDER_PERIOD_MM / 2.0;
        assert!((cylinder_distance([back - 1.0, 0.0], [-back + 1.0, 0.0]) - 2.0).abs() < 1e-9);
        assert!((cylinder_distance([0.0, 0.0], [3.0, 4.0]) - 5.0).abs() < 1e-12);
        let (alpha, span) = (40.0, 12.0);
        for s in [0.0, span] {
            assert!((shape_weight(0.0, 50.0, alpha, s) - 1.0).abs() < 1e-12);
            assert_eq!(shape_weight(2.5 * alpha, f64::INFINITY, alpha, s), 0.0);
            // Continuous (and flat) at the far end of the taper.
            assert!(shape_weight(2.5 * alpha - 1e-3, f64::INFINITY, alpha, s) < 1e-9);
        }
        // Another feature farther than the span: zero exactly at it, and flat there.
        assert_eq!(shape_weight(15.0, 0.0, alpha, span), 0.0, "zero at a far feature");
        assert!(shape_weight(15.0, 1e-3, alpha, span) < 1e-6);
        assert_eq!(shape_weight(10.0, 0.0, alpha, 0.0), 0.0, "no span: zero at every feature");
        let far = shape_weight(10.0, 20.0, alpha, span);
        assert!((far - (-10.0f64 / alpha).exp() * taper(10.0 / 30.0)).abs() < 1e-12);
        // A nearer feature: the fade runs on over its border and ends at the span, flat.
        let border = shape_weight(5.0, 0.0, alpha, span);
        assert!(border > 0.3, "{border}");
        assert!((shape_weight(5.0, 1e-9, alpha, span) - border).abs() < 1e-9, "continuous at the border");
        assert_eq!(shape_weight(span, 0.0, alpha, span), 0.0);
        assert!(shape_weight(span - 1e-3, 0.0, alpha, span) < 1e-6);
        assert!(shape_weight(8.0, 0.0, alpha, span) < border);
    }

    /// Appendix B's nearest-vertex assignment switches abruptly between feature vertices
    /// (a crease where an edit moves them differently); the smoothed one changes little
    /// from a skin vertex to its neighbour, and each vertex's entries still sum to the
    /// nearest-vertex table's weight (so the taper and the reach are unchanged).
    #[test]
    fn the_smoothed_assignment_varies_gently_between_neighbouring_skin_vertices() {
        use std::collections::HashMap;
        let l = level2();
        let triangles = &l.hierarchy.triangles[2];
        let rows = |blend: &ShapeBlend| {
            let mut rows: HashMap<u32, Vec<(u32, f64)>> = HashMap::new();
            for e in &blend.entries {
                rows.entry(e.vertex).or_default().push((e.source, e.weight as f64));
            }
            rows
        };
        for feature in Region::FEATURES {
            let inside: Vec<usize> = (0..l.regions.len()).filter(|&i| l.regions[i] == feature).collect();
            let distance_to_feature = |j: u32| {
                inside
                    .iter()
                    .map(|&i| cylinder_distance(l.coords[j as usize], l.coords[i]))
                    .fold(f64::INFINITY, f64::min)
            };
            // The largest L1 distance between two neighbouring skin vertices' assignments
            // (each row divided by its weight), over skin edges at least 5 mm from the feature.
            let largest_change = |rows: &HashMap<u32, Vec<(u32, f64)>>| {
                let far: HashMap<u32, bool> = rows.keys().map(|&j| (j, distance_to_feature(j) >= 5.0)).collect();
                edges(triangles)
                    .iter()
                    .filter(|[a, b]| far.get(a) == Some(&true) && far.get(b) == Some(&true))
                    .map(|[a, b]| {
                        let mut change: HashMap<u32, f64> = HashMap::new();
                        for (j, sign) in [(a, 1.0), (b, -1.0)] {
                            let total: f64 = rows[j].iter().map(|e| e.1).sum();
                            for &(k, w) in &rows[j] {
                                *change.entry(k).or_default() += sign * w / total;
                            }
                        }
                        change.values().map(|v| v.abs()).sum::<f64>()
                    })
                    .fold(0.0, f64::max)
            };
            let paper = rows(&l.table(feature, ShapeBlendOptions { smoothing_rounds: 0, ..Default::default() }));
            let smoothed = rows(&l.table(feature, ShapeBlendOptions::default()));
            assert!(paper.values().all(|row| row.len() == 1));
            let mut keys: Vec<&u32> = smoothed.keys().collect();
            keys.sort_unstable();
            let mut paper_keys: Vec<&u32> = paper.keys().collect();
            paper_keys.sort_unstable();
            assert_eq!(keys, paper_keys, "{feature:?}: the smoothed table moves other vertices");
            for (j, row) in &smoothed {
                let total: f64 = row.iter().map(|e| e.1).sum();
                assert!(
                    (total - paper[j][0].1).abs() < 1e-5,
                    "{feature:?} vertex {j}: {total} against {}",
                    paper[j][0].1
                );
            }
            let (before, after) = (largest_change(&paper), largest_change(&smoothed));
            eprintln!("{feature:?}: largest change of assignment across a skin edge {before:.3} (nearest vertex), {after:.3} (smoothed)");
            assert!(before > 1.99, "the nearest vertex switches somewhere: {before}");
            assert!(after < 1.0, "{feature:?}: {after}");
        }
    }

    #[test]
    fn nose_edit_blends_into_its_surroundings_and_over_near_features_borders_only() {
        let l = level2();
        let triangles = &l.hierarchy.triangles[2];
        eprintln!("alpha = {:.2} mm, level-2 vertices {}", l.alpha, l.positions.len());
        let tables = |span: f64| -> Vec<ShapeBlend> {
            Region::FEATURES
                .iter()
                .map(|&f| l.table(f, ShapeBlendOptions { min_span: span, ..Default::default() }))
                .collect()
        };
        let blends = tables(SHAPE_MIN_SPAN_MM);
        let members =
            |f: Region| -> Vec<u32> { (0..l.regions.len() as u32).filter(|&i| l.regions[i as usize] == f).collect() };
        let distance_to = |f: Region, j: usize| {
            members(f)
                .iter()
                .map(|&i| cylinder_distance(l.coords[j], l.coords[i as usize]))
                .fold(f64::INFINITY, f64::min)
        };
        for b in &blends {
            let inside = members(b.feature);
            b.check(l.positions.len(), &inside).unwrap();
            let reach = b.zone().iter().map(|&j| distance_to(b.feature, j as usize)).fold(0.0, f64::max);
            eprintln!("{:?}: {} entries, blend zone reaches {reach:.1} mm", b.feature, b.entries.len());
            assert!(b
                .entries
                .iter()
                .all(|e| l.regions[e.vertex as usize] != b.feature && (e.source as usize) < inside.len()));
            assert!(reach < SHAPE_CUTOFF_ALPHAS * l.alpha);
            // Other features' vertices only within the span.
            for j in b.zone() {
                if l.regions[j as usize] != Region::Rest {
                    assert!(distance_to(b.feature, j as usize) < SHAPE_MIN_SPAN_MM, "{:?} moves vertex {j}", b.feature);
                }
            }
            let a = b.to_arrays();
            let back = ShapeBlend::from_arrays(b.feature, &a).unwrap();
            assert_eq!(&back, b);
            let mut bad = a.clone();
            bad.feature_vertices[0] = inside.len() as u32;
            let bad = ShapeBlend::from_arrays(b.feature, &bad).unwrap();
            assert!(bad.check(l.positions.len(), &inside).is_err());
        }
        let nose = members(Region::Nose);
        let shift = nalgebra::Vector3::new(0.0, 0.0, 2.0);
        // The nose moved back by 2 mm, blended with a table.
        let edit = |blends: &[ShapeBlend]| -> Vec<f64> {
            let mut head = l.positions.clone();
            for &v in &nose {
                head[v as usize] += shift;
            }
            blends[1].apply(&vec![shift; nose.len()], &mut head);
            assert!(head.iter().zip(&l.positions).all(|(a, b)| (a - b).xy().norm() < 1e-12), "along the edit only");
            head.iter().zip(&l.positions).map(|(a, b)| (a - b).norm()).collect()
        };
        assert_eq!(blends[1].feature, Region::Nose);
        let disp = edit(&blends);
        // Another feature moves only on its border near the nose, its landmarks there
        // with the rest of it: the eyes' border beside the nasal root, the inner corners.
        let landmarks: Vec<u32> = l
            .landmark_triangles
            .iter()
            .filter(|t| !t.iter().any(|&v| l.regions[v as usize] == Region::Nose))
            .filter(|t| t.iter().any(|&v| l.regions[v as usize] != Region::Rest))
            .flatten()
            .copied()
            .collect();
        let en_moved = landmarks.iter().map(|&v| disp[v as usize]).fold(0.0, f64::max);
        eprintln!("other features' landmark corners move up to {en_moved:.3} mm");
        assert!(en_moved > 0.2, "{en_moved}");
        for f in [Region::Eyes, Region::Mouth, Region::Chin] {
            let moved: Vec<u32> = members(f).into_iter().filter(|&v| disp[v as usize] > 0.0).collect();
            let deepest = moved.iter().map(|&v| distance_to(Region::Nose, v as usize)).fold(0.0, f64::max);
            let most = moved.iter().map(|&v| disp[v as usize]).fold(0.0, f64::max);
            eprintln!(
                "{f:?}: {} vertices moved, up to {most:.3} mm, as far as {deepest:.1} mm from the nose",
                moved.len()
            );
            assert!(deepest < SHAPE_MIN_SPAN_MM);
            if f == Region::Eyes {
                assert!(most > 0.5, "the eyes' border beside the nasal root stayed: {most}");
            }
        }
        let all_edges = edges(triangles);
        // Next to the nose: nearly the full 2 mm.
        let next: Vec<f64> = all_edges
            .iter()
            .filter_map(|&[a, b]| match (l.regions[a as usize], l.regions[b as usize]) {
                (Region::Nose, Region::Rest) => Some(disp[b as usize]),
                (Region::Rest, Region::Nose) => Some(disp[a as usize]),
                _ => None,
            })
            .collect();
        let next_mean = next.iter().sum::<f64>() / next.len() as f64;
        let next_max = next.iter().copied().fold(0.0, f64::max);
        eprintln!("rest vertices next to the nose: {} moved up to {next_max:.3} mm, mean {next_mean:.3}", next.len());
        assert!(next_max > 1.8 && next_mean > 1.5, "{next_mean}");
        // Decay with distance from the nose (mean displacement per 10 mm band).
        let mut bands = [(0.0, 0usize); 12];
        for i in (0..disp.len()).filter(|&i| l.regions[i] != Region::Nose) {
            let d = distance_to(Region::Nose, i);
            let band = ((d / 10.0) as usize).min(bands.len() - 1);
            bands[band].0 += disp[i];
            bands[band].1 += 1;
            if d >= SHAPE_CUTOFF_ALPHAS * l.alpha {
                assert_eq!(disp[i], 0.0);
            }
        }
        let means: Vec<f64> = bands.iter().map(|(s, n)| if *n > 0 { s / *n as f64 } else { 0.0 }).collect();
        eprintln!(
            "mean displacement per 10 mm band: {:?}",
            means.iter().map(|m| (m * 1000.0).round() / 1000.0).collect::<Vec<_>>()
        );
        assert!(means.windows(2).all(|w| w[1] <= w[0] + 1e-9), "{means:?}");
        assert!(means[0] > 1.0 && *means.last().unwrap() < 1e-3);
        // The steepest slope of the blended displacement (mm per mm of the image plane),
        // against the unblended edit's 2 mm step at the nose boundary (Fig. 12 a) and the
        // blend that stops at every other feature, which must absorb the 2 mm within the
        // ~5 mm between the nasal root and the eyes.
        let steepest = |d: &[f64]| {
            all_edges
                .iter()
                .map(|&[a, b]| {
                    (d[a as usize] - d[b as usize]).abs()
                        / cylinder_distance(l.coords[a as usize], l.coords[b as usize]).max(1e-6)
                })
                .fold(0.0, f64::max)
        };
        let stopped = edit(&tables(0.0));
        let (slope, stopped_slope) = (steepest(&disp), steepest(&stopped));
        // Away from other features' landmarks (the glabella, above the nasal root) and next
        // to them (the inner corners of the eyes).
        let near_landmark =
            |v: u32| landmarks.iter().any(|&h| cylinder_distance(l.coords[v as usize], l.coords[h as usize]) < 6.0);
        let steepest_where = |d: &[f64], near: bool| {
            all_edges
                .iter()
                .filter(|&&[a, b]| (near_landmark(a) || near_landmark(b)) == near)
                .map(|&[a, b]| {
                    (d[a as usize] - d[b as usize]).abs()
                        / cylinder_distance(l.coords[a as usize], l.coords[b as usize]).max(1e-6)
                })
                .fold(0.0, f64::max)
        };
        eprintln!(
            "steepest slope away from other features' landmarks {:.3} (stopped: {:.3}), near them {:.3} (stopped: {:.3})",
            steepest_where(&disp, false),
            steepest_where(&stopped, false),
            steepest_where(&disp, true),
            steepest_where(&stopped, true)
        );
        let jump =
            |d: &[f64]| all_edges.iter().map(|&[a, b]| (d[a as usize] - d[b as usize]).abs()).fold(0.0, f64::max);
        eprintln!(
            "steepest slope {slope:.3} mm/mm (stopped at every feature: {stopped_slope:.3}); largest step across an edge {:.3} mm",
            jump(&disp)
        );
        assert!(jump(&disp) < 1.0, "{}", jump(&disp));
        // The change fades at about half the slope of stopping at the feature, and no
        // steeper next to another feature's landmarks than away from them: a landmark held
        // still there was a pin in moving skin (0.47 against 0.24 until 0.9.0).
        assert!(steepest_where(&disp, false) < 0.6 * steepest_where(&stopped, false));
        assert!(steepest_where(&disp, true) <= 1.1 * steepest_where(&disp, false));
        assert!(slope <= 0.6 * stopped_slope, "{slope} against {stopped_slope}");
    }

    /// Blends add (eq. 11): each reads its own feature's displacement, so two features
    /// placed in either order give the same head, and the nose's blend over the eyes'
    /// border adds to the eyes' own change there.
    #[test]
    fn blends_of_two_edited_features_add_in_either_order() {
        let l = level2();
        let blend = |f| l.table(f, ShapeBlendOptions::default());
        let (nose, eyes) = (blend(Region::Nose), blend(Region::Eyes));
        let members =
            |f: Region| -> Vec<u32> { (0..l.regions.len() as u32).filter(|&i| l.regions[i as usize] == f).collect() };
        let own = |f: Region, v: nalgebra::Vector3<f64>| -> Vec<nalgebra::Vector3<f64>> {
            members(f).iter().map(|&i| v * (1.0 + l.coords[i as usize][1] / 100.0)).collect()
        };
        let place = |head: &mut Vec<Point3<f64>>, b: &ShapeBlend, d: &[nalgebra::Vector3<f64>]| {
            for (&v, d) in members(b.feature).iter().zip(d) {
                head[v as usize] += d;
            }
            b.apply(d, head);
        };
        let (dn, de) = (
            own(Region::Nose, nalgebra::Vector3::new(0.0, 0.0, -3.0)),
            own(Region::Eyes, nalgebra::Vector3::new(1.0, 0.5, 0.0)),
        );
        let (mut a, mut b) = (l.positions.clone(), l.positions.clone());
        place(&mut a, &nose, &dn);
        place(&mut a, &eyes, &de);
        place(&mut b, &eyes, &de);
        place(&mut b, &nose, &dn);
        let worst = a.iter().zip(&b).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max);
        assert!(worst < 1e-12, "{worst}");
        // An eyes vertex on the border beside the nasal root carries both changes.
        let shared = eyes_border_beside(&l, &nose);
        let q = members(Region::Eyes).binary_search(&shared).unwrap();
        let moved = a[shared as usize] - l.positions[shared as usize];
        assert!((moved.x - de[q].x).abs() < 1e-12 && moved.z < -0.5, "{moved:?}");
    }

    /// The eyes vertex the nose's blend moves most.
    fn eyes_border_beside(l: &Level2, nose: &ShapeBlend) -> u32 {
        let mut weight = vec![0.0f64; l.regions.len()];
        for e in &nose.entries {
            weight[e.vertex as usize] += e.weight as f64;
        }
        (0..l.regions.len() as u32)
            .filter(|&j| l.regions[j as usize] == Region::Eyes)
            .max_by(|&a, &b| weight[a as usize].total_cmp(&weight[b as usize]))
            .unwrap()
    }

    #[test]
    fn ring_profile_runs_from_one_to_zero_and_the_weights_telescope() {
        let (n, kappa) = (TEXTURE_RINGS, TEXTURE_KAPPA);
        assert!((ring_profile(0.0, n, kappa) - 1.0).abs() < 1e-12);
        assert!(ring_profile(n as f64, n, kappa).abs() < 1e-12);
        let mut product = 1.0;
        for j in 1..=n {
            product *= ring_weight(j, n, kappa);
            assert!((product - ring_profile(j as f64, n, kappa)).abs() < 1e-12, "ring {j}");
            assert!(ring_profile(j as f64, n, kappa) < ring_profile(j as f64 - 1.0, n, kappa));
        }
    }

    /// A 40 × 24 all-`Rest` image with a nose block touching column 0 and an eyes block
    /// eight columns to its right.
    fn toy_image() -> (Vec<Option<Region>>, usize, usize) {
        let (w, h) = (40, 24);
        let mut r = vec![Some(Region::Rest); w * h];
        for row in 9..=13 {
            for col in 0..=2 {
                r[row * w + col] = Some(Region::Nose);
            }
            for col in 11..=13 {
                r[row * w + col] = Some(Region::Eyes);
            }
        }
        r[0] = None;
        (r, w, h)
    }

    #[test]
    fn constant_change_decays_ring_by_ring_across_the_seam_and_spares_other_regions() {
        let (regions, w, h) = toy_image();
        let (n, kappa) = (TEXTURE_RINGS, TEXTURE_KAPPA);
        let nose = TextureBlend::new(Region::Nose, &regions, w, h, n, kappa);
        let eyes = TextureBlend::new(Region::Eyes, &regions, w, h, n, kappa);
        // P⁰ of a 3 × 5 block: all but the one interior column's three middle pixels.
        assert_eq!(nose.ring_len(0), 12);
        // The u wrap: the first ring reaches column 39.
        assert!(nose.ring(1).iter().any(|&p| p as usize % w == w - 1));
        assert!(nose.ring(3).iter().any(|&p| p as usize % w == w - 3));
        // Rings never enter their own region nor uncovered pixels.
        for (b, own) in [(&nose, Region::Nose), (&eyes, Region::Eyes)] {
            for &p in &b.pixels[b.ring_starts[1] as usize..] {
                assert!(regions[p as usize].is_some_and(|r| r != own));
            }
        }
        let mut delta = vec![[0.0f32; 3]; w * h];
        for (d, r) in delta.iter_mut().zip(&regions) {
            if *r == Some(Region::Nose) {
                *d = [30.0, 30.0, 30.0];
            }
        }
        let mut single = delta.clone();
        nose.apply(&mut single);
        for j in 1..=n {
            let want = 30.0 * ring_profile(j as f64, n, kappa) as f32;
            for &p in nose.ring(j) {
                for c in single[p as usize] {
                    assert!((c - want).abs() < 1e-3, "ring {j}: {c} vs {want}");
                }
            }
        }
        assert!(nose.ring(n).iter().all(|&p| single[p as usize] == [0.0; 3]));
        let mut both = delta.clone();
        let region_pixels =
            |f: Region| -> Vec<u32> { (0..w * h).filter(|&p| regions[p] == Some(f)).map(|p| p as u32).collect() };
        let (nose_px, eyes_px) = (region_pixels(Region::Nose), region_pixels(Region::Eyes));
        let pair = TextureBlends::new(vec![nose.clone(), eyes.clone()], &[&nose_px, &eyes_px]).unwrap();
        pair.apply(&[true, true], &mut both);
        for p in 0..w * h {
            match regions[p] {
                Some(Region::Eyes) => assert_eq!(both[p], [0.0; 3], "eyes pixel {p} changed"),
                Some(Region::Nose) => assert_eq!(both[p], [30.0; 3]),
                _ => assert!(both[p][0] >= 0.0 && both[p][0] <= 30.0),
            }
            // Outside the eyes' region and rings the combination is eq. 12 itself.
            if !eyes.pixels.contains(&(p as u32)) && regions[p] != Some(Region::Eyes) {
                assert_eq!(both[p], single[p]);
            }
        }
        // A slot table left dirty by a call that unwound (every entry pointing somewhere)
        // gives the same blend as a clean one.
        let propagated: Vec<Vec<[f32; 3]>> = [&nose, &eyes].iter().map(|b| b.propagate(&delta)).collect();
        let mut dirty_slots: Vec<u32> = (0..w * h).map(|p| (p % 7) as u32).collect();
        let mut dirty = delta.clone();
        pair.blend_overlaps(&[0, 1], &propagated, &mut dirty_slots, &mut dirty);
        let mut clean = delta.clone();
        pair.blend_overlaps(&[0, 1], &propagated, &mut vec![u32::MAX; w * h], &mut clean);
        assert_eq!(dirty, clean);
        assert!(dirty != delta, "the overlaps were blended");
        // Next to the edited-but-unchanged eyes block the nose's change is pulled down to
        // well under half of what eq. 12 alone leaves there (30 · f(8)).
        let beside_eyes = 12 * w + 10;
        assert!(
            both[beside_eyes][0] < 0.5 * single[beside_eyes][0] && single[beside_eyes][0] > 2.0,
            "{:?} {:?}",
            both[beside_eyes],
            single[beside_eyes]
        );
        let back = {
            let a = nose.to_arrays();
            TextureBlend::from_arrays(
                Region::Nose,
                w,
                h,
                n,
                kappa,
                &a.pixels,
                &a.ring_starts,
                &a.neighbor_starts,
                &a.neighbors,
                &a.factors,
            )
            .unwrap()
        };
        assert_eq!(back, nose);
        let mut bad = nose.to_arrays();
        bad.neighbors[0] = bad.pixels.len() as u32;
        assert!(TextureBlend::from_arrays(
            Region::Nose,
            w,
            h,
            n,
            kappa,
            &bad.pixels,
            &bad.ring_starts,
            &bad.neighbor_starts,
            &bad.neighbors,
            &bad.factors
        )
        .is_err());
    }

    /// The generic model's cylindrical texture: its pixel regions, the four features'
    /// blends and each feature's region pixels.
    struct GenericTexture {
        regions: Vec<Option<Region>>,
        width: usize,
        height: usize,
        blends: Vec<TextureBlend>,
        region_pixels: Vec<Vec<u32>>,
    }

    fn generic_texture() -> GenericTexture {
        let l = level2();
        let map = CylindricalMap::new(&l.generic.mesh, &l.hierarchy, 2);
        let regions = pixel_regions(&map, &l.hierarchy.triangles[2], &l.regions);
        let (w, h) = (map.grid.columns, map.grid.rows);
        let blends = Region::FEATURES
            .iter()
            .map(|&f| TextureBlend::new(f, &regions, w, h, TEXTURE_RINGS, TEXTURE_KAPPA))
            .collect();
        let region_pixels = Region::FEATURES
            .iter()
            .map(|&f| (0..w * h).filter(|&p| regions[p] == Some(f)).map(|p| p as u32).collect())
            .collect();
        GenericTexture { regions, width: w, height: h, blends, region_pixels }
    }

    #[test]
    fn texture_blend_on_the_generic_cylindrical_texture() {
        let GenericTexture { regions, width: w, height: h, blends, region_pixels } = generic_texture();
        let (n, kappa) = (TEXTURE_RINGS, TEXTURE_KAPPA);
        let mut ring_count = vec![0u8; w * h];
        for b in &blends {
            let region = regions.iter().filter(|&&r| r == Some(b.feature)).count();
            let counts: Vec<usize> = (0..=n).map(|j| b.ring_len(j)).collect();
            eprintln!("{:?}: {region} region pixels, P0..P{n} = {counts:?}", b.feature);
            assert!(region > 0 && counts.iter().all(|&c| c > 0));
            for &p in &b.pixels[b.ring_starts[1] as usize..] {
                ring_count[p as usize] += 1;
            }
        }
        let overlap = ring_count.iter().filter(|&&c| c > 1).count();
        eprintln!("ring pixels in two or more features' rings: {overlap}");
        assert!(overlap > 0, "Fig. 15's green zones");
        let nose = &blends[1];
        let mut delta = vec![[0.0f32; 3]; w * h];
        for (d, r) in delta.iter_mut().zip(&regions) {
            if *r == Some(Region::Nose) {
                *d = [30.0, 30.0, 30.0];
            }
        }
        let mut single = delta.clone();
        nose.apply(&mut single);
        let kept: Vec<&[u32]> = region_pixels.iter().map(Vec::as_slice).collect();
        let all = TextureBlends::new(blends.clone(), &kept).unwrap();
        all.apply(&[true; 4], &mut delta);
        for (p, r) in regions.iter().enumerate() {
            if matches!(r, Some(Region::Eyes | Region::Mouth | Region::Chin) | None) {
                assert_eq!(delta[p], [0.0; 3], "pixel {p} of {r:?} changed");
            }
        }
        for j in 1..=n {
            let want = 30.0 * ring_profile(j as f64, n, kappa) as f32;
            for &p in nose
                .ring(j)
                .iter()
                .filter(|&&p| ring_count[p as usize] == 1 && regions[p as usize] == Some(Region::Rest))
            {
                assert!((delta[p as usize][0] - want).abs() < 1e-3 && delta[p as usize] == single[p as usize]);
            }
        }
        // Largest change between 8-neighbours outside the nose region (the unblended
        // paste would step by 30 at the region's edge).
        let mut step = 0.0f32;
        for p in 0..w * h {
            if regions[p] != Some(Region::Rest) {
                continue;
            }
            for q in neighbours8(p, w, h) {
                if regions[q].is_some() {
                    step = step.max((delta[p][0] - delta[q][0]).abs());
                }
            }
        }
        eprintln!("largest colour step between neighbouring pixels at or outside the nose: {step:.2} (of 30)");
        assert!(step < 10.0, "{step}");
    }

    /// Appendix C's combination the plain way, every ring pixel of every edited feature
    /// gathered, the single ones given eq. 12's value, the overlaps averaged, and every
    /// edited region put back as it was.
    fn texture_blend_reference(
        blends: &[TextureBlend],
        regions: &[Vec<u32>],
        edited: &[bool],
        delta: &[[f32; 3]],
    ) -> Vec<[f32; 3]> {
        let mut gathered: std::collections::BTreeMap<u32, Vec<(f64, f64, [f32; 3])>> = Default::default();
        for (b, _) in blends.iter().zip(edited).filter(|(_, &e)| e) {
            let values = b.propagate(delta);
            for j in 1..=b.rings {
                let (f, omega) = (ring_profile(j as f64, b.rings, b.kappa), 1.0 / j as f64 - 1.0 / b.rings as f64);
                let (start, end) = (b.ring_starts[j] as usize, b.ring_starts[j + 1] as usize);
                for (&p, &v) in b.pixels[start..end].iter().zip(&values[start..end]) {
                    gathered.entry(p).or_default().push((f, omega, v));
                }
            }
        }
        let mut out = delta.to_vec();
        for (p, parts) in gathered {
            out[p as usize] = match parts[..] {
                [(_, _, v)] => v,
                _ => {
                    let amplitude = 1.0 - parts.iter().fold(1.0, |keep, &(f, _, _)| keep * (1.0 - f));
                    let counted: Vec<_> = parts.iter().filter(|(f, omega, _)| *f > 0.0 && *omega > 0.0).collect();
                    let weight: f64 = counted.iter().fold(0.0, |sum, (_, omega, _)| sum + omega);
                    let mut weighted = [0.0f64; 3];
                    for (f, omega, v) in counted {
                        for c in 0..3 {
                            weighted[c] += omega * v[c] as f64 / f;
                        }
                    }
                    if weight > 0.0 {
                        weighted.map(|w| (amplitude * w / weight) as f32)
                    } else {
                        [0.0; 3]
                    }
                }
            };
        }
        for (region, _) in regions.iter().zip(edited).filter(|(_, &e)| e) {
            for &p in region {
                out[p as usize] = delta[p as usize];
            }
        }
        out
    }

    #[test]
    fn texture_blends_match_the_plain_combination_for_every_set_of_edited_features() {
        let GenericTexture { regions, width: w, height: h, blends, region_pixels } = generic_texture();
        let kept: Vec<&[u32]> = region_pixels.iter().map(Vec::as_slice).collect();
        let together = TextureBlends::new(blends.clone(), &kept).unwrap();
        let in_rings: Vec<Vec<bool>> = blends
            .iter()
            .map(|b| {
                let mut map = vec![false; w * h];
                for &p in &b.pixels[b.ring_starts[1] as usize..] {
                    map[p as usize] = true;
                }
                map
            })
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for subset in 1..16u32 {
            let edited: Vec<bool> = (0..4).map(|g| subset & (1 << g) != 0).collect();
            // Each edited region gets its own smooth change plus noise, as a texture edit does.
            let mut delta = vec![[0.0f32; 3]; w * h];
            for (g, region) in region_pixels.iter().enumerate().filter(|(g, _)| edited[*g]) {
                let base: [f32; 3] = std::array::from_fn(|_| rng.gen_range(-40.0..40.0));
                for &p in region {
                    let wave = ((p as usize % w) as f32 * 0.05 + g as f32).sin() * 10.0;
                    delta[p as usize] = base.map(|b| b + wave + rng.gen_range(-3.0..3.0));
                }
            }
            let want = texture_blend_reference(&blends, &region_pixels, &edited, &delta);
            let mut got = delta.clone();
            together.apply(&edited, &mut got);
            assert!(got == want, "edited {edited:?}: the blend differs from the plain combination");
            assert!(got != delta, "edited {edited:?}: nothing was blended");
            // The overlap arithmetic ran: the nose's rings meet the eyes' and the mouth's.
            let held_by_two = (0..w * h)
                .filter(|&p| {
                    let rings = (0..4).filter(|&g| edited[g] && in_rings[g][p]).count();
                    rings >= 2 && !(0..4).any(|g| edited[g] && regions[p] == Some(Region::FEATURES[g]))
                })
                .count();
            if edited[1] && (edited[0] || edited[2]) {
                assert!(held_by_two > 0, "edited {edited:?}: no overlap to blend");
            }
        }
        let mut repeated = blends.clone();
        let last = repeated[1].pixels.len() - 1;
        repeated[1].pixels[last] = repeated[1].pixels[last - 1];
        assert!(TextureBlends::new(repeated, &kept).is_err(), "a ring pixel listed twice is refused");
    }
}
