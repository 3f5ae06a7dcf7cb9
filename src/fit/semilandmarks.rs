//! Sliding semilandmarks for the featureless cap (an improvement on §5.1).
//!
//! The paper's 86 feature points all lie on the face, so nothing tells the global warp
//! where a point on the back or top of the head belongs: on a smooth bathing cap every
//! tangential placement fits the surface equally well, and the closest-point step of §5.2
//! keeps whatever sliding the warp left. Geometric morphometrics has a standard answer
//! for curves and surfaces without landmarks (Bookstein 1997, "Landmark methods for forms
//! without landmarks"; Gunz, Mitteroecker & Bookstein 2005): semilandmarks, points that
//! may slide along the surface to where the thin-plate deformation from the reference
//! bends least. Here the reference is the generic head, the fixed landmarks are the 86
//! feature points, and the semilandmarks are generic vertices spread over the cap and the
//! neck. Each step minimizes the bending energy over moves in the scan's tangent planes
//! (a linear solve), then puts the points back on the scan, halving the step until the
//! energy goes down; 15–20 steps converge. The tangent planes come from the scan's
//! interpolated vertex normals: with the triangles' own normals, a point landing on an
//! edge would take either plane, and a rigidly moved copy of a scan fitted millimetres
//! apart. A semilandmark over a hole in the scan has no surface to keep to and moves
//! freely. The generic's neck border is a set of curve semilandmarks: they move along
//! the scan's lower edge (`EdgeCurve`) in the same solve, one direction each.
//!
//! An affine change of the whole head (wider, deeper, longer) costs no bending energy, so
//! it is recovered exactly wherever the surface allows; the radial anchors the warp used
//! before recover only a scaling about one centre.

use anyhow::{bail, Result};
use nalgebra::{DMatrix, DVector, Point3, Vector3};

use super::surface::{EdgeCurve, ScanSurface, SurfacePoint};

/// At most this many tangent-plane steps; sliding usually converges (`CONVERGED_MM`) in
/// 15–20.
const SLIDING_STEPS: usize = 30;

/// A point whose tangent-plane move ends farther than this (mm) from the scan stays where
/// it was: the tangent plane was a poor guide there (a fold, an ear).
const MAX_STEP_MM: f64 = 10.0;

/// Sliding stops once no semilandmark moves more than this (mm) in a step.
const CONVERGED_MM: f64 = 0.01;

/// The semilandmark configuration of the generic model: which vertices slide, and the
/// rows of the reference's bending-energy matrix that the sliding needs.
#[derive(Debug, Clone)]
pub struct Semilandmarks {
    /// Generic vertex indices of the semilandmarks: those that slide on the surface,
    /// then (from `edge_start` on) those that slide along the scan's lower edge.
    pub vertices: Vec<u32>,
    /// Index in `vertices` of the first edge semilandmark.
    pub edge_start: usize,
    /// Number of fixed landmarks that precede the semilandmarks in the configuration.
    fixed: usize,
    /// The semilandmark rows (S × (fixed + S)) of the bending-energy matrix B: minus the
    /// upper-left block of the inverse of the 3-D thin-plate system L = [[U, P], [Pᵀ, 0]]
    /// with U(r) = r (the biharmonic kernel in 3-D), on the reference configuration.
    bending_rows: DMatrix<f64>,
}

impl Semilandmarks {
    /// Picks `count` semilandmarks among `candidates` (generic vertex indices) by farthest
    /// point sampling from the fixed landmarks, so they spread evenly over the cap, and
    /// precomputes the bending energy of the reference configuration.
    ///
    /// `edge` are the generic vertices of the neck border: curve semilandmarks that slide
    /// along the scan's lower edge (Gunz et al. 2005 slide curve semilandmarks along the
    /// curve's tangent as surface ones slide in the tangent plane).
    pub fn new(
        fixed: &[Point3<f64>],
        positions: &[Point3<f64>],
        candidates: &[u32],
        count: usize,
        edge: &[u32],
    ) -> Result<Self> {
        let candidates: Vec<u32> = candidates.iter().copied().filter(|v| !edge.contains(v)).collect();
        let mut vertices = farthest_points(positions, &candidates, fixed, count);
        let edge_start = vertices.len();
        vertices.extend(edge);
        let mut reference = fixed.to_vec();
        reference.extend(vertices.iter().map(|&v| positions[v as usize]));
        let n = reference.len();
        let mut l = DMatrix::zeros(n + 4, n + 4);
        for i in 0..n {
            for j in 0..n {
                l[(i, j)] = (reference[i] - reference[j]).norm();
            }
            l[(i, n)] = 1.0;
            l[(n, i)] = 1.0;
            for d in 0..3 {
                l[(i, n + 1 + d)] = reference[i][d];
                l[(n + 1 + d, i)] = reference[i][d];
            }
        }
        let Some(inverse) = l.lu().try_inverse() else {
            bail!("the semilandmark reference configuration is degenerate (coincident or coplanar points)");
        };
        // U(r) = r is conditionally negative definite, so the block is negative
        // semidefinite; its negation is the (positive) bending energy.
        let bending_rows = -inverse.view((fixed.len(), 0), (vertices.len(), n)).into_owned();
        Ok(Semilandmarks { vertices, edge_start, fixed: fixed.len(), bending_rows })
    }

    /// The part of the bending energy Σ_d yᵈᵀ B yᵈ that depends on the semilandmarks:
    /// 2 y_sᵀ B_sf y_f + y_sᵀ B_ss y_s.
    fn energy(&self, fixed_targets: &[Point3<f64>], semis: &[Point3<f64>]) -> f64 {
        semis
            .iter()
            .enumerate()
            .map(|(a, y)| {
                let row = self.bending_rows.row(a);
                let to_fixed =
                    fixed_targets.iter().enumerate().fold(Vector3::zeros(), |acc, (f, p)| acc + p.coords * row[f]);
                let to_semis =
                    semis.iter().enumerate().fold(Vector3::zeros(), |acc, (b, p)| acc + p.coords * row[self.fixed + b]);
                y.coords.dot(&(2.0 * to_fixed + to_semis))
            })
            .sum()
    }

    /// Slides the semilandmarks from `start` (one per semilandmark) towards the least
    /// bending of the deformation that takes the reference onto `fixed_targets` and the
    /// semilandmarks: on `surface` in its tangent planes, along `edge` in its direction,
    /// or, over a hole, freely in 3-D (so that it follows the others instead of pinning
    /// them). Returns where each semilandmark ends.
    pub fn slide(
        &self,
        fixed_targets: &[Point3<f64>],
        start: &[Slide],
        surface: &ScanSurface,
        edge: Option<&EdgeCurve>,
    ) -> Vec<Slide> {
        let s = self.vertices.len();
        assert_eq!(fixed_targets.len(), self.fixed, "one target per fixed landmark");
        assert_eq!(start.len(), s, "one start per semilandmark");
        let mut state: Vec<Slide> = start.to_vec();
        for _ in 0..SLIDING_STEPS {
            let position: Vec<Point3<f64>> = state.iter().map(Slide::position).collect();
            let mut config: Vec<Vector3<f64>> = fixed_targets.iter().map(|p| p.coords).collect();
            config.extend(position.iter().map(|p| p.coords));
            // Directions each semilandmark may move in.
            let directions: Vec<Vec<Vector3<f64>>> = state
                .iter()
                .map(|p| match (p, edge) {
                    (Slide::Surface(p), _) => tangent_basis(&surface.smooth_normal(p)).to_vec(),
                    (Slide::Edge(p), Some(edge)) => vec![edge.tangent(p)],
                    _ => vec![Vector3::x(), Vector3::y(), Vector3::z()],
                })
                .collect();
            let offsets: Vec<usize> = directions
                .iter()
                .scan(0, |acc, d| {
                    let at = *acc;
                    *acc += d.len();
                    Some(at)
                })
                .collect();
            let unknowns = offsets[s - 1] + directions[s - 1].len();
            // Energy Σ_d yᵈᵀ B yᵈ over y = y₀ + T u, the semilandmarks moving by T u:
            // minimized by (Tᵀ B T) u = −Tᵀ B y₀.
            let mut h = DMatrix::zeros(unknowns, unknowns);
            let mut rhs = DVector::zeros(unknowns);
            for a in 0..s {
                let row = self.bending_rows.row(a);
                for b in 0..s {
                    let w = row[self.fixed + b];
                    for (p, da) in directions[a].iter().enumerate() {
                        for (q, db) in directions[b].iter().enumerate() {
                            h[(offsets[a] + p, offsets[b] + q)] = w * da.dot(db);
                        }
                    }
                }
                let pull = config.iter().zip(row.iter()).fold(Vector3::zeros(), |acc, (y, w)| acc + y * *w);
                for (p, da) in directions[a].iter().enumerate() {
                    rhs[offsets[a] + p] = -da.dot(&pull);
                }
            }
            let Some(u) = h.clone().cholesky().map(|c| c.solve(&rhs)).or_else(|| h.lu().solve(&rhs)) else { break };
            // The step is optimal in the tangent planes; back on the curved scan it may
            // overshoot, so halve it until the bending energy goes down.
            let before = self.energy(fixed_targets, &position);
            let mut scale = 1.0;
            let mut accepted = None;
            for _ in 0..8 {
                let trial: Vec<Slide> = (0..s)
                    .map(|k| {
                        let step = directions[k]
                            .iter()
                            .enumerate()
                            .fold(Vector3::zeros(), |acc, (p, d)| acc + d * (scale * u[offsets[k] + p]));
                        let moved = position[k] + step;
                        let landed = match (state[k], edge) {
                            (Slide::Free(_), _) => Some(Slide::Free(moved)),
                            (Slide::Surface(_), _) => {
                                Some(surface.closest(&moved)).filter(|q| !q.on_border).map(Slide::Surface)
                            }
                            (Slide::Edge(_), Some(edge)) => Some(Slide::Edge(edge.closest(&moved))),
                            (Slide::Edge(_), None) => Some(Slide::Free(moved)),
                        };
                        // A landing far from the move means the tangent was a poor guide
                        // there (a fold, an ear): stay.
                        landed.filter(|l| (l.position() - moved).norm() <= MAX_STEP_MM).unwrap_or(state[k])
                    })
                    .collect();
                let trial_positions: Vec<Point3<f64>> = trial.iter().map(Slide::position).collect();
                if self.energy(fixed_targets, &trial_positions) < before {
                    accepted = Some((trial, trial_positions));
                    break;
                }
                scale *= 0.5;
            }
            let Some((next, next_positions)) = accepted else { break };
            let moved = next_positions.iter().zip(&position).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
            state = next;
            if moved < CONVERGED_MM {
                break;
            }
        }
        state
    }
}

/// Where a semilandmark is and what it slides on.
#[derive(Debug, Clone, Copy)]
pub enum Slide {
    /// On the scan surface, in its tangent plane.
    Surface(SurfacePoint),
    /// On the scan's lower edge, along it.
    Edge(Point3<f64>),
    /// Over a hole in the scan: free in 3-D.
    Free(Point3<f64>),
}

impl Slide {
    pub fn position(&self) -> Point3<f64> {
        match self {
            Slide::Surface(p) => p.position,
            Slide::Edge(p) | Slide::Free(p) => *p,
        }
    }
}

/// Two unit vectors spanning the plane normal to `n`.
fn tangent_basis(n: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let t1 = n.cross(&helper).normalize();
    [t1, n.cross(&t1)]
}

/// `count` of `candidates`, each the farthest (Euclidean) from the seeds and those chosen
/// before it; ties go to the lower index, so the choice is deterministic.
fn farthest_points(positions: &[Point3<f64>], candidates: &[u32], seeds: &[Point3<f64>], count: usize) -> Vec<u32> {
    let mut distance: Vec<f64> = candidates
        .iter()
        .map(|&v| seeds.iter().map(|s| (positions[v as usize] - s).norm()).fold(f64::INFINITY, f64::min))
        .collect();
    let mut chosen = Vec::with_capacity(count.min(candidates.len()));
    for _ in 0..count.min(candidates.len()) {
        let (best, _) =
            distance
                .iter()
                .enumerate()
                .fold((0, f64::NEG_INFINITY), |(bi, bd), (i, &d)| if d > bd { (i, d) } else { (bi, bd) });
        let v = candidates[best];
        chosen.push(v);
        for (d, &c) in distance.iter_mut().zip(candidates) {
            *d = d.min((positions[c as usize] - positions[v as usize]).norm());
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;

    /// A UV sphere of radius `r` (mm), outward triangles.
    fn sphere(r: f64, rings: usize, segments: usize) -> Mesh {
        let mut positions = vec![Point3::new(0.0, r, 0.0)];
        for i in 1..rings {
            let theta = std::f64::consts::PI * i as f64 / rings as f64;
            for j in 0..segments {
                let phi = 2.0 * std::f64::consts::PI * j as f64 / segments as f64;
                positions.push(Point3::new(r * theta.sin() * phi.sin(), r * theta.cos(), r * theta.sin() * phi.cos()));
            }
        }
        positions.push(Point3::new(0.0, -r, 0.0));
        let last = positions.len() as u32 - 1;
        let at = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
        let mut triangles = Vec::new();
        for j in 0..segments {
            triangles.push([0, at(1, j), at(1, j + 1)]);
            triangles.push([last, at(rings - 1, j + 1), at(rings - 1, j)]);
        }
        for i in 1..rings - 1 {
            for j in 0..segments {
                triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        Mesh::new(positions, triangles)
    }

    /// An affine change costs no bending energy, so semilandmarks started off their true
    /// places on a stretched sphere slide back to the stretched reference points.
    #[test]
    fn semilandmarks_slide_back_to_an_affine_correspondence() {
        let reference = sphere(100.0, 40, 80);
        let stretch = |p: &Point3<f64>| Point3::new(1.12 * p.x, 0.93 * p.y + 4.0, 1.05 * p.z - 0.1 * p.y);
        let mut target = reference.clone();
        target.positions = reference.positions.iter().map(stretch).collect();
        let surface = ScanSurface::new(&target).unwrap();
        // Fixed landmarks on the front (+z) half, semilandmarks on the back, like a face and a cap.
        let front: Vec<u32> =
            (0..reference.vertex_count() as u32).filter(|&v| reference.positions[v as usize].z > 40.0).collect();
        let fixed: Vec<Point3<f64>> = front.iter().step_by(7).map(|&v| reference.positions[v as usize]).collect();
        let back: Vec<u32> =
            (0..reference.vertex_count() as u32).filter(|&v| reference.positions[v as usize].z < -30.0).collect();
        let semis = Semilandmarks::new(&fixed, &reference.positions, &back, 40, &[]).unwrap();
        let truth: Vec<Point3<f64>> =
            semis.vertices.iter().map(|&v| stretch(&reference.positions[v as usize])).collect();
        // Start each one displaced along the surface by several mm.
        let start: Vec<Slide> =
            truth.iter().map(|p| Slide::Surface(surface.closest(&(p + Vector3::new(6.0, -5.0, 0.0))))).collect();
        let start_error: f64 =
            start.iter().zip(&truth).map(|(s, t)| (s.position() - t).norm()).sum::<f64>() / truth.len() as f64;
        let fixed_targets: Vec<Point3<f64>> = fixed.iter().map(stretch).collect();
        let slid = semis.slide(&fixed_targets, &start, &surface, None);
        let error: f64 =
            slid.iter().zip(&truth).map(|(s, t)| (s.position() - t).norm()).sum::<f64>() / truth.len() as f64;
        assert!(start_error > 4.0, "the start is off by {start_error} mm");
        assert!(error < 0.1 * start_error, "slid to {error} mm from {start_error} mm");
    }

    /// The same on a sphere open at the bottom: semilandmarks on its rim, started a few
    /// millimetres round the scan's lower edge, slide back along it to the stretched rim.
    #[test]
    fn edge_semilandmarks_slide_along_the_lower_edge_to_an_affine_correspondence() {
        let mut reference = sphere(100.0, 40, 80);
        reference.triangles.retain(|t| t.iter().all(|&v| reference.positions[v as usize].y > -75.0));
        let stretch = |p: &Point3<f64>| Point3::new(1.12 * p.x, 0.93 * p.y + 4.0, 1.05 * p.z - 0.1 * p.y);
        let mut target = reference.clone();
        target.positions = reference.positions.iter().map(stretch).collect();
        let surface = ScanSurface::new(&target).unwrap();
        let edge = surface.lower_edge().unwrap();
        let rim = crate::mesh::boundary_vertices(&reference.triangles);
        assert_eq!(rim.len(), 80);
        let rim: Vec<u32> = rim.into_iter().step_by(4).collect();
        let at = |v: &u32| reference.positions[*v as usize];
        let fixed: Vec<Point3<f64>> = (0..reference.vertex_count() as u32)
            .map(|v| at(&v))
            .filter(|p| p.z > 40.0 && p.y > -60.0)
            .step_by(7)
            .collect();
        let back: Vec<u32> = (0..reference.vertex_count() as u32)
            .filter(|v| at(v).z < -30.0 && at(v).y > -60.0 && reference.triangles.iter().any(|t| t.contains(v)))
            .collect();
        let semis = Semilandmarks::new(&fixed, &reference.positions, &back, 30, &rim).unwrap();
        assert_eq!(semis.vertices.len() - semis.edge_start, rim.len());
        let truth: Vec<Point3<f64>> = semis.vertices.iter().map(|v| stretch(&at(v))).collect();
        // Each rim point starts 8° round the vertical axis from its true place.
        let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 8f64.to_radians());
        let start: Vec<Slide> = truth
            .iter()
            .enumerate()
            .map(|(k, p)| {
                if k >= semis.edge_start {
                    Slide::Edge(edge.closest(&(turn * p)))
                } else {
                    Slide::Surface(surface.closest(p))
                }
            })
            .collect();
        let rim_error = |slides: &[Slide]| {
            let errors: Vec<f64> =
                (semis.edge_start..truth.len()).map(|k| (slides[k].position() - truth[k]).norm()).collect();
            errors.iter().sum::<f64>() / errors.len() as f64
        };
        let fixed_targets: Vec<Point3<f64>> = fixed.iter().map(stretch).collect();
        let slid = semis.slide(&fixed_targets, &start, &surface, Some(&edge));
        let (before, after) = (rim_error(&start), rim_error(&slid));
        assert!(before > 8.0, "the start is off by {before} mm");
        assert!(after < 0.15 * before, "slid to {after} mm from {before} mm");
    }

    #[test]
    fn farthest_point_sampling_spreads_and_is_deterministic() {
        let positions: Vec<Point3<f64>> = (0..100).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        let candidates: Vec<u32> = (0..100).collect();
        let chosen = farthest_points(&positions, &candidates, &[Point3::new(0.0, 0.0, 0.0)], 3);
        assert_eq!(chosen, vec![99, 49, 74]);
    }
}
