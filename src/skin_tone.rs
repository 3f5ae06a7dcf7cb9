//! The skin of the whole head following the features' skin-colour attributes.
//!
//! §7 models each feature's texture on its own, and appendix C fades a feature's colour
//! change into a few pixels of the skin around it. That suits a mustache or a lip colour,
//! which are local. Skin colour is not: asked for dark skin on all four features, the
//! average head came out as a patchwork of dark features on a pale head
//! (`docs/skin-tone-0.7.1.png`, last row), because the rest of the head kept the base's
//! colour; `docs/skin-tone.png` is the same requests now.
//!
//! The examples show how the rest of the head's colour goes with the features' skin
//! attributes. The attributes come in four kinds shared by the features
//! (`{feature}_skin_dark`, `_skin_white`, `_skin_yellowish`, `_skin_reddish`; the nose has
//! no reddish skin), and a subject's *tone* of a kind is its mean over the features that
//! have it. [`SkinTone::fit`] regresses, per 8 × 8-pixel cell of the cylindrical texture,
//! the examples' mean colour on their four tones (a ridge regression with an intercept,
//! [`TONE_RIDGE`]). Where the tones explain little of a cell's colour (the bathing cap,
//! whose colour is drawn apart from the skin) the slopes are shrunk to zero by the cell's
//! R² ([`r2_thresholds`]), so that noise in the regression does not tint them. At synthesis the change of tone a
//! request asks for ([`SkinTone::tone_change`]) times the slopes gives a colour change per
//! cell, interpolated bilinearly to every pixel ([`Field`]): the base's own detail is kept
//! and only its colour moves, as a population of that tone differs.
//!
//! The slopes are the examples' mean, and where the cap's edge lies differs from example
//! to example: near the mean edge they move skin and cap in part. That is right for the
//! average head, whose edge is that mean, but on one example it tinted the cap and left a
//! band of skin behind. On an example, each pixel near an edge (within [`EDGE_REACH`]
//! cells of a cell the tones do not explain) is split into skin and the rest by its
//! colour, between the example's own skin nearby and its cap (or whatever lies beyond
//! the edge), and only its skin's share moves, by the slopes of the nearest pure skin.
//! The rest is the unexplained cell within reach farthest in colour from the skin on this
//! example: not the nearest, which may be skin too where the example's skin runs on past
//! the examples' mean edge (it left squares of pale skin on a darkened head, 0.8.0), or a
//! cell the edge crosses, whose blended mean held back the blended pixels on the skin's
//! side (a pale line along the hairline). With none within reach differing from the skin
//! by [`SPLIT_MIN_DISTANCE`], the pixels are all skin, and move fully.

use anyhow::{bail, Result};
use image::RgbImage;
use nalgebra::{DMatrix, DVector};

use crate::population::paint::{smoothstep, ATTRIBUTES};
use crate::texture::{HEIGHT, WIDTH};

/// The skin-colour kinds of the features' attributes (`{feature}_{kind}`).
pub const KINDS: [&str; 4] = ["skin_dark", "skin_white", "skin_yellowish", "skin_reddish"];

/// Side of a regression cell in texture pixels. Skin colour changes slowly over the head;
/// a cell this small still follows the cap's edge and the shading of the ears.
pub const CELL: usize = 8;
pub const COLUMNS: usize = WIDTH.div_ceil(CELL);
pub const ROWS: usize = HEIGHT.div_ceil(CELL);

/// The R² below which a cell keeps its colour, as a multiple of the R² that tones
/// unrelated to the colour reach by chance (k / (m − 1) for k tones and m examples): the
/// bathing cap, whose colour is drawn apart from the skin, explains about that much.
pub const R2_IGNORED_BY_CHANCE: f64 = 2.5;

/// (ignored, trusted): a cell whose R² is at most `ignored` keeps its colour, one at
/// `trusted` or more follows the tones fully, one in between by a smoothstep. The edge of
/// the cap, which moves from example to example, is explained in part: it follows in
/// part, as the examples' mean skin does there.
pub fn r2_thresholds(examples: usize) -> (f64, f64) {
    let chance = KINDS.len() as f64 / (examples.max(2) - 1) as f64;
    let ignored = (R2_IGNORED_BY_CHANCE * chance).min(0.45);
    (ignored, (2.0 * ignored).min(0.9))
}

/// The kind (index into [`KINDS`]) of a texture attribute (index into `ATTRIBUTES`), if it
/// is a skin colour.
pub fn kind_of(attribute: usize) -> Option<usize> {
    let (_, rest) = ATTRIBUTES[attribute].id.split_once('_')?;
    KINDS.iter().position(|&k| k == rest)
}

/// How many features have each kind.
fn kind_counts() -> [usize; KINDS.len()] {
    let mut counts = [0; KINDS.len()];
    for k in (0..ATTRIBUTES.len()).filter_map(kind_of) {
        counts[k] += 1;
    }
    counts
}

/// A subject's tones: per kind, the mean of its features' attributes of that kind
/// (`attributes` in `ATTRIBUTES` order).
pub fn tones(attributes: &[f64]) -> [f64; KINDS.len()] {
    let counts = kind_counts();
    let mut sums = [0.0; KINDS.len()];
    for (j, &value) in attributes.iter().enumerate() {
        if let Some(k) = kind_of(j) {
            sums[k] += value;
        }
    }
    std::array::from_fn(|k| sums[k] / counts[k] as f64)
}

/// The ridge of the tones' regression, as a share of their mean variance.
pub const TONE_RIDGE: f64 = 0.1;

/// How many cells from a cell the tones do not explain a pixel of an example is split
/// into skin and the rest ([`Field`]).
pub const EDGE_REACH: usize = 4;

/// `other_cell` of a cell farther than [`EDGE_REACH`] from any the tones do not explain.
pub const NO_EDGE: u32 = u32::MAX;

/// Per cell of the regression grid, the colour change per unit change of each tone, and
/// where an example's skin and the rest lie nearby.
pub struct SkinTone {
    /// Row-major cells, then channel, then kind.
    slopes: Vec<f32>,
    /// Per cell, the nearest cell of pure skin: followed fully and away from every edge
    /// (itself, when it is one).
    skin_cell: Vec<u32>,
    /// Per cell, the nearest cell the tones do not explain, when it is within
    /// [`EDGE_REACH`] cells; else [`NO_EDGE`].
    other_cell: Vec<u32>,
}

impl SkinTone {
    /// The number of slopes: rows × columns × 3 channels × kinds.
    pub const LEN: usize = ROWS * COLUMNS * 3 * KINDS.len();

    /// Fits the slopes to the examples' cylindrical textures and their attributes (one row
    /// per example, `ATTRIBUTES` order); `covered` says which pixels show the head (the
    /// rest, above the crown and below the neck, is black on every example). Also returns
    /// each cell's R².
    pub fn fit(textures: &[RgbImage], attributes: &DMatrix<f64>, covered: &[bool]) -> Result<(SkinTone, Vec<f64>)> {
        let m = textures.len();
        if m < 2 || attributes.nrows() != m || attributes.ncols() != ATTRIBUTES.len() {
            bail!("the skin tone needs at least 2 textures and one row of {} attributes per texture", ATTRIBUTES.len());
        }
        if let Some(i) = textures.iter().position(|t| (t.width() as usize, t.height() as usize) != (WIDTH, HEIGHT)) {
            bail!("texture {i} is not {WIDTH} × {HEIGHT}");
        }
        if covered.len() != WIDTH * HEIGHT {
            bail!("{} pixels said to be covered or not, the texture has {}", covered.len(), WIDTH * HEIGHT);
        }
        let kinds = KINDS.len();
        let per_subject: Vec<[f64; KINDS.len()]> =
            (0..m).map(|i| tones(&attributes.row(i).iter().copied().collect::<Vec<_>>())).collect();
        let mean_tone: [f64; KINDS.len()] =
            std::array::from_fn(|k| per_subject.iter().map(|t| t[k]).sum::<f64>() / m as f64);
        let x = DMatrix::from_fn(m, kinds, |i, k| per_subject[i][k] - mean_tone[k]);
        // The tones are nearly collinear (dark skin is seldom white): least squares then
        // splits the colour between them at random, and a request that moves one tone
        // alone (an example's white skin, its other attributes kept) moved the head the
        // wrong way. The ridge ([`TONE_RIDGE`]) shrinks the directions the tones hardly
        // vary in, so a tone alone moves the head by its share of what the tones do
        // together.
        let gram = x.transpose() * &x;
        let ridge = TONE_RIDGE * gram.trace().max(1e-12) / kinds as f64;
        let solve = (gram + DMatrix::identity(kinds, kinds) * ridge)
            .cholesky()
            .ok_or_else(|| anyhow::anyhow!("the skin tones' normal equations are not positive definite"))?;
        // Rows of the projection (Xᵀ X + λ I)⁻¹ Xᵀ: slopes of any column of cell colours.
        let projection = solve.solve(&x.transpose());
        let raw: Vec<&[u8]> = textures.iter().map(|t| t.as_raw().as_slice()).collect();
        let cell_means = cell_means(&raw, covered);
        // Only a cell the head covers whole can stand for an example's skin or cap
        // ([`Field`] takes the example's mean over all of its pixels).
        let mut uncovered = vec![0usize; ROWS * COLUMNS];
        for p in (0..WIDTH * HEIGHT).filter(|&p| !covered[p]) {
            uncovered[cell_of(p)] += 1;
        }
        let (ignored, trusted) = r2_thresholds(m);
        let mut slopes = vec![0.0f32; Self::LEN];
        let mut r2 = vec![0.0; ROWS * COLUMNS];
        for cell in 0..ROWS * COLUMNS {
            let (mut residual, mut total) = (0.0, 0.0);
            let mut cell_slopes = [[0.0; KINDS.len()]; 3];
            for (c, channel_slopes) in cell_slopes.iter_mut().enumerate() {
                let y = DVector::from_fn(m, |i, _| cell_means[(i * ROWS * COLUMNS + cell) * 3 + c]);
                let centred = y.add_scalar(-y.mean());
                let beta = &projection * &centred;
                let fitted = &x * &beta;
                residual += (&centred - fitted).norm_squared();
                total += centred.norm_squared();
                for k in 0..kinds {
                    channel_slopes[k] = beta[k];
                }
            }
            r2[cell] = if total > 0.0 { 1.0 - residual / total } else { 0.0 };
            let trust = smoothstep(ignored, trusted, r2[cell]);
            for (c, channel_slopes) in cell_slopes.iter().enumerate() {
                for (k, &s) in channel_slopes.iter().enumerate() {
                    slopes[(cell * 3 + c) * kinds + k] = (s * trust) as f32;
                }
            }
        }
        let other_cell: Vec<u32> = nearest(r2.len(), |c| r2[c] <= ignored && uncovered[c] == 0, EDGE_REACH)
            .iter()
            .map(|c| c.unwrap_or(NO_EDGE))
            .collect();
        // Pure skin: followed fully, and away from every edge (where the cap's edge crosses
        // a cell on some examples, its slopes are the skin's times its mean share there).
        // With none (a handful of examples), each cell is its own.
        let skin_cell =
            nearest(r2.len(), |c| r2[c] >= trusted && other_cell[c] == NO_EDGE && uncovered[c] == 0, usize::MAX)
                .iter()
                .enumerate()
                .map(|(cell, c)| c.unwrap_or(cell as u32))
                .collect();
        Ok((SkinTone { slopes, skin_cell, other_cell }, r2))
    }

    /// The bundle's arrays: `slopes` `[ROWS, COLUMNS, 3, kinds]`, `skin_cell` and
    /// `other_cell` `[ROWS, COLUMNS]`.
    pub fn arrays(&self) -> ToneArrays<'_> {
        ToneArrays { slopes: &self.slopes, skin_cell: &self.skin_cell, other_cell: &self.other_cell }
    }

    /// The change of tone per kind when the features' skin attributes listed in `changes`
    /// (attribute index into `ATTRIBUTES`, new value − base value) change: each feature
    /// counts for its share of the kind, so one feature's darker skin moves the head a
    /// quarter of the way and all four move it all the way.
    pub fn tone_change(changes: impl IntoIterator<Item = (usize, f64)>) -> [f64; KINDS.len()] {
        let counts = kind_counts();
        let mut change = [0.0; KINDS.len()];
        for (j, delta) in changes {
            if let Some(k) = kind_of(j) {
                change[k] += delta / counts[k] as f64;
            }
        }
        change
    }
}

/// Per cell of the `cells`, the nearest cell (centre to centre, ties to the lower index)
/// that `keep` keeps, if one lies within `reach` cells in each direction.
fn nearest(cells: usize, keep: impl Fn(usize) -> bool, reach: usize) -> Vec<Option<u32>> {
    let kept: Vec<usize> = (0..cells).filter(|&c| keep(c)).collect();
    let place = |c: usize| ((c / COLUMNS) as i64, (c % COLUMNS) as i64);
    (0..cells)
        .map(|cell| {
            let (y, x) = place(cell);
            kept.iter()
                .copied()
                .filter(|&k| {
                    let (ky, kx) = place(k);
                    (ky - y).unsigned_abs() as usize <= reach && (kx - x).unsigned_abs() as usize <= reach
                })
                .min_by_key(|&k| {
                    let (ky, kx) = place(k);
                    ((ky - y).pow(2) + (kx - x).pow(2), k)
                })
                .map(|k| k as u32)
        })
        .collect()
}

/// The skin tone's arrays, as the bundle stores them ([`SkinTone::arrays`]) and the
/// service reads them in place ([`ToneArrays::check`]).
#[derive(Clone, Copy)]
pub struct ToneArrays<'a> {
    pub slopes: &'a [f32],
    pub skin_cell: &'a [u32],
    pub other_cell: &'a [u32],
}

impl ToneArrays<'_> {
    /// Whether these can be a [`SkinTone`]'s: the grid's sizes, every slope finite, every
    /// cell index on the grid.
    pub fn check(&self) -> Result<(), String> {
        let cells = ROWS * COLUMNS;
        if self.slopes.len() != cells * 3 * KINDS.len()
            || self.skin_cell.len() != cells
            || self.other_cell.len() != cells
        {
            return Err(format!(
                "the skin tone has {} slopes and {} and {} cells, the grid needs {} and {cells}",
                self.slopes.len(),
                self.skin_cell.len(),
                self.other_cell.len(),
                cells * 3 * KINDS.len()
            ));
        }
        if self.slopes.iter().any(|s| !s.is_finite()) {
            return Err("a skin-tone slope is not finite".into());
        }
        if self.skin_cell.iter().any(|&c| c as usize >= cells)
            || self.other_cell.iter().any(|&c| c != NO_EDGE && c as usize >= cells)
        {
            return Err("a skin-tone cell index lies outside the grid".into());
        }
        Ok(())
    }

    /// One cell's colour change for a change of tone.
    fn cell_change(&self, cell: usize, change: &[f64; KINDS.len()]) -> [f32; 3] {
        let kinds = KINDS.len();
        let s = &self.slopes[cell * 3 * kinds..(cell + 1) * 3 * kinds];
        std::array::from_fn(|c| (0..kinds).map(|k| s[c * kinds + k] as f64 * change[k]).sum::<f64>() as f32)
    }
}

/// The colour change of every pixel for one change of tone, a row or a pixel at a time.
///
/// On the average head (no example): per cell, slopes · change, interpolated bilinearly
/// between the cells' centres (held at the image's edges). On an example (its texture,
/// RGB row-major), the cells near an edge take their nearest pure skin's change, and each
/// of their pixels moves by its skin's share (see the module doc).
///
/// Nothing per pixel is stored: a synthesis adds the field to the base a row at a time
/// ([`Field::row`]) and asks for single pixels only inside the edited features
/// ([`Field::at`]). Written out whole first (4.8 MB) and read back beside the base and the
/// features' change, it made the texture pass of a skin-colour request wait on memory.
pub struct Field<'a> {
    /// Per cell, its own change: the average head's, and an example's away from edges.
    own: Vec<[f32; 3]>,
    /// Per pixel column, its cell columns and the weight of the second.
    across: Vec<(usize, usize, f32)>,
    edges: Option<Edges<'a>>,
}

/// An example's split of the pixels near an edge ([`Field`]).
struct Edges<'a> {
    texels: &'a [u8],
    /// Per cell near an edge, how its pixels are split; None away from edges.
    split: Vec<Option<Near>>,
    /// Per cell, the change of its nearest pure skin.
    skin: Vec<[f32; 3]>,
    /// Per row of cells, whether any of its cells is split.
    split_rows: Vec<bool>,
}

impl<'a> Field<'a> {
    /// The field of a change of tone on the average head (`example` None) or on an example
    /// (its texture).
    pub fn new(arrays: ToneArrays<'_>, change: &[f64; KINDS.len()], example: Option<&'a [u8]>) -> Field<'a> {
        let own = (0..ROWS * COLUMNS).map(|cell| arrays.cell_change(cell, change)).collect();
        let across = (0..WIDTH).map(|x| tap(x, COLUMNS)).collect();
        let edges = example.map(|texels| {
            // The example's mean colour of each cell, and of the unexplained ones (`other_cell`
            // names itself), which its pixels near an edge are split against.
            let colours = cell_colours(texels);
            let unexplained: Vec<Option<[f32; 3]>> = colours
                .iter()
                .enumerate()
                .map(|(k, &colour)| (arrays.other_cell[k] as usize == k).then_some(colour))
                .collect();
            let split: Vec<Option<Near>> = (0..ROWS * COLUMNS)
                .map(|cell| {
                    if arrays.other_cell[cell] == NO_EDGE {
                        return None;
                    }
                    let skin = colours[arrays.skin_cell[cell] as usize];
                    // Of the unexplained cells within reach, the one farthest in colour from
                    // the skin here, if that is far enough: the cap itself rather than a cell
                    // the edge crosses, whose mean is a blend and would hold back the blended
                    // pixels on its skin's side.
                    let (y, x) = (cell / COLUMNS, cell % COLUMNS);
                    let mut farthest: Option<Split> = None;
                    for ky in y.saturating_sub(EDGE_REACH)..=(y + EDGE_REACH).min(ROWS - 1) {
                        for kx in x.saturating_sub(EDGE_REACH)..=(x + EDGE_REACH).min(COLUMNS - 1) {
                            let k = ky * COLUMNS + kx;
                            let Some(other) = unexplained[k] else { continue };
                            let axis: [f32; 3] = std::array::from_fn(|c| skin[c] - other[c]);
                            let length = axis.iter().map(|a| a * a).sum::<f32>();
                            if length >= SPLIT_MIN_DISTANCE * SPLIT_MIN_DISTANCE
                                && farthest.as_ref().is_none_or(|f| length > f.length)
                            {
                                farthest = Some(Split { other, axis, length });
                            }
                        }
                    }
                    Some(farthest.map_or(Near::Skin, Near::Split))
                })
                .collect();
            let skin = arrays.skin_cell.iter().map(|&s| arrays.cell_change(s as usize, change)).collect();
            let split_rows = split.chunks_exact(COLUMNS).map(|row| row.iter().any(Option::is_some)).collect();
            Edges { texels, split, skin, split_rows }
        });
        Field { own, across, edges }
    }

    /// The change of every pixel of row `y`, written into `out` (one entry per column).
    pub fn row(&self, y: usize, out: &mut [[f32; 3]]) {
        let (top, bottom, t) = tap(y, ROWS);
        let column = |cells: &[[f32; 3]], x: usize| lerp(cells[top * COLUMNS + x], cells[bottom * COLUMNS + x], t);
        spread(&std::array::from_fn(|x| column(&self.own, x)), out);
        let Some(edges) = &self.edges else { return };
        if !edges.split_rows[y / CELL] {
            return;
        }
        // Near an edge, the nearest pure skin's change, moved by the pixel's share of skin.
        let skin: [[f32; 3]; COLUMNS] = std::array::from_fn(|x| column(&edges.skin, x));
        let row_split = &edges.split[(y / CELL) * COLUMNS..(y / CELL + 1) * COLUMNS];
        let texels = &edges.texels[3 * y * WIDTH..3 * (y + 1) * WIDTH];
        let cells = out.chunks_mut(CELL).zip(texels.chunks(3 * CELL)).zip(self.across.chunks(CELL));
        for (((pixels, texels), across), near) in cells.zip(row_split) {
            let Some(near) = near else { continue };
            for ((pixel, rgb), &(left, right, s)) in pixels.iter_mut().zip(texels.chunks_exact(3)).zip(across) {
                let share = near.share(rgb);
                *pixel = lerp(skin[left], skin[right], s).map(|v| v * share);
            }
        }
    }

    /// The change of pixel `p` (row-major): the same value [`Field::row`] gives it.
    pub fn at(&self, p: usize) -> [f32; 3] {
        let (y, x) = (p / WIDTH, p % WIDTH);
        let (top, bottom, t) = tap(y, ROWS);
        let (left, right, s) = self.across[x];
        let bilinear = |cells: &[[f32; 3]]| {
            let column = |c: usize| lerp(cells[top * COLUMNS + c], cells[bottom * COLUMNS + c], t);
            lerp(column(left), column(right), s)
        };
        match &self.edges {
            Some(edges) => match &edges.split[(y / CELL) * COLUMNS + x / CELL] {
                Some(near) => {
                    let share = near.share(&edges.texels[3 * p..3 * p + 3]);
                    bilinear(&edges.skin).map(|v| v * share)
                }
                None => bilinear(&self.own),
            },
            None => bilinear(&self.own),
        }
    }
}

/// A row of values at the cells' centres, interpolated linearly to every pixel of the row
/// (held beyond the first and last centre): what [`tap`] gives each pixel, a span of
/// pixels between two centres at a time, so that the loop needs no table.
fn spread(cells: &[[f32; 3]; COLUMNS], out: &mut [[f32; 3]]) {
    const { assert!(WIDTH == COLUMNS * CELL) };
    const HALF: usize = CELL / 2;
    // The k-th pixel after a centre lies (k + 0.5) / CELL of the way to the next.
    let weights: [f32; CELL] = std::array::from_fn(|k| ((k as f64 + 0.5) / CELL as f64) as f32);
    out[..HALF].fill(cells[0]);
    out[WIDTH - HALF..].fill(cells[COLUMNS - 1]);
    for (span, ends) in out[HALF..WIDTH - HALF].chunks_exact_mut(CELL).zip(cells.windows(2)) {
        let (a, b) = (ends[0], ends[1]);
        let d: [f32; 3] = std::array::from_fn(|c| b[c] - a[c]);
        for (pixel, &w) in span.iter_mut().zip(&weights) {
            *pixel = std::array::from_fn(|c| a[c] + d[c] * w);
        }
    }
}

/// What an example's pixels in a cell near an edge do ([`Field`]).
enum Near {
    /// Split into skin and the rest beyond the edge.
    Split(Split),
    /// All skin: nothing within reach differs in colour from the skin.
    Skin,
}

impl Near {
    /// A pixel's share of skin, from its colour (`rgb`, three bytes).
    fn share(&self, rgb: &[u8]) -> f32 {
        match self {
            Near::Split(split) => split.share(rgb),
            Near::Skin => 1.0,
        }
    }
}

/// How the pixels of a cell near an edge are split ([`Field`]): the example's colour
/// beyond the edge, the way from there to its skin, and that way's squared length.
#[derive(Clone, Copy)]
struct Split {
    other: [f32; 3],
    axis: [f32; 3],
    length: f32,
}

impl Split {
    /// A pixel's share of skin, from its colour (`rgb`, three bytes).
    fn share(&self, rgb: &[u8]) -> f32 {
        let along = (0..3).map(|c| (rgb[c] as f32 - self.other[c]) * self.axis[c]).sum::<f32>();
        // The ends held: the cap's own texture and the skin's vary a little about their
        // cells' means, which must not move a cap pixel or hold back a skin one.
        ((along / self.length - SHARE_HELD) / (1.0 - 2.0 * SHARE_HELD)).clamp(0.0, 1.0)
    }
}

/// An example's mean colour over each cell's pixels (RGB row-major texture), in one pass
/// over the image in memory order.
fn cell_colours(texels: &[u8]) -> Vec<[f32; 3]> {
    let mut sums = vec![[0u32; 3]; ROWS * COLUMNS];
    for (y, row) in texels.chunks_exact(3 * WIDTH).enumerate() {
        let sums = &mut sums[(y / CELL) * COLUMNS..(y / CELL + 1) * COLUMNS];
        for (sum, pixels) in sums.iter_mut().zip(row.chunks_exact(3 * CELL)) {
            for pixel in pixels.chunks_exact(3) {
                for c in 0..3 {
                    sum[c] += pixel[c] as u32;
                }
            }
        }
    }
    sums.iter()
        .enumerate()
        .map(|(cell, sum)| {
            let rows = CELL.min(HEIGHT - (cell / COLUMNS) * CELL);
            sum.map(|v| v as f32 / (rows * CELL) as f32)
        })
        .collect()
}

/// How near (as a share of the way from the rest to the skin) a pixel's colour must be to
/// either end to count as all skin or none ([`Field`]).
pub const SHARE_HELD: f32 = 0.15;

/// A cell nearer than this in colour (RGB distance, 0–255) to an example's skin nearby is
/// skin on that example, not the rest beyond an edge ([`Field`]).
pub const SPLIT_MIN_DISTANCE: f32 = 20.0;

/// Where a pixel's centre (`p` of `pixels` along an axis) falls between the centres of
/// `cells` cells: the cells before and after it and the weight of the one after (held at
/// the image's edges).
fn tap(p: usize, cells: usize) -> (usize, usize, f32) {
    let at = ((p as f64 + 0.5) / CELL as f64 - 0.5).clamp(0.0, (cells - 1) as f64);
    let lo = at.floor() as usize;
    (lo, (lo + 1).min(cells - 1), (at - lo as f64) as f32)
}

fn lerp(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|c| a[c] + (b[c] - a[c]) * t)
}

/// The regression cell of pixel `p` (row-major).
fn cell_of(p: usize) -> usize {
    (p / WIDTH / CELL) * COLUMNS + (p % WIDTH) / CELL
}

/// Every example's mean colour per cell over the `covered` pixels (0 in a cell with
/// none): `[example, cell, channel]` (RGB row-major textures of the image's size).
fn cell_means(textures: &[&[u8]], covered: &[bool]) -> Vec<f64> {
    let cells = ROWS * COLUMNS;
    let counted = |p: usize| covered[p];
    let mut counts = vec![0usize; cells];
    for p in (0..WIDTH * HEIGHT).filter(|&p| counted(p)) {
        counts[cell_of(p)] += 1;
    }
    let mut means = vec![0.0; textures.len() * cells * 3];
    for (i, texture) in textures.iter().enumerate() {
        let sums = &mut means[i * cells * 3..(i + 1) * cells * 3];
        for (p, pixel) in texture.chunks_exact(3).enumerate().filter(|&(p, _)| counted(p)) {
            for c in 0..3 {
                sums[cell_of(p) * 3 + c] += pixel[c] as f64;
            }
        }
        for (cell, &count) in counts.iter().enumerate() {
            for c in 0..3 {
                sums[cell * 3 + c] /= count.max(1) as f64;
            }
        }
    }
    means
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_feature_has_the_skin_kinds_but_the_nose_no_reddish_skin() {
        assert_eq!(kind_counts(), [4, 4, 4, 3]);
        let named = |id: &str| ATTRIBUTES.iter().position(|a| a.id == id).unwrap();
        assert_eq!(kind_of(named("chin_skin_reddish")), Some(3));
        assert_eq!(kind_of(named("nose_redness")), None);
        assert_eq!(kind_of(named("mouth_lip_dark")), None);
    }

    #[test]
    fn one_feature_moves_the_tone_by_its_share() {
        let named = |id: &str| ATTRIBUTES.iter().position(|a| a.id == id).unwrap();
        let change = SkinTone::tone_change([(named("eyes_skin_dark"), 0.4), (named("mouth_skin_reddish"), 0.3)]);
        let expected = [0.4 / 4.0, 0.0, 0.0, 0.3 / 3.0];
        assert!(change.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-12), "{change:?}");
        let all = SkinTone::tone_change(
            ["eyes", "nose", "mouth", "chin"].iter().map(|f| (named(&format!("{f}_skin_white")), 0.2)),
        );
        assert!((all[1] - 0.2).abs() < 1e-12 && all[0] == 0.0, "{all:?}");
    }

    /// Examples whose skin (left of an edge that moves from example to example between
    /// x = 388 and 412) is a linear function of their dark tone plus noise, and whose cap
    /// (right of it) is any colour, unrelated to the tones.
    fn examples_with_a_moving_cap_edge() -> (Vec<RgbImage>, DMatrix<f64>) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let named = |id: &str| ATTRIBUTES.iter().position(|a| a.id == id).unwrap();
        // Examples in pairs with the same attributes and edge and opposite caps, so that
        // the cap's colour has no relation to the tones even by chance.
        let m = 60;
        let mut attributes = DMatrix::from_element(m, ATTRIBUTES.len(), 0.5);
        let mut textures = Vec::new();
        for pair in 0..m / 2 {
            let mut set = |id: String, value: f64| {
                attributes[(2 * pair, named(&id))] = value;
                attributes[(2 * pair + 1, named(&id))] = value;
            };
            let dark: f64 = rng.gen_range(0.1..0.9);
            for f in ["eyes", "nose", "mouth", "chin"] {
                set(format!("{f}_skin_dark"), dark);
                // The other kinds vary too, unrelated to the colour.
                set(format!("{f}_skin_white"), rng.gen_range(0.1..0.9));
                set(format!("{f}_skin_yellowish"), rng.gen_range(0.1..0.9));
                if f != "nose" {
                    set(format!("{f}_skin_reddish"), rng.gen_range(0.1..0.9));
                }
            }
            let cap: [u8; 3] = std::array::from_fn(|_| rng.gen_range(0..=255u8));
            let skin = [220.0 - 150.0 * dark, 180.0 - 120.0 * dark, 160.0 - 100.0 * dark];
            let edge = rng.gen_range(388..412u32);
            for cap in [cap, cap.map(|c| 255 - c)] {
                textures.push(RgbImage::from_fn(WIDTH as u32, HEIGHT as u32, |x, _| {
                    if x < edge {
                        image::Rgb(std::array::from_fn(|c| (skin[c] + rng.gen_range(-3.0..3.0)).round() as u8))
                    } else {
                        image::Rgb(cap)
                    }
                }));
            }
        }
        (textures, attributes)
    }

    /// The fit recovers the skin's slope, leaves the cap alone, and knows where the skin
    /// and the cap lie near the edge; the field reproduces a skin cell's change.
    #[test]
    fn the_fit_follows_the_skin_and_leaves_the_cap_alone() {
        let (textures, attributes) = examples_with_a_moving_cap_edge();
        let (tone, r2) = SkinTone::fit(&textures, &attributes, &vec![true; WIDTH * HEIGHT]).unwrap();
        let arrays = tone.arrays();
        arrays.check().unwrap();
        let cell = |x: usize, y: usize| (y / CELL) * COLUMNS + x / CELL;
        // Columns 384–391 are skin but on a few examples, 392–399 skin on about half, 400–407
        // on a few.
        let (skin_cell, cap_cell, edge_cell) = (cell(100, 200), cell(700, 200), cell(392, 200));
        let (ignored, trusted) = r2_thresholds(textures.len());
        assert!(r2[skin_cell] > 0.99 && r2[cap_cell] < ignored, "{} {}", r2[skin_cell], r2[cap_cell]);
        assert!(r2[edge_cell] > ignored && r2[edge_cell] < trusted, "the moving edge: R² {}", r2[edge_cell]);
        let slope = |cell: usize, c: usize, k: usize| arrays.slopes[(cell * 3 + c) * KINDS.len() + k] as f64;
        // The ridge shrinks a slope by a few per cent here (the tones vary independently).
        let shrunk = |slope: f64, truth: f64| slope / truth > 0.9 && slope / truth <= 1.0;
        assert!(shrunk(slope(skin_cell, 0, 0), -150.0), "{}", slope(skin_cell, 0, 0));
        assert!(shrunk(slope(skin_cell, 2, 0), -100.0), "{}", slope(skin_cell, 2, 0));
        assert!(slope(skin_cell, 0, 1).abs() < 2.0, "an unrelated kind got slope {}", slope(skin_cell, 0, 1));
        for c in 0..3 {
            for k in 0..KINDS.len() {
                assert_eq!(slope(cap_cell, c, k), 0.0);
            }
        }
        // The edge cell's nearest full skin is left of every example's edge, its nearest
        // unexplained cell right of it; a cell far from the edge has none.
        let column = |c: u32| c as usize % COLUMNS * CELL;
        assert!(column(arrays.skin_cell[edge_cell]) + CELL <= 392, "{}", column(arrays.skin_cell[edge_cell]));
        assert!(column(arrays.other_cell[edge_cell]) >= 400, "{}", column(arrays.other_cell[edge_cell]));
        assert_eq!(arrays.other_cell[skin_cell], NO_EDGE);
        assert_eq!(arrays.skin_cell[skin_cell], skin_cell as u32);

        let field = Field::new(arrays, &[0.2, 0.0, 0.0, 0.0], None);
        let skin = field.at(200 * WIDTH + 100);
        let expected = [slope(skin_cell, 0, 0) * 0.2, slope(skin_cell, 1, 0) * 0.2];
        assert!((skin[0] as f64 - expected[0]).abs() < 0.5 && (skin[1] as f64 - expected[1]).abs() < 0.5, "{skin:?}");
        assert_eq!(field.at(200 * WIDTH + 700), [0.0; 3]);
    }

    /// On an example, a pixel near the cap's edge moves by its skin's share: skin fully,
    /// cap not at all, a pixel of half skin and half cap half as much, wherever this
    /// example's edge lies. The average head's field moves its skin there only in part.
    #[test]
    fn an_examples_skin_moves_and_its_cap_does_not() {
        let (mut textures, attributes) = examples_with_a_moving_cap_edge();
        let (tone, _) = SkinTone::fit(&textures, &attributes, &vec![true; WIDTH * HEIGHT]).unwrap();
        let change = [0.2, 0.0, 0.0, 0.0];
        // The skin's slope as fitted (the ridge shrinks it a little below 150).
        let skin_slope = tone.arrays().slopes[(20 * COLUMNS) * 3 * KINDS.len()] as f64;
        assert!(skin_slope < -135.0, "{skin_slope}");
        let skin_change = (skin_slope * 0.2) as f32;
        let average = Field::new(tone.arrays(), &change, None);
        // An example whose cap begins at x = 398: at 393 skin, 398 cap, 396 mixed.
        let example = textures.swap_remove(0);
        let (skin, cap) = (*example.get_pixel(100, 200), *example.get_pixel(700, 200));
        let mut texels = RgbImage::from_fn(WIDTH as u32, HEIGHT as u32, |x, _| if x < 398 { skin } else { cap });
        texels.put_pixel(396, 200, image::Rgb(std::array::from_fn(|c| ((skin[c] as u16 + cap[c] as u16) / 2) as u8)));
        let own = Field::new(tone.arrays(), &change, Some(texels.as_raw()));
        let at = |f: &Field, x: usize| f.at(200 * WIDTH + x)[0];
        assert!((at(&own, 393) - skin_change).abs() < 1.0, "skin moved {}", at(&own, 393));
        assert!(at(&own, 398).abs() < 0.5, "cap moved {}", at(&own, 398));
        assert!((at(&own, 396) - skin_change / 2.0).abs() < 2.0, "half skin moved {}", at(&own, 396));
        assert!(at(&average, 393) > skin_change + 3.0, "the average's field at the edge {}", at(&average, 393));
    }

    /// An example whose skin runs on past the examples' edge: the unexplained cells nearest
    /// its skin are skin on it too, and the cap beyond them is what its pixels are split
    /// against. With no cap within reach, all of them move. (Split against the nearest
    /// unexplained cell alone, as in 0.8.0, its skin there kept the examples' mean change,
    /// about none: pale squares on a darkened head.)
    #[test]
    fn an_examples_skin_past_the_mean_edge_moves_too() {
        let (textures, attributes) = examples_with_a_moving_cap_edge();
        let (tone, _) = SkinTone::fit(&textures, &attributes, &vec![true; WIDTH * HEIGHT]).unwrap();
        let change = [0.2, 0.0, 0.0, 0.0];
        let skin_change = (tone.arrays().slopes[(20 * COLUMNS) * 3 * KINDS.len()] as f64 * 0.2) as f32;
        let (skin, cap) = (*textures[0].get_pixel(100, 200), *textures[0].get_pixel(700, 200));
        // x = 420 lies in a cell the tones do not explain (every example has its cap there).
        let cell = 25 * COLUMNS + 420 / CELL;
        assert_eq!(tone.arrays().other_cell[cell] as usize, cell);
        let at = |texels: &RgbImage, x: usize| {
            Field::new(tone.arrays(), &change, Some(texels.as_raw())).at(200 * WIDTH + x)[0]
        };
        let late_cap = RgbImage::from_fn(WIDTH as u32, HEIGHT as u32, |x, _| if x < 436 { skin } else { cap });
        assert!((at(&late_cap, 420) - skin_change).abs() < 1.0, "skin moved {}", at(&late_cap, 420));
        assert!(at(&late_cap, 444).abs() < 0.5, "cap moved {}", at(&late_cap, 444));
        let no_cap = RgbImage::from_fn(WIDTH as u32, HEIGHT as u32, |_, _| skin);
        assert!((at(&no_cap, 420) - skin_change).abs() < 1.0, "skin moved {}", at(&no_cap, 420));
    }

    /// A synthesis adds the field a row at a time and reads single pixels inside the edited
    /// features: the two must give every pixel the same value, or a feature's edit would
    /// be taken against another colour than the one it is added to.
    #[test]
    fn a_row_and_its_pixels_agree() {
        let (mut textures, attributes) = examples_with_a_moving_cap_edge();
        let (tone, _) = SkinTone::fit(&textures, &attributes, &vec![true; WIDTH * HEIGHT]).unwrap();
        let change = [0.2, -0.1, 0.05, 0.0];
        let example = textures.swap_remove(3);
        let average = Field::new(tone.arrays(), &change, None);
        let own = Field::new(tone.arrays(), &change, Some(example.as_raw()));
        let mut row = vec![[0.0f32; 3]; WIDTH];
        for field in [&average, &own] {
            for y in 0..HEIGHT {
                field.row(y, &mut row);
                for (x, value) in row.iter().enumerate() {
                    assert_eq!(*value, field.at(y * WIDTH + x), "({x}, {y})");
                }
            }
        }
        // The example's pixels near its edge were split, so both ways were compared.
        let split = (0..WIDTH * HEIGHT).filter(|&p| own.at(p) != average.at(p)).count();
        assert!(split > 1000, "{split} pixels split");
    }

    #[test]
    fn the_field_interpolates_between_cell_centres() {
        let kinds = KINDS.len();
        let cells = ROWS * COLUMNS;
        let mut slopes = vec![0.0f32; cells * 3 * kinds];
        // Cell (row 3, column 5) darkens by 10 per unit of the first kind; its neighbours
        // do not change.
        slopes[((3 * COLUMNS + 5) * 3) * kinds] = 10.0;
        let skin_cell: Vec<u32> = (0..cells as u32).collect();
        let other_cell = vec![NO_EDGE; cells];
        let arrays = ToneArrays { slopes: &slopes, skin_cell: &skin_cell, other_cell: &other_cell };
        arrays.check().unwrap();
        let field = Field::new(arrays, &[1.0, 0.0, 0.0, 0.0], None);
        let at = |x: usize, y: usize| field.at(y * WIDTH + x)[0];
        // Cell centres lie at pixel 8 k + 3.5: pixels 43 and 44 straddle column 5's
        // centre, and are 0.5 px from it: 10 · (1 − 0.5 / 8).
        let centre = (5 * CELL + CELL / 2, 3 * CELL + CELL / 2);
        assert!((at(centre.0, centre.1) - 10.0 * (1.0f32 - 0.5 / 8.0).powi(2)).abs() < 1e-4);
        assert_eq!(at(centre.0 + CELL, centre.1 + CELL), 0.0);
        assert!(at(centre.0 + 4, centre.1) < at(centre.0, centre.1));
        assert!(ToneArrays { slopes: &slopes[1..], ..arrays }.check().is_err());
        let nan = vec![f32::NAN; slopes.len()];
        assert!(ToneArrays { slopes: &nan, ..arrays }.check().is_err());
        let outside = vec![cells as u32; cells];
        assert!(ToneArrays { skin_cell: &outside, ..arrays }.check().is_err());
        assert!(ToneArrays { other_cell: &outside, ..arrays }.check().is_err());
    }
}
