//! The synthesis core (paper §6.3, §7): building the per-feature statistical models from
//! the fitted examples (`build`, `presets`) and writing them into a bundle (`compile`),
//! the request vocabulary (`request`), and evaluating a model held in a memory-mapped
//! bundle (`model`). Plain synchronous Rust: the service calls it off its async executor.

mod build;
pub mod compile;
mod model;
pub mod presets;
pub mod request;
pub mod validate;

pub use build::*;
pub use model::*;
pub use request::*;
