//! Times the synthesis core on given requests: each one `--runs` times in a row, printing
//! the fastest and the median run. For comparing two builds on a machine whose speed
//! swings (run the two binaries in turn, a few times), and, with few runs, under
//! `valgrind --tool=cachegrind`, which counts instructions whatever else the machine is
//! doing (subtract a run with a reference request to remove the bundle's opening).
//!
//! ```text
//! cargo build --release --example request_cost
//! target/release/examples/request_cost --runs 200 '{"features": {"nose": {"texture": {"nose_skin_dark": 0.8}}}}'
//! valgrind --tool=cachegrind target/release/examples/request_cost --runs 10 '{}'
//! ```

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use facesynth::synth::{Model, DEFAULT_BUNDLE};

#[path = "shared/requests.rs"]
mod requests;
use requests::Request;

#[derive(Parser)]
struct Args {
    /// The model bundle.
    #[arg(long, default_value = DEFAULT_BUNDLE)]
    bundle: PathBuf,
    /// Syntheses per request.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Request bodies (JSON); a body whose `features` is an array is a transfer.
    #[arg(required = true)]
    requests: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    anyhow::ensure!(args.runs > 0, "--runs must be at least 1");
    let model = Model::open(&args.bundle)?;
    for (i, body) in args.requests.iter().enumerate() {
        let request = Request::parse(body, i + 1)?;
        let mut times = Vec::with_capacity(args.runs);
        for _ in 0..args.runs {
            let start = Instant::now();
            let face = request.run(&model).with_context(|| format!("request {}", i + 1))?;
            times.push(start.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(face);
        }
        times.sort_by(f64::total_cmp);
        println!(
            "request {}: fastest {:.3} ms, median {:.3} ms over {} runs",
            i + 1,
            times[0],
            times[times.len() / 2],
            args.runs
        );
    }
    Ok(())
}
