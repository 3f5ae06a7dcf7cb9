//! The subject head model: the hm08 head (body faces above the neck plus both eyeballs),
//! morphable by MakeHuman targets, and its Catmull–Clark refinement, which is the smooth
//! "true" surface the simulated scanner sees.

use std::collections::HashMap;

use anyhow::{bail, Context, Result};
use nalgebra::{Point3, Vector3};

use crate::assets::Assets;
use crate::mesh::Mesh;

/// MakeHuman stores decimetres; everything downstream is millimetres.
pub const MM_PER_MAKEHUMAN_UNIT: f64 = 100.0;
/// hm08's head is about 12 % smaller than adult norms (face height n–gn 108 mm against
/// 127, zy–zy 122 against 137, p–p 56 against 63; see `population-report`), so the
/// generator scales it uniformly, rest shape and targets alike.
pub const SIZE_CALIBRATION: f64 = 1.13;
const MM_PER_UNIT: f64 = MM_PER_MAKEHUMAN_UNIT * SIZE_CALIBRATION;
/// Faces with every vertex above this height (decimetres, hm08 rest pose) form the head.
/// The chin's lower border is at about 6.2 and the trapezius starts below 5.85, so the
/// scan keeps a short neck, as a Cyberware head scan does.
const NECK_CUT_Y: f64 = 5.92;
/// Catmull–Clark levels for the true surface: two make the 5 mm hm08 quads about 1.2 mm,
/// finer than the scanner's 1.7 mm angular step, so the range image sees no facets.
pub const SUBDIVISION_LEVELS: usize = 2;

/// Which part of the head a surface element belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Skin,
    LeftEye,
    RightEye,
}

/// A linear stencil: an output vertex as a weighted sum of input vertices.
type Stencil = Vec<(u32, f64)>;

/// One level of Catmull–Clark refinement, precomputed on the topology.
struct Level {
    stencils: Vec<Stencil>,
}

impl Level {
    fn apply(&self, input: &[Point3<f64>]) -> Vec<Point3<f64>> {
        self.stencils
            .iter()
            .map(|s| Point3::from(s.iter().fold(Vector3::zeros(), |acc, &(i, w)| acc + input[i as usize].coords * w)))
            .collect()
    }
}

/// The hm08 head, restricted to the vertices it uses, with the morph targets loaded
/// for those vertices only.
pub struct HeadModel {
    /// hm08 vertex index of each head vertex.
    pub hm08_index: Vec<u32>,
    /// Rest positions (mm) of the head vertices.
    pub rest: Vec<Point3<f64>>,
    /// Polygon faces (indices into the head vertices).
    polygons: Vec<Vec<u32>>,
    polygon_part: Vec<Part>,
    levels: Vec<Level>,
    /// Triangles of the refined surface and the part each belongs to.
    refined_triangles: Vec<[u32; 3]>,
    refined_part: Vec<Part>,
    local_index: HashMap<u32, u32>,
    targets: HashMap<String, Vec<(u32, Vector3<f64>)>>,
}

impl HeadModel {
    /// Builds the head from the wheel and loads `target_names` (relative to `targets/`).
    pub fn load(assets: &mut Assets, target_names: &[String]) -> Result<HeadModel> {
        let obj = assets.base_mesh()?;
        let group = |name: &str| obj.group_index(name).with_context(|| format!("base.obj has no group '{name}'"));
        let (body, left_eye, right_eye) = (group("body")?, group("helper-l-eye")?, group("helper-r-eye")?);
        let mut chosen = Vec::new();
        for face in &obj.faces {
            let part = if face.group == body {
                Part::Skin
            } else if face.group == left_eye {
                Part::LeftEye
            } else if face.group == right_eye {
                Part::RightEye
            } else {
                continue;
            };
            if part == Part::Skin && face.vertices.iter().any(|&v| obj.positions[v as usize].y <= NECK_CUT_Y) {
                continue;
            }
            chosen.push((face.vertices.clone(), part));
        }
        if chosen.is_empty() {
            bail!("base.obj has no head faces");
        }
        let mut local_index = HashMap::new();
        let mut hm08_index = Vec::new();
        let mut polygons = Vec::new();
        let mut polygon_part = Vec::new();
        for (verts, part) in chosen {
            let local: Vec<u32> = verts
                .iter()
                .map(|&v| {
                    *local_index.entry(v).or_insert_with(|| {
                        hm08_index.push(v);
                        (hm08_index.len() - 1) as u32
                    })
                })
                .collect();
            polygons.push(local);
            polygon_part.push(part);
        }
        let rest = hm08_index.iter().map(|&v| Point3::from(obj.positions[v as usize].coords * MM_PER_UNIT)).collect();
        let (levels, refined_triangles, refined_part) = build_levels(hm08_index.len(), &polygons, &polygon_part)?;
        let mut targets = HashMap::new();
        for name in target_names {
            let sparse: Vec<(u32, Vector3<f64>)> = assets
                .target(name)?
                .into_iter()
                .filter_map(|(v, d): (u32, [f32; 3])| {
                    local_index.get(&v).map(|&l| (l, Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64) * MM_PER_UNIT))
                })
                .collect();
            targets.insert(name.clone(), sparse);
        }
        Ok(HeadModel {
            hm08_index,
            rest,
            polygons,
            polygon_part,
            levels,
            refined_triangles,
            refined_part,
            local_index,
            targets,
        })
    }

    /// Head-local index of an hm08 vertex, if the head uses it.
    pub fn local(&self, hm08_vertex: u32) -> Option<u32> {
        self.local_index.get(&hm08_vertex).copied()
    }

    pub fn has_target(&self, name: &str) -> bool {
        self.targets.contains_key(name)
    }

    /// Rest positions plus Σ weight × offset of the named targets (mm).
    pub fn morph(&self, weights: &[(String, f64)]) -> Result<Vec<Point3<f64>>> {
        let mut out = self.rest.clone();
        for (name, w) in weights {
            let target = self.targets.get(name).with_context(|| format!("target {name} was not loaded"))?;
            for &(v, d) in target {
                out[v as usize] += d * *w;
            }
        }
        Ok(out)
    }

    /// The refined (Catmull–Clark) surface of given head-vertex positions. The first
    /// `rest.len()` refined vertices are the limit-ward images of the original vertices,
    /// so a landmark defined on an hm08 vertex keeps its index.
    pub fn refine(&self, positions: &[Point3<f64>]) -> Mesh {
        let mut p = positions.to_vec();
        for level in &self.levels {
            p = level.apply(&p);
        }
        Mesh::new(p, self.refined_triangles.clone())
    }

    /// The part (skin, left or right eyeball) of each refined triangle.
    pub fn refined_parts(&self) -> &[Part] {
        &self.refined_part
    }

    /// The unrefined head as a triangle mesh (quads split), for quick looks.
    pub fn coarse_mesh(&self, positions: &[Point3<f64>]) -> Mesh {
        let mut tris = Vec::new();
        for poly in &self.polygons {
            for k in 1..poly.len() - 1 {
                tris.push([poly[0], poly[k], poly[k + 1]]);
            }
        }
        Mesh::new(positions.to_vec(), tris)
    }

    pub fn polygon_parts(&self) -> &[Part] {
        &self.polygon_part
    }
}

/// Precomputes `SUBDIVISION_LEVELS` Catmull–Clark levels as stencils on the previous
/// level, and the final triangles. Boundary edges (the neck, the eyeball rims) use the
/// standard crease rules so the open border stays put instead of shrinking.
/// The refinement levels, the final triangles and the part of each.
type Refinement = (Vec<Level>, Vec<[u32; 3]>, Vec<Part>);

fn build_levels(vertex_count: usize, polygons: &[Vec<u32>], parts: &[Part]) -> Result<Refinement> {
    let mut levels = Vec::new();
    let mut n = vertex_count;
    let mut faces: Vec<Vec<u32>> = polygons.to_vec();
    let mut face_parts: Vec<Part> = parts.to_vec();
    for _ in 0..SUBDIVISION_LEVELS {
        let (level, new_faces, new_parts, new_n) = catmull_clark(n, &faces, &face_parts)?;
        levels.push(level);
        faces = new_faces;
        face_parts = new_parts;
        n = new_n;
    }
    let mut tris = Vec::with_capacity(faces.len() * 2);
    let mut tri_parts = Vec::with_capacity(faces.len() * 2);
    for (f, part) in faces.iter().zip(face_parts) {
        for k in 1..f.len() - 1 {
            tris.push([f[0], f[k], f[k + 1]]);
            tri_parts.push(part);
        }
    }
    Ok((levels, tris, tri_parts))
}

type Subdivided = (Level, Vec<Vec<u32>>, Vec<Part>, usize);

fn catmull_clark(n: usize, faces: &[Vec<u32>], parts: &[Part]) -> Result<Subdivided> {
    let key = |a: u32, b: u32| if a < b { (a, b) } else { (b, a) };
    let mut edge_faces: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (fi, f) in faces.iter().enumerate() {
        for k in 0..f.len() {
            edge_faces.entry(key(f[k], f[(k + 1) % f.len()])).or_default().push(fi);
        }
    }
    let mut edges: Vec<(u32, u32)> = edge_faces.keys().copied().collect();
    edges.sort_unstable();
    let edge_id: HashMap<(u32, u32), usize> = edges.iter().enumerate().map(|(i, &e)| (e, i)).collect();
    let face_stencil = |f: &Vec<u32>| -> Stencil { f.iter().map(|&v| (v, 1.0 / f.len() as f64)).collect() };
    let face_point: Vec<Stencil> = faces.iter().map(face_stencil).collect();

    let mut boundary_neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    let mut incident_edges: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut incident_faces: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (fi, f) in faces.iter().enumerate() {
        for &v in f {
            incident_faces[v as usize].push(fi);
        }
    }
    let mut edge_point: Vec<Stencil> = Vec::with_capacity(edges.len());
    for (ei, &(a, b)) in edges.iter().enumerate() {
        incident_edges[a as usize].push(ei);
        incident_edges[b as usize].push(ei);
        let adj = &edge_faces[&(a, b)];
        if adj.len() == 2 {
            let mut s = vec![(a, 0.25), (b, 0.25)];
            for &fi in adj {
                s.extend(face_point[fi].iter().map(|&(v, w)| (v, w * 0.25)));
            }
            edge_point.push(merge(s));
        } else {
            boundary_neighbours[a as usize].push(b);
            boundary_neighbours[b as usize].push(a);
            edge_point.push(vec![(a, 0.5), (b, 0.5)]);
        }
    }
    let mut stencils: Vec<Stencil> = Vec::with_capacity(n + faces.len() + edges.len());
    for v in 0..n as u32 {
        let vi = v as usize;
        let s = if !boundary_neighbours[vi].is_empty() {
            // A corner (two edges, both on the border) stays fixed; a regular border
            // vertex follows the cubic B-spline of the border curve.
            if boundary_neighbours[vi].len() == 2 && incident_edges[vi].len() > 2 {
                let [p, q] = [boundary_neighbours[vi][0], boundary_neighbours[vi][1]];
                vec![(v, 0.75), (p, 0.125), (q, 0.125)]
            } else {
                vec![(v, 1.0)]
            }
        } else if incident_faces[vi].is_empty() {
            vec![(v, 1.0)]
        } else {
            let valence = incident_edges[vi].len() as f64;
            let mut s = vec![(v, (valence - 3.0) / valence)];
            let nf = incident_faces[vi].len() as f64;
            for &fi in &incident_faces[vi] {
                s.extend(face_point[fi].iter().map(|&(u, w)| (u, w / nf / valence)));
            }
            for &ei in &incident_edges[vi] {
                let (a, b) = edges[ei];
                s.push((a, 1.0 / valence / valence));
                s.push((b, 1.0 / valence / valence));
            }
            merge(s)
        };
        stencils.push(s);
    }
    stencils.extend(face_point);
    stencils.extend(edge_point);
    let face_base = n as u32;
    let edge_base = (n + faces.len()) as u32;
    let mut new_faces = Vec::new();
    let mut new_parts = Vec::new();
    for (fi, f) in faces.iter().enumerate() {
        let fp = face_base + fi as u32;
        for k in 0..f.len() {
            let prev = f[(k + f.len() - 1) % f.len()];
            let next = f[(k + 1) % f.len()];
            let e_next = edge_base + edge_id[&key(f[k], next)] as u32;
            let e_prev = edge_base + edge_id[&key(prev, f[k])] as u32;
            new_faces.push(vec![f[k], e_next, fp, e_prev]);
            new_parts.push(parts[fi]);
        }
    }
    if let Some((e, adj)) = edge_faces.iter().find(|(_, adj)| adj.len() > 2) {
        bail!("non-manifold edge {e:?} shared by {} faces", adj.len());
    }
    let total = stencils.len();
    Ok((Level { stencils }, new_faces, new_parts, total))
}

fn merge(mut s: Stencil) -> Stencil {
    s.sort_by_key(|&(v, _)| v);
    let mut out: Stencil = Vec::with_capacity(s.len());
    for (v, w) in s {
        match out.last_mut() {
            Some((u, acc)) if *u == v => *acc += w,
            _ => out.push((v, w)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn catmull_clark_of_a_cube_keeps_counts_and_shrinks_towards_a_sphere() {
        let cube: Vec<Vec<u32>> = vec![
            vec![0, 1, 3, 2],
            vec![4, 6, 7, 5],
            vec![0, 4, 5, 1],
            vec![2, 3, 7, 6],
            vec![0, 2, 6, 4],
            vec![1, 5, 7, 3],
        ];
        let parts = vec![Part::Skin; 6];
        let (level, faces, _, n) = catmull_clark(8, &cube, &parts).unwrap();
        assert_eq!(n, 8 + 6 + 12);
        assert_eq!(faces.len(), 24);
        let corners: Vec<Point3<f64>> = (0..8)
            .map(|i| {
                Point3::new((i & 1) as f64 * 2.0 - 1.0, (i >> 1 & 1) as f64 * 2.0 - 1.0, (i >> 2) as f64 * 2.0 - 1.0)
            })
            .collect();
        let refined = level.apply(&corners);
        // The classic result: a cube corner (±1,±1,±1) moves to ±5/9.
        assert!((refined[0].x + 5.0 / 9.0).abs() < 1e-12, "{}", refined[0]);
        for s in &level.stencils {
            let sum: f64 = s.iter().map(|(_, w)| w).sum();
            assert!((sum - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn boundary_vertices_of_a_flat_grid_stay_on_the_plane_and_border() {
        // A 2×1 strip of quads: all vertices are on the boundary.
        let faces = vec![vec![0, 1, 4, 3], vec![1, 2, 5, 4]];
        let p: Vec<Point3<f64>> = (0..6).map(|i| Point3::new((i % 3) as f64, (i / 3) as f64, 0.0)).collect();
        let (level, _, _, _) = catmull_clark(6, &faces, &[Part::Skin; 2]).unwrap();
        let refined = level.apply(&p);
        assert!(refined.iter().all(|q| q.z == 0.0));
        assert_eq!(refined[0], Point3::new(0.0, 0.0, 0.0));
    }
}
