//! Model fitting (paper §5): bringing every scan into full correspondence with the
//! generic head.

pub mod generic;
