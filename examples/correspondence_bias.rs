//! Is the fit's remaining correspondence error a systematic bias, or does it vary from
//! subject to subject (docs/fitting-ablation.md)? A bias (the same slide on every
//! subject) could be removed by a better generic model or regularizer; a per-subject
//! error needs something the scan does not show.
//!
//! Per generic vertex: its error vector e (fitted position − true home) on every fitted
//! subject, and its bias b, the mean of e over the subjects. Per area: the mean of |e|,
//! the mean of |e − b| (what a perfect per-vertex correction would leave) and the mean
//! of |b|.
//!
//! ```text
//! cargo run --release --example correspondence_bias -- /work/data/pop /work/data/fit
//! ```

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Parser;
use facesynth::fit::generic::{GenericModel, Region, TruthMap};
use facesynth::population::subject_ids;
use nalgebra::Vector3;
use rayon::prelude::*;

#[path = "shared/areas.rs"]
mod areas;
#[path = "shared/homes.rs"]
mod homes;
use homes::homes_and_fit;

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "models/generic")]
    generic: PathBuf,
    population: PathBuf,
    fits: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let generic = GenericModel::load(&args.generic)?;
    let truth_map = TruthMap::load(&args.generic)?;
    let ids: Vec<String> =
        subject_ids(&args.population)?.into_iter().filter(|id| args.fits.join(id).join("base.ply").is_file()).collect();
    if ids.is_empty() {
        bail!("none of the subjects of {} has a fit in {}", args.population.display(), args.fits.display());
    }
    let n = generic.mesh.vertex_count();
    let errors: Vec<Vec<Vector3<f64>>> = ids
        .par_iter()
        .map(|id| {
            let (homes, fitted) = homes_and_fit(&generic, &truth_map, &args.population, &args.fits, id)?;
            Ok(homes.iter().zip(&fitted).map(|(h, p)| p - h).collect())
        })
        .collect::<Result<_>>()?;
    let subjects = errors.len() as f64;
    let bias: Vec<Vector3<f64>> =
        (0..n).map(|v| errors.iter().map(|e| e[v]).sum::<Vector3<f64>>() / subjects).collect();
    let area_of = |v: usize| {
        if generic.regions[v] == Region::Rest {
            areas::area(&generic.mesh.positions[v])
        } else {
            "feature regions"
        }
    };
    println!("{} subjects; mm", errors.len());
    println!("| area | vertices | mean error | after subtracting each vertex's mean error | mean bias |");
    println!("|---|---|---|---|---|");
    for name in ["all", "feature regions", "crown", "back", "sides", "front"] {
        let vertices: Vec<usize> = (0..n).filter(|&v| name == "all" || area_of(v) == name).collect();
        let mean = |f: &dyn Fn(usize, &[Vector3<f64>]) -> f64| {
            vertices.iter().map(|&v| errors.iter().map(|e| f(v, e)).sum::<f64>()).sum::<f64>()
                / (subjects * vertices.len() as f64)
        };
        let error = mean(&|v, e| e[v].norm());
        let unbiased = mean(&|v, e| (e[v] - bias[v]).norm());
        let mean_bias = vertices.iter().map(|&v| bias[v].norm()).sum::<f64>() / vertices.len() as f64;
        println!("| {name} | {} | {error:.3} | {unbiased:.3} | {mean_bias:.3} |", vertices.len());
    }
    Ok(())
}
