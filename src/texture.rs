//! Cylindrical full-head textures (paper §7, eq. 9): every subject's colour resampled
//! into one 800 × 505 image parameterized by the undeformed generic head, so that pixel
//! (u, v) shows the same skin point on every subject and textures can be averaged, put
//! through PCA and blended region by region.

use image::RgbImage;
use nalgebra::Point3;

use crate::cylinder::{CylinderGrid, Hit};
use crate::mesh::{Hierarchy, Mesh};

pub const WIDTH: usize = 800;
pub const HEIGHT: usize = 505;
/// Room above the crown and below the neck so no vertex sits on the image's edge.
const MARGIN_MM: f64 = 4.0;

/// Which level-2 triangle (and where in it) each texture pixel shows, found once on the
/// undeformed generic head by the outermost-surface cylindrical projection.
pub struct CylindricalMap {
    pub grid: CylinderGrid,
    pub level: usize,
    pixels: Vec<Option<Hit>>,
    /// Eq. 9 texture coordinates of each vertex of the flat level-`level` generic mesh.
    pub vertex_uvs: Vec<[f64; 2]>,
}

impl CylindricalMap {
    pub fn new(generic: &Mesh, hierarchy: &Hierarchy, level: usize) -> CylindricalMap {
        let positions = hierarchy.midpoints(&generic.positions, level);
        let flat = Mesh::new(positions, hierarchy.triangles[level].clone());
        let (lo, hi) = flat.bounding_box().unwrap_or((Point3::origin(), Point3::origin()));
        let height = hi.y - lo.y + 2.0 * MARGIN_MM;
        let grid =
            CylinderGrid { columns: WIDTH, rows: HEIGHT, top_y: hi.y + MARGIN_MM, row_pitch: height / HEIGHT as f64 };
        let pixels = grid.cast(&flat);
        let vertex_uvs = flat.positions.iter().map(|p| grid.uv(p)).collect();
        CylindricalMap { grid, level, pixels, vertex_uvs }
    }

    /// Pixels that show the head.
    pub fn covered(&self) -> impl Iterator<Item = usize> + '_ {
        self.pixels.iter().enumerate().filter(|(_, h)| h.is_some()).map(|(i, _)| i)
    }

    /// Completes a subject's texture where its scan showed nothing: a pixel of the head
    /// that is black (the colour `resample` leaves beyond a scan's reach, as the scanner
    /// leaves it where it saw nothing) is interpolated along its row, round the back,
    /// between the subject's own nearest coloured pixels on either side (`bridge_rows`).
    /// A face-only scan leaves the back of the head black, which would otherwise darken
    /// the mean texture and every head made from it; filled from its own colours, its cap
    /// and skin go on round the back. Returns the completed copy and how many pixels were
    /// filled, or `None` when there is nothing to fill: a whole-head fit has no black
    /// pixel on the head (and a texture with no colour on the head at all stays as it is).
    pub fn fill_unscanned(&self, texture: &RgbImage) -> Option<(RgbImage, usize)> {
        let unscanned = |p: usize| texture.as_raw()[3 * p..3 * p + 3] == [0, 0, 0];
        let gaps: Vec<usize> = self.covered().filter(|&p| unscanned(p)).collect();
        if gaps.is_empty() {
            return None;
        }
        let mut colors: Vec<Option<[f64; 3]>> = (0..WIDTH * HEIGHT)
            .map(|p| {
                (self.pixels[p].is_some() && !unscanned(p)).then(|| {
                    let rgb = &texture.as_raw()[3 * p..3 * p + 3];
                    [rgb[0] as f64, rgb[1] as f64, rgb[2] as f64]
                })
            })
            .collect();
        bridge_rows(&mut colors, &self.pixels);
        fill_holes(&mut colors, &self.pixels, usize::MAX);
        let mut completed = texture.clone();
        let mut filled = 0;
        for &p in &gaps {
            if let Some(c) = colors[p] {
                completed.as_mut()[3 * p..3 * p + 3].copy_from_slice(&c.map(|v| v.round().clamp(0.0, 255.0) as u8));
                filled += 1;
            }
        }
        (filled > 0).then_some((completed, filled))
    }

    pub fn hit(&self, pixel: usize) -> Option<&Hit> {
        self.pixels[pixel].as_ref()
    }

    /// The cylindrical texture of a fitted subject: each covered pixel takes the scan
    /// colour at its point of the fitted level-`level` mesh, through that mesh's scan
    /// texture coordinates (`None` where a vertex found no scan surface). Pixels with no
    /// data are filled from their neighbours so no hole shows black.
    ///
    /// A triangle's corners interpolate their coordinates only when they lie in one chart
    /// of the scan's texture atlas (`scan_charts`, per vertex); across a seam the blend
    /// would point between the charts, at an unrelated part of the image. Such a pixel
    /// asks `across_charts` (with the triangle and the pixel's barycentric coordinates)
    /// for the coordinates of its own point on the scan.
    pub fn resample(
        &self,
        triangles: &[[u32; 3]],
        scan_uvs: &[Option<[f64; 2]>],
        scan_charts: &[Option<u32>],
        scan_texture: &RgbImage,
        across_charts: impl Fn(u32, [f64; 3]) -> Option<[f64; 2]>,
    ) -> RgbImage {
        let mut colors: Vec<Option<[f64; 3]>> = vec![None; WIDTH * HEIGHT];
        for (pixel, hit) in self.pixels.iter().enumerate() {
            let Some(hit) = hit else { continue };
            let tri = triangles[hit.triangle as usize];
            let mut charts = tri.iter().filter_map(|&v| scan_charts[v as usize]);
            let first = charts.next();
            if charts.any(|c| Some(c) != first) {
                colors[pixel] = across_charts(hit.triangle, hit.barycentric)
                    .and_then(|[u, v]| sample(scan_texture, u.rem_euclid(1.0), v));
                continue;
            }
            let corners: Vec<([f64; 2], f64)> =
                tri.iter().zip(hit.barycentric).filter_map(|(&v, w)| scan_uvs[v as usize].map(|uv| (uv, w))).collect();
            let total: f64 = corners.iter().map(|c| c.1).sum();
            if corners.is_empty() || total <= 1e-9 {
                continue;
            }
            let lo = corners.iter().map(|c| c.0[0]).fold(f64::MAX, f64::min);
            let hi = corners.iter().map(|c| c.0[0]).fold(f64::MIN, f64::max);
            let wrap = hi - lo > 0.5;
            let (mut u, mut v) = (0.0, 0.0);
            for ([cu, cv], w) in &corners {
                u += if wrap && *cu < 0.5 { cu + 1.0 } else { *cu } * w / total;
                v += cv * w / total;
            }
            colors[pixel] = sample(scan_texture, u.rem_euclid(1.0), v);
        }
        fill_holes(&mut colors, &self.pixels, SCAN_HOLE_ROUNDS);
        RgbImage::from_fn(WIDTH as u32, HEIGHT as u32, |x, y| {
            let c = colors[y as usize * WIDTH + x as usize].unwrap_or([0.0; 3]);
            image::Rgb(c.map(|v| v.round().clamp(0.0, 255.0) as u8))
        })
    }
}

/// Bilinear sample of a scan image, wrapping in u (the image is cylindrical) and
/// ignoring texels the scanner left black (no range, no colour).
fn sample(img: &RgbImage, u: f64, v: f64) -> Option<[f64; 3]> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let x = u * w as f64 - 0.5;
    let y = v * h as f64 - 0.5;
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let mut acc = [0.0; 3];
    let mut total = 0.0;
    for (dx, dy, wgt) in
        [(0, 0, (1.0 - fx) * (1.0 - fy)), (1, 0, fx * (1.0 - fy)), (0, 1, (1.0 - fx) * fy), (1, 1, fx * fy)]
    {
        let yy = (y0 + dy).clamp(0, h - 1);
        let xx = (x0 + dx).rem_euclid(w);
        let p = img.get_pixel(xx as u32, yy as u32).0;
        if p == [0, 0, 0] || wgt <= 0.0 {
            continue;
        }
        for c in 0..3 {
            acc[c] += p[c] as f64 * wgt;
        }
        total += wgt;
    }
    (total > 1e-9).then(|| acc.map(|a| a / total))
}

/// Fills each row's runs of covered pixels without colour by linear interpolation
/// between the coloured pixels at the run's two ends, wrapping round the cylinder: the
/// back of a face-only scan's head then shades smoothly from one side's colour to the
/// other's. (Growing both sides inwards, as `fill_holes` does, leaves a
/// hard line where they meet.) Rows with no coloured pixel are left as they are.
fn bridge_rows(colors: &mut [Option<[f64; 3]>], covered: &[Option<Hit>]) {
    for row in 0..HEIGHT {
        let at = |x: usize| row * WIDTH + x % WIDTH;
        let known: Vec<usize> = (0..WIDTH).filter(|&x| colors[at(x)].is_some()).collect();
        for (k, &from) in known.iter().enumerate() {
            let to = if k + 1 < known.len() { known[k + 1] } else { known[0] + WIDTH };
            let (a, b) = (colors[at(from)].expect("known"), colors[at(to)].expect("known"));
            for x in from + 1..to {
                if covered[at(x)].is_some() && colors[at(x)].is_none() {
                    let t = (x - from) as f64 / (to - from) as f64;
                    colors[at(x)] = Some([0, 1, 2].map(|c| a[c] + (b[c] - a[c]) * t));
                }
            }
        }
    }
}

/// How far (in pixels) `resample` fills a scan's holes from their rims; a pixel farther
/// in stays black, unscanned.
const SCAN_HOLE_ROUNDS: usize = 64;

/// Fills covered pixels that got no colour by repeatedly averaging their coloured
/// neighbours (a simple diffusion inpainting over the head's own pixels), for at most
/// `rounds` rounds, or until no more can be filled.
fn fill_holes(colors: &mut [Option<[f64; 3]>], covered: &[Option<Hit>], rounds: usize) {
    for _ in 0..rounds {
        let missing: Vec<usize> = (0..colors.len()).filter(|&i| covered[i].is_some() && colors[i].is_none()).collect();
        if missing.is_empty() {
            return;
        }
        let updates: Vec<(usize, [f64; 3])> = missing
            .iter()
            .filter_map(|&i| {
                let (x, y) = ((i % WIDTH) as i64, (i / WIDTH) as i64);
                let mut acc = [0.0; 3];
                let mut n = 0.0;
                for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                    let (nx, ny) = ((x + dx).rem_euclid(WIDTH as i64), y + dy);
                    if !(0..HEIGHT as i64).contains(&ny) {
                        continue;
                    }
                    if let Some(c) = colors[ny as usize * WIDTH + nx as usize] {
                        for k in 0..3 {
                            acc[k] += c[k];
                        }
                        n += 1.0;
                    }
                }
                (n > 0.0).then(|| (i, acc.map(|a| a / n)))
            })
            .collect();
        if updates.is_empty() {
            return;
        }
        for (i, c) in updates {
            colors[i] = Some(c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_gaps_are_bridged_linearly_round_the_back() {
        let hit = Some(Hit { triangle: 0, barycentric: [1.0, 0.0, 0.0], radius: 1.0 });
        let covered = vec![hit; WIDTH * HEIGHT];
        let mut colors: Vec<Option<[f64; 3]>> = vec![None; WIDTH * HEIGHT];
        let row = 7 * WIDTH;
        colors[row + 100] = Some([0.0, 0.0, 200.0]);
        colors[row + 300] = Some([200.0, 0.0, 0.0]);
        bridge_rows(&mut colors, &covered);
        assert_eq!(colors[row + 200], Some([100.0, 0.0, 100.0]));
        // Round the back: from x = 300 on to x = 100 + WIDTH, 600 columns.
        assert_eq!(colors[row + 600], Some([100.0, 0.0, 100.0]));
        let [r, g, b] = colors[row].expect("bridged");
        assert!((r - 200.0 / 6.0).abs() < 1e-9 && g == 0.0 && (b - 1000.0 / 6.0).abs() < 1e-9, "{r} {g} {b}");
        assert!(colors[6 * WIDTH + 200].is_none(), "a row without colour stays without");
    }

    #[test]
    fn sampling_wraps_across_the_seam_and_skips_black_texels() {
        let mut img = RgbImage::from_pixel(4, 2, image::Rgb([100, 100, 100]));
        img.put_pixel(0, 0, image::Rgb([200, 0, 0]));
        img.put_pixel(3, 0, image::Rgb([0, 0, 200]));
        img.put_pixel(1, 1, image::Rgb([0, 0, 0]));
        // Exactly between the last and the first column of row 0.
        let c = sample(&img, 1.0, 0.25).unwrap();
        assert!((c[0] - 100.0).abs() < 1e-9 && (c[2] - 100.0).abs() < 1e-9, "{c:?}");
        // At the centre of the black texel only it has weight: no colour; a little off
        // centre its coloured neighbours count, and the black one is left out.
        assert!(sample(&img, 0.375, 0.75).is_none());
        let near = sample(&img, 0.45, 0.75).unwrap();
        assert!((near[0] - 100.0).abs() < 1e-9, "{near:?}");
        let only_black = RgbImage::new(2, 2);
        assert!(sample(&only_black, 0.5, 0.5).is_none());
    }
}
