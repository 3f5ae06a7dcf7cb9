//! The HTTP service (design §5): placeholder, being written.
