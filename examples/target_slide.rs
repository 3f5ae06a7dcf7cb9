//! How much of a MakeHuman target's displacement runs along the skin rather than across
//! it, per area of the head. A displacement across the skin changes the scan and the fit
//! can follow it; one along the skin leaves the scan as it was, so on the featureless cap
//! nothing shows the fit where the skin went (docs/fitting-ablation.md).
//!
//! Each target is applied at `--weight` to the rest head; every generic vertex's true home
//! moves by d, split into its part along the generic's normal and the rest.
//!
//! ```text
//! cargo run --release --example target_slide -- forehead/forehead-nubian-incr \
//!     ears/l-ear-trans-up head/head-oval
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Parser;
use facesynth::assets::Assets;
use facesynth::fit::generic::{GenericModel, TruthMap};
use facesynth::population::head::HeadModel;

#[path = "shared/areas.rs"]
mod areas;
use areas::area;

#[derive(Parser)]
struct Args {
    #[arg(long, default_value = "models/generic")]
    generic: PathBuf,
    /// The target weight. The population samples the local axes with σ = 0.2 on the
    /// forehead, 0.25 on the ears, 0.18 on the head and 0.22 elsewhere.
    #[arg(long, default_value_t = 0.2, allow_negative_numbers = true)]
    weight: f64,
    /// Target names relative to targets/, e.g. forehead/forehead-nubian-incr.
    #[arg(required = true)]
    targets: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut assets = Assets::open_default()?;
    for target in &args.targets {
        let folder = target.split_once('/').map_or("", |(f, _)| f);
        if !assets.target_names(folder).contains(target) {
            bail!("no target '{target}': give it as folder/name, e.g. forehead/forehead-nubian-incr");
        }
    }
    let head = HeadModel::load(&mut assets, &args.targets)?;
    let generic = GenericModel::load(&args.generic)?;
    let truth_map = TruthMap::load(&args.generic)?;
    let normals = generic.mesh.vertex_normals();
    let rest = truth_map.homes_on(&head.refine(&head.rest));
    println!("| target at {} | area | vertices | mean across (mm) | mean along (mm) | max (mm) |", args.weight);
    println!("|---|---|---|---|---|---|");
    for target in &args.targets {
        let moved = truth_map.homes_on(&head.refine(&head.morph(&[(target.clone(), args.weight)])?));
        let mut areas: BTreeMap<&str, (usize, f64, f64, f64)> = BTreeMap::new();
        for (v, p) in generic.mesh.positions.iter().enumerate() {
            let d = moved[v] - rest[v];
            let across = d.dot(&normals[v]);
            let entry = areas.entry(area(p)).or_default();
            entry.0 += 1;
            entry.1 += across.abs();
            entry.2 += (d - normals[v] * across).norm();
            entry.3 = entry.3.max(d.norm());
        }
        for (name, (count, across, along, max)) in areas {
            let n = count as f64;
            println!("| {target} | {name} | {count} | {:.2} | {:.2} | {max:.2} |", across / n, along / n);
        }
    }
    Ok(())
}
