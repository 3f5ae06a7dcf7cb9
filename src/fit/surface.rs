//! The scanned surface as the fit queries it: closest points and rays on a BVH (parry),
//! with the scan's texture coordinates and its hole borders, so that the fit can tell a
//! real surface point from the edge of a hole.

use std::collections::{HashMap, HashSet};

use anyhow::{bail, Result};
use nalgebra::{Point3, Vector3};
use parry3d_f64::query::{PointQueryWithLocation, Ray, RayCast};
use parry3d_f64::shape::{FeatureId, TriMesh, TriMeshFlags, TrianglePointLocation};

use crate::mesh::Mesh;

/// A point on the scan surface.
#[derive(Debug, Clone, Copy)]
pub struct SurfacePoint {
    pub position: Point3<f64>,
    pub triangle: u32,
    pub barycentric: [f64; 3],
    /// Unit normal of the scan triangle (outward for a scan triangulated like ours).
    pub normal: Vector3<f64>,
    /// Whether the point lies on a border edge or vertex of the scan (a hole's rim or the
    /// scan's outer edge): a vertex "attached" there is over a hole, not on the skin.
    pub on_border: bool,
}

pub struct ScanSurface {
    bvh: TriMesh,
    triangles: Vec<[u32; 3]>,
    uvs: Option<Vec<[f32; 2]>>,
    /// Each vertex's first copy at its position (see `weld_coincident`): the topology
    /// (borders, vertex normals) is of the welded mesh, the texture coordinates of the
    /// copies.
    weld: Vec<u32>,
    /// The chart of the texture atlas each triangle lies in: the connected parts of the
    /// scan before welding (see `chart`).
    charts: Vec<u32>,
    /// Border vertices and edges, as welded vertex indices.
    border_vertices: HashSet<u32>,
    border_edges: HashSet<(u32, u32)>,
    /// Area-weighted vertex normals, for `smooth_normal`.
    vertex_normals: Vec<Vector3<f64>>,
}

impl ScanSurface {
    pub fn new(mesh: &Mesh) -> Result<ScanSurface> {
        if mesh.triangles.is_empty() {
            bail!("the scan has no triangles");
        }
        mesh.validate()?;
        let bvh = TriMesh::with_flags(mesh.positions.clone(), mesh.triangles.clone(), TriMeshFlags::empty())
            .map_err(|e| anyhow::anyhow!("the scan cannot be indexed: {e:?}"))?;
        let weld = weld_coincident(&mesh.positions);
        let welded: Vec<[u32; 3]> = mesh
            .triangles
            .iter()
            .map(|t| t.map(|i| weld[i as usize]))
            .filter(|[a, b, c]| a != b && b != c && c != a)
            .collect();
        let mut border_edges = HashSet::new();
        let mut border_vertices = HashSet::new();
        for [a, b] in crate::mesh::boundary_edges(&welded) {
            border_edges.insert((a.min(b), a.max(b)));
            border_vertices.insert(a);
            border_vertices.insert(b);
        }
        let charts = charts(mesh.positions.len(), &mesh.triangles);
        let welded_normals = Mesh::new(mesh.positions.clone(), welded).vertex_normals();
        let vertex_normals = weld.iter().map(|&w| welded_normals[w as usize]).collect();
        Ok(ScanSurface {
            bvh,
            triangles: mesh.triangles.clone(),
            uvs: mesh.uvs.clone(),
            weld,
            charts,
            border_vertices,
            border_edges,
            vertex_normals,
        })
    }

    fn point(
        &self,
        position: Point3<f64>,
        triangle: u32,
        barycentric: [f64; 3],
        location: Option<TrianglePointLocation>,
    ) -> SurfacePoint {
        let tri = self.triangles[triangle as usize];
        let [a, b, c] = tri.map(|i| self.bvh.vertices()[i as usize]);
        let tri = tri.map(|i| self.weld[i as usize]);
        let n = (b - a).cross(&(c - a));
        let normal = if n.norm() > 0.0 { n.normalize() } else { Vector3::zeros() };
        let on_border = match location {
            Some(TrianglePointLocation::OnVertex(k)) => self.border_vertices.contains(&tri[k as usize]),
            Some(TrianglePointLocation::OnEdge(k, _)) => {
                let (p, q) = (tri[k as usize], tri[(k as usize + 1) % 3]);
                self.border_edges.contains(&(p.min(q), p.max(q)))
            }
            _ => false,
        };
        SurfacePoint { position, triangle, barycentric, normal, on_border }
    }

    /// The closest point of the scan to `p`.
    pub fn closest(&self, p: &Point3<f64>) -> SurfacePoint {
        let (projection, (triangle, location)) = self.bvh.project_local_point_and_get_location(p, false);
        let barycentric = location.barycentric_coordinates().unwrap_or([1.0 / 3.0; 3]);
        self.point(projection.point, triangle, barycentric, Some(location))
    }

    /// The nearest intersection of the line through `p` along `dir` (both ways) within
    /// `max_distance`.
    pub fn along(&self, p: &Point3<f64>, dir: &Vector3<f64>, max_distance: f64) -> Option<SurfacePoint> {
        let (distance, triangle, direction) = [*dir, -dir]
            .into_iter()
            .filter_map(|d| {
                let hit = self.bvh.cast_local_ray_and_get_normal(&Ray::new(*p, d), max_distance, false)?;
                // parry numbers a back-face hit as triangle + triangle count.
                let n = self.triangles.len() as u32;
                match hit.feature {
                    FeatureId::Face(t) => Some((hit.time_of_impact, t % n, d)),
                    _ => None,
                }
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))?;
        let position = p + direction * distance;
        let tri = self.triangles[triangle as usize].map(|i| self.bvh.vertices()[i as usize]);
        let barycentric = crate::mesh::barycentric(&position, &tri[0], &tri[1], &tri[2]);
        Some(self.point(position, triangle, barycentric, None))
    }

    /// The first crossing of the ray from `origin` along `dir` within `max_distance`.
    pub fn ray(&self, origin: &Point3<f64>, dir: &Vector3<f64>, max_distance: f64) -> Option<SurfacePoint> {
        let hit = self.bvh.cast_local_ray_and_get_normal(&Ray::new(*origin, *dir), max_distance, false)?;
        let FeatureId::Face(t) = hit.feature else { return None };
        let triangle = t % self.triangles.len() as u32;
        let position = origin + dir * hit.time_of_impact;
        let tri = self.triangles[triangle as usize].map(|i| self.bvh.vertices()[i as usize]);
        let barycentric = crate::mesh::barycentric(&position, &tri[0], &tri[1], &tri[2]);
        Some(self.point(position, triangle, barycentric, None))
    }

    /// The scan's lower edge: the connected part of its border that reaches lowest (the
    /// neck cut, in the standard posture), or `None` for a scan without a border.
    pub fn lower_edge(&self) -> Option<EdgeCurve> {
        let positions = self.bvh.vertices();
        let mut parent: HashMap<u32, u32> = self.border_vertices.iter().map(|&v| (v, v)).collect();
        fn root(parent: &mut HashMap<u32, u32>, mut v: u32) -> u32 {
            while parent[&v] != v {
                let up = parent[&parent[&v]];
                parent.insert(v, up);
                v = up;
            }
            v
        }
        for &(a, b) in &self.border_edges {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent.insert(ra.max(rb), ra.min(rb));
        }
        let lowest = *self
            .border_vertices
            .iter()
            .min_by(|&&a, &&b| positions[a as usize].y.total_cmp(&positions[b as usize].y).then(a.cmp(&b)))?;
        let component = root(&mut parent, lowest);
        // In index order, so that every sum over them runs in the same order on every
        // run (the sets' iteration order is random): the fit must be reproducible to
        // the bit.
        let mut edges: Vec<(u32, u32)> =
            self.border_edges.iter().copied().filter(|&(a, _)| root(&mut parent, a) == component).collect();
        edges.sort_unstable();
        let segments = edges.into_iter().map(|(a, b)| [positions[a as usize], positions[b as usize]]).collect();
        Some(EdgeCurve { segments })
    }

    /// The normal interpolated from the vertex normals at a surface point. Unlike the
    /// triangle's own normal it varies continuously over the surface, so a point that
    /// lands on an edge gets the same tangent plane whichever triangle reports it.
    pub fn smooth_normal(&self, point: &SurfacePoint) -> Vector3<f64> {
        let tri = self.triangles[point.triangle as usize];
        let n = tri
            .iter()
            .zip(point.barycentric)
            .fold(Vector3::zeros(), |a, (&v, w)| a + self.vertex_normals[v as usize] * w);
        n.try_normalize(1e-12).unwrap_or(point.normal)
    }

    /// The texture chart a surface point lies in (see `charts`): texture coordinates of
    /// points in one chart may be interpolated, of points in two may not.
    pub fn chart(&self, point: &SurfacePoint) -> u32 {
        self.charts[point.triangle as usize]
    }

    /// The scan's texture coordinates at a surface point. Scan images are cylindrical,
    /// so a triangle across the back seam interpolates u the short way round.
    pub fn uv(&self, point: &SurfacePoint) -> Option<[f64; 2]> {
        let uvs = self.uvs.as_ref()?;
        let tri = self.triangles[point.triangle as usize];
        let corner = tri.map(|i| uvs[i as usize]);
        let lo = corner.iter().map(|c| c[0]).fold(f32::MAX, f32::min);
        let hi = corner.iter().map(|c| c[0]).fold(f32::MIN, f32::max);
        let wrap = hi - lo > 0.5;
        let mut u = 0.0;
        let mut v = 0.0;
        for (c, w) in corner.iter().zip(point.barycentric) {
            let cu = if wrap && c[0] < 0.5 { c[0] as f64 + 1.0 } else { c[0] as f64 };
            u += cu * w;
            v += c[1] as f64 * w;
        }
        Some([u.rem_euclid(1.0), v])
    }
}

/// For each triangle, the connected part of the mesh it lies in (triangles sharing a
/// vertex index are connected), numbered by its lowest vertex. Texture coordinates vary
/// continuously within a part; between two parts they need not (the two sides of an
/// atlas seam, whose copies of a vertex `weld_coincident` joins only for the topology).
fn charts(vertex_count: usize, triangles: &[[u32; 3]]) -> Vec<u32> {
    let mut parent: Vec<u32> = (0..vertex_count as u32).collect();
    fn root(parent: &mut [u32], mut v: u32) -> u32 {
        while parent[v as usize] != v {
            parent[v as usize] = parent[parent[v as usize] as usize];
            v = parent[v as usize];
        }
        v
    }
    for t in triangles {
        for k in 1..3 {
            let (a, b) = (root(&mut parent, t[0]), root(&mut parent, t[k]));
            parent[a.max(b) as usize] = a.min(b);
        }
    }
    triangles.iter().map(|t| root(&mut parent, t[0])).collect()
}

/// For each vertex, the first vertex at exactly its position. A scan with per-vertex
/// texture coordinates has a copy of each vertex on a seam of its texture atlas, one per
/// side (OBJ files become such meshes, and many PLY exporters write them): the copies
/// share no edge, so without welding every seam would be a border, and the fit would
/// refuse the skin along it as the rim of a hole. A scan without copies welds to itself.
fn weld_coincident(positions: &[Point3<f64>]) -> Vec<u32> {
    // `+ 0.0` makes −0.0 and 0.0 one key. Sorted by key, then index: each run of one
    // position starts with its first vertex.
    let key = |i: u32| {
        let p = positions[i as usize];
        ([p.x, p.y, p.z].map(|c| (c + 0.0).to_bits()), i)
    };
    let mut order: Vec<u32> = (0..positions.len() as u32).collect();
    order.sort_unstable_by_key(|&i| key(i));
    let mut weld: Vec<u32> = (0..positions.len() as u32).collect();
    for run in order.chunk_by(|&a, &b| key(a).0 == key(b).0) {
        for &v in run {
            weld[v as usize] = run[0];
        }
    }
    weld
}

/// A border of the scan as a set of segments: a grid scan's border is a staircase of
/// row and column steps, so its direction is taken over several millimetres, not from
/// one segment.
pub struct EdgeCurve {
    segments: Vec<[Point3<f64>; 2]>,
}

/// The edge's direction at a point is the principal axis of the segment midpoints
/// around it, weighted over this distance (mm, a Gaussian's σ): a few steps of the
/// 1 mm × 1.7 mm scanner grid.
const EDGE_SMOOTHING_MM: f64 = 3.0;

impl EdgeCurve {
    /// The point of the edge closest to `p`, with the staircase smoothed away: the
    /// closest point of the segments, moved onto the edge's local line (`local_line`).
    /// On the raw staircase a point sliding along the edge would jitter across it by
    /// half a grid step, and the sliding's line search would stall on the jitter.
    pub fn closest(&self, p: &Point3<f64>) -> Point3<f64> {
        let q = self.closest_on_segments(p);
        let (centre, axis) = self.local_line(&q);
        centre + axis * (q - centre).dot(&axis)
    }

    /// The edge's unit direction near `p` (either sense).
    pub fn tangent(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.local_line(p).1
    }

    fn closest_on_segments(&self, p: &Point3<f64>) -> Point3<f64> {
        self.segments
            .iter()
            .map(|[a, b]| crate::mesh::closest_on_segment(p, a, b))
            .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
            .expect("an edge has segments")
    }

    /// The line through the edge near `p`: the weighted centroid and principal axis of
    /// the segment midpoints, each weighted by a Gaussian of its distance from `p`
    /// (σ = `EDGE_SMOOTHING_MM`). Smooth weights make the line, and so `closest`, move
    /// continuously with `p`; a hard radius made it jump as midpoints entered or left,
    /// and the sliding's line search stopped on the jumps.
    fn local_line(&self, p: &Point3<f64>) -> (Point3<f64>, Vector3<f64>) {
        let reach2 = (3.0 * EDGE_SMOOTHING_MM).powi(2);
        let near: Vec<(Vector3<f64>, f64)> = self
            .segments
            .iter()
            .map(|[a, b]| nalgebra::center(a, b).coords)
            .filter_map(|m| {
                let d2 = (m - p.coords).norm_squared();
                (d2 <= reach2).then(|| (m, (-d2 / (2.0 * EDGE_SMOOTHING_MM * EDGE_SMOOTHING_MM)).exp()))
            })
            .collect();
        let total: f64 = near.iter().map(|(_, w)| w).sum();
        if near.len() < 2 || total <= 1e-12 {
            let q = self.closest_on_segments(p);
            let [a, b] = self
                .segments
                .iter()
                .min_by(|x, y| {
                    let d =
                        |s: &[Point3<f64>; 2]| (crate::mesh::closest_on_segment(&q, &s[0], &s[1]) - q).norm_squared();
                    d(x).total_cmp(&d(y))
                })
                .expect("an edge has segments");
            return (q, (b - a).try_normalize(1e-12).unwrap_or(Vector3::x()));
        }
        let mean = near.iter().fold(Vector3::zeros(), |acc, (m, w)| acc + m * *w) / total;
        let scatter =
            near.iter().fold(nalgebra::Matrix3::zeros(), |acc, (m, w)| acc + (m - mean) * (m - mean).transpose() * *w);
        let eigen = scatter.symmetric_eigen();
        let axis = eigen.eigenvalues.iamax();
        (Point3::from(mean), eigen.eigenvectors.column(axis).into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn bumpy_grid(n: usize) -> Mesh {
        let mut positions = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (i as f64, j as f64);
                positions.push(Point3::new(x, y, (x * 0.7).sin() * 2.0 + (y * 0.4).cos()));
            }
        }
        let mut triangles = Vec::new();
        for i in 0..n as u32 - 1 {
            for j in 0..n as u32 - 1 {
                let v = i * n as u32 + j;
                triangles.push([v, v + n as u32, v + 1]);
                triangles.push([v + 1, v + n as u32, v + n as u32 + 1]);
            }
        }
        Mesh::new(positions, triangles)
    }

    fn brute_force_distance(mesh: &Mesh, p: &Point3<f64>) -> f64 {
        (0..mesh.triangle_count())
            .map(|t| {
                let [a, b, c] = mesh.corners(t);
                let tri = parry3d_f64::shape::Triangle::new(a, b, c);
                use parry3d_f64::query::PointQuery;
                tri.distance_to_local_point(p, false)
            })
            .fold(f64::MAX, f64::min)
    }

    #[test]
    fn closest_points_agree_with_brute_force() {
        let mesh = bumpy_grid(30);
        let surface = ScanSurface::new(&mesh).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..200 {
            let p = Point3::new(rng.gen_range(-3.0..32.0), rng.gen_range(-3.0..32.0), rng.gen_range(-6.0..6.0));
            let q = surface.closest(&p);
            let want = brute_force_distance(&mesh, &p);
            assert!(((q.position - p).norm() - want).abs() < 1e-9, "{} vs {want}", (q.position - p).norm());
            let [a, b, c] = mesh.corners(q.triangle as usize);
            let back =
                Point3::from(a.coords * q.barycentric[0] + b.coords * q.barycentric[1] + c.coords * q.barycentric[2]);
            assert!((back - q.position).norm() < 1e-9);
        }
    }

    #[test]
    fn points_beyond_the_edge_project_onto_the_border() {
        let surface = ScanSurface::new(&bumpy_grid(10)).unwrap();
        assert!(surface.closest(&Point3::new(-5.0, 4.0, 0.0)).on_border);
        assert!(!surface.closest(&Point3::new(4.3, 4.6, 3.0)).on_border);
    }

    #[test]
    fn rays_find_the_nearest_crossing_in_either_direction() {
        let surface = ScanSurface::new(&bumpy_grid(10)).unwrap();
        let above = Point3::new(4.2, 4.4, 10.0);
        let down = surface.along(&above, &Vector3::z(), 20.0).unwrap();
        let up = surface.along(&above, &-Vector3::z(), 20.0).unwrap();
        assert!((down.position - up.position).norm() < 1e-9);
        assert!(surface.along(&above, &Vector3::x(), 3.0).is_none());
    }

    /// A cylindrical grid scan (radius 80 mm, 1 mm rows, 2° columns) cut below a tilted
    /// plane, so its lower edge is a staircase, with a hole higher up.
    fn cut_cylinder() -> (Mesh, impl Fn(f64) -> f64) {
        let cut = |x: f64| -50.0 + 0.2 * x;
        let (rows, cols) = (140usize, 180usize);
        let mut index = vec![u32::MAX; rows * cols];
        let mut positions = Vec::new();
        for i in 0..rows {
            for j in 0..cols {
                let theta = (j as f64 * 2.0).to_radians();
                let p = Point3::new(80.0 * theta.sin(), 60.0 - i as f64, 80.0 * theta.cos());
                let in_hole = (20..24).contains(&i) && (40..44).contains(&j);
                if p.y >= cut(p.x) && !in_hole {
                    index[i * cols + j] = positions.len() as u32;
                    positions.push(p);
                }
            }
        }
        let mut triangles = Vec::new();
        for i in 0..rows - 1 {
            for j in 0..cols {
                let k = |i: usize, j: usize| index[i * cols + j % cols];
                let [a, b, c, d] = [k(i, j), k(i, j + 1), k(i + 1, j), k(i + 1, j + 1)];
                if a != u32::MAX && c != u32::MAX && d != u32::MAX {
                    triangles.push([a, c, d]);
                }
                if a != u32::MAX && d != u32::MAX && b != u32::MAX {
                    triangles.push([a, d, b]);
                }
            }
        }
        (Mesh::new(positions, triangles), cut)
    }

    #[test]
    fn the_lower_edge_is_the_cut_not_a_hole_and_runs_along_it() {
        let (mesh, cut) = cut_cylinder();
        let edge = ScanSurface::new(&mesh).unwrap().lower_edge().unwrap();
        // Every segment lies on the staircase along the cut, none around the hole.
        for [a, b] in &edge.segments {
            for p in [a, b] {
                assert!((p.y - cut(p.x)).abs() < 2.5, "{p} is not on the cut");
            }
        }
        assert!(edge.segments.len() > 180, "the edge goes all round: {} segments", edge.segments.len());
        for deg in [10.0f64, 95.0, 200.0, 300.0] {
            let theta = deg.to_radians();
            let on_cut = Point3::new(80.0 * theta.sin(), cut(80.0 * theta.sin()), 80.0 * theta.cos());
            let q = edge.closest(&on_cut);
            assert!((q - on_cut).norm() < 2.5, "closest {q} to {on_cut}");
            let along = Vector3::new(theta.cos(), 0.2 * theta.cos(), -theta.sin()).normalize();
            let angle = edge.tangent(&q).dot(&along).abs().min(1.0).acos().to_degrees();
            assert!(angle < 10.0, "at {deg}°: the tangent is {angle:.1}° off the cut");
        }
    }

    #[test]
    fn a_scan_without_triangles_is_refused() {
        let err = ScanSurface::new(&Mesh::new(vec![Point3::origin()], vec![])).err().unwrap();
        assert!(err.to_string().contains("no triangles"));
    }
}
