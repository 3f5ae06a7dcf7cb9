//! The synthesis core (paper §6.3): per feature, measurements (any subset, completed by
//! their conditional mean) → eq. 4 normalization → the multiquadric control map → eigen-
//! coefficients (× η for caricature) → the feature's shape (eq. 3), set into a base head.
//! Plain synchronous Rust: the service calls it off its async executor.
//!
//! This file holds the shape side; texture synthesis, the blending of appendices B–C and
//! the bundle come next (see the issue).

use anyhow::{bail, Context, Result};
use nalgebra::{DMatrix, DVector, Point3};

use crate::anthropometry::{self, MEASUREMENTS};
use crate::fit::generic::{GenericModel, Region};
use crate::mesh::{Hierarchy, Mesh};
use crate::rbf::Rbf;
use crate::stats::{control_map, normalize_by_maximum, Gaussian, Pca};

/// Fraction of the shape variance each feature's PCA keeps (§6.1: 98 %).
pub const SHAPE_VARIANCE: f64 = 0.98;

/// One feature's shape space and its control.
pub struct FeatureShape {
    pub region: Region,
    /// Level-2 vertices of the region.
    pub vertices: Vec<u32>,
    pub pca: Pca,
    /// Indices into `anthropometry::MEASUREMENTS` of this feature's controls.
    pub measurements: Vec<usize>,
    /// Eq. 4 maxima, per control.
    pub maxima: Vec<f64>,
    /// The examples' measurements (raw units) as a Gaussian.
    pub gaussian: Gaussian,
    /// Normalized measurements → eigen-coefficients (eq. 5–8).
    pub map: Rbf,
    /// Each example's normalized measurements (one row per example).
    pub controls: DMatrix<f64>,
    /// How the edit of this feature carries into the surrounding head (appendix B).
    pub blend: crate::blend::ShapeBlend,
    /// ∂(measurement)/∂(coefficient) at the average head, for the correction step.
    pub jacobian: DMatrix<f64>,
    /// The examples' standard deviation along each mode (the PCA prior).
    pub mode_sd: Vec<f64>,
}

pub struct ShapeModel {
    /// The average head (level 2): the mean of the examples (§8).
    pub mean: Vec<Point3<f64>>,
    pub features: Vec<FeatureShape>,
    /// Every example's 52 measurements (one row per example).
    pub measurements: DMatrix<f64>,
}

/// Measures a level-2 head (52 values, `MEASUREMENTS` order).
pub fn measure(generic: &GenericModel, hierarchy: &Hierarchy, positions: &[Point3<f64>]) -> Result<Vec<f64>> {
    let level = hierarchy.levels();
    let landmarks = anthropometry::landmarks_on_level(generic, hierarchy, level, positions);
    let mesh = Mesh::new(positions.to_vec(), hierarchy.triangles[level].clone());
    anthropometry::measure_all(&generic.feature_names(), &landmarks, &mesh)
}

/// Builds the shape model from fitted level-2 examples (same topology, standard posture).
pub fn build_shape_model(
    generic: &GenericModel,
    hierarchy: &Hierarchy,
    examples: &[Vec<Point3<f64>>],
) -> Result<ShapeModel> {
    let m = examples.len();
    if m < 3 {
        bail!("a shape model needs at least 3 examples, got {m}");
    }
    let n = hierarchy.vertex_counts[hierarchy.levels()];
    if let Some(i) = examples.iter().position(|e| e.len() != n) {
        bail!("example {i} has {} vertices, the level-2 generic mesh {n}", examples[i].len());
    }
    let mut mean = vec![Point3::origin(); n];
    for e in examples {
        for (acc, p) in mean.iter_mut().zip(e) {
            acc.coords += p.coords / m as f64;
        }
    }
    let rows: Vec<Vec<f64>> = examples
        .iter()
        .enumerate()
        .map(|(i, e)| measure(generic, hierarchy, e).with_context(|| format!("measuring example {i}")))
        .collect::<Result<_>>()?;
    let measurements = DMatrix::from_fn(m, MEASUREMENTS.len(), |i, j| rows[i][j]);
    let regions = crate::blend::regions_at_level(&generic.regions, hierarchy, hierarchy.levels());
    // Appendix B's distances are taken offline on the undeformed generic mesh.
    let flat = hierarchy.midpoints(&generic.mesh.positions, hierarchy.levels());
    let cylinder = crate::blend::cylinder_coords(&flat);
    let alpha = crate::blend::shape_alpha(&flat);
    let features = Region::FEATURES
        .iter()
        .map(|&region| {
            let vertices: Vec<u32> = (0..n as u32).filter(|&v| regions[v as usize] == region).collect();
            let samples = DMatrix::from_fn(vertices.len() * 3, m, |r, c| examples[c][vertices[r / 3] as usize][r % 3]);
            let pca = Pca::fit(&samples, SHAPE_VARIANCE).with_context(|| format!("{} shape PCA", region.name()))?;
            let indices: Vec<usize> = (0..MEASUREMENTS.len()).filter(|&j| MEASUREMENTS[j].feature == region).collect();
            let raw = DMatrix::from_fn(m, indices.len(), |i, j| measurements[(i, indices[j])]);
            let (controls, maxima) =
                normalize_by_maximum(&raw).with_context(|| format!("{} measurements", region.name()))?;
            let coefficients =
                DMatrix::from_fn(m, pca.modes(), |i, k| pca.basis.column(k).dot(&(samples.column(i) - &pca.mean)));
            let map =
                control_map(&controls, &coefficients).with_context(|| format!("{} control map", region.name()))?;
            let mode_sd: Vec<f64> = pca.singular_values.iter().map(|s| s / ((m - 1) as f64).sqrt()).collect();
            let mut feature = FeatureShape {
                region,
                vertices,
                pca,
                measurements: indices,
                maxima,
                gaussian: Gaussian::fit(&raw)?,
                map,
                controls,
                jacobian: DMatrix::zeros(0, 0),
                mode_sd,
                blend: crate::blend::ShapeBlend::new(region, &regions, &cylinder, alpha),
            };
            feature.jacobian = feature.jacobian_at(generic, hierarchy, &mean)?;
            Ok(feature)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(ShapeModel { mean, features, measurements })
}

/// What to do with one feature's shape.
#[derive(Debug, Clone, Default)]
pub struct FeatureEdit {
    /// (index into the feature's measurements, value in real units); the rest are
    /// completed by their conditional mean.
    pub measurements: Vec<(usize, f64)>,
    /// Caricature factor η (§6.3); 1 leaves the feature as synthesized.
    pub eta: Option<f64>,
}

/// Gauss–Newton rounds of the correction step.
pub const CORRECTION_ROUNDS: usize = 4;
/// Weight of the PCA prior against the measurement residuals (per mm² or degree²).
const PRIOR_WEIGHT: f64 = 0.05;

impl FeatureShape {
    /// This feature's measurements of a head with the feature set to `coefficients`.
    fn measure_with(
        &self,
        generic: &GenericModel,
        hierarchy: &Hierarchy,
        base: &[Point3<f64>],
        coefficients: &DVector<f64>,
    ) -> Result<DVector<f64>> {
        let all = measure(generic, hierarchy, &self.place(base, coefficients))?;
        Ok(DVector::from_iterator(self.measurements.len(), self.measurements.iter().map(|&j| all[j])))
    }

    /// Central differences of the measurements along each mode, half an SD each way.
    fn jacobian_at(&self, generic: &GenericModel, hierarchy: &Hierarchy, base: &[Point3<f64>]) -> Result<DMatrix<f64>> {
        let k = self.pca.modes();
        let mut j = DMatrix::zeros(self.measurements.len(), k);
        for mode in 0..k {
            let h = 0.5 * self.mode_sd[mode].max(1e-9);
            let mut a = DVector::zeros(k);
            a[mode] = h;
            let plus = self.measure_with(generic, hierarchy, base, &a)?;
            a[mode] = -h;
            let minus = self.measure_with(generic, hierarchy, base, &a)?;
            j.set_column(mode, &((plus - minus) / (2.0 * h)));
        }
        Ok(j)
    }

    /// The correction step: the RBF only interpolates the examples, so a requested
    /// measurement is met only approximately. A few Gauss–Newton rounds on the
    /// coefficients pull the specified measurements onto their targets, with a PCA prior
    /// (Σ (δ_k / sd_k)²) keeping the shape plausible; unspecified measurements are free.
    pub fn correct(
        &self,
        generic: &GenericModel,
        hierarchy: &Hierarchy,
        base: &[Point3<f64>],
        specified: &[(usize, f64)],
        mut coefficients: DVector<f64>,
    ) -> Result<DVector<f64>> {
        if specified.is_empty() {
            return Ok(coefficients);
        }
        let k = coefficients.len();
        let rows: Vec<usize> = specified.iter().map(|&(i, _)| i).collect();
        let js = DMatrix::from_fn(rows.len(), k, |r, c| self.jacobian[(rows[r], c)]);
        let prior = DMatrix::from_diagonal(&DVector::from_iterator(
            k,
            self.mode_sd.iter().map(|s| PRIOR_WEIGHT / (s * s).max(1e-12)),
        ));
        let normal = js.transpose() * &js + prior;
        let Some(solver) = normal.cholesky() else { return Ok(coefficients) };
        let residual_at = |a: &DVector<f64>| -> Result<DVector<f64>> {
            let now = self.measure_with(generic, hierarchy, base, a)?;
            Ok(DVector::from_iterator(rows.len(), specified.iter().map(|&(i, target)| target - now[i])))
        };
        let mut residual = residual_at(&coefficients)?;
        let mut step_scale = 1.0;
        for _ in 0..CORRECTION_ROUNDS {
            let step = solver.solve(&(js.transpose() * &residual)) * step_scale;
            let trial = &coefficients + step;
            let trial_residual = residual_at(&trial)?;
            // Accept only improvements: a measurement that is not smooth in the
            // coefficients (a path along the surface) must not throw the shape away.
            if trial_residual.norm() < residual.norm() {
                coefficients = trial;
                residual = trial_residual;
            } else {
                step_scale *= 0.5;
            }
        }
        Ok(coefficients)
    }

    /// The feature's resolved measurements (real units): the given ones plus the
    /// conditional mean of the rest.
    pub fn resolve(&self, edit: &FeatureEdit) -> Result<DVector<f64>> {
        if let Some(&(i, _)) = edit.measurements.iter().find(|(i, _)| *i >= self.measurements.len()) {
            bail!("{} has {} measurements, index {i} is out of range", self.region.name(), self.measurements.len());
        }
        self.gaussian.complete(&edit.measurements)
    }

    /// Eigen-coefficients for resolved measurements (eq. 4–5), scaled by η.
    pub fn coefficients(&self, resolved: &DVector<f64>, eta: f64) -> DVector<f64> {
        let q: Vec<f64> = resolved.iter().zip(&self.maxima).map(|(v, m)| v / m).collect();
        self.map.eval(&q) * eta
    }

    /// `head` with this feature set to `coefficients` and the change blended into the
    /// surrounding skin (appendix B); other features' vertices are never touched.
    pub fn place(&self, head: &[Point3<f64>], coefficients: &DVector<f64>) -> Vec<Point3<f64>> {
        let mut out = head.to_vec();
        for (&v, p) in self.vertices.iter().zip(self.shape(coefficients)) {
            out[v as usize] = p;
        }
        self.blend.apply(head, &mut out);
        out
    }

    /// The feature's vertices for coefficients (eq. 3).
    pub fn shape(&self, coefficients: &DVector<f64>) -> Vec<Point3<f64>> {
        let x = self.pca.reconstruct(coefficients);
        (0..self.vertices.len()).map(|i| Point3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2])).collect()
    }
}

impl ShapeModel {
    /// Like [`ShapeModel::synthesize`], then the correction step on each feature's
    /// specified measurements.
    pub fn synthesize_corrected(
        &self,
        generic: &GenericModel,
        hierarchy: &Hierarchy,
        base: &[Point3<f64>],
        edits: &[(Region, FeatureEdit)],
    ) -> Result<Vec<Point3<f64>>> {
        let mut out = self.synthesize(base, edits)?;
        for (region, edit) in edits {
            let feature = self.features.iter().find(|f| f.region == *region).expect("checked by synthesize");
            let eta = edit.eta.unwrap_or(1.0);
            let a = feature.coefficients(&feature.resolve(edit)?, eta);
            let a = feature.correct(generic, hierarchy, &out, &edit.measurements, a)?;
            // The blend is linear in the feature's displacement, so blending the
            // correction on top of the first synthesis equals blending the whole edit.
            out = feature.place(&out, &a);
        }
        Ok(out)
    }

    /// A head: `base` (the average or an example) with each edited feature re-synthesized.
    pub fn synthesize(&self, base: &[Point3<f64>], edits: &[(Region, FeatureEdit)]) -> Result<Vec<Point3<f64>>> {
        let mut out = base.to_vec();
        for (region, edit) in edits {
            let feature = self
                .features
                .iter()
                .find(|f| f.region == *region)
                .with_context(|| format!("no feature model for {}", region.name()))?;
            let eta = edit.eta.unwrap_or(1.0);
            if !(eta > 0.0 && eta.is_finite()) {
                bail!("{}: the caricature factor η must be a positive number, got {eta}", region.name());
            }
            let resolved = feature.resolve(edit)?;
            out = feature.place(&out, &feature.coefficients(&resolved, eta));
        }
        Ok(out)
    }
}

/// Fraction of the texture variance each feature's PCA keeps.
pub const TEXTURE_VARIANCE: f64 = 0.98;

/// One feature's texture space (§7) and its control by texture attributes.
pub struct FeatureTexture {
    pub region: Region,
    /// Pixels (row · width + column) of the region in the cylindrical texture.
    pub pixels: Vec<u32>,
    /// PCA over the region's RGB values (3 per pixel, 0–255).
    pub pca: Pca,
    /// Indices into `population::paint::ATTRIBUTES` of this feature's attributes.
    pub attributes: Vec<usize>,
    pub gaussian: Gaussian,
    /// Attribute values (already in (0, 1], so eq. 4 is the identity) → coefficients.
    pub map: Rbf,
    /// How the change spreads into the surrounding skin (appendix C).
    pub blend: crate::blend::TextureBlend,
}

pub struct TextureModel {
    /// The mean cylindrical texture, RGB per pixel.
    pub mean: Vec<[f32; 3]>,
    pub features: Vec<FeatureTexture>,
}

fn same_feature(region: Region, feature: crate::population::paint::Feature) -> bool {
    use crate::population::paint::Feature;
    matches!(
        (region, feature),
        (Region::Eyes, Feature::Eyes)
            | (Region::Nose, Feature::Nose)
            | (Region::Mouth, Feature::Mouth)
            | (Region::Chin, Feature::Chin)
    )
}

/// Builds the texture model from the examples' cylindrical textures (800 × 505) and
/// their attribute values (one row per example, `ATTRIBUTES` order).
pub fn build_texture_model(
    pixel_regions: &[Option<Region>],
    textures: &[image::RgbImage],
    attributes: &DMatrix<f64>,
) -> Result<TextureModel> {
    use crate::population::paint::ATTRIBUTES;
    let m = textures.len();
    if m < 3 || attributes.nrows() != m || attributes.ncols() != ATTRIBUTES.len() {
        bail!("need at least 3 textures and one row of {} attributes per texture", ATTRIBUTES.len());
    }
    let (w, h) = (crate::texture::WIDTH, crate::texture::HEIGHT);
    if let Some(i) = textures.iter().position(|t| t.width() as usize != w || t.height() as usize != h) {
        bail!("texture {i} is not {w} × {h}");
    }
    let mut mean = vec![[0.0f32; 3]; w * h];
    for t in textures {
        for (acc, p) in mean.iter_mut().zip(t.pixels()) {
            for c in 0..3 {
                acc[c] += p[c] as f32 / m as f32;
            }
        }
    }
    let features = Region::FEATURES
        .iter()
        .map(|&region| {
            let pixels: Vec<u32> = (0..w * h).filter(|&p| pixel_regions[p] == Some(region)).map(|p| p as u32).collect();
            let samples = DMatrix::from_fn(pixels.len() * 3, m, |r, c| {
                let p = pixels[r / 3] as usize;
                textures[c].as_raw()[3 * p + r % 3] as f64
            });
            let pca = Pca::fit(&samples, TEXTURE_VARIANCE).with_context(|| format!("{} texture PCA", region.name()))?;
            let indices: Vec<usize> =
                (0..ATTRIBUTES.len()).filter(|&j| same_feature(region, ATTRIBUTES[j].feature)).collect();
            let controls = DMatrix::from_fn(m, indices.len(), |i, j| attributes[(i, indices[j])]);
            let coefficients =
                DMatrix::from_fn(m, pca.modes(), |i, k| pca.basis.column(k).dot(&(samples.column(i) - &pca.mean)));
            let map =
                control_map(&controls, &coefficients).with_context(|| format!("{} texture map", region.name()))?;
            let blend = crate::blend::TextureBlend::new(
                region,
                pixel_regions,
                w,
                h,
                crate::blend::TEXTURE_RINGS,
                crate::blend::TEXTURE_KAPPA,
            );
            Ok(FeatureTexture {
                region,
                pixels,
                pca,
                attributes: indices,
                gaussian: Gaussian::fit(&controls)?,
                map,
                blend,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(TextureModel { mean, features })
}

/// Texture attributes for one feature: (index into the feature's attributes, value in
/// (0, 1]); the rest are completed by their conditional mean.
#[derive(Debug, Clone, Default)]
pub struct TextureEdit {
    pub attributes: Vec<(usize, f64)>,
}

impl TextureModel {
    /// A texture: `base` with each edited feature's region re-synthesized from its
    /// attributes and the change blended into the skin around it (appendix C).
    pub fn synthesize(&self, base: &[[f32; 3]], edits: &[(Region, TextureEdit)]) -> Result<Vec<[f32; 3]>> {
        let mut delta = vec![[0.0f32; 3]; base.len()];
        let mut blends = Vec::new();
        for (region, edit) in edits {
            let feature = self
                .features
                .iter()
                .find(|f| f.region == *region)
                .with_context(|| format!("no texture model for {}", region.name()))?;
            if let Some(&(i, v)) =
                edit.attributes.iter().find(|(i, v)| *i >= feature.attributes.len() || !(*v > 0.0 && *v <= 1.0))
            {
                bail!(
                    "{}: texture attribute {i} = {v} is not an attribute of the feature with a value in (0, 1]",
                    region.name()
                );
            }
            let resolved = feature.gaussian.complete(&edit.attributes)?;
            let q: Vec<f64> = resolved.iter().copied().collect();
            let colours = feature.pca.reconstruct(&feature.map.eval(&q));
            for (k, &p) in feature.pixels.iter().enumerate() {
                for c in 0..3 {
                    delta[p as usize][c] = colours[3 * k + c] as f32 - base[p as usize][c];
                }
            }
            blends.push(&feature.blend);
        }
        crate::blend::apply_texture_blends(&blends, &mut delta);
        Ok(base.iter().zip(&delta).map(|(b, d)| [0, 1, 2].map(|c| (b[c] + d[c]).clamp(0.0, 255.0))).collect())
    }
}
