//! The facesynth command line: one binary, one subcommand per job.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

use facesynth::population::{self, realism, PopulationOptions};
use facesynth::{assets, fit, render};

#[derive(Parser)]
#[command(name = "facesynth", version, about = "Statistical local-feature face synthesis (Zhang & Badler)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build the simulated scan database (paper §4).
    Population {
        #[arg(long, default_value_t = 186)]
        count: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        /// Replace an earlier population (a folder with population.json at its top).
        #[arg(long)]
        force: bool,
        /// Hold at their population mean the axes of variation that have a MakeHuman target
        /// whose name (folder/name) contains any of these, comma-separated, for ablation
        /// studies, e.g. forehead-nubian,ear-trans. The other weights, poses and textures
        /// stay as they are without it, subject by subject.
        #[arg(long, value_delimiter = ',')]
        hold_at_mean: Vec<String>,
    },
    /// Measure the population's true surfaces against published norms (Markdown).
    PopulationReport {
        dir: PathBuf,
        /// Also write the report to this file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also render a contact sheet of the first 16 subjects to this PNG.
        #[arg(long)]
        sheet: Option<PathBuf>,
    },
    /// Render a mesh (PLY or OBJ) front and profile to a PNG, shaded or textured.
    Render {
        mesh: PathBuf,
        /// The texture image; the mesh must have texture coordinates.
        #[arg(long)]
        texture: Option<PathBuf>,
        /// The PNG file to write.
        #[arg(long)]
        out: PathBuf,
        /// Height of each view in pixels.
        #[arg(long, default_value_t = 512, value_parser = clap::value_parser!(u32).range(16..=8192))]
        size: u32,
        /// Where a PLY mesh's texture coordinates start: top-left (t down the image, as
        /// facesynth writes PLY) or bottom-left (v up, as Blender and MeshLab write it).
        /// OBJ is always bottom-left.
        #[arg(long, value_enum, default_value_t = UvOrigin::TopLeft)]
        ply_uv_origin: UvOrigin,
    },
    /// Make the generic head model (a remesh of the population's mean head) into a folder.
    Generic {
        #[arg(long, default_value_t = 186)]
        count: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "models/generic")]
        out: PathBuf,
        /// Also render the model (shaded, and by region with its feature points) to this PNG.
        #[arg(long)]
        sheet: Option<PathBuf>,
        /// Replace an earlier generic model (a folder with generic.json at its top).
        #[arg(long)]
        force: bool,
    },
    /// Fit the generic model to every scan of a population (paper §5) and report.
    ///
    /// A subject that cannot be fitted is reported with its reason and does not stop the
    /// others. Exit status: 0 when every subject was fitted; 3 when some were not (the
    /// others are written, and the last line says how many failed); 1 on any other error,
    /// including when no subject could be fitted (then nothing is written and an earlier
    /// output is kept).
    Fit {
        #[arg(long)]
        population: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "models/generic")]
        generic: PathBuf,
        /// Also write the Markdown summary here (e.g. docs/fitting.md).
        #[arg(long)]
        report: Option<PathBuf>,
        /// Also render a contact sheet of 8 subjects (scan, fit, error) to this PNG.
        #[arg(long)]
        sheet: Option<PathBuf>,
        /// Also write the mean cylindrical texture to this PNG.
        #[arg(long)]
        mean_texture: Option<PathBuf>,
        /// The paper's fit: warp on its 86 feature points alone, without the cranial
        /// anchors or the sliding semilandmarks, and move every vertex to its closest
        /// scan point, the feature points' too (they are otherwise held on their landmarks).
        #[arg(long)]
        paper: bool,
        /// Keep the warp on the cranial anchors; do not slide semilandmarks.
        #[arg(long, conflicts_with = "paper")]
        no_slide: bool,
        /// Let the neck border follow its neighbours instead of sliding along the scan's
        /// lower edge (for scans not cut where the generic model is).
        #[arg(long, conflicts_with_all = ["paper", "no_slide"])]
        no_neck_edge: bool,
        /// Replace an earlier output of `facesynth fit` (a folder with report.json at its top).
        #[arg(long)]
        force: bool,
    },
    /// Fetch and verify the MakeHuman assets now (other commands do it when needed).
    Assets,
    /// Build the model bundle (paper §6–7): from a population and its fits, fitting or even
    /// generating the population first when they are not given.
    Build {
        /// A population folder (default: generate one with --count and --seed).
        #[arg(long)]
        population: Option<PathBuf>,
        /// The population's fits (default: fit it first).
        #[arg(long)]
        fits: Option<PathBuf>,
        #[arg(long, default_value_t = 186)]
        count: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "models/generic")]
        generic: PathBuf,
        #[arg(long, default_value = facesynth::synth::DEFAULT_BUNDLE)]
        out: PathBuf,
        /// Leave these example ids out of the model (comma-separated).
        #[arg(long, value_delimiter = ',')]
        exclude: Vec<String>,
    },
    /// The paper's cross-validation (Table 4) and the control-accuracy table, as Markdown.
    Validate {
        #[arg(long)]
        population: PathBuf,
        #[arg(long)]
        fits: PathBuf,
        #[arg(long, default_value = "models/generic")]
        generic: PathBuf,
        /// Examples left out of the cross-validation model.
        #[arg(long, default_value_t = 10)]
        excluded: usize,
        /// Write the report here (e.g. docs/validation.md); it is printed as well.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Render a contact sheet of synthesized faces to this PNG (e.g. docs/synthesis.png).
        #[arg(long)]
        sheet: Option<PathBuf>,
        /// Scratch folder for the two bundles it builds.
        #[arg(long, default_value = "out/validate")]
        work: PathBuf,
    },
    /// Print a bundle's manifest summary (verifying its checksum).
    Inspect { bundle: PathBuf },
    /// Serve the HTTP API and the web page from a model bundle (building the default one when it is missing or in another format).
    Serve(facesynth::http::ServeArgs),
}

/// `--ply-uv-origin` (see `fit::PlyUvOrigin`, which a population declares in its
/// `population.json` instead).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
enum UvOrigin {
    TopLeft,
    BottomLeft,
}

fn main() -> ExitCode {
    let cli = Cli::try_parse().unwrap_or_else(|error| exit_with_env_hint(error));
    match run(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// clap reports a `FACESYNTH_*` variable set to the empty string as an empty value of its
/// flag (`invalid value '' for '--workers'`), without naming the variable. An operator
/// whose manifest or shell exports one empty needs the name, so it is added. Empty is
/// refused rather than read as unset: an empty `FACESYNTH_API_KEYS_FILE` silently taken
/// as "no keys" would open the API.
fn exit_with_env_hint(error: clap::Error) -> ! {
    // A flag's variable is FACESYNTH_ and the flag in capitals (`--api-keys-file`:
    // FACESYNTH_API_KEYS_FILE); only the variables of flags the error names count.
    let message = error.to_string();
    let empty: Vec<String> = std::env::vars_os()
        .filter(|(_, value)| value.is_empty())
        .filter_map(|(name, _)| name.into_string().ok())
        .filter(|name| {
            name.strip_prefix("FACESYNTH_")
                .is_some_and(|flag| message.contains(&format!("'--{}", flag.to_lowercase().replace('_', "-"))))
        })
        .collect();
    if !error.use_stderr() || empty.is_empty() {
        error.exit();
    }
    // Printing to stderr can only fail if stderr is gone, and then nothing can be said.
    let _ = error.print();
    eprintln!("note: set but empty in the environment: {} (unset it or give it a value)", empty.join(", "));
    std::process::exit(error.exit_code());
}

/// The exit status of `fit` when some subjects, but not all, could not be fitted.
const SOME_SUBJECTS_FAILED: u8 = 3;

fn run(command: Command) -> Result<ExitCode> {
    match command {
        Command::Population { count, seed, out, force, hold_at_mean } => {
            let started = Instant::now();
            let entries = population::build_population(&PopulationOptions {
                count,
                seed,
                out: out.clone(),
                force,
                hold_at_mean,
            })?;
            let points: usize = entries.iter().map(|e| e.scan_points).sum();
            eprintln!(
                "wrote {} subjects to {} in {:.1} s (mean {:.0} scan points)",
                entries.len(),
                out.display(),
                started.elapsed().as_secs_f64(),
                points as f64 / entries.len() as f64
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::PopulationReport { dir, out, sheet } => {
            if let Some(sheet) = sheet {
                population::contact_sheet(&dir, 16, 256)?
                    .save(&sheet)
                    .with_context(|| format!("writing {}", sheet.display()))?;
            }
            let mut assets = assets::Assets::open_default()?;
            let generator = population::Generator::new(&mut assets)?;
            let (eyes, skin) = generator.vertex_sets();
            let heads = realism::load_true_heads(&dir, &eyes, &skin)?;
            let text = realism::markdown(&realism::rows(&heads)?, &dir.display().to_string());
            print!("{text}");
            if let Some(out) = out {
                std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Render { mesh: mesh_path, texture, out, size, ply_uv_origin } => {
            if out.is_dir() || !out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
                bail!("--out {}: give the path of a .png file to write", out.display());
            }
            let origin = match ply_uv_origin {
                UvOrigin::TopLeft => fit::PlyUvOrigin::TopLeft,
                UvOrigin::BottomLeft => fit::PlyUvOrigin::BottomLeft,
            };
            let mesh = fit::read_scan(&mesh_path, origin)?;
            if texture.is_some() && mesh.uvs.is_none() {
                bail!("{} has no texture coordinates, so --texture cannot be applied to it", mesh_path.display());
            }
            let texture = texture
                .map(|t| {
                    image::open(&t).map(|i| i.to_rgb8()).with_context(|| format!("reading texture {}", t.display()))
                })
                .transpose()?;
            let opts = render::RenderOptions { height: size, textured: texture.is_some(), ..Default::default() };
            let img = render::render_front_and_profile(&mesh, texture.as_ref(), &opts);
            img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Generic { count, seed, out, sheet, force } => {
            let started = Instant::now();
            let (model, _) =
                fit::generic::build_generic(&fit::generic::GenericOptions { count, seed, out: out.clone(), force })?;
            eprintln!(
                "wrote the generic model ({} vertices, {} triangles) to {} in {:.1} s",
                model.mesh.vertex_count(),
                model.mesh.triangle_count(),
                out.display(),
                started.elapsed().as_secs_f64()
            );
            if let Some(path) = sheet {
                fit::generic::render_sheet(&model, 480)
                    .save(&path)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Fit {
            population,
            out,
            generic,
            report,
            sheet,
            mean_texture,
            paper,
            no_slide,
            no_neck_edge,
            force,
        } => {
            let defaults = fit::FitParams::default();
            let params = fit::FitParams {
                cranial_anchors: !paper,
                semilandmarks: if paper || no_slide { 0 } else { defaults.semilandmarks },
                neck_edge: !no_neck_edge,
                pin_feature_points: !paper,
                ..defaults
            };
            let started = Instant::now();
            let (outcomes, summary) = fit::fit_population(&fit::FitOptions {
                population: population.clone(),
                out: out.clone(),
                generic: generic.clone(),
                force,
                params: params.clone(),
            })?;
            let failed: Vec<&fit::SubjectOutcome> = outcomes.iter().filter(|o| o.result.is_err()).collect();
            for f in &failed {
                if let Some(why) = f.reason() {
                    eprintln!("subject {} failed: {why}", f.id);
                }
            }
            eprintln!(
                "fitted {} of {} subjects into {} in {:.1} s",
                outcomes.len() - failed.len(),
                outcomes.len(),
                out.display(),
                started.elapsed().as_secs_f64()
            );
            if let Some(path) = report {
                let command = format!(
                    "facesynth fit --population {} --out {}{}",
                    population.display(),
                    out.display(),
                    if paper {
                        " --paper"
                    } else if no_slide {
                        " --no-slide"
                    } else if no_neck_edge {
                        " --no-neck-edge"
                    } else {
                        ""
                    }
                );
                std::fs::write(&path, fit::report::markdown(&summary, &command))
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            let fitted: Vec<String> = outcomes.iter().filter(|o| o.result.is_ok()).map(|o| o.id.clone()).collect();
            if let Some(path) = mean_texture {
                fit::report::mean_texture(&out, &fitted)?
                    .save(&path)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if let Some(path) = sheet {
                let fitter = fit::Fitter::new(fit::generic::GenericModel::load(&generic)?, params)?;
                let truth_map = fit::generic::TruthMap::load(&generic)?;
                let ids: Vec<String> = fitted.iter().take(8).cloned().collect();
                fit::report::contact_sheet(&fitter, &population, &out, &ids, &truth_map)?
                    .save(&path)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            if failed.is_empty() {
                return Ok(ExitCode::SUCCESS);
            }
            eprintln!(
                "{} of {} subjects could not be fitted (their reasons are above); the other {} are in {} \
                 (exit status {SOME_SUBJECTS_FAILED})",
                failed.len(),
                outcomes.len(),
                outcomes.len() - failed.len(),
                out.display()
            );
            Ok(ExitCode::from(SOME_SUBJECTS_FAILED))
        }
        Command::Assets => {
            let path = assets::locate_wheel()?;
            println!("{} (SHA-256 verified)", path.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Build { population, fits, count, seed, generic, out, exclude } => {
            if fits.is_some() && population.is_none() {
                anyhow::bail!("--fits needs --population (the fits' subjects' attributes and demographics)");
            }
            let started = Instant::now();
            let opts = facesynth::synth::compile::BuildOptions {
                population,
                fits,
                count,
                seed,
                generic,
                out: out.clone(),
                exclude,
            };
            let report = facesynth::synth::compile::build(&opts, &mut |stage| {
                eprintln!("[{:>6.1} s] {stage}", started.elapsed().as_secs_f64())
            })?;
            eprintln!(
                "wrote {} ({:.1} MB, {} examples, id {}) in {:.1} s",
                out.display(),
                report.bytes as f64 / 1e6,
                report.examples,
                report.id,
                started.elapsed().as_secs_f64()
            );
            for (region, shape, texture) in &report.modes {
                eprintln!("  {:<6} {shape:>3} shape modes, {texture:>3} texture modes", region.name());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Validate { population, fits, generic, excluded, out, sheet, work } => {
            let started = Instant::now();
            let opts = facesynth::synth::validate::ValidateOptions { population, fits, generic, excluded, work, sheet };
            let text = facesynth::synth::validate::validate(&opts, &mut |stage| {
                eprintln!("[{:>6.1} s] {stage}", started.elapsed().as_secs_f64())
            })?;
            print!("{text}");
            if let Some(out) = out {
                std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Inspect { bundle } => {
            let started = Instant::now();
            let b = facesynth::bundle::Bundle::open(&bundle)?;
            print!("{}", facesynth::synth::compile::summary(&b, started.elapsed().as_secs_f64()));
            Ok(ExitCode::SUCCESS)
        }
        Command::Serve(args) => facesynth::http::run(args).map(|()| ExitCode::SUCCESS),
    }
}
