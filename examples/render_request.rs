//! Renders the faces of `POST /v1/synthesize` and `POST /v1/transfer` requests (a body
//! whose `features` is an array is a transfer), front and profile, to one PNG:
//! one row per request, textured on the left and shaded without texture on the right, so
//! that a line on a face can be told to be in the texture or in the geometry. With
//! `--close-up` each view is cropped to the middle of the face (brows to mouth) and drawn
//! at twice the scale, so that a crease between two features shows.
//!
//! ```text
//! cargo run --release --example render_request -- --out /tmp/faces.png '{"random": {"seed": 2}}' '{}' \
//!     '{"features": [{"feature": "nose", "from": {"example": "S002"}, "mode": "exact"}]}'
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use facesynth::render::{contact_sheet, render_front_and_profile, RenderOptions};
use facesynth::synth::{Model, DEFAULT_BUNDLE};

#[path = "shared/requests.rs"]
mod requests;
use requests::Request;

#[derive(Parser)]
struct Args {
    /// The model bundle.
    #[arg(long, default_value = DEFAULT_BUNDLE)]
    bundle: PathBuf,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// Height of each view in pixels.
    #[arg(long, default_value_t = 360)]
    size: u32,
    /// Crop each view to the middle of the face, at twice the scale.
    #[arg(long)]
    close_up: bool,
    /// Request bodies (JSON), one row each.
    #[arg(required = true)]
    requests: Vec<String>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let model = Model::open(&args.bundle)?;
    let mut tiles = Vec::new();
    for (i, body) in args.requests.iter().enumerate() {
        let face = Request::parse(body, i + 1)?.run(&model).with_context(|| format!("request {}", i + 1))?;
        let mesh = model.mesh(&face);
        for textured in [true, false] {
            let height = if args.close_up { 2 * args.size } else { args.size };
            let pair = render_front_and_profile(
                &mesh,
                Some(&face.texture),
                &RenderOptions { height, textured, ..Default::default() },
            );
            tiles.push(if args.close_up { close_up(&pair) } else { pair });
        }
    }
    contact_sheet(&tiles, 2, 6, [255, 255, 255])
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("{}", args.out.display());
    Ok(())
}

/// The middle of the face from a front-and-profile pair (`render_front_and_profile`: two
/// square views side by side, the head framed alike in both): half the view's width and
/// height from each, the front centred, the profile on the face's side, side by side.
fn close_up(pair: &image::RgbImage) -> image::RgbImage {
    let h = pair.height();
    let (w, top) = (h / 2, h / 4);
    let mut out = image::RgbImage::new(2 * w, w);
    let front = image::imageops::crop_imm(pair, h / 4, top, w, w).to_image();
    let profile = image::imageops::crop_imm(pair, h + h / 10, top, w, w).to_image();
    image::imageops::replace(&mut out, &front, 0, 0);
    image::imageops::replace(&mut out, &profile, w as i64, 0);
    out
}
