//! glTF binary (.glb) output (design §5): placeholder, being written.

/// A level's triangles re-indexed so that no triangle crosses the texture seam.
pub struct SeamSplit {
    /// For each output vertex, the mesh vertex it copies.
    pub source: Vec<u32>,
    pub uvs: Vec<[f32; 2]>,
    pub triangles: Vec<[u32; 3]>,
}
