//! Triangle meshes: the one geometric type every stage of the pipeline shares, plus its
//! file formats (binary PLY for scans and fitted meshes, OBJ for reading MakeHuman assets).

use std::io::{BufRead, Write};
use std::path::Path;

use anyhow::{bail, Context, Result};
use nalgebra::{Point3, Vector3};

/// A triangle mesh in millimetres (unless a caller says otherwise), with optional
/// per-vertex texture coordinates in [0,1]² (v = 0 at the top row of the image).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    pub uvs: Option<Vec<[f32; 2]>>,
}

impl Mesh {
    pub fn new(positions: Vec<Point3<f64>>, triangles: Vec<[u32; 3]>) -> Self {
        Mesh { positions, triangles, uvs: None }
    }

    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The three corner positions of triangle `t`.
    pub fn corners(&self, t: usize) -> [Point3<f64>; 3] {
        let [a, b, c] = self.triangles[t];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// Area-weighted vertex normals (unit length; zero for isolated vertices).
    pub fn vertex_normals(&self) -> Vec<Vector3<f64>> {
        let mut normals = vec![Vector3::zeros(); self.positions.len()];
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|i| self.positions[i as usize]);
            let n = (b - a).cross(&(c - a));
            for &i in tri {
                normals[i as usize] += n;
            }
        }
        for n in &mut normals {
            let len = n.norm();
            if len > 0.0 {
                *n /= len;
            }
        }
        normals
    }

    /// Axis-aligned bounding box (min, max); `None` for an empty mesh.
    /// The mesh moved rigidly by `motion` (a scan into the standard posture, say).
    pub fn moved(mut self, motion: &nalgebra::Isometry3<f64>) -> Mesh {
        self.positions.iter_mut().for_each(|p| *p = motion * *p);
        self
    }

    pub fn bounding_box(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))))
    }

    /// Checks indices and texture-coordinate count; the formats' readers call this so a
    /// corrupt file is refused at the door rather than panicking later.
    pub fn validate(&self) -> Result<()> {
        let n = self.positions.len();
        if let Some((t, tri)) = self.triangles.iter().enumerate().find(|(_, tri)| tri.iter().any(|&i| i as usize >= n))
        {
            bail!("triangle {t} refers to vertex {:?} but the mesh has {n} vertices", tri);
        }
        if let Some(uvs) = &self.uvs {
            if uvs.len() != n {
                bail!("mesh has {n} vertices but {} texture coordinates", uvs.len());
            }
        }
        if let Some(i) = self.positions.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
            bail!("vertex {i} has a non-finite coordinate");
        }
        Ok(())
    }

    /// Writes binary little-endian PLY: float x,y,z (+ float s,t when the mesh has
    /// texture coordinates) and uchar-counted int vertex_indices.
    pub fn write_ply(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut out = std::io::BufWriter::new(file);
        self.write_ply_to(&mut out)?;
        out.flush()?;
        Ok(())
    }

    pub fn write_ply_to<W: Write>(&self, out: &mut W) -> Result<()> {
        writeln!(out, "ply\nformat binary_little_endian 1.0\ncomment facesynth mesh, millimetres")?;
        writeln!(out, "element vertex {}", self.positions.len())?;
        writeln!(out, "property float x\nproperty float y\nproperty float z")?;
        if self.uvs.is_some() {
            writeln!(out, "property float s\nproperty float t")?;
        }
        writeln!(out, "element face {}", self.triangles.len())?;
        writeln!(out, "property list uchar int vertex_indices\nend_header")?;
        for (i, p) in self.positions.iter().enumerate() {
            for c in p.coords.iter() {
                out.write_all(&(*c as f32).to_le_bytes())?;
            }
            if let Some(uvs) = &self.uvs {
                out.write_all(&uvs[i][0].to_le_bytes())?;
                out.write_all(&uvs[i][1].to_le_bytes())?;
            }
        }
        for tri in &self.triangles {
            out.write_all(&[3u8])?;
            for &i in tri {
                out.write_all(&(i as i32).to_le_bytes())?;
            }
        }
        Ok(())
    }

    /// Reads binary little-endian PLY as [`Mesh::write_ply`] writes it and as scanner
    /// software exports it: vertex properties x, y, z and optionally s/t (or u/v,
    /// texture_u/texture_v) of any scalar type, other scalar vertex properties stepped
    /// over; faces as a uchar-counted int/uint list of 3 or more indices (polygons are
    /// fanned into triangles) and nothing else.
    pub fn read_ply(path: &Path) -> Result<Mesh> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        Self::read_ply_bytes(&bytes).with_context(|| format!("parsing PLY {}", path.display()))
    }

    /// Reads a scan stored as Wavefront OBJ, as photogrammetry and many scanners export
    /// it: the faces of every object in the file, polygons split into fans, with texture
    /// coordinates when the file has them. Materials are not read (the texture image comes
    /// beside the scan), and a file that uses more than one is refused: its coordinates
    /// would address several images. OBJ indexes positions and texture coordinates (and
    /// normals) separately, so a position on a seam of the texture atlas has one
    /// coordinate per side; it becomes one vertex per combination, as per-vertex
    /// coordinates need (`ScanSurface` joins such copies again for the topology). OBJ's v
    /// runs up the image and this crate's t down it (row 0 at the top, as glTF and
    /// `write_ply` have it): t = 1 − v.
    pub fn read_obj_scan(path: &Path) -> Result<Mesh> {
        let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let mut materials: Vec<&[u8]> = text
            .split(|&b| b == b'\n')
            .filter_map(|line| line.trim_ascii().strip_prefix(b"usemtl"))
            .map(<[u8]>::trim_ascii)
            .collect();
        materials.sort_unstable();
        materials.dedup();
        if materials.len() > 1 {
            let names: Vec<String> = materials.iter().map(|m| String::from_utf8_lossy(m).into_owned()).collect();
            bail!(
                "OBJ {} uses {} materials ({}); a scan has one texture image: bake them into one",
                path.display(),
                names.len(),
                names.join(", ")
            );
        }
        // With `..Default::default()` this still compiles when a crate in the build turns
        // on one of tobj's optional features, which add fields.
        #[allow(clippy::needless_update)]
        let options = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ignore_points: true,
            ignore_lines: true,
            ..Default::default()
        };
        let (models, _) = tobj::load_obj_buf(&mut text.as_slice(), &options, |_| Ok(Default::default()))
            .map_err(|e| anyhow::anyhow!("parsing OBJ {}: {e}", path.display()))?;
        let models: Vec<&tobj::Model> = models.iter().filter(|m| !m.mesh.indices.is_empty()).collect();
        if let Some(short) = models
            .iter()
            .find(|m| !m.mesh.texcoords.is_empty() && m.mesh.texcoords.len() / 2 != m.mesh.positions.len() / 3)
        {
            bail!(
                "OBJ {}: object {:?} gives texture coordinates to some of its faces only; a scan needs them \
                 throughout",
                path.display(),
                short.name
            );
        }
        let textured = models.iter().filter(|m| !m.mesh.texcoords.is_empty()).count();
        if textured != 0 && textured != models.len() {
            let bare = models.iter().find(|m| m.mesh.texcoords.is_empty()).expect("one without");
            bail!(
                "OBJ {}: object {:?} has no texture coordinates, other objects have them; a scan needs them \
                 throughout",
                path.display(),
                bare.name
            );
        }
        let mut mesh = Mesh { positions: Vec::new(), triangles: Vec::new(), uvs: (textured > 0).then(Vec::new) };
        for model in models {
            let m = &model.mesh;
            let offset = mesh.positions.len() as u32;
            mesh.positions
                .extend(m.positions.chunks_exact(3).map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)));
            mesh.triangles.extend(m.indices.chunks_exact(3).map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]));
            if let Some(uvs) = mesh.uvs.as_mut() {
                uvs.extend(m.texcoords.chunks_exact(2).map(|t| [t[0], 1.0 - t[1]]));
            }
        }
        mesh.validate().with_context(|| format!("OBJ {}", path.display()))?;
        Ok(mesh)
    }

    pub fn read_ply_bytes(bytes: &[u8]) -> Result<Mesh> {
        let mut reader = std::io::Cursor::new(bytes);
        let mut line = String::new();
        let mut header = Vec::new();
        loop {
            line.clear();
            if reader.read_line(&mut line)? == 0 {
                bail!("file ends inside the header (no end_header)");
            }
            let l = line.trim().to_string();
            if l == "end_header" {
                break;
            }
            header.push(l);
        }
        if header.first().map(String::as_str) != Some("ply") {
            bail!("not a PLY file (no 'ply' magic)");
        }
        if !header.iter().any(|l| l == "format binary_little_endian 1.0") {
            bail!("only binary_little_endian 1.0 PLY is supported");
        }
        let mut vertex_count = None;
        let mut face_count = None;
        let mut vertex_props: Vec<(String, PlyScalar)> = Vec::new();
        let mut face_index_type = None;
        let mut current = "";
        for l in &header {
            let words: Vec<&str> = l.split_whitespace().collect();
            match words.as_slice() {
                ["element", "vertex", n] => {
                    vertex_count =
                        Some(n.parse::<usize>().with_context(|| format!("element vertex: bad count '{n}'"))?);
                    current = "vertex";
                }
                ["element", "face", n] => {
                    face_count = Some(n.parse::<usize>().with_context(|| format!("element face: bad count '{n}'"))?);
                    current = "face";
                }
                ["element", other, _] => bail!("unsupported PLY element '{other}'"),
                ["property", "list", ..] if current == "vertex" => bail!("unsupported vertex property '{l}' (a list)"),
                ["property", ty, name] if current == "vertex" => {
                    let ty = PlyScalar::parse(ty)
                        .with_context(|| format!("unsupported vertex property '{l}' (a scalar type such as float)"))?;
                    vertex_props.push((name.to_string(), ty));
                }
                ["property", "list", "uchar" | "uint8", ty @ ("int" | "uint" | "int32" | "uint32"), "vertex_indices" | "vertex_index"]
                    if current == "face" =>
                {
                    face_index_type = Some(ty.to_string())
                }
                ["property", ..] if current == "face" => bail!("unsupported face property '{l}'"),
                _ => {}
            }
        }
        let vertex_count = vertex_count.context("no vertex element")?;
        let face_count = face_count.unwrap_or(0);
        if face_count > 0 && face_index_type.is_none() {
            bail!("face element without a vertex_indices list");
        }
        let find = |names: &[&str]| names.iter().find_map(|n| vertex_props.iter().position(|p| p.0 == *n));
        let (ix, iy, iz) = (
            find(&["x"]).context("no x property")?,
            find(&["y"]).context("no y property")?,
            find(&["z"]).context("no z property")?,
        );
        let tex = find(&["s", "u", "texture_u"]).zip(find(&["t", "v", "texture_v"]));
        let offsets: Vec<usize> = vertex_props
            .iter()
            .scan(0, |at, p| {
                let here = *at;
                *at += p.1.size();
                Some(here)
            })
            .collect();
        let stride: usize = vertex_props.iter().map(|p| p.1.size()).sum();
        let body = &bytes[reader.position() as usize..];
        // The counts come from the header, which may say anything: nothing is allocated
        // for them until the body is known to be large enough to hold them.
        let vertex_bytes = vertex_count.checked_mul(stride).filter(|&n| n <= body.len()).with_context(|| {
            format!(
                "element vertex {vertex_count}: {vertex_count} vertices of {stride} bytes need more than the {} bytes \
                 after the header (truncated, or a wrong count)",
                body.len()
            )
        })?;
        // Every face takes at least 13 bytes (a count and three 4-byte indices).
        if face_count > (body.len() - vertex_bytes) / 13 {
            bail!(
                "element face {face_count}: {face_count} faces need at least 13 bytes each, more than the {} bytes \
                 after the vertices (truncated, or a wrong count)",
                body.len() - vertex_bytes
            );
        }
        let f = |base: usize, prop: usize| vertex_props[prop].1.read(&body[base + offsets[prop]..]);
        let mut positions = Vec::with_capacity(vertex_count);
        let mut uvs = tex.map(|_| Vec::with_capacity(vertex_count));
        for v in 0..vertex_count {
            let base = v * stride;
            positions.push(Point3::new(f(base, ix), f(base, iy), f(base, iz)));
            if let (Some(uvs), Some((is, it))) = (uvs.as_mut(), tex) {
                uvs.push([f(base, is) as f32, f(base, it) as f32]);
            }
        }
        let mut off = vertex_bytes;
        let mut triangles = Vec::with_capacity(face_count);
        for face in 0..face_count {
            let n = *body.get(off).with_context(|| format!("truncated at face {face}"))? as usize;
            off += 1;
            if n < 3 {
                bail!("face {face} has {n} vertices");
            }
            let end = off + 4 * n;
            if body.len() < end {
                bail!("truncated at face {face}");
            }
            let idx: Vec<u32> = (0..n)
                .map(|k| i32::from_le_bytes(body[off + 4 * k..off + 4 * k + 4].try_into().unwrap()))
                .map(|i| u32::try_from(i).map_err(|_| anyhow::anyhow!("face {face} has negative index {i}")))
                .collect::<Result<_>>()?;
            off = end;
            for k in 1..n - 1 {
                triangles.push([idx[0], idx[k], idx[k + 1]]);
            }
        }
        let mesh = Mesh { positions, triangles, uvs };
        mesh.validate()?;
        Ok(mesh)
    }
}

/// A scalar type of a PLY vertex property. Scanners write more than float coordinates:
/// colours as uchar, confidences, doubles; the reader takes coordinates and texture
/// coordinates of any of them and steps over the rest.
#[derive(Debug, Clone, Copy)]
enum PlyScalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyScalar {
    /// The PLY type names, with the sized aliases (`uint8`, `float32`, …) many exporters
    /// write.
    fn parse(name: &str) -> Option<PlyScalar> {
        Some(match name {
            "char" | "int8" => PlyScalar::I8,
            "uchar" | "uint8" => PlyScalar::U8,
            "short" | "int16" => PlyScalar::I16,
            "ushort" | "uint16" => PlyScalar::U16,
            "int" | "int32" => PlyScalar::I32,
            "uint" | "uint32" => PlyScalar::U32,
            "float" | "float32" => PlyScalar::F32,
            "double" | "float64" => PlyScalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            PlyScalar::I8 | PlyScalar::U8 => 1,
            PlyScalar::I16 | PlyScalar::U16 => 2,
            PlyScalar::I32 | PlyScalar::U32 | PlyScalar::F32 => 4,
            PlyScalar::F64 => 8,
        }
    }

    /// The little-endian value at the start of `bytes` (which holds at least `size`).
    fn read(self, bytes: &[u8]) -> f64 {
        let b = |n: usize| &bytes[..n];
        match self {
            PlyScalar::I8 => bytes[0] as i8 as f64,
            PlyScalar::U8 => bytes[0] as f64,
            PlyScalar::I16 => i16::from_le_bytes(b(2).try_into().expect("2 bytes")) as f64,
            PlyScalar::U16 => u16::from_le_bytes(b(2).try_into().expect("2 bytes")) as f64,
            PlyScalar::I32 => i32::from_le_bytes(b(4).try_into().expect("4 bytes")) as f64,
            PlyScalar::U32 => u32::from_le_bytes(b(4).try_into().expect("4 bytes")) as f64,
            PlyScalar::F32 => f32::from_le_bytes(b(4).try_into().expect("4 bytes")) as f64,
            PlyScalar::F64 => f64::from_le_bytes(b(8).try_into().expect("8 bytes")),
        }
    }
}

/// A Wavefront OBJ as MakeHuman writes it: positions, texture coordinates, and faces
/// (triangles or quads) grouped by `g` name. Faces keep their polygon form so that
/// callers can subdivide quads as quads.
#[derive(Debug, Clone, Default)]
pub struct ObjModel {
    pub positions: Vec<Point3<f64>>,
    pub texcoords: Vec<[f64; 2]>,
    pub faces: Vec<ObjFace>,
    pub groups: Vec<String>,
}

#[derive(Debug, Clone)]
pub struct ObjFace {
    pub vertices: Vec<u32>,
    pub texcoords: Vec<u32>,
    pub group: usize,
}

impl ObjModel {
    pub fn parse(text: &str) -> Result<ObjModel> {
        let mut model = ObjModel::default();
        let mut group = usize::MAX;
        for (lineno, line) in text.lines().enumerate() {
            let mut words = line.split_whitespace();
            let ctx = || format!("OBJ line {}", lineno + 1);
            match words.next() {
                Some("v") => {
                    let c: Vec<f64> = words.take(3).map(str::parse).collect::<Result<_, _>>().with_context(ctx)?;
                    if c.len() != 3 {
                        bail!("{}: vertex needs 3 coordinates", ctx());
                    }
                    model.positions.push(Point3::new(c[0], c[1], c[2]));
                }
                Some("vt") => {
                    let c: Vec<f64> = words.take(2).map(str::parse).collect::<Result<_, _>>().with_context(ctx)?;
                    if c.len() != 2 {
                        bail!("{}: texture coordinate needs 2 values", ctx());
                    }
                    model.texcoords.push([c[0], c[1]]);
                }
                Some("g") => {
                    let name = words.collect::<Vec<_>>().join(" ");
                    group = match model.groups.iter().position(|g| *g == name) {
                        Some(i) => i,
                        None => {
                            model.groups.push(name);
                            model.groups.len() - 1
                        }
                    };
                }
                Some("f") => {
                    let mut face = ObjFace { vertices: Vec::new(), texcoords: Vec::new(), group };
                    for w in words {
                        let mut parts = w.split('/');
                        let v: i64 = parts.next().unwrap_or("").parse().with_context(ctx)?;
                        face.vertices.push(u32::try_from(v - 1).with_context(ctx)?);
                        if let Some(t) = parts.next().filter(|t| !t.is_empty()) {
                            let t: i64 = t.parse().with_context(ctx)?;
                            face.texcoords.push(u32::try_from(t - 1).with_context(ctx)?);
                        }
                    }
                    if face.vertices.len() < 3 {
                        bail!("{}: face with fewer than 3 vertices", ctx());
                    }
                    if group == usize::MAX {
                        bail!("{}: face before any group", ctx());
                    }
                    model.faces.push(face);
                }
                _ => {}
            }
        }
        Ok(model)
    }

    pub fn group_index(&self, name: &str) -> Option<usize> {
        self.groups.iter().position(|g| g == name)
    }
}

/// Barycentric coordinates of `p` with respect to triangle (a, b, c), for `p` in (or
/// near) the triangle's plane.
pub fn barycentric(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> [f64; 3] {
    let v0 = b - a;
    let v1 = c - a;
    let v2 = p - a;
    let d00 = v0.dot(&v0);
    let d01 = v0.dot(&v1);
    let d11 = v1.dot(&v1);
    let d20 = v2.dot(&v0);
    let d21 = v2.dot(&v1);
    let denom = d00 * d11 - d01 * d01;
    if denom.abs() < f64::MIN_POSITIVE {
        return [1.0, 0.0, 0.0];
    }
    let v = (d11 * d20 - d01 * d21) / denom;
    let w = (d00 * d21 - d01 * d20) / denom;
    [1.0 - v - w, v, w]
}

/// One level of quaternary (1-to-4 midpoint) subdivision, the refinement the paper's
/// normal meshes are built on (§5.3): every edge gets a new vertex, every triangle four
/// similar children. Returns the new triangles and, for each new vertex (numbered after
/// the old ones, in order), the edge it splits.
pub fn quaternary_subdivision(vertex_count: usize, triangles: &[[u32; 3]]) -> (Vec<[u32; 3]>, Vec<[u32; 2]>) {
    // The edges met so far are kept per lower vertex in one flat array (room for every
    // triangle side, counted first) and found by a short linear scan: no hash map, no
    // allocation per edge. Loading a model subdivides twice, and the map was most of it.
    assert!(u32::try_from(triangles.len() * 3).is_ok(), "quaternary_subdivision: too many triangles");
    let buckets = triangles.iter().flatten().map(|&v| v as usize + 1).max().unwrap_or(0);
    let mut starts = vec![0u32; buckets + 1];
    for tri in triangles {
        for k in 0..3 {
            starts[tri[k].min(tri[(k + 1) % 3]) as usize + 1] += 1;
        }
    }
    for v in 0..buckets {
        starts[v + 1] += starts[v];
    }
    // Per bucket: the used length; per slot: the higher vertex and the new vertex.
    let mut used = vec![0u32; buckets];
    let mut slots = vec![(0u32, 0u32); starts[buckets] as usize];
    let mut edges = Vec::new();
    let mut midpoint = |a: u32, b: u32, edges: &mut Vec<[u32; 2]>| {
        let (lo, hi) = (a.min(b), a.max(b));
        let bucket = &mut slots[starts[lo as usize] as usize..];
        let count = &mut used[lo as usize];
        if let Some(&(_, mid)) = bucket[..*count as usize].iter().find(|s| s.0 == hi) {
            return mid;
        }
        edges.push([lo, hi]);
        let mid = (vertex_count + edges.len() - 1) as u32;
        bucket[*count as usize] = (hi, mid);
        *count += 1;
        mid
    };
    let mut out = Vec::with_capacity(triangles.len() * 4);
    for &[a, b, c] in triangles {
        let ab = midpoint(a, b, &mut edges);
        let bc = midpoint(b, c, &mut edges);
        let ca = midpoint(c, a, &mut edges);
        out.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    (out, edges)
}

/// The normal-mesh hierarchy's topology (§5.3): level 0 is the generic mesh, each level
/// after it one quaternary subdivision of the one before. The same for every subject, so
/// it is computed once from the generic mesh.
#[derive(Debug, Clone)]
pub struct Hierarchy {
    /// Vertex count of each level (level 0 first).
    pub vertex_counts: Vec<usize>,
    /// Triangles of each level.
    pub triangles: Vec<Vec<[u32; 3]>>,
    /// For level k ≥ 1, the edge of level k − 1 that each new vertex splits (new vertices
    /// are numbered after the previous level's).
    pub split_edges: Vec<Vec<[u32; 2]>>,
}

impl Hierarchy {
    pub fn new(vertex_count: usize, triangles: &[[u32; 3]], levels: usize) -> Hierarchy {
        let mut h = Hierarchy {
            vertex_counts: vec![vertex_count],
            triangles: vec![triangles.to_vec()],
            split_edges: vec![vec![]],
        };
        for _ in 0..levels {
            let n = *h.vertex_counts.last().expect("level 0");
            let (tris, edges) = quaternary_subdivision(n, h.triangles.last().expect("level 0"));
            h.vertex_counts.push(n + edges.len());
            h.triangles.push(tris);
            h.split_edges.push(edges);
        }
        h
    }

    pub fn levels(&self) -> usize {
        self.triangles.len() - 1
    }

    /// Plain midpoint refinement of level-0 positions up to `level` (no normal offsets):
    /// the flat subdivision of the undeformed generic mesh, used for its cylindrical
    /// texture parameterization.
    pub fn midpoints(&self, base: &[Point3<f64>], level: usize) -> Vec<Point3<f64>> {
        let mut p = base.to_vec();
        for edges in &self.split_edges[1..=level] {
            let added: Vec<Point3<f64>> =
                edges.iter().map(|&[a, b]| nalgebra::center(&p[a as usize], &p[b as usize])).collect();
            p.extend(added);
        }
        p
    }
}

/// The point of segment a–b closest to `p`.
pub fn closest_on_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> Point3<f64> {
    let ab = b - a;
    let t = if ab.norm_squared() > 0.0 { ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
    a + ab * t
}

/// The distance from `p` to segment a–b.
pub fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    (p - closest_on_segment(p, a, b)).norm()
}

/// Each vertex's neighbours along the triangles' edges, sorted, each once.
pub fn vertex_neighbours(vertex_count: usize, triangles: &[[u32; 3]]) -> Vec<Vec<u32>> {
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); vertex_count];
    for t in triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            neighbours[a as usize].push(b);
            neighbours[b as usize].push(a);
        }
    }
    for list in &mut neighbours {
        list.sort_unstable();
        list.dedup();
    }
    neighbours
}

/// The vertices on a border edge, in index order.
pub fn boundary_vertices(triangles: &[[u32; 3]]) -> Vec<u32> {
    let mut vertices: Vec<u32> = boundary_edges(triangles).into_iter().flatten().collect();
    vertices.sort_unstable();
    vertices.dedup();
    vertices
}

/// The edges used by only one triangle, as (from, to) in triangle order.
pub fn boundary_edges(triangles: &[[u32; 3]]) -> Vec<[u32; 2]> {
    // Sorting the edges by their unordered pair and keeping the pairs that occur once is
    // three times faster than counting them in a hash map (50 ms for a 180k-triangle
    // scan, which every fit builds a surface of twice).
    let mut edges: Vec<(u64, [u32; 2])> = triangles
        .iter()
        .flat_map(|t| {
            (0..3).map(move |k| {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                ((u64::from(a.min(b)) << 32) | u64::from(a.max(b)), [a, b])
            })
        })
        .collect();
    edges.sort_unstable_by_key(|e| e.0);
    let mut out: Vec<[u32; 2]> =
        edges.chunk_by(|x, y| x.0 == y.0).filter(|run| run.len() == 1).map(|run| run[0].1).collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        let mut m = Mesh::new(
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(0.0, 0.0, 1.0),
            ],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        );
        m.uvs = Some(vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.5, 0.5]]);
        m
    }

    #[test]
    fn ply_round_trips_positions_uvs_and_triangles() {
        let m = tetra();
        let mut bytes = Vec::new();
        m.write_ply_to(&mut bytes).unwrap();
        let back = Mesh::read_ply_bytes(&bytes).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn truncated_ply_is_refused() {
        let mut bytes = Vec::new();
        tetra().write_ply_to(&mut bytes).unwrap();
        let err = Mesh::read_ply_bytes(&bytes[..bytes.len() - 3]).unwrap_err();
        assert!(err.to_string().contains("truncated"), "{err}");
    }

    /// M1: a header whose counts the file cannot hold is refused, naming the file and the
    /// element, before anything is allocated for them (no abort, no overflow panic).
    #[test]
    fn impossible_element_counts_are_refused_naming_the_file_and_element() {
        let mut bytes = Vec::new();
        tetra().write_ply_to(&mut bytes).unwrap();
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let header_end = text.find("end_header\n").unwrap() + "end_header\n".len();
        let header = &text[..header_end];
        let tmp = tempfile::tempdir().unwrap();
        for (element, count) in
            [("face", "1000000000000000"), ("vertex", "4611686018427387904"), ("vertex", "18446744073709551615")]
        {
            let line = header.lines().find(|l| l.starts_with(&format!("element {element} "))).unwrap();
            let edited = header.replace(line, &format!("element {element} {count}"));
            let mut file = edited.into_bytes();
            file.extend_from_slice(&bytes[header_end..]);
            let path = tmp.path().join("edited.ply");
            std::fs::write(&path, &file).unwrap();
            let err = format!("{:#}", Mesh::read_ply(&path).unwrap_err());
            assert!(err.contains(&path.display().to_string()), "{err}");
            assert!(err.contains(&format!("element {element} {count}")), "{err}");
        }
    }

    /// Scanners write doubles, colours and confidences beside the coordinates: a PLY with
    /// double positions, uchar colours and float texture coordinates reads as the same
    /// mesh, and a list-valued vertex property is refused rather than misread.
    #[test]
    fn ply_vertex_properties_of_other_scalar_types_are_read_or_stepped_over() {
        let m = tetra();
        let uvs = m.uvs.as_ref().unwrap();
        let header = |extra: &str| {
            format!(
                "ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\n\
                 property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n{extra}\
                 property float32 s\nproperty float32 t\nelement face 4\nproperty list uchar int vertex_indices\n\
                 end_header\n"
            )
        };
        let mut bytes = header("property ushort confidence\n").into_bytes();
        for (p, uv) in m.positions.iter().zip(uvs) {
            for c in [p.x, p.y, p.z] {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
            bytes.extend_from_slice(&[200, 150, 100]);
            bytes.extend_from_slice(&7u16.to_le_bytes());
            for c in uv {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        for t in &m.triangles {
            bytes.push(3);
            for i in t {
                bytes.extend_from_slice(&(*i as i32).to_le_bytes());
            }
        }
        assert_eq!(Mesh::read_ply_bytes(&bytes).unwrap(), m);
        let listed = header("property list uchar float wedge\n");
        let err = Mesh::read_ply_bytes(listed.as_bytes()).unwrap_err().to_string();
        assert!(err.contains("property list uchar float wedge") && err.contains("a list"), "{err}");
    }

    /// OBJ: a quad becomes two triangles, a position with two texture coordinates (a seam)
    /// becomes two vertices, and v, which runs up the image, becomes t = 1 − v.
    #[test]
    fn an_obj_scan_splits_seams_and_flips_v() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("scan.obj");
        let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\n\
                    vt 0 0\nvt 0.5 0\nvt 0.5 0.25\nvt 0 0.25\nvt 0.75 0\nvt 0.6 0\n\
                    f 1/1 2/2 3/3 4/4\nf 2/6 5/5 3/3\n";
        std::fs::write(&path, text).unwrap();
        let mesh = Mesh::read_obj_scan(&path).unwrap();
        assert_eq!(mesh.triangles.len(), 3);
        // Positions 1–5, plus a second copy of position 2 for its second coordinate.
        assert_eq!(mesh.positions.len(), 6);
        let uvs = mesh.uvs.as_ref().unwrap();
        let at = |x: f64, y: f64| -> Vec<[f32; 2]> {
            (0..6).filter(|&i| mesh.positions[i] == Point3::new(x, y, 0.0)).map(|i| uvs[i]).collect()
        };
        assert_eq!(at(0.0, 1.0), vec![[0.0, 0.75]]);
        let mut seam = at(1.0, 0.0);
        seam.sort_by(|a, b| a[0].total_cmp(&b[0]));
        assert_eq!(seam, vec![[0.5, 1.0], [0.6, 1.0]]);
        let bare = tmp.path().join("bare.obj");
        std::fs::write(&bare, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        assert!(Mesh::read_obj_scan(&bare).unwrap().uvs.is_none());
        // Coordinates on some faces only, or two materials (two images): refused, named.
        let partial = tmp.path().join("partial.obj");
        std::fs::write(
            &partial,
            "o skin\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\nf 2 4 3\n",
        )
        .unwrap();
        let err = format!("{:#}", Mesh::read_obj_scan(&partial).unwrap_err());
        assert!(err.contains("partial.obj") && err.contains("some of its faces"), "{err}");
        let two = tmp.path().join("two.obj");
        std::fs::write(&two, format!("usemtl face\n{text}usemtl scalp\nf 1/1 2/2 3/3\n")).unwrap();
        let err = format!("{:#}", Mesh::read_obj_scan(&two).unwrap_err());
        assert!(err.contains("two.obj") && err.contains("2 materials (face, scalp)"), "{err}");
    }

    #[test]
    fn ply_with_out_of_range_index_is_refused() {
        let mut m = tetra();
        m.triangles.push([0, 1, 9]);
        let mut bytes = Vec::new();
        m.write_ply_to(&mut bytes).unwrap();
        assert!(Mesh::read_ply_bytes(&bytes).unwrap_err().to_string().contains("vertex"));
    }

    #[test]
    fn normals_of_closed_tetrahedron_point_outwards() {
        let m = tetra();
        let centroid = Point3::new(0.25, 0.25, 0.25);
        for (p, n) in m.positions.iter().zip(m.vertex_normals()) {
            assert!((p - centroid).dot(&n) > 0.0);
        }
    }

    #[test]
    fn barycentric_recovers_weights() {
        let (a, b, c) = (Point3::new(0.0, 0.0, 0.0), Point3::new(2.0, 0.0, 0.0), Point3::new(0.0, 2.0, 1.0));
        let p = Point3::from(a.coords * 0.2 + b.coords * 0.3 + c.coords * 0.5);
        let w = barycentric(&p, &a, &b, &c);
        for (got, want) in w.iter().zip([0.2, 0.3, 0.5]) {
            assert!((got - want).abs() < 1e-12);
        }
    }

    #[test]
    fn quaternary_subdivision_quadruples_triangles_and_shares_edge_vertices() {
        let m = tetra();
        let (tris, edges) = quaternary_subdivision(4, &m.triangles);
        assert_eq!(tris.len(), 16);
        assert_eq!(edges.len(), 6, "a tetrahedron has six edges, each split once");
        let (tris2, edges2) = quaternary_subdivision(4 + edges.len(), &tris);
        assert_eq!(tris2.len(), 64);
        // Euler: a closed surface keeps V - E + F = 2.
        let v = 4 + edges.len() + edges2.len();
        assert_eq!(v as i64 - (tris2.len() * 3 / 2) as i64 + tris2.len() as i64, 2);
        assert!(boundary_edges(&tris2).is_empty());
    }

    /// The same triangles and edge order as a hash map from edge to new vertex gives, also
    /// for sparse vertex numbers and a vertex count below them.
    #[test]
    fn quaternary_subdivision_numbers_edges_in_first_use_order() {
        let reference = |vertex_count: usize, triangles: &[[u32; 3]]| {
            let mut edge_vertex: std::collections::HashMap<(u32, u32), u32> = std::collections::HashMap::new();
            let mut edges = Vec::new();
            let mut out = Vec::new();
            let mut midpoint = |a: u32, b: u32| {
                let key = (a.min(b), a.max(b));
                *edge_vertex.entry(key).or_insert_with(|| {
                    edges.push([key.0, key.1]);
                    (vertex_count + edges.len() - 1) as u32
                })
            };
            for &[a, b, c] in triangles {
                let (ab, bc, ca) = (midpoint(a, b), midpoint(b, c), midpoint(c, a));
                out.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
            }
            (out, edges)
        };
        let (tris, _) = quaternary_subdivision(4, &tetra().triangles);
        let sparse = vec![[9, 3, 40], [40, 3, 7], [7, 9, 40], [3, 3, 9]];
        for (count, triangles) in [(10, tris), (4, tetra().triangles), (41, sparse.clone()), (2, sparse), (0, vec![])] {
            assert_eq!(quaternary_subdivision(count, &triangles), reference(count, &triangles));
        }
    }

    #[test]
    fn obj_parses_groups_and_quads() {
        let obj = ObjModel::parse("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\ng body\nf 1/1 2/1 3/1 4/1\n").unwrap();
        assert_eq!(obj.positions.len(), 4);
        assert_eq!(obj.faces[0].vertices, vec![0, 1, 2, 3]);
        assert_eq!(obj.groups, vec!["body"]);
    }
}
