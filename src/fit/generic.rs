//! The generic head model (being written).
