//! The synchronous job behind `POST /v1/synthesize` and `POST /v1/transfer`: the model's
//! face, its texture encoded, the .glb written. Runs on a worker thread.

use std::time::Instant;

use crate::gltf::{encode_texture, write_glb, GlbInput};
use crate::http::metrics::Metrics;
use crate::synth::{Face, Model, RequestError, Resolved, SynthesizeRequest, TextureOutput, TransferRequest};

pub const GENERATOR: &str = concat!("facesynth ", env!("CARGO_PKG_VERSION"));

/// What a request asks the worker to make.
pub enum Job {
    Synthesize(SynthesizeRequest),
    Transfer(TransferRequest),
}

impl Job {
    /// Checks and resolves the request against the model ([`Model::resolve_synthesis`]):
    /// cheap, and everything that can refuse it.
    pub fn resolve(&self, model: &Model) -> Result<Resolved, RequestError> {
        match self {
            Job::Synthesize(r) => model.resolve_synthesis(r),
            Job::Transfer(r) => model.resolve_transfer(r),
        }
    }

    pub fn texture(&self) -> TextureOutput {
        match self {
            Job::Synthesize(r) => r.output.texture,
            Job::Transfer(r) => r.output.texture,
        }
    }
}

/// Why a job made no .glb.
#[derive(Debug)]
pub enum Failure {
    /// The model refused the request (4xx).
    Request(RequestError),
    /// Writing the texture or the .glb failed: a bug (500, logged).
    Internal(String),
}

/// Makes a resolved job's face and its .glb, recording each stage's time in `metrics`.
pub fn run(model: &Model, resolved: Resolved, texture: TextureOutput, metrics: &Metrics) -> Result<Vec<u8>, Failure> {
    let face = model.make(resolved).map_err(Failure::Request)?;
    for (stage, seconds) in &face.timings {
        metrics.stage(stage, *seconds);
    }
    let glb = encode(model, &face, texture, metrics)?;
    metrics.glb_bytes.observe(glb.len() as f64);
    Ok(glb)
}

fn encode(model: &Model, face: &Face, texture: TextureOutput, metrics: &Metrics) -> Result<Vec<u8>, Failure> {
    let started = Instant::now();
    let (image, mime) =
        encode_texture(&face.texture, texture).map_err(|e| Failure::Internal(format!("encoding the texture: {e}")))?;
    metrics.stage("encode_texture", started.elapsed().as_secs_f64());
    let started = Instant::now();
    let level = model.level(face.level);
    let glb = write_glb(&GlbInput {
        positions_mm: &face.positions,
        triangles: &level.triangles,
        split: &level.split,
        image: &image,
        image_mime: mime,
        generator: GENERATOR,
        provenance: &face.provenance,
    })
    .map_err(|e| Failure::Internal(format!("writing the glb: {e}")))?;
    metrics.stage("write_glb", started.elapsed().as_secs_f64());
    Ok(glb)
}
