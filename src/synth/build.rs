//! Building the statistical model offline (paper §6.1–6.3, §7): per feature the shape
//! PCA (eq. 3), the Gaussian of its measurements, the eq. 4 normalization, the
//! multiquadric control map (eq. 5–8) and the appendix B blend; the same for textures
//! with appendix C; then everything written into one bundle (design §4).

use anyhow::{bail, Context, Result};
use nalgebra::{DMatrix, DVector, Point3, Vector3};

use crate::anthropometry::{self, MEASUREMENTS};
use crate::fit::generic::{GenericModel, Region};
use crate::mesh::{Hierarchy, Mesh};
use crate::rbf::Rbf;
use crate::stats::{control_map, normalize_by_maximum, ControlChoice, ControlFit, Gaussian, Pca};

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
    /// How `map` was fitted ([`control_map`]).
    pub control: ControlChoice,
    /// Each example's normalized measurements (one row per example).
    pub controls: DMatrix<f64>,
    /// How the edit of this feature carries into the surrounding head (appendix B).
    pub blend: crate::blend::ShapeBlend,
    /// 52 × k: ∂(every measurement)/∂(this feature's coefficients) at the average head,
    /// for the correction step, which solves for all the features asked at once: a
    /// feature moves some of its neighbours' measurements too.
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
    fit: ControlFit,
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
    let blend_mesh = crate::blend::BlendMesh {
        regions: &regions,
        cylinder_coords: &cylinder,
        triangles: &hierarchy.triangles[hierarchy.levels()],
        alpha,
    };
    let blend_options = crate::blend::ShapeBlendOptions::default();
    let measurer = anthropometry::Measurer::new(generic, hierarchy, hierarchy.levels());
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
            let control =
                control_map(&controls, &coefficients, fit).with_context(|| format!("{} control map", region.name()))?;
            let mode_sd: Vec<f64> = pca.singular_values.iter().map(|s| s / ((m - 1) as f64).sqrt()).collect();
            let mut feature = FeatureShape {
                region,
                vertices,
                pca,
                measurements: indices,
                maxima,
                gaussian: Gaussian::fit(&raw)?,
                map: control.map,
                control: control.choice,
                controls,
                jacobian: DMatrix::zeros(0, 0),
                mode_sd,
                blend: crate::blend::ShapeBlend::new(region, &blend_mesh, &blend_options),
            };
            feature.jacobian = feature.jacobian_at(&measurer, hierarchy, &mean)?;
            Ok(feature)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(ShapeModel { mean, features, measurements })
}

/// The weight of the PCA prior against the measurement residuals (each in population
/// SDs) in the request-time correction step (`Model::correct`, on
/// [`FeatureShape::jacobian`]). It is not in the bundle, so changing it changes responses
/// for the same bundle: the crate version, which the response cache key and ETag hash,
/// must change with it. On the 186 fits with the smoothed control maps, 0.25 left the
/// eye-fissure inclination (a range of 12°) 8.8 % off at P10 and 0.1 left it 5.8 % off;
/// 0.07 brings every measurement within 4.5 % of its range, and 0.05 costs more
/// cross-validation error for no measurement that 0.07 misses (docs/validation.md). Those
/// figures were taken with each feature corrected alone; the joint correction of 0.5.0
/// leaves every single-measurement figure within 0.2 points of them (it was not retuned).
pub const PRIOR_WEIGHT: f64 = 0.07;

impl FeatureShape {
    /// Central differences of all 52 measurements along each mode, half an SD each way,
    /// measured as the correction step measures (`Measurer`), with the other features
    /// edited too (`others_edited`) or left as `base` has them.
    fn jacobian_at(
        &self,
        measurer: &anthropometry::Measurer,
        hierarchy: &Hierarchy,
        base: &[Point3<f64>],
    ) -> Result<DMatrix<f64>> {
        let all: Vec<usize> = (0..MEASUREMENTS.len()).collect();
        let triangles = hierarchy.triangles[hierarchy.levels()].clone();
        let measure_at = |a: &DVector<f64>| -> Result<DVector<f64>> {
            let head = Mesh::new(self.place(base, a), triangles.clone());
            Ok(DVector::from_vec(measurer.measure(&head, &all)?))
        };
        let k = self.pca.modes();
        let mut j = DMatrix::zeros(all.len(), k);
        for mode in 0..k {
            let h = 0.5 * self.mode_sd[mode].max(1e-9);
            let mut a = DVector::zeros(k);
            a[mode] = h;
            let plus = measure_at(&a)?;
            a[mode] = -h;
            let minus = measure_at(&a)?;
            j.set_column(mode, &((plus - minus) / (2.0 * h)));
        }
        Ok(j)
    }

    /// `head` with this feature set to `coefficients` and the change blended into the
    /// surrounding skin and the nearby features' borders (appendix B).
    pub fn place(&self, head: &[Point3<f64>], coefficients: &DVector<f64>) -> Vec<Point3<f64>> {
        let mut out = head.to_vec();
        let displacement: Vec<Vector3<f64>> =
            self.vertices.iter().zip(self.shape(coefficients)).map(|(&v, p)| p - head[v as usize]).collect();
        for (&v, d) in self.vertices.iter().zip(&displacement) {
            out[v as usize] += d;
        }
        self.blend.apply(&displacement, &mut out);
        out
    }

    /// The feature's vertices for coefficients (eq. 3).
    pub fn shape(&self, coefficients: &DVector<f64>) -> Vec<Point3<f64>> {
        let x = self.pca.reconstruct(coefficients);
        (0..self.vertices.len()).map(|i| Point3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2])).collect()
    }
}

/// Fraction of the texture variance each feature's PCA keeps; never fewer modes than the
/// feature has attributes, so that each attribute can move the texture in a direction of
/// its own. (On raw RGB the nose's first mode, its brightness, explains 98.8 % alone: with
/// that one mode its redness, shine and yellowness could only brighten or darken it.)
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
    /// How `map` was fitted ([`control_map`]).
    pub control: ControlChoice,
    /// How the change spreads into the surrounding skin (appendix C).
    pub blend: crate::blend::TextureBlend,
}

pub struct TextureModel {
    /// The mean cylindrical texture, RGB per pixel.
    pub mean: Vec<[f32; 3]>,
    pub features: Vec<FeatureTexture>,
    /// How the rest of the head's colour follows the features' skin attributes, and each
    /// regression cell's R² (`crate::skin_tone`).
    pub skin_tone: crate::skin_tone::SkinTone,
    pub skin_tone_r2: Vec<f64>,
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
    fit: ControlFit,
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
            let indices: Vec<usize> =
                (0..ATTRIBUTES.len()).filter(|&j| same_feature(region, ATTRIBUTES[j].feature)).collect();
            let pca = Pca::fit_keeping(&samples, TEXTURE_VARIANCE, indices.len())
                .with_context(|| format!("{} texture PCA", region.name()))?;
            let controls = DMatrix::from_fn(m, indices.len(), |i, j| attributes[(i, indices[j])]);
            let coefficients =
                DMatrix::from_fn(m, pca.modes(), |i, k| pca.basis.column(k).dot(&(samples.column(i) - &pca.mean)));
            let control =
                control_map(&controls, &coefficients, fit).with_context(|| format!("{} texture map", region.name()))?;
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
                map: control.map,
                control: control.choice,
                blend,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let covered: Vec<bool> = pixel_regions.iter().map(Option::is_some).collect();
    let (skin_tone, skin_tone_r2) = crate::skin_tone::SkinTone::fit(textures, attributes, &covered)?;
    Ok(TextureModel { mean, features, skin_tone, skin_tone_r2 })
}
