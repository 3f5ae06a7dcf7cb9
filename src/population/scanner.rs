//! A simulated Cyberware head scanner: a cylindrical range image (one horizontal ray per
//! angular step and row, cast from outside towards the vertical axis), with the holes a
//! laser-triangulation scanner leaves (grazing surfaces, parts the camera cannot see),
//! range noise, and a colour image on the same grid.

use image::RgbImage;
use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::cylinder::{CylinderGrid, Hit};
use crate::mesh::Mesh;

#[derive(Debug, Clone)]
pub struct ScannerConfig {
    /// The range image: 360 angular steps × 524 rows, 1 mm apart (a 524 mm field, of
    /// which a head and neck fill about half: some 80,000 surface points, as in §4).
    pub grid: CylinderGrid,
    /// Samples whose surface normal is within this angle of perpendicular to the ray
    /// return no range (the laser stripe is too faint at grazing incidence).
    pub grazing_limit_deg: f64,
    /// The triangulation camera looks down at the laser stripe at this elevation; a
    /// sample hidden from it (under the chin, inside the ear) is a hole.
    pub camera_elevation_deg: f64,
    /// Standard deviation of the range noise (mm).
    pub range_noise_mm: f64,
    /// Grid triangles with an edge longer than this are not made (depth jumps).
    pub max_edge_mm: f64,
}

impl Default for ScannerConfig {
    fn default() -> Self {
        ScannerConfig {
            grid: CylinderGrid { columns: 360, rows: 524, top_y: 0.0, row_pitch: 1.0 },
            grazing_limit_deg: 80.0,
            camera_elevation_deg: 15.0,
            range_noise_mm: 0.1,
            max_edge_mm: 6.0,
        }
    }
}

pub struct Scan {
    pub mesh: Mesh,
    pub texture: RgbImage,
    /// Grid cell (row, column) of each scan vertex.
    pub cells: Vec<(u32, u32)>,
}

impl ScannerConfig {
    /// The outermost true-surface point of every cell of the range image.
    pub fn cast(&self, surface: &Mesh) -> Vec<Option<Hit>> {
        self.grid.cast(surface)
    }

    /// Removes the samples a real scanner would not return: grazing incidence and
    /// samples hidden from the camera above the laser by a part of the head above them.
    pub fn drop_unseen(&self, grid: &mut [Option<Hit>], surface: &Mesh, normals: &[Vector3<f64>]) {
        let cos_limit = self.grazing_limit_deg.to_radians().cos();
        let cot_elevation = 1.0 / self.camera_elevation_deg.to_radians().tan();
        for col in 0..self.grid.columns {
            let (s, c) = self.grid.theta(col).sin_cos();
            let outward = Vector3::new(s, 0.0, c);
            // Seen from the camera if no sample above lies on or beyond the sight line
            // r = r_i + (y - y_i) * cot(elevation); track max over rows of r - y*cot.
            let mut horizon = f64::NEG_INFINITY;
            for row in 0..self.grid.rows {
                let cell = &mut grid[row * self.grid.columns + col];
                let Some(hit) = *cell else { continue };
                let y = self.grid.row_y(row);
                let key = hit.radius - y * cot_elevation;
                let hidden = horizon > key + 0.5;
                horizon = horizon.max(key);
                let [i, j, k] = surface.triangles[hit.triangle as usize].map(|v| v as usize);
                let [u, v, w] = hit.barycentric;
                let n = normals[i] * u + normals[j] * v + normals[k] * w;
                let facing = n.dot(&outward) / n.norm().max(1e-12);
                if hidden || facing < cos_limit {
                    *cell = None;
                }
            }
        }
    }

    /// Turns the surviving samples into the scan: noisy points, grid triangles, and the
    /// per-vertex texture coordinates into the colour image; `color` paints each hit.
    pub fn assemble(&self, grid: &[Option<Hit>], rng: &mut impl Rng, color: impl Fn(&Hit) -> [u8; 3]) -> Scan {
        let (cols, rows) = (self.grid.columns, self.grid.rows);
        let noise = Normal::new(0.0, self.range_noise_mm.max(1e-12)).expect("finite sigma");
        let mut index = vec![u32::MAX; cols * rows];
        let mut positions = Vec::new();
        let mut uvs = Vec::new();
        let mut cells = Vec::new();
        let mut texture = RgbImage::new(cols as u32, rows as u32);
        for row in 0..rows {
            for col in 0..cols {
                let Some(hit) = grid[row * cols + col] else { continue };
                let (s, c) = self.grid.theta(col).sin_cos();
                let r = hit.radius + noise.sample(rng);
                index[row * cols + col] = positions.len() as u32;
                positions.push(Point3::new(r * s, self.grid.row_y(row), r * c));
                uvs.push([(col as f32 + 0.5) / cols as f32, (row as f32 + 0.5) / rows as f32]);
                cells.push((row as u32, col as u32));
                texture.put_pixel(col as u32, row as u32, image::Rgb(color(&hit)));
            }
        }
        let max_edge2 = self.max_edge_mm * self.max_edge_mm;
        let mut triangles = Vec::new();
        let short = |a: u32, b: u32| (positions[a as usize] - positions[b as usize]).norm_squared() <= max_edge2;
        for row in 0..rows - 1 {
            for col in 0..cols {
                let next = (col + 1) % cols;
                let q = [
                    index[row * cols + col],
                    index[row * cols + next],
                    index[(row + 1) * cols + col],
                    index[(row + 1) * cols + next],
                ];
                // Outward-facing winding: columns run counter-clockwise seen from above
                // (increasing angle), rows run downwards.
                for tri in [[q[0], q[2], q[1]], [q[1], q[2], q[3]]] {
                    if tri.iter().all(|&v| v != u32::MAX)
                        && short(tri[0], tri[1])
                        && short(tri[1], tri[2])
                        && short(tri[2], tri[0])
                    {
                        triangles.push(tri);
                    }
                }
            }
        }
        let mut mesh = Mesh::new(positions, triangles);
        mesh.uvs = Some(uvs);
        Scan { mesh, texture, cells }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_scan_has_uvs_and_noise_of_the_configured_size() {
        let cfg = ScannerConfig {
            grid: CylinderGrid { columns: 120, rows: 30, top_y: 15.0, row_pitch: 1.0 },
            ..Default::default()
        };
        let mesh = crate::cylinder::tests::prism(50.0, 20.0, 720);
        let grid = cfg.cast(&mesh);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let scan = cfg.assemble(&grid, &mut rng, |_| [1, 2, 3]);
        assert_eq!(scan.mesh.vertex_count(), 120 * 30);
        assert_eq!(scan.mesh.triangle_count(), 2 * 120 * 29);
        let radii: Vec<f64> = scan.mesh.positions.iter().map(|p| (p.x * p.x + p.z * p.z).sqrt() - 50.0).collect();
        let rms = (radii.iter().map(|d| d * d).sum::<f64>() / radii.len() as f64).sqrt();
        assert!((0.07..0.14).contains(&rms), "rms noise {rms}");
        assert_eq!(scan.texture.get_pixel(5, 5).0, [1, 2, 3]);
        let normals = scan.mesh.vertex_normals();
        let outward = scan.mesh.positions.iter().zip(&normals).filter(|(p, n)| p.coords.dot(n) > 0.0).count();
        assert!(outward > scan.mesh.vertex_count() * 9 / 10, "grid triangles must face outwards");
    }

    use rand::SeedableRng;
}
