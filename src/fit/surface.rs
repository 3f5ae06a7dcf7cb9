//! The scanned surface as the fit queries it: closest points and rays on a BVH (parry),
//! with the scan's texture coordinates and its hole borders, so that the fit can tell a
//! real surface point from the edge of a hole.

use std::collections::HashSet;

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
        let mut border_edges = HashSet::new();
        let mut border_vertices = HashSet::new();
        for [a, b] in crate::mesh::boundary_edges(&mesh.triangles) {
            border_edges.insert((a.min(b), a.max(b)));
            border_vertices.insert(a);
            border_vertices.insert(b);
        }
        Ok(ScanSurface {
            bvh,
            triangles: mesh.triangles.clone(),
            uvs: mesh.uvs.clone(),
            border_vertices,
            border_edges,
            vertex_normals: mesh.vertex_normals(),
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

    #[test]
    fn a_scan_without_triangles_is_refused() {
        let err = ScanSurface::new(&Mesh::new(vec![Point3::origin()], vec![])).err().unwrap();
        assert!(err.to_string().contains("no triangles"));
    }
}
