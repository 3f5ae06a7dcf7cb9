//! The statistics of the examples (paper §6.1, §6.3): per-feature PCA of shapes
//! (eigenmeshes, eq. 3) and textures, Gaussian statistics of the measurements with the
//! conditional completion of unspecified ones, and the multiquadric RBF control maps from
//! normalized measurements to eigen-coefficients (eq. 4–8).

use anyhow::{bail, Result};
use nalgebra::{DMatrix, DVector};

use crate::rbf::{Kernel, Rbf};

/// A principal-component model: x ≈ mean + basis · a (eq. 3).
#[derive(Debug, Clone)]
pub struct Pca {
    pub mean: DVector<f64>,
    /// Orthonormal columns, the eigenmeshes (or eigentextures), most important first.
    pub basis: DMatrix<f64>,
    /// Singular values of the centred data, one per kept mode.
    pub singular_values: Vec<f64>,
    /// The fraction of the variance the kept modes explain.
    pub explained: f64,
}

impl Pca {
    /// PCA of the columns of `samples` (one example per column, as the paper's A_F),
    /// keeping the fewest modes that explain at least `fraction` of the variance.
    ///
    /// The paper's criterion sums singular values λ_j; we sum their squares, the
    /// variances, which is what "98 % of the variance" means and is invariant to how
    /// the data are scaled per mode.
    pub fn fit(samples: &DMatrix<f64>, fraction: f64) -> Result<Pca> {
        Pca::fit_keeping(samples, fraction, 1)
    }

    /// As [`Pca::fit`], keeping at least `min_modes` modes (as far as the examples have
    /// variance in that many directions).
    pub fn fit_keeping(samples: &DMatrix<f64>, fraction: f64, min_modes: usize) -> Result<Pca> {
        let (d, m) = samples.shape();
        if m < 2 {
            bail!("PCA needs at least two examples, got {m}");
        }
        if !(0.0..=1.0).contains(&fraction) {
            bail!("the variance fraction must be in [0, 1], got {fraction}");
        }
        if samples.iter().any(|v| !v.is_finite()) {
            bail!("the examples contain NaN or infinite values");
        }
        let mean = samples.column_mean();
        let mut centred = samples.clone();
        for mut col in centred.column_iter_mut() {
            col -= &mean;
        }
        // Thin SVD through the small M × M Gram matrix: AᵀA = V Λ² Vᵀ, U = A V Λ⁻¹.
        let gram = centred.transpose() * &centred;
        let eigen = gram.symmetric_eigen();
        let mut order: Vec<usize> = (0..m).collect();
        order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
        let variances: Vec<f64> = order.iter().map(|&i| eigen.eigenvalues[i].max(0.0)).collect();
        let total: f64 = variances.iter().sum();
        let mut kept = 0;
        let mut acc = 0.0;
        while kept < variances.len() && (total <= 0.0 || acc < fraction * total || kept < min_modes) {
            if variances[kept] <= total * 1e-14 {
                break;
            }
            acc += variances[kept];
            kept += 1;
        }
        let kept = kept.max(1).min(d);
        let mut basis = DMatrix::zeros(d, kept);
        let mut singular_values = Vec::with_capacity(kept);
        for (j, &i) in order.iter().take(kept).enumerate() {
            let s = variances[j].sqrt();
            singular_values.push(s);
            if s > 0.0 {
                let u = &centred * eigen.eigenvectors.column(i) / s;
                basis.set_column(j, &u);
            }
        }
        let explained = if total > 0.0 { acc / total } else { 1.0 };
        Ok(Pca { mean, basis, singular_values, explained })
    }

    pub fn modes(&self) -> usize {
        self.basis.ncols()
    }

    /// Coefficients of `x` in the kept basis.
    pub fn project(&self, x: &DVector<f64>) -> DVector<f64> {
        self.basis.transpose() * (x - &self.mean)
    }

    pub fn reconstruct(&self, coefficients: &DVector<f64>) -> DVector<f64> {
        &self.mean + &self.basis * coefficients
    }
}

/// The multivariate Gaussian of the examples' measurements (the paper assumes normal
/// measurements for random faces, §6.3); its covariance keeps random and completed faces
/// plausible, since features are correlated (shared/anthropometry.md).
#[derive(Debug, Clone)]
pub struct Gaussian {
    pub mean: DVector<f64>,
    pub covariance: DMatrix<f64>,
}

impl Gaussian {
    /// Mean and (unbiased) covariance of the rows of `samples` (one example per row).
    pub fn fit(samples: &DMatrix<f64>) -> Result<Gaussian> {
        let (m, _) = samples.shape();
        if m < 2 {
            bail!("a covariance needs at least two examples, got {m}");
        }
        let mean = samples.row_mean().transpose();
        let mut centred = samples.clone();
        for mut row in centred.row_iter_mut() {
            row -= mean.transpose();
        }
        let covariance = centred.transpose() * &centred / (m as f64 - 1.0);
        Ok(Gaussian { mean, covariance })
    }

    pub fn sd(&self, i: usize) -> f64 {
        self.covariance[(i, i)].max(0.0).sqrt()
    }

    /// The conditional mean of every dimension given the values of `known` (index,
    /// value) pairs: μ_U + Σ_UK Σ_KK⁻¹ (x_K − μ_K), with the known values returned as
    /// given. With nothing known it is the mean. A small ridge on Σ_KK keeps nearly
    /// dependent measurements (a width and the same width's half) solvable.
    pub fn complete(&self, known: &[(usize, f64)]) -> Result<DVector<f64>> {
        self.complete_from(&self.mean, known)
    }

    /// [`Gaussian::complete`] about a given person `origin` instead of the mean:
    /// o_U + Σ_UK Σ_KK⁻¹ (x_K − o_K). The regression of the unknown dimensions on the
    /// known ones is the population's, but it moves them from the person's own values by
    /// as much as the known ones are moved from theirs: editing one control of an example
    /// carries its correlated controls along and leaves the rest of that person as they
    /// were (the paper's editor starts its sliders at the person's values, §8). With
    /// `origin` the mean it is the conditional mean.
    pub fn complete_from(&self, origin: &DVector<f64>, known: &[(usize, f64)]) -> Result<DVector<f64>> {
        let n = self.mean.len();
        if origin.len() != n {
            bail!("the origin has {} dimensions, the Gaussian {n}", origin.len());
        }
        if let Some(&(i, _)) = known.iter().find(|(i, _)| *i >= n) {
            bail!("dimension {i} does not exist (there are {n})");
        }
        if let Some(&(i, _)) = known.iter().find(|(_, v)| !v.is_finite()) {
            bail!("the value of dimension {i} is not finite");
        }
        let mut out = origin.clone();
        if known.is_empty() {
            return Ok(out);
        }
        let k = known.len();
        let ridge = 1e-9 * (0..n).map(|i| self.covariance[(i, i)]).fold(0.0, f64::max).max(1e-300);
        let s_kk =
            DMatrix::from_fn(k, k, |a, b| self.covariance[(known[a].0, known[b].0)] + if a == b { ridge } else { 0.0 });
        let delta = DVector::from_fn(k, |a, _| known[a].1 - origin[known[a].0]);
        let Some(weights) = s_kk.cholesky().map(|c| c.solve(&delta)) else {
            bail!("the specified measurements are inconsistent (their covariance is singular)");
        };
        for u in 0..n {
            out[u] += (0..k).map(|a| self.covariance[(u, known[a].0)] * weights[a]).sum::<f64>();
        }
        for &(i, v) in known {
            out[i] = v;
        }
        Ok(out)
    }
}

impl Gaussian {
    /// A draw from the conditional distribution of the dimensions `unknown` given the
    /// values of `known`: mean μ_U + Σ_UK Σ_KK⁻¹ (x_K − μ_K), covariance
    /// Σ_UU − Σ_UK Σ_KK⁻¹ Σ_KU, sampled as μ + L z with L its Cholesky factor and z the
    /// standard normals that `normal` yields (in `unknown` order). Returns the values of
    /// `unknown`, in order. The same ridge as [`Gaussian::complete`] keeps it solvable.
    pub fn sample_conditional(
        &self,
        known: &[(usize, f64)],
        unknown: &[usize],
        mut normal: impl FnMut() -> f64,
    ) -> Result<Vec<f64>> {
        let n = self.mean.len();
        if let Some(&i) = unknown.iter().chain(known.iter().map(|(i, _)| i)).find(|&&i| i >= n) {
            bail!("dimension {i} does not exist (there are {n})");
        }
        let (k, u) = (known.len(), unknown.len());
        let ridge = 1e-9 * (0..n).map(|i| self.covariance[(i, i)]).fold(0.0, f64::max).max(1e-300);
        let cov = |a: usize, b: usize| self.covariance[(a, b)];
        let s_uk = DMatrix::from_fn(u, k, |a, b| cov(unknown[a], known[b].0));
        let s_uu = DMatrix::from_fn(u, u, |a, b| cov(unknown[a], unknown[b]) + if a == b { ridge } else { 0.0 });
        let (mean, covariance) = if k == 0 {
            (DVector::from_fn(u, |a, _| self.mean[unknown[a]]), s_uu)
        } else {
            let s_kk = DMatrix::from_fn(k, k, |a, b| cov(known[a].0, known[b].0) + if a == b { ridge } else { 0.0 });
            let Some(chol) = s_kk.cholesky() else {
                bail!("the specified values are inconsistent (their covariance is singular)");
            };
            let delta = DVector::from_fn(k, |a, _| known[a].1 - self.mean[known[a].0]);
            let mean = DVector::from_fn(u, |a, _| self.mean[unknown[a]]) + &s_uk * chol.solve(&delta);
            let covariance = &s_uu - &s_uk * chol.solve(&s_uk.transpose());
            (mean, covariance)
        };
        // Symmetrize and add the ridge again: the subtraction can leave it a hair indefinite.
        let covariance = (&covariance + covariance.transpose()) * 0.5 + DMatrix::identity(u, u) * ridge;
        let Some(l) = covariance.cholesky().map(|c| c.l()) else {
            bail!("the conditional covariance is not positive definite");
        };
        let z = DVector::from_fn(u, |_, _| normal());
        Ok((mean + l * z).iter().copied().collect())
    }
}

/// Eq. 4: each measurement divided by its maximum over the examples, so every example
/// lies in (0, 1] on every axis. Returns the normalized rows and the maxima.
pub fn normalize_by_maximum(samples: &DMatrix<f64>) -> Result<(DMatrix<f64>, Vec<f64>)> {
    let maxima: Vec<f64> = samples.column_iter().map(|c| c.max()).collect();
    if let Some(j) = maxima.iter().position(|&m| !(m > 0.0 && m.is_finite())) {
        bail!("measurement {j} has no positive example value, so eq. 4 cannot normalize it by its maximum");
    }
    Ok((DMatrix::from_fn(samples.nrows(), samples.ncols(), |i, j| samples[(i, j)] / maxima[j]), maxima))
}

/// How a control map is fitted to the examples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlFit {
    /// The paper's eq. 5–8: exact interpolation, no affine part.
    Paper,
    /// The multiquadric with an affine part and a ridge, the ridge (or the paper's exact
    /// map) chosen by leave-one-out error over the examples.
    Smoothed,
}

/// Ridges tried by [`ControlFit::Smoothed`], as multiples of the mean ρ (the kernel's own
/// diagonal): 10⁻⁵ to 10⁴ in quarter decades.
const RIDGES: std::ops::RangeInclusive<i32> = -20..=16;

/// A fitted control map and how it was chosen.
pub struct ControlMap {
    pub map: Rbf,
    pub choice: ControlChoice,
}

/// How a control map was chosen (recorded in the bundle's manifest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlChoice {
    pub affine: bool,
    /// The ridge λ (0: exact interpolation).
    pub smoothing: f64,
    /// Root-mean-square over the examples of the leave-one-out error ‖Δ coefficients‖ (the
    /// PCA basis is orthonormal, so that is the root-sum-square over every coordinate of the
    /// region's vertices, in mm, or every channel of its pixels), of the map chosen and of
    /// the paper's.
    pub loo_rms: f64,
    pub paper_loo_rms: f64,
}

/// The control map of one feature (eq. 5–8): normalized control values (measurements
/// or texture attributes) to eigen-coefficients, a multiquadric RBF with ρ_i the distance
/// to the nearest other example, solved by LU.
///
/// The paper interpolates the examples exactly. Their coefficients are not a smooth
/// function of the controls, though: two faces with the same measurements differ in
/// everything the 52 numbers do not say, and exact interpolation turns that scatter into
/// overshoot between examples (weights many times the coefficients themselves). So by
/// default ([`ControlFit::Smoothed`]) the map gets an affine part, which carries the
/// linear trend, and a ridge, chosen among [`RIDGES`] and the paper's exact map by
/// leave-one-out error (Rippa's identity, [`Rbf::loo_sum_of_squares`]).
pub fn control_map(controls: &DMatrix<f64>, coefficients: &DMatrix<f64>, fit: ControlFit) -> Result<ControlMap> {
    let n = controls.nrows() as f64;
    let loo = |affine: bool, smoothing: f64| {
        Rbf::loo_sum_of_squares(Kernel::Multiquadric, controls, coefficients, affine, smoothing)
            .map(|sum| (sum / n).sqrt())
    };
    let paper_loo_rms = loo(false, 0.0).map_err(|e| anyhow::anyhow!("control map: {e}"))?;
    let (mut affine, mut smoothing, mut loo_rms) = (false, 0.0, paper_loo_rms);
    if fit == ControlFit::Smoothed && crate::rbf::spans_affinely(controls) {
        let rho = crate::rbf::nearest_distances(controls).map_err(|e| anyhow::anyhow!("control map: {e}"))?;
        let rho = rho.iter().sum::<f64>() / n;
        for (lambda, rms) in std::iter::once(0.0)
            .chain(RIDGES.map(|e| rho * 10f64.powf(e as f64 / 4.0)))
            .filter_map(|lambda| loo(true, lambda).ok().map(|rms| (lambda, rms)))
        {
            if rms < loo_rms {
                (affine, smoothing, loo_rms) = (true, lambda, rms);
            }
        }
    }
    let map = Rbf::fit_smoothed(Kernel::Multiquadric, controls.clone(), coefficients, affine, smoothing)
        .map_err(|e| anyhow::anyhow!("control map: {e}"))?;
    Ok(ControlMap { map, choice: ControlChoice { affine, smoothing, loo_rms, paper_loo_rms } })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn low_rank_data(d: usize, m: usize, rank: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let factors = DMatrix::from_fn(d, rank, |_, _| rng.gen_range(-1.0..1.0));
        let weights = DMatrix::from_fn(rank, m, |r, _| rng.gen_range(-1.0..1.0) * (rank - r) as f64);
        let offset = DVector::from_fn(d, |_, _| rng.gen_range(-10.0..10.0));
        let mut x = factors * weights;
        for mut col in x.column_iter_mut() {
            col += &offset;
        }
        x
    }

    /// The Gaussian of `n` draws of (x0, 2 x0 + `noise`·e, 5 + 3 e'), e and e' standard
    /// normal: x1 tied to x0, x2 independent of both with mean 5 and SD 3.
    fn two_tied_and_one_free(seed: u64, n: usize, noise: f64) -> Gaussian {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let rows: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                let a: f64 = normal.sample(&mut rng);
                [a, 2.0 * a + noise * normal.sample(&mut rng), 5.0 + 3.0 * normal.sample(&mut rng)]
            })
            .collect();
        Gaussian::fit(&DMatrix::from_fn(n, 3, |i, j| rows[i][j])).unwrap()
    }

    #[test]
    fn conditional_draws_honour_the_known_values_and_the_covariance() {
        // Knowing x0 pins x1 down; x2, independent, stays spread.
        let g = two_tied_and_one_free(3, 400, 0.01);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        let normal = Normal::new(0.0, 1.0).unwrap();
        let draws: Vec<Vec<f64>> =
            (0..300).map(|_| g.sample_conditional(&[(0, 1.5)], &[1, 2], || normal.sample(&mut rng)).unwrap()).collect();
        let mean = |j: usize| draws.iter().map(|d| d[j]).sum::<f64>() / draws.len() as f64;
        let sd = |j: usize| (draws.iter().map(|d| (d[j] - mean(j)).powi(2)).sum::<f64>() / draws.len() as f64).sqrt();
        assert!((mean(0) - 3.0).abs() < 0.05 && sd(0) < 0.05, "x1 | x0 = 1.5: {} ± {}", mean(0), sd(0));
        assert!((mean(1) - 5.0).abs() < 0.6 && (sd(1) - 3.0).abs() < 0.5, "x2: {} ± {}", mean(1), sd(1));
        // Nothing known: the marginal.
        let free = g.sample_conditional(&[], &[0], || 0.0).unwrap();
        assert!((free[0] - g.mean[0]).abs() < 1e-12);
    }

    #[test]
    fn completing_about_a_person_moves_only_what_the_change_asked_carries_along() {
        let g = two_tied_and_one_free(4, 2000, 0.1);
        let person = DVector::from_vec(vec![1.0, 2.5, 11.0]);
        // Nothing asked, or the person's own value asked: the person, unchanged.
        assert_eq!(g.complete_from(&person, &[]).unwrap(), person);
        let same = g.complete_from(&person, &[(0, 1.0)]).unwrap();
        assert!((same - &person).amax() < 1e-9);
        // x0 raised by 0.5: x1 follows by about twice that, x2 stays the person's own
        // (the population mean would have put it at 5).
        let moved = g.complete_from(&person, &[(0, 1.5)]).unwrap();
        assert_eq!(moved[0], 1.5);
        assert!((moved[1] - 3.5).abs() < 0.05, "x1 = {}", moved[1]);
        assert!((moved[2] - 11.0).abs() < 0.2, "x2 = {}", moved[2]);
        // About the mean it is the conditional mean.
        assert!((g.complete_from(&g.mean, &[(0, 1.5)]).unwrap() - g.complete(&[(0, 1.5)]).unwrap()).amax() < 1e-12);
        assert!(g.complete_from(&DVector::zeros(2), &[]).is_err(), "an origin of the wrong size");
    }

    #[test]
    fn pca_with_all_modes_reconstructs_every_training_shape() {
        let x = low_rank_data(300, 40, 40, 1);
        let pca = Pca::fit(&x, 1.0).unwrap();
        assert_eq!(pca.modes(), 39, "centred data of 40 examples has rank 39");
        for c in 0..40 {
            let col = x.column(c).into_owned();
            let back = pca.reconstruct(&pca.project(&col));
            assert!((back - &col).amax() < 1e-8 * col.amax());
        }
        // Orthonormal basis.
        let gram = pca.basis.transpose() * &pca.basis;
        assert!((gram - DMatrix::identity(39, 39)).amax() < 1e-9);
    }

    #[test]
    fn pca_keeps_the_fewest_modes_for_the_fraction() {
        let x = low_rank_data(200, 60, 5, 2);
        let pca = Pca::fit(&x, 0.98).unwrap();
        assert!(pca.modes() <= 5 && pca.explained >= 0.98, "{} modes explain {}", pca.modes(), pca.explained);
        let fewer = Pca::fit(&x, 0.5).unwrap();
        assert!(fewer.modes() < pca.modes());
        assert!(pca.singular_values.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn completion_with_nothing_known_is_the_mean_and_honours_what_is_known() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = Normal::new(0.0, 1.0).unwrap();
        // Two correlated measurements and an independent one.
        let rows: Vec<[f64; 3]> = (0..2000)
            .map(|_| {
                let a: f64 = n.sample(&mut rng);
                [50.0 + 3.0 * a, 30.0 + 2.0 * (0.8 * a + 0.6 * n.sample(&mut rng)), 10.0 + n.sample(&mut rng)]
            })
            .collect();
        let x = DMatrix::from_fn(rows.len(), 3, |i, j| rows[i][j]);
        let g = Gaussian::fit(&x).unwrap();
        assert_eq!(g.complete(&[]).unwrap(), g.mean);
        let c = g.complete(&[(0, 56.0)]).unwrap();
        assert_eq!(c[0], 56.0);
        // Two SDs up on the first → about 0.8 × 2 SDs up on the second, nothing on the third.
        assert!((c[1] - (g.mean[1] + 0.8 * 2.0 * g.sd(1))).abs() < 0.3, "{}", c[1]);
        assert!((c[2] - g.mean[2]).abs() < 0.2, "{}", c[2]);
        assert!(g.complete(&[(5, 1.0)]).is_err());
        assert!(g.complete(&[(1, f64::NAN)]).is_err());
    }

    #[test]
    fn eq4_normalizes_into_the_unit_interval_with_one_at_the_maximum() {
        let x = DMatrix::from_row_slice(3, 2, &[10.0, 2.0, 20.0, 4.0, 5.0, 8.0]);
        let (q, max) = normalize_by_maximum(&x).unwrap();
        assert_eq!(max, vec![20.0, 8.0]);
        assert!(q.iter().all(|&v| v > 0.0 && v <= 1.0));
        assert_eq!((q[(1, 0)], q[(2, 1)]), (1.0, 1.0));
        assert!(normalize_by_maximum(&DMatrix::from_row_slice(2, 1, &[0.0, -1.0])).is_err());
    }

    #[test]
    fn the_smoothed_control_map_predicts_left_out_examples_better_than_exact_interpolation() {
        // Coefficients = a smooth function of the controls + per-example scatter that the
        // controls do not explain, as with real faces.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let controls = DMatrix::from_fn(120, 5, |_, _| rng.gen_range(0.5..1.0));
        let coefficients = DMatrix::from_fn(120, 3, |i, j| {
            let x = controls.row(i);
            10.0 * x[j] - 5.0 * x[j + 1] * x[j + 2] + rng.gen_range(-1.5..1.5)
        });
        let paper = control_map(&controls, &coefficients, ControlFit::Paper).unwrap();
        let smoothed = control_map(&controls, &coefficients, ControlFit::Smoothed).unwrap();
        assert_eq!((paper.choice.affine, paper.choice.smoothing), (false, 0.0));
        assert_eq!(paper.choice.loo_rms, paper.choice.paper_loo_rms);
        assert!(smoothed.choice.affine && smoothed.choice.smoothing > 0.0, "{:?}", smoothed.choice);
        assert!(
            smoothed.choice.loo_rms < 0.8 * smoothed.choice.paper_loo_rms,
            "leave-one-out RMS {} against the paper's {}",
            smoothed.choice.loo_rms,
            smoothed.choice.paper_loo_rms
        );
        // Its leave-one-out figure is the real one: refit without an example, predict it.
        let rows: Vec<usize> = (1..120).collect();
        let rest = |m: &DMatrix<f64>| DMatrix::from_fn(119, m.ncols(), |r, c| m[(rows[r], c)]);
        let without = Rbf::fit_smoothed(
            Kernel::Multiquadric,
            rest(&controls),
            &rest(&coefficients),
            true,
            smoothed.choice.smoothing,
        )
        .unwrap();
        let predicted = without.eval(&controls.row(0).iter().copied().collect::<Vec<_>>());
        let error = (predicted.transpose() - coefficients.row(0)).norm();
        assert!(error < 4.0 * smoothed.choice.loo_rms, "left-out error {error}");
    }

    #[test]
    fn pca_keeps_at_least_the_modes_asked_for() {
        // One dominant direction: 98 % keeps one mode, the floor keeps three.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
        let x = DMatrix::from_fn(
            6,
            40,
            |r, _| if r == 0 { rng.gen_range(-100.0..100.0) } else { rng.gen_range(-1.0..1.0) },
        );
        assert_eq!(Pca::fit(&x, 0.98).unwrap().modes(), 1);
        let kept = Pca::fit_keeping(&x, 0.98, 3).unwrap();
        assert_eq!(kept.modes(), 3);
        assert!(kept.explained > Pca::fit(&x, 0.98).unwrap().explained);
    }

    #[test]
    fn the_control_map_interpolates_the_examples_coefficients() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let controls = DMatrix::from_fn(50, 6, |_, _| rng.gen_range(0.5..1.0));
        let coefficients = DMatrix::from_fn(50, 4, |_, _| rng.gen_range(-30.0..30.0));
        let map = control_map(&controls, &coefficients, ControlFit::Paper).unwrap().map;
        for i in 0..50 {
            let x: Vec<f64> = controls.row(i).iter().copied().collect();
            let got = map.eval(&x);
            for j in 0..4 {
                assert!((got[j] - coefficients[(i, j)]).abs() < 1e-6 * 30.0);
            }
        }
    }
}
