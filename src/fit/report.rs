//! How good the fit is, against the population's ground truth (which only reports and
//! tests read): distance of the fitted surface to the true surface, feature-point error,
//! and the correspondence error — distance of each fitted vertex to its true home, the
//! figure that matters for PCA, since sliding along the skin is invisible to the surface
//! distance. The same figures for the global warp alone with each kernel (Fig. 6).
//!
//! Real scans have no ground truth: a subject without `truth/` is measured against its
//! own scan instead (`Reference::Scan`), which shows whether the fit covers the scan and
//! meets the tagged feature points, though not how it slides along the skin.

use std::path::Path;

use anyhow::{Context, Result};
use nalgebra::Point3;
use serde::Serialize;

use super::generic::{Region, TruthMap};
use super::surface::ScanSurface;
use super::{global_warp, Fit, Fitter, ScanInput, SubjectOutcome};
use crate::mesh::Mesh;
use crate::rbf::Kernel;

#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Stats {
    pub mean: f64,
    pub rms: f64,
    pub p95: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(values: &[f64]) -> Stats {
        if values.is_empty() {
            return Stats::default();
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len() as f64;
        Stats {
            mean: sorted.iter().sum::<f64>() / n,
            rms: (sorted.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
            p95: sorted[((0.95 * (n - 1.0)).round() as usize).min(sorted.len() - 1)],
            max: *sorted.last().expect("non-empty"),
        }
    }
}

/// Correspondence error overall and per region.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Correspondence {
    pub all: Stats,
    /// Vertices of the four feature regions together.
    pub features: Stats,
    pub eyes: Stats,
    pub nose: Stats,
    pub mouth: Stats,
    pub chin: Stats,
    pub rest: Stats,
}

#[derive(Debug, Clone, Serialize)]
pub struct StageFigures {
    /// Level-2 (or, for the warp alone, level-0) vertices to the true surface (to the
    /// scan's, for a subject measured against its scan, over the vertices whose closest
    /// scan point is not on the scan's edge: the others lie over a hole or beyond the
    /// scan, where it cannot say where the surface is).
    pub surface_mm: Stats,
    /// The share of the vertices `surface_mm` measured: 1 against a truth.
    pub surface_measured: f64,
    pub correspondence_mm: Option<Correspondence>,
}

/// What a subject's fit is measured against.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Reference {
    /// The ground truth beside a simulated scan (`truth/`): the true surface, the true
    /// landmarks and, with the generic's truth map, every vertex's true home.
    Truth,
    /// The scan itself, for a real scan: its surface and its tagged feature points. No
    /// correspondence error: only a truth knows where a vertex belongs.
    Scan,
}

impl Reference {
    /// What the surface and the feature points were measured to, for report tables.
    fn targets(self) -> (&'static str, &'static str) {
        match self {
            Reference::Truth => ("true surface", "true landmarks"),
            Reference::Scan => ("scan surface", "tagged feature points"),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct SubjectReport {
    pub id: String,
    pub against: Reference,
    pub fit: StageFigures,
    pub feature_points_mm: Stats,
    /// The global warp alone, per kernel: multiquadric (the paper's), Gaussian, thin-plate.
    pub warp_only: Vec<(Kernel, StageFigures)>,
    pub attached_fraction_level2: f64,
    /// Of each region's generic vertices, the share that found the scan.
    pub coverage: super::Coverage,
}

fn correspondence(fitted: &[Point3<f64>], homes: &[Point3<f64>], regions: &[Region]) -> Correspondence {
    let d: Vec<f64> = fitted.iter().zip(homes).map(|(p, h)| (p - h).norm()).collect();
    let select = |keep: &dyn Fn(Region) -> bool| -> Stats {
        Stats::of(&d.iter().zip(regions).filter(|(_, r)| keep(**r)).map(|(v, _)| *v).collect::<Vec<_>>())
    };
    Correspondence {
        all: Stats::of(&d),
        features: select(&|r| r != Region::Rest),
        eyes: select(&|r| r == Region::Eyes),
        nose: select(&|r| r == Region::Nose),
        mouth: select(&|r| r == Region::Mouth),
        chin: select(&|r| r == Region::Chin),
        rest: select(&|r| r == Region::Rest),
    }
}

/// Evaluates one fit of `scan`: against `subject_dir/truth/` when there is one, else
/// against the scan itself (`Reference`).
pub fn evaluate(
    fitter: &Fitter,
    fit: &Fit,
    scan: &ScanInput,
    subject_dir: &Path,
    truth_map: Option<&TruthMap>,
) -> Result<SubjectReport> {
    let id = &fit.id;
    let truth_dir = subject_dir.join("truth");
    let (against, surface, landmarks) = if truth_dir.is_dir() {
        let truth =
            Mesh::read_ply(&truth_dir.join("surface.ply")).with_context(|| format!("subject {id}: truth surface"))?;
        let true_landmarks = super::parse_landmarks(
            &std::fs::read(truth_dir.join("landmarks.json"))
                .with_context(|| format!("subject {id}: truth landmarks"))?,
            &fitter.generic.feature_names(),
        )
        .with_context(|| format!("subject {id}: truth/landmarks.json"))?;
        (Reference::Truth, truth.moved(&fit.pose), true_landmarks)
    } else {
        (Reference::Scan, scan.mesh.clone().moved(&fit.pose), scan.landmarks.clone())
    };
    let reference_surface =
        ScanSurface::new(&surface).with_context(|| format!("subject {id}: {}", against.targets().0))?;
    // A scan cannot say where the surface is over its holes or beyond its edge (the back
    // of a face-only scan's head): a point whose closest scan point is on the scan's
    // border is not measured against it.
    let distances = |points: &[Point3<f64>]| -> (Stats, f64) {
        let measured: Vec<f64> = points
            .iter()
            .filter_map(|p| {
                let closest = reference_surface.closest(p);
                (against == Reference::Truth || !closest.on_border).then(|| (closest.position - p).norm())
            })
            .collect();
        (Stats::of(&measured), measured.len() as f64 / points.len().max(1) as f64)
    };
    let homes = truth_map.filter(|_| against == Reference::Truth).map(|m| m.homes_on(&surface));
    let regions = &fitter.generic.regions;
    let fitted_points = fitter.generic.feature_positions(&fit.base);
    let feature_errors: Vec<f64> =
        fitted_points.iter().zip(&landmarks).map(|(p, t)| (p - fit.pose * t).norm()).collect();
    // Every kernel on the fit's last warp correspondences, recomputed: `fit.warped` may
    // come from another kernel (the second warp's `slide_kernel`).
    let warp_only = [Kernel::Multiquadric, Kernel::Gaussian, Kernel::ThinPlate, Kernel::Biharmonic]
        .into_iter()
        .map(|kernel| {
            let warped = global_warp(kernel, &fit.warp_centres, &fit.warp_targets, &fitter.generic.mesh.positions)?;
            let (surface_mm, surface_measured) = distances(&warped);
            Ok((
                kernel,
                StageFigures {
                    surface_mm,
                    surface_measured,
                    correspondence_mm: homes.as_ref().map(|h| correspondence(&warped, h, regions)),
                },
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    let fine_surface = distances(&fit.fine);
    Ok(SubjectReport {
        id: id.clone(),
        against,
        fit: StageFigures {
            surface_mm: fine_surface.0,
            surface_measured: fine_surface.1,
            correspondence_mm: homes.as_ref().map(|h| correspondence(&fit.base, h, regions)),
        },
        feature_points_mm: Stats::of(&feature_errors),
        warp_only,
        attached_fraction_level2: fit.attached_fine as f64 / fit.fine.len() as f64,
        coverage: fit.coverage,
    })
}

/// Averages of the per-subject figures (means of means, RMS of RMS, …; max of max).
fn pooled(stats: &[Stats]) -> Stats {
    let n = stats.len().max(1) as f64;
    Stats {
        mean: stats.iter().map(|s| s.mean).sum::<f64>() / n,
        rms: (stats.iter().map(|s| s.rms * s.rms).sum::<f64>() / n).sqrt(),
        p95: stats.iter().map(|s| s.p95).sum::<f64>() / n,
        max: stats.iter().map(|s| s.max).fold(0.0, f64::max),
    }
}

fn pooled_correspondence(list: &[&Correspondence]) -> Correspondence {
    let pick = |f: &dyn Fn(&Correspondence) -> Stats| pooled(&list.iter().map(|c| f(c)).collect::<Vec<_>>());
    Correspondence {
        all: pick(&|c| c.all),
        features: pick(&|c| c.features),
        eyes: pick(&|c| c.eyes),
        nose: pick(&|c| c.nose),
        mouth: pick(&|c| c.mouth),
        chin: pick(&|c| c.chin),
        rest: pick(&|c| c.rest),
    }
}

fn pooled_stage(stages: &[&StageFigures]) -> StageFigures {
    let corr: Vec<&Correspondence> = stages.iter().filter_map(|s| s.correspondence_mm.as_ref()).collect();
    StageFigures {
        surface_mm: pooled(&stages.iter().map(|s| s.surface_mm).collect::<Vec<_>>()),
        surface_measured: stages.iter().map(|s| s.surface_measured).sum::<f64>() / stages.len().max(1) as f64,
        correspondence_mm: (corr.len() == stages.len() && !corr.is_empty()).then(|| pooled_correspondence(&corr)),
    }
}

#[derive(Debug, Serialize)]
pub struct PopulationReport {
    pub fitted: usize,
    pub failed: Vec<(String, String)>,
    pub overall: Option<Overall>,
    pub subjects: Vec<SubjectReport>,
}

#[derive(Debug, Serialize)]
pub struct Overall {
    /// What every subject was measured against; `None` when some were measured against
    /// their truth and some against their scan.
    pub against: Option<Reference>,
    pub fit: StageFigures,
    pub feature_points_mm: Stats,
    pub warp_only: Vec<(Kernel, StageFigures)>,
    /// Each region's coverage, the mean and the lowest over the subjects.
    pub coverage: CoverageSummary,
}

#[derive(Debug, Serialize)]
pub struct CoverageSummary {
    pub mean: super::Coverage,
    pub lowest: super::Coverage,
}

impl CoverageSummary {
    fn of(subjects: &[SubjectReport]) -> CoverageSummary {
        let per_region = |pick: fn(&super::Coverage) -> f64| {
            let values = subjects.iter().map(|s| pick(&s.coverage));
            let n = subjects.len().max(1) as f64;
            (values.clone().sum::<f64>() / n, values.fold(f64::INFINITY, f64::min))
        };
        let [eyes, nose, mouth, chin, rest] = [
            per_region(|c| c.eyes),
            per_region(|c| c.nose),
            per_region(|c| c.mouth),
            per_region(|c| c.chin),
            per_region(|c| c.rest),
        ];
        let coverage = |pick: fn((f64, f64)) -> f64| super::Coverage {
            eyes: pick(eyes),
            nose: pick(nose),
            mouth: pick(mouth),
            chin: pick(chin),
            rest: pick(rest),
        };
        CoverageSummary { mean: coverage(|m| m.0), lowest: coverage(|m| m.1) }
    }
}

pub fn population_report(outcomes: &[SubjectOutcome]) -> PopulationReport {
    let subjects: Vec<SubjectReport> = outcomes.iter().filter_map(|o| o.result.as_ref().ok().cloned()).collect();
    let failed = outcomes.iter().filter_map(|o| o.reason().map(|why| (o.id.clone(), why))).collect();
    let against = subjects.first().map(|s| s.against).filter(|a| subjects.iter().all(|s| s.against == *a));
    let overall = (!subjects.is_empty()).then(|| Overall {
        against,
        fit: pooled_stage(&subjects.iter().map(|s| &s.fit).collect::<Vec<_>>()),
        feature_points_mm: pooled(&subjects.iter().map(|s| s.feature_points_mm).collect::<Vec<_>>()),
        warp_only: subjects[0]
            .warp_only
            .iter()
            .enumerate()
            .map(|(k, (kernel, _))| {
                (*kernel, pooled_stage(&subjects.iter().map(|s| &s.warp_only[k].1).collect::<Vec<_>>()))
            })
            .collect(),
        coverage: CoverageSummary::of(&subjects),
    });
    PopulationReport { fitted: subjects.len(), failed, overall, subjects }
}

/// The Markdown summary (`docs/fitting.md`).
pub fn markdown(report: &PopulationReport, command: &str) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "# Fitting report\n");
    let _ = writeln!(s, "Made by `{command}`. {} subjects fitted, {} failed.\n", report.fitted, report.failed.len());
    for (id, why) in &report.failed {
        let _ = writeln!(s, "- {id} failed: {why}");
    }
    let Some(o) = &report.overall else { return s };
    let row =
        |name: &str, st: &Stats| format!("| {name} | {:.3} | {:.3} | {:.3} | {:.3} |", st.mean, st.rms, st.p95, st.max);
    let _ = writeln!(s, "Distances in mm; per-subject figures pooled (mean of means, RMS of RMS, mean of 95th percentiles, max of max).\n");
    let _ = writeln!(s, "| figure | mean | RMS | p95 | max |\n|---|---|---|---|---|");
    let (surface, points) = match o.against {
        Some(reference) => reference.targets(),
        None => ("true surface, or the scan's without a truth", "true or tagged landmarks"),
    };
    let _ = writeln!(s, "{}", row(&format!("level-2 vertices → {surface}"), &o.fit.surface_mm));
    let _ = writeln!(s, "{}", row(&format!("feature points → {points}"), &o.feature_points_mm));
    if let Some(c) = &o.fit.correspondence_mm {
        for (name, st) in [
            ("all", &c.all),
            ("feature regions", &c.features),
            ("eyes", &c.eyes),
            ("nose", &c.nose),
            ("mouth", &c.mouth),
            ("chin", &c.chin),
            ("rest", &c.rest),
        ] {
            let _ = writeln!(s, "{}", row(&format!("correspondence, {name} (level 0)"), st));
        }
    }
    let _ = writeln!(
        s,
        "\nCoverage, the share of each region's generic vertices that found the scan (level 0), mean \
         (lowest): {}.",
        super::generic::Region::ALL
            .iter()
            .map(|&r| format!(
                "{} {:.1} % ({:.1} %)",
                r.name(),
                100.0 * o.coverage.mean.of_region(r),
                100.0 * o.coverage.lowest.of_region(r)
            ))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(s, "\n## The global warp alone, by kernel (Fig. 6)\n");
    let _ = writeln!(s, "| kernel | surface mean | surface p95 | correspondence mean | correspondence, feature regions |\n|---|---|---|---|---|");
    for (kernel, st) in &o.warp_only {
        // Without a truth there is no correspondence error to show.
        let (c_all, c_feat) = st.correspondence_mm.as_ref().map_or(("—".into(), "—".into()), |c| {
            (format!("{:.3}", c.all.mean), format!("{:.3}", c.features.mean))
        });
        let _ =
            writeln!(s, "| {kernel:?} | {:.3} | {:.3} | {c_all} | {c_feat} |", st.surface_mm.mean, st.surface_mm.p95);
    }
    type Key = dyn Fn(&(Kernel, StageFigures)) -> f64;
    let surface_mean: &Key = &|k| k.1.surface_mm.mean;
    let correspondence_mean: &Key = &|k| k.1.correspondence_mm.as_ref().map_or(f64::NAN, |c| c.all.mean);
    let closest = format!("closest to the {surface}");
    let mut rankings = vec![(closest.as_str(), surface_mean)];
    if o.warp_only.iter().all(|k| k.1.correspondence_mm.is_some()) {
        rankings.push(("best correspondence", correspondence_mean));
    }
    for (what, key) in rankings {
        let mut ranked: Vec<&(Kernel, StageFigures)> = o.warp_only.iter().collect();
        ranked.sort_by(|a, b| key(a).total_cmp(&key(b)));
        if let [best, second, ..] = ranked.as_slice() {
            let _ = writeln!(
                s,
                "\nThe warp alone with {:?} gives the {what}: {:.3} mm mean, against {:.3} mm with {:?} ({:.1} % less).",
                best.0,
                key(best),
                key(second),
                second.0,
                100.0 * (1.0 - key(best) / key(second))
            );
        }
    }
    s
}

/// The contact sheet's colour for a vertex the scan cannot measure (light grey, off the
/// error ramp's dark-to-yellow).
const NOT_MEASURED: [u8; 3] = [200, 200, 200];

/// `docs/fitting.png`: per subject one row — the scan (textured), the fitted level-2
/// mesh with its cylindrical texture, and the level-0 correspondence error as a colour
/// map (0 mm dark to 10 mm bright); for a subject without a truth, the level-0 vertices'
/// distance to the scan on the same scale, light grey beyond the scan's edge.
pub fn contact_sheet(
    fitter: &Fitter,
    population: &Path,
    fits: &Path,
    ids: &[String],
    truth_map: &TruthMap,
) -> Result<image::RgbImage> {
    use rayon::prelude::*;
    let opts = crate::render::RenderOptions { height: 220, ..Default::default() };
    let ply_uv_origin = super::PlyUvOrigin::of_population(population)?;
    let rows: Vec<Vec<image::RgbImage>> = ids
        .par_iter()
        .map(|id| {
            let sub = population.join(id);
            let (scan_path, texture_path) = super::scan_files(&sub, id)?;
            let file = |p: &Path| format!("subject {id}: reading {}", p.display());
            // In the standard posture, as the fit beside it: a real scan may come in any pose.
            let scan = super::read_scan(&scan_path, ply_uv_origin)
                .with_context(|| file(&scan_path))?
                .moved(&recorded_pose(&fits.join(id))?);
            let scan_texture = image::open(&texture_path).with_context(|| file(&texture_path))?.to_rgb8();
            let fitted = Mesh::read_ply(&fits.join(id).join("level2.ply"))?;
            let texture = image::open(fits.join(id).join("texture.png"))?.to_rgb8();
            let base = Mesh::read_ply(&fits.join(id).join("base.ply"))?;
            let errors: Vec<Option<f64>> = if sub.join("truth").is_dir() {
                let homes = truth_map.homes_on(&posed_truth(&sub, &fits.join(id))?);
                base.positions.iter().zip(&homes).map(|(p, h)| Some((p - h).norm())).collect()
            } else {
                // As in the report, the scan says nothing beyond its edge: those vertices
                // are drawn in NOT_MEASURED.
                let surface = ScanSurface::new(&scan).with_context(|| format!("subject {id}"))?;
                base.positions
                    .iter()
                    .map(|p| Some(surface.closest(p)).filter(|q| !q.on_border).map(|q| (q.position - p).norm()))
                    .collect()
            };
            let colors: Vec<[u8; 3]> =
                errors.iter().map(|e| e.map_or(NOT_MEASURED, |e| crate::render::color_ramp(e, 0.0, 10.0))).collect();
            let base = Mesh::new(base.positions, fitter.hierarchy.triangles[0].clone());
            Ok(vec![
                crate::render::render_front_and_profile(&scan, Some(&scan_texture), &opts),
                crate::render::render_front_and_profile(&fitted, Some(&texture), &opts),
                crate::render::render_front_and_profile_colored(&base, &colors, &opts),
            ])
        })
        .collect::<Result<_>>()?;
    let tiles: Vec<image::RgbImage> = rows.into_iter().flatten().collect();
    Ok(crate::render::contact_sheet(&tiles, 3, 4, [255, 255, 255]))
}

/// A fitted subject's true surface (`subject_dir/truth/surface.ply`) moved into the
/// standard posture by the pose its fit recorded (`fit_dir/fit.json`), where the fitted
/// meshes are: for comparing a fit with the truth after the fact.
pub fn posed_truth(subject_dir: &Path, fit_dir: &Path) -> Result<Mesh> {
    let pose = recorded_pose(fit_dir)?;
    let truth = Mesh::read_ply(&subject_dir.join("truth/surface.ply"))
        .with_context(|| format!("reading {}/truth/surface.ply", subject_dir.display()))?;
    Ok(truth.moved(&pose))
}

/// The pose (scan → standard posture) a fit recorded in `fit_dir/fit.json`.
fn recorded_pose(fit_dir: &Path) -> Result<nalgebra::Isometry3<f64>> {
    let file = fit_dir.join("fit.json");
    let fit_json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?)
            .with_context(|| format!("{} is not valid JSON", file.display()))?;
    let shape_error = || format!("{}: the pose is not a 3×3 rotation and a translation", file.display());
    let rows: Vec<Vec<f64>> = serde_json::from_value(fit_json["pose"]["rotation"].clone()).with_context(shape_error)?;
    let t: Vec<f64> = serde_json::from_value(fit_json["pose"]["translation_mm"].clone()).with_context(shape_error)?;
    if rows.len() != 3 || rows.iter().any(|r| r.len() != 3) || t.len() != 3 {
        anyhow::bail!(shape_error());
    }
    let r = nalgebra::Matrix3::from_fn(|i, j| rows[i][j]);
    Ok(nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(t[0], t[1], t[2]),
        nalgebra::UnitQuaternion::from_matrix(&r),
    ))
}

/// The mean of the subjects' cylindrical textures (`docs/mean-texture.png`): sharp
/// features here mean the correspondence holds across subjects.
pub fn mean_texture(fits: &Path, ids: &[String]) -> Result<image::RgbImage> {
    let (w, h) = (crate::texture::WIDTH as u32, crate::texture::HEIGHT as u32);
    let mut sum = vec![0.0f64; (w * h * 3) as usize];
    for id in ids {
        let img =
            image::open(fits.join(id).join("texture.png")).with_context(|| format!("subject {id}: texture"))?.to_rgb8();
        for (acc, v) in sum.iter_mut().zip(img.as_raw()) {
            *acc += *v as f64;
        }
    }
    let n = ids.len().max(1) as f64;
    let pixels: Vec<u8> = sum.iter().map(|v| (v / n).round() as u8).collect();
    image::RgbImage::from_raw(w, h, pixels).context("texture size")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Vector3};

    fn write_fit_json(dir: &Path, pose: &Isometry3<f64>) {
        let r = pose.rotation.to_rotation_matrix();
        let rows: Vec<Vec<f64>> = r.matrix().row_iter().map(|row| row.iter().copied().collect()).collect();
        let t = pose.translation.vector;
        let json = serde_json::json!({"pose": {"rotation": rows, "translation_mm": [t.x, t.y, t.z]}});
        std::fs::write(dir.join("fit.json"), serde_json::to_vec(&json).unwrap()).unwrap();
    }

    #[test]
    fn the_truth_is_moved_by_the_pose_the_fit_recorded() {
        let tmp = tempfile::tempdir().unwrap();
        let (subject, fit) = (tmp.path().join("subject"), tmp.path().join("fit"));
        std::fs::create_dir_all(subject.join("truth")).unwrap();
        std::fs::create_dir_all(&fit).unwrap();
        let truth = Mesh::new(
            vec![Point3::new(10.0, 0.0, 0.0), Point3::new(0.0, 20.0, 0.0), Point3::new(0.0, 0.0, 30.0)],
            vec![[0, 1, 2]],
        );
        truth.write_ply(&subject.join("truth/surface.ply")).unwrap();
        let pose = Isometry3::new(Vector3::new(1.0, -2.0, 3.0), Vector3::new(0.1, 0.2, -0.3));
        write_fit_json(&fit, &pose);
        let posed = posed_truth(&subject, &fit).unwrap();
        for (p, q) in truth.positions.iter().zip(&posed.positions) {
            assert!((pose * p - q).norm() < 1e-4, "{p} → {q}");
        }

        std::fs::write(
            fit.join("fit.json"),
            br#"{"pose": {"rotation": [[1, 0], [0, 1]], "translation_mm": [0, 0, 0]}}"#,
        )
        .unwrap();
        let err = posed_truth(&subject, &fit).unwrap_err().to_string();
        assert!(err.contains("fit.json") && err.contains("3×3"), "{err}");
        std::fs::write(fit.join("fit.json"), br#"{"subject": "S001"}"#).unwrap();
        let err = posed_truth(&subject, &fit).unwrap_err().to_string();
        assert!(err.contains("fit.json") && err.contains("3×3"), "{err}");
    }
}
