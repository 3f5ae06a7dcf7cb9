//! How smooth is the skin that the shape blend (appendix B) moves? Appendix B's table
//! lets each skin vertex follow its nearest feature vertex; `facesynth build` smooths
//! that assignment (`blend::SHAPE_SMOOTHING_ROUNDS`), and lets a change fade over at
//! least `blend::SHAPE_MIN_SPAN_MM`, over a nearby feature's border where the gap is
//! narrower. This puts the four feature regions of each of the model's examples (real
//! people's features, the nasal root deep or shallow as it comes) on the average head,
//! blends them with each table asked (`ROUNDS/SPAN`: smoothing rounds, shortest fade in
//! mm; `0/0` is appendix B's nearest vertex stopped at every other feature), and measures
//! the bending of the result: at each vertex any of the tables moves, the distance between
//! its displacement and the mean of its neighbours' (an umbrella Laplacian, in µm). A
//! crease is a line of large values.
//!
//! With `--sheet`, it also renders the first three faces shaded, one row each, one
//! column per table.
//!
//! ```text
//! cargo run --release --example blend_smoothness -- --faces 50 --sheet docs/blend-smoothing.png 0/0 10/0 10/20
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use facesynth::blend::{cylinder_coords, regions_at_level, shape_alpha, BlendMesh, ShapeBlend, ShapeBlendOptions};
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
    /// How many of the model's examples to take (in the model's order).
    #[arg(long, default_value_t = 50)]
    faces: usize,
    /// Render the first three faces blended with each table to this PNG.
    #[arg(long)]
    sheet: Option<PathBuf>,
    /// The tables to compare, each `ROUNDS/SPAN` (smoothing rounds, shortest fade in mm).
    #[arg(required = true, value_parser = parse_table)]
    tables: Vec<ShapeBlendOptions>,
}

fn parse_table(text: &str) -> Result<ShapeBlendOptions, String> {
    let parts: Vec<&str> = text.split('/').collect();
    let [rounds, span] = parts[..] else {
        return Err(format!("{text:?}: expected ROUNDS/SPAN, e.g. 10/20"));
    };
    let length = |name: &str, v: &str| -> Result<f64, String> {
        let x: f64 = v.parse().map_err(|e| format!("{text:?}: {name} {v:?}: {e}"))?;
        if x.is_finite() && x >= 0.0 {
            Ok(x)
        } else {
            Err(format!("{text:?}: the {name} must be a length in mm, 0 or more"))
        }
    };
    Ok(ShapeBlendOptions {
        smoothing_rounds: rounds.parse().map_err(|e| format!("{text:?}: rounds {rounds:?}: {e}"))?,
        min_span: length("span", span)?,
    })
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
    for id in model.example_ids().into_iter().take(args.faces) {
        let request: SynthesizeRequest = serde_json::from_value(serde_json::json!({"base": id}))?;
        faces.push(to_points(&model.synthesize(&request).map_err(|e| anyhow::anyhow!("{e}"))?.positions));
    }

    let mut tiles = vec![Vec::new(); faces.len().min(3)];
    let mesh = BlendMesh { regions: &regions, cylinder_coords: &coords, triangles, alpha };
    let tables: Vec<Vec<ShapeBlend>> = args
        .tables
        .iter()
        .map(|options| Region::FEATURES.iter().map(|&f| ShapeBlend::new(f, &mesh, options)).collect())
        .collect();
    // Every table is judged on the same vertices: all that any of them moves.
    let mut zone: Vec<usize> =
        tables.iter().flatten().flat_map(|b| b.entries.iter().map(|e| e.vertex as usize)).collect();
    zone.sort_unstable();
    zone.dedup();
    println!("| rounds / shortest fade | table entries | vertices moved | mean bending | 99th percentile | max |");
    println!("|---|---|---|---|---|---|");
    for (options, blends) in args.tables.iter().zip(&tables) {
        let mut bending: Vec<f64> = Vec::new();
        for (f, face) in faces.iter().enumerate() {
            let mut edited = average.clone();
            for b in blends {
                let own: Vec<u32> = (0..regions.len() as u32).filter(|&i| regions[i as usize] == b.feature).collect();
                let displacement: Vec<Vector3<f64>> =
                    own.iter().map(|&i| face[i as usize] - average[i as usize]).collect();
                for (&i, d) in own.iter().zip(&displacement) {
                    edited[i as usize] += d;
                }
                b.apply(&displacement, &mut edited);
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
        let moved: usize = {
            let mut v: Vec<u32> = blends.iter().flat_map(|b| b.entries.iter().map(|e| e.vertex)).collect();
            v.sort_unstable();
            v.dedup();
            v.len()
        };
        println!(
            "| {} / {} mm | {entries} | {moved} | {mean:.1} µm | {p99:.1} µm | {:.1} µm |",
            options.smoothing_rounds,
            options.min_span,
            bending.last().copied().unwrap_or(0.0)
        );
    }
    if let Some(path) = &args.sheet {
        let tiles: Vec<_> = tiles.into_iter().flatten().collect();
        contact_sheet(&tiles, args.tables.len(), 6, [255, 255, 255])
            .save(path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
