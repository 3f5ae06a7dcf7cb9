//! A small CPU software renderer for looking at faces: orthographic z-buffer
//! rasterization with two-sided Lambert shading, optional cylindrical scan texture or
//! per-vertex colours, and a contact-sheet helper for the figures in `docs/`.
//!
//! Orthographic projection is deliberate: it keeps front and profile views at the same
//! millimetre scale, so shapes can be compared across tiles, and it makes plain
//! screen-space barycentric interpolation exact (no perspective correction needed).
//!
//! World conventions (shared with the rest of the crate): +Y up, the face looks towards
//! +Z, the subject's left is +X.

use image::{Rgb, RgbImage};
use nalgebra::{Point3, Vector3};

use crate::mesh::Mesh;

/// Fraction of the view left empty on each side so silhouettes do not touch the border.
const MARGIN: f64 = 0.05;
/// Ambient term, so faces turned away from the light still show their texture.
const AMBIENT: f64 = 0.25;
/// Each view is rasterized at this many samples per pixel along each axis and
/// box-filtered down: cheap anti-aliasing of silhouettes for the contact sheets.
const SUPERSAMPLE: usize = 2;
/// Base colour when no texture is available: a light, slightly warm grey (a neutral
/// "skin" that shows shape without suggesting any particular complexion).
const SKIN: [f64; 3] = [0.80, 0.73, 0.68];

/// How to draw a view. `width` is not an option: every view is square (`height` ×
/// `height`) so tiles line up in contact sheets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    /// Height (and width) of one view in pixels.
    pub height: u32,
    /// Use the scan texture when the mesh has uvs and a texture is given.
    pub textured: bool,
    /// Colour of pixels no triangle covers.
    pub background: [u8; 3],
}

impl Default for RenderOptions {
    /// 512 px, textured, mid-grey background (neutral against both skin and error ramps).
    fn default() -> Self {
        RenderOptions { height: 512, textured: true, background: [128, 128, 128] }
    }
}

/// Front view (camera on +Z looking at -Z) and profile view (camera on +X looking at -X,
/// i.e. the subject's left side) side by side, orthographic, both framed on the same
/// bounding box so scale matches. The result is `2·height` wide and `height` tall.
///
/// Falls back to shaded skin-tone grey when `opts.textured` is off, no texture is given,
/// or the mesh has no (or mismatched) uvs: a picture is always more useful than an error.
pub fn render_front_and_profile(mesh: &Mesh, texture: Option<&RgbImage>, opts: &RenderOptions) -> RgbImage {
    let surface = Surface::choose(mesh, texture, opts.textured);
    render_pair(mesh, &surface, opts)
}

/// One view along an arbitrary direction (unit vector pointing from the object to the
/// camera), with +Y up on screen. When the direction is within ~18° of ±Y (top or bottom
/// view) +Y cannot be "up", so +Z (the nose) points up on screen instead.
///
/// Framed on the mesh's bounding box as seen from that direction.
pub fn render_view(mesh: &Mesh, texture: Option<&RgbImage>, view_dir: Vector3<f64>, opts: &RenderOptions) -> RgbImage {
    view_of(mesh, &Surface::choose(mesh, texture, opts.textured), view_dir, opts)
}

/// [`render_view`] with per-vertex colours (see [`render_front_and_profile_colored`]).
pub fn render_view_colored(mesh: &Mesh, colors: &[[u8; 3]], view_dir: Vector3<f64>, opts: &RenderOptions) -> RgbImage {
    view_of(mesh, &Surface::Vertex(colors), view_dir, opts)
}

fn view_of(mesh: &Mesh, surface: &Surface, view_dir: Vector3<f64>, opts: &RenderOptions) -> RgbImage {
    let size = opts.height.max(1);
    let cam = Camera::looking_from(view_dir);
    let Some(bbox) = finite_bbox(mesh) else {
        return RgbImage::from_pixel(size, size, Rgb(opts.background));
    };
    let framing = frame_views(&bbox, &[cam], size)[0];
    let normals = robust_vertex_normals(mesh);
    render_one(mesh, &normals, surface, &cam, &framing, size, opts.background)
}

/// Per-vertex colours instead of a texture (for error colour maps), same framing rules
/// as [`render_front_and_profile`]. The colours are still shaded so the shape stays
/// readable; vertices beyond the end of `colors` are drawn in the fallback grey.
pub fn render_front_and_profile_colored(mesh: &Mesh, colors: &[[u8; 3]], opts: &RenderOptions) -> RgbImage {
    render_pair(mesh, &Surface::Vertex(colors), opts)
}

/// Maps a scalar in [lo, hi] to a viridis-like ramp (dark purple → teal → yellow) for
/// error maps. Viridis is perceptually uniform and monotone in lightness, so equal error
/// steps look equal and the map survives greyscale printing. Values outside the range
/// are clamped; a non-finite value maps to mid grey, which the ramp never produces, so
/// missing data stands out. `lo > hi` gives the reversed ramp.
pub fn color_ramp(value: f64, lo: f64, hi: f64) -> [u8; 3] {
    // Viridis sampled at i/8.
    const STOPS: [[f64; 3]; 9] = [
        [68.0, 1.0, 84.0],
        [71.0, 44.0, 122.0],
        [59.0, 81.0, 139.0],
        [44.0, 113.0, 142.0],
        [33.0, 144.0, 141.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];
    if !value.is_finite() {
        return [128, 128, 128];
    }
    let span = hi - lo;
    let t = if span.is_finite() && span.abs() > f64::MIN_POSITIVE {
        ((value - lo) / span).clamp(0.0, 1.0)
    } else if value > lo {
        1.0
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + (b[c] - a[c]) * f).round().clamp(0.0, 255.0) as u8)
}

/// Lays out tiles in a grid of `columns` columns (row-major) with a `gap`-pixel border
/// of `background` between cells and around the sheet. Every cell has the size of the
/// largest tile, and smaller tiles are centred in their cell, so mixed sizes still line
/// up. No tiles gives a 1×1 background image (a zero-sized image cannot be saved).
pub fn contact_sheet(tiles: &[RgbImage], columns: usize, gap: u32, background: [u8; 3]) -> RgbImage {
    if tiles.is_empty() {
        return RgbImage::from_pixel(1, 1, Rgb(background));
    }
    let cols = columns.clamp(1, tiles.len());
    let rows = tiles.len().div_ceil(cols);
    let cell_w = tiles.iter().map(|t| t.width()).max().unwrap_or(0);
    let cell_h = tiles.iter().map(|t| t.height()).max().unwrap_or(0);
    let width = cols as u32 * cell_w + (cols as u32 + 1) * gap;
    let height = rows as u32 * cell_h + (rows as u32 + 1) * gap;
    let mut sheet = RgbImage::from_pixel(width.max(1), height.max(1), Rgb(background));
    for (k, tile) in tiles.iter().enumerate() {
        let (col, row) = ((k % cols) as u32, (k / cols) as u32);
        let x0 = gap + col * (cell_w + gap) + (cell_w - tile.width()) / 2;
        let y0 = gap + row * (cell_h + gap) + (cell_h - tile.height()) / 2;
        image::imageops::replace(&mut sheet, tile, x0 as i64, y0 as i64);
    }
    sheet
}

/// What colours the surface before shading.
enum Surface<'a> {
    Skin,
    Texture { image: &'a RgbImage, uvs: &'a [[f32; 2]] },
    Vertex(&'a [[u8; 3]]),
}

impl<'a> Surface<'a> {
    /// Texture only if everything it needs is present and consistent; otherwise skin.
    fn choose(mesh: &'a Mesh, texture: Option<&'a RgbImage>, textured: bool) -> Surface<'a> {
        match (textured, texture, mesh.uvs.as_deref()) {
            (true, Some(image), Some(uvs))
                if uvs.len() == mesh.positions.len() && image.width() > 0 && image.height() > 0 =>
            {
                Surface::Texture { image, uvs }
            }
            _ => Surface::Skin,
        }
    }
}

/// An orthographic camera: screen axes `right`/`up` and `dir` (object → camera), which
/// is also the depth axis (larger = nearer).
#[derive(Debug, Clone, Copy)]
struct Camera {
    right: Vector3<f64>,
    up: Vector3<f64>,
    dir: Vector3<f64>,
}

impl Camera {
    fn looking_from(dir: Vector3<f64>) -> Camera {
        let d = match dir.try_normalize(1e-12) {
            Some(d) if d.iter().all(|c| c.is_finite()) => d,
            _ => Vector3::z(),
        };
        let up_hint = if d.y.abs() < 0.95 { Vector3::y() } else { Vector3::z() };
        let forward = -d;
        let right = forward.cross(&up_hint).normalize();
        let up = right.cross(&forward);
        Camera { right, up, dir: d }
    }

    /// Light from the camera, a little above and to the viewer's left: frontal enough to
    /// light everything the camera sees, oblique enough to model the relief.
    fn light(&self) -> Vector3<f64> {
        (self.dir + 0.35 * self.up - 0.35 * self.right).normalize()
    }
}

/// Where a view's world-space centre lands (the image centre) and pixels per millimetre.
#[derive(Debug, Clone, Copy)]
struct Framing {
    cx: f64,
    cy: f64,
    scale: f64,
}

/// Bounding box over finite vertices only, so one NaN vertex cannot wreck the framing.
fn finite_bbox(mesh: &Mesh) -> Option<(Point3<f64>, Point3<f64>)> {
    let mut it = mesh.positions.iter().filter(|p| p.coords.iter().all(|c| c.is_finite()));
    let first = *it.next()?;
    Some(it.fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))))
}

/// One common scale for all `cams` (the largest projected box extent fills the view
/// minus the margins), each view centred on its own projected box.
fn frame_views(bbox: &(Point3<f64>, Point3<f64>), cams: &[Camera], size: u32) -> Vec<Framing> {
    let (lo, hi) = bbox;
    let corners: Vec<Vector3<f64>> = (0..8)
        .map(|k| {
            Vector3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            )
        })
        .collect();
    let ranges: Vec<[f64; 4]> = cams
        .iter()
        .map(|cam| {
            corners.iter().fold([f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY], |r, c| {
                let (x, y) = (c.dot(&cam.right), c.dot(&cam.up));
                [r[0].min(x), r[1].max(x), r[2].min(y), r[3].max(y)]
            })
        })
        .collect();
    let extent = ranges.iter().map(|r| (r[1] - r[0]).max(r[3] - r[2])).fold(0.0, f64::max);
    let usable = size as f64 * (1.0 - 2.0 * MARGIN);
    let scale = if extent.is_finite() && extent > 1e-12 { usable / extent } else { 1.0 };
    ranges.iter().map(|r| Framing { cx: 0.5 * (r[0] + r[1]), cy: 0.5 * (r[2] + r[3]), scale }).collect()
}

/// Area-weighted vertex normals like [`Mesh::vertex_normals`], but skipping triangles
/// with out-of-range indices or non-finite corners: the renderer is a debugging tool and
/// must draw whatever it is given rather than panic.
fn robust_vertex_normals(mesh: &Mesh) -> Vec<Vector3<f64>> {
    let n = mesh.positions.len();
    let mut normals = vec![Vector3::zeros(); n];
    for tri in &mesh.triangles {
        if tri.iter().any(|&i| i as usize >= n) {
            continue;
        }
        let [a, b, c] = tri.map(|i| mesh.positions[i as usize]);
        let fnrm = (b - a).cross(&(c - a));
        if fnrm.iter().all(|c| c.is_finite()) {
            for &i in tri {
                normals[i as usize] += fnrm;
            }
        }
    }
    for v in &mut normals {
        let len = v.norm();
        *v = if len > 0.0 && len.is_finite() { *v / len } else { Vector3::zeros() };
    }
    normals
}

fn render_pair(mesh: &Mesh, surface: &Surface, opts: &RenderOptions) -> RgbImage {
    let size = opts.height.max(1);
    let mut out = RgbImage::from_pixel(2 * size, size, Rgb(opts.background));
    let Some(bbox) = finite_bbox(mesh) else {
        return out;
    };
    let front = Camera::looking_from(Vector3::z());
    let profile = Camera::looking_from(Vector3::x());
    let framing = frame_views(&bbox, &[front, profile], size);
    let normals = robust_vertex_normals(mesh);
    let (a, b) = rayon::join(
        || render_one(mesh, &normals, surface, &front, &framing[0], size, opts.background),
        || render_one(mesh, &normals, surface, &profile, &framing[1], size, opts.background),
    );
    image::imageops::replace(&mut out, &a, 0, 0);
    image::imageops::replace(&mut out, &b, size as i64, 0);
    out
}

/// Rasterizes one square view at `SUPERSAMPLE`× resolution and box-filters it down.
fn render_one(
    mesh: &Mesh,
    normals: &[Vector3<f64>],
    surface: &Surface,
    cam: &Camera,
    framing: &Framing,
    size: u32,
    background: [u8; 3],
) -> RgbImage {
    let n = size as usize * SUPERSAMPLE;
    let s = framing.scale * SUPERSAMPLE as f64;
    let half = n as f64 / 2.0;
    // Screen x to the right, screen y down (image rows), z = depth towards the camera.
    let proj: Vec<[f64; 3]> = mesh
        .positions
        .iter()
        .map(|p| {
            let v = p.coords;
            [(v.dot(&cam.right) - framing.cx) * s + half, half - (v.dot(&cam.up) - framing.cy) * s, v.dot(&cam.dir)]
        })
        .collect();
    let light = cam.light();
    let mut depth = vec![f64::NEG_INFINITY; n * n];
    let mut color = vec![[background[0] as f32, background[1] as f32, background[2] as f32]; n * n];

    for tri in &mesh.triangles {
        let idx = tri.map(|i| i as usize);
        if idx.iter().any(|&i| i >= proj.len()) {
            continue;
        }
        let [p0, p1, p2] = idx.map(|i| proj[i]);
        if !p0.iter().chain(&p1).chain(&p2).all(|c| c.is_finite()) {
            continue;
        }
        let area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p1[1] - p0[1]) * (p2[0] - p0[0]);
        // Edge-on or degenerate: covers no pixel centre in a meaningful way.
        if area.abs() < 1e-9 {
            continue;
        }
        let inv_area = 1.0 / area;
        let x_min = p0[0].min(p1[0]).min(p2[0]).floor().max(0.0);
        let x_max = p0[0].max(p1[0]).max(p2[0]).ceil().min(n as f64 - 1.0);
        let y_min = p0[1].min(p1[1]).min(p2[1]).floor().max(0.0);
        let y_max = p0[1].max(p1[1]).max(p2[1]).ceil().min(n as f64 - 1.0);
        if x_min > x_max || y_min > y_max {
            continue;
        }

        // Two-sided lighting: if the triangle's front face points away from the camera
        // (an open scan seen from behind, or a hole), shade its back side instead.
        let [a, b, c] = idx.map(|i| mesh.positions[i]);
        let face = (b - a).cross(&(c - a)).try_normalize(0.0).unwrap_or(cam.dir);
        let flip = if face.dot(&cam.dir) < 0.0 { -1.0 } else { 1.0 };
        let face = face * flip;
        let vn = idx.map(|i| if normals[i] == Vector3::zeros() { face } else { normals[i] * flip });

        let base = TriangleColor::new(surface, idx);

        for y in y_min as usize..=y_max as usize {
            let py = y as f64 + 0.5;
            for x in x_min as usize..=x_max as usize {
                let px = x as f64 + 0.5;
                let w0 = ((p1[0] - px) * (p2[1] - py) - (p1[1] - py) * (p2[0] - px)) * inv_area;
                let w1 = ((p2[0] - px) * (p0[1] - py) - (p2[1] - py) * (p0[0] - px)) * inv_area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * p0[2] + w1 * p1[2] + w2 * p2[2];
                let k = y * n + x;
                if z <= depth[k] {
                    continue;
                }
                depth[k] = z;
                let nrm = (vn[0] * w0 + vn[1] * w1 + vn[2] * w2).try_normalize(1e-12).unwrap_or(face);
                let shade = (AMBIENT + (1.0 - AMBIENT) * nrm.dot(&light).max(0.0)).min(1.0);
                let rgb = base.at([w0, w1, w2]);
                color[k] = [0, 1, 2].map(|ch| (rgb[ch] * shade * 255.0) as f32);
            }
        }
    }

    // Box-filter down to the output size.
    let norm = 1.0 / (SUPERSAMPLE * SUPERSAMPLE) as f32;
    RgbImage::from_fn(size, size, |x, y| {
        let mut acc = [0.0f32; 3];
        for dy in 0..SUPERSAMPLE {
            let row = (y as usize * SUPERSAMPLE + dy) * n;
            for dx in 0..SUPERSAMPLE {
                let c = color[row + x as usize * SUPERSAMPLE + dx];
                for ch in 0..3 {
                    acc[ch] += c[ch];
                }
            }
        }
        Rgb(acc.map(|v| (v * norm).round().clamp(0.0, 255.0) as u8))
    })
}

/// A triangle's unshaded colour source, prepared once per triangle (seam fix included).
enum TriangleColor<'a> {
    Flat([f64; 3]),
    Texture { image: &'a RgbImage, uv: [[f64; 2]; 3] },
    Vertex([[f64; 3]; 3]),
}

impl<'a> TriangleColor<'a> {
    fn new(surface: &Surface<'a>, idx: [usize; 3]) -> TriangleColor<'a> {
        match *surface {
            Surface::Skin => TriangleColor::Flat(SKIN),
            Surface::Texture { image, uvs } => {
                let mut uv = idx.map(|i| {
                    let [u, v] = uvs[i];
                    let f = |t: f32| if t.is_finite() { t as f64 } else { 0.0 };
                    [f(u), f(v)]
                });
                // A scan texture is cylindrical and u wraps. A triangle spanning more than
                // half the texture in u really straddles the seam: move its low-u corners
                // up by one so it interpolates the short way (lookup wraps u again).
                let u_max = uv.iter().map(|t| t[0]).fold(f64::NEG_INFINITY, f64::max);
                let u_min = uv.iter().map(|t| t[0]).fold(f64::INFINITY, f64::min);
                if u_max - u_min > 0.5 {
                    for t in &mut uv {
                        if t[0] < u_max - 0.5 {
                            t[0] += 1.0;
                        }
                    }
                }
                TriangleColor::Texture { image, uv }
            }
            Surface::Vertex(colors) => TriangleColor::Vertex(idx.map(|i| match colors.get(i) {
                Some(c) => c.map(|v| v as f64 / 255.0),
                None => SKIN,
            })),
        }
    }

    fn at(&self, w: [f64; 3]) -> [f64; 3] {
        match self {
            TriangleColor::Flat(c) => *c,
            TriangleColor::Vertex(c) => [0, 1, 2].map(|ch| w[0] * c[0][ch] + w[1] * c[1][ch] + w[2] * c[2][ch]),
            TriangleColor::Texture { image, uv } => {
                let u = w[0] * uv[0][0] + w[1] * uv[1][0] + w[2] * uv[2][0];
                let v = w[0] * uv[0][1] + w[1] * uv[1][1] + w[2] * uv[2][1];
                sample_bilinear(image, u, v)
            }
        }
    }
}

/// Bilinear texture lookup in [0,1] (v = 0 is the top row). u wraps (cylindrical scan
/// texture); v clamps at the poles.
fn sample_bilinear(image: &RgbImage, u: f64, v: f64) -> [f64; 3] {
    let (w, h) = (image.width() as i64, image.height() as i64);
    let x = u.rem_euclid(1.0) * w as f64 - 0.5;
    let y = v.clamp(0.0, 1.0) * h as f64 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (xi, yi) = (x0 as i64, y0 as i64);
    let xs = [xi.rem_euclid(w) as u32, (xi + 1).rem_euclid(w) as u32];
    let ys = [yi.clamp(0, h - 1) as u32, (yi + 1).clamp(0, h - 1) as u32];
    let mut out = [0.0; 3];
    for (j, wy) in [(0, 1.0 - fy), (1, fy)] {
        for (i, wx) in [(0, 1.0 - fx), (1, fx)] {
            let p = image.get_pixel(xs[i], ys[j]).0;
            for ch in 0..3 {
                out[ch] += wx * wy * p[ch] as f64 / 255.0;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const BG: [u8; 3] = [128, 128, 128];

    fn opts(height: u32) -> RenderOptions {
        RenderOptions { height, textured: true, background: BG }
    }

    /// Square of side 2 centred on `centre`, spanned by unit vectors `a` (screen right for
    /// the view it faces) and `b` (up), facing a × b. Corners: top-left, top-right,
    /// bottom-left, bottom-right, with matching uvs (v = 0 at the top).
    fn quad(centre: Vector3<f64>, a: Vector3<f64>, b: Vector3<f64>) -> Mesh {
        let p = |sa: f64, sb: f64| Point3::from(centre + a * sa + b * sb);
        let mut m = Mesh::new(vec![p(-1.0, 1.0), p(1.0, 1.0), p(-1.0, -1.0), p(1.0, -1.0)], vec![[2, 3, 1], [2, 1, 0]]);
        m.uvs = Some(vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]);
        m
    }

    /// The quad facing +Z at z = 0, split into `k`×`k` cells so that no triangle spans
    /// more than half the texture in u (a wider one would count as straddling the seam).
    fn grid_facing_z(k: usize) -> Mesh {
        let mut positions = Vec::new();
        let mut uvs = Vec::new();
        for j in 0..=k {
            for i in 0..=k {
                let (u, v) = (i as f64 / k as f64, j as f64 / k as f64);
                positions.push(Point3::new(2.0 * u - 1.0, 1.0 - 2.0 * v, 0.0));
                uvs.push([u as f32, v as f32]);
            }
        }
        let id = |i: usize, j: usize| (j * (k + 1) + i) as u32;
        let mut triangles = Vec::new();
        for j in 0..k {
            for i in 0..k {
                triangles.push([id(i, j + 1), id(i + 1, j + 1), id(i + 1, j)]);
                triangles.push([id(i, j + 1), id(i + 1, j), id(i, j)]);
            }
        }
        Mesh { positions, triangles, uvs: Some(uvs) }
    }

    fn quad_facing_z(z: f64) -> Mesh {
        quad(Vector3::new(0.0, 0.0, z), Vector3::x(), Vector3::y())
    }

    fn quad_facing_x() -> Mesh {
        quad(Vector3::zeros(), -Vector3::z(), Vector3::y())
    }

    fn merge(a: &Mesh, b: &Mesh) -> Mesh {
        let off = a.positions.len() as u32;
        let mut m = a.clone();
        m.positions.extend(&b.positions);
        m.triangles.extend(b.triangles.iter().map(|t| t.map(|i| i + off)));
        m.uvs = None;
        m
    }

    fn px(img: &RgbImage, x: u32, y: u32) -> [u8; 3] {
        img.get_pixel(x, y).0
    }

    fn non_background(img: &RgbImage, x0: u32, x1: u32) -> usize {
        (0..img.height()).flat_map(|y| (x0..x1).map(move |x| (x, y))).filter(|&(x, y)| px(img, x, y) != BG).count()
    }

    fn uv_sphere(rings: usize, segments: usize) -> Mesh {
        let mut positions = Vec::new();
        for r in 0..=rings {
            let theta = std::f64::consts::PI * r as f64 / rings as f64;
            for s in 0..segments {
                let phi = 2.0 * std::f64::consts::PI * s as f64 / segments as f64;
                positions.push(Point3::new(
                    100.0 * theta.sin() * phi.sin(),
                    100.0 * theta.cos(),
                    100.0 * theta.sin() * phi.cos(),
                ));
            }
        }
        let mut triangles = Vec::new();
        let id = |r: usize, s: usize| (r * segments + s % segments) as u32;
        for r in 0..rings {
            for s in 0..segments {
                triangles.push([id(r, s), id(r + 1, s), id(r + 1, s + 1)]);
                triangles.push([id(r, s), id(r + 1, s + 1), id(r, s + 1)]);
            }
        }
        Mesh::new(positions, triangles)
    }

    #[test]
    fn front_view_of_quad_covers_centre_and_leaves_corners_background() {
        let img = render_front_and_profile(&quad_facing_z(0.0), None, &opts(64));
        assert_eq!(img.dimensions(), (128, 64));
        let c = px(&img, 32, 32);
        assert_ne!(c, BG);
        // Untextured fallback is a warm grey: red ≥ green ≥ blue, and well lit head-on.
        assert!(c[0] >= c[1] && c[1] >= c[2] && c[0] > 150, "{c:?}");
        for (x, y) in [(0, 0), (63, 0), (0, 63), (63, 63)] {
            assert_eq!(px(&img, x, y), BG, "corner ({x},{y})");
        }
        // The quad fills the view minus the 5% margins.
        assert_ne!(px(&img, 5, 32), BG);
        assert_eq!(px(&img, 1, 32), BG);
    }

    #[test]
    fn textured_quad_shows_each_quadrant_with_v_zero_at_top() {
        let mut tex = RgbImage::new(2, 2);
        tex.put_pixel(0, 0, Rgb([255, 0, 0]));
        tex.put_pixel(1, 0, Rgb([0, 255, 0]));
        tex.put_pixel(0, 1, Rgb([0, 0, 255]));
        tex.put_pixel(1, 1, Rgb([255, 255, 255]));
        let img = render_front_and_profile(&grid_facing_z(4), Some(&tex), &opts(100));
        // The quad spans pixels 5..95; quadrant centres at 27.5 and 72.5.
        let (tl, tr, bl, br) = (px(&img, 27, 27), px(&img, 72, 27), px(&img, 27, 72), px(&img, 72, 72));
        assert!(tl[0] > 150 && tl[1] < 60 && tl[2] < 60, "top-left should be red: {tl:?}");
        assert!(tr[1] > 150 && tr[0] < 60 && tr[2] < 60, "top-right should be green: {tr:?}");
        assert!(bl[2] > 150 && bl[0] < 60 && bl[1] < 60, "bottom-left should be blue: {bl:?}");
        assert!(br.iter().all(|&c| c > 150), "bottom-right should be white: {br:?}");

        // Same mesh with textured = false ignores the texture.
        let plain =
            render_front_and_profile(&quad_facing_z(0.0), Some(&tex), &RenderOptions { textured: false, ..opts(100) });
        assert_eq!(px(&plain, 27, 27), px(&plain, 72, 72));
    }

    #[test]
    fn seam_straddling_triangle_interpolates_the_short_way() {
        // Columns: red, green, green, blue. u from 0.9 to 0.1 must pass through the
        // red/blue seam, never through the green middle.
        let mut tex = RgbImage::new(4, 1);
        for (x, c) in [[255, 0, 0], [0, 255, 0], [0, 255, 0], [0, 0, 255]].into_iter().enumerate() {
            tex.put_pixel(x as u32, 0, Rgb(c));
        }
        let mut m = quad_facing_z(0.0);
        m.uvs = Some(vec![[0.9, 0.0], [0.1, 0.0], [0.9, 1.0], [0.1, 1.0]]);
        let img = render_front_and_profile(&m, Some(&tex), &opts(64));
        let mut covered = 0;
        for x in 6..58 {
            let c = px(&img, x, 32);
            assert!(c[1] < 40, "pixel {x} sampled the far side of the texture: {c:?}");
            covered += 1;
        }
        assert!(covered > 0);
        // Left part is blue-ish (u ≈ 0.9), right part red-ish (u ≈ 0.1).
        assert!(px(&img, 8, 32)[2] > px(&img, 8, 32)[0]);
        assert!(px(&img, 55, 32)[0] > px(&img, 55, 32)[2]);
    }

    #[test]
    fn profile_of_quad_facing_z_is_edge_on_while_quad_facing_x_fills_it() {
        let o = opts(64);
        let facing_z = render_front_and_profile(&quad_facing_z(0.0), None, &o);
        assert!(non_background(&facing_z, 64, 128) <= 64, "edge-on quad should draw at most a line");
        assert!(non_background(&facing_z, 0, 64) > 40 * 40);

        let facing_x = render_front_and_profile(&quad_facing_x(), None, &o);
        assert_ne!(px(&facing_x, 64 + 32, 32), BG);
        assert!(non_background(&facing_x, 64, 128) > 40 * 40);
        assert!(non_background(&facing_x, 0, 64) <= 64, "front view of a quad facing +X is edge-on");
    }

    #[test]
    fn front_and_profile_share_one_scale() {
        // A 2×2 mm quad facing +Z plus a 10 mm deep, 2 mm tall quad facing +X: the
        // profile's 10 mm width sets the common scale (90 px / 10 mm), so the front quad
        // must come out ~18 px square, not fill its view, and both are equally tall.
        let mut deep = quad_facing_x();
        for p in &mut deep.positions {
            p.z *= 5.0;
        }
        let m = merge(&quad_facing_z(0.0), &deep);
        let img = render_front_and_profile(&m, None, &opts(100));
        let rows = |x0: u32| (0..100).filter(|&y| (x0..x0 + 100).any(|x| px(&img, x, y) != BG)).count() as i64;
        let cols = |x0: u32| (x0..x0 + 100).filter(|&x| (0..100).any(|y| px(&img, x, y) != BG)).count() as i64;
        let (front_rows, profile_rows) = (rows(0), rows(100));
        assert!((front_rows - 18).abs() <= 2, "front rows {front_rows}");
        assert_eq!(front_rows, profile_rows);
        assert!((cols(0) - 18).abs() <= 2, "front cols {}", cols(0));
        assert!((cols(100) - 90).abs() <= 2, "profile cols {}", cols(100));
    }

    #[test]
    fn z_buffer_shows_the_nearer_quad_regardless_of_draw_order() {
        let far = quad_facing_z(0.0);
        let near = quad_facing_z(1.0);
        let red = [255, 0, 0];
        let blue = [0, 0, 255];
        for near_first in [false, true] {
            let (m, colors) = if near_first {
                (merge(&near, &far), [vec![blue; 4], vec![red; 4]].concat())
            } else {
                (merge(&far, &near), [vec![red; 4], vec![blue; 4]].concat())
            };
            let img = render_front_and_profile_colored(&m, &colors, &opts(64));
            let c = px(&img, 32, 32);
            assert!(c[2] > 150 && c[0] < 40, "near_first={near_first}: {c:?}");
        }
    }

    #[test]
    fn back_side_of_open_surface_is_lit() {
        let m = quad_facing_z(0.0);
        let front = render_view(&m, None, Vector3::z(), &opts(32));
        let back = render_view(&m, None, -Vector3::z(), &opts(32));
        assert_eq!(front.dimensions(), (32, 32));
        let (f, b) = (px(&front, 16, 16), px(&back, 16, 16));
        assert!(b[0] > 150, "back face shaded dark: {b:?}");
        assert!((f[0] as i32 - b[0] as i32).abs() <= 2, "{f:?} vs {b:?}");
    }

    #[test]
    fn light_comes_from_above_left() {
        let img = render_view(&uv_sphere(40, 80), None, Vector3::z(), &opts(100));
        let upper_left = px(&img, 30, 30)[0];
        let lower_right = px(&img, 70, 70)[0];
        assert!(upper_left > lower_right + 20, "{upper_left} vs {lower_right}");
        // Ambient keeps even the far side from going black.
        assert!(lower_right >= (0.25 * 0.8 * 255.0) as u8 - 2);
    }

    #[test]
    fn top_and_oblique_views_render() {
        let sphere = uv_sphere(20, 40);
        for dir in [Vector3::y(), -Vector3::y(), Vector3::new(1.0, 1.0, 1.0), Vector3::new(0.0, 0.0, 0.0)] {
            let img = render_view(&sphere, None, dir, &opts(48));
            assert_ne!(px(&img, 24, 24), BG, "{dir:?}");
            assert_eq!(px(&img, 0, 0), BG, "{dir:?}");
        }
    }

    #[test]
    fn top_view_has_the_nose_up() {
        // A quad facing +Y lying in front of the origin (z > 0) appears in the top half.
        let m = merge(
            &quad(Vector3::new(0.0, 0.0, 3.0), Vector3::x(), -Vector3::z()),
            &Mesh::new(vec![Point3::new(0.0, 0.0, -4.0)], vec![]),
        );
        let img = render_view(&m, None, Vector3::y(), &opts(64));
        assert!(non_background(&img, 0, 64) > 0);
        let top = (0..32).filter(|&y| px(&img, 32, y) != BG).count();
        let bottom = (32..64).filter(|&y| px(&img, 32, y) != BG).count();
        assert!(top > bottom, "top {top} bottom {bottom}");
    }

    #[test]
    fn degenerate_nan_and_bad_input_do_not_panic() {
        let mut m = quad_facing_z(0.0);
        m.positions.push(Point3::new(f64::NAN, 0.0, 0.0));
        m.positions.push(Point3::new(0.0, 0.0, 0.0));
        m.triangles.push([4, 0, 1]); // NaN corner
        m.triangles.push([0, 0, 1]); // repeated index
        m.triangles.push([0, 5, 3]); // collinear
        m.triangles.push([0, 1, 99]); // out of range
        m.uvs = Some(vec![[f32::NAN, 0.0], [1.0, f32::INFINITY], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.5, 0.5]]);
        let tex = RgbImage::from_pixel(3, 3, Rgb([200, 100, 50]));
        let img = render_front_and_profile(&m, Some(&tex), &opts(32));
        assert_ne!(px(&img, 16, 16), BG);
        let _ = render_front_and_profile_colored(&m, &[[1, 2, 3]], &opts(32));
        let _ = render_view(&m, None, Vector3::new(f64::NAN, 1.0, 0.0), &opts(32));

        let empty = render_front_and_profile(&Mesh::default(), None, &opts(16));
        assert_eq!(empty.dimensions(), (32, 16));
        assert!(empty.pixels().all(|p| p.0 == BG));
        let point = Mesh::new(vec![Point3::new(1.0, 2.0, 3.0)], vec![]);
        assert!(render_view(&point, None, Vector3::z(), &opts(0)).dimensions() == (1, 1));
    }

    #[test]
    fn textured_request_without_uvs_falls_back_to_skin() {
        let mut m = quad_facing_z(0.0);
        m.uvs = None;
        let tex = RgbImage::from_pixel(2, 2, Rgb([0, 255, 0]));
        let with = render_front_and_profile(&m, Some(&tex), &opts(32));
        let without = render_front_and_profile(&quad_facing_z(0.0), None, &opts(32));
        assert_eq!(px(&with, 16, 16), px(&without, 16, 16));
    }

    #[test]
    fn contact_sheet_layout() {
        let red = RgbImage::from_pixel(10, 6, Rgb([255, 0, 0]));
        let small = RgbImage::from_pixel(4, 2, Rgb([0, 255, 0]));
        let tiles = vec![red.clone(), red.clone(), small, red];
        let sheet = contact_sheet(&tiles, 3, 2, [0, 0, 0]);
        // 3 columns × 2 rows of 10×6 cells with 2 px gaps around and between.
        assert_eq!(sheet.dimensions(), (3 * 10 + 4 * 2, 2 * 6 + 3 * 2));
        assert_eq!(px(&sheet, 0, 0), [0, 0, 0]);
        assert_eq!(px(&sheet, 2, 2), [255, 0, 0]);
        assert_eq!(px(&sheet, 12, 4), [0, 0, 0], "gap between columns");
        // Small tile centred in the third cell: cell x 26..36, y 2..8 → tile x 29..33, y 4..6.
        assert_eq!(px(&sheet, 29, 4), [0, 255, 0]);
        assert_eq!(px(&sheet, 28, 4), [0, 0, 0]);
        assert_eq!(px(&sheet, 2, 10), [255, 0, 0], "fourth tile wraps to row two");
        assert_eq!(contact_sheet(&[], 3, 2, [1, 2, 3]).dimensions(), (1, 1));
        assert_eq!(contact_sheet(&tiles[..1], 0, 0, [0, 0, 0]).dimensions(), (10, 6));
    }

    #[test]
    fn color_ramp_endpoints_differ_and_clamp() {
        let (lo, hi) = (color_ramp(0.0, 0.0, 1.0), color_ramp(1.0, 0.0, 1.0));
        assert_ne!(lo, hi);
        assert_eq!(color_ramp(-5.0, 0.0, 1.0), lo);
        assert_eq!(color_ramp(5.0, 0.0, 1.0), hi);
        assert_ne!(color_ramp(0.5, 0.0, 1.0), lo);
        assert_ne!(color_ramp(0.5, 0.0, 1.0), hi);
        assert_eq!(color_ramp(2.0, 2.0, 2.0), lo);
        assert_eq!(color_ramp(0.0, 1.0, 0.0), hi, "reversed range reverses the ramp");
        assert_eq!(color_ramp(f64::NAN, 0.0, 1.0), [128, 128, 128]);
        // Lightness increases monotonically along the ramp.
        let luma = |c: [u8; 3]| 0.3 * c[0] as f64 + 0.59 * c[1] as f64 + 0.11 * c[2] as f64;
        let steps: Vec<f64> = (0..=20).map(|i| luma(color_ramp(i as f64 / 20.0, 0.0, 1.0))).collect();
        assert!(steps.windows(2).all(|w| w[1] > w[0]), "{steps:?}");
    }

    #[test]
    fn a_hundred_thousand_triangle_mesh_renders_both_views() {
        let sphere = uv_sphere(200, 250); // 100,000 triangles
        assert_eq!(sphere.triangle_count(), 100_000);
        let img = render_front_and_profile(&sphere, None, &RenderOptions::default());
        assert_eq!(img.dimensions(), (1024, 512));
        assert_ne!(px(&img, 256, 256), BG);
        assert_ne!(px(&img, 768, 256), BG);
    }
}
