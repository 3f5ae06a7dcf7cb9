//! Radial-basis-function interpolation, the paper's workhorse: the global warp of the
//! generic head onto a scan (§5.1, eq. 1–2, 3-D with an affine part) and the maps from
//! measurements and attributes to eigen-coefficients (§6.3, eq. 5–8, m-D). Both solve one
//! dense linear system by LU. The control maps may also be smoothed (a ridge λ on the
//! kernel's diagonal, [`Rbf::fit_smoothed`]): the examples' coefficients carry noise that
//! exact interpolation would reproduce, and [`Rbf::loo_sum_of_squares`] scores a λ by
//! leave-one-out error without refitting.

use nalgebra::{DMatrix, DVector};

/// The basis function φ. Each centre j has its own locality parameter ρ_j: the distance
/// to the nearest other centre, as the paper prescribes for the multiquadric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Kernel {
    /// φ(r) = √(r² + ρ²): the paper's choice (Fig. 6 d).
    Multiquadric,
    /// φ(r) = exp(−r² / (2ρ²)) (Fig. 6 b).
    Gaussian,
    /// φ(r) = r² ln r (Fig. 6 c), independent of ρ.
    ThinPlate,
    /// φ(r) = r: the 3-D thin-plate spline (biharmonic), whose bending energy the
    /// sliding semilandmarks minimize; independent of ρ.
    Biharmonic,
}

impl Kernel {
    /// The sign of the ridge that smooths this kernel. A ridge must push the kernel
    /// matrix's eigenvalues away from 0 on the side where, on the weights the affine
    /// constraints allow, they all lie: the Gaussian is positive definite and r² ln r
    /// conditionally positive definite, but the multiquadric and r are conditionally
    /// *negative* definite (order 1), so for them the ridge is subtracted. (With a ρ_j per
    /// centre the multiquadric matrix is not quite symmetric, and the theorem is for one
    /// ρ; its symmetric part stays negative definite on the weights the affine part allows
    /// on our data. Without the affine part the ridge can meet the one positive eigenvalue
    /// and make the system singular, so `stats::control_map` smooths only with it.)
    fn ridge_sign(self) -> f64 {
        match self {
            Kernel::Gaussian | Kernel::ThinPlate => 1.0,
            Kernel::Multiquadric | Kernel::Biharmonic => -1.0,
        }
    }

    pub fn phi(self, r: f64, rho: f64) -> f64 {
        match self {
            Kernel::Multiquadric => (r * r + rho * rho).sqrt(),
            Kernel::Gaussian => (-(r * r) / (2.0 * rho * rho)).exp(),
            Kernel::Biharmonic => r,
            Kernel::ThinPlate => {
                if r <= 0.0 {
                    0.0
                } else {
                    r * r * r.ln()
                }
            }
        }
    }
}

/// A solved interpolant f: ℝᵈ → ℝᵏ, f(x) = Σ_j w_j φ(‖x − c_j‖, ρ_j) [+ A x + t].
#[derive(Debug, Clone)]
pub struct Rbf {
    kernel: Kernel,
    /// Centres, one per row (n × d).
    centres: DMatrix<f64>,
    rho: Vec<f64>,
    /// Radial weights (n × k).
    weights: DMatrix<f64>,
    /// Affine part ((d + 1) × k: d rows of A, then t), when requested.
    affine: Option<DMatrix<f64>>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RbfError {
    #[error("centres {0} and {1} coincide")]
    Duplicate(usize, usize),
    #[error("the centres are degenerate (collinear or coplanar): an affine map through them is not determined")]
    Degenerate,
    #[error("the interpolation system is singular")]
    Singular,
}

impl Rbf {
    /// Solves for the interpolant that takes each centre (row of `centres`) to the
    /// matching row of `values` exactly. With `affine`, the weights are also orthogonal
    /// to the affine functions (eq. 2: Σ w_j = 0, Σ w_j v_jᵀ = 0) so that the affine part
    /// carries the global rotation, scale and translation.
    pub fn fit(
        kernel: Kernel,
        centres: DMatrix<f64>,
        values: &DMatrix<f64>,
        affine: bool,
    ) -> std::result::Result<Rbf, RbfError> {
        Rbf::fit_smoothed(kernel, centres, values, affine, 0.0)
    }

    /// As [`Rbf::fit`], with a ridge `smoothing` λ ≥ 0 on the kernel block's diagonal
    /// (K ± λI, the sign of [`Kernel::ridge_sign`]): the map then passes near the examples
    /// rather than through them, trading their noise for a smoother f. λ = 0 is exact
    /// interpolation.
    pub fn fit_smoothed(
        kernel: Kernel,
        centres: DMatrix<f64>,
        values: &DMatrix<f64>,
        affine: bool,
        smoothing: f64,
    ) -> std::result::Result<Rbf, RbfError> {
        let n = centres.nrows();
        let k = values.ncols();
        assert_eq!(values.nrows(), n, "one value row per centre");
        let (system, rho) = system(kernel, &centres, affine, smoothing)?;
        let extra = system.nrows() - n;
        let mut rhs = DMatrix::<f64>::zeros(n + extra, k);
        rhs.rows_mut(0, n).copy_from(values);
        let solution = system.lu().solve(&rhs).ok_or(RbfError::Singular)?;
        if solution.iter().any(|v| !v.is_finite()) {
            return Err(RbfError::Singular);
        }
        let weights = solution.rows(0, n).into_owned();
        let affine = affine.then(|| solution.rows(n, extra).into_owned());
        Ok(Rbf { kernel, centres, rho, weights, affine })
    }

    /// The leave-one-out error of [`Rbf::fit_smoothed`] with these arguments: Σ over the
    /// examples i of ‖values_i − f₋ᵢ(centre_i)‖², f₋ᵢ fitted without example i. Rippa's
    /// identity (Rippa 1999, *Adv. Comput. Math.* 11) gives every residual from one inverse
    /// of the system matrix A: e_i = (A⁻¹ y)_i / (A⁻¹)_ii. It holds with the affine part and
    /// with λ > 0, since leaving an example out removes its row and column of K ± λI and
    /// the prediction at a left-out centre uses only off-diagonal entries. ρ is kept as
    /// computed from all the centres.
    pub fn loo_sum_of_squares(
        kernel: Kernel,
        centres: &DMatrix<f64>,
        values: &DMatrix<f64>,
        affine: bool,
        smoothing: f64,
    ) -> std::result::Result<f64, RbfError> {
        let n = centres.nrows();
        assert_eq!(values.nrows(), n, "one value row per centre");
        let (system, _) = system(kernel, centres, affine, smoothing)?;
        let inverse = system.lu().try_inverse().ok_or(RbfError::Singular)?;
        let c = inverse.columns(0, n) * values;
        let total: f64 = (0..n).map(|i| c.row(i).norm_squared() / (inverse[(i, i)] * inverse[(i, i)])).sum();
        if total.is_finite() {
            Ok(total)
        } else {
            Err(RbfError::Singular)
        }
    }

    /// Reassembles an interpolant from its stored parts (a bundle), checking the shapes
    /// so that a damaged model is refused instead of panicking in [`Rbf::eval`].
    pub fn from_parts(
        kernel: Kernel,
        centres: DMatrix<f64>,
        rho: Vec<f64>,
        weights: DMatrix<f64>,
        affine: Option<DMatrix<f64>>,
    ) -> Result<Rbf, String> {
        let (n, d) = centres.shape();
        if rho.len() != n || weights.nrows() != n {
            return Err(format!("{n} centres but {} radii and {} weight rows", rho.len(), weights.nrows()));
        }
        if let Some(a) = &affine {
            if a.nrows() != d + 1 || a.ncols() != weights.ncols() {
                return Err(format!(
                    "affine part is {}×{}, expected {}×{}",
                    a.nrows(),
                    a.ncols(),
                    d + 1,
                    weights.ncols()
                ));
            }
        }
        let finite = centres.iter().chain(&rho).chain(weights.iter()).chain(affine.iter().flat_map(|a| a.iter()));
        if finite.into_iter().any(|v| !v.is_finite()) {
            return Err("non-finite parameter".into());
        }
        Ok(Rbf { kernel, centres, rho, weights, affine })
    }

    pub fn centres(&self) -> &DMatrix<f64> {
        &self.centres
    }

    pub fn affine(&self) -> Option<&DMatrix<f64>> {
        self.affine.as_ref()
    }

    pub fn dimension(&self) -> usize {
        self.centres.ncols()
    }

    /// The basis values φ_j(x) for every centre: the row that multiplies the weights.
    pub fn basis(&self, x: &[f64]) -> DVector<f64> {
        let xv = DVector::from_column_slice(x);
        DVector::from_iterator(
            self.centres.nrows(),
            (0..self.centres.nrows())
                .map(|j| self.kernel.phi((self.centres.row(j).transpose() - &xv).norm(), self.rho[j])),
        )
    }

    pub fn eval(&self, x: &[f64]) -> DVector<f64> {
        assert_eq!(x.len(), self.dimension());
        let mut out = self.weights.transpose() * self.basis(x);
        if let Some(a) = &self.affine {
            let d = self.dimension();
            for c in 0..out.len() {
                out[c] += (0..d).map(|i| a[(i, c)] * x[i]).sum::<f64>() + a[(d, c)];
            }
        }
        out
    }

    pub fn rho(&self) -> &[f64] {
        &self.rho
    }

    pub fn weights(&self) -> &DMatrix<f64> {
        &self.weights
    }
}

/// The interpolation system [K ± λI, P; Pᵀ, 0] (P only with `affine`) and the ρ_j it uses.
fn system(
    kernel: Kernel,
    centres: &DMatrix<f64>,
    affine: bool,
    smoothing: f64,
) -> std::result::Result<(DMatrix<f64>, Vec<f64>), RbfError> {
    let (n, d) = centres.shape();
    let rho = nearest_distances(centres)?;
    if affine && !spans_affinely(centres) {
        return Err(RbfError::Degenerate);
    }
    let extra = if affine { d + 1 } else { 0 };
    let size = n + extra;
    let mut system = DMatrix::<f64>::zeros(size, size);
    for i in 0..n {
        for j in 0..n {
            let r = (centres.row(i) - centres.row(j)).norm();
            system[(i, j)] = kernel.phi(r, rho[j]);
        }
        system[(i, i)] += kernel.ridge_sign() * smoothing;
        if affine {
            for a in 0..d {
                system[(i, n + a)] = centres[(i, a)];
                system[(n + a, i)] = centres[(i, a)];
            }
            system[(i, n + d)] = 1.0;
            system[(n + d, i)] = 1.0;
        }
    }
    Ok((system, rho))
}

/// ρ_j: the Euclidean distance from centre j to the nearest other centre.
pub fn nearest_distances(centres: &DMatrix<f64>) -> std::result::Result<Vec<f64>, RbfError> {
    let n = centres.nrows();
    (0..n)
        .map(|i| {
            let mut best = (f64::INFINITY, i);
            for j in (0..n).filter(|&j| j != i) {
                let d = (centres.row(i) - centres.row(j)).norm();
                if d < best.0 {
                    best = (d, j);
                }
            }
            if best.0 <= 1e-12 {
                return Err(RbfError::Duplicate(i.min(best.1), i.max(best.1)));
            }
            Ok(if best.0.is_finite() { best.0 } else { 1.0 })
        })
        .collect()
}

/// Whether the centres span their space affinely (d + 1 of them in general position),
/// judged by the smallest singular value of the centred coordinates against the largest.
pub fn spans_affinely(centres: &DMatrix<f64>) -> bool {
    let (n, d) = centres.shape();
    if n < d + 1 {
        return false;
    }
    let mean = centres.row_mean();
    let mut centred = centres.clone();
    for mut row in centred.row_iter_mut() {
        row -= &mean;
    }
    let sv = centred.singular_values();
    let max = sv.max();
    max > 0.0 && sv.min() > 1e-6 * max
}

/// Convenience for callers with points: rows of a matrix from 3-D points.
pub fn matrix_from_points(points: &[nalgebra::Point3<f64>]) -> DMatrix<f64> {
    DMatrix::from_fn(points.len(), 3, |i, j| points[i][j])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_points(n: usize, d: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        DMatrix::from_fn(n, d, |_, _| rng.gen_range(-50.0..50.0))
    }

    #[test]
    fn every_kernel_interpolates_its_centres_exactly() {
        let centres = random_points(40, 3, 1);
        let values = random_points(40, 3, 2);
        for kernel in [Kernel::Multiquadric, Kernel::Gaussian, Kernel::ThinPlate] {
            for affine in [true, false] {
                let rbf = Rbf::fit(kernel, centres.clone(), &values, affine).unwrap();
                for i in 0..40 {
                    let x: Vec<f64> = centres.row(i).iter().copied().collect();
                    let got = rbf.eval(&x);
                    for c in 0..3 {
                        let want = values[(i, c)];
                        assert!(
                            (got[c] - want).abs() <= 1e-6 * want.abs().max(1.0),
                            "{kernel:?} {affine}: {} vs {want}",
                            got[c]
                        );
                    }
                }
            }
        }
    }

    /// Rippa's identity against the definition: for each example, delete its row and
    /// column from the system (the same K + λI, the same ρ), solve, and predict it.
    #[test]
    fn the_leave_one_out_error_matches_refitting_without_each_example() {
        let centres = random_points(25, 4, 7);
        let values = random_points(25, 3, 8);
        for (affine, smoothing) in [(false, 0.0), (true, 0.0), (true, 2.5), (false, 40.0)] {
            let fast = Rbf::loo_sum_of_squares(Kernel::Multiquadric, &centres, &values, affine, smoothing).unwrap();
            let (full, _) = system(Kernel::Multiquadric, &centres, affine, smoothing).unwrap();
            let size = full.nrows();
            let mut slow = 0.0;
            for i in 0..25 {
                let keep: Vec<usize> = (0..size).filter(|&r| r != i).collect();
                let reduced = DMatrix::from_fn(keep.len(), keep.len(), |r, c| full[(keep[r], keep[c])]);
                let mut rhs = DMatrix::zeros(keep.len(), 3);
                for (r, &row) in keep.iter().enumerate().filter(|(_, &row)| row < 25) {
                    rhs.set_row(r, &values.row(row));
                }
                let solution = reduced.lu().solve(&rhs).unwrap();
                // Row i of the system without its diagonal: the kernel (and affine) values at centre i.
                let predicted = (0..keep.len())
                    .map(|r| solution.row(r) * full[(i, keep[r])])
                    .fold(nalgebra::RowDVector::zeros(3), |acc, x| acc + x);
                slow += (values.row(i) - predicted).norm_squared();
            }
            assert!((fast - slow).abs() <= 1e-8 * slow, "affine {affine}, λ {smoothing}: {fast} vs {slow}");
        }
    }

    #[test]
    fn smoothing_trades_the_fit_at_the_examples_for_a_smaller_leave_one_out_error_on_noisy_data() {
        // A smooth function of 3 variables plus noise: exact interpolation reproduces the
        // noise; some λ > 0 predicts left-out examples better.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let centres = DMatrix::from_fn(80, 3, |_, _| rng.gen_range(0.0f64..1.0));
        let values = DMatrix::from_fn(80, 1, |i, _| {
            let x = centres.row(i);
            (2.0 * x[0]).sin() + x[1] * x[2] + rng.gen_range(-0.2..0.2)
        });
        let exact = Rbf::loo_sum_of_squares(Kernel::Multiquadric, &centres, &values, true, 0.0).unwrap();
        let smoothed = Rbf::loo_sum_of_squares(Kernel::Multiquadric, &centres, &values, true, 0.1).unwrap();
        assert!(smoothed < 0.8 * exact, "LOO exact {exact}, smoothed {smoothed}");
        let rbf = Rbf::fit_smoothed(Kernel::Multiquadric, centres.clone(), &values, true, 0.1).unwrap();
        let at = |i: usize| rbf.eval(&centres.row(i).iter().copied().collect::<Vec<_>>())[0];
        assert!((0..80).any(|i| (at(i) - values[(i, 0)]).abs() > 1e-3), "smoothing still interpolates");
    }

    #[test]
    fn the_affine_part_reproduces_an_affine_map_with_zero_radial_weights() {
        let centres = random_points(30, 3, 3);
        let a = nalgebra::Matrix3::new(1.1, 0.1, 0.0, -0.1, 0.9, 0.05, 0.0, 0.02, 1.2);
        let t = nalgebra::Vector3::new(3.0, -2.0, 1.0);
        let values = DMatrix::from_fn(30, 3, |i, c| {
            let x = nalgebra::Vector3::new(centres[(i, 0)], centres[(i, 1)], centres[(i, 2)]);
            (a * x + t)[c]
        });
        let rbf = Rbf::fit(Kernel::Multiquadric, centres, &values, true).unwrap();
        assert!(rbf.weights().amax() < 1e-8, "radial weights {}", rbf.weights().amax());
        let far = rbf.eval(&[200.0, -100.0, 50.0]);
        let want = a * nalgebra::Vector3::new(200.0, -100.0, 50.0) + t;
        assert!((far[0] - want[0]).abs() < 1e-6 && (far[2] - want[2]).abs() < 1e-6);
    }

    #[test]
    fn degenerate_and_duplicate_centres_are_refused() {
        let collinear = DMatrix::from_fn(10, 3, |i, c| i as f64 * [1.0, 2.0, 3.0][c]);
        let values = DMatrix::zeros(10, 3);
        assert_eq!(Rbf::fit(Kernel::Multiquadric, collinear, &values, true).unwrap_err(), RbfError::Degenerate);
        let mut dup = random_points(10, 3, 4);
        let row = dup.row(2).into_owned();
        dup.row_mut(7).copy_from(&row);
        assert_eq!(Rbf::fit(Kernel::Multiquadric, dup, &values, false).unwrap_err(), RbfError::Duplicate(2, 7));
    }

    #[test]
    fn rho_is_the_distance_to_the_nearest_other_centre() {
        let c = DMatrix::from_row_slice(3, 2, &[0.0, 0.0, 3.0, 4.0, 3.0, 5.0]);
        let rbf = Rbf::fit(Kernel::Multiquadric, c, &DMatrix::from_row_slice(3, 1, &[1.0, 2.0, 3.0]), false).unwrap();
        assert_eq!(rbf.rho(), &[5.0, 1.0, 1.0]);
    }
}
