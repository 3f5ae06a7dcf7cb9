//! The .glb writer against its public API: seam splitting, normals, the GLB container and
//! JSON, the embedded texture, determinism, and the Khronos glTF-Validator
//! (tools/gltf-validator, installed with `npm ci` when missing).

use std::f64::consts::{PI, TAU};
use std::path::Path;
use std::process::Command;

use facesynth::gltf::{encode_texture, vertex_normals, write_glb, GlbInput, SeamSplit};
use facesynth::synth::TextureOutput;

/// A closed UV sphere of radius `r` (mm) with `rings` latitude bands and `segments`
/// longitudes, counter-clockwise seen from outside, centred at `centre`. Longitudes sit
/// half a step off the seam (θ = −π + (j + ½)·2π/segments, θ = atan2(x, z)); the poles are
/// on the Y axis. Vertex 0 is the north pole, the last the south pole.
fn uv_sphere(r: f64, rings: usize, segments: usize, centre: [f64; 3]) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let mut positions = vec![[centre[0] as f32, (centre[1] + r) as f32, centre[2] as f32]];
    for i in 1..rings {
        let phi = PI * i as f64 / rings as f64;
        for j in 0..segments {
            let theta = -PI + (j as f64 + 0.5) * TAU / segments as f64;
            let rho = r * phi.sin();
            positions.push([
                (centre[0] + rho * theta.sin()) as f32,
                (centre[1] + r * phi.cos()) as f32,
                (centre[2] + rho * theta.cos()) as f32,
            ]);
        }
    }
    positions.push([centre[0] as f32, (centre[1] - r) as f32, centre[2] as f32]);
    let south = (positions.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * segments + j % segments) as u32;
    let mut triangles = Vec::new();
    for j in 0..segments {
        triangles.push([0, ring(1, j), ring(1, j + 1)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1));
            triangles.push([a, c, b]);
            triangles.push([b, c, d]);
        }
    }
    for j in 0..segments {
        triangles.push([ring(rings - 1, j), south, ring(rings - 1, j + 1)]);
    }
    (positions, triangles)
}

/// Eq. 9 cylindrical coordinates about the Y axis, v downwards over `[y_top, y_top − height]`.
fn cylindrical_uvs(positions: &[[f32; 3]], y_top: f64, height: f64) -> Vec<[f64; 2]> {
    positions
        .iter()
        .map(|p| {
            let [x, y, z] = p.map(f64::from);
            [(x.atan2(z) + PI) / TAU, (y_top - y) / height]
        })
        .collect()
}

/// The smallest arc of the unit circle that holds all of `u` (mod 1).
fn minimal_circular_span(u: &[f64]) -> f64 {
    let mut s: Vec<f64> = u.iter().map(|x| x.rem_euclid(1.0)).collect();
    s.sort_by(f64::total_cmp);
    let mut widest = s[0] + 1.0 - s[s.len() - 1];
    for w in s.windows(2) {
        widest = widest.max(w[1] - w[0]);
    }
    1.0 - widest
}

fn span(u: &[f64]) -> f64 {
    u.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - u.iter().cloned().fold(f64::INFINITY, f64::min)
}

/// An 800 × 505 image with what a cylindrical head texture has: a skin tone with smooth
/// shading, darker hair at the top, eye / brow / lip shapes, and a little pixel noise.
fn face_like_texture() -> image::RgbImage {
    let (w, h) = (800u32, 505u32);
    let hash = |x: u32, y: u32| {
        let mut k = x.wrapping_mul(0x9E37_79B1) ^ y.wrapping_mul(0x85EB_CA77);
        k ^= k >> 15;
        k = k.wrapping_mul(0x2C1B_3C6D);
        k ^= k >> 12;
        (k & 0xff) as f64 / 255.0 - 0.5
    };
    image::RgbImage::from_fn(w, h, |x, y| {
        let (u, v) = (x as f64 / w as f64, y as f64 / h as f64);
        let front = (TAU * (u - 0.5)).cos() * 0.5 + 0.5; // 1 at the face, 0 at the back
        let mut rgb = [205.0 + 25.0 * front, 160.0 + 20.0 * front, 135.0 + 15.0 * front];
        let blob = |cu: f64, cv: f64, ru: f64, rv: f64| {
            let d = ((u - cu) / ru).powi(2) + ((v - cv) / rv).powi(2);
            (-d * 2.0).exp()
        };
        let eyes = blob(0.46, 0.42, 0.025, 0.012) + blob(0.54, 0.42, 0.025, 0.012);
        let brows = blob(0.46, 0.38, 0.03, 0.006) + blob(0.54, 0.38, 0.03, 0.006);
        let lips = blob(0.5, 0.62, 0.04, 0.012);
        let hair = ((0.28 - v) * 25.0).clamp(0.0, 1.0);
        for (k, c) in rgb.iter_mut().enumerate() {
            *c *= 1.0 - 0.6 * eyes - 0.5 * brows - 0.7 * hair;
            *c += lips * [10.0, -40.0, -30.0][k];
            *c += 0.04 * (20.0 * u).sin() * (13.0 * v).cos() * *c + 6.0 * hash(x, y);
        }
        image::Rgb(rgb.map(|c| c.round().clamp(0.0, 255.0) as u8))
    })
}

struct Glb {
    json: serde_json::Value,
    bin: Vec<u8>,
}

/// Reads a GLB's container (checking its header and chunk framing) and parses its JSON.
fn parse_glb(bytes: &[u8]) -> Glb {
    let word = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    assert_eq!(&bytes[0..4], b"glTF", "magic");
    assert_eq!(word(4), 2, "version");
    assert_eq!(word(8), bytes.len(), "total length");
    let json_len = word(12);
    assert_eq!(&bytes[16..20], b"JSON");
    assert_eq!(json_len % 4, 0, "JSON chunk padded to 4 bytes");
    let json_bytes = &bytes[20..20 + json_len];
    let text = std::str::from_utf8(json_bytes).unwrap();
    assert_eq!(text.trim_end_matches(' ').len() + (json_len - text.trim_end_matches(' ').len()), json_len);
    let json: serde_json::Value = serde_json::from_str(text).expect("the JSON chunk parses");
    let at = 20 + json_len;
    let bin_len = word(at);
    assert_eq!(&bytes[at + 4..at + 8], b"BIN\0");
    assert_eq!(bin_len % 4, 0, "BIN chunk padded to 4 bytes");
    assert_eq!(at + 8 + bin_len, bytes.len(), "nothing after the BIN chunk");
    let bin = bytes[at + 8..].to_vec();
    assert!(json["buffers"][0]["byteLength"].as_u64().unwrap() as usize <= bin.len());
    Glb { json, bin }
}

impl Glb {
    fn view(&self, index: u64) -> &[u8] {
        let view = &self.json["bufferViews"][index as usize];
        let offset = view["byteOffset"].as_u64().unwrap_or(0) as usize;
        let length = view["byteLength"].as_u64().unwrap() as usize;
        &self.bin[offset..offset + length]
    }

    /// An accessor's data as f32 (for float accessors) or u32 words, flat.
    fn words(&self, accessor: u64) -> Vec<[u8; 4]> {
        let a = &self.json["accessors"][accessor as usize];
        let offset = a["byteOffset"].as_u64().unwrap_or(0) as usize;
        let components = match a["type"].as_str().unwrap() {
            "SCALAR" => 1,
            "VEC2" => 2,
            "VEC3" => 3,
            other => panic!("unexpected accessor type {other}"),
        };
        let count = a["count"].as_u64().unwrap() as usize;
        let data = &self.view(a["bufferView"].as_u64().unwrap())[offset..];
        assert!(data.len() >= count * components * 4);
        data[..count * components * 4].chunks_exact(4).map(|c| c.try_into().unwrap()).collect()
    }

    fn floats(&self, accessor: u64) -> Vec<f32> {
        assert_eq!(self.json["accessors"][accessor as usize]["componentType"], 5126);
        self.words(accessor).into_iter().map(f32::from_le_bytes).collect()
    }

    fn attribute(&self, name: &str) -> u64 {
        self.json["meshes"][0]["primitives"][0]["attributes"][name].as_u64().unwrap()
    }
}

struct Head {
    positions: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    split: SeamSplit,
}

/// A head-sized sphere (radius 90 mm, centred 1.6 m up like a standing person's head) with
/// its seam split: `rings × segments` ≈ the vertex count.
fn head(rings: usize, segments: usize) -> Head {
    let (positions, triangles) = uv_sphere(90.0, rings, segments, [0.0, 1600.0, 0.0]);
    let uvs = cylindrical_uvs(&positions, 1695.0, 190.0);
    let split = SeamSplit::new(&triangles, &uvs);
    Head { positions, triangles, split }
}

fn provenance() -> serde_json::Value {
    serde_json::json!({
        "bundle": "b3-0123456789abcdef",
        "generator": "facesynth 0.1.0",
        "request": { "base": "average", "output": { "level": 2, "texture": { "format": "png" } } },
        "resolved": { "nose": { "shape": "synthesized", "caricature": 1.3, "specified": ["nose_width"] } }
    })
}

fn glb_of(head: &Head, image: &[u8], mime: &str, provenance: &serde_json::Value) -> Vec<u8> {
    write_glb(&GlbInput {
        positions_mm: &head.positions,
        triangles: &head.triangles,
        split: &head.split,
        image,
        image_mime: mime,
        generator: "facesynth 0.1.0",
        provenance,
    })
    .unwrap()
}

#[test]
fn seam_split_of_a_closed_sphere_leaves_no_triangle_across_the_seam() {
    let (rings, segments) = (24, 40);
    let (positions, triangles) = uv_sphere(90.0, rings, segments, [0.0, 0.0, 0.0]);
    let uvs = cylindrical_uvs(&positions, 95.0, 190.0);
    let n = positions.len();
    let split = SeamSplit::new(&triangles, &uvs);

    assert_eq!(split.triangles.len(), triangles.len());
    assert_eq!(split.source.len(), split.vertex_count());
    assert_eq!(split.uvs.len(), split.vertex_count());
    // Mesh vertices keep their place; duplicates copy distinct vertices, with u + 1.
    assert!(split.source[..n].iter().enumerate().all(|(i, &s)| s as usize == i));
    let duplicates = &split.source[n..];
    let mut distinct = duplicates.to_vec();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(distinct.len(), duplicates.len(), "one duplicate per vertex, shared between triangles");
    for (i, (&s, uv)) in split.source.iter().zip(&split.uvs).enumerate() {
        let expected = [uvs[s as usize][0] + if i < n { 0.0 } else { 1.0 }, uvs[s as usize][1]];
        assert!((uv[0] as f64 - expected[0]).abs() < 1e-6 && (uv[1] as f64 - expected[1]).abs() < 1e-6, "uv {i}");
    }
    // The sphere's longitudes straddle the seam in one column of quads (two triangles per
    // band) plus the two pole triangles there: the first column's ring vertices are the
    // low side, each duplicated once, and so is the pole of each seam pole triangle whose
    // pole falls below the widest gap.
    assert!(duplicates.len() >= rings - 1 && duplicates.len() <= rings + 1, "{} duplicates", duplicates.len());

    let mut crossing = 0;
    for (t, (out, tri)) in split.triangles.iter().zip(&triangles).enumerate() {
        // Each corner still refers to its own mesh vertex.
        assert_eq!(out.map(|i| split.source[i as usize]), *tri, "triangle {t}");
        let u_in: Vec<f64> = tri.iter().map(|&i| uvs[i as usize][0]).collect();
        let u_out: Vec<f64> = out.iter().map(|&i| split.uvs[i as usize][0] as f64).collect();
        let touches_axis = tri.iter().any(|&i| i == 0 || i as usize == n - 1);
        if out == tri {
            assert!(span(&u_in) <= 0.5 || touches_axis, "triangle {t} crosses the seam but was left alone: {u_in:?}");
        } else {
            crossing += 1;
        }
        // Every triangle is drawn over the shortest arc its corners allow, which for every
        // triangle away from the axis is far under half a turn.
        assert!((span(&u_out) - minimal_circular_span(&u_in)).abs() < 1e-6, "triangle {t}: {u_in:?} -> {u_out:?}");
        if !touches_axis {
            assert!(span(&u_out) < 0.5, "triangle {t} spans {u_out:?}");
        }
    }
    assert_eq!(crossing, 2 * (rings - 2) + 2, "one column of quads and its two pole triangles cross");
}

#[test]
fn normals_point_outward_on_closed_convex_meshes() {
    // An octahedron, counter-clockwise from outside.
    let positions: Vec<[f32; 3]> =
        vec![[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]];
    let triangles = vec![[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]];
    let normals = vertex_normals(&positions, &triangles);
    for (p, n) in positions.iter().zip(&normals) {
        for k in 0..3 {
            assert!((p[k] - n[k]).abs() < 1e-6, "octahedron vertex {p:?} has normal {n:?}");
        }
    }
    // Reversing the winding turns every normal inward.
    let reversed: Vec<[u32; 3]> = triangles.iter().map(|&[a, b, c]| [a, c, b]).collect();
    for (p, n) in positions.iter().zip(vertex_normals(&positions, &reversed)) {
        assert!(p[0] * n[0] + p[1] * n[1] + p[2] * n[2] < -0.99);
    }

    // The test sphere (off-centre): every normal is unit length and close to the radial direction.
    let centre = [10.0, 1600.0, -5.0];
    let (positions, triangles) = uv_sphere(90.0, 32, 48, centre);
    for (p, n) in positions.iter().zip(vertex_normals(&positions, &triangles)) {
        let radial = [0, 1, 2].map(|k| (p[k] as f64 - centre[k]) / 90.0);
        let dot: f64 = (0..3).map(|k| radial[k] * n[k] as f64).sum();
        let length: f64 = n.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
        assert!((length - 1.0).abs() < 1e-6);
        assert!(dot > 0.99, "vertex {p:?}: normal {n:?} is not outward");
    }

    // A vertex that no triangle uses gets +Z.
    assert_eq!(vertex_normals(&[[0.0, 0.0, 0.0]], &[]), vec![[0.0, 0.0, 1.0]]);
}

#[test]
fn the_glb_holds_the_mesh_in_metres_the_texture_and_the_provenance_and_is_deterministic() {
    let head = head(40, 60);
    let texture = face_like_texture();
    let (png, mime) = encode_texture(&texture, TextureOutput::Png {}).unwrap();
    assert_eq!(mime, "image/png");
    let provenance = provenance();
    let bytes = glb_of(&head, &png, mime, &provenance);
    assert_eq!(bytes, glb_of(&head, &png, mime, &provenance), "two calls give identical bytes");

    let glb = parse_glb(&bytes);
    let j = &glb.json;
    assert_eq!(j["asset"]["version"], "2.0");
    assert_eq!(j["asset"]["generator"], "facesynth 0.1.0");
    assert_eq!(j["asset"]["extras"]["facesynth"], provenance);
    assert_eq!(j["scene"], 0);
    assert_eq!(j["scenes"][0]["nodes"], serde_json::json!([0]));
    assert_eq!(j["nodes"][0]["mesh"], 0);
    assert_eq!(j["meshes"].as_array().unwrap().len(), 1);
    let primitive = &j["meshes"][0]["primitives"][0];
    assert!(primitive["mode"].is_null() || primitive["mode"] == 4, "TRIANGLES");
    assert_eq!(j["buffers"].as_array().unwrap().len(), 1);

    // Accessor counts and the data behind them.
    let count = head.split.vertex_count();
    let accessor = |name: &str| &j["accessors"][glb.attribute(name) as usize];
    for (name, type_) in [("POSITION", "VEC3"), ("NORMAL", "VEC3"), ("TEXCOORD_0", "VEC2")] {
        assert_eq!(accessor(name)["count"], count as u64, "{name}");
        assert_eq!(accessor(name)["type"], type_, "{name}");
    }
    let indices = primitive["indices"].as_u64().unwrap();
    assert_eq!(j["accessors"][indices as usize]["count"], head.triangles.len() as u64 * 3);
    assert_eq!(j["accessors"][indices as usize]["componentType"], 5125);
    let index_words: Vec<u32> = glb.words(indices).into_iter().map(u32::from_le_bytes).collect();
    assert_eq!(index_words, head.split.triangles.iter().flatten().copied().collect::<Vec<_>>());

    // Positions in metres, with min / max that are exactly the data's.
    let positions = glb.floats(glb.attribute("POSITION"));
    for (i, p) in positions.chunks_exact(3).enumerate() {
        let source = head.positions[head.split.source[i] as usize];
        for k in 0..3 {
            assert_eq!(p[k], source[k] / 1000.0, "vertex {i}");
        }
    }
    for k in 0..3 {
        let values = positions.iter().skip(k).step_by(3);
        let min = values.clone().cloned().fold(f32::INFINITY, f32::min);
        let max = values.cloned().fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(accessor("POSITION")["min"][k].as_f64().unwrap(), min as f64);
        assert_eq!(accessor("POSITION")["max"][k].as_f64().unwrap(), max as f64);
    }
    assert!((accessor("POSITION")["max"][1].as_f64().unwrap() - 1.69).abs() < 1e-6, "the crown is 1.69 m up");

    // Seam duplicates share their source's normal; normals are unit length.
    let normals = glb.floats(glb.attribute("NORMAL"));
    let mesh_normals = vertex_normals(&head.positions, &head.triangles);
    for (i, n) in normals.chunks_exact(3).enumerate() {
        assert_eq!(n, mesh_normals[head.split.source[i] as usize], "normal {i}");
    }
    let uvs = glb.floats(glb.attribute("TEXCOORD_0"));
    assert_eq!(uvs, head.split.uvs.iter().flatten().copied().collect::<Vec<_>>());

    // The material, texture, sampler and embedded image.
    let material = &j["materials"][primitive["material"].as_u64().unwrap() as usize];
    let pbr = &material["pbrMetallicRoughness"];
    assert_eq!(pbr["metallicFactor"], 0.0);
    assert!((pbr["roughnessFactor"].as_f64().unwrap() - 0.8).abs() < 1e-6);
    assert!(material["doubleSided"] == false || material["doubleSided"].is_null());
    let texture_index = pbr["baseColorTexture"]["index"].as_u64().unwrap() as usize;
    let sampler = &j["samplers"][j["textures"][texture_index]["sampler"].as_u64().unwrap() as usize];
    assert_eq!(*sampler, serde_json::json!({"magFilter": 9729, "minFilter": 9729, "wrapS": 10497, "wrapT": 33071}));
    let image = &j["images"][j["textures"][texture_index]["source"].as_u64().unwrap() as usize];
    assert_eq!(image["mimeType"], "image/png");
    let embedded = glb.view(image["bufferView"].as_u64().unwrap());
    assert_eq!(embedded, &png[..]);
    let decoded = image::load_from_memory(embedded).unwrap().to_rgb8();
    assert_eq!(decoded.dimensions(), (800, 505));
    assert_eq!(decoded, texture);

    // Another provenance changes only the JSON.
    let other = glb_of(&head, &png, mime, &serde_json::json!({"bundle": "other"}));
    assert_ne!(other, bytes);
    assert_eq!(parse_glb(&other).bin, glb.bin);
}

#[test]
fn textures_round_trip_through_png_losslessly_and_jpeg_closely() {
    let texture = face_like_texture();
    let (png, mime) = encode_texture(&texture, TextureOutput::Png {}).unwrap();
    assert_eq!(mime, "image/png");
    assert_eq!(image::guess_format(&png).unwrap(), image::ImageFormat::Png);
    assert_eq!(image::load_from_memory(&png).unwrap().to_rgb8(), texture);
    assert_eq!(encode_texture(&texture, TextureOutput::Png {}).unwrap().0, png, "deterministic");

    let mut previous = usize::MAX;
    for quality in [100, 90, 50, 10] {
        let (jpeg, mime) = encode_texture(&texture, TextureOutput::Jpeg { quality }).unwrap();
        assert_eq!(mime, "image/jpeg");
        assert_eq!(image::guess_format(&jpeg).unwrap(), image::ImageFormat::Jpeg);
        let decoded = image::load_from_memory(&jpeg).unwrap().to_rgb8();
        assert_eq!(decoded.dimensions(), texture.dimensions());
        let error: f64 =
            decoded.as_raw().iter().zip(texture.as_raw()).map(|(&a, &b)| (a as f64 - b as f64).abs()).sum::<f64>()
                / texture.as_raw().len() as f64;
        let bound = if quality >= 90 { 3.0 } else { 8.0 };
        assert!(error < bound, "JPEG quality {quality}: mean abs error {error:.2}");
        assert!(jpeg.len() < previous, "lower quality, smaller file");
        previous = jpeg.len();
    }
}

#[test]
fn inconsistent_input_is_refused() {
    let head = head(8, 12);
    let (png, _) = encode_texture(&image::RgbImage::new(8, 8), TextureOutput::Png {}).unwrap();
    let provenance = provenance();
    let input = |positions: &[[f32; 3]], split: &SeamSplit, mime: &str| {
        write_glb(&GlbInput {
            positions_mm: positions,
            triangles: &head.triangles,
            split,
            image: &png,
            image_mime: mime,
            generator: "facesynth 0.1.0",
            provenance: &provenance,
        })
    };
    assert!(input(&head.positions, &head.split, "image/png").is_ok());
    assert!(input(&head.positions, &head.split, "image/webp").is_err());
    let mut nan = head.positions.clone();
    nan[3][1] = f32::NAN;
    assert!(input(&nan, &head.split, "image/png").is_err());
    assert!(input(&head.positions[1..], &head.split, "image/png").is_err());
    let mut bad = head.split.clone();
    bad.triangles[0][0] = bad.vertex_count() as u32;
    assert!(input(&head.positions, &bad, "image/png").is_err());
    let mut bad = head.split.clone();
    bad.uvs.pop();
    assert!(input(&head.positions, &bad, "image/png").is_err());
    let message = input(&head.positions, &head.split, "image/gif").unwrap_err().to_string();
    assert!(message.contains("image/gif"), "{message}");
}

/// `node tools/gltf-validator/validate.mjs FILE...`, installing the validator first with
/// `npm ci` if it is not there (a clean clone).
fn run_validator(files: &[&Path]) -> (bool, String) {
    let tool = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/gltf-validator");
    if !tool.join("node_modules/gltf-validator").is_dir() {
        let npm =
            Command::new("npm").args(["ci", "--no-audit", "--no-fund", "--prefix"]).arg(&tool).output().unwrap_or_else(
                |e| panic!("the glTF-Validator needs npm (Node.js) to install it, and `npm` cannot run: {e}"),
            );
        assert!(
            npm.status.success(),
            "`npm ci --prefix tools/gltf-validator` failed:\n{}{}",
            String::from_utf8_lossy(&npm.stdout),
            String::from_utf8_lossy(&npm.stderr)
        );
    }
    let out = Command::new("node")
        .arg(tool.join("validate.mjs"))
        .args(files)
        .output()
        .unwrap_or_else(|e| panic!("the glTF-Validator needs Node.js, and `node` cannot run: {e}"));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

#[test]
fn the_khronos_validator_accepts_a_realistic_head() {
    // ~10 k vertices, radius 90 mm, the real texture size, both texture formats.
    let head = head(100, 100);
    assert!((9_000..11_000).contains(&head.positions.len()));
    let texture = face_like_texture();
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for (name, format) in [("png.glb", TextureOutput::Png {}), ("jpeg.glb", TextureOutput::Jpeg { quality: 90 })] {
        let (image, mime) = encode_texture(&texture, format).unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, glb_of(&head, &image, mime, &provenance())).unwrap();
        files.push(path);
    }
    if let Ok(keep) = std::env::var("FACESYNTH_KEEP_GLB") {
        // For looking at the files in a viewer.
        for path in &files {
            std::fs::copy(path, Path::new(&keep).join(path.file_name().unwrap())).unwrap();
        }
    }
    let paths: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let (ok, report) = run_validator(&paths);
    println!("{report}");
    assert!(ok, "the glTF-Validator found errors:\n{report}");
    for path in &paths {
        let line = report.lines().find(|l| l.contains(&*path.to_string_lossy())).expect("a summary line per file");
        assert!(line.starts_with("ok ") && line.contains(" 0 errors, 0 warnings"), "{line}");
    }

    // The validator does catch a broken file (so a pass above means something): an index
    // past the vertices.
    let mut broken = std::fs::read(&files[0]).unwrap();
    let glb = parse_glb(&broken);
    let indices = glb.json["meshes"][0]["primitives"][0]["indices"].as_u64().unwrap() as usize;
    let view = &glb.json["bufferViews"][glb.json["accessors"][indices]["bufferView"].as_u64().unwrap() as usize];
    let bin_start = broken.len() - glb.bin.len();
    let at = bin_start + view["byteOffset"].as_u64().unwrap() as usize;
    broken[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let path = dir.path().join("broken.glb");
    std::fs::write(&path, &broken).unwrap();
    let (ok, report) = run_validator(&[&path]);
    assert!(!ok && report.contains("ACCESSOR_INDEX_OOB"), "a broken file passed:\n{report}");
}

/// PNG encoding time on the request path (not an assertion, a measurement):
/// `cargo test --release --test gltf -- --ignored --nocapture png_encode_timing`.
#[test]
#[ignore]
fn png_encode_timing() {
    let texture = match std::env::var("FACESYNTH_TEXTURE") {
        Ok(path) => image::open(path).unwrap().to_rgb8(),
        Err(_) => face_like_texture(),
    };
    for format in [TextureOutput::Png {}, TextureOutput::Jpeg { quality: 90 }] {
        let _ = encode_texture(&texture, format).unwrap();
        let runs = 20;
        let start = std::time::Instant::now();
        let mut size = 0;
        for _ in 0..runs {
            size = encode_texture(&texture, format).unwrap().0.len();
        }
        let ms = start.elapsed().as_secs_f64() * 1000.0 / runs as f64;
        println!("{format:?}: {ms:.2} ms, {size} bytes for {:?}", texture.dimensions());
    }
    // The rest of the .glb at level 2's size (36 k triangles).
    let head = head(134, 135);
    let (png, mime) = encode_texture(&texture, TextureOutput::Png {}).unwrap();
    let provenance = provenance();
    let start = std::time::Instant::now();
    let runs = 20;
    for _ in 0..runs {
        std::hint::black_box(glb_of(&head, &png, mime, &provenance));
    }
    let ms = start.elapsed().as_secs_f64() * 1000.0 / runs as f64;
    println!("write_glb: {ms:.2} ms for {} triangles, {} vertices", head.triangles.len(), head.split.vertex_count());
}
