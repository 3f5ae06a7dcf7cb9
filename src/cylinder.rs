//! The cylindrical projection shared by the simulated scanner (a Cyberware range image)
//! and the cylindrical texture (paper §7, eq. 9: u = atan2(x, z), v = y): a grid of
//! (angle, height) cells, each seeing the outermost surface point on its horizontal ray.

use nalgebra::{Point3, Vector3};

use crate::mesh::Mesh;

/// A cylindrical grid around the Y axis. Column j looks from the angle
/// θ_j = −π + (j + ½)·2π/columns (θ = atan2(x, z), so θ = 0 is the front and the seam is
/// at the back); row i is at height `top_y − (i + ½)·row_pitch`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CylinderGrid {
    pub columns: usize,
    pub rows: usize,
    pub top_y: f64,
    pub row_pitch: f64,
}

/// Where a cell's ray met the surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub triangle: u32,
    pub barycentric: [f64; 3],
    /// Distance from the axis (mm).
    pub radius: f64,
}

impl CylinderGrid {
    pub fn theta(&self, column: usize) -> f64 {
        -std::f64::consts::PI + (column as f64 + 0.5) * std::f64::consts::TAU / self.columns as f64
    }

    pub fn row_y(&self, row: usize) -> f64 {
        self.top_y - (row as f64 + 0.5) * self.row_pitch
    }

    /// Texture coordinates (u right, v down, both in [0, 1]) of a point, eq. 9.
    pub fn uv(&self, p: &Point3<f64>) -> [f64; 2] {
        let u = (p.x.atan2(p.z) + std::f64::consts::PI) / std::f64::consts::TAU;
        let v = (self.top_y - p.y) / (self.rows as f64 * self.row_pitch);
        [u, v]
    }

    /// Casts every cell's ray against `surface` and keeps the outermost hit, which is
    /// what a ray coming from outside meets first. Triangles are rasterized into the
    /// grid by their corner bounds, which is exact: a triangle that does not surround the
    /// axis spans exactly the angles of its corners, and its heights are linear.
    pub fn cast(&self, surface: &Mesh) -> Vec<Option<Hit>> {
        let (cols, rows) = (self.columns, self.rows);
        let sin_cos: Vec<(f64, f64)> = (0..cols).map(|j| self.theta(j).sin_cos()).collect();
        let mut grid: Vec<Option<Hit>> = vec![None; cols * rows];
        let step = std::f64::consts::TAU / cols as f64;
        for (t, tri) in surface.triangles.iter().enumerate() {
            let [a, b, c] = tri.map(|i| surface.positions[i as usize]);
            let ymax = a.y.max(b.y).max(c.y);
            let ymin = a.y.min(b.y).min(c.y);
            let row_lo = ((self.top_y - ymax) / self.row_pitch - 0.5).ceil().max(0.0) as isize;
            let row_hi = ((self.top_y - ymin) / self.row_pitch - 0.5).floor().min(rows as f64 - 1.0) as isize;
            if row_hi < row_lo {
                continue;
            }
            let columns = angular_span(&[a, b, c], step, cols);
            for row in row_lo as usize..=row_hi as usize {
                let y = self.row_y(row);
                for &col in &columns {
                    let (s, co) = sin_cos[col];
                    if let Some((radius, barycentric)) = intersect_radial(&a, &b, &c, s, co, y) {
                        let cell = &mut grid[row * cols + col];
                        if cell.is_none_or(|h| radius > h.radius) {
                            *cell = Some(Hit { triangle: t as u32, barycentric, radius });
                        }
                    }
                }
            }
        }
        grid
    }
}

/// The columns whose ray angle falls inside the triangle's angular span (wrapping at the
/// back seam); all columns when the triangle surrounds the axis (the crown).
fn angular_span(corners: &[Point3<f64>; 3], step: f64, cols: usize) -> Vec<usize> {
    let pi = std::f64::consts::PI;
    let mut angles: Vec<f64> = corners.iter().map(|p| p.x.atan2(p.z)).collect();
    angles.sort_by(f64::total_cmp);
    // The covered arc is the complement of the largest gap between corner angles.
    let gaps = [angles[1] - angles[0], angles[2] - angles[1], angles[0] + std::f64::consts::TAU - angles[2]];
    let (largest, gap) =
        gaps.iter().enumerate().fold((0, f64::MIN), |acc, (i, &g)| if g > acc.1 { (i, g) } else { acc });
    if gap < pi {
        return (0..cols).collect();
    }
    let (start, end) = match largest {
        0 => (angles[1], angles[0] + std::f64::consts::TAU),
        1 => (angles[2], angles[1] + std::f64::consts::TAU),
        _ => (angles[0], angles[2]),
    };
    // Column j's angle is −π + (j + ½)·step.
    let lo = ((start + pi) / step - 0.5).ceil() as isize;
    let hi = ((end + pi) / step - 0.5).floor() as isize;
    (lo..=hi).map(|j| j.rem_euclid(cols as isize) as usize).collect()
}

/// Intersection of the horizontal ray at height `y` along angle (sin, cos) with triangle
/// (a, b, c): the hit's distance from the axis and its barycentric coordinates.
fn intersect_radial(
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
    sin: f64,
    cos: f64,
    y: f64,
) -> Option<(f64, [f64; 3])> {
    // Möller–Trumbore with the origin on the axis and the direction outwards, so the
    // ray parameter is the radius itself (hits behind the axis have t < 0).
    let origin = Point3::new(0.0, y, 0.0);
    let dir = Vector3::new(sin, 0.0, cos);
    let e1 = b - a;
    let e2 = c - a;
    let p = dir.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - a;
    let u = s.dot(&p) * inv;
    if !(-1e-9..=1.0 + 1e-9).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = dir.dot(&q) * inv;
    if v < -1e-9 || u + v > 1.0 + 1e-9 {
        return None;
    }
    let t = e2.dot(&q) * inv;
    (t > 0.0).then_some((t, [1.0 - u - v, u, v]))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A prism around the axis: radius `r`, from y = −h to h.
    pub(crate) fn prism(r: f64, h: f64, sides: usize) -> Mesh {
        let mut positions = Vec::new();
        for k in 0..sides {
            let a = k as f64 / sides as f64 * std::f64::consts::TAU;
            positions.push(Point3::new(r * a.sin(), h, r * a.cos()));
            positions.push(Point3::new(r * a.sin(), -h, r * a.cos()));
        }
        let mut triangles = Vec::new();
        for k in 0..sides as u32 {
            let n = (k + 1) % sides as u32;
            triangles.push([2 * k, 2 * k + 1, 2 * n]);
            triangles.push([2 * n, 2 * k + 1, 2 * n + 1]);
        }
        Mesh::new(positions, triangles)
    }

    #[test]
    fn every_ray_hits_a_surrounding_prism_at_its_radius() {
        let grid = CylinderGrid { columns: 90, rows: 20, top_y: 10.0, row_pitch: 1.0 };
        let hits = grid.cast(&prism(50.0, 20.0, 720));
        assert!(hits.iter().all(|h| h.is_some()));
        assert!(hits.iter().flatten().all(|h| (h.radius - 50.0).abs() < 0.01));
    }

    #[test]
    fn the_outermost_of_two_surfaces_is_kept() {
        let grid = CylinderGrid { columns: 36, rows: 4, top_y: 2.0, row_pitch: 1.0 };
        let mut outer = prism(60.0, 5.0, 360);
        let inner = prism(40.0, 5.0, 360);
        let offset = outer.positions.len() as u32;
        outer.positions.extend(inner.positions);
        outer.triangles.extend(inner.triangles.iter().map(|t| t.map(|i| i + offset)));
        assert!(grid.cast(&outer).iter().flatten().all(|h| (h.radius - 60.0).abs() < 0.1));
    }

    #[test]
    fn seam_straddling_triangles_are_rasterized_on_both_sides() {
        let back = |a: f64| Point3::new(50.0 * a.sin(), 0.0, 50.0 * a.cos());
        let pi = std::f64::consts::PI;
        let span = angular_span(&[back(pi - 0.02), back(-pi + 0.02), back(pi)], std::f64::consts::TAU / 360.0, 360);
        assert!(span.contains(&0) && span.contains(&359) && span.len() <= 4, "{span:?}");
    }

    #[test]
    fn uv_of_a_cell_centre_is_the_cell_centre() {
        let grid = CylinderGrid { columns: 800, rows: 505, top_y: 100.0, row_pitch: 0.4 };
        let (row, col) = (200, 123);
        let (s, c) = grid.theta(col).sin_cos();
        let [u, v] = grid.uv(&Point3::new(80.0 * s, grid.row_y(row), 80.0 * c));
        assert!((u * 800.0 - 123.5).abs() < 1e-9 && (v * 505.0 - 200.5).abs() < 1e-9);
    }
}
