//! Who the subjects are: demographics exactly as the USF HumanID set the paper used
//! (§4: 126 men / 60 women, ages 17–68, 129 Caucasian, 37 African-American, 20 Asian),
//! and the MakeHuman target weights that give each of them a face of their own.

use std::collections::BTreeMap;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sex {
    Male,
    Female,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ancestry {
    Caucasian,
    AfricanAmerican,
    Asian,
}

impl Ancestry {
    /// Index into MakeHuman's ethnic weights (african, asian, caucasian).
    fn ethnic_index(self) -> usize {
        match self {
            Ancestry::AfricanAmerican => 0,
            Ancestry::Asian => 1,
            Ancestry::Caucasian => 2,
        }
    }
}

/// The small random rigid pose of a subject in the scanner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Rotation about x (pitch), y (yaw), z (roll), degrees, applied in z·y·x order.
    pub rotation_deg: [f64; 3],
    /// Translation after rotation (mm).
    pub translation_mm: [f64; 3],
}

impl Pose {
    pub fn isometry(&self) -> nalgebra::Isometry3<f64> {
        let [rx, ry, rz] = self.rotation_deg.map(f64::to_radians);
        let rotation = nalgebra::UnitQuaternion::from_euler_angles(rx, ry, rz);
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::from(nalgebra::Vector3::from(self.translation_mm)),
            rotation,
        )
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubjectSpec {
    pub id: String,
    pub sex: Sex,
    pub age: f64,
    pub ancestry: Ancestry,
    /// MakeHuman ethnic weights (african, asian, caucasian), summing to 1.
    pub ethnic_mix: [f64; 3],
    /// MakeHuman sex value: 1 = male, 0 = female.
    pub sex_value: f64,
    pub muscle: f64,
    pub weight: f64,
    /// Weights of the local face targets (name relative to `targets/`).
    pub local_targets: BTreeMap<String, f64>,
    pub pose: Pose,
    /// Seed of this subject's own random streams (texture, noise).
    pub seed: u64,
}

/// Demographic counts scaled from the USF proportions; exact for 186.
fn counts(total: usize, parts: &[usize]) -> Vec<usize> {
    let sum: usize = parts.iter().sum();
    let mut out: Vec<usize> = parts.iter().map(|&p| p * total / sum).collect();
    let mut rest = total - out.iter().sum::<usize>();
    for o in out.iter_mut() {
        if rest == 0 {
            break;
        }
        *o += 1;
        rest -= 1;
    }
    out
}

/// One axis of local variation: a decr/incr (or down/up, …) pair of targets, possibly
/// for both sides of the face.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Targets for the negative and positive directions, per side (one entry for
    /// midline targets, left and right for bilateral ones).
    pub sides: Vec<(String, String)>,
    pub mean: f64,
    pub sigma: f64,
    /// Held at `mean` instead of varying (an ablation, see
    /// `Generator::holding_at_mean`). Its draws are still made, so every other weight
    /// of every subject stays as it was.
    pub held_at_mean: bool,
}

impl Axis {
    /// Whether `pattern` is part of one of the axis' target names (`folder/name`).
    pub fn matches(&self, pattern: &str) -> bool {
        self.sides.iter().any(|(n, p)| n.contains(pattern) || p.contains(pattern))
    }
}

const OPPOSITES: [(&str, &str); 7] = [
    ("decr", "incr"),
    ("down", "up"),
    ("in", "out"),
    ("backward", "forward"),
    ("concave", "convex"),
    ("compress", "uncompress"),
    ("less", "more"),
];

/// Stems left out: pose-like shifts of the whole head, the age and fat morphs (age is a
/// macro), and sideways shifts of midline features, which no real face has.
fn excluded(folder: &str, stem: &str, pair: (&str, &str)) -> bool {
    let midline = !stem.starts_with("l-") && !stem.starts_with("r-");
    stem.starts_with("head-trans")
        || stem.starts_with("head-angle")
        || stem.starts_with("head-age")
        || stem.starts_with("head-fat")
        || (midline && stem.ends_with("-trans") && pair == ("in", "out") && folder != "head")
}

/// The spread of each folder's weights; calibrated with `population-report` so that the
/// measurements land near the published norms.
fn folder_sigma(folder: &str) -> f64 {
    match folder {
        "head" => 0.18,
        "ears" => 0.25,
        "forehead" => 0.2,
        "cheek" => 0.22,
        _ => 0.22,
    }
}

/// Mean weights of axes whose hm08 default is off the adult norms (found with
/// `population-report`): hm08's lips are full and high, its head long and wide, its nose
/// tip short. Keyed by the axis' stem (the target name without its direction word).
const AXIS_MEANS: [(&str, f64); 16] = [
    ("mouth/mouth-upperlip-height", -0.8),
    ("mouth/mouth-lowerlip-height", -0.7),
    ("mouth/mouth-upperlip-volume", -0.3),
    ("mouth/mouth-scale-horiz", 0.35),
    ("mouth/mouth-cupidsbow-width", -0.6),
    ("mouth/mouth-trans", -0.3),
    ("head/head-scale-depth", -0.9),
    ("head/head-back-scale-depth", -0.1),
    ("head/head-scale-horiz", -0.15),
    ("nose/nose-scale-depth", 0.3),
    ("nose/nose-scale-horiz", -0.35),
    ("forehead/forehead-temple", -0.5),
    ("chin/chin-height", 0.05),
    ("nose/nose-scale-vert", -0.3),
    ("eyes/eye-trans", -0.2),
    ("eyes/eye-scale", 0.15),
];

/// Finds the axes among the names of `targets/<folder>/…` (relative names).
pub fn local_axes(names_by_folder: &[(String, Vec<String>)]) -> Vec<Axis> {
    let mut axes = Vec::new();
    for (folder, names) in names_by_folder {
        let mut stems: BTreeMap<(String, &str, &str), Vec<String>> = BTreeMap::new();
        for name in names {
            let file = name.rsplit('/').next().unwrap_or(name);
            let Some((stem, word)) = file.rsplit_once('-') else { continue };
            for pair in OPPOSITES {
                if word == pair.0 || word == pair.1 {
                    stems.entry((stem.to_string(), pair.0, pair.1)).or_default().push(name.clone());
                }
            }
        }
        let mut bilateral: BTreeMap<String, Vec<(String, String)>> = BTreeMap::new();
        for ((stem, neg, pos), members) in &stems {
            if members.len() != 2 || excluded(folder, stem, (neg, pos)) {
                continue;
            }
            let find = |w: &str| members.iter().find(|m| m.ends_with(&format!("-{w}"))).cloned();
            let (Some(n), Some(p)) = (find(neg), find(pos)) else { continue };
            let generic = stem.strip_prefix("l-").or_else(|| stem.strip_prefix("r-"));
            match generic {
                Some(g) => bilateral.entry(format!("{g}-{neg}-{pos}")).or_default().push((n, p)),
                None => axes.push(Axis {
                    mean: axis_mean(&n),
                    sides: vec![(n, p)],
                    sigma: folder_sigma(folder),
                    held_at_mean: false,
                }),
            }
        }
        for (_, sides) in bilateral {
            axes.push(Axis { mean: axis_mean(&sides[0].0), sides, sigma: folder_sigma(folder), held_at_mean: false });
        }
    }
    axes
}

fn axis_mean(negative_target: &str) -> f64 {
    let stem =
        negative_target.rsplit_once('-').map_or(negative_target, |(s, _)| s).replace("/l-", "/").replace("/r-", "/");
    AXIS_MEANS.iter().find(|(s, _)| *s == stem).map_or(0.0, |&(_, m)| m)
}

fn truncated_normal(rng: &mut impl Rng, sigma: f64, limit: f64) -> f64 {
    let normal = Normal::new(0.0, sigma).expect("positive sigma");
    loop {
        let x: f64 = normal.sample(rng);
        if x.abs() <= limit {
            return x;
        }
    }
}

/// Samples `count` subjects. Deterministic in `seed`: the same seed gives the same
/// people in the same order.
pub fn sample_population(count: usize, seed: u64, axes: &[Axis]) -> Vec<SubjectSpec> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sexes = counts(count, &[126, 60]);
    let ancestries = counts(count, &[129, 37, 20]);
    let mut sex_list: Vec<Sex> =
        std::iter::repeat_n(Sex::Male, sexes[0]).chain(std::iter::repeat_n(Sex::Female, sexes[1])).collect();
    let mut ancestry_list: Vec<Ancestry> = std::iter::repeat_n(Ancestry::Caucasian, ancestries[0])
        .chain(std::iter::repeat_n(Ancestry::AfricanAmerican, ancestries[1]))
        .chain(std::iter::repeat_n(Ancestry::Asian, ancestries[2]))
        .collect();
    sex_list.shuffle(&mut rng);
    ancestry_list.shuffle(&mut rng);
    // A university population: most subjects are in their twenties, a long tail older.
    let log_age = Normal::new((27.0f64 - 16.0).ln(), 0.55).expect("valid");
    let mut ages: Vec<f64> = (0..count).map(|_| (16.0 + log_age.sample(&mut rng)).clamp(17.0, 68.0)).collect();
    if count >= 2 {
        // The stated range is exact: the youngest subject is 17 and the oldest 68.
        let (lo, hi) = extreme_indices(&ages);
        ages[lo] = 17.0;
        ages[hi] = 68.0;
    }
    let subject_seeds: Vec<u64> = (0..count).map(|_| rng.gen()).collect();
    (0..count)
        .map(|i| {
            let mut r = ChaCha8Rng::seed_from_u64(subject_seeds[i]);
            let ancestry = ancestry_list[i];
            let mut ethnic = [0.0; 3];
            // Lightly blended: 85–100 % of the stated ancestry, the rest split randomly.
            let main = r.gen_range(0.85..=1.0);
            let split: f64 = r.gen();
            let main_index = ancestry.ethnic_index();
            let others: Vec<usize> = (0..3).filter(|&k| k != main_index).collect();
            ethnic[main_index] = main;
            ethnic[others[0]] = (1.0 - main) * split;
            ethnic[others[1]] = (1.0 - main) * (1.0 - split);
            let sex = sex_list[i];
            let sex_value = match sex {
                Sex::Male => r.gen_range(0.9..=1.0),
                Sex::Female => r.gen_range(0.0..=0.1),
            };
            let muscle = (0.5 + truncated_normal(&mut r, 0.12, 0.4)).clamp(0.0, 1.0);
            let weight = (0.5 + truncated_normal(&mut r, 0.15, 0.45)).clamp(0.0, 1.0);
            let mut local_targets = BTreeMap::new();
            for axis in axes {
                let w = (axis.mean + truncated_normal(&mut r, axis.sigma, 1.0)).clamp(-1.0, 1.0);
                for (neg, pos) in &axis.sides {
                    // Faces are nearly symmetric: each side gets the shared value plus a
                    // little asymmetry.
                    let side = if axis.sides.len() > 1 {
                        (w + truncated_normal(&mut r, 0.04, 0.1)).clamp(-1.0, 1.0)
                    } else {
                        w
                    };
                    let side = if axis.held_at_mean { axis.mean } else { side };
                    let (name, value) = if side < 0.0 { (neg, -side) } else { (pos, side) };
                    if value > 1e-4 {
                        local_targets.insert(name.clone(), round(value, 4));
                    }
                }
            }
            let pose = Pose {
                rotation_deg: [0; 3].map(|_| round(truncated_normal(&mut r, 2.0, 5.0), 3)),
                translation_mm: [0; 3].map(|_| round(truncated_normal(&mut r, 3.0, 8.0), 3)),
            };
            SubjectSpec {
                id: format!("S{:03}", i + 1),
                sex,
                age: round(ages[i], 1),
                ancestry,
                ethnic_mix: ethnic.map(|e| round(e, 4)),
                sex_value: round(sex_value, 4),
                muscle: round(muscle, 4),
                weight: round(weight, 4),
                local_targets,
                pose,
                seed: r.gen(),
            }
        })
        .collect()
}

fn extreme_indices(values: &[f64]) -> (usize, usize) {
    let lo = (0..values.len()).min_by(|&a, &b| values[a].total_cmp(&values[b])).unwrap_or(0);
    let hi = (0..values.len()).filter(|&i| i != lo).max_by(|&a, &b| values[a].total_cmp(&values[b])).unwrap_or(0);
    (lo, hi)
}

pub fn round(x: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (x * f).round() / f
}

/// MakeHuman's age value in [0, 1] for an age in years (its piecewise-linear map:
/// 0 → 1 y, 0.1875 → 10 y, 0.5 → 25 y, 1 → 90 y).
pub fn age_value(years: f64) -> f64 {
    if years < 10.0 {
        (years - 1.0) / 9.0 * 0.1875
    } else if years < 25.0 {
        0.1875 + (years - 10.0) / 15.0 * 0.3125
    } else {
        0.5 + (years - 25.0) / 65.0 * 0.5
    }
}

/// The macro targets (relative names) and weights of a subject, following MakeHuman's
/// documented convention: ethnic × sex × age for `{ethnic}-{sex}-{age}`, and the same
/// product with muscle and weight factors for the `universal-…` targets.
pub fn macro_weights(spec: &SubjectSpec) -> Vec<(String, f64)> {
    let a = age_value(spec.age);
    let ages: Vec<(&str, f64)> = if a < 0.5 {
        let young = ((a - 0.1875) / 0.3125).max(0.0);
        let baby = (1.0 - a / 0.1875).max(0.0);
        let child = ((a / 0.1875).min(1.0) - young).max(0.0);
        vec![("baby", baby), ("child", child), ("young", young)]
    } else {
        let old = 2.0 * a - 1.0;
        vec![("young", 1.0 - old), ("old", old)]
    };
    let sexes = [("male", spec.sex_value), ("female", 1.0 - spec.sex_value)];
    let ethnic = [("african", spec.ethnic_mix[0]), ("asian", spec.ethnic_mix[1]), ("caucasian", spec.ethnic_mix[2])];
    let three = |m: f64| {
        let max = (2.0 * m - 1.0).max(0.0);
        let min = (1.0 - 2.0 * m).max(0.0);
        [("min", min), ("average", 1.0 - max - min), ("max", max)]
    };
    let mut out = Vec::new();
    for (s, ws) in sexes {
        for &(g, wa) in &ages {
            for (e, we) in ethnic {
                let w = we * ws * wa;
                if w > 1e-6 {
                    out.push((format!("macrodetails/{e}-{s}-{g}"), w));
                }
            }
            for (m, wm) in three(spec.muscle) {
                for (wt, ww) in three(spec.weight) {
                    let w = ws * wa * wm * ww;
                    if w > 1e-6 {
                        out.push((format!("macrodetails/universal-{s}-{g}-{m}muscle-{wt}weight"), w));
                    }
                }
            }
        }
    }
    out
}

/// Every target a subject is morphed by: macros then local targets.
pub fn all_weights(spec: &SubjectSpec) -> Vec<(String, f64)> {
    let mut w = macro_weights(spec);
    w.extend(spec.local_targets.iter().map(|(k, v)| (k.clone(), *v)));
    w
}

/// The macro targets any subject can use (for loading them once).
pub fn all_macro_names() -> Vec<String> {
    let mut names = Vec::new();
    for s in ["male", "female"] {
        for g in ["baby", "child", "young", "old"] {
            for e in ["african", "asian", "caucasian"] {
                names.push(format!("macrodetails/{e}-{s}-{g}"));
            }
            for m in ["min", "average", "max"] {
                for w in ["min", "average", "max"] {
                    names.push(format!("macrodetails/universal-{s}-{g}-{m}muscle-{w}weight"));
                }
            }
        }
    }
    names
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demographics_are_exactly_those_of_the_usf_database() {
        let people = sample_population(186, 1, &[]);
        let count = |f: &dyn Fn(&SubjectSpec) -> bool| people.iter().filter(|p| f(p)).count();
        assert_eq!(count(&|p| p.sex == Sex::Male), 126);
        assert_eq!(count(&|p| p.sex == Sex::Female), 60);
        assert_eq!(count(&|p| p.ancestry == Ancestry::Caucasian), 129);
        assert_eq!(count(&|p| p.ancestry == Ancestry::AfricanAmerican), 37);
        assert_eq!(count(&|p| p.ancestry == Ancestry::Asian), 20);
        let min = people.iter().map(|p| p.age).fold(f64::MAX, f64::min);
        let max = people.iter().map(|p| p.age).fold(f64::MIN, f64::max);
        assert_eq!((min, max), (17.0, 68.0));
        for p in &people {
            let sum: f64 = p.ethnic_mix.iter().sum();
            assert!((sum - 1.0).abs() < 1e-3);
            assert!(p.ethnic_mix[p.ancestry.ethnic_index()] >= 0.85);
        }
    }

    #[test]
    fn macro_weights_follow_the_makehuman_convention() {
        assert!((age_value(25.0) - 0.5).abs() < 1e-12);
        assert!((age_value(90.0) - 1.0).abs() < 1e-12);
        let mut spec = sample_population(1, 7, &[]).remove(0);
        spec.age = 57.5; // age value 0.75: young and old halves
        spec.sex_value = 1.0;
        spec.ethnic_mix = [0.0, 0.0, 1.0];
        let w: BTreeMap<String, f64> = macro_weights(&spec).into_iter().collect();
        assert!((w["macrodetails/caucasian-male-young"] - 0.5).abs() < 1e-9);
        assert!((w["macrodetails/caucasian-male-old"] - 0.5).abs() < 1e-9);
        let universal: f64 = w.iter().filter(|(k, _)| k.contains("universal")).map(|(_, v)| v).sum();
        assert!((universal - 1.0).abs() < 1e-9, "universal weights sum to the sex × age weight");
    }

    #[test]
    fn axes_pair_opposites_and_join_sides() {
        let names = vec![
            (
                "nose".to_string(),
                vec![
                    "nose/nose-width1-decr".into(),
                    "nose/nose-width1-incr".into(),
                    "nose/nose-trans-in".into(),
                    "nose/nose-trans-out".into(),
                ],
            ),
            (
                "eyes".to_string(),
                vec![
                    "eyes/l-eye-scale-decr".into(),
                    "eyes/l-eye-scale-incr".into(),
                    "eyes/r-eye-scale-decr".into(),
                    "eyes/r-eye-scale-incr".into(),
                ],
            ),
        ];
        let axes = local_axes(&names);
        assert_eq!(axes.len(), 2, "{axes:?}");
        assert_eq!(axes[0].sides, vec![("nose/nose-width1-decr".to_string(), "nose/nose-width1-incr".to_string())]);
        assert_eq!(axes[1].sides.len(), 2);
    }

    #[test]
    fn same_seed_same_people_other_seed_other_people() {
        assert_eq!(sample_population(20, 5, &[]), sample_population(20, 5, &[]));
        assert_ne!(sample_population(20, 5, &[]), sample_population(20, 6, &[]));
    }
}
