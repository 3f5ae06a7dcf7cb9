//! Anthropometric measurements (being written).
