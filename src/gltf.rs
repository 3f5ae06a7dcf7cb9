//! glTF 2.0 binary (.glb) output (design §5): one textured, triangulated head.
//!
//! The file holds one buffer (the GLB `BIN` chunk) with, in this order, POSITION (VEC3
//! f32, metres), NORMAL (VEC3 f32), TEXCOORD_0 (VEC2 f32), the indices (SCALAR u32) and
//! the embedded image; one mesh of one indexed TRIANGLES primitive; one node; one scene;
//! one material whose base colour texture is the cylindrical head texture. The JSON is
//! built from `gltf_json` types and serialized with `serde_json`, so the same input always
//! gives the same bytes.
//!
//! Coordinates: +Y up, the face towards +Z, triangles counter-clockwise seen from outside
//! (glTF's front faces), which is the winding of the generic head. The cylindrical
//! texture wraps around the head with its seam at the back (u = 0 ≡ 1); [`SeamSplit`]
//! duplicates the vertices of the triangles that cross it, giving the copies u + 1, and
//! the sampler repeats in u, so the texture is continuous across the seam.

use std::io::Cursor;

use gltf_json as json;
use json::validation::{Checked::Valid, USize64};

use crate::synth::TextureOutput;

/// Why a .glb or its texture could not be written.
#[derive(Debug, thiserror::Error)]
pub enum GltfError {
    /// The mesh, split, image or MIME type given to [`write_glb`] are inconsistent.
    #[error("invalid glTF input: {0}")]
    InvalidInput(String),
    /// The file would exceed the 4 GiB a GLB can address.
    #[error("the GLB would be {0} bytes, over the 4 GiB limit of the format")]
    TooLarge(u64),
    #[error("serializing the glTF JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("encoding the texture: {0}")]
    Image(#[from] image::ImageError),
}

/// A level's triangles re-indexed so that no triangle crosses the texture seam.
///
/// Output vertex `i` is mesh vertex `i` for `i < n` (the mesh's vertex count); the seam
/// duplicates follow, in the order the triangles first need them.
#[derive(Debug, Clone, PartialEq)]
pub struct SeamSplit {
    /// For each output vertex, the mesh vertex it copies.
    pub source: Vec<u32>,
    /// For each output vertex, its texture coordinate: u in [0, 2) (a duplicate has its
    /// source's u + 1), v in [0, 1] downwards.
    pub uvs: Vec<[f32; 2]>,
    /// The mesh's triangles, in order, with corners re-pointed at duplicates where needed.
    pub triangles: Vec<[u32; 3]>,
}

impl SeamSplit {
    /// Splits `triangles` along the seam of the cylindrical coordinates `uvs` (one per mesh
    /// vertex): `u = (atan2(x, z) + π) / 2π` in [0, 1], wrapping at the back of the head
    /// (u = 0 ≡ 1), `v` in [0, 1] downwards (image row / height).
    ///
    /// The texture is periodic in u, so each triangle may take its corners' u values
    /// modulo one. The triangle is drawn over the shortest arc that holds its corners: when the
    /// widest angular gap between its corners is not the one that passes through the seam,
    /// it crosses the seam, and its corners before that gap (the low side, u near 0) are
    /// replaced by duplicates with u + 1, so it is drawn across u = 1 with coordinates just
    /// above 1 (the sampler's wrapS is REPEAT). One duplicate per mesh vertex is shared by
    /// all the triangles that need it. A triangle that does not surround the Y axis then
    /// spans less than half a turn in u; one that does (at the crown, where the axis
    /// leaves the head) cannot be mapped without smearing whatever is done, and gets the
    /// shortest span its corners allow.
    ///
    /// The coordinates may be f32 (a bundle's, read in place without a converted copy) or
    /// f64; the split is computed in f64 either way.
    ///
    /// # Panics
    /// If a triangle refers to a vertex with no uv, or there are 2³² vertices or more.
    pub fn new<T: Copy + Into<f64>>(triangles: &[[u32; 3]], uvs: &[[T; 2]]) -> SeamSplit {
        let n = uvs.len();
        assert!(u32::try_from(n).is_ok(), "SeamSplit: {n} vertices do not fit u32 indices");
        let mut source: Vec<u32> = (0..n as u32).collect();
        let mut out_uvs: Vec<[f32; 2]> = uvs.iter().map(|&[u, v]| [u.into() as f32, v.into() as f32]).collect();
        // duplicate[v]: the index of vertex v's u + 1 copy, or u32::MAX before it is needed.
        let mut duplicate = vec![u32::MAX; n];
        let mut out_triangles = Vec::with_capacity(triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            let u = tri.map(|i| match uvs.get(i as usize) {
                Some(uv) => uv[0].into(),
                None => panic!("SeamSplit: triangle {t} refers to vertex {i}, but there are {n} uvs"),
            });
            let Some(cut) = seam_cut(u) else {
                out_triangles.push(*tri);
                continue;
            };
            let mut split = *tri;
            for (corner, &u_corner) in split.iter_mut().zip(&u) {
                if u_corner <= cut {
                    let v = *corner as usize;
                    if duplicate[v] == u32::MAX {
                        duplicate[v] = u32::try_from(source.len()).expect("SeamSplit: too many seam duplicates");
                        source.push(v as u32);
                        out_uvs.push([(uvs[v][0].into() + 1.0) as f32, uvs[v][1].into() as f32]);
                    }
                    *corner = duplicate[v];
                }
            }
            out_triangles.push(split);
        }
        SeamSplit { source, uvs: out_uvs, triangles: out_triangles }
    }

    /// Output vertices: the mesh's plus the seam duplicates.
    pub fn vertex_count(&self) -> usize {
        self.source.len()
    }
}

/// Whether a triangle with corner u values `u` (in [0, 1]) crosses the seam, and if so
/// the largest u of the low side (the corners to shift by + 1).
///
/// On the circle of u mod 1 the three corners leave three gaps; the triangle is drawn over
/// the complement of the widest one. If that is the gap through the seam (from the largest
/// u round to the smallest + 1) the triangle stays as it is (ties included); otherwise the
/// corners below the widest gap move up by one.
fn seam_cut(u: [f64; 3]) -> Option<f64> {
    // Three compare-exchanges: `sort_by` costs more than the rest of the split. Values that
    // compare equal in the total order are the same bits, so the result is the one it gives.
    let mut s = u;
    for (i, j) in [(0, 1), (1, 2), (0, 1)] {
        if s[i].total_cmp(&s[j]).is_gt() {
            s.swap(i, j);
        }
    }
    let (low_gap, high_gap, wrap_gap) = (s[1] - s[0], s[2] - s[1], s[0] + 1.0 - s[2]);
    // NaN never compares greater, so a NaN coordinate leaves the triangle alone.
    if low_gap > wrap_gap && low_gap >= high_gap {
        Some(s[0])
    } else if high_gap > wrap_gap && high_gap > low_gap {
        Some(s[1])
    } else {
        None
    }
}

/// Area-weighted vertex normals of a mesh: each vertex gets the normalized sum of its
/// triangles' cross products `(b − a) × (c − a)`. With the counter-clockwise-from-outside
/// winding of the head these point outward (a clockwise mesh would get inward normals). A
/// vertex with no area around it gets +Z. Sums are in f64; the results are unit length.
///
/// # Panics
/// If a triangle refers to a vertex beyond `positions`.
pub fn vertex_normals(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut sums = vec![[0.0f64; 3]; positions.len()];
    for (t, tri) in triangles.iter().enumerate() {
        let [a, b, c] = tri.map(|i| match positions.get(i as usize) {
            Some(p) => p.map(f64::from),
            None => panic!("vertex_normals: triangle {t} refers to vertex {i}, but there are {}", positions.len()),
        });
        let (e1, e2) = ([b[0] - a[0], b[1] - a[1], b[2] - a[2]], [c[0] - a[0], c[1] - a[1], c[2] - a[2]]);
        let cross = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        for &i in tri {
            let sum = &mut sums[i as usize];
            for k in 0..3 {
                sum[k] += cross[k];
            }
        }
    }
    sums.iter()
        .map(|s| {
            let length = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
            if length > 0.0 && length.is_finite() {
                [(s[0] / length) as f32, (s[1] / length) as f32, (s[2] / length) as f32]
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect()
}

/// Everything one .glb holds.
pub struct GlbInput<'a> {
    /// Positions in MILLIMETRES, one per mesh vertex (before the split); written in metres.
    pub positions_mm: &'a [[f32; 3]],
    /// The mesh's own triangles (before the split, counter-clockwise from outside), for the
    /// normals: seam duplicates take their source vertex's normal so shading shows no seam.
    pub triangles: &'a [[u32; 3]],
    /// `triangles` split along the texture seam ([`SeamSplit::new`]).
    pub split: &'a SeamSplit,
    /// Encoded image bytes (PNG or JPEG) and its MIME type (`image/png`, `image/jpeg`).
    pub image: &'a [u8],
    pub image_mime: &'a str,
    /// `asset.generator`, e.g. "facesynth 0.1.0".
    pub generator: &'a str,
    /// Written as `asset.extras` = {"facesynth": provenance}.
    pub provenance: &'a serde_json::Value,
}

const GLB_MAGIC: &[u8; 4] = b"glTF";
const GLB_VERSION: u32 = 2;
const CHUNK_JSON: &[u8; 4] = b"JSON";
const CHUNK_BIN: &[u8; 4] = b"BIN\0";

/// Writes a glTF 2.0 binary file: deterministic, byte for byte, for a given input.
pub fn write_glb(input: &GlbInput) -> Result<Vec<u8>, GltfError> {
    check_input(input)?;
    let split = input.split;
    let vertex_count = split.vertex_count();
    let mesh_normals = vertex_normals(input.positions_mm, input.triangles);
    let positions_m: Vec<[f32; 3]> =
        split.source.iter().map(|&s| input.positions_mm[s as usize].map(|x| x / 1000.0)).collect();

    // The BIN chunk: every section is a multiple of 4 bytes long except the image, which
    // comes last, so every accessor is aligned.
    let mut bin: Vec<u8> = Vec::with_capacity(vertex_count * 32 + split.triangles.len() * 12 + input.image.len() + 3);
    let positions_view = section(&mut bin, |b| positions_m.iter().flatten().for_each(|x| put(b, x.to_le_bytes())));
    let normals_view = section(&mut bin, |b| {
        split.source.iter().flat_map(|&s| mesh_normals[s as usize]).for_each(|x| put(b, x.to_le_bytes()))
    });
    let uvs_view = section(&mut bin, |b| split.uvs.iter().flatten().for_each(|x| put(b, x.to_le_bytes())));
    let indices_view = section(&mut bin, |b| split.triangles.iter().flatten().for_each(|i| put(b, i.to_le_bytes())));
    let image_view = section(&mut bin, |b| b.extend_from_slice(input.image));
    let buffer_length = bin.len();

    let (min, max) = bounds(&positions_m);
    let root = document(&Document {
        buffer_length,
        views: [positions_view, normals_view, uvs_view, indices_view, image_view],
        vertex_count,
        index_count: split.triangles.len() * 3,
        position_bounds: (min, max),
        image_mime: input.image_mime,
        generator: input.generator,
    });

    // gltf-json cannot carry extras without its `extras` feature, so they go in through a
    // serde_json::Value. The Value is parsed back from gltf-json's own text so that its f32
    // fields keep their short decimal form (0.8, not 0.800000011920929).
    let mut value: serde_json::Value = serde_json::from_str(&root.to_string()?)?;
    value["asset"]["extras"] = serde_json::json!({ "facesynth": input.provenance });
    let mut json_chunk = serde_json::to_vec(&value)?;
    json_chunk.resize(json_chunk.len().next_multiple_of(4), b' ');
    bin.resize(bin.len().next_multiple_of(4), 0);

    let total = 12 + 8 + json_chunk.len() as u64 + 8 + bin.len() as u64;
    let total_u32 = u32::try_from(total).map_err(|_| GltfError::TooLarge(total))?;
    let mut glb = Vec::with_capacity(total as usize);
    glb.extend_from_slice(GLB_MAGIC);
    glb.extend_from_slice(&GLB_VERSION.to_le_bytes());
    glb.extend_from_slice(&total_u32.to_le_bytes());
    for (kind, chunk) in [(CHUNK_JSON, &json_chunk), (CHUNK_BIN, &bin)] {
        glb.extend_from_slice(&(chunk.len() as u32).to_le_bytes());
        glb.extend_from_slice(kind);
        glb.extend_from_slice(chunk);
    }
    debug_assert_eq!(glb.len() as u64, total);
    Ok(glb)
}

/// Appends what `write` writes; returns its (byte offset, byte length).
fn section(bin: &mut Vec<u8>, write: impl FnOnce(&mut Vec<u8>)) -> (usize, usize) {
    let start = bin.len();
    write(bin);
    (start, bin.len() - start)
}

fn put(bin: &mut Vec<u8>, bytes: [u8; 4]) {
    bin.extend_from_slice(&bytes);
}

fn invalid(message: String) -> GltfError {
    GltfError::InvalidInput(message)
}

/// Everything the validator (or a viewer) would refuse, caught before writing.
fn check_input(input: &GlbInput) -> Result<(), GltfError> {
    let n = input.positions_mm.len();
    let split = input.split;
    let count = split.vertex_count();
    if count < n {
        return Err(invalid(format!("the split has {count} vertices, fewer than the mesh's {n}")));
    }
    if split.uvs.len() != count {
        return Err(invalid(format!("the split has {} uvs for {count} vertices", split.uvs.len())));
    }
    if u32::try_from(count).is_err() {
        return Err(invalid(format!("{count} vertices do not fit u32 indices")));
    }
    if let Some(i) = split.source[..n].iter().enumerate().position(|(i, &s)| s as usize != i) {
        return Err(invalid(format!("split vertex {i} copies mesh vertex {}, not itself", split.source[i])));
    }
    if let Some(&s) = split.source.iter().find(|&&s| s as usize >= n) {
        return Err(invalid(format!("a split vertex copies mesh vertex {s}, but the mesh has {n}")));
    }
    if let Some(i) = input.positions_mm.iter().position(|p| !p.iter().all(|x| x.is_finite())) {
        return Err(invalid(format!("position {i} is not finite: {:?}", input.positions_mm[i])));
    }
    if let Some(i) = split.uvs.iter().position(|uv| !uv.iter().all(|x| x.is_finite())) {
        return Err(invalid(format!("uv {i} is not finite: {:?}", split.uvs[i])));
    }
    if split.triangles.is_empty() {
        return Err(invalid("the mesh has no triangles".into()));
    }
    if split.triangles.len() != input.triangles.len() {
        return Err(invalid(format!(
            "the split has {} triangles, the mesh {}",
            split.triangles.len(),
            input.triangles.len()
        )));
    }
    for (t, (s, m)) in split.triangles.iter().zip(input.triangles).enumerate() {
        for (&si, &mi) in s.iter().zip(m) {
            if mi as usize >= n || si as usize >= count || split.source[si as usize] != mi {
                return Err(invalid(format!("split triangle {t} {s:?} does not match mesh triangle {m:?}")));
            }
        }
    }
    match input.image_mime {
        "image/png" | "image/jpeg" => {}
        other => return Err(invalid(format!("image MIME type {other:?}: glTF embeds only image/png and image/jpeg"))),
    }
    if input.image.is_empty() {
        return Err(invalid("the image is empty".into()));
    }
    Ok(())
}

/// Per-component minimum and maximum, as the f32 values written.
fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            min[k] = min[k].min(p[k]);
            max[k] = max[k].max(p[k]);
        }
    }
    (min, max)
}

/// What the JSON document says about the buffer.
struct Document<'a> {
    buffer_length: usize,
    /// (byte offset, byte length) of positions, normals, uvs, indices, image.
    views: [(usize, usize); 5],
    vertex_count: usize,
    index_count: usize,
    position_bounds: ([f32; 3], [f32; 3]),
    image_mime: &'a str,
    generator: &'a str,
}

fn document(d: &Document) -> json::Root {
    use json::accessor::{ComponentType, GenericComponentType, Type};
    use json::buffer::Target;
    use json::texture::{MagFilter, MinFilter, WrappingMode};

    let mut root = json::Root {
        asset: json::Asset { generator: Some(d.generator.to_string()), ..Default::default() },
        ..Default::default()
    };
    let buffer = root.push(json::Buffer {
        byte_length: USize64::from(d.buffer_length),
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let views: Vec<json::Index<json::buffer::View>> = d
        .views
        .iter()
        .zip([
            Some(Target::ArrayBuffer),
            Some(Target::ArrayBuffer),
            Some(Target::ArrayBuffer),
            Some(Target::ElementArrayBuffer),
            None,
        ])
        .map(|(&(offset, length), target)| {
            root.push(json::buffer::View {
                buffer,
                byte_length: USize64::from(length),
                byte_offset: Some(USize64::from(offset)),
                byte_stride: None,
                target: target.map(Valid),
                extensions: None,
                extras: Default::default(),
            })
        })
        .collect();
    let mut accessor =
        |view: usize, count: usize, component: ComponentType, type_: Type, bounds: Option<([f32; 3], [f32; 3])>| {
            let to_value = |v: [f32; 3]| serde_json::Value::from(v.map(f64::from).to_vec());
            root.push(json::Accessor {
                buffer_view: Some(views[view]),
                byte_offset: Some(USize64(0)),
                count: USize64::from(count),
                component_type: Valid(GenericComponentType(component)),
                extensions: None,
                extras: Default::default(),
                type_: Valid(type_),
                min: bounds.map(|b| to_value(b.0)),
                max: bounds.map(|b| to_value(b.1)),
                normalized: false,
                sparse: None,
            })
        };
    let positions = accessor(0, d.vertex_count, ComponentType::F32, Type::Vec3, Some(d.position_bounds));
    let normals = accessor(1, d.vertex_count, ComponentType::F32, Type::Vec3, None);
    let uvs = accessor(2, d.vertex_count, ComponentType::F32, Type::Vec2, None);
    let indices = accessor(3, d.index_count, ComponentType::U32, Type::Scalar, None);

    let image = root.push(json::Image {
        buffer_view: Some(views[4]),
        mime_type: Some(json::image::MimeType(d.image_mime.to_string())),
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let sampler = root.push(json::texture::Sampler {
        mag_filter: Some(Valid(MagFilter::Linear)),
        min_filter: Some(Valid(MinFilter::Linear)),
        wrap_s: Valid(WrappingMode::Repeat),
        wrap_t: Valid(WrappingMode::ClampToEdge),
        ..Default::default()
    });
    let texture = root.push(json::Texture {
        sampler: Some(sampler),
        source: image,
        extensions: None,
        extras: Default::default(),
    });
    let material = root.push(json::Material {
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_texture: Some(json::texture::Info {
                index: texture,
                tex_coord: 0,
                extensions: None,
                extras: Default::default(),
            }),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(0.8),
            ..Default::default()
        },
        double_sided: false,
        ..Default::default()
    });
    let attributes = [
        (json::mesh::Semantic::Positions, positions),
        (json::mesh::Semantic::Normals, normals),
        (json::mesh::Semantic::TexCoords(0), uvs),
    ];
    let mesh = root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        primitives: vec![json::mesh::Primitive {
            attributes: attributes.into_iter().map(|(s, a)| (Valid(s), a)).collect(),
            extensions: None,
            extras: Default::default(),
            indices: Some(indices),
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });
    let node = root.push(json::Node { mesh: Some(mesh), ..Default::default() });
    let scene = root.push(json::Scene { extensions: None, extras: Default::default(), nodes: vec![node] });
    root.scene = Some(scene);
    root
}

/// Encodes the 800 × 505 texture for embedding: PNG with fast compression (this is on the
/// request path) or JPEG at `quality` (1–100; clamped into that range). Returns the bytes
/// and their MIME type.
pub fn encode_texture(image: &image::RgbImage, output: TextureOutput) -> Result<(Vec<u8>, &'static str), GltfError> {
    use image::ImageEncoder;
    let mut bytes = Vec::with_capacity(image.as_raw().len() / 2);
    let (width, height) = image.dimensions();
    match output {
        TextureOutput::Png {} => {
            let encoder = image::codecs::png::PngEncoder::new_with_quality(
                Cursor::new(&mut bytes),
                image::codecs::png::CompressionType::Fast,
                image::codecs::png::FilterType::Adaptive,
            );
            encoder.write_image(image.as_raw(), width, height, image::ExtendedColorType::Rgb8)?;
            Ok((bytes, "image/png"))
        }
        TextureOutput::Jpeg { quality } => {
            let mut encoder =
                image::codecs::jpeg::JpegEncoder::new_with_quality(Cursor::new(&mut bytes), quality.clamp(1, 100));
            encoder.encode_image(image)?;
            Ok((bytes, "image/jpeg"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circular_span(u: [f64; 3]) -> f64 {
        let mut s = u.map(|x| x.rem_euclid(1.0));
        s.sort_by(f64::total_cmp);
        1.0 - (s[1] - s[0]).max(s[2] - s[1]).max(s[0] + 1.0 - s[2])
    }

    fn span(u: impl IntoIterator<Item = f64> + Clone) -> f64 {
        u.clone().into_iter().fold(f64::NEG_INFINITY, f64::max) - u.into_iter().fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn seam_cut_shifts_the_low_side_of_a_crossing_triangle() {
        assert_eq!(seam_cut([0.98, 0.99, 0.01]), Some(0.01));
        assert_eq!(seam_cut([0.01, 0.97, 0.02]), Some(0.02));
        assert_eq!(seam_cut([0.1, 0.2, 0.3]), None);
        assert_eq!(seam_cut([0.0, 0.5, 0.5]), None, "half a turn either way: left alone");
        assert_eq!(seam_cut([0.1, 0.55, 0.55]), None);
        assert_eq!(seam_cut([0.9, 0.9, 0.9]), None);
        assert_eq!(seam_cut([0.0, 1.0, 0.999]), Some(0.0));
        assert_eq!(seam_cut([f64::NAN, 0.1, 0.9]), None);
    }

    #[test]
    fn every_triangle_gets_its_shortest_arc_and_keeps_its_coordinates_modulo_one() {
        // Random triangles over random coordinates (a fixed LCG, so the test is repeatable).
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let n = 200;
        let uvs: Vec<[f64; 2]> = (0..n).map(|_| [next(), next()]).collect();
        let triangles: Vec<[u32; 3]> = (0..2000).map(|_| [0, 1, 2].map(|_| (next() * n as f64) as u32)).collect();
        let split = SeamSplit::new(&triangles, &uvs);
        assert_eq!(split.triangles.len(), triangles.len());
        assert_eq!(split.uvs.len(), split.vertex_count());
        assert_eq!(split.source.len(), split.vertex_count());
        assert!(split.vertex_count() <= 2 * n);
        for (out, tri) in split.triangles.iter().zip(&triangles) {
            let u_in = tri.map(|i| uvs[i as usize][0]);
            let u_out = out.map(|i| split.uvs[i as usize][0] as f64);
            for k in 0..3 {
                let s = split.source[out[k] as usize];
                assert_eq!(s, tri[k]);
                assert!((u_out[k] - u_in[k]).rem_euclid(1.0).min(1.0 - (u_out[k] - u_in[k]).rem_euclid(1.0)) < 1e-6);
                assert_eq!(split.uvs[out[k] as usize][1], uvs[s as usize][1] as f32);
                assert!((0.0..2.0).contains(&u_out[k]));
            }
            assert!((span(u_out) - circular_span(u_in)).abs() < 1e-6, "{u_in:?} -> {u_out:?}");
        }
    }

    #[test]
    fn triangles_that_need_the_same_copy_share_it() {
        // A strip across the seam: vertices 0, 1 at u ≈ 1, vertices 2, 3 at u ≈ 0.
        let uvs = [[0.99, 0.1], [0.99, 0.2], [0.01, 0.1], [0.01, 0.2], [0.5, 0.5]];
        let triangles = [[0, 1, 2], [2, 1, 3], [3, 4, 2]];
        let split = SeamSplit::new(&triangles, &uvs);
        assert_eq!(split.source, vec![0, 1, 2, 3, 4, 2, 3]);
        assert_eq!(split.triangles, vec![[0, 1, 5], [5, 1, 6], [3, 4, 2]]);
        assert_eq!(split.vertex_count(), 7);
        assert!((split.uvs[5][0] - 1.01).abs() < 1e-6 && (split.uvs[6][0] - 1.01).abs() < 1e-6);
    }

    fn tetrahedron() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        // Counter-clockwise from outside, away from the seam except one face.
        let positions = vec![[0.0, 100.0, 0.0], [-80.0, -30.0, 40.0], [80.0, -30.0, 40.0], [0.0, -30.0, -90.0]];
        let triangles = vec![[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]];
        (positions, triangles)
    }

    fn glb(positions: &[[f32; 3]], triangles: &[[u32; 3]], image: &[u8]) -> Vec<u8> {
        let uvs: Vec<[f64; 2]> = positions
            .iter()
            .map(|p| {
                let [x, y, z] = p.map(f64::from);
                [(x.atan2(z) + std::f64::consts::PI) / std::f64::consts::TAU, (100.0 - y) / 130.0]
            })
            .collect();
        let split = SeamSplit::new(triangles, &uvs);
        write_glb(&GlbInput {
            positions_mm: positions,
            triangles,
            split: &split,
            image,
            image_mime: "image/png",
            generator: "facesynth test",
            provenance: &serde_json::json!({"z": 1, "a": [1, 2]}),
        })
        .unwrap()
    }

    #[test]
    fn normals_of_a_tetrahedron_point_away_from_its_centre() {
        let (positions, triangles) = tetrahedron();
        let centre = [0.0, 2.5, -2.5];
        for (p, n) in positions.iter().zip(vertex_normals(&positions, &triangles)) {
            let d: f32 = (0..3).map(|k| (p[k] - centre[k]) * n[k]).sum();
            assert!(d > 0.0, "{p:?} {n:?}");
            assert!((n.iter().map(|x| x * x).sum::<f32>() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn chunks_are_padded_and_the_json_is_a_valid_gltf_document() {
        let (positions, triangles) = tetrahedron();
        // An odd-length "image": the writer does not decode it; the BIN chunk is zero-padded.
        let bytes = glb(&positions, &triangles, b"\x89PNG\r");
        assert_eq!(bytes.len() % 4, 0);
        let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let json_text = std::str::from_utf8(&bytes[20..20 + json_len]).unwrap();
        assert!(json_text.starts_with('{'));
        assert!(json_text.trim_end_matches(' ').ends_with('}'));
        let bin = &bytes[20 + json_len + 8..];
        let root = json::Root::from_str(json_text).unwrap();
        let buffer_length = root.buffers[0].byte_length.0 as usize;
        assert!(bin.len() - buffer_length < 4 && bin[buffer_length..].iter().all(|&b| b == 0));
        assert_eq!(&bin[buffer_length - 5..buffer_length], b"\x89PNG\r");
        let mut errors = Vec::new();
        json::validation::Validate::validate(&root, &root, json::Path::new, &mut |path, error| {
            errors.push(format!("{}: {error:?}", path()))
        });
        assert!(errors.is_empty(), "{errors:?}");
        // Accessors are aligned to their component size, views to 4 bytes.
        for view in &root.buffer_views {
            assert_eq!(view.byte_offset.map_or(0, |o| o.0) % 4, 0);
        }
        let value: serde_json::Value = serde_json::from_str(json_text).unwrap();
        assert_eq!(value["asset"]["extras"], serde_json::json!({"facesynth": {"a": [1, 2], "z": 1}}));
        assert_eq!(value["materials"][0]["pbrMetallicRoughness"]["roughnessFactor"].to_string(), "0.8");
        assert_eq!(value["bufferViews"][3]["target"], 34963);
        assert_eq!(value["bufferViews"][0]["target"], 34962);
        assert!(value["bufferViews"][4].get("target").is_none());
        assert!(value["bufferViews"].as_array().unwrap().iter().all(|v| v.get("byteStride").is_none()));
        assert_eq!(bytes, glb(&positions, &triangles, b"\x89PNG\r"));
    }

    #[test]
    fn bounds_are_per_component() {
        assert_eq!(bounds(&[[1.0, -2.0, 3.0], [-1.0, 5.0, 0.5]]), ([-1.0, -2.0, 0.5], [1.0, 5.0, 3.0]));
    }
}
