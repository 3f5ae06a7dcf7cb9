//! Procedural skin painting for the simulated scan database (design §2).
//!
//! Every scanner hit knows its *reference* position: the corresponding point on the
//! undeformed base head (mm, +Y up, face towards +Z, subject's left = +X). Painting in
//! reference space keeps the texture regions in exact correspondence across subjects.
//!
//! The paint is a pure function of (position, normal, per-subject state):
//! - skin from a small absorption model: a bright dermis reflectance attenuated by
//!   eumelanin (brown, strongest in blue), haemoglobin (red: absorbs green and blue)
//!   and carotene (yellow: absorbs blue);
//! - four feature regions (eyes, nose, mouth, chin) built from the landmarks as unions
//!   of soft capsules and boxy ellipsoids, partitioned so that their supports never
//!   overlap; the 30 texture attributes of the paper's Table 3 act only inside their own
//!   feature's region and blend smoothly to the subject's global skin at its edge;
//! - eyebrows as hundreds of thin curved hair strokes along the brow arc, eyelid shadow,
//!   under-eye darkness, lash line, crow's feet; nose redness and shine; lips with
//!   dark / natural / cosmetic colour and a darker fissure; mustache and beard stubble as
//!   hashed follicle dots;
//! - a bathing cap above a hairline 55–65 mm above the pupils and above the ears;
//! - a little value noise everywhere.
//!
//! All randomness comes from `seed` through streams that never look at attribute values,
//! so changing one attribute changes only its own region.

use std::collections::{BTreeMap, HashMap};

use anyhow::{anyhow, bail, Result};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A facial feature: the unit of local shape and texture control.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Feature {
    Eyes,
    Nose,
    Mouth,
    Chin,
}

impl Feature {
    pub const ALL: [Feature; 4] = [Feature::Eyes, Feature::Nose, Feature::Mouth, Feature::Chin];

    /// The feature's id, as the fitting's `Region` names it.
    pub fn name(self) -> &'static str {
        match self {
            Feature::Eyes => "eyes",
            Feature::Nose => "nose",
            Feature::Mouth => "mouth",
            Feature::Chin => "chin",
        }
    }
}

/// One texture attribute: a separate axis of its feature's texture attribute space.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AttributeDef {
    pub id: &'static str,
    pub feature: Feature,
    pub label: &'static str,
}

const fn def(id: &'static str, feature: Feature, label: &'static str) -> AttributeDef {
    AttributeDef { id, feature, label }
}

/// The 30 texture attributes of the paper's Table 3 (eyes 10, nose 5, mouth 9, chin 6);
/// the mouth ones are exactly Table 2.
pub const ATTRIBUTES: [AttributeDef; 30] = [
    def("eyes_skin_dark", Feature::Eyes, "Dark skin colour around the eyes"),
    def("eyes_skin_white", Feature::Eyes, "White skin colour around the eyes"),
    def("eyes_skin_yellowish", Feature::Eyes, "Yellowish skin colour around the eyes"),
    def("eyes_skin_reddish", Feature::Eyes, "Reddish skin colour around the eyes"),
    def("eyes_brow_darkness", Feature::Eyes, "Darkness of the eyebrows"),
    def("eyes_brow_thickness", Feature::Eyes, "Thickness (hair density and width) of the eyebrows"),
    def("eyes_lid_shadow", Feature::Eyes, "Shadow on the upper eyelids"),
    def("eyes_under_eye_darkness", Feature::Eyes, "Darkness under the eyes"),
    def("eyes_lash_line", Feature::Eyes, "Darkness of the eyelash / lid line"),
    def("eyes_wrinkles", Feature::Eyes, "Crow's-feet and under-eye wrinkles"),
    def("nose_skin_dark", Feature::Nose, "Dark skin colour of the nose"),
    def("nose_skin_white", Feature::Nose, "White skin colour of the nose"),
    def("nose_skin_yellowish", Feature::Nose, "Yellowish skin colour of the nose"),
    def("nose_redness", Feature::Nose, "Redness of the nose tip and alae"),
    def("nose_shine", Feature::Nose, "Shine (oiliness) of the nose"),
    def("mouth_skin_dark", Feature::Mouth, "Dark skin color"),
    def("mouth_skin_white", Feature::Mouth, "White skin color"),
    def("mouth_skin_yellowish", Feature::Mouth, "Yellowish skin color"),
    def("mouth_skin_reddish", Feature::Mouth, "Reddish skin color"),
    def("mouth_mustache_upper", Feature::Mouth, "Darkness of the mustache over upper lip"),
    def("mouth_mustache_lower", Feature::Mouth, "Darkness of the mustache below lower lip"),
    def("mouth_lip_dark", Feature::Mouth, "Dark lip color"),
    def("mouth_lip_natural_red", Feature::Mouth, "Natural red lip color"),
    def("mouth_lip_cosmetic_red", Feature::Mouth, "Cosmetic red lip color"),
    def("chin_skin_dark", Feature::Chin, "Dark skin colour of the chin"),
    def("chin_skin_white", Feature::Chin, "White skin colour of the chin"),
    def("chin_skin_yellowish", Feature::Chin, "Yellowish skin colour of the chin"),
    def("chin_skin_reddish", Feature::Chin, "Reddish skin colour of the chin"),
    def("chin_beard_darkness", Feature::Chin, "Darkness of the beard"),
    def("chin_beard_density", Feature::Chin, "Density of the beard"),
];

// Indices into ATTRIBUTES.
const EYES_SKIN: usize = 0;
const BROW_DARK: usize = 4;
const BROW_THICK: usize = 5;
const LID_SHADOW: usize = 6;
const UNDER_EYE: usize = 7;
const LASH_LINE: usize = 8;
const WRINKLES: usize = 9;
const NOSE_SKIN: usize = 10;
const NOSE_RED: usize = 13;
const NOSE_SHINE: usize = 14;
const MOUTH_SKIN: usize = 15;
const MUSTACHE_UP: usize = 19;
const MUSTACHE_LO: usize = 20;
const LIP_DARK: usize = 21;
const LIP_NATURAL: usize = 22;
const LIP_COSMETIC: usize = 23;
const CHIN_SKIN: usize = 24;
const BEARD_DARK: usize = 28;
const BEARD_DENSITY: usize = 29;

/// Per feature: indices of its (dark, white, yellowish, reddish) skin attributes.
const SKIN_ATTRS: [(usize, usize, usize, Option<usize>); 4] = [
    (EYES_SKIN, EYES_SKIN + 1, EYES_SKIN + 2, Some(EYES_SKIN + 3)),
    (NOSE_SKIN, NOSE_SKIN + 1, NOSE_SKIN + 2, None),
    (MOUTH_SKIN, MOUTH_SKIN + 1, MOUTH_SKIN + 2, Some(MOUTH_SKIN + 3)),
    (CHIN_SKIN, CHIN_SKIN + 1, CHIN_SKIN + 2, Some(CHIN_SKIN + 3)),
];

fn attribute_index(id: &str) -> Option<usize> {
    ATTRIBUTES.iter().position(|d| d.id == id)
}

/// Values in (0, 1], indexed like [`ATTRIBUTES`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AttributeValues(pub Vec<f64>);

impl AttributeValues {
    pub fn get(&self, id: &str) -> Option<f64> {
        attribute_index(id).and_then(|i| self.0.get(i).copied())
    }

    /// Sets one attribute; false when the id is unknown (or the vector is short).
    pub fn set(&mut self, id: &str, v: f64) -> bool {
        match attribute_index(id) {
            Some(i) if i < self.0.len() => {
                self.0[i] = v;
                true
            }
            _ => false,
        }
    }

    pub fn to_map(&self) -> BTreeMap<String, f64> {
        ATTRIBUTES.iter().zip(&self.0).map(|(d, v)| (d.id.to_string(), *v)).collect()
    }
}

/// Demographics the sampler and the painter need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demographics {
    pub male: bool,
    /// Years.
    pub age: f64,
    /// African, Asian, Caucasian weights (sum 1).
    pub ethnic: [f64; 3],
}

impl Demographics {
    fn mix(&self) -> [f64; 3] {
        let e = self.ethnic.map(|w| if w.is_finite() { w.max(0.0) } else { 0.0 });
        let s: f64 = e.iter().sum();
        if s > 1e-9 {
            e.map(|w| w / s)
        } else {
            [0.0, 0.0, 1.0]
        }
    }
}

/// The attribute values a subject of these demographics has on average. The painter
/// shifts a region's skin by how far its skin attributes lie from these, so the global
/// skin (from ancestry) and the sampled attributes agree.
pub fn expected_attributes(demo: &Demographics) -> [f64; 30] {
    let [af, asn, ca] = demo.mix();
    let male = if demo.male { 1.0 } else { 0.0 };
    let female = 1.0 - male;
    let age = demo.age.clamp(10.0, 90.0);
    let dark = 0.08 + 0.8 * af + 0.22 * asn;
    let white = 0.08 + 0.72 * ca + 0.3 * asn;
    let yellow = 0.12 + 0.6 * asn + 0.1 * af;
    let red = 0.2 + 0.35 * ca + 0.1 * asn + 0.08 * male;
    let mut e = [0.0; 30];
    for (f, &(d, w, y, r)) in SKIN_ATTRS.iter().enumerate() {
        e[d] = dark + [0.03, 0.0, 0.0, 0.0][f];
        e[w] = white - [0.02, 0.0, 0.0, 0.0][f];
        e[y] = yellow;
        if let Some(r) = r {
            e[r] = red + [0.0, 0.0, 0.03, 0.0][f];
        }
    }
    e[BROW_DARK] = 0.45 + 0.25 * (af + asn) + 0.1 * male;
    e[BROW_THICK] = 0.4 + 0.2 * male;
    e[LID_SHADOW] = 0.18 + 0.25 * female + 0.05 * af;
    e[UNDER_EYE] = (0.12 + 0.011 * (age - 17.0) + 0.08 * af).clamp(0.05, 0.9);
    e[LASH_LINE] = 0.35 + 0.2 * female;
    e[WRINKLES] = (0.04 + 0.016 * (age - 25.0)).clamp(0.03, 0.95);
    e[NOSE_RED] = 0.2 + 0.25 * ca + 0.004 * (age - 17.0);
    e[NOSE_SHINE] = 0.35 + 0.1 * male;
    e[MUSTACHE_UP] = 0.02 + 0.48 * male;
    e[MUSTACHE_LO] = 0.015 + 0.34 * male;
    e[LIP_DARK] = 0.12 + 0.55 * af + 0.1 * asn;
    e[LIP_NATURAL] = 0.55 + 0.15 * ca - 0.15 * af;
    e[LIP_COSMETIC] = 0.02 + 0.23 * female;
    e[BEARD_DARK] = 0.02 + 0.48 * male;
    e[BEARD_DENSITY] = 0.02 + 0.53 * male;
    e.map(|v| v.clamp(0.01, 1.0))
}

/// Plausible per-subject values: skin-colour attributes follow ancestry, beard and
/// mustache strong on men and near the minimum on women, eyelid shadow and cosmetic lip
/// colour more likely on women, under-eye darkness and wrinkles grow with age. Values
/// lie in [0.01, 1].
pub fn sample_attributes(demo: &Demographics, rng: &mut impl Rng) -> AttributeValues {
    let e = expected_attributes(demo);
    let mut v = vec![0.0; 30];
    for (i, out) in v.iter_mut().enumerate() {
        let sd = match i {
            BROW_DARK | BROW_THICK | LID_SHADOW | NOSE_SHINE => 0.15,
            UNDER_EYE | LASH_LINE | NOSE_RED | LIP_DARK | LIP_NATURAL => 0.12,
            WRINKLES => 0.08,
            _ => 0.04,
        };
        let n: f64 = Normal::new(0.0, sd).expect("valid sd").sample(rng);
        *out = e[i] + n;
    }
    // Facial hair and makeup are not Gaussian: some men shave clean, women have only
    // faint down, and only some women wear lipstick.
    let hair = [MUSTACHE_UP, MUSTACHE_LO, BEARD_DARK, BEARD_DENSITY];
    if demo.male {
        let clean = rng.gen::<f64>() < 0.25;
        for &i in &hair {
            v[i] = if clean { rng.gen_range(0.03..0.15) } else { e[i] + rng.gen_range(-0.3..0.4) };
        }
        v[LIP_COSMETIC] = rng.gen_range(0.01..0.06);
    } else {
        for &i in &hair {
            v[i] = rng.gen_range(0.01..0.05);
        }
        v[LIP_COSMETIC] = if rng.gen::<f64>() < 0.4 { rng.gen_range(0.35..0.9) } else { rng.gen_range(0.01..0.08) };
    }
    AttributeValues(v.into_iter().map(|x| x.clamp(0.01, 1.0)).collect())
}

// ---------------------------------------------------------------------------------------
// Small numeric helpers.

/// 0 below `e0`, 1 above `e1`, and the cubic 3t² − 2t³ between (also used by
/// `crate::skin_tone`).
#[inline]
pub(crate) fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

#[inline]
fn mul3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] * b[0], a[1] * b[1], a[2] * b[2]]
}

#[inline]
fn scale3(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[inline]
fn hash3(i: i64, j: i64, k: i64, salt: u64) -> u64 {
    mix64(
        (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (j as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f).rotate_left(21)
            ^ (k as u64).wrapping_mul(0x1656_67b1_9e37_79f9).rotate_left(42)
            ^ salt,
    )
}

#[inline]
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Trilinear value noise in [0, 1] with smooth interpolation; lattice spacing 1.
fn value_noise(x: f64, y: f64, z: f64, salt: u64) -> f64 {
    let (fx, fy, fz) = (x.floor(), y.floor(), z.floor());
    let (i, j, k) = (fx as i64, fy as i64, fz as i64);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (tx, ty, tz) = (s(x - fx), s(y - fy), s(z - fz));
    let c = |a: i64, b: i64, d: i64| unit(hash3(i + a, j + b, k + d, salt));
    let l = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let x00 = l(c(0, 0, 0), c(1, 0, 0), tx);
    let x10 = l(c(0, 1, 0), c(1, 1, 0), tx);
    let x01 = l(c(0, 0, 1), c(1, 0, 1), tx);
    let x11 = l(c(0, 1, 1), c(1, 1, 1), tx);
    l(l(x00, x10, ty), l(x01, x11, ty), tz)
}

const SRGB_LUT_SIZE: usize = 16384;

fn srgb_lut() -> &'static [u8] {
    static LUT: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    LUT.get_or_init(|| (0..=SRGB_LUT_SIZE).map(|i| linear_to_srgb_exact(i as f64 / SRGB_LUT_SIZE as f64)).collect())
}

#[inline]
fn linear_to_srgb(c: f64) -> u8 {
    let i = (c.clamp(0.0, 1.0) * SRGB_LUT_SIZE as f64 + 0.5) as usize;
    srgb_lut()[i.min(SRGB_LUT_SIZE)]
}

fn linear_to_srgb_exact(c: f64) -> u8 {
    let c = c.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0).round().clamp(0.0, 255.0) as u8
}

/// Distance from p to segment ab, and the parameter of the closest point.
#[inline]
fn seg_dist2d(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let (abx, aby) = (b[0] - a[0], b[1] - a[1]);
    let l2 = abx * abx + aby * aby;
    let t = if l2 > 1e-12 { (((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / l2).clamp(0.0, 1.0) } else { 0.0 };
    let (dx, dy) = (p[0] - a[0] - abx * t, p[1] - a[1] - aby * t);
    ((dx * dx + dy * dy).sqrt(), t)
}

#[inline]
fn seg_dist3d(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 > 1e-12 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p - (a + ab * t)).norm()
}

/// y(x) through sorted knots: cubic Hermite with finite-difference tangents, clamped to
/// the end values outside the knot range.
#[derive(Debug, Clone)]
struct Curve {
    xs: Vec<f64>,
    ys: Vec<f64>,
    ms: Vec<f64>,
}

impl Curve {
    fn new(mut pts: Vec<(f64, f64)>) -> Curve {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut xs: Vec<f64> = Vec::with_capacity(pts.len());
        let mut ys: Vec<f64> = Vec::with_capacity(pts.len());
        for (x, y) in pts {
            if let Some(&lx) = xs.last() {
                if x - lx < 1e-3 {
                    let n = ys.len();
                    ys[n - 1] = 0.5 * (ys[n - 1] + y);
                    continue;
                }
            }
            xs.push(x);
            ys.push(y);
        }
        let n = xs.len();
        let ms = (0..n)
            .map(|i| {
                if n < 2 {
                    0.0
                } else if i == 0 {
                    (ys[1] - ys[0]) / (xs[1] - xs[0])
                } else if i == n - 1 {
                    (ys[n - 1] - ys[n - 2]) / (xs[n - 1] - xs[n - 2])
                } else {
                    (ys[i + 1] - ys[i - 1]) / (xs[i + 1] - xs[i - 1])
                }
            })
            .collect();
        Curve { xs, ys, ms }
    }

    fn lo(&self) -> f64 {
        self.xs[0]
    }

    fn hi(&self) -> f64 {
        self.xs[self.xs.len() - 1]
    }

    fn eval(&self, x: f64) -> f64 {
        let n = self.xs.len();
        if n == 1 || x <= self.xs[0] {
            return self.ys[0];
        }
        if x >= self.xs[n - 1] {
            return self.ys[n - 1];
        }
        let i = self.xs.partition_point(|&k| k <= x).clamp(1, n - 1) - 1;
        let h = self.xs[i + 1] - self.xs[i];
        let t = (x - self.xs[i]) / h;
        let (t2, t3) = (t * t, t * t * t);
        (2.0 * t3 - 3.0 * t2 + 1.0) * self.ys[i]
            + (t3 - 2.0 * t2 + t) * h * self.ms[i]
            + (-2.0 * t3 + 3.0 * t2) * self.ys[i + 1]
            + (t3 - t2) * h * self.ms[i + 1]
    }
}

/// A 2D polyline resampled from a Catmull-Rom spline, parameterised by arc fraction.
#[derive(Debug, Clone)]
struct Arc2 {
    pts: Vec<[f64; 2]>,
    cum: Vec<f64>,
}

impl Arc2 {
    fn through(ctrl: &[[f64; 2]]) -> Arc2 {
        let n = ctrl.len();
        let get = |i: isize| -> [f64; 2] {
            let i = i.clamp(0, n as isize - 1) as usize;
            ctrl[i]
        };
        let mut pts = Vec::new();
        const SUB: usize = 16;
        for seg in 0..n - 1 {
            let (p0, p1, p2, p3) =
                (get(seg as isize - 1), get(seg as isize), get(seg as isize + 1), get(seg as isize + 2));
            for k in 0..SUB {
                let t = k as f64 / SUB as f64;
                let (t2, t3) = (t * t, t * t * t);
                let c = |a: f64, b: f64, c: f64, d: f64| {
                    0.5 * (2.0 * b
                        + (-a + c) * t
                        + (2.0 * a - 5.0 * b + 4.0 * c - d) * t2
                        + (-a + 3.0 * b - 3.0 * c + d) * t3)
                };
                pts.push([c(p0[0], p1[0], p2[0], p3[0]), c(p0[1], p1[1], p2[1], p3[1])]);
            }
        }
        pts.push(ctrl[n - 1]);
        let mut cum = vec![0.0];
        for w in pts.windows(2) {
            let d = ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt();
            cum.push(cum[cum.len() - 1] + d);
        }
        Arc2 { pts, cum }
    }

    fn length(&self) -> f64 {
        self.cum[self.cum.len() - 1]
    }

    /// Position and unit tangent at arc fraction s in [0, 1].
    fn at(&self, s: f64) -> ([f64; 2], [f64; 2]) {
        let total = self.length().max(1e-9);
        let d = s.clamp(0.0, 1.0) * total;
        let i = self.cum.partition_point(|&c| c <= d).clamp(1, self.pts.len() - 1) - 1;
        let seg = (self.cum[i + 1] - self.cum[i]).max(1e-12);
        let t = ((d - self.cum[i]) / seg).clamp(0.0, 1.0);
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        let (tx, ty) = (b[0] - a[0], b[1] - a[1]);
        let l = (tx * tx + ty * ty).sqrt().max(1e-12);
        ([a[0] + tx * t, a[1] + ty * t], [tx / l, ty / l])
    }
}

// ---------------------------------------------------------------------------------------
// Region supports.

#[derive(Debug, Clone)]
enum Shape {
    Capsule {
        a: Vector3<f64>,
        b: Vector3<f64>,
        r: f64,
    },
    /// A boxy ellipsoid |q|_4 <= 1 with q = (p - c) / axes.
    Blob {
        c: Vector3<f64>,
        axes: Vector3<f64>,
    },
}

impl Shape {
    /// Approximate distance (mm) outside the shape's inner boundary; <= 0 inside.
    fn excess(&self, p: &Vector3<f64>) -> f64 {
        match self {
            Shape::Capsule { a, b, r } => seg_dist3d(p, a, b) - r,
            Shape::Blob { c, axes } => {
                let q = (p - c).component_div(axes);
                let r4 = (q.x.powi(4) + q.y.powi(4) + q.z.powi(4)).sqrt().sqrt();
                (r4 - 1.0) * axes.min()
            }
        }
    }

    fn bounds(&self, margin: f64) -> (Vector3<f64>, Vector3<f64>) {
        match self {
            Shape::Capsule { a, b, r } => {
                let e = Vector3::repeat(r + margin);
                (a.inf(b) - e, a.sup(b) + e)
            }
            Shape::Blob { c, axes } => {
                let e = axes * (1.0 + margin / axes.min());
                (c - e, c + e)
            }
        }
    }
}

#[derive(Debug, Clone)]
struct Region {
    shapes: Vec<(Shape, Vector3<f64>, Vector3<f64>)>,
    margin: f64,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
}

impl Region {
    fn new(shapes: Vec<Shape>, margin: f64) -> Region {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        let shapes: Vec<_> = shapes
            .into_iter()
            .map(|s| {
                let (a, b) = s.bounds(margin);
                lo = lo.inf(&a);
                hi = hi.sup(&b);
                (s, a, b)
            })
            .collect();
        Region { shapes, margin, lo, hi }
    }

    #[inline]
    fn contains_box(&self, p: &Vector3<f64>) -> bool {
        p.x >= self.lo.x
            && p.y >= self.lo.y
            && p.z >= self.lo.z
            && p.x <= self.hi.x
            && p.y <= self.hi.y
            && p.z <= self.hi.z
    }

    /// Raw soft membership in [0, 1]: 1 inside, smooth fall-off over `margin`.
    fn mask(&self, p: &Vector3<f64>) -> f64 {
        if !self.contains_box(p) {
            return 0.0;
        }
        let mut best: f64 = 0.0;
        for (s, lo, hi) in &self.shapes {
            if p.x < lo.x || p.y < lo.y || p.z < lo.z || p.x > hi.x || p.y > hi.y || p.z > hi.z {
                continue;
            }
            let e = s.excess(p);
            if e <= 0.0 {
                return 1.0;
            }
            if e < self.margin {
                best = best.max(1.0 - smoothstep(0.0, self.margin, e));
            }
        }
        best
    }
}

// ---------------------------------------------------------------------------------------
// Skin model.

/// Subject skin chromophores: eumelanin, haemoglobin, carotene (arbitrary units).
#[derive(Debug, Clone, Copy)]
struct Chromophores {
    mel: f64,
    hb: f64,
    car: f64,
}

const DERMIS: [f64; 3] = [0.95, 0.85, 0.80];
const MU_MELANIN: [f64; 3] = [1.0, 1.4, 1.6];
const MU_HAEMOGLOBIN: [f64; 3] = [0.04, 0.55, 0.42];
const MU_CAROTENE: [f64; 3] = [0.0, 0.06, 0.5];

/// Linear RGB reflectance of skin with these chromophore amounts.
#[inline]
fn skin_reflectance(c: Chromophores) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        *o = DERMIS[k] * (-(c.mel * MU_MELANIN[k] + c.hb * MU_HAEMOGLOBIN[k] + c.car * MU_CAROTENE[k])).exp();
    }
    out
}

/// Local chromophore shift of a feature: melanin and haemoglobin multiply, carotene adds.
#[derive(Debug, Clone, Copy, Default)]
struct SkinShift {
    dmel: f64,
    dhb: f64,
    dcar: f64,
}

// ---------------------------------------------------------------------------------------
// Hair strokes and follicles.

#[derive(Debug, Clone)]
struct Stroke {
    p: [[f64; 2]; 3],
    hw: f64,
    rank: f64,
    /// Relative opacity (wrinkles) or 1 (hairs).
    strength: f64,
    bb: [f64; 4],
}

impl Stroke {
    fn new(p: [[f64; 2]; 3], hw: f64, rank: f64, strength: f64) -> Stroke {
        let mut s = Stroke { p, hw, rank, strength, bb: [0.0; 4] };
        s.bb = s.bounds();
        s
    }

    fn bounds(&self) -> [f64; 4] {
        let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for q in &self.p {
            b[0] = b[0].min(q[0] - self.hw);
            b[1] = b[1].min(q[1] - self.hw);
            b[2] = b[2].max(q[0] + self.hw);
            b[3] = b[3].max(q[1] + self.hw);
        }
        b
    }

    /// Coverage in [0, 1] at q: a tapered line of half-width hw at the root.
    #[inline]
    fn coverage(&self, q: [f64; 2]) -> f64 {
        if q[0] < self.bb[0] || q[1] < self.bb[1] || q[0] > self.bb[2] || q[1] > self.bb[3] {
            return 0.0;
        }
        let (d0, t0) = seg_dist2d(q, self.p[0], self.p[1]);
        let (d1, t1) = seg_dist2d(q, self.p[1], self.p[2]);
        let (d, t) = if d0 <= d1 { (d0, 0.5 * t0) } else { (d1, 0.5 + 0.5 * t1) };
        let hw = self.hw * (1.0 - 0.6 * t);
        if d >= hw {
            0.0
        } else {
            let x = d / hw;
            (1.0 - x * x) * (1.0 - 0.3 * t)
        }
    }
}

/// Uniform 2D bucket grid over stroke bounding boxes (CSR layout).
#[derive(Debug, Clone)]
struct Grid2 {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid2 {
    fn build(strokes: &[Stroke], cell: f64) -> Grid2 {
        let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for s in strokes {
            let sb = s.bounds();
            b = [b[0].min(sb[0]), b[1].min(sb[1]), b[2].max(sb[2]), b[3].max(sb[3])];
        }
        if strokes.is_empty() {
            b = [0.0, 0.0, cell, cell];
        }
        let nx = (((b[2] - b[0]) / cell).ceil() as usize).clamp(1, 4096);
        let ny = (((b[3] - b[1]) / cell).ceil() as usize).clamp(1, 4096);
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (k, s) in strokes.iter().enumerate() {
            let sb = s.bounds();
            let cx0 = (((sb[0] - b[0]) / cell).floor().max(0.0) as usize).min(nx - 1);
            let cx1 = (((sb[2] - b[0]) / cell).floor().max(0.0) as usize).min(nx - 1);
            let cy0 = (((sb[1] - b[1]) / cell).floor().max(0.0) as usize).min(ny - 1);
            let cy1 = (((sb[3] - b[1]) / cell).floor().max(0.0) as usize).min(ny - 1);
            for cy in cy0..=cy1 {
                for cx in cx0..=cx1 {
                    lists[cy * nx + cx].push(k as u32);
                }
            }
        }
        let mut start = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        start.push(0);
        for l in lists {
            items.extend(l);
            start.push(items.len() as u32);
        }
        Grid2 { x0: b[0], y0: b[1], cell, nx, ny, start, items }
    }

    #[inline]
    fn cell_items(&self, q: [f64; 2]) -> &[u32] {
        let fx = (q[0] - self.x0) / self.cell;
        let fy = (q[1] - self.y0) / self.cell;
        if fx < 0.0 || fy < 0.0 || fx >= self.nx as f64 || fy >= self.ny as f64 {
            return &[];
        }
        let c = fy as usize * self.nx + fx as usize;
        &self.items[self.start[c] as usize..self.start[c + 1] as usize]
    }
}

/// Coverage of hashed follicle dots at (a, b): one candidate per cell, jittered, visible
/// when its rank is below `threshold` (so raising the density only adds dots).
fn follicles(a: f64, b: f64, cell: f64, radius: f64, stretch: f64, threshold: f64, salt: u64) -> f64 {
    if threshold <= 0.0 {
        return 0.0;
    }
    let ia = (a / cell).floor() as i64;
    let ib = (b / cell).floor() as i64;
    let mut cov: f64 = 0.0;
    for di in -1..=1 {
        for dj in -1..=1 {
            let h = hash3(ia + di, ib + dj, 0x00f0_11c1, salt);
            if unit(h) >= threshold {
                continue;
            }
            let h2 = mix64(h ^ 0x5bd1_e995);
            let ja = (h2 & 0xffff) as f64 / 65535.0;
            let jb = ((h2 >> 16) & 0xffff) as f64 / 65535.0;
            let rs = ((h2 >> 32) & 0xffff) as f64 / 65535.0;
            let ca = ((ia + di) as f64 + 0.1 + 0.8 * ja) * cell;
            let cb = ((ib + dj) as f64 + 0.1 + 0.8 * jb) * cell;
            let r = radius * (0.7 + 0.6 * rs);
            let da = (a - ca) / r;
            let db = (b - cb) / (r * stretch);
            let d2 = da * da + db * db;
            if d2 < 1.0 {
                let c = 1.0 - d2;
                cov = cov.max(c * (2.0 - c));
            }
        }
    }
    cov
}

/// Projects p on the coordinate plane most facing the normal (tri-planar follicles).
#[inline]
fn follicle_plane(p: &Point3<f64>, n: &Vector3<f64>) -> (f64, f64, u64) {
    let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
    if az >= ax && az >= ay {
        (p.x, p.y, 0x11)
    } else if ax >= ay {
        (p.z, p.y, 0x22)
    } else {
        (p.x, p.z, 0x33)
    }
}

// ---------------------------------------------------------------------------------------
// Per-feature painting state.

/// One eye in mirrored coordinates u = sign·(x − midline), v = y.
#[derive(Debug, Clone)]
struct EyeSide {
    sign: f64,
    upper: Curve,
    lower: Curve,
    brow_lo: Curve,
    brow_hi: Curve,
    brow_u: (f64, f64),
    en_u: f64,
    ex_u: f64,
    strokes: Vec<Stroke>,
    grid: Grid2,
    wrinkles: Vec<Stroke>,
    wrinkle_box: [f64; 4],
}

#[derive(Debug, Clone)]
struct NoseState {
    prn: Vector3<f64>,
    al: [Vector3<f64>; 2],
    ridge: (Vector3<f64>, Vector3<f64>),
    tip_sigma: f64,
    al_sigma: f64,
    shine_sigma: f64,
}

#[derive(Debug, Clone)]
struct MouthState {
    upper: Curve,
    lower: Curve,
    fissure: Curve,
    nose_base: Curve,
    x0: f64,
    x1: f64,
    cx: f64,
    half_w: f64,
    al_half: f64,
    sl_y: f64,
    scale: f64,
    mustache_density: f64,
    lipstick: [f64; 3],
}

#[derive(Debug, Clone)]
struct Cap {
    color: [f64; 3],
    y_front: f64,
    y_side: f64,
    y_back: f64,
    cx: f64,
    cz: f64,
    soft: f64,
    wobble: f64,
    phase: f64,
    lo_y: f64,
}

impl Cap {
    fn weight(&self, p: &Point3<f64>) -> f64 {
        if p.y < self.lo_y {
            return 0.0;
        }
        let phi = (p.x - self.cx).atan2(p.z - self.cz);
        let a = phi.abs();
        let front = self.y_front + 0.1 * (self.y_front - self.y_side) * (a / 1.0).min(1.0).powi(2);
        let edge = if a < 1.0 {
            front
        } else if a < 1.6 {
            front + (self.y_side - front) * smoothstep(1.0, 1.6, a)
        } else if a < 1.95 {
            self.y_side
        } else {
            self.y_side + (self.y_back - self.y_side) * smoothstep(1.95, 2.6, a)
        };
        let edge = edge + self.wobble * (3.0 * phi + self.phase).sin();
        smoothstep(edge - self.soft, edge + self.soft, p.y)
    }
}

/// Paints one subject's skin in reference space. Immutable after construction, so it is
/// `Send + Sync` and `color` may be called from many threads.
#[derive(Debug, Clone)]
pub struct Painter {
    seed: u64,
    attrs: [f64; 30],
    skin: Chromophores,
    base_rgb: [f64; 3],
    shifts: [SkinShift; 4],
    regions: [Region; 4],
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    cx: f64,
    scale: f64,
    eyes: [EyeSide; 2],
    nose: NoseState,
    mouth: MouthState,
    hair: [f64; 3],
    beard_hair: [f64; 3],
    cap: Cap,
}

struct Landmarks<'a>(&'a HashMap<String, Point3<f64>>);

impl Landmarks<'_> {
    fn get(&self, name: &str) -> Result<Vector3<f64>> {
        let p = self.0.get(name).ok_or_else(|| anyhow!("painter: missing landmark `{name}`"))?;
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            bail!("painter: landmark `{name}` is not finite");
        }
        Ok(p.coords)
    }

    fn side(&self, name: &str, side: usize) -> Result<Vector3<f64>> {
        self.get(&format!("{name}_{}", if side == 0 { "l" } else { "r" }))
    }
}

fn rng_for(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

/// Plausible bathing-cap colours (linear RGB): white, light blue, royal blue, navy,
/// black, grey.
const CAP_COLOURS: [[f64; 3]; 6] = [
    [0.80, 0.80, 0.78],
    [0.30, 0.52, 0.80],
    [0.05, 0.14, 0.55],
    [0.02, 0.03, 0.12],
    [0.022, 0.022, 0.025],
    [0.30, 0.30, 0.31],
];

const LIPSTICKS: [[f64; 3]; 3] = [[0.50, 0.015, 0.04], [0.34, 0.02, 0.08], [0.58, 0.07, 0.07]];

impl Painter {
    /// Precomputes everything per subject: region shapes from the landmarks, eyebrow hair
    /// strokes, the bathing cap, the skin base colour. `seed` drives all randomness; no
    /// random stream depends on attribute values.
    pub fn new(
        landmarks: &HashMap<String, Point3<f64>>,
        attrs: &AttributeValues,
        demo: &Demographics,
        seed: u64,
    ) -> Result<Painter> {
        if attrs.0.len() != ATTRIBUTES.len() {
            bail!("painter: expected {} attribute values, got {}", ATTRIBUTES.len(), attrs.0.len());
        }
        let mut a = [0.0; 30];
        for (k, (&v, d)) in attrs.0.iter().zip(ATTRIBUTES.iter()).enumerate() {
            if !v.is_finite() {
                bail!("painter: attribute `{}` is not finite", d.id);
            }
            a[k] = v.clamp(0.0, 1.0);
        }
        let lm = Landmarks(landmarks);
        let side = |n: &str| -> Result<[Vector3<f64>; 2]> { Ok([lm.side(n, 0)?, lm.side(n, 1)?]) };
        let en = side("en")?;
        let ex = side("ex")?;
        let ch = side("ch")?;
        let al = side("al")?;
        let t = side("t")?;
        let ps = side("ps")?;
        let pi = side("pi")?;
        let s = ((ex[0] - ex[1]).norm() / 88.0).clamp(0.4, 2.5);
        let cx = 0.5 * (en[0].x + en[1].x);
        let mix = demo.mix();
        let expected = expected_attributes(demo);

        // Global skin: ancestry sets melanin (log-blend), individual variation from seed.
        let mut grng = rng_for(seed, 1);
        let n01 = Normal::new(0.0, 1.0).expect("valid");
        let ln_mel = mix[0] * 1.9f64.ln() + mix[1] * 0.45f64.ln() + mix[2] * 0.14f64.ln();
        let mel = (ln_mel + 0.15 * n01.sample(&mut grng)).exp();
        let hb = 0.5 * (0.15 * n01.sample(&mut grng)).exp() * if demo.male { 1.08 } else { 1.0 };
        let car = (0.22 + 0.35 * mix[1] + 0.05 * n01.sample(&mut grng)).max(0.0);
        let skin = Chromophores { mel, hb, car };
        let hair_pick: f64 = grng.gen();
        let blond_ok = mix[2];
        let hair = if hair_pick < 1.0 - 0.55 * blond_ok {
            [0.018, 0.015, 0.013]
        } else if hair_pick < 1.0 - 0.3 * blond_ok {
            [0.045, 0.028, 0.018]
        } else if hair_pick < 1.0 - 0.12 * blond_ok {
            [0.10, 0.06, 0.035]
        } else if hair_pick < 1.0 - 0.04 * blond_ok {
            [0.26, 0.17, 0.08]
        } else {
            [0.22, 0.07, 0.03]
        };
        let grey = smoothstep(35.0, 75.0, demo.age) * 0.6 * grng.gen::<f64>();
        let beard_hair = lerp3(hair, [0.32, 0.31, 0.30], grey);
        let cap_pick = (grng.gen::<f64>() * CAP_COLOURS.len() as f64) as usize;
        let cap_color = CAP_COLOURS[cap_pick.min(CAP_COLOURS.len() - 1)];
        let hairline = grng.gen_range(55.0..65.0) * s;
        let wobble_phase = grng.gen_range(0.0..std::f64::consts::TAU);
        let mustache_density = grng.gen_range(0.5..0.85);
        let lipstick = LIPSTICKS[(grng.gen::<f64>() * 3.0) as usize % 3];

        // Skin shifts per feature, relative to what these demographics expect.
        let mut shifts = [SkinShift::default(); 4];
        for (f, &(d, w, y, r)) in SKIN_ATTRS.iter().enumerate() {
            let dd = a[d] - expected[d];
            let dw = a[w] - expected[w];
            let dy = a[y] - expected[y];
            let dr = r.map(|r| a[r] - expected[r]).unwrap_or(0.0);
            shifts[f] = SkinShift { dmel: 0.9 * dd - 0.8 * dw, dhb: 1.2 * dr, dcar: 0.7 * dy };
        }

        // ----- regions
        let mut eye_shapes = Vec::new();
        for k in 0..2 {
            let bm = lm.side("brow_medial", k)?;
            let sci = lm.side("sci", k)?;
            let bml = lm.side("brow_mid_lateral", k)?;
            let bl = lm.side("brow_lateral", k)?;
            let elm = lm.side("eye_lower_medial", k)?;
            let ell = lm.side("eye_lower_lateral", k)?;
            let centre = (en[k] + ex[k]) * 0.5;
            let mut lat = ex[k] - en[k];
            lat.y = 0.0;
            let lat = if lat.norm() > 1e-9 { lat.normalize() } else { Vector3::x() * if k == 0 { 1.0 } else { -1.0 } };
            let cap = |a: Vector3<f64>, b: Vector3<f64>, r: f64| Shape::Capsule { a, b, r: r * s };
            eye_shapes.extend([
                cap(en[k], ex[k], 10.0),
                cap(elm, ell, 8.0),
                cap(bm, sci, 8.0),
                cap(sci, bml, 8.0),
                cap(bml, bl, 8.0),
                cap(centre, sci, 10.0),
                cap(en[k], bm, 7.0),
                cap(ex[k], bl, 8.0),
                cap(ex[k], ex[k] + lat * 14.0 * s, 8.0),
            ]);
        }
        let n = lm.get("n")?;
        let ridge = lm.get("nose_ridge")?;
        let supratip = lm.get("supratip")?;
        let prn = lm.get("prn")?;
        let sn = lm.get("sn")?;
        let sbal = side("sbal")?;
        let mut nose_shapes = vec![
            Shape::Capsule { a: n, b: ridge, r: 5.0 * s },
            Shape::Capsule { a: ridge, b: supratip, r: 6.0 * s },
            Shape::Capsule { a: supratip, b: prn, r: 7.0 * s },
            Shape::Capsule { a: prn, b: sn, r: 5.0 * s },
        ];
        for k in 0..2 {
            nose_shapes.push(Shape::Capsule { a: al[k], b: prn, r: 6.0 * s });
            nose_shapes.push(Shape::Capsule { a: al[k], b: sbal[k], r: 4.0 * s });
            nose_shapes.push(Shape::Capsule { a: sbal[k], b: sn, r: 4.0 * s });
        }
        let sl = lm.get("sl")?;
        let sto = lm.get("sto")?;
        let pg = lm.get("pg")?;
        let gn = lm.get("gn")?;
        let mcx = 0.5 * (ch[0].x + ch[1].x);
        let half_ch = 0.5 * (ch[0].x - ch[1].x).abs();
        let m_top = sn.y - 1.5 * s;
        let m_bot = sl.y;
        let mouth_shapes = vec![Shape::Blob {
            c: Vector3::new(mcx, 0.5 * (m_top + m_bot), sto.z - 6.0 * s),
            axes: Vector3::new(half_ch + 7.0 * s, (0.5 * (m_top - m_bot)).max(3.0 * s), 22.0 * s),
        }];
        let c_top = sl.y - 2.0 * s;
        let c_bot = gn.y - 3.0 * s;
        let mut chin_shapes = vec![Shape::Blob {
            c: Vector3::new(mcx, 0.5 * (c_top + c_bot), pg.z - 12.0 * s),
            axes: Vector3::new(half_ch + 2.0 * s, (0.5 * (c_top - c_bot)).max(3.0 * s), 26.0 * s),
        }];
        for k in 0..2 {
            let jf = lm.side("jaw_front", k)?;
            let j = lm.side("jaw", k)?;
            let go = lm.side("go", k)?;
            chin_shapes.push(Shape::Capsule { a: gn, b: jf, r: 9.0 * s });
            chin_shapes.push(Shape::Capsule { a: jf, b: j, r: 9.0 * s });
            chin_shapes.push(Shape::Capsule { a: j, b: go, r: 9.0 * s });
        }
        let regions = [
            Region::new(eye_shapes, 4.0 * s),
            Region::new(nose_shapes, 3.0 * s),
            Region::new(mouth_shapes, 4.0 * s),
            Region::new(chin_shapes, 4.0 * s),
        ];
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for r in &regions {
            lo = lo.inf(&r.lo);
            hi = hi.sup(&r.hi);
        }

        // ----- eyes
        let mut eyes = Vec::with_capacity(2);
        for k in 0..2 {
            let sign = if k == 0 { 1.0 } else { -1.0 };
            let uv = |p: Vector3<f64>| [sign * (p.x - cx), p.y];
            let pt = |p: Vector3<f64>| {
                let q = uv(p);
                (q[0], q[1])
            };
            let upper = Curve::new(vec![
                pt(en[k]),
                pt(lm.side("eye_upper_medial", k)?),
                pt(ps[k]),
                pt(lm.side("eye_upper_lateral", k)?),
                pt(ex[k]),
            ]);
            let lower = Curve::new(vec![
                pt(en[k]),
                pt(lm.side("eye_lower_medial", k)?),
                pt(pi[k]),
                pt(lm.side("eye_lower_lateral", k)?),
                pt(ex[k]),
            ]);
            let arc = Arc2::through(&[
                uv(lm.side("brow_medial", k)?),
                uv(lm.side("sci", k)?),
                uv(lm.side("brow_mid_lateral", k)?),
                uv(lm.side("brow_lateral", k)?),
            ]);
            let thick = a[BROW_THICK];
            let width_f = s * (0.75 + 0.5 * thick);
            let prof = |t: f64| (3.4 * (1.0 - t) + 1.3 * t) * (0.55 + 0.45 * smoothstep(0.0, 0.1, t));
            // Brow centre line sits a little below the arc in the middle (sci is the top).
            let frame = |t: f64| {
                let (p, tg) = arc.at(t);
                let up = [-tg[1], tg[0]];
                let up = if up[1] < 0.0 { [-up[0], -up[1]] } else { up };
                let hwb = width_f * prof(t);
                let off = 0.3 * hwb * (std::f64::consts::PI * t).sin();
                ([p[0] - up[0] * off, p[1] - up[1] * off], tg, up, hwb)
            };
            let mut lo_pts = Vec::new();
            let mut hi_pts = Vec::new();
            for i in 0..=48 {
                let (c, _, up, hwb) = frame(i as f64 / 48.0);
                lo_pts.push((c[0] - up[0] * hwb, c[1] - up[1] * hwb));
                hi_pts.push((c[0] + up[0] * hwb, c[1] + up[1] * hwb));
            }
            let brow_lo = Curve::new(lo_pts);
            let brow_hi = Curve::new(hi_pts);
            let brow_u = (arc.at(0.0).0[0], arc.at(1.0).0[0]);

            // Hair strokes: a fixed number of draws per stroke from the side's own stream.
            let mut srng = rng_for(seed, 10 + k as u64);
            const N_STROKES: usize = 520;
            let cdf: Vec<f64> = {
                let mut acc = vec![0.0];
                for i in 0..64 {
                    let v = prof((i as f64 + 0.5) / 64.0);
                    acc.push(acc[acc.len() - 1] + v);
                }
                let tot = acc[64];
                acc.into_iter().map(|x| x / tot).collect()
            };
            let mut strokes = Vec::with_capacity(N_STROKES);
            for _ in 0..N_STROKES {
                let r_s: f64 = srng.gen();
                let v: f64 = srng.gen::<f64>() + srng.gen::<f64>() - 1.0;
                let ang_n = n01.sample(&mut srng);
                let len_r: f64 = srng.gen();
                let bend_n = n01.sample(&mut srng);
                let rank: f64 = srng.gen();
                let hw_r: f64 = srng.gen();
                let i = cdf.partition_point(|&c| c <= r_s).clamp(1, 64) - 1;
                let frac = (r_s - cdf[i]) / (cdf[i + 1] - cdf[i]).max(1e-12);
                let tpos = (i as f64 + frac) / 64.0;
                let (c, tg, up, hwb) = frame(tpos);
                let root = [c[0] + up[0] * v * hwb, c[1] + up[1] * v * hwb];
                let theta =
                    ((1.0 - tpos) * 62.0 + tpos * 8.0 - 20.0 * v + 22.0 * (1.0 - tpos / 0.12).max(0.0) + 7.0 * ang_n)
                        .to_radians();
                let dir = [tg[0] * theta.cos() + up[0] * theta.sin(), tg[1] * theta.cos() + up[1] * theta.sin()];
                let perp = [dir[1], -dir[0]];
                let len = s * (3.6 + 2.6 * len_r) * (1.0 - 0.3 * tpos);
                let bend = (0.08 * bend_n + 0.1) * len;
                let p1 = [
                    root[0] + dir[0] * 0.5 * len + perp[0] * 0.35 * bend,
                    root[1] + dir[1] * 0.5 * len + perp[1] * 0.35 * bend,
                ];
                let p2 = [root[0] + dir[0] * len + perp[0] * bend, root[1] + dir[1] * len + perp[1] * bend];
                strokes.push(Stroke::new([root, p1, p2], s * (0.11 + 0.06 * hw_r), rank, 1.0));
            }
            // Only the strokes this thickness shows (the draws above are all made anyway).
            strokes.retain(|st| st.rank < 0.3 + 0.7 * thick);
            let grid = Grid2::build(&strokes, 1.0 * s);

            // Crow's feet fanning out from the outer corner, and two under-eye lines.
            let mut wrng = rng_for(seed, 20 + k as u64);
            let exu = uv(ex[k]);
            let enu = uv(en[k]);
            let mut wrinkles = Vec::new();
            for j in 0..7 {
                let off: f64 = wrng.gen_range(3.0..5.5);
                let dv = 1.5 * n01.sample(&mut wrng);
                let phi = (-42.0 + 84.0 * j as f64 / 6.0 + 6.0 * n01.sample(&mut wrng)).to_radians();
                let len = s * wrng.gen_range(5.0..11.0);
                let curl = 0.12 * n01.sample(&mut wrng) * len;
                let strength = wrng.gen_range(0.6..1.0);
                let root = [exu[0] + off * s, exu[1] + dv * s];
                let dir = [phi.cos(), phi.sin()];
                let perp = [-dir[1], dir[0]];
                let p1 = [
                    root[0] + dir[0] * 0.5 * len + perp[0] * 0.4 * curl,
                    root[1] + dir[1] * 0.5 * len + perp[1] * 0.4 * curl,
                ];
                let p2 = [root[0] + dir[0] * len + perp[0] * curl, root[1] + dir[1] * len + perp[1] * curl];
                wrinkles.push(Stroke::new([root, p1, p2], 0.45 * s, 0.0, strength));
            }
            for j in 0..2 {
                let depth = s * (4.0 + 2.0 * j as f64 + wrng.gen_range(0.0..1.0));
                let u0 = enu[0] + (exu[0] - enu[0]) * wrng.gen_range(0.15..0.3);
                let u1 = enu[0] + (exu[0] - enu[0]) * wrng.gen_range(0.75..0.95);
                let um = 0.5 * (u0 + u1);
                let p = [u0, um, u1]
                    .map(|u| [u, lower.eval(u) - depth * (0.8 + 0.2 * ((u - um) / (u1 - u0 + 1e-9)).cos())]);
                let strength = wrng.gen_range(0.4..0.7);
                wrinkles.push(Stroke::new(p, 0.4 * s, 0.0, strength));
            }
            let mut wb = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
            for w in &wrinkles {
                let b = w.bounds();
                wb = [wb[0].min(b[0]), wb[1].min(b[1]), wb[2].max(b[2]), wb[3].max(b[3])];
            }
            eyes.push(EyeSide {
                sign,
                upper,
                lower,
                brow_lo,
                brow_hi,
                brow_u,
                en_u: enu[0],
                ex_u: exu[0],
                strokes,
                grid,
                wrinkles,
                wrinkle_box: wb,
            });
        }
        let eyes: [EyeSide; 2] = eyes.try_into().map_err(|_| anyhow!("painter: eye sides"))?;

        // ----- nose
        let nose =
            NoseState { prn, al, ridge: (ridge, prn), tip_sigma: 7.0 * s, al_sigma: 5.0 * s, shine_sigma: 4.0 * s };

        // ----- mouth
        let xy = |p: Vector3<f64>| (p.x, p.y);
        let mut up_pts = vec![xy(ch[0]), xy(ch[1]), xy(lm.get("ls")?)];
        let mut lo_pts = vec![xy(ch[0]), xy(ch[1]), xy(lm.get("li")?)];
        let mut fi_pts = vec![xy(ch[0]), xy(ch[1]), xy(sto)];
        let mut nb_pts = vec![xy(sn)];
        for k in 0..2 {
            for name in ["upper_lip_lateral", "ls_lat", "cph"] {
                up_pts.push(xy(lm.side(name, k)?));
            }
            for name in ["lower_lip_lateral", "lower_lip_medial"] {
                lo_pts.push(xy(lm.side(name, k)?));
            }
            fi_pts.push(xy(lm.side("fissure", k)?));
            nb_pts.push(xy(sbal[k]));
            nb_pts.push(xy(al[k]));
        }
        let mouth = MouthState {
            upper: Curve::new(up_pts),
            lower: Curve::new(lo_pts),
            fissure: Curve::new(fi_pts),
            nose_base: Curve::new(nb_pts),
            x0: ch[0].x.min(ch[1].x),
            x1: ch[0].x.max(ch[1].x),
            cx: mcx,
            half_w: half_ch,
            al_half: 0.5 * (al[0].x - al[1].x).abs(),
            sl_y: sl.y,
            scale: s,
            mustache_density,
            lipstick,
        };

        // ----- cap: hairline above the pupils in front, above the ears at the sides.
        let pupil_y = 0.25 * (ps[0].y + ps[1].y + pi[0].y + pi[1].y);
        let tc = (t[0] + t[1]) * 0.5;
        let y_front = pupil_y + hairline;
        let y_side = (tc.y + 38.0 * s).min(y_front - 5.0 * s);
        let cap = Cap {
            color: cap_color,
            y_front,
            y_side,
            y_back: tc.y - 30.0 * s,
            cx: tc.x,
            cz: tc.z,
            soft: 1.5 * s,
            wobble: 1.0 * s,
            phase: wobble_phase,
            lo_y: tc.y - 34.0 * s,
        };

        Ok(Painter {
            seed,
            attrs: a,
            skin,
            base_rgb: skin_reflectance(skin),
            shifts,
            regions,
            lo,
            hi,
            cx,
            scale: s,
            eyes,
            nose,
            mouth,
            hair,
            beard_hair,
            cap,
        })
    }

    /// The partition of the regions: at most one feature has positive weight at p.
    fn partition(&self, p: &Vector3<f64>) -> Option<(usize, f64)> {
        if p.x < self.lo.x
            || p.y < self.lo.y
            || p.z < self.lo.z
            || p.x > self.hi.x
            || p.y > self.hi.y
            || p.z > self.hi.z
        {
            return None;
        }
        let m = [self.regions[0].mask(p), self.regions[1].mask(p), self.regions[2].mask(p), self.regions[3].mask(p)];
        let total: f64 = m.iter().sum();
        if total <= 0.0 {
            return None;
        }
        for (f, &mf) in m.iter().enumerate() {
            let w = mf - (total - mf);
            if w > 0.0 {
                return Some((f, w.min(1.0)));
            }
        }
        None
    }

    /// The region (feature) whose attributes influence point p, if any.
    pub fn region(&self, p: &Point3<f64>) -> Option<Feature> {
        self.partition(&p.coords).map(|(f, _)| Feature::ALL[f])
    }

    /// sRGB colour of the skin at a reference position with reference unit normal.
    pub fn color(&self, p: &Point3<f64>, normal: &Vector3<f64>) -> [u8; 3] {
        let rgb = match self.partition(&p.coords) {
            None => self.base_rgb,
            Some((f, w)) => self.paint_feature(f, w, p, normal),
        };
        // Fine skin noise: value noise at ~1.2, 3 and 9 mm.
        let q = p.coords / self.scale;
        let n1 = value_noise(q.x / 1.2, q.y / 1.2, q.z / 1.2, self.seed ^ 0xa1) - 0.5;
        let n2 = value_noise(q.x / 3.0, q.y / 3.0, q.z / 3.0, self.seed ^ 0xa2) - 0.5;
        let n3 = value_noise(q.x / 9.0, q.y / 9.0, q.z / 9.0, self.seed ^ 0xa3) - 0.5;
        let l = 1.0 + 0.06 * n1 + 0.07 * n2 + 0.05 * n3;
        let mut rgb = [rgb[0] * l * (1.0 + 0.04 * n3), rgb[1] * l, rgb[2] * l * (1.0 - 0.03 * n3)];
        let cw = self.cap.weight(p);
        if cw > 0.0 {
            let cap = scale3(self.cap.color, 1.0 + 0.05 * n2 + 0.03 * n3);
            rgb = lerp3(rgb, cap, cw);
        }
        rgb.map(linear_to_srgb)
    }

    fn paint_feature(&self, f: usize, w: f64, p: &Point3<f64>, n: &Vector3<f64>) -> [f64; 3] {
        let sh = self.shifts[f];
        let mut c = Chromophores {
            mel: self.skin.mel * (w * sh.dmel).exp(),
            hb: self.skin.hb * (w * sh.dhb).exp(),
            car: (self.skin.car + w * sh.dcar).max(0.0),
        };
        // Details (hair, lips, lines) fade in over a narrower band than the skin tone,
        // still exactly zero where the region's weight is zero.
        let wd = smoothstep(0.0, 0.35, w);
        match f {
            0 => {
                let mut rgb = skin_reflectance(c);
                self.paint_eyes(&mut rgb, wd, p);
                rgb
            }
            1 => {
                let nose = &self.nose;
                let g = |q: &Vector3<f64>, sig: f64| (-(p.coords - q).norm_squared() / (2.0 * sig * sig)).exp();
                let blob = g(&nose.prn, nose.tip_sigma)
                    .max(0.6 * g(&nose.al[0], nose.al_sigma))
                    .max(0.6 * g(&nose.al[1], nose.al_sigma));
                c.hb *= 1.0 + w * blob * 2.4 * self.attrs[NOSE_RED];
                let mut rgb = skin_reflectance(c);
                let d = seg_dist3d(&p.coords, &nose.ridge.0, &nose.ridge.1);
                let ridge = (-d * d / (2.0 * nose.shine_sigma * nose.shine_sigma)).exp();
                let facing = n.z.max(0.0).powi(6);
                let k = w * self.attrs[NOSE_SHINE] * ridge * facing * 0.12;
                for ch in rgb.iter_mut() {
                    *ch += k;
                }
                rgb
            }
            2 => self.paint_mouth(c, wd, p, n),
            _ => {
                let mut rgb = skin_reflectance(c);
                let dark = self.attrs[BEARD_DARK];
                let dens = self.attrs[BEARD_DENSITY];
                self.stubble(&mut rgb, wd, dark, dens, p, n, 0xbeed);
                rgb
            }
        }
    }

    /// Beard shadow plus follicle dots, weight w (region × zone).
    #[allow(clippy::too_many_arguments)]
    fn stubble(&self, rgb: &mut [f64; 3], w: f64, dark: f64, dens: f64, p: &Point3<f64>, n: &Vector3<f64>, salt: u64) {
        if w <= 0.0 {
            return;
        }
        let k = w * dark * (0.3 + 0.7 * dens) * 0.32;
        *rgb = mul3(*rgb, [1.0 - k, 1.0 - 0.95 * k, 1.0 - 0.8 * k]);
        let (pa, pb, plane) = follicle_plane(p, n);
        let s = self.scale;
        let cov = follicles(pa / s, pb / s, 0.85, 0.26, 1.3, dens, self.seed ^ salt ^ plane);
        if cov > 0.0 {
            let alpha = w * cov * dark.powf(0.8) * 0.95;
            *rgb = lerp3(*rgb, self.beard_hair, alpha);
        }
    }

    fn paint_eyes(&self, rgb: &mut [f64; 3], w: f64, p: &Point3<f64>) {
        let side = if p.x >= self.cx { 0 } else { 1 };
        let e = &self.eyes[side];
        let s = self.scale;
        let u = e.sign * (p.x - self.cx);
        let v = p.y;
        let a = &self.attrs;
        let span = (e.ex_u - e.en_u).max(1.0);
        let y_up = e.upper.eval(u);
        let y_lo = e.lower.eval(u);

        // Upper-lid shadow between the lid margin and the brow.
        let lat = smoothstep(e.en_u - 2.0 * s, e.en_u + 3.0 * s, u)
            * (1.0 - smoothstep(e.ex_u + 1.0 * s, e.ex_u + 7.0 * s, u));
        if lat > 0.0 {
            let y_b = e.brow_lo.eval(u);
            let h = y_b - y_up;
            if h > 1.0 * s {
                let t = (v - y_up) / h;
                let prof = smoothstep(-0.15, 0.02, t) * (1.0 - smoothstep(0.3, 1.0, t));
                let k = w * lat * prof * a[LID_SHADOW] * 0.5;
                if k > 0.0 {
                    *rgb = mul3(*rgb, [1.0 - 0.85 * k, 1.0 - k, 1.0 - 0.8 * k]);
                }
            }
            // Lash line along the upper margin, fainter along the lower one.
            let du = (v - y_up - 0.25 * s) / (0.55 * s);
            let dl = (v - y_lo) / (0.45 * s);
            let g = (-du * du).exp() + 0.35 * (-dl * dl).exp();
            let lat_l =
                smoothstep(e.en_u, e.en_u + 3.0 * s, u) * (1.0 - smoothstep(e.ex_u - 1.0 * s, e.ex_u + 1.5 * s, u));
            let k = w * lat_l * g * (0.15 + 0.85 * a[LASH_LINE]);
            if k > 0.0 {
                *rgb = lerp3(*rgb, scale3(self.hair, 0.6), (0.9 * k).min(1.0));
            }
        }

        // Under-eye darkness (strongest medially: the tear trough).
        let lat_u = smoothstep(e.en_u - 3.0 * s, e.en_u + 4.0 * s, u)
            * (1.0 - smoothstep(e.ex_u - 4.0 * s, e.ex_u + 4.0 * s, u));
        if lat_u > 0.0 {
            let dv = y_lo - v;
            let prof = smoothstep(0.3 * s, 2.0 * s, dv) * (1.0 - smoothstep(4.0 * s, 10.0 * s, dv));
            let medial = 1.2 - 0.5 * ((u - e.en_u) / span).clamp(0.0, 1.0);
            let k = w * lat_u * prof * medial * a[UNDER_EYE] * 0.45;
            if k > 0.0 {
                *rgb = mul3(*rgb, [1.0 - 0.8 * k, 1.0 - k, 1.0 - 0.7 * k]);
            }
        }

        // Crow's feet and under-eye lines.
        let wb = e.wrinkle_box;
        if u >= wb[0] && u <= wb[2] && v >= wb[1] && v <= wb[3] {
            let mut cov: f64 = 0.0;
            for st in &e.wrinkles {
                cov = cov.max(st.coverage([u, v]) * st.strength);
            }
            let k = w * cov * a[WRINKLES] * 0.25;
            if k > 0.0 {
                *rgb = scale3(*rgb, 1.0 - k);
            }
        }

        // Eyebrow: a faint shadow over the brow band, then the hair strokes.
        let dark = a[BROW_DARK];
        let thick = a[BROW_THICK];
        if u >= e.brow_u.0 - 3.0 * s && u <= e.brow_u.1 + 3.0 * s {
            let blo = e.brow_lo.eval(u);
            let bhi = e.brow_hi.eval(u);
            let band = smoothstep(blo - 1.0 * s, blo + 1.0 * s, v)
                * (1.0 - smoothstep(bhi - 1.0 * s, bhi + 1.0 * s, v))
                * smoothstep(e.brow_u.0 - 2.0 * s, e.brow_u.0 + 1.0 * s, u)
                * (1.0 - smoothstep(e.brow_u.1 - 1.0 * s, e.brow_u.1 + 2.0 * s, u));
            let k = w * band * 0.2 * (0.3 + 0.7 * dark) * (0.4 + 0.6 * thick);
            if k > 0.0 {
                *rgb = mul3(*rgb, [1.0 - 0.9 * k, 1.0 - k, 1.0 - k]);
            }
        }
        let items = e.grid.cell_items([u, v]);
        if !items.is_empty() {
            let mut trans = 1.0;
            for &i in items {
                let st = &e.strokes[i as usize];
                let c = st.coverage([u, v]);
                if c > 0.0 {
                    trans *= 1.0 - 0.92 * c;
                }
            }
            if trans < 1.0 {
                let alpha = w * (1.0 - trans) * (0.45 + 0.55 * dark);
                let f = (1.7 - 1.2 * dark).max(0.4);
                let col = [(self.hair[0] * f).min(0.5), (self.hair[1] * f).min(0.5), (self.hair[2] * f).min(0.5)];
                *rgb = lerp3(*rgb, col, alpha);
            }
        }
    }

    fn paint_mouth(&self, c: Chromophores, w: f64, p: &Point3<f64>, n: &Vector3<f64>) -> [f64; 3] {
        let m = &self.mouth;
        let s = m.scale;
        let a = &self.attrs;
        let mut rgb = skin_reflectance(c);
        let (x, y) = (p.x, p.y);
        let inside_x = x > m.x0 && x < m.x1;
        let y_up = m.upper.eval(x);
        let y_lo = m.lower.eval(x);

        // Mustache over the upper lip: between the vermilion border and the nose base,
        // narrowing from the mouth corners towards the alae.
        let ax = (x - m.cx).abs();
        let y_nb = m.nose_base.eval(x.clamp(m.nose_base.lo(), m.nose_base.hi())) - 1.5 * s;
        let t_up = ((y - y_up) / (y_nb - y_up).max(1.0)).clamp(0.0, 1.0);
        let lim_up = m.half_w + 1.0 * s + (m.al_half - m.half_w) * t_up;
        let zone_up = smoothstep(y_up + 0.1 * s, y_up + 1.0 * s, y)
            * (1.0 - smoothstep(y_nb - 2.5 * s, y_nb, y))
            * (1.0 - smoothstep(lim_up - 3.0 * s, lim_up + 1.5 * s, ax));
        // Below the lower lip down to the labiomental sulcus, narrowing downwards.
        let t_lo = ((y_lo - y) / (y_lo - m.sl_y).max(1.0)).clamp(0.0, 1.0);
        let lim_lo = m.half_w * (0.8 - 0.4 * t_lo);
        let zone_lo = smoothstep(y_lo - 0.1 * s, y_lo - 1.0 * s, y)
            * smoothstep(m.sl_y - 4.0 * s, m.sl_y - 1.0 * s, y)
            * (1.0 - smoothstep(lim_lo - 3.0 * s, lim_lo + 1.0 * s, ax));
        for (zone, dark, salt) in [(zone_up, a[MUSTACHE_UP], 0x3a11u64), (zone_lo, a[MUSTACHE_LO], 0x3a22)] {
            if zone > 0.0 {
                self.stubble(&mut rgb, w * zone, dark, m.mustache_density, p, n, salt);
            }
        }

        // Vermilion.
        if inside_x {
            let d = (y_up - y).min(y - y_lo);
            let lipm = smoothstep(-0.5 * s, 0.6 * s, d);
            if lipm > 0.0 {
                let lc = Chromophores {
                    mel: c.mel * 0.75 * (1.0 + 1.8 * a[LIP_DARK]) + 0.15 * a[LIP_DARK],
                    hb: c.hb * (1.6 + 3.2 * a[LIP_NATURAL]),
                    car: c.car * 0.5,
                };
                let mut lip = scale3(skin_reflectance(lc), 0.82);
                let y_f = m.fissure.eval(x);
                if y > y_f {
                    lip = scale3(lip, 0.9);
                }
                lip = lerp3(lip, m.lipstick, 0.85 * a[LIP_COSMETIC]);
                rgb = lerp3(rgb, lip, lipm * w);
            }
            let y_f = m.fissure.eval(x);
            let dy = (y - y_f) / (0.6 * s);
            let taper = smoothstep(m.x0, m.x0 + 3.0 * s, x) * (1.0 - smoothstep(m.x1 - 3.0 * s, m.x1, x));
            let g = (-dy * dy).exp() * taper * w;
            if g > 0.0 {
                rgb = scale3(rgb, 1.0 - 0.6 * g);
            }
        }
        rgb
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Synthetic face surface (mm): an ellipsoidal head with eye sockets, brow ridge,
    /// nose, lips and chin. None outside the front of the head.
    fn surface_z(x: f64, y: f64) -> Option<f64> {
        let q = 1.0 - (x / 75.0).powi(2) - ((y + 20.0) / 115.0).powi(2);
        if q <= 0.0 {
            return None;
        }
        let g = |dx: f64, dy: f64, sx: f64, sy: f64| (-(dx * dx) / (2.0 * sx * sx) - (dy * dy) / (2.0 * sy * sy)).exp();
        let mut z = 95.0 * q.sqrt() - 72.0;
        z -= 5.0 * g(x.abs() - 30.0, y - 1.0, 9.0, 7.0);
        z += 3.0 * g(x.abs() - 30.0, y - 20.0, 14.0, 5.0);
        let h = if y > 10.0 {
            4.0 * (-(y - 10.0) / 6.0).exp()
        } else if y > -30.0 {
            4.0 + 16.0 * (10.0 - y) / 40.0
        } else {
            6.0 + 14.0 * (-(y + 30.0).powi(2) / (2.0 * 8.0f64.powi(2))).exp()
        };
        let wdt = if y > -30.0 { 6.0 + 4.0 * (10.0 - y).max(0.0) / 40.0 } else { 10.0 };
        let fade = if y < -45.0 { (-(y + 45.0).powi(2) / 20.0).exp() } else { 1.0 };
        z += h * (-(x * x) / (2.0 * wdt * wdt)).exp() * fade;
        z += 6.0 * g(x.abs() - 14.0, y + 39.0, 5.0, 5.0);
        z += 5.0 * g(x, y + 65.0, 16.0, 8.0);
        z += 4.0 * g(x, y + 97.0, 15.0, 8.0);
        Some(z)
    }

    fn surface_point(x: f64, y: f64) -> Option<(Point3<f64>, Vector3<f64>)> {
        let z = surface_z(x, y)?;
        let e = 0.05;
        let dzx = (surface_z(x + e, y)? - surface_z(x - e, y)?) / (2.0 * e);
        let dzy = (surface_z(x, y + e)? - surface_z(x, y - e)?) / (2.0 * e);
        Some((Point3::new(x, y, z), Vector3::new(-dzx, -dzy, 1.0).normalize()))
    }

    fn synthetic_landmarks() -> HashMap<String, Point3<f64>> {
        let mid: [(&str, f64, f64); 16] = [
            ("g", 0.0, 18.0),
            ("n", 0.0, 10.0),
            ("se", 0.0, 4.0),
            ("prn", 0.0, -30.0),
            ("c", 0.0, -40.0),
            ("sn", 0.0, -45.0),
            ("ls", 0.0, -57.0),
            ("sto", 0.0, -65.0),
            ("li", 0.0, -73.0),
            ("sl", 0.0, -84.0),
            ("pg", 0.0, -97.0),
            ("gn", 0.0, -108.0),
            ("me", 0.0, -112.0),
            ("nose_ridge", 0.0, -12.0),
            ("supratip", 0.0, -24.0),
            ("forehead", 0.0, 50.0),
        ];
        let bi: [(&str, f64, f64); 35] = [
            ("sci", 30.0, 22.0),
            ("fz", 52.0, 12.0),
            ("ft", 48.0, 32.0),
            ("en", 16.0, 0.0),
            ("ex", 45.0, 2.0),
            ("ps", 30.0, 6.0),
            ("pi", 30.0, -5.0),
            ("mf", 9.0, 5.0),
            ("sbal", 6.0, -44.0),
            ("al", 17.0, -38.0),
            ("ch", 25.0, -65.0),
            ("cph", 5.0, -56.0),
            ("ls_lat", 11.0, -58.5),
            ("go", 56.0, -78.0),
            ("go_lat", 58.0, -70.0),
            ("ac", 14.0, -42.0),
            ("zy", 62.0, -20.0),
            ("t", 72.0, -10.0),
            ("or", 32.0, -12.0),
            ("brow_medial", 14.0, 17.0),
            ("brow_lateral", 54.0, 14.0),
            ("brow_mid_lateral", 43.0, 21.0),
            ("eye_upper_medial", 22.0, 4.5),
            ("eye_upper_lateral", 39.0, 5.0),
            ("eye_lower_medial", 22.0, -3.5),
            ("eye_lower_lateral", 39.0, -2.5),
            ("upper_lip_lateral", 19.0, -61.5),
            ("lower_lip_medial", 9.0, -72.5),
            ("lower_lip_lateral", 18.0, -69.5),
            ("fissure", 13.0, -65.5),
            ("jaw", 45.0, -95.0),
            ("jaw_front", 24.0, -104.0),
            ("jaw_upper", 55.0, -58.0),
            ("cheek", 40.0, -35.0),
            ("temple", 58.0, 30.0),
        ];
        let mut m = HashMap::new();
        let put = |m: &mut HashMap<String, Point3<f64>>, name: String, x: f64, y: f64| {
            let z = surface_z(x, y).expect("landmark on the synthetic surface");
            m.insert(name, Point3::new(x, y, z));
        };
        for (n, x, y) in mid {
            put(&mut m, n.to_string(), x, y);
        }
        for (n, x, y) in bi {
            put(&mut m, format!("{n}_l"), x, y);
            put(&mut m, format!("{n}_r"), -x, y);
        }
        m
    }

    fn demo(male: bool) -> Demographics {
        Demographics { male, age: 40.0, ethnic: [0.1, 0.1, 0.8] }
    }

    fn mid_values() -> AttributeValues {
        AttributeValues(vec![0.5; 30])
    }

    /// Dense samples over the face front (1 mm) and a coarse shell behind the face.
    fn face_grid(step: f64) -> Vec<(Point3<f64>, Vector3<f64>)> {
        let mut pts = Vec::new();
        let mut y = -130.0;
        while y <= 100.0 {
            let mut x = -80.0;
            while x <= 80.0 {
                if let Some(pn) = surface_point(x, y) {
                    pts.push(pn);
                    // The mirrored point at the back of the head.
                    let (p, n) = pn;
                    pts.push((Point3::new(p.x, p.y, -p.z - 150.0), Vector3::new(n.x, n.y, -n.z)));
                }
                x += step;
            }
            y += step;
        }
        pts
    }

    fn lum(c: [u8; 3]) -> f64 {
        0.2126 * c[0] as f64 + 0.7152 * c[1] as f64 + 0.0722 * c[2] as f64
    }

    #[test]
    fn attribute_table() {
        assert_eq!(ATTRIBUTES.len(), 30);
        let mut ids: Vec<&str> = ATTRIBUTES.iter().map(|d| d.id).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), 30, "ids unique");
        for d in &ATTRIBUTES {
            assert!(d.id.chars().all(|c| c.is_ascii_lowercase() || c == '_'), "{} snake_case", d.id);
            let prefix = serde_json::to_string(&d.feature).unwrap().trim_matches('"').to_string();
            assert!(d.id.starts_with(&format!("{prefix}_")), "{} prefixed by its feature", d.id);
        }
        let count = |f: Feature| ATTRIBUTES.iter().filter(|d| d.feature == f).count();
        assert_eq!(
            [count(Feature::Eyes), count(Feature::Nose), count(Feature::Mouth), count(Feature::Chin)],
            [10, 5, 9, 6]
        );
        let mouth: Vec<&str> = ATTRIBUTES.iter().filter(|d| d.feature == Feature::Mouth).map(|d| d.label).collect();
        assert_eq!(
            mouth,
            [
                "Dark skin color",
                "White skin color",
                "Yellowish skin color",
                "Reddish skin color",
                "Darkness of the mustache over upper lip",
                "Darkness of the mustache below lower lip",
                "Dark lip color",
                "Natural red lip color",
                "Cosmetic red lip color",
            ]
        );
        let mut v = mid_values();
        assert!(v.set("mouth_mustache_upper", 0.7));
        assert_eq!(v.get("mouth_mustache_upper"), Some(0.7));
        assert!(!v.set("nope", 0.1));
        assert_eq!(v.get("nope"), None);
        assert_eq!(v.to_map().len(), 30);
        assert_eq!(serde_json::to_string(&Feature::Chin).unwrap(), "\"chin\"");
    }

    #[test]
    fn sampling_follows_demographics() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut mean = |male: bool, ethnic: [f64; 3], id: &str| {
            let i = attribute_index(id).unwrap();
            let mut acc = 0.0;
            for k in 0..200 {
                let d = Demographics { male, age: 17.0 + (k % 50) as f64, ethnic };
                let v = sample_attributes(&d, &mut rng);
                assert_eq!(v.0.len(), 30);
                assert!(v.0.iter().all(|&x| x > 0.0 && x <= 1.0), "{v:?}");
                acc += v.0[i];
            }
            acc / 200.0
        };
        let cau = [0.0, 0.0, 1.0];
        let afr = [1.0, 0.0, 0.0];
        for id in ["mouth_mustache_upper", "mouth_mustache_lower", "chin_beard_darkness", "chin_beard_density"] {
            let (m, f) = (mean(true, cau, id), mean(false, cau, id));
            assert!(m > f + 0.2, "{id}: men {m} women {f}");
            assert!(f < 0.06, "{id}: women {f}");
        }
        assert!(mean(false, cau, "mouth_lip_cosmetic_red") > mean(true, cau, "mouth_lip_cosmetic_red") + 0.1);
        assert!(mean(false, cau, "eyes_lid_shadow") > mean(true, cau, "eyes_lid_shadow"));
        assert!(mean(true, afr, "mouth_skin_dark") > mean(true, cau, "mouth_skin_dark") + 0.5);
        assert!(mean(true, cau, "chin_skin_white") > mean(true, afr, "chin_skin_white") + 0.5);
        let old = expected_attributes(&Demographics { male: true, age: 65.0, ethnic: cau });
        let young = expected_attributes(&Demographics { male: true, age: 20.0, ethnic: cau });
        assert!(old[WRINKLES] > young[WRINKLES] + 0.4 && old[UNDER_EYE] > young[UNDER_EYE] + 0.3);
    }

    #[test]
    fn missing_landmark_is_named() {
        let mut lm = synthetic_landmarks();
        lm.remove("brow_mid_lateral_r");
        let err = Painter::new(&lm, &mid_values(), &demo(true), 1).unwrap_err();
        assert!(err.to_string().contains("brow_mid_lateral_r"), "{err}");
        let err = Painter::new(&synthetic_landmarks(), &AttributeValues(vec![0.5; 3]), &demo(true), 1).unwrap_err();
        assert!(err.to_string().contains("30"), "{err}");
    }

    #[test]
    fn painter_is_send_sync_and_deterministic() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<Painter>();
        let lm = synthetic_landmarks();
        let a = Painter::new(&lm, &mid_values(), &demo(true), 42).unwrap();
        let b = Painter::new(&lm, &mid_values(), &demo(true), 42).unwrap();
        let c = Painter::new(&lm, &mid_values(), &demo(true), 43).unwrap();
        let grid = face_grid(2.0);
        let mut differs = 0;
        for (p, n) in &grid {
            assert_eq!(a.color(p, n), b.color(p, n));
            assert_eq!(a.color(p, n), a.color(p, n));
            differs += (a.color(p, n) != c.color(p, n)) as usize;
        }
        assert!(differs > grid.len() / 4, "another seed gives another texture ({differs})");
    }

    #[test]
    fn regions_are_where_the_features_are() {
        let lm = synthetic_landmarks();
        let p = Painter::new(&lm, &mid_values(), &demo(true), 1).unwrap();
        let at = |x: f64, y: f64| p.region(&surface_point(x, y).unwrap().0);
        let pt = |n: &str| lm[n];
        let mid = |a: &str, b: &str| Point3::from((lm[a].coords + lm[b].coords) * 0.5);
        assert_eq!(p.region(&mid("ps_l", "pi_l")), Some(Feature::Eyes));
        assert_eq!(p.region(&pt("sci_r")), Some(Feature::Eyes));
        assert_eq!(p.region(&pt("prn")), Some(Feature::Nose));
        assert_eq!(p.region(&pt("al_l")), Some(Feature::Nose));
        assert_eq!(p.region(&pt("sto")), Some(Feature::Mouth));
        assert_eq!(p.region(&pt("ch_r")), Some(Feature::Mouth));
        assert_eq!(p.region(&mid("li", "sl")), Some(Feature::Mouth));
        assert_eq!(p.region(&mid("ls", "sn")), Some(Feature::Mouth));
        assert_eq!(p.region(&pt("pg")), Some(Feature::Chin));
        assert_eq!(p.region(&pt("gn")), Some(Feature::Chin));
        assert_eq!(at(0.0, 60.0), None, "forehead");
        assert_eq!(at(50.0, -40.0), None, "cheek");
        assert_eq!(p.region(&pt("t_l")), None, "ear");
    }

    #[test]
    fn each_attribute_is_local_to_its_region() {
        let lm = synthetic_landmarks();
        let grid = face_grid(1.0);
        for male in [true, false] {
            let d = Demographics { male, age: 45.0, ethnic: [0.2, 0.2, 0.6] };
            for (i, def) in ATTRIBUTES.iter().enumerate() {
                let mut lo = mid_values();
                let mut hi = mid_values();
                lo.0[i] = 0.2;
                hi.0[i] = 0.9;
                let a = Painter::new(&lm, &lo, &d, 99).unwrap();
                let b = Painter::new(&lm, &hi, &d, 99).unwrap();
                let mut changed = 0;
                for (p, n) in &grid {
                    if a.color(p, n) != b.color(p, n) {
                        changed += 1;
                        assert_eq!(a.region(p), Some(def.feature), "{} changed colour at {p:?}", def.id);
                        assert_eq!(b.region(p), Some(def.feature));
                    }
                }
                assert!(changed >= 20, "{} changed only {changed} points", def.id);
            }
        }
    }

    #[test]
    fn mustache_darkens_upper_lip_and_brows_are_darker_than_forehead() {
        let lm = synthetic_landmarks();
        let d = demo(true);
        let mut lo = mid_values();
        let mut hi = mid_values();
        lo.set("mouth_mustache_upper", 0.2);
        hi.set("mouth_mustache_upper", 0.9);
        let a = Painter::new(&lm, &lo, &d, 5).unwrap();
        let b = Painter::new(&lm, &hi, &d, 5).unwrap();
        let (ls, sn) = (lm["ls"].y, lm["sn"].y);
        let mut la = 0.0;
        let mut lb = 0.0;
        let mut k = 0.0;
        let mut y = ls + 2.0;
        while y < sn - 3.0 {
            let mut x = -12.0;
            while x <= 12.0 {
                let (p, n) = surface_point(x, y).unwrap();
                la += lum(a.color(&p, &n));
                lb += lum(b.color(&p, &n));
                k += 1.0;
                x += 0.25;
            }
            y += 0.25;
        }
        assert!(lb / k < la / k - 8.0, "mustache 0.9 {} vs 0.2 {}", lb / k, la / k);

        // Brows vs forehead on one painter.
        let p = Painter::new(&lm, &mid_values(), &d, 5).unwrap();
        let mean = |x0: f64, x1: f64, y0: f64, y1: f64| {
            let (mut acc, mut k) = (0.0, 0.0);
            let mut y = y0;
            while y <= y1 {
                let mut x = x0;
                while x <= x1 {
                    let (q, n) = surface_point(x, y).unwrap();
                    acc += lum(p.color(&q, &n));
                    k += 1.0;
                    x += 0.25;
                }
                y += 0.25;
            }
            acc / k
        };
        let brow = mean(20.0, 40.0, 17.0, 21.0);
        let forehead = mean(20.0, 40.0, 38.0, 44.0);
        assert!(brow < forehead - 20.0, "brow {brow} forehead {forehead}");
    }

    #[test]
    fn cap_covers_the_scalp_not_the_face_or_ears() {
        let lm = synthetic_landmarks();
        let p = Painter::new(&lm, &mid_values(), &demo(false), 3).unwrap();
        let pupil = 0.5 * (lm["ps_l"].y + lm["pi_l"].y);
        assert!(p.cap.y_front > pupil + 54.0 && p.cap.y_front < pupil + 66.0);
        let top = Point3::new(0.0, 95.0, 20.0);
        let forehead = surface_point(0.0, 40.0).unwrap().0;
        let ear = lm["t_l"];
        assert_eq!(p.cap.weight(&top), 1.0);
        assert_eq!(p.cap.weight(&forehead), 0.0);
        assert_eq!(p.cap.weight(&ear), 0.0);
        assert_eq!(p.cap.weight(&Point3::new(ear.x, ear.y + 28.0, ear.z)), 0.0, "ear top uncovered");
        assert_eq!(p.cap.weight(&Point3::new(0.0, ear.y, -150.0)), 1.0, "back of the head");
    }

    /// Paints preview images to /tmp/paint (run with --ignored and look at them).
    #[test]
    #[ignore]
    fn preview_images() {
        let lm = synthetic_landmarks();
        let out = std::path::Path::new("/tmp/paint");
        std::fs::create_dir_all(out).unwrap();
        let subjects = [
            ("front_man", Demographics { male: true, age: 45.0, ethnic: [0.0, 0.0, 1.0] }, 11u64),
            ("front_woman", Demographics { male: false, age: 30.0, ethnic: [0.0, 0.2, 0.8] }, 12),
            ("front_african", Demographics { male: true, age: 30.0, ethnic: [1.0, 0.0, 0.0] }, 13),
        ];
        for (name, d, seed) in subjects {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut attrs = sample_attributes(&d, &mut rng);
            if name == "front_man" {
                attrs.set("chin_beard_darkness", 0.8);
                attrs.set("chin_beard_density", 0.8);
                attrs.set("mouth_mustache_upper", 0.8);
                attrs.set("mouth_mustache_lower", 0.7);
            }
            let p = Painter::new(&lm, &attrs, &d, seed).unwrap();
            for (suffix, x0, y0, size) in
                [("", -120.0, -135.0, 240.0), ("_eye", 5.0, -15.0, 60.0), ("_mouth", -35.0, -95.0, 70.0)]
            {
                let n = 512u32;
                let start = std::time::Instant::now();
                let img = image::RgbImage::from_fn(n, n, |i, j| {
                    let x = x0 + size * (i as f64 + 0.5) / n as f64;
                    let y = y0 + size - size * (j as f64 + 0.5) / n as f64;
                    match surface_point(x, y) {
                        Some((q, nn)) => image::Rgb(p.color(&q, &nn)),
                        None => image::Rgb([40, 40, 40]),
                    }
                });
                eprintln!("{name}{suffix}: {:.0} ns/pixel", start.elapsed().as_nanos() as f64 / (n * n) as f64);
                img.save(out.join(format!("{name}{suffix}.png"))).unwrap();
            }
        }
        // Region map.
        let p = Painter::new(&lm, &mid_values(), &demo(true), 1).unwrap();
        let img = image::RgbImage::from_fn(512, 512, |i, j| {
            let x = -120.0 + 240.0 * (i as f64 + 0.5) / 512.0;
            let y = 105.0 - 240.0 * (j as f64 + 0.5) / 512.0;
            match surface_point(x, y) {
                Some((q, _)) => image::Rgb(match p.region(&q) {
                    Some(Feature::Eyes) => [200, 60, 60],
                    Some(Feature::Nose) => [60, 200, 60],
                    Some(Feature::Mouth) => [60, 60, 200],
                    Some(Feature::Chin) => [200, 200, 60],
                    None => [180, 180, 180],
                }),
                None => image::Rgb([40, 40, 40]),
            }
        });
        img.save(out.join("regions.png")).unwrap();
    }
}
