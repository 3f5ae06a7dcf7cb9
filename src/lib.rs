//! facesynth: statistical local-feature face synthesis after Zhang & Badler,
//! *Face Modeling and Editing with Statistical Local Feature Control Models*.
//!
//! The modules follow the data flow (see ARCHITECTURE.md): `assets` and `population`
//! make the example database, `fit` brings it into correspondence with the generic
//! head, `mesh` is the shared geometry, `render` draws any mesh.

pub mod anthropometry;
pub mod assets;
pub mod blend;
pub mod bundle;
pub mod cylinder;
pub mod fit;
pub mod gltf;
pub mod http;
pub mod mesh;
pub mod output;
pub mod population;
pub mod rbf;
pub mod render;
pub mod skin_tone;
pub mod stats;
pub mod synth;
pub mod texture;
