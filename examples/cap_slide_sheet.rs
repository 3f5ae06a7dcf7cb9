//! Pictures of where the correspondence error on the cap comes from (docs/cap-slide.png,
//! docs/cap-error.png). The surface distance cannot see a fit that slides along the skin;
//! these show the slide.
//!
//! `--checker`: the same checkerboard, laid out on the undeformed generic head, carried
//! once by each vertex's true home and once by its fitted position. Where the squares of
//! the two disagree, the fit has slid. Columns: truth and fit from the subject's left,
//! then from behind and above; one row per subject. The checker's poles are on the
//! ear-to-ear axis, so it shows the crown and the back well and the ears' surroundings
//! not at all.
//!
//! `--error`: the mean correspondence error of each generic vertex over every subject of
//! a population, 0 (dark) to 8 mm (yellow), from the left, from behind and from above;
//! one row per POPULATION:FITS pair (for comparing a population with its ablations).
//!
//! ```text
//! cargo run --release --example cap_slide_sheet -- --out docs/cap-slide.png \
//!     --checker /work/data/pop:/work/data/fit S127 S105 S065
//! cargo run --release --example cap_slide_sheet -- --out docs/cap-error.png \
//!     --error /work/data/pop:/work/data/fit /work/data/ablation/pop-forehead-nubian+ear-trans:/work/data/ablation/fit-forehead-nubian+ear-trans
//! ```

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Parser;
use facesynth::fit::generic::{GenericModel, TruthMap};
use facesynth::fit::generic_braincase_centre;
use facesynth::mesh::{Hierarchy, Mesh};
use facesynth::population::subject_ids;
use facesynth::render::{color_ramp, contact_sheet, render_view_colored, RenderOptions};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

#[path = "shared/homes.rs"]
mod homes;
use homes::homes_and_fit;

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "models/generic")]
    generic: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// POPULATION:FITS, then the subject ids (one row each).
    #[arg(long, num_args = 2.., conflicts_with = "error")]
    checker: Vec<String>,
    /// POPULATION:FITS pairs (one row each).
    #[arg(long, num_args = 1..)]
    error: Vec<String>,
}

/// Checker cells, in degrees of the two angles about the braincase centre.
const CELL_DEGREES: f64 = 12.0;
/// The top of the error colour ramp (mm).
const ERROR_RAMP_MM: f64 = 8.0;

struct Reference {
    generic: GenericModel,
    truth_map: TruthMap,
    hierarchy: Hierarchy,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let generic = GenericModel::load(&args.generic)?;
    let truth_map = TruthMap::load(&args.generic)?;
    let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, 2);
    let ctx = Reference { generic, truth_map, hierarchy };
    let sheet = if let Some((pair, subjects)) = args.checker.split_first() {
        let (population, fits) = split_pair(pair)?;
        checker_sheet(&ctx, &population, &fits, subjects)?
    } else if !args.error.is_empty() {
        let pairs = args.error.iter().map(|p| split_pair(p)).collect::<Result<Vec<_>>>()?;
        error_sheet(&ctx, &pairs)?
    } else {
        bail!("give --checker POPULATION:FITS SUBJECT… or --error POPULATION:FITS…");
    };
    sheet.save(&args.out).with_context(|| format!("writing {}", args.out.display()))
}

fn split_pair(pair: &str) -> Result<(PathBuf, PathBuf)> {
    let (population, fits) = pair.split_once(':').with_context(|| format!("'{pair}' is not POPULATION:FITS"))?;
    Ok((population.into(), fits.into()))
}

/// Level-0 positions flat-subdivided to level 2, so vertex colours vary smoothly.
fn fine_mesh(ctx: &Reference, level0: &[Point3<f64>]) -> Mesh {
    Mesh::new(ctx.hierarchy.midpoints(level0, 2), ctx.hierarchy.triangles[2].clone())
}

/// Per-vertex values of level 0 carried to level 2 the way `Hierarchy::midpoints` carries
/// positions: each new vertex the mean of its edge's ends.
fn fine_scalars(hierarchy: &Hierarchy, level0: &[f64]) -> Vec<f64> {
    let mut values = level0.to_vec();
    for edges in &hierarchy.split_edges[1..] {
        let added: Vec<f64> = edges.iter().map(|&[a, b]| 0.5 * (values[a as usize] + values[b as usize])).collect();
        values.extend(added);
    }
    values
}

fn checker_sheet(ctx: &Reference, population: &Path, fits: &Path, subjects: &[String]) -> Result<image::RgbImage> {
    let centre = generic_braincase_centre(&ctx.generic)
        .context("the generic model has no tragions (t_l, t_r) to put the checker's centre between")?;
    let colours: Vec<[u8; 3]> =
        ctx.hierarchy.midpoints(&ctx.generic.mesh.positions, 2).iter().map(|p| checker(p, &centre)).collect();
    let opts = RenderOptions { height: 340, textured: false, background: [255, 255, 255] };
    let mut tiles = Vec::new();
    for id in subjects {
        let (homes, fitted) = homes_and_fit(&ctx.generic, &ctx.truth_map, population, fits, id)?;
        let (true_mesh, fit_mesh) = (fine_mesh(ctx, &homes), fine_mesh(ctx, &fitted));
        for view in [Vector3::x(), Vector3::new(0.0, 1.4, -1.0).normalize()] {
            for m in [&true_mesh, &fit_mesh] {
                tiles.push(render_view_colored(m, &colours, view, &opts));
            }
        }
    }
    Ok(contact_sheet(&tiles, 4, 4, [255, 255, 255]))
}

/// Orange and blue squares over the angle about the ear-to-ear axis (front to back over
/// the crown) and the angle out of the midsagittal plane.
fn checker(p: &Point3<f64>, centre: &Point3<f64>) -> [u8; 3] {
    let d = p - centre;
    let sagittal = d.y.atan2(-d.z).to_degrees();
    let lateral = (d.x / d.norm().max(1e-9)).asin().to_degrees();
    let cell = (sagittal / CELL_DEGREES).floor() as i64 + (lateral / CELL_DEGREES).floor() as i64;
    if cell.rem_euclid(2) == 0 {
        [235, 130, 40]
    } else {
        [40, 95, 205]
    }
}

fn error_sheet(ctx: &Reference, pairs: &[(PathBuf, PathBuf)]) -> Result<image::RgbImage> {
    let opts = RenderOptions { height: 300, textured: false, background: [255, 255, 255] };
    let mut tiles = Vec::new();
    for (population, fits) in pairs {
        // A subject whose fit failed has no folder; the fit report leaves it out too.
        let (ids, unfitted): (Vec<String>, Vec<String>) =
            subject_ids(population)?.into_iter().partition(|id| fits.join(id).join("base.ply").is_file());
        if !unfitted.is_empty() {
            eprintln!(
                "{}: no fit for {} subject(s), left out: {}",
                fits.display(),
                unfitted.len(),
                unfitted.join(", ")
            );
        }
        if ids.is_empty() {
            bail!("{}: none of the subjects of {} has a fit", fits.display(), population.display());
        }
        let errors: Vec<Vec<f64>> = ids
            .par_iter()
            .map(|id| {
                let (homes, fitted) = homes_and_fit(&ctx.generic, &ctx.truth_map, population, fits, id)?;
                Ok(homes.iter().zip(&fitted).map(|(h, f)| (h - f).norm()).collect())
            })
            .collect::<Result<_>>()?;
        let n = ctx.generic.mesh.vertex_count();
        let mean: Vec<f64> = (0..n).map(|v| errors.iter().map(|e| e[v]).sum::<f64>() / errors.len() as f64).collect();
        let colours: Vec<[u8; 3]> =
            fine_scalars(&ctx.hierarchy, &mean).iter().map(|&e| color_ramp(e, 0.0, ERROR_RAMP_MM)).collect();
        let mesh = fine_mesh(ctx, &ctx.generic.mesh.positions);
        for view in [Vector3::x(), -Vector3::z(), Vector3::new(0.0, 1.0, -0.15).normalize()] {
            tiles.push(render_view_colored(&mesh, &colours, view, &opts));
        }
    }
    Ok(contact_sheet(&tiles, 3, 4, [255, 255, 255]))
}
