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
//! freely.
//!
//! An affine change of the whole head (wider, deeper, longer) costs no bending energy, so
//! it is recovered exactly wherever the surface allows; the radial anchors the warp used
//! before recover only a scaling about one centre.

use anyhow::{bail, Result};
use nalgebra::{DMatrix, DVector, Point3, Vector3};

use super::surface::{ScanSurface, SurfacePoint};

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
    /// Generic vertex indices of the semilandmarks.
    pub vertices: Vec<u32>,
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
    pub fn new(fixed: &[Point3<f64>], positions: &[Point3<f64>], candidates: &[u32], count: usize) -> Result<Self> {
        let vertices = farthest_points(positions, candidates, fixed, count);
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
        Ok(Semilandmarks { vertices, fixed: fixed.len(), bending_rows })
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

    /// Slides the semilandmarks over `surface` from `start` (one per semilandmark: a scan
    /// point, or `None` where the scan has a hole) towards the least bending of the
    /// deformation that takes the reference onto `fixed_targets` and the semilandmarks.
    /// A semilandmark over a hole has no surface to keep to, so it moves freely in 3-D
    /// from `fallback` (which makes it follow the others instead of pinning them). Returns
    /// the semilandmark targets.
    pub fn slide(
        &self,
        fixed_targets: &[Point3<f64>],
        start: &[Option<SurfacePoint>],
        fallback: &[Point3<f64>],
        surface: &ScanSurface,
    ) -> Vec<Point3<f64>> {
        let s = self.vertices.len();
        assert_eq!(fixed_targets.len(), self.fixed, "one target per fixed landmark");
        assert!(start.len() == s && fallback.len() == s, "one start per semilandmark");
        let mut on_surface: Vec<Option<SurfacePoint>> = start.to_vec();
        let mut position: Vec<Point3<f64>> =
            (0..s).map(|k| on_surface[k].map_or(fallback[k], |p| p.position)).collect();
        for _ in 0..SLIDING_STEPS {
            let mut config: Vec<Vector3<f64>> = fixed_targets.iter().map(|p| p.coords).collect();
            config.extend(position.iter().map(|p| p.coords));
            // Directions each semilandmark may move in: its tangent plane, or anywhere.
            let directions: Vec<Vec<Vector3<f64>>> = on_surface
                .iter()
                .map(|p| match p {
                    Some(p) => tangent_basis(&surface.smooth_normal(p)).to_vec(),
                    None => vec![Vector3::x(), Vector3::y(), Vector3::z()],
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
                let mut trial_surface = on_surface.clone();
                let mut trial = position.clone();
                for k in 0..s {
                    let step = directions[k]
                        .iter()
                        .enumerate()
                        .fold(Vector3::zeros(), |acc, (p, d)| acc + d * (scale * u[offsets[k] + p]));
                    let moved = position[k] + step;
                    match on_surface[k] {
                        None => trial[k] = moved,
                        Some(_) => {
                            let landed = surface.closest(&moved);
                            if !landed.on_border && (landed.position - moved).norm() <= MAX_STEP_MM {
                                trial_surface[k] = Some(landed);
                                trial[k] = landed.position;
                            }
                        }
                    }
                }
                if self.energy(fixed_targets, &trial) < before {
                    accepted = Some((trial_surface, trial));
                    break;
                }
                scale *= 0.5;
            }
            let Some((next_surface, next)) = accepted else { break };
            let moved = next.iter().zip(&position).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
            on_surface = next_surface;
            position = next;
            if moved < CONVERGED_MM {
                break;
            }
        }
        position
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
        let semis = Semilandmarks::new(&fixed, &reference.positions, &back, 40).unwrap();
        let truth: Vec<Point3<f64>> =
            semis.vertices.iter().map(|&v| stretch(&reference.positions[v as usize])).collect();
        // Start each one displaced along the surface by several mm.
        let start: Vec<Option<SurfacePoint>> =
            truth.iter().map(|p| Some(surface.closest(&(p + Vector3::new(6.0, -5.0, 0.0))))).collect();
        let start_error: f64 =
            start.iter().zip(&truth).map(|(s, t)| (s.unwrap().position - t).norm()).sum::<f64>() / truth.len() as f64;
        let fixed_targets: Vec<Point3<f64>> = fixed.iter().map(stretch).collect();
        let slid = semis.slide(&fixed_targets, &start, &truth, &surface);
        let error: f64 = slid.iter().zip(&truth).map(|(s, t)| (s - t).norm()).sum::<f64>() / truth.len() as f64;
        assert!(start_error > 4.0, "the start is off by {start_error} mm");
        assert!(error < 0.1 * start_error, "slid to {error} mm from {start_error} mm");
    }

    #[test]
    fn farthest_point_sampling_spreads_and_is_deterministic() {
        let positions: Vec<Point3<f64>> = (0..100).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        let candidates: Vec<u32> = (0..100).collect();
        let chosen = farthest_points(&positions, &candidates, &[Point3::new(0.0, 0.0, 0.0)], 3);
        assert_eq!(chosen, vec![99, 49, 74]);
    }
}
