//! A statistical face model served from a memory-mapped bundle (design §4): the runtime
//! side of the synthesis core. Being written; the public API below is fixed.

use std::path::Path;
use std::sync::Arc;

use crate::bundle::{Bundle, BundleError};
use crate::synth::request::{FaceRequest, OutputOptions, RequestError, SynthesizeRequest, TransferRequest};

/// Why a bundle cannot serve as a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Bundle(#[from] BundleError),
    #[error("bundle {path}: {reason}; rebuild it with `facesynth build`")]
    Invalid { path: String, reason: String },
}

/// One level's triangles with the texture seam split (vertices duplicated where a
/// triangle crosses u = 0/1).
pub struct LevelMesh {
    pub level: u8,
    /// Vertices of the level (before the seam split).
    pub vertex_count: usize,
    pub split: crate::gltf::SeamSplit,
}

/// A synthesized head.
pub struct Face {
    pub level: u8,
    /// One position per vertex of the level, mm, standard posture (+Y up, face towards +Z).
    pub positions: Vec<[f32; 3]>,
    /// The 800 × 505 cylindrical texture.
    pub texture: image::RgbImage,
    /// `asset.extras.facesynth`: bundle id, canonical request, resolved parameters.
    pub provenance: serde_json::Value,
    /// Wall time of each synthesis stage, seconds.
    pub timings: Vec<(&'static str, f64)>,
}

pub struct Model {
    bundle: Arc<Bundle>,
}

impl Model {
    /// Opens (and verifies) a bundle and prepares the model; no array is copied.
    pub fn open(path: &Path) -> Result<Model, ModelError> {
        let bundle = Arc::new(Bundle::open(path)?);
        Ok(Model { bundle })
    }

    pub fn bundle_id(&self) -> &str {
        self.bundle.id()
    }

    /// The `GET /v1/model` body.
    pub fn description(&self) -> &serde_json::Value {
        todo!()
    }

    /// The `GET /v1/examples/{id}` body, `None` for an unknown id.
    pub fn example(&self, _id: &str) -> Option<serde_json::Value> {
        todo!()
    }

    /// The mesh of a level (0, 1, 2).
    pub fn level(&self, _level: u8) -> &LevelMesh {
        todo!()
    }

    /// A strong validator of the response to a request: the program version, bundle id
    /// and the canonical request, hashed. Equal keys ⇒ byte-identical bodies.
    pub fn cache_key(&self, _canonical_request: &serde_json::Value) -> String {
        todo!()
    }

    pub fn synthesize(&self, _request: &SynthesizeRequest) -> Result<Face, RequestError> {
        todo!()
    }

    pub fn transfer(&self, _request: &TransferRequest) -> Result<Face, RequestError> {
        todo!()
    }

    pub fn synthesize_face(&self, _face: &FaceRequest, _output: &OutputOptions) -> Result<Face, RequestError> {
        todo!()
    }
}
