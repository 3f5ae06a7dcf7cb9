//! The database of typical features (paper §8: "importing typical features from a
//! database"): per feature, the centres of k-means clusters of the examples in their
//! standardized measurement and attribute space, each with its control values, the mean
//! eigen-coefficients of its members, and a name saying how it differs from the average.

use anyhow::{ensure, Result};
use nalgebra::DMatrix;
use serde_json::{json, Value};

use crate::anthropometry::MEASUREMENTS;
use crate::fit::generic::Region;
use crate::population::paint::ATTRIBUTES;
use crate::synth::build::{FeatureShape, FeatureTexture};

/// Presets per feature (the issue asks for 6–8).
pub const PRESETS_PER_FEATURE: usize = 6;
const LLOYD_ROUNDS: usize = 100;

/// One typical feature.
#[derive(Debug, Clone)]
pub struct Preset {
    pub id: String,
    pub name: String,
    pub feature: Region,
    /// (measurement id, value in its unit), the feature's measurements in order.
    pub measurements: Vec<(&'static str, f64)>,
    /// (attribute id, value).
    pub attributes: Vec<(&'static str, f64)>,
    pub shape_coefficients: Vec<f64>,
    pub texture_coefficients: Vec<f64>,
    /// How many examples the cluster holds.
    pub members: usize,
}

impl Preset {
    pub fn manifest(&self) -> Value {
        json!({
            "id": self.id,
            "name": self.name,
            "feature": self.feature.name(),
            "members": self.members,
            "measurements": self.measurements.iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
            "attributes": self.attributes.iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
        })
    }
}

/// Restarts of k-means; the best clustering (least within-cluster variance) is kept.
const RESTARTS: usize = 32;

/// k-means on the rows of `x`: k-means++ seeding from a fixed-seed generator, Lloyd
/// iterations, the best of [`RESTARTS`] runs among those whose every cluster holds at
/// least `min_members` rows (a "typical" feature is not one outlier), or the best of all
/// if none does. Returns each row's cluster. Deterministic.
fn kmeans(x: &DMatrix<f64>, k: usize, min_members: usize) -> Vec<usize> {
    use rand::{Rng, SeedableRng};
    let (m, d) = x.shape();
    let rows: Vec<Vec<f64>> = (0..m).map(|i| x.row(i).iter().copied().collect()).collect();
    let dist = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q).powi(2)).sum::<f64>();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    let mut best: Option<(bool, f64, Vec<usize>)> = None;
    for _ in 0..RESTARTS {
        let mut centres: Vec<Vec<f64>> = vec![rows[rng.gen_range(0..m)].clone()];
        while centres.len() < k {
            let weights: Vec<f64> =
                rows.iter().map(|r| centres.iter().map(|c| dist(r, c)).fold(f64::INFINITY, f64::min)).collect();
            let total: f64 = weights.iter().sum();
            let mut pick = rng.gen_range(0.0..total.max(f64::MIN_POSITIVE));
            let mut chosen = m - 1;
            for (i, w) in weights.iter().enumerate() {
                if pick < *w {
                    chosen = i;
                    break;
                }
                pick -= w;
            }
            centres.push(rows[chosen].clone());
        }
        let mut assignment = vec![usize::MAX; m];
        for _ in 0..LLOYD_ROUNDS {
            let new: Vec<usize> = rows
                .iter()
                .map(|r| (0..k).min_by(|&a, &b| dist(r, &centres[a]).total_cmp(&dist(r, &centres[b]))).expect("k > 0"))
                .collect();
            if new == assignment {
                break;
            }
            assignment = new;
            for (c, centre) in centres.iter_mut().enumerate() {
                let members: Vec<usize> = (0..m).filter(|&i| assignment[i] == c).collect();
                if !members.is_empty() {
                    *centre = (0..d)
                        .map(|j| members.iter().map(|&i| rows[i][j]).sum::<f64>() / members.len() as f64)
                        .collect();
                }
            }
        }
        let inertia: f64 = (0..m).map(|i| dist(&rows[i], &centres[assignment[i]])).sum();
        let balanced = (0..k).all(|c| assignment.iter().filter(|&&a| a == c).count() >= min_members);
        let better = match &best {
            None => true,
            Some((b_bal, b_inertia, _)) => (balanced && !b_bal) || (balanced == *b_bal && inertia < *b_inertia),
        };
        if better {
            best = Some((balanced, inertia, assignment));
        }
    }
    best.expect("at least one restart").2
}

/// The presets of one feature.
pub fn find_presets(
    region: Region,
    shape: &FeatureShape,
    measurements: &DMatrix<f64>,
    texture: &FeatureTexture,
    attributes: &DMatrix<f64>,
    shape_coefficients: &DMatrix<f64>,
    texture_coefficients: &DMatrix<f64>,
) -> Result<Vec<Preset>> {
    let m = measurements.nrows();
    let k = PRESETS_PER_FEATURE.min(m);
    ensure!(k > 0, "no examples");
    // Standardize every control so that millimetres, degrees and attribute values weigh
    // alike; shape counts twice the texture, as the shape is what a preset is chosen for.
    let columns: Vec<(Vec<f64>, f64)> = shape
        .measurements
        .iter()
        .map(|&j| ((0..m).map(|i| measurements[(i, j)]).collect(), 1.0))
        .chain(texture.attributes.iter().map(|&j| ((0..m).map(|i| attributes[(i, j)]).collect(), 0.5)))
        .collect();
    let z: Vec<(Vec<f64>, f64, f64)> = columns
        .iter()
        .map(|(c, w)| {
            let mean = c.iter().sum::<f64>() / m as f64;
            let sd = (c.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m as f64 - 1.0)).sqrt().max(1e-12);
            (c.iter().map(|v| w * (v - mean) / sd).collect(), mean, sd)
        })
        .collect();
    let x = DMatrix::from_fn(m, z.len(), |i, j| z[j].0[i]);
    let assignment = kmeans(&x, k, (m / 20).max(1));
    let mut clusters: Vec<Vec<usize>> = (0..k).map(|c| (0..m).filter(|&i| assignment[i] == c).collect()).collect();
    clusters.retain(|c| !c.is_empty());
    // Largest cluster first; ties by first member, so the order is deterministic.
    clusters.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    let mean_of =
        |rows: &[usize], f: &dyn Fn(usize) -> f64| rows.iter().map(|&i| f(i)).sum::<f64>() / rows.len() as f64;
    Ok(clusters
        .iter()
        .enumerate()
        .map(|(c, members)| {
            let measured: Vec<(&'static str, f64)> = shape
                .measurements
                .iter()
                .map(|&j| (MEASUREMENTS[j].id, mean_of(members, &|i| measurements[(i, j)])))
                .collect();
            let attrs: Vec<(&'static str, f64)> = texture
                .attributes
                .iter()
                .map(|&j| (ATTRIBUTES[j].id, mean_of(members, &|i| attributes[(i, j)])))
                .collect();
            let sd_from_mean = |q: usize, value: f64| (value - z[q].1) / z[q].2;
            let shape_sds: Vec<(&str, f64)> = shape
                .measurements
                .iter()
                .enumerate()
                .map(|(q, &j)| (MEASUREMENTS[j].label, sd_from_mean(q, measured[q].1)))
                .collect();
            let texture_sds: Vec<(&str, f64)> = texture
                .attributes
                .iter()
                .enumerate()
                .map(|(a, &j)| (ATTRIBUTES[j].label, sd_from_mean(shape.measurements.len() + a, attrs[a].1)))
                .collect();
            Preset {
                id: format!("{}-{}", region.name(), c + 1),
                name: preset_name(region, c + 1, &shape_sds, &texture_sds),
                feature: region,
                measurements: measured,
                attributes: attrs,
                shape_coefficients: (0..shape_coefficients.ncols())
                    .map(|q| mean_of(members, &|i| shape_coefficients[(i, q)]))
                    .collect(),
                texture_coefficients: (0..texture_coefficients.ncols())
                    .map(|q| mean_of(members, &|i| texture_coefficients[(i, q)]))
                    .collect(),
                members: members.len(),
            }
        })
        .collect())
}

/// A texture attribute at least this many SDs from the mean is named too: importing the
/// preset's texture brings it along (a dark nose onto a light face), and the name is
/// what the user chooses by.
const NAMED_ATTRIBUTE_SD: f64 = 1.0;

/// "Nose 3: large nasal root depth (+1.6 SD), large … (+1.4 SD); dark skin colour of the
/// nose (+1.2 SD)": the two most distinctive measurements, then the most distinctive
/// texture attribute when it is [`NAMED_ATTRIBUTE_SD`] or more from the mean. `shape` and
/// `texture` are (label, SDs from the mean) in the feature's order; ties go to the
/// first.
fn preset_name(region: Region, number: usize, shape: &[(&str, f64)], texture: &[(&str, f64)]) -> String {
    let by_distinctness = |list: &[(&str, f64)]| {
        let mut sorted: Vec<(usize, f64)> = list.iter().map(|&(_, s)| s).enumerate().collect();
        sorted.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()).then(a.0.cmp(&b.0)));
        sorted
    };
    let words: Vec<String> = by_distinctness(shape)
        .iter()
        .take(2)
        .map(|&(q, s)| {
            let label = shape[q].0.to_lowercase();
            format!("{} {label} ({s:+.1} SD)", if s >= 0.0 { "large" } else { "small" })
        })
        .collect();
    let mut name = format!("{} {number}: {}", capitalized(region.name()), words.join(", "));
    if let Some(&(a, s)) = by_distinctness(texture).first().filter(|(_, s)| s.abs() >= NAMED_ATTRIBUTE_SD) {
        name.push_str(&format!("; {} ({s:+.1} SD)", texture[a].0.to_lowercase()));
    }
    name
}

fn capitalized(s: &str) -> String {
    let mut c = s.chars();
    c.next().map(|f| f.to_uppercase().collect::<String>() + c.as_str()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_preset_is_named_by_its_two_most_distinctive_measurements_and_a_distinctive_texture() {
        let shape = [("Nose width", 0.4), ("Nasal root depth", 1.6), ("Nose height", -1.5)];
        assert_eq!(
            preset_name(Region::Nose, 3, &shape, &[("Nose shine", 0.9), ("Dark skin colour of the nose", -0.2)]),
            "Nose 3: large nasal root depth (+1.6 SD), small nose height (-1.5 SD)"
        );
        assert_eq!(
            preset_name(Region::Nose, 3, &shape, &[("Nose shine", 0.9), ("Dark skin colour of the nose", 1.8)]),
            "Nose 3: large nasal root depth (+1.6 SD), small nose height (-1.5 SD); dark skin colour of the nose (+1.8 SD)"
        );
        assert_eq!(
            preset_name(Region::Chin, 1, &shape[..1], &[("Beard density", -1.0)]),
            "Chin 1: large nose width (+0.4 SD); beard density (-1.0 SD)"
        );
    }

    #[test]
    fn kmeans_separates_well_separated_clusters() {
        let mut rows = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)] {
            for i in 0..5 {
                rows.push([cx + 0.1 * i as f64, cy - 0.05 * i as f64]);
            }
        }
        let x = DMatrix::from_fn(rows.len(), 2, |i, j| rows[i][j]);
        let a = kmeans(&x, 3, 2);
        for group in 0..3 {
            let first = a[5 * group];
            assert!((0..5).all(|i| a[5 * group + i] == first), "cluster {group} split: {a:?}");
        }
        assert!(a[0] != a[5] && a[5] != a[10] && a[0] != a[10]);
    }
}
