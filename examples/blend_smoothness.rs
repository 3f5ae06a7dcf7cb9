//! How smooth is the skin that the shape blend (appendix B) moves? Appendix B's table
//! lets each skin vertex follow its nearest feature vertex; `facesynth build` smooths
//! that assignment (`blend::SHAPE_SMOOTHING_ROUNDS`). This takes the feature regions of
//! random faces from a model, blends them into the average head with tables of both
//! kinds (and any other round counts asked), and measures the bending of the blended
//! skin: at each skin vertex the blend moved, the distance between its displacement and
//! the mean of its neighbours' (an umbrella Laplacian, in µm). A crease is a line of
//! large values.
//!
//! With `--sheet`, it also renders the first three faces shaded, one row each, one
//! column per table.
//!
//! ```text
//! cargo run --release --example blend_smoothness -- --faces 50 --sheet docs/blend-smoothing.png 0 10
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use facesynth::blend::{cylinder_coords, regions_at_level, shape_alpha, ShapeBlend};
use facesynth::fit::generic::{GenericModel, Region};
use facesynth::mesh::{vertex_neighbours, Hierarchy, Mesh};
use facesynth::render::{contact_sheet, render_front_and_profile, RenderOptions};
use facesynth::synth::{Model, SynthesizeRequest, DEFAULT_BUNDLE};
use nalgebra::{Point3, Vector3};

#[derive(Parser)]
struct Args {
    /// The model bundle the random faces come from.
    #[arg(long, default_value = DEFAULT_BUNDLE)]
    bundle: PathBuf,
    /// The generic model the bundle was built on.
    #[arg(long, default_value = "models/generic")]
    generic: PathBuf,
    /// Random faces (seeds 1, 2, …).
    #[arg(long, default_value_t = 50)]
    faces: u64,
    /// Render the first three faces blended with each table to this PNG.
    #[arg(long)]
    sheet: Option<PathBuf>,
    /// Smoothing rounds of the tables to compare (0 is appendix B's nearest vertex).
    #[arg(required = true)]
    rounds: Vec<usize>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    anyhow::ensure!(args.faces > 0, "--faces must be at least 1");
    let model = Model::open(&args.bundle)?;
    let generic = GenericModel::load(&args.generic).with_context(|| format!("loading {}", args.generic.display()))?;
    let hierarchy = Hierarchy::new(generic.mesh.vertex_count(), &generic.mesh.triangles, 2);
    let regions = regions_at_level(&generic.regions, &hierarchy, 2);
    let flat = hierarchy.midpoints(&generic.mesh.positions, 2);
    let coords = cylinder_coords(&flat);
    let alpha = shape_alpha(&flat);
    let triangles = &hierarchy.triangles[2];
    let neighbours = vertex_neighbours(regions.len(), triangles);

    let to_points = |p: &[[f32; 3]]| -> Vec<Point3<f64>> {
        p.iter().map(|q| Point3::new(q[0] as f64, q[1] as f64, q[2] as f64)).collect()
    };
    let average =
        to_points(&model.synthesize(&SynthesizeRequest::default()).map_err(|e| anyhow::anyhow!("{e}"))?.positions);
    let mut faces = Vec::new();
    for seed in 1..=args.faces {
        let request: SynthesizeRequest = serde_json::from_value(serde_json::json!({"random": {"seed": seed}}))?;
        faces.push(to_points(&model.synthesize(&request).map_err(|e| anyhow::anyhow!("{e}"))?.positions));
    }

    let mut tiles = vec![Vec::new(); faces.len().min(3)];
    println!("| smoothing rounds | table entries | skin vertices moved | mean bending | 99th percentile | max |");
    println!("|---|---|---|---|---|---|");
    for &rounds in &args.rounds {
        let blends: Vec<ShapeBlend> =
            Region::FEATURES.iter().map(|&f| ShapeBlend::new(f, &regions, &coords, alpha, triangles, rounds)).collect();
        let mut zone: Vec<usize> = blends.iter().flat_map(|b| b.entries.iter().map(|e| e.0 as usize)).collect();
        zone.sort_unstable();
        zone.dedup();
        let mut bending: Vec<f64> = Vec::new();
        for (f, face) in faces.iter().enumerate() {
            let mut edited = average.clone();
            for (i, r) in regions.iter().enumerate() {
                if *r != Region::Rest {
                    edited[i] = face[i];
                }
            }
            for b in &blends {
                b.apply(&average, &mut edited);
            }
            if let Some(row) = tiles.get_mut(f) {
                let opts = RenderOptions { height: 300, textured: false, ..Default::default() };
                row.push(render_front_and_profile(&Mesh::new(edited.clone(), triangles.clone()), None, &opts));
            }
            let d: Vec<Vector3<f64>> = edited.iter().zip(&average).map(|(e, a)| e - a).collect();
            for &j in &zone {
                let around = &neighbours[j];
                let mean = around.iter().map(|&n| d[n as usize]).sum::<Vector3<f64>>() / around.len() as f64;
                bending.push((d[j] - mean).norm() * 1000.0);
            }
        }
        bending.sort_by(f64::total_cmp);
        let mean = bending.iter().sum::<f64>() / bending.len() as f64;
        let p99 = bending[(bending.len() as f64 * 0.99) as usize];
        let entries: usize = blends.iter().map(|b| b.entries.len()).sum();
        println!(
            "| {rounds} | {entries} | {} | {mean:.1} µm | {p99:.1} µm | {:.1} µm |",
            zone.len(),
            bending.last().copied().unwrap_or(0.0)
        );
    }
    if let Some(path) = &args.sheet {
        let tiles: Vec<_> = tiles.into_iter().flatten().collect();
        contact_sheet(&tiles, args.rounds.len(), 6, [255, 255, 255])
            .save(path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
