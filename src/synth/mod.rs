//! The synthesis core (paper §6.3, §7): building the per-feature statistical models from
//! the fitted examples (`build`), the request vocabulary (`request`), and evaluating a
//! model held in a memory-mapped bundle (`model`). Plain synchronous Rust: the service
//! calls it off its async executor.

mod build;
mod model;
pub mod request;

pub use build::*;
pub use model::*;
pub use request::*;
