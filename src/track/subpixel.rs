//! The sub-pixel edge reading of HED-PF: where the edge map says the edge is, the image
//! says, to a small fraction of a pixel and linearly, how far it has moved; the particle
//! filter then reads a field built from that measurement instead of the map itself.
//!
//! Why. A camera integrates light over each pixel's area, so a perfectly sharp edge at
//! position c gives pixel values that are piecewise linear in c, with kinks whenever the
//! edge crosses a pixel boundary; every linear filter of them (the edge model's
//! derivative-of-Gaussian bank included) inherits those kinks, and any non-linear reading
//! of the result (a sigmoid, the likelihood of eq. 17, a peak fit) turns them into a bias
//! that depends on where the edge sits within its pixel: peak locking. For motions of
//! hundredths of a pixel about one position that is a gain error of 10–30 %.
//!
//! What is exactly linear is the area itself. Along one line of pixels across an edge
//! that steps from level A (low indices) to level B, the normalised sum
//! S = Σ_k (I_k − A)/(B − A) over a window [k0, k1] that holds the whole transition is
//! k1 + 1 − c, whatever the lens blur (any blur that conserves light) and whatever c's
//! sub-pixel phase. So each line's edge position is c = k1 + 1 − S, with no table, fit or
//! interpolation. The edge map chooses the edge (the ridge nearest the ROI's centre, which
//! is where a user draws the ROI), its direction and the lines that see it; the first
//! frame fixes each line's window; after that only sums are taken, each frame twice: about
//! the prediction, then about the other lines' fit, so that few plateau pixels are read.
//! The levels are means over every frame read (per line, and per pixel near the edge
//! from the frames where it lay clear of it), so that neither their noise nor a
//! pixel's own shade moves the reading.
//!
//! The lines' displacements since the first frame are combined by a robust straight-line
//! fit along the edge (Tukey's biweight, weights by contrast²), so lines crossed by an
//! occluder, a clipped highlight or clutter count little or nothing; a line whose window
//! holds a saturated pixel is left out of that frame. The filter then reads, instead of
//! the map, a plane: its value at a point is T + σ_RGB·d/s in 255ths, d the point's
//! signed distance across the located edge. Bilinear interpolation reproduces a plane
//! exactly, so the likelihood of eq. 17 becomes exp(−d²/2s²) around the located edge at
//! every sub-pixel phase: narrow (s = `edge_sigma_px`), so the cloud and its Monte Carlo
//! error are small, and without the pixel-centre locking a narrow likelihood gives on
//! the map itself.

use super::Direction;
use super::GrayView;
use super::median_in;
use super::particle_filter::{EdgeView, FilterParams};
use crate::raster::blurred_overlap;

impl Across {
    /// An ROI's extent across the edge and along it (its lines), px.
    pub fn extents(self, roi_w: usize, roi_h: usize) -> (usize, usize) {
        match self {
            Across::Y => (roi_h, roi_w),
            Across::X => (roi_w, roi_h),
        }
    }

    /// The direction of motion an edge across this axis measures.
    pub fn direction(self) -> Direction {
        match self {
            Across::Y => Direction::Y,
            Across::X => Direction::X,
        }
    }
}

impl From<Direction> for Across {
    fn from(d: Direction) -> Self {
        match d {
            Direction::X => Across::X,
            Direction::Y => Across::Y,
        }
    }
}

/// Which of the ROI's axes runs across its edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Across {
    /// A horizontal edge: lines are the ROI's columns; the edge's position is a y.
    Y,
    /// A vertical edge: lines are rows; the position is an x.
    X,
}

/// One line of pixels across the edge.
#[derive(Debug, Clone)]
struct Line {
    /// Its position along the edge, ROI pixels (the line's centre).
    along: f64,
    /// Its index along the edge in crop pixels.
    along_px: usize,
    /// First pixel of the window, crop pixels across the edge (the window is
    /// `lo + hi + 1` long and moves only when the edge nears its end).
    start: usize,
    /// Levels before (low indices) and after the edge: the means of the level pixels
    /// beside the window over the frames read so far (those of the first frame until a
    /// frame is read). In low light one frame's three pixels a side set the step's size
    /// to ±15 % a line (σ 3 on a step of 16), a gain error of 3–4 % an ROI; averaged
    /// over the frames it shrinks as 1/√frames.
    low: f64,
    high: f64,
    /// Sums of the level pixels' frame means, and the frames summed.
    level_sums: (f64, f64),
    level_frames: u32,
    /// Per pixel across (crop index): the sums of its values in the frames where it lay
    /// wholly before, and wholly after, the edge, and how many. A pixel next to the
    /// transition, read in some frames and taken for plateau in others, must read its
    /// own plateau value as 0 or 1 exactly, or the switch moves the reading by its
    /// difference from the line's levels (clutter, shading: in low light a gray level
    /// is 0.06 px a line) in step with the motion, a gain error of several per cent.
    plateau: Vec<[(f64, u32); 2]>,
    /// The edge's position across in the first frame, ROI pixels: read again with every
    /// frame's levels, from that frame's pixels, so that a displacement is always two
    /// readings with the same levels.
    first: f64,
    /// The first frame's window: its start, its pixels, and the position (crop pixels)
    /// its plateaus are taken about.
    first_start: usize,
    first_pixels: Vec<f32>,
    first_about: f64,
    /// Weight in the fit: contrast², the first frame's until the blur is refitted (see
    /// [`EdgeReading::add_blur_evidence`]), then with the levels learned so far. The first
    /// frame's levels alone put a faint step's weights anywhere in 0.6–2.1× their mean
    /// (σ 3 on 24 levels, three pixels a side), and the fit's variance 10 % above the
    /// plain mean's. (The refit is left on the first frame's: with the learned ones, the
    /// clutter test's patch tipped the sharp step's misfit from 1.5 to 2.3 of noise's
    /// spreads beyond σ 0.25's, past the two that then read a blur; see [`BLUR_NOISES`].)
    weight: f64,
    /// The sum of the line's residuals about the frames' fits, and how many: see
    /// [`Line::offset_from_first`].
    residuals: (f64, u32),
    /// The line's displacements d against the frames' fits F at it, for its gain (see
    /// [`EdgeReading::judge_gains`]): frames, Σd, ΣF, Σd², ΣF², ΣdF.
    gain_sums: [f64; 6],
    /// Its gain against the other lines' where it disagrees with theirs (see
    /// [`EdgeReading::judge_gains`]), 1 where it agrees, 0 where it is left out of the
    /// fits: the fits take its displacement over this, weighted by its square.
    gain: f64,
}

/// What the reading found in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Located {
    /// The edge's displacement across itself since the first frame at the ROI's centre
    /// along the edge (px) and its slope along the edge (px/px).
    pub offset: f64,
    pub slope: f64,
    /// Standard error of `offset` from the scatter of the lines about the fit.
    pub std_err: f64,
    /// Lines that counted (robust weight above a half); 0 when too few could be read
    /// and the last position is held.
    pub lines_used: usize,
    /// The robust scale of the lines about the fit, px (0 when held).
    pub scale: f64,
}

/// Why an ROI cannot be read at sub-pixel level (it is then read on the map).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Unreadable {
    NoEdge,
    /// Two edges the reading cannot tell apart (see [`choose_edge`]).
    Ambiguous(Ambiguity),
    /// Fewer than [`MIN_LINES`] lines could be read: of those that see the edge, these
    /// many had a clipped pixel in their window, and these a step below
    /// [`MIN_CONTRAST`].
    TooFewLines {
        clipped: usize,
        faint: usize,
    },
    /// The edge is seen, and readable, on only `lines` of the ROI's `along` lines (fewer
    /// than a quarter): something static hides the rest.
    Hidden {
        lines: usize,
        along: usize,
    },
    /// A magnified crop's ridge is as narrow as a sharp edge's (see [`super::ridge`]).
    Sharp,
}

/// The reading of one ROI, set up on its first frame.
#[derive(Debug, Clone)]
pub struct EdgeReading {
    /// The line the lines are fitted to, frame to frame, and the filter's field.
    follow: Follow,
    /// The window's reach before (low indices) and after the line's ridge pixel, px: the
    /// parameters' half-length, less on a side where another edge lies near.
    lo: usize,
    hi: usize,
    /// Level pixels beside the window, before and after.
    level_lo: usize,
    level_hi: usize,
    lines: Vec<Line>,
    /// What the first frame showed: the chosen edge and any others, the lines' median
    /// contrast (gray levels) and how many lines see the edge.
    pub setup: Setup,
    /// The lens blur σ, px, fitted on the first frame and again after [`BLUR_FRAMES`]:
    /// it sets how far the edge's transition reaches (see [`reach_of`]).
    blur: f64,
    /// How far from the first frame's position its plateaus begin: the setup's reach and
    /// [`SLACK_PX`], fixed, so that the reference stays the same reading as the reach is
    /// refined.
    first_margin: f64,
    /// The lines' profiles over the first [`BLUR_FRAMES`] frames: by each pixel's
    /// distance from the edge, in bins of [`BLUR_BIN_PX`] (the middle bin's lower end at
    /// 0), the sums of weight, weight·f and weight·f², and the pixels.
    blur_bins: Vec<[f64; 4]>,
    /// Those frames' lines, kept until the blur is refitted on them.
    blur_evidence: Vec<BlurEvidence>,
    blur_frames: u32,
    /// The standard deviation of the error of the positions the bins are taken about,
    /// px: the binned profile is a step blurred by it and by the lens.
    smear: f64,
}

/// One line of one frame, kept for the blur's refit (see
/// [`EdgeReading::add_blur_evidence`]).
#[derive(Debug, Clone)]
struct BlurEvidence {
    /// The line's index, its reading (ROI pixels across) and the frame's fit at it
    /// (displacement, px) with the fit's standard error.
    line: usize,
    read: f64,
    fitted: f64,
    fit_err: f64,
    /// The frame's fit at the ROI's centre (px).
    offset: f64,
    /// The window's first pixel (crop index) and its pixels' values (made fractions of
    /// the step at the refit, with the line's levels then).
    start: usize,
    values: Vec<f64>,
}

/// Frames of a line's levels a pixel's own plateau mean is weighed against: its levels
/// are (n·own mean + PRIOR_FRAMES·line's level) / (n + PRIOR_FRAMES) after n frames, so
/// they move from the line's to its own smoothly, without a step in the reading.
const PRIOR_FRAMES: f64 = 16.0;

/// Frames of no residual a line's [`Line::offset_from_first`] is weighed against.
const RESIDUAL_PRIOR_FRAMES: f64 = 4.0;
/// A line's residual about a frame's fit counts toward its offset from its first reading
/// only within this, px: beyond it the line read something else that frame (an occluder's
/// edge, a clipped highlight).
const RESIDUAL_LIMIT_PX: f64 = 1.0;

impl Line {
    /// The levels pixel `c` (crop index) is read between: its own plateau means, weighed
    /// against those of its neighbour on each side (before it for the level before the
    /// edge, after it for the level after), which are weighed against the line's. The
    /// pixel that holds a slowly moving edge is never wholly on either side, and its two
    /// parts show its neighbours' levels more nearly than the line's, 4–7 px away: on
    /// the line's, with the second pass's window narrowed to the transition, low light's
    /// `top_01` at seed 1 read 0.50 of its motion (TRAC 0.12; 0.27 on the neighbours').
    fn levels_at(&self, c: usize) -> (f64, f64) {
        let own = |(sum, n): (f64, u32), prior: f64| {
            (sum + PRIOR_FRAMES * prior) / (f64::from(n) + PRIOR_FRAMES)
        };
        let [low, high] = self.plateau[c];
        let before = c
            .checked_sub(1)
            .map_or(self.low, |b| own(self.plateau[b][0], self.low));
        let after = self
            .plateau
            .get(c + 1)
            .map_or(self.high, |a| own(a[1], self.high));
        (own(low, before), own(high, after))
    }

    /// How far the line's edge lies from its first reading, beyond the fit's
    /// displacement: the mean of its residuals about the fits so far, shrunk toward 0 as
    /// if [`RESIDUAL_PRIOR_FRAMES`] frames had read none. The first reading has one
    /// frame's noise (0.13 px a line in low light), the same in every frame; subtracted,
    /// the lines the fit weighs are each other's straight line but for this frame's
    /// noise, so a line the robust weights turn down or up for a frame no longer moves
    /// the fit by its first reading's error, and the second pass's window centres on
    /// where the line's edge is, not on where its first frame put it.
    fn offset_from_first(&self) -> f64 {
        let (sum, n) = self.residuals;
        sum / (f64::from(n) + RESIDUAL_PRIOR_FRAMES)
    }

    /// The most of the motion the line can read: its reading is a pixel's change over
    /// its levels' step, and the pixel the edge crosses changes by at most the beam's
    /// level against black or white, whichever lies further from it. Which of the two
    /// levels is the beam's is not known, so the bound takes the wider: a step of 160
    /// between 40 and 200 reads at most 215 / 160 = 1.34 of the motion.
    fn max_gain(&self) -> f64 {
        let (dark, light) = (self.low.min(self.high), self.low.max(self.high));
        let step = light - dark;
        if step > 0.0 {
            light.max(FULL_SCALE - dark) / step
        } else {
            f64::INFINITY
        }
    }

    /// Adds this frame's pixels that lie wholly before or after the edge at `at` (crop
    /// pixels), by more than `clear`, to their own plateau means.
    fn add_plateaus(
        &mut self,
        at: f64,
        clear: f64,
        from: usize,
        to: usize,
        px: &impl Fn(usize) -> f32,
    ) {
        for c in from..to.min(self.plateau.len()) {
            let d = c as f64 + 0.5 - at;
            let side = if d < -clear {
                0
            } else if d > clear {
                1
            } else {
                continue;
            };
            let p = &mut self.plateau[c][side];
            p.0 += px(c) as f64;
            p.1 += 1;
        }
    }

    /// Adds this frame's level pixels beside the window (unless one is clipped or the
    /// window has moved to the crop's end) to the levels' means.
    fn add_levels(
        &mut self,
        level_lo: usize,
        level_hi: usize,
        len: usize,
        crop_across: usize,
        px: &impl Fn(usize) -> f32,
    ) {
        let (Some(from), to) = (
            self.start.checked_sub(level_lo),
            self.start + len + level_hi,
        ) else {
            return;
        };
        if to > crop_across || (from..to).any(|c| !(DARK..BRIGHT).contains(&px(c))) {
            return;
        }
        let mean = |a: usize, n: usize| (a..a + n).map(|c| px(c) as f64).sum::<f64>() / n as f64;
        self.level_sums.0 += mean(from, level_lo);
        self.level_sums.1 += mean(self.start + len, level_hi);
        self.level_frames += 1;
        let n = f64::from(self.level_frames);
        (self.low, self.high) = (self.level_sums.0 / n, self.level_sums.1 / n);
    }
}

/// The pixels of the line `along_px` of `gray` across the edge, by index across.
fn line_pixels<'a>(
    gray: &'a GrayView<'_>,
    across: Across,
    along_px: usize,
) -> impl Fn(usize) -> f32 + 'a {
    move |c| match across {
        Across::Y => gray.data[c * gray.width + along_px],
        Across::X => gray.data[along_px * gray.width + c],
    }
}

/// Fewest lines a reading needs.
pub const MIN_LINES: usize = 3;
/// Pixels on each side of a window whose mean gives a level.
const LEVEL_PX: usize = 3;
/// Smallest |B − A| for a line to count, gray levels.
pub const MIN_CONTRAST: f64 = 8.0;
/// The window moves by whole pixels once the edge is this far from its centre, px.
const RECENTRE_PX: f64 = 1.0;
/// Values at or beyond these are taken as clipped.
const DARK: f32 = 0.5;
const BRIGHT: f32 = 254.5;
/// The frames' full scale, gray levels (frames of more than 8 bits are scaled to it).
const FULL_SCALE: f64 = 255.0;
/// How far beyond its reach and the fits' misses an edge may be from
/// its predicted position and still be read whole, px. A pixel of the transition taken
/// for plateau pulls the reading toward the prediction, which overshoots at turning
/// points: on the sharp square's 0.7 px motion a slack of 0.1 px read the amplitude
/// 0.2 % large, 0.25 px 0.07 %, 0.4 px 0.01–0.02 % (and RMSE 0.0031 / 0.0030 px).
const SLACK_PX: f64 = 0.4;
/// A window whose mean profile misses the best blurred step by more than this many times
/// the profile's noise variance holds a second, static step (see [`EdgeReading::new`]).
/// In low light (σ 3 on a step of 32) noise alone passed 4×, and narrowed windows that
/// needed no narrowing: 10×, and at least a mean squared misfit of 0.004 (a 1-pixel step
/// of a third of the contrast on a third of the lines of a 9-pixel window).
const STATIC_STEP_NOISES: f64 = 10.0;
const STATIC_STEP_MISFIT: f64 = 0.004;
/// Floor of the robust scale of the lines' residuals, px.
const SCALE_FLOOR: f64 = 0.005;
/// Frames the typical robust scale of a reading's lines is averaged over (see
/// [`Follow`]).
const SCALE_MEMORY_FRAMES: f64 = 20.0;
/// How far beyond its reach and three times its fit's error an edge may be from the
/// frame's first fit in the second pass: half the lens blur σ (so that a pixel taken for
/// plateau holds at most Φ(−3.5) of a blurred step), nothing for a sharp edge, whose
/// transition ends half a pixel from it. Each 0.1 px of slack widens a line's read pixels
/// by 0.2 px: with 0.1 px for every edge, low light's ROIs over four seeds read 7 % more
/// noise variance.
const REREAD_SLACK_SIGMAS: f64 = 0.5;
/// The lens blurs tried, σ = 0.05·i px for i in 0..31 (to 1.5 px), and the frames whose
/// lines refine the first frame's fit of it. One frame's mean profile over 15 lines in
/// low light (σ 3 on a step of 16) fitted σ up to 0.4 px to perfectly sharp edges, and
/// every 0.1 px of σ reads 0.6 px more of noise per line; fitted on each line at its own
/// position, over 32 frames, the noise averages out.
const BLUR_STEPS: usize = 31;
const BLUR_FRAMES: u32 = 32;
/// The bins of a pixel's distance from the edge that the blur is fitted on, px (a bin's
/// spread is that of a blur of 0.006 px).
const BLUR_BIN_PX: f64 = 0.02;
/// The sharpest blur whose profile misfits the lines' by at most this many of noise's
/// standard deviations more than the best blur's sets the reach. The best alone read σ
/// 0.05–0.2 px on half of low light's perfectly sharp edges, by misfits within noise of the
/// sharp step's, and each 0.1 px of it widens a line's read pixels by 0.6 px. Within two, 4
/// of the 160 low-light ROIs over scene seeds 0–9 read σ 0.10–0.30 on a sharp edge (seed
/// 6's `top_14`: bright clutter behind the beam, a step of 19 levels; its lines read
/// 1.3–1.5 times the noise they read at σ 0), and the weakest mode's MAC lost 0.003–0.023
/// (seeds 3, 6 and 7); within three (and [`MOVING_BLUR_NOISES`] as it was), behind the lens
/// (σ 0.5) the beam's worst MAC moved by −0.0003 … +0.0004 over those seeds.
const BLUR_NOISES: f64 = 3.0;
/// How many of noise's spreads the pixels' changes must rule the binned blur out by
/// for their own sharpest fitting blur to be taken (see [`EdgeReading::moving_blur`]).
/// Not [`BLUR_NOISES`]: a wider margin here keeps a binned blur that static clutter
/// made (low light, scene seed 2: worst MAC 0.9896 → 0.9803 at three).
const MOVING_BLUR_NOISES: f64 = 2.0;

/// A line whose pixels within [`OUTLIER_NEAR_PX`] of the edge misfit the fitted blurred
/// step, weighted, by more than this many times the lines' median is left out of the
/// blur's fit, in up to [`OUTLIER_ROUNDS`] rounds (see [`EdgeReading::add_blur_evidence`]).
/// On noise alone the lines' misfits lie within 0.5–1.4× their median; a static step a
/// pixel from the edge read 4–13×.
const OUTLIER_MISFITS: f64 = 3.0;
/// Where a blur of up to σ 0.3 px differs from a sharp step, and static clutter beside the
/// edge shows, px from it.
const OUTLIER_NEAR_PX: f64 = 1.5;
/// Rounds of leaving lines out: each refit's blur is sharper, and shows lines the wider
/// one hid.
const OUTLIER_ROUNDS: usize = 3;

/// A line's gain is judged once it has this many frames and its standard error is at
/// most [`GAIN_MAX_SE`]; it disagrees with the others' when it lies further than
/// [`GAIN_TOLERANCE`] and [`GAIN_SES`] of its standard errors from their trend along the
/// edge, and is then read at its own gain if at least [`GAIN_MAJORITY`] of the judged
/// lines that 8-bit levels leave possible agree (see [`EdgeReading::judge_gains`]).
const GAIN_MIN_FRAMES: f64 = 50.0;
const GAIN_MAX_SE: f64 = 0.02;
const GAIN_TOLERANCE: f64 = 0.08;
const GAIN_SES: f64 = 4.0;
const GAIN_MAJORITY: f64 = 2.0 / 3.0;
/// A disagreeing line's gain against the others' is divided out within this range, and
/// the line left out beyond it.
const GAIN_RANGE: (f64, f64) = (0.2, 3.0);

/// The fraction of a step blurred by σ `sigma` that a pixel whose centre lies `x` px
/// past the edge holds.
fn step_fraction(x: f64, sigma: f64) -> f64 {
    blurred_overlap(x - 0.5, x + 0.5, 0.0, f64::MAX, sigma)
}

fn blur_of(i: usize) -> f64 {
    0.05 * i as f64
}

/// How far the transition of an edge behind a lens blur of σ `blur` reaches from it, px:
/// half a pixel (the pixel that holds a sharp edge) and three times the blur.
fn reach_of(blur: f64) -> f64 {
    0.5 + 3.0 * blur
}

/// The unbiased variance of `n` ≥ 2 values from their sum and sum of squares (never
/// negative).
fn sample_variance(sum: f64, sum2: f64, n: u32) -> f64 {
    let n = f64::from(n);
    ((sum2 - sum * sum / n) / (n - 1.0)).max(0.0)
}

/// A line's frame fits over the blur's evidence, as they are binned about (see
/// [`EdgeReading::add_blur_evidence`]): their mean, the factor their departures from it
/// are shrunk by, and the variance of the error left in the shrunk fits (px²).
#[derive(Debug, Clone, Copy)]
struct Shrunk {
    mean: f64,
    factor: f64,
    error: f64,
}

/// The lines' smoothed positions about the fits (`smoothed`, of the lines `kept`, whose
/// readings about the fits are `about`: sums, sums of squares, counts) shrunk toward their
/// weighted mean by how much of their spread is the edge's own shape rather than their
/// error: a straight edge's lines all lie on the fits, and the scatter of their estimated
/// positions, binned about, flattened the profile as the fits' error did (see
/// [`EdgeReading::add_blur_evidence`]). The smoothed positions' error is taken as the
/// quadratic's: 3 / lines of the lines' mean error variance.
fn shrunk_along(
    lines: &[Line],
    about: &[(f64, f64, u32)],
    kept: &[bool],
    smoothed: &[f64],
) -> Vec<f64> {
    let (mut w, mut wp, mut wpp, mut werr, mut count) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (((l, &(sum, sum2, n)), &k), &p) in lines.iter().zip(about).zip(kept).zip(smoothed) {
        if !k || n < 2 || !p.is_finite() {
            continue;
        }
        w += l.weight;
        wp += l.weight * p;
        wpp += l.weight * p * p;
        werr += l.weight * sample_variance(sum, sum2, n) / f64::from(n);
        count += 1.0;
    }
    if w <= 0.0 || count < 4.0 {
        return smoothed.to_vec();
    }
    let mean = wp / w;
    let var = (wpp / w - mean * mean).max(0.0);
    let err = 3.0 / count * werr / w;
    let factor = if var > 0.0 {
        ((var - err) / var).max(0.0)
    } else {
        1.0
    };
    smoothed
        .iter()
        .map(|p| mean + factor * (p - mean))
        .collect()
}

impl EdgeReading {
    /// Sets the reading up on the first frame's crop and edge map: the ROI's across axis,
    /// the ridge to follow, and per line its window and levels. The window's half-length
    /// is `params.window_px` (default 4: the transition of a lens blur up to σ ≈ 0.8 px
    /// plus a pixel of motion before the window moves).
    pub fn new(
        gray: &GrayView<'_>,
        map: &EdgeView<'_>,
        roi_w: usize,
        roi_h: usize,
        params: &FilterParams,
        given: Option<Across>,
    ) -> Result<Self, Unreadable> {
        let half = params.window_px as usize;
        let first = FirstEdge::find(map, roi_w, roi_h, given)?;
        let (across, (profile, other_axis)) = (first.across, first.profiles());
        let (n_across, n_along) = across.extents(roi_w, roi_h);
        let ridge = first.choice.ridge;
        // Each side's window and level pixels, short of any other edge on that side by
        // two pixels (its own transition and motion).
        let side = |room: Option<usize>| -> (usize, usize) {
            match room {
                Some(room) if room < half + LEVEL_PX => {
                    let level = LEVEL_PX.min(room.saturating_sub(2).max(1));
                    ((room.saturating_sub(level)).clamp(1, half), level)
                }
                _ => (half, LEVEL_PX),
            }
        };
        // The map's other edges and the image's other steps: the windows and levels
        // stay clear of both (see [`image_steps`]).
        let mut others = first.choice.others.clone();
        for o in image_steps(gray, across, roi_w, roi_h, ridge) {
            if others.iter().all(|&p| p.abs_diff(o) >= MIN_SEPARATION_PX) {
                others.push(o);
            }
        }
        others.sort_unstable();
        let at = |a: usize, c: usize| map_at(map, across, a, c);
        // The ridge line by line: each line's map maximum within 3 px of the profile's
        // ridge nearest it (see [`nearest_maximum`]), a robust straight line through those
        // weighed by their strength (so a slanted edge is followed, and a line where an
        // occluder's edge is stronger does not lead its neighbours astray), then each
        // line's strongest value within a pixel of it.
        let search = |a: usize, near: usize, reach: usize| {
            strongest_in(|c| at(a, c), around(near, reach, n_across))
        };
        let mid = n_along as f64 / 2.0;
        let low = profile.iter().copied().fold(f32::MAX, f32::min);
        let rough: Vec<(f64, f64, f64)> = (0..n_along)
            .map(|a| {
                let r = nearest_maximum(|c| at(a, c), n_across, ridge, 3, low);
                // Weighed by the ridge's strength: a line behind an occluder has none.
                let strength = (at(a, r) - low).max(0.0) as f64;
                (a as f64 + 0.5 - mid, r as f64, strength * strength)
            })
            .collect();
        let trend = robust_line(&rough, 0.0);
        let ridges: Vec<usize> = (0..n_along)
            .map(|a| {
                let u = a as f64 + 0.5 - mid;
                let near = (trend.offset + trend.slope * u)
                    .round()
                    .clamp(0.0, (n_across - 1) as f64) as usize;
                search(a, near, 1)
            })
            .collect();
        let peaks: Vec<f32> = (0..n_along).map(|a| at(a, ridges[a])).collect();
        // Each line's centre on the image's own step where the map's ridge has slid off
        // it (see [`steepest_step`]). A learned model's map can stay high over several
        // pixels beside an edge (between a beam and a bright bar 5 px above it, across a
        // wire), and a window centred on the map's ridge there reached the bar; the area
        // read is the image's, so its step is what the window must hold.
        let ridges: Vec<usize> = ridges
            .iter()
            .enumerate()
            .map(|(a, &r)| steepest_step(gray, across, a, n_across, r, ridge))
            .collect();
        let mut sorted = peaks.clone();
        sorted.sort_by(f32::total_cmp);
        let median = sorted[sorted.len() / 2];
        let floor = sorted[0].min(profile.iter().copied().fold(f32::MAX, f32::min));
        // The room each side is from the nearer of the profile's ridge and the lines'
        // median centre (of the lines that see the edge, see `build`): a learned map's
        // ridge can stand 2 px into the beam from its step (`hed-student`, a bright bar
        // 5 px above the beam), and rooms taken from it put the level pixels on the bar's
        // moving edge (three ROIs of the distractor scene at seed 0 read TRAC 0.90–0.98
        // where `builtin` read 0.99). Not the extreme centre: behind an occluder a few
        // lines' steps are the occluder's, and a window narrowed to them let a bar ROI's
        // lines pass for the beam's (its TRAC 0.001, kept, and mode 3's MAC 0.85).
        let sees = |a: usize| peaks[a] - floor >= 0.5 * (median - floor);
        let mut centres: Vec<usize> = (0..n_along)
            .filter(|&a| sees(a))
            .map(|a| ridges[a])
            .collect();
        centres.sort_unstable();
        let centre = centres.get(centres.len() / 2).copied().unwrap_or(ridge);
        let (nearest, farthest) = (centre.min(ridge), centre.max(ridge));
        let before = others.iter().filter(|&&o| o < ridge).max();
        let after = others.iter().filter(|&&o| o > ridge).min();
        let (lo, level_lo) = side(before.map(|&o| nearest.saturating_sub(o + 2)));
        let (hi, level_hi) = side(after.map(|&o| o.saturating_sub(farthest + 2)));

        let (crop_across, along_off, across_off) = match across {
            Across::Y => (gray.height, gray.roi_x, gray.roi_y),
            Across::X => (gray.width, gray.roi_y, gray.roi_x),
        };
        let px = |a: usize, c: usize| match across {
            Across::Y => gray.data[c * gray.width + a],
            Across::X => gray.data[a * gray.width + c],
        };
        // An edge seen on fewer than a quarter of the ROI's lines is mostly hidden (an
        // occluder over the ROI): what is left of it is not read, and the series is
        // unusable (`Hidden`). Read, 3 lines of 15 beside a bar gave TRAC 0.88 where its
        // neighbours read 0.99, and cost the weakest mode's shape more than it gave;
        // read on the map instead, the cloud slid along the bar's edges, 3.5 px in a
        // second on a beam that moved 0.1 px.
        let fewest = fewest_lines(n_along);
        let too_few = |lines: usize, clipped: usize, faint: usize| {
            if lines >= MIN_LINES {
                Unreadable::Hidden {
                    lines,
                    along: n_along,
                }
            } else {
                Unreadable::TooFewLines { clipped, faint }
            }
        };
        // The lines that see the edge, each with its window (`lo` before its centre pixel,
        // `hi` after; the centre `shift` px from the line's ridge) and the levels beside
        // it; and how many were clipped or faint.
        let build = |shift: isize, lo: usize, hi: usize| -> (Vec<Line>, usize, usize) {
            let len = lo + hi + 1;
            let mut lines = Vec::new();
            let (mut clipped_lines, mut faint_lines) = (0, 0);
            for (a, &line_ridge) in ridges.iter().enumerate() {
                // A line whose ridge is much weaker than the median one does not see the edge.
                if !sees(a) {
                    continue;
                }
                let Some(centre) = (line_ridge + across_off).checked_add_signed(shift) else {
                    continue;
                };
                let Some(start) = centre.checked_sub(lo + level_lo) else {
                    continue;
                };
                if centre + hi + level_hi >= crop_across {
                    continue;
                }
                let along_px = a + along_off;
                let mean = |from: usize, count: usize| {
                    (from..from + count)
                        .map(|c| px(along_px, c) as f64)
                        .sum::<f64>()
                        / count as f64
                };
                let (low, high) = (mean(start, level_lo), mean(centre + hi + 1, level_hi));
                let clipped = (start..=centre + hi + level_hi)
                    .any(|c| !(DARK..BRIGHT).contains(&px(along_px, c)));
                if clipped {
                    clipped_lines += 1;
                    continue;
                }
                if (high - low).abs() < MIN_CONTRAST {
                    faint_lines += 1;
                    continue;
                }
                let mut line = Line {
                    along: a as f64 + 0.5,
                    along_px,
                    start: centre - lo,
                    low,
                    high,
                    level_sums: (0.0, 0.0),
                    level_frames: 0,
                    plateau: vec![[(0.0, 0); 2]; crop_across],
                    first: 0.0,
                    first_start: centre - lo,
                    first_pixels: (centre - lo..centre - lo + len)
                        .map(|c| px(along_px, c))
                        .collect(),
                    first_about: 0.0,
                    weight: (high - low) * (high - low),
                    residuals: (0.0, 0),
                    gain_sums: [0.0; 6],
                    gain: 1.0,
                };
                line.first = position(&line, line.start, len, 0.0, f64::INFINITY, |c| {
                    px(along_px, c)
                }) - across_off as f64;
                lines.push(line);
            }
            (lines, clipped_lines, faint_lines)
        };
        // How far the transition reaches from the edge: the lens blur σ whose profile of
        // a step best matches the lines' mean profile (each line's f over its window, at
        // the mean sub-pixel position; the lines' noise averages out), from 0 to 1.5 px by
        // 0.05. A slanted edge's lines mix phases, which reads as more blur: wider, safe.
        // With it, the mean squared misfit per pixel.
        let blur = |lines: &[Line], len: usize| -> (f64, f64) {
            let mut mean = vec![0.0; len];
            let mut at = 0.0;
            for l in lines {
                let span = l.high - l.low;
                for (k, m) in mean.iter_mut().enumerate() {
                    *m += (px(l.along_px, l.start + k) as f64 - l.low) / span / lines.len() as f64;
                }
                at += (l.first + across_off as f64 - l.start as f64) / lines.len() as f64;
            }
            let misfit = |sigma: f64| -> f64 {
                (0..len)
                    .map(|k| {
                        let model = blurred_overlap(k as f64, k as f64 + 1.0, at, f64::MAX, sigma);
                        (mean[k] - model).powi(2)
                    })
                    .sum::<f64>()
                    / len as f64
            };
            let sigma = (0..BLUR_STEPS)
                .map(blur_of)
                .min_by(|&a, &b| misfit(a).total_cmp(&misfit(b)))
                .expect("a non-empty grid");
            (sigma, misfit(sigma))
        };
        let (lines, clipped_lines, faint_lines) = build(0, lo, hi);
        if lines.len() < fewest {
            return Err(too_few(lines.len(), clipped_lines, faint_lines));
        }
        let (sigma, misfit) = blur(&lines, lo + hi + 1);
        // Something static right beside the edge (clutter the beam passes in front of)
        // makes a second step inside the window that no blurred step fits: the window's
        // levels are then the far background's, not the pixels the moving edge uncovers,
        // and the reading's gain is the moving step's share of the whole (0.54 for a
        // 70-level step on a 130-level window: one ROI of a user's cantilever read 0.70).
        // The window is then narrowed, each side to the largest reach whose profile a
        // blurred step fits to the mean profile's noise, so that the levels are the
        // pixels beside the moving step.
        let noise = {
            let (mut sum, mut count) = (0.0, 0usize);
            for l in &lines {
                for (from, n, level) in [
                    (l.start - level_lo, level_lo, l.low),
                    (l.start + lo + hi + 1, level_hi, l.high),
                ] {
                    for c in from..from + n {
                        sum += (px(l.along_px, c) as f64 - level).powi(2);
                    }
                    count += n.saturating_sub(1);
                }
            }
            let contrast = median_contrast(&lines);
            // At least an 8-bit camera's quantisation noise, 1/12 gray level².
            (sum / count.max(1) as f64).max(1.0 / 12.0) / (contrast * contrast * lines.len() as f64)
        };
        // The narrowed window (shift, lo, hi) and its blur, where one is needed.
        let mut narrowed = None;
        if misfit > (STATIC_STEP_NOISES * noise).max(STATIC_STEP_MISFIT) {
            // Every window of at least 3 pixels inside the first one, centred within
            // 2 px of the ridge (the map's ridge lies between the two steps): of those
            // that fit about as well as the best (1.5× its misfit, or the noise), the
            // widest, then the least shifted.
            let mut candidates: Vec<(isize, usize, usize, f64, f64)> = Vec::new();
            for shift in -2isize..=2 {
                for l2 in 1..=lo {
                    for h2 in 1..=hi {
                        let inside = l2 as isize - shift <= lo as isize
                            && h2 as isize + shift <= hi as isize;
                        if !inside {
                            continue;
                        }
                        let (candidate, _, _) = build(shift, l2, h2);
                        if candidate.len() < fewest {
                            continue;
                        }
                        let (s2, m2) = blur(&candidate, l2 + h2 + 1);
                        candidates.push((shift, l2, h2, s2, m2));
                    }
                }
            }
            let least = candidates.iter().map(|c| c.4).fold(f64::INFINITY, f64::min);
            let tolerance = (1.5 * least).max(STATIC_STEP_NOISES * noise);
            if misfit > tolerance {
                narrowed = candidates
                    .into_iter()
                    .filter(|c| c.4 <= tolerance)
                    .min_by(|a, b| {
                        (b.1 + b.2)
                            .cmp(&(a.1 + a.2))
                            .then(a.0.abs().cmp(&b.0.abs()))
                            .then(a.4.total_cmp(&b.4))
                    });
            }
        }
        // Each line's first position read again, and the lines crossed by something
        // static left out; with the transition's reach.
        let finish = |lo: usize, hi: usize, mut lines: Vec<Line>, sigma: f64| {
            let len = lo + hi + 1;
            // A pixel whose centre is 3σ + SLACK_PX beyond the reach of a sharp edge holds
            // Φ(−3.8) ≈ 7e-5 of the transition: taken for plateau, it moves the reading by
            // that much as it crosses the margin. Each σ more reads one more pixel's noise
            // per side: with 4σ the user-drawn lens cantilever's worst ODS MAC was 0.9923
            // and median TRAC 0.9907, with 3σ 0.9963 and 0.9914 (`cargo bench --bench scenes`).
            let reach = reach_of(sigma);
            // Each line's first position read again with its plateaus taken as such: the
            // reference every later frame is compared with, and predicted from.
            for l in &mut lines {
                l.first_about = l.first + across_off as f64;
                l.first = position(l, l.start, len, l.first_about, reach + SLACK_PX, |c| {
                    px(l.along_px, c)
                }) - across_off as f64;
            }
            // A line crossed by a static occluder (a wire, a bar's end) holds pixels that are
            // neither level: the edge passes under them, and the line reads a fraction of its
            // motion. Plateau pixels (wholly beyond the reach from the first
            // position, levels included) must lie within 4 noise σ (at least MIN_CONTRAST)
            // of their level, σ from the median deviation over every line's plateau pixels.
            let plateau = |l: &Line| -> Vec<f64> {
                let c = l.first + across_off as f64;
                (l.start - level_lo..l.start + len + level_hi)
                    .filter_map(|k| {
                        let d = k as f64 + 0.5 - c;
                        let level = if d < -(reach + 0.5) {
                            l.low
                        } else if d > reach + 0.5 {
                            l.high
                        } else {
                            return None;
                        };
                        Some((px(l.along_px, k) as f64 - level).abs())
                    })
                    .collect()
            };
            let mut deviations: Vec<f64> = lines.iter().flat_map(plateau).collect();
            deviations.sort_by(f64::total_cmp);
            let sigma_n = deviations
                .get(deviations.len() / 2)
                .map_or(0.0, |m| 1.4826 * m);
            let tolerance = (4.0 * sigma_n).max(MIN_CONTRAST);
            let before = lines.len();
            lines.retain(|l| plateau(l).iter().all(|&d| d <= tolerance));
            // And a line whose final window or levels hold a second step (see
            // [`two_steps`]): a static step where the window meets its levels is no
            // plateau pixel off its level, but it is read as part of the edge's.
            lines.retain(|l| {
                let (from, to) = (l.start - level_lo, l.start + len + level_hi);
                !two_steps(|c| px(l.along_px, c), from, to, step_floor(sigma_n))
            });
            let crossed = before - lines.len();
            (lines, crossed)
        };
        // The narrowed windows, unless they leave too few lines: then the first ones.
        let narrowed = narrowed.and_then(|(shift, l2, h2, s2, _)| {
            let (lines, crossed) = finish(l2, h2, build(shift, l2, h2).0, s2);
            (lines.len() >= fewest).then_some((l2, h2, lines, crossed, s2))
        });
        let (lo, hi, lines, crossed, blur) = match narrowed {
            Some(n) => n,
            None => {
                let (lines, crossed) = finish(lo, hi, lines, sigma);
                (lo, hi, lines, crossed, sigma)
            }
        };
        if lines.len() < fewest {
            return Err(too_few(lines.len(), clipped_lines, faint_lines + crossed));
        }
        let len = lo + hi + 1;
        let centre = n_along as f64 / 2.0;
        let points: Vec<(f64, f64, f64)> = lines
            .iter()
            .map(|l| (l.along - centre, l.first, l.weight))
            .collect();
        let fit = robust_line(&points, 0.0);
        let setup = Setup {
            ridge,
            crossed,
            crossing: strong_peaks(other_axis, 0.2),
            others,
            contrast: median_contrast(&lines),
            lines: lines.len(),
            along: n_along,
        };
        Ok(Self {
            // As if the fits had missed by 0.13 px: the first frames read generously.
            follow: Follow::new(
                across,
                (fit.offset, fit.slope),
                centre,
                0.018,
                roi_w,
                roi_h,
                params,
                params.edge_sigma_px,
            ),
            lo,
            hi,
            level_lo,
            level_hi,
            lines,
            setup,
            blur,
            first_margin: reach_of(blur) + SLACK_PX,
            blur_bins: vec![[0.0; 4]; 2 * ((len + 1) as f64 / BLUR_BIN_PX) as usize],
            blur_evidence: Vec::new(),
            blur_frames: 0,
            smear: 0.0,
        })
    }

    /// The axis across the edge.
    pub fn across(&self) -> Across {
        self.follow.across
    }

    /// Reads one frame's crop (the first frame included) and returns the field for the
    /// filter: a map the size of the ROI plus a pixel on every side.
    pub fn read(&mut self, gray: &GrayView<'_>) -> (Located, EdgeView<'_>) {
        let across = self.follow.across;
        let (across_off, crop_across) = match across {
            Across::Y => (gray.roi_y, gray.height),
            Across::X => (gray.roi_x, gray.width),
        };
        let len = self.lo + self.hi + 1;
        // This frame's fit predicted from the last two, and how far an edge may be from
        // it: its reach, SLACK_PX, and three times the fits' rms miss.
        let (offset_p, slope_p) = self.follow.predicted();
        let reach = reach_of(self.blur);
        let margin = reach + SLACK_PX + 3.0 * self.follow.miss.sqrt();
        // Pass 1: each line read about the prediction, with room for its misses.
        let mut read = Vec::with_capacity(self.lines.len());
        for (i, line) in self.lines.iter_mut().enumerate() {
            let px = line_pixels(gray, across, line.along_px);
            if (line.start..line.start + len).any(|c| !(DARK..BRIGHT).contains(&px(c))) {
                continue;
            }
            line.add_levels(self.level_lo, self.level_hi, len, crop_across, &px);
            if self.blur_frames >= BLUR_FRAMES {
                line.weight = (line.high - line.low).powi(2);
            }
            let first_pixels = &line.first_pixels;
            let first_start = line.first_start;
            line.first = position(
                line,
                first_start,
                len,
                line.first_about,
                self.first_margin,
                |c| first_pixels[c - first_start],
            ) - across_off as f64;
            let u = line.along - self.follow.centre;
            let predicted =
                line.first + line.offset_from_first() + across_off as f64 + offset_p + slope_p * u;
            let c = position(line, line.start, len, predicted, margin, px) - across_off as f64;
            read.push((i, u, c));
        }
        // Pass 2: each line read again about this frame's own fit, which has neither the
        // prediction's overshoot at turning points nor its noise (a constant-velocity
        // step from two noisy fits has √5 times their noise, and its misses at the beam's
        // upper modes, 3 frames a period, are 3 times their amplitude), so only the
        // pixels of the transition and its fit's error are read, not a margin of plateau:
        // each plateau pixel read adds its noise. (In low light pass 1's margin reaches
        // 1.3 px, 2–3 pixels a line; pass 2's 0.6 px.) Each line's displacement is from
        // its first reading and its offset from it.
        let pass = |read: &[(usize, f64, f64)]| -> Vec<(f64, f64, f64)> {
            read.iter()
                .map(|&(i, u, c)| {
                    let line = &self.lines[i];
                    (u, c - line.first - line.offset_from_first(), line.weight)
                })
                .collect()
        };
        // The lines the fits weigh, each displacement over its line's gain against the
        // others' (see [`Self::judge_gains`]), and its weight by the gain's square: its
        // step as the moving edge sees it.
        let agreeing = |read: &[(usize, f64, f64)], points: Vec<(f64, f64, f64)>| {
            points
                .into_iter()
                .zip(read)
                .filter(|(_, r)| self.lines[r.0].gain > 0.0)
                .map(|((u, d, w), r)| {
                    let g = self.lines[r.0].gain;
                    (u, d / g, w * g * g)
                })
                .collect::<Vec<_>>()
        };
        if read.len() > MIN_LINES {
            let first_pass = agreeing(&read, pass(&read));
            let (f1, robust) = robust_fit(&first_pass, SLOPE_PRIOR_PX2, self.follow.typical_scale);
            let margin = reach + REREAD_SLACK_SIGMAS * self.blur + 3.0 * f1.std_err;
            // Each line about the fit of the others: a fit that held this line's own
            // noise would choose its pixels by that noise, and read it again. A line
            // left out of the fits is read about the fit of all.
            let mut others = leave_one_out(&first_pass, &robust, &f1, SLOPE_PRIOR_PX2).into_iter();
            let others: Vec<(f64, f64)> = read
                .iter()
                .map(|r| {
                    if self.lines[r.0].gain == 0.0 {
                        (f1.offset, f1.slope)
                    } else {
                        others.next().unwrap_or((f1.offset, f1.slope))
                    }
                })
                .collect();
            for ((i, u, c), (offset, slope)) in read.iter_mut().zip(others) {
                let line = &self.lines[*i];
                let px = line_pixels(gray, across, line.along_px);
                let predicted =
                    line.first + line.offset_from_first() + across_off as f64 + offset + slope * *u;
                *c = position(line, line.start, len, predicted, margin, px) - across_off as f64;
            }
        }
        // Too few lines this frame (a passing occluder, a clipped highlight): the last
        // reading is held.
        let points = agreeing(&read, pass(&read));
        let fit = self.follow.fit(&points);
        if fit.used > 0 {
            // Each line's displacement against the fit's, for its gain.
            for &(i, _, c) in &read {
                let line = &mut self.lines[i];
                let d = c - line.first - line.offset_from_first();
                let f = fit.offset;
                for (sum, v) in line
                    .gain_sums
                    .iter_mut()
                    .zip([1.0, d, f, d * d, f * f, d * f])
                {
                    *sum += v;
                }
            }
            self.judge_gains();
            if self.blur_frames < BLUR_FRAMES {
                self.add_blur_evidence(gray, &read, fit, len, across_off);
            }
            // Pixels clear of the edge where the fit puts it, by the transition's reach
            // (the blur refitted this frame, if it was) and three times the fit's error,
            // add to their own plateau means. Where the fit puts it is the straight line
            // through the lines' first readings (read again with the levels learned so
            // far, and each line's offset from it) moved by the fit. Not each line's own
            // first reading moved by it: a pixel that holds the edge, once put on a
            // plateau by a first reading a few tenths of a pixel off (one frame's noise
            // in low light), moved that reading further, and the pixel stayed there (on a
            // faint sharp step, lines whose first reading was 0.5 px off, and gains of
            // 1.33); the line through them has that noise over √lines. Nor the first
            // frame's line, read with the first frame's levels: static clutter behind a
            // beam, reaching a pixel beyond its edge, moved that line 0.3 px off the edge
            // (the clutter's pixel read as part of the step), which then put the edge's
            // own pixel on the beam's plateau in the frames where the edge neared its far
            // side, and the pixel's level fell toward its mixed value (gain 1.12 on the
            // unit test's patch; 1.03 about the line read again).
            let clear = reach_of(self.blur) + 3.0 * fit.std_err + 0.05;
            let firsts: Vec<(f64, f64, f64)> = self
                .lines
                .iter()
                .map(|l| {
                    (
                        l.along - self.follow.centre,
                        l.first + l.offset_from_first(),
                        l.weight,
                    )
                })
                .collect();
            let base = robust_line(&firsts, 0.0);
            for &(i, u, c) in &read {
                let line = &mut self.lines[i];
                let residual = c - line.first - fit.offset - fit.slope * u;
                if residual.abs() < RESIDUAL_LIMIT_PX {
                    line.residuals.0 += residual;
                    line.residuals.1 += 1;
                }
                let at =
                    base.offset + fit.offset + (base.slope + fit.slope) * u + across_off as f64;
                let px = line_pixels(gray, across, line.along_px);
                let from = line.start.saturating_sub(self.level_lo);
                let to = line.start + len + self.level_hi;
                line.add_plateaus(at, clear, from, to, &px);
            }
        }
        for &(i, _, c) in &read {
            // Keep the edge inside its window: move the window by whole pixels when the
            // edge has gone more than a pixel from its centre (the reading stays
            // continuous: it does not depend on the window while the window holds the
            // transition).
            let line = &mut self.lines[i];
            let mid = (line.start + self.lo) as f64 + 0.5 - across_off as f64;
            let off = c - mid;
            if off.abs() > RECENTRE_PX {
                let step = off.round() as isize;
                let start = line.start as isize + step;
                if start >= 0 && (start as usize + len) <= crop_across {
                    line.start = start as usize;
                }
            }
        }
        self.follow.conclude(fit)
    }

    /// Marks the lines whose gain disagrees with the others'. A line whose edge's pixel
    /// shows, beside the edge, a static level other than its neighbours' (clutter behind
    /// the beam whose border falls inside that pixel, a wire's shadow) reads the motion
    /// at that step's share of the line's: one of a user's ROIs read 0.33 of it on three
    /// of its lines and 0.74 on a fourth, and 0.74 as a whole, where the others read
    /// 0.96. Nothing in one frame tells such a line from a true one; over the frames its
    /// displacements d against the fits F are a regression d = g·F with g ≠ 1. Each
    /// line's g is fitted, F the fit's offset, with its standard error; once judged (see
    /// [`GAIN_MAX_SE`]), a line whose g lies beyond the tolerance from the judged lines'
    /// trend along the edge is read at its gain against that trend: the fits take its
    /// displacement over that gain and weigh it by the gain's square (its step as the
    /// moving edge sees it), so that neither its bias nor, where the gain is small, its
    /// noise enters (left out instead, low light's lines read more noise than they had
    /// bias). That needs the others to be a clear majority of the lines that 8-bit gray
    /// levels leave possible: no line reads more of the motion than its
    /// [`Line::max_gain`], so lines that read far less than another's gain over its bound
    /// read low for certain, and neither set the trend nor count. Where the bound rules
    /// nothing out and the lines split evenly (9 of one ROI's 15 lines read 0.58 of the
    /// motion behind one clutter disc, the rest 1.0), which side is true is not known,
    /// and every line is read as it is.
    fn judge_gains(&mut self) {
        let judged: Vec<(usize, f64, f64)> = self
            .lines
            .iter()
            .enumerate()
            .filter_map(|(i, l)| {
                let [n, sd, sf, sdd, sff, sdf] = l.gain_sums;
                if n < GAIN_MIN_FRAMES {
                    return None;
                }
                let var_f = sff / n - (sf / n).powi(2);
                if var_f <= 0.0 {
                    return None;
                }
                let cov = sdf / n - sd * sf / (n * n);
                let var_d = sdd / n - (sd / n).powi(2);
                let g = cov / var_f;
                let se = ((var_d - g * cov).max(0.0) / (n * var_f)).sqrt();
                (se <= GAIN_MAX_SE).then_some((i, g, se))
            })
            .collect();
        if judged.len() <= MIN_LINES {
            return;
        }
        let along = |i: usize| self.lines[i].along;
        let allowance = |se: f64| GAIN_TOLERANCE.max(GAIN_SES * se);
        // No line reads more than its [`Line::max_gain`] of the motion, so the motion at
        // the lines is at least the largest of their gains over it, and the lines whose
        // gains lie below that floor read low for certain: the trend is that of the
        // others, and needs a clear majority of them. (Clean sharp cantilever, scene seed
        // 19, `top_14`: of 10 judged lines three read 0.35 of the fit, one 0.82 and six
        // 1.04–1.06, with levels 87 and 242 that let them read at most 1.56 of the
        // motion, so the motion is at least 0.62 of the fit and the three read low. The
        // six agreed with the trend of all ten, short of two thirds of them; read as they
        // were, the ROI read 0.54–0.66 of its motion and the worst MAC was 0.9775. And
        // where the lines behind clutter are judged first, a majority of them would have
        // the others read more than 8 bits allow.)
        let floor = judged
            .iter()
            .map(|&(i, g, se)| (g - allowance(se)) / self.lines[i].max_gain())
            .fold(f64::NEG_INFINITY, f64::max);
        let possible: Vec<(usize, f64, f64)> = judged
            .iter()
            .copied()
            .filter(|&(_, g, se)| g + allowance(se) >= floor)
            .collect();
        let (offset, slope) = gain_trend(&possible, along);
        let agrees =
            |i: usize, g: f64, se: f64| (g - offset - slope * along(i)).abs() <= allowance(se);
        let count = possible
            .iter()
            .filter(|&&(i, g, se)| agrees(i, g, se))
            .count();
        let clear = count as f64 >= GAIN_MAJORITY * possible.len() as f64 && count > MIN_LINES;
        let agreeing: Vec<bool> = judged.iter().map(|&(i, g, se)| agrees(i, g, se)).collect();
        let expected: Vec<f64> = judged
            .iter()
            .map(|&(i, _, _)| offset + slope * along(i))
            .collect();
        for ((&(i, g, _), &a), &expected) in judged.iter().zip(&agreeing).zip(&expected) {
            let relative = g / expected;
            self.lines[i].gain = if !clear || a || expected <= 0.0 {
                1.0
            } else if (GAIN_RANGE.0..=GAIN_RANGE.1).contains(&relative) {
                relative
            } else {
                0.0
            };
        }
    }

    /// Keeps one frame's lines as evidence on the lens blur: each line's pixels, its
    /// reading and the frame's fit at it. After [`BLUR_FRAMES`] frames each pixel is
    /// binned by its distance from where its line's edge was: the lines' mean positions
    /// about the fits, smoothed along the edge (see [`Self::smooth_positions`]), moved by
    /// the frame's fit. Not where the line alone read it that frame (its noise, 0.13 px a
    /// line in low light, fits as blur), nor the first frame's straight line moved by the
    /// fit (its error is fixed, and the slope prior leaves it in the fits: 0.1–0.2 px at an
    /// ROI's ends on a faint sharp step, which read σ 0.3), nor each line's own mean
    /// (0.05–0.1 px off on some lines over 32 frames, more than their scatter says: a
    /// sharp edge of 39 levels read σ 0.1–0.25). Both parts are shrunk toward their means
    /// by the share of their spread that is their error (see [`shrunk_along`] and below):
    /// binned about positions that mostly scatter by error, the pixels near the edge
    /// regress to the mean and a sharp step looks blurred. The blur is then fitted to the
    /// bins (see [`Self::fitted_blur`]), and again without the lines that misfit it far
    /// more than the others.
    fn add_blur_evidence(
        &mut self,
        gray: &GrayView<'_>,
        read: &[(usize, f64, f64)],
        fit: Fit,
        len: usize,
        across_off: usize,
    ) {
        for &(i, u, c) in read {
            let line = &self.lines[i];
            let px = line_pixels(gray, self.follow.across, line.along_px);
            self.blur_evidence.push(BlurEvidence {
                line: i,
                read: c,
                fitted: fit.offset + fit.slope * u,
                fit_err: fit.std_err,
                offset: fit.offset,
                start: line.start,
                values: (line.start..line.start + len)
                    .map(|c| px(c) as f64)
                    .collect(),
            });
        }
        self.blur_frames += 1;
        if self.blur_frames < BLUR_FRAMES {
            return;
        }
        let evidence = std::mem::take(&mut self.blur_evidence);
        // Per line: the sum and sum of squares of its readings less the fit, and how many.
        let mut about = vec![(0.0, 0.0, 0u32); self.lines.len()];
        let mut fit_var = 0.0;
        for e in &evidence {
            let r = e.read - e.fitted;
            let a = &mut about[e.line];
            *a = (a.0 + r, a.1 + r * r, a.2 + 1);
            fit_var += e.fit_err * e.fit_err / evidence.len() as f64;
        }
        // The frames' fits vary by the edge's motion and by their own error. Where the
        // motion is no larger than that error (a slowly moving edge, low light), a pixel's
        // distance from a fit is mostly the fit's error, and the pixels binned a little
        // way from the edge lie, on average, nearer to it than their bin says: the
        // regression to the mean of a measurement with error. Their mean profile is then
        // flatter than the step's, by far more than the error's smear explains, and
        // fitted as blur: with the low-light cantilever's edge moved to a pixel's centre
        // (scene seed 3), 13 of its 16 perfectly sharp edges read σ 0.15–0.4, and each line
        // then read three pixels' noise instead of one. So each frame's fit at a line is
        // taken as its best linear estimate of the edge there: the line's mean fit over the
        // frames, plus the fit's departure from it shrunk by motion / (motion + error),
        // which leaves the error's smear shrunk by the same factor. (A fast edge is
        // unchanged: the factor is 1.)
        let mut fitted = vec![(0.0, 0.0, 0u32); self.lines.len()];
        for e in &evidence {
            let f = &mut fitted[e.line];
            *f = (f.0 + e.fitted, f.1 + e.fitted * e.fitted, f.2 + 1);
        }
        // The edge's motion: the variance of the frames' fits at the centre less their
        // error. A line's fits vary by it, and by the fits' error there (the offset's and,
        // away from the centre, the slope's).
        let frames = f64::from(self.blur_frames);
        let offsets = evidence.iter().map(|e| e.offset);
        let mean_offset = offsets.clone().sum::<f64>() / evidence.len().max(1) as f64;
        let offset_var =
            offsets.map(|o| (o - mean_offset).powi(2)).sum::<f64>() / evidence.len().max(1) as f64;
        let motion = (offset_var * frames / (frames - 1.0).max(1.0) - fit_var).max(0.0);
        // Per line: its mean fit, the factor its departures are shrunk by, and the
        // variance of the error left in the shrunk fits.
        let shrunk: Vec<Shrunk> = fitted
            .iter()
            .map(|&(sum, sum2, n)| {
                let mean = sum / f64::from(n.max(1));
                if n < 2 {
                    return Shrunk {
                        mean,
                        factor: 1.0,
                        error: fit_var,
                    };
                }
                let var = sample_variance(sum, sum2, n);
                if var <= motion {
                    Shrunk {
                        mean,
                        factor: 1.0,
                        error: 0.0,
                    }
                } else {
                    let factor = motion / var;
                    Shrunk {
                        mean,
                        factor,
                        error: factor * (var - motion),
                    }
                }
            })
            .collect();
        // The positions' error: the frame's fit's (shrunk, as above), and that of the
        // line's mean position (its readings' scatter over their count), weighed as the
        // bins weigh the lines; over the lines kept. (The smoothed positions' error is
        // less than the mean's: the blur is seen through no less smear than the positions
        // hold.)
        let smear = |lines: &[Line], kept: &[bool]| {
            let (mut line_var, mut weights) = (0.0, 0.0);
            for (((l, &(sum, sum2, n)), _), s) in lines
                .iter()
                .zip(&about)
                .zip(kept)
                .zip(&shrunk)
                .filter(|((_, k), _)| **k)
            {
                if n > 1 {
                    line_var += l.weight * (sample_variance(sum, sum2, n) / f64::from(n) + s.error);
                    weights += l.weight;
                }
            }
            (line_var / weights.max(f64::MIN_POSITIVE)).sqrt()
        };
        // Each pixel: its line, its distance from where its line's edge was, and its value
        // as a fraction of the step between the line's levels (means over these frames).
        let pixels_about = |lines: &[Line], line_pos: &[f64]| -> Vec<(usize, f64, f64)> {
            evidence
                .iter()
                .flat_map(|e| {
                    let Shrunk { mean, factor, .. } = shrunk[e.line];
                    let at =
                        line_pos[e.line] + mean + factor * (e.fitted - mean) + across_off as f64;
                    let line = &lines[e.line];
                    let (low, span) = (line.low, line.high - line.low);
                    e.values.iter().enumerate().map(move |(k, &v)| {
                        (e.line, (e.start + k) as f64 + 0.5 - at, (v - low) / span)
                    })
                })
                .collect()
        };
        // Each pixel's index across (crop pixels), in the order `pixels_about` gives them.
        let crops: Vec<usize> = evidence
            .iter()
            .flat_map(|e| (0..e.values.len()).map(move |k| e.start + k))
            .collect();
        // A line whose pixels miss the fitted step by far more than the others' do holds
        // something static beside the edge (clutter's edge a pixel from it, which one
        // frame cannot tell from blur). Such lines are left out of the blur and it is
        // fitted again: with them in, a sharp edge read σ 0.5, the reach took in the static
        // pixel, which then never learned its own level.
        let mut kept = vec![true; self.lines.len()];
        for round in 0..=OUTLIER_ROUNDS {
            self.smear = smear(&self.lines, &kept);
            let line_pos = shrunk_along(
                &self.lines,
                &about,
                &kept,
                &self.smooth_positions(&about, &kept),
            );
            let pixels = pixels_about(&self.lines, &line_pos);
            self.bin_blur_evidence(&pixels, &kept);
            self.blur = self.fitted_blur(BLUR_NOISES);
            if let Some(blur) = self.moving_blur(&pixels, &crops, &kept, MOVING_BLUR_NOISES) {
                self.blur = blur;
            }
            let outliers = if round < OUTLIER_ROUNDS {
                self.misfitting_lines(&pixels, &kept)
            } else {
                Vec::new()
            };
            if outliers.is_empty() {
                break;
            }
            for i in outliers {
                kept[i] = false;
            }
        }
    }

    /// The lines `kept` whose `pixels` (line, distance from the edge, fraction) within
    /// [`OUTLIER_NEAR_PX`] of it misfit the fitted blurred step by more than
    /// [`OUTLIER_MISFITS`] times the lines' median: a line's weighted misfit a pixel is the
    /// noise's variance on every other line, whatever its contrast.
    fn misfitting_lines(&self, pixels: &[(usize, f64, f64)], kept: &[bool]) -> Vec<usize> {
        let sigma = self.blur.hypot(self.smear);
        let mut misfits = vec![(0.0, 0u32); self.lines.len()];
        for &(i, x, f) in pixels
            .iter()
            .filter(|p| kept[p.0] && p.1.abs() < OUTLIER_NEAR_PX)
        {
            misfits[i].0 += self.lines[i].weight * (f - step_fraction(x, sigma)).powi(2);
            misfits[i].1 += 1;
        }
        let per_pixel: Vec<Option<f64>> = misfits
            .iter()
            .map(|&(sum, n)| (n > 0).then(|| sum / f64::from(n)))
            .collect();
        let mut sorted: Vec<f64> = per_pixel.iter().flatten().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let Some(&median) = sorted.get(sorted.len() / 2) else {
            return Vec::new();
        };
        (0..per_pixel.len())
            .filter(|&i| per_pixel[i].is_some_and(|m| m > OUTLIER_MISFITS * median))
            .collect()
    }

    /// The mean positions `about` the fits of the lines `kept` (sums of readings less the
    /// fit, of their squares, and counts), smoothed along the edge: a quadratic in the
    /// position along weighted as the fit weighs the lines, fitted once and again without
    /// the lines more than 3 robust deviations from it; the lines' own means where too few
    /// lines are left for it.
    fn smooth_positions(&self, about: &[(f64, f64, u32)], kept: &[bool]) -> Vec<f64> {
        let pts: Vec<(f64, f64, f64)> = self
            .lines
            .iter()
            .zip(about)
            .enumerate()
            .map(|(i, (l, &(sum, _, n)))| {
                let n = f64::from(n);
                let mean = if n > 0.0 { sum / n } else { f64::NAN };
                (
                    l.along - self.follow.centre,
                    mean,
                    if n > 0.0 && kept[i] { l.weight } else { 0.0 },
                )
            })
            .collect();
        let fit = |keep: &dyn Fn(usize) -> bool| -> Option<[f64; 3]> {
            let mut m = [[0.0; 3]; 3];
            let mut r = [0.0; 3];
            let mut count = 0;
            for (i, &(u, y, w)) in pts.iter().enumerate() {
                if w == 0.0 || !keep(i) {
                    continue;
                }
                count += 1;
                let basis = [1.0, u, u * u];
                for a in 0..3 {
                    r[a] += w * basis[a] * y;
                    for b in 0..3 {
                        m[a][b] += w * basis[a] * basis[b];
                    }
                }
            }
            if count > 3 { solve3(m, r) } else { None }
        };
        let at = |c: [f64; 3], u: f64| c[0] + c[1] * u + c[2] * u * u;
        let Some(c) = fit(&|_| true) else {
            return pts.iter().map(|p| p.1).collect();
        };
        let mut dev: Vec<f64> = pts
            .iter()
            .filter(|p| p.2 > 0.0)
            .map(|p| (p.1 - at(c, p.0)).abs())
            .collect();
        dev.sort_by(f64::total_cmp);
        let scale = 1.4826 * dev[dev.len() / 2];
        let c = fit(&|i| (pts[i].1 - at(c, pts[i].0)).abs() <= 3.0 * scale + 1e-9).unwrap_or(c);
        pts.iter().map(|p| at(c, p.0)).collect()
    }

    /// Bins the pixels (line, distance from the edge, fraction) of the lines `kept`.
    fn bin_blur_evidence(&mut self, pixels: &[(usize, f64, f64)], kept: &[bool]) {
        let half = self.blur_bins.len() / 2;
        self.blur_bins.iter_mut().for_each(|b| *b = [0.0; 4]);
        for &(i, x, f) in pixels {
            if !kept[i] {
                continue;
            }
            let weight = self.lines[i].weight;
            let b = (x / BLUR_BIN_PX).floor() as isize + half as isize;
            let Some(bin) = usize::try_from(b)
                .ok()
                .and_then(|b| self.blur_bins.get_mut(b))
            else {
                continue;
            };
            bin[0] += weight;
            bin[1] += weight * f;
            bin[2] += weight * f * f;
            bin[3] += 1.0;
        }
    }

    /// The sharpest blur of the grid whose step misfits the binned profiles by at most
    /// `noises` of noise's standard deviations more than the best blur's (0: the best).
    /// A blur's step is compared with the bins as seen through the positions' error too
    /// ([`Self::smear`]). Each side of the edge is read apart, and the sharper reading
    /// taken: a lens blurs both sides alike, while static structure beside the edge
    /// (clutter behind a beam, a pixel from its edge) lies on one side, and what it adds
    /// to the profile there reads as blur. Where it spans too many lines to be left out
    /// as misfits, the side with it read σ 0.7 and the other 0 (low light, scene seed 2's
    /// `top_13` with the beam's edge at a pixel's centre: together σ 0.35, and 11 of its
    /// 15 lines read 0.86 of their motion, see [`Self::moving_blur`]).
    fn fitted_blur(&self, noises: f64) -> f64 {
        let half = self.blur_bins.len() / 2;
        let at = |b: usize| (b as f64 - half as f64 + 0.5) * BLUR_BIN_PX;
        let model = |b: usize, sigma: f64| step_fraction(at(b), sigma.hypot(self.smear));
        // Within the sharp step's ramp, far from where it meets the plateaus, a blur
        // barely shows (its slope 0.9 of the step's at σ 0.3), and the bins there are
        // flattened by the positions' error more than its smear says where the edge barely
        // moves (their distances are then mostly that error): those bins are left out.
        // (With the shrunk positions alone, 2 of 8 such edges in the unit test still read
        // σ 0.25–0.3.)
        let ramp = 0.5 - 3.0 * self.smear;
        let counts = |b: usize| at(b).abs() >= ramp;
        // The pixels' noise, weight·(f − bin mean)² a pixel (gray levels²).
        let (scatter, pixels) = self
            .blur_bins
            .iter()
            .filter(|[w, ..]| *w > 0.0)
            .fold((0.0, 0.0), |(s, n), [w, wf, wff, count]| {
                (s + wff - wf * wf / w, n + count)
            });
        let noise = (scatter / f64::max(pixels, 1.0)).max(0.0);
        // The blur read on the bins that count and `keep`.
        let read = |keep: &dyn Fn(usize) -> bool| -> f64 {
            let bins = |b: usize| counts(b) && keep(b);
            let misfit = |sigma: f64| -> f64 {
                self.blur_bins
                    .iter()
                    .enumerate()
                    .filter(|&(b, _)| bins(b))
                    .map(|(b, [w, wf, wff, _])| {
                        let m = model(b, sigma);
                        wff - 2.0 * m * wf + m * m * w
                    })
                    .sum()
            };
            let misfits: Vec<f64> = (0..BLUR_STEPS).map(|i| misfit(blur_of(i))).collect();
            // The standard deviation noise gives a blur's misfit less the best one's:
            // 2·√(noise·Σ weight·(its model − the best's)²) over the bins.
            let fits = blur_fits(&misfits, noises, |sigma, best, _| {
                let sum: f64 = (0..self.blur_bins.len())
                    .filter(|&b| bins(b))
                    .map(|b| self.blur_bins[b][0] * (model(b, sigma) - model(b, best)).powi(2))
                    .sum();
                2.0 * (noise * sum).sqrt()
            });
            (0..BLUR_STEPS)
                .find(|&i| fits(i))
                .map(blur_of)
                .expect("the best blur fits as well as itself")
        };
        // A side is read where it holds bins beyond the ramp near the edge (a window
        // narrowed beside another edge may hold none).
        let seen = |after: bool| {
            (0..self.blur_bins.len()).any(|b| {
                counts(b)
                    && (at(b) > 0.0) == after
                    && self.blur_bins[b][0] > 0.0
                    && at(b).abs() < OUTLIER_NEAR_PX
            })
        };
        if seen(false) && seen(true) {
            read(&|b| at(b) < 0.0).min(read(&|b| at(b) > 0.0))
        } else {
            read(&|_| true)
        }
    }

    /// The blur read on each pixel's changes alone, where they rule out the binned one
    /// (`self.blur`, see [`Self::fitted_blur`]): each pixel of each line (`pixels`: line,
    /// distance from the edge, fraction; `crops`: its index across) is compared with a
    /// blurred step over the frames about its own mean, so that a static level beside
    /// the edge fits every blur alike, and only how the pixel's value follows the edge
    /// tells one blur from another. `None` where the binned blur fits them within
    /// `noises` of noise's spreads of the best (an edge that barely moves, whose pixels
    /// hardly change, leaves the binned blur as it is), or is no wider. A patch of
    /// clutter behind a beam, reaching a pixel beyond its edge on 11 of an ROI's 15 lines,
    /// read σ 0.35 on both sides with the edge on a pixel boundary, and the lines 0.86
    /// of their motion (low light, scene seed 2's `top_13`): the patch's pixel then lay
    /// within the reach in every frame, never learned its own level, and the level
    /// behind the edge was taken as the background's beyond it.
    fn moving_blur(
        &self,
        pixels: &[(usize, f64, f64)],
        crops: &[usize],
        kept: &[bool],
        noises: f64,
    ) -> Option<f64> {
        // Each (line, pixel across) a group, and each group's line.
        let mut group_of = std::collections::HashMap::new();
        let mut line_of = Vec::new();
        let groups: Vec<usize> = pixels
            .iter()
            .zip(crops)
            .map(|(p, &c)| {
                *group_of.entry((p.0, c)).or_insert_with(|| {
                    line_of.push(p.0);
                    line_of.len() - 1
                })
            })
            .collect();
        // Σ over the groups of weight·(Σ r² − (Σ r)²/n), r = `value` of each pixel.
        let demeaned = |value: &dyn Fn(usize) -> f64| -> f64 {
            let mut sums = vec![(0.0, 0.0, 0u32); line_of.len()];
            for (k, p) in pixels.iter().enumerate() {
                if kept[p.0] {
                    let r = value(k);
                    let s = &mut sums[groups[k]];
                    *s = (s.0 + r, s.1 + r * r, s.2 + 1);
                }
            }
            sums.iter()
                .zip(&line_of)
                .filter(|(s, _)| s.2 > 1)
                .map(|(&(sum, sum2, n), &l)| {
                    self.lines[l].weight * (sum2 - sum * sum / f64::from(n))
                })
                .sum()
        };
        let model = |k: usize, sigma: f64| step_fraction(pixels[k].1, sigma.hypot(self.smear));
        let misfits: Vec<f64> = (0..BLUR_STEPS)
            .map(|i| demeaned(&|k| pixels[k].2 - model(k, blur_of(i))))
            .collect();
        // The noise a pixel, from the best blur's misfit over its degrees of freedom.
        let dof = pixels
            .iter()
            .filter(|p| kept[p.0])
            .count()
            .saturating_sub(line_of.len())
            .max(1) as f64;
        let fits = blur_fits(&misfits, noises, |sigma, best, least| {
            2.0 * (least / dof * demeaned(&|k| model(k, sigma) - model(k, best))).sqrt()
        });
        let sharpest = (0..BLUR_STEPS)
            .find(|&i| fits(i))
            .expect("the best blur fits as well as itself");
        let binned = ((self.blur / blur_of(1)).round() as usize).min(BLUR_STEPS - 1);
        (sharpest < binned && !fits(binned)).then(|| blur_of(sharpest))
    }
}

/// Whether the blur of grid index `i` fits the `misfits` (one per blur of the grid) within
/// `noises` of noise's standard deviations of the best one's, `spread(σ, best σ, least
/// misfit)` being the standard deviation noise gives a blur's misfit less the best's.
fn blur_fits<'a>(
    misfits: &'a [f64],
    noises: f64,
    spread: impl Fn(f64, f64, f64) -> f64 + 'a,
) -> impl Fn(usize) -> bool + 'a {
    let b = (0..misfits.len())
        .min_by(|&i, &j| misfits[i].total_cmp(&misfits[j]))
        .expect("a non-empty grid");
    let (best, least) = (blur_of(b), misfits[b]);
    move |i| misfits[i] - least <= noises * spread(blur_of(i), best, least)
}

/// What a reading carries from frame to frame about the straight line its lines are fitted
/// to, and the field that line gives the filter; the sub-pixel reading and the
/// [ridge reading](super::ridge) alike.
#[derive(Debug, Clone)]
pub(super) struct Follow {
    pub(super) across: Across,
    /// The first frame's edge: position across at `centre` along, and slope.
    pub(super) base: (f64, f64),
    pub(super) centre: f64,
    /// The fits' mean squared miss of their prediction, px², an exponential average: it
    /// sets how far from its predicted position an edge may be. (Not the lines' scatter
    /// about the fit: each line is predicted from its own first position, so what
    /// scatters is the lines' noise, not the edge; in low light, where a line's reading
    /// scatters by 0.3 px, widening by it read twice the noise.)
    pub(super) miss: f64,
    /// The lines' robust scale about the fits, an exponential average over about
    /// [`SCALE_MEMORY_FRAMES`] frames (0 before the first fit): the least scale a frame's
    /// robust weights are taken at (see [`robust_fit`]).
    typical_scale: f64,
    /// The last two frames' fits (offset, slope), the latest first.
    recent: [(f64, f64); 2],
    last: Option<Located>,
    roi_w: usize,
    roi_h: usize,
    field: Vec<f32>,
    target: f32,
    scale: f32,
}

impl Follow {
    /// From the first frame's edge (`base`, at `centre` along) and a first `miss`; the
    /// field is the plane T + σ_RGB·d/s with s = `edge_sigma_px`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        across: Across,
        base: (f64, f64),
        centre: f64,
        miss: f64,
        roi_w: usize,
        roi_h: usize,
        params: &FilterParams,
        edge_sigma_px: f32,
    ) -> Self {
        Self {
            across,
            base,
            centre,
            miss,
            typical_scale: 0.0,
            recent: [(0.0, 0.0); 2],
            last: None,
            roi_w,
            roi_h,
            field: vec![0.0; (roi_w + 2) * (roi_h + 2)],
            target: params.target,
            scale: params.sigma_rgb / edge_sigma_px,
        }
    }

    /// The ROI's extent across the edge and along it, px.
    pub(super) fn extents(&self) -> (usize, usize) {
        self.across.extents(self.roi_w, self.roi_h)
    }

    /// Where the first frame's edge, moved by a fit's `offset` and `slope`, lies across
    /// at `u` px along from the centre (ROI pixels).
    pub(super) fn edge_at(&self, offset: f64, slope: f64, u: f64) -> f64 {
        let (c0, s0) = self.base;
        c0 + offset + (s0 + slope) * u
    }

    /// This frame's fit (offset, slope) predicted from the last two, at constant
    /// velocity.
    pub(super) fn predicted(&self) -> (f64, f64) {
        let [(o1, s1), (o2, s2)] = self.recent;
        (2.0 * o1 - o2, 2.0 * s1 - s2)
    }

    /// The robust line through this frame's (along, displacement, weight) points; with
    /// fewer than [`MIN_LINES`], the last reading held, with the error of knowing only
    /// that the edge is in the ROI.
    pub(super) fn fit(&self, points: &[(f64, f64, f64)]) -> Fit {
        if points.len() >= MIN_LINES {
            return robust_fit(points, SLOPE_PRIOR_PX2, self.typical_scale).0;
        }
        let (extent, _) = self.extents();
        let (offset, slope) = self.last.map_or((0.0, 0.0), |l| (l.offset, l.slope));
        Fit {
            offset,
            slope,
            std_err: extent as f64 / 12f64.sqrt(),
            scale: 0.0,
            used: 0,
        }
    }

    /// Ends a frame on its fit: the miss, the last two fits, and the field for the filter
    /// (the ROI and a pixel round it), the plane T + σ_RGB·d/s (in 255ths) with d the
    /// signed distance across the fitted edge.
    pub(super) fn conclude(&mut self, fit: Fit) -> (Located, EdgeView<'_>) {
        if fit.used > 0 {
            let e = fit.offset - self.predicted().0;
            self.miss = 0.9 * self.miss + 0.1 * e * e;
            self.typical_scale = if self.typical_scale > 0.0 {
                self.typical_scale + (fit.scale - self.typical_scale) / SCALE_MEMORY_FRAMES
            } else {
                fit.scale
            };
        }
        self.recent = [(fit.offset, fit.slope), self.recent[0]];
        let located = Located {
            offset: fit.offset,
            slope: fit.slope,
            std_err: fit.std_err,
            lines_used: fit.used,
            scale: fit.scale,
        };
        self.last = Some(located);
        let (w, h) = (self.roi_w + 2, self.roi_h + 2);
        for j in 0..h {
            for i in 0..w {
                // ROI coordinates of this value's pixel centre.
                let (x, y) = (i as f64 - 0.5, j as f64 - 0.5);
                let (along, across) = match self.across {
                    Across::Y => (x, y),
                    Across::X => (y, x),
                };
                let u = along - self.centre;
                let edge = self.edge_at(fit.offset, fit.slope, u);
                let d = (across - edge) as f32;
                self.field[j * w + i] = (self.target + self.scale * d) / 255.0;
            }
        }
        let view = EdgeView {
            data: &self.field,
            width: w,
            height: h,
            roi_x: 1,
            roi_y: 1,
        };
        (located, view)
    }
}

/// What both readings set up on: the axis across an ROI's edge (`given`, or the one its
/// map varies more along), the map's mean profiles, and the edge chosen on the profile
/// across.
pub(super) struct FirstEdge {
    pub(super) across: Across,
    rows: Vec<f32>,
    cols: Vec<f32>,
    pub(super) choice: EdgeChoice,
}

impl FirstEdge {
    pub(super) fn find(
        map: &EdgeView<'_>,
        roi_w: usize,
        roi_h: usize,
        given: Option<Across>,
    ) -> Result<Self, Unreadable> {
        let (rows, cols) = mean_profiles(map, roi_w, roi_h);
        let across = given.unwrap_or_else(|| across_of(&rows, &cols));
        let profile = match across {
            Across::Y => &rows,
            Across::X => &cols,
        };
        let choice = choose_edge(profile)
            .ok_or(Unreadable::NoEdge)?
            .map_err(Unreadable::Ambiguous)?;
        Ok(Self {
            across,
            rows,
            cols,
            choice,
        })
    }

    /// The mean profile across the edge, and the other axis's.
    pub(super) fn profiles(&self) -> (&[f32], &[f32]) {
        match self.across {
            Across::Y => (&self.rows, &self.cols),
            Across::X => (&self.cols, &self.rows),
        }
    }
}

/// The map at (along `a`, across `c`), ROI pixels.
pub(super) fn map_at(map: &EdgeView<'_>, across: Across, a: usize, c: usize) -> f32 {
    let (x, y) = match across {
        Across::Y => (a, c),
        Across::X => (c, a),
    };
    map.data[(map.roi_y + y) * map.width + map.roi_x + x]
}

/// The image at (along `a`, across `c`), ROI pixels: [`map_at`]'s twin for the gray crop.
fn gray_at(gray: &GrayView<'_>, across: Across, a: usize, c: usize) -> f32 {
    let (x, y) = match across {
        Across::Y => (a, c),
        Across::X => (c, a),
    };
    gray.data[(gray.roi_y + y) * gray.width + gray.roi_x + x]
}

/// The fewest lines an ROI of `n_along` lines must see its edge on: [`MIN_LINES`], and a
/// quarter of them (see [`Unreadable::Hidden`]).
pub(super) fn fewest_lines(n_along: usize) -> usize {
    MIN_LINES.max(n_along.div_ceil(4))
}

/// The edge's position across one line (crop pixels, pixel k covering [k, k + 1)):
/// k1 + 1 − Σ f_k over the window [k0, k1], f_k = (I_k − A)/(B − A). Pixels whose centre
/// is more than `margin` from the line's predicted position hold no part of the transition, and
/// are taken at their plateau's value (0 before it, 1 after) instead of read: the sum is
/// the same but for their noise, which would otherwise add up over the window.
fn position(
    line: &Line,
    start: usize,
    len: usize,
    predicted: f64,
    margin: f64,
    px: impl Fn(usize) -> f32,
) -> f64 {
    let end = start + len;
    let s: f64 = (start..end)
        .map(|c| {
            let d = c as f64 + 0.5 - predicted;
            if d < -margin {
                0.0
            } else if d > margin {
                1.0
            } else {
                let (low, high) = line.levels_at(c);
                (px(c) as f64 - low) / (high - low)
            }
        })
        .sum();
    end as f64 - s
}

/// Solves the 3 × 3 system m·x = b by Gaussian elimination with partial pivoting; `None`
/// when it is singular.
pub(super) fn solve3(mut m: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    for col in 0..3 {
        let pivot = (col..3).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[pivot][col].abs() < 1e-12 {
            return None;
        }
        m.swap(col, pivot);
        b.swap(col, pivot);
        let (pivot_row, pivot_b) = (m[col], b[col]);
        for (row, rhs) in m.iter_mut().zip(b.iter_mut()).skip(col + 1) {
            let f = row[col] / pivot_row[col];
            for (v, p) in row.iter_mut().zip(pivot_row).skip(col) {
                *v -= f * p;
            }
            *rhs -= f * pivot_b;
        }
    }
    let mut x = [0.0; 3];
    for r in (0..3).rev() {
        let s: f64 = (r + 1..3).map(|c| m[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / m[r][r];
    }
    Some(x)
}

/// The pixels of a line `n` pixels long within `reach` px of `near`.
fn around(near: usize, reach: usize, n: usize) -> std::ops::RangeInclusive<usize> {
    near.saturating_sub(reach)..=(near + reach).min(n - 1)
}

/// The pixel of the strongest map value (`map` across) among `pixels`.
fn strongest_in(map: impl Fn(usize) -> f32, pixels: std::ops::RangeInclusive<usize>) -> usize {
    pixels
        .max_by(|&i, &j| map(i).total_cmp(&map(j)))
        .expect("a non-empty range")
}

/// A line's rough ridge: of the map's maxima (`map` across, `n` pixels) within `reach` px
/// of the profile's `ridge` that stand at least half as high above `low` as the strongest
/// value there, the nearest the ridge (then the stronger). The strongest value alone led
/// lines astray beside clutter, whose edge a learned map can mark more than the edge the
/// profile chose: a clutter patch 3 px above a beam's edge drew six lines of `top_06`
/// (scene seed 1, `hed-student`) onto the patch's edge, and its TRAC fell to 0.954.
fn nearest_maximum(
    map: impl Fn(usize) -> f32,
    n: usize,
    ridge: usize,
    reach: usize,
    low: f32,
) -> usize {
    let pixels = around(ridge, reach, n);
    let strongest = strongest_in(&map, pixels.clone());
    let half = low + 0.5 * (map(strongest) - low);
    pixels
        .filter(|&c| {
            map(c) >= half
                && (c == 0 || map(c) >= map(c - 1))
                && (c + 1 == n || map(c) >= map(c + 1))
        })
        .min_by(|&i, &j| {
            i.abs_diff(ridge)
                .cmp(&j.abs_diff(ridge))
                .then(map(j).total_cmp(&map(i)))
        })
        .unwrap_or(strongest)
}

/// Whether a line's pixels `start..end` across hold a second step beside the largest: a
/// local maximum of the differences between neighbouring pixels that is at least a third
/// of the largest and at least `floor` (gray levels, see [`step_floor`]), 2 px or more
/// from the largest, with a difference between the two below half of it. A single step,
/// sharp or blurred, has one run of large differences; the edge of static clutter inside the
/// window makes a second one, and the line then reads a mix of the two (a clutter patch
/// 3 px above a beam's edge, where a learned map's ridge had slid onto the patch's edge).
/// Without the floor, the noise's differences (σ 3√2 at a quarter of the light) passed a
/// third of a 38-level step often enough over a window and its levels to cost low-light
/// scenes lines: worst MAC 0.9655 → 0.9518 at scene seed 2.
fn two_steps(px: impl Fn(usize) -> f32, start: usize, end: usize, floor: f32) -> bool {
    let d: Vec<f32> = (start..end.saturating_sub(1))
        .map(|c| (px(c + 1) - px(c)).abs())
        .collect();
    let Some((own, &top)) = d.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
        return false;
    };
    d.iter().enumerate().any(|(j, &v)| {
        let (a, b) = (j.min(own), j.max(own));
        v >= (top / 3.0).max(floor)
            && b - a >= 2
            && (j == 0 || d[j - 1] <= v)
            && (j + 1 == d.len() || d[j + 1] <= v)
            && d[a + 1..b].iter().copied().fold(f32::MAX, f32::min) < 0.5 * v
    })
}

/// The least difference between neighbouring pixels that [`two_steps`] takes for a step
/// where the pixels' noise is `sigma` gray levels: 5σ of a difference's noise, σ√2.
fn step_floor(sigma: f64) -> f32 {
    (5.0 * std::f64::consts::SQRT_2 * sigma) as f32
}

/// Line `a`'s centre across (ROI pixels): its map ridge `r`, unless the image there is
/// less than half as steep (central difference) as at the steepest pixel within 2 px of
/// both `r` and the profile's `ridge`, which is then taken (nearest `ridge` among equals).
/// A map ridge on the edge's step keeps it: behind a lens a clutter blob's steeper pixels
/// beside the edge drew windows off it when the steepest pixel always won (one ROI's TRAC
/// 0.99 to 0.96 at scene seed 1).
fn steepest_step(
    gray: &GrayView<'_>,
    across: Across,
    a: usize,
    n_across: usize,
    r: usize,
    ridge: usize,
) -> usize {
    let px = |c: usize| gray_at(gray, across, a, c);
    let steep = |c: usize| {
        if c == 0 || c + 1 >= n_across {
            return 0.0;
        }
        (px(c + 1) - px(c - 1)).abs()
    };
    let lo = r.saturating_sub(2).max(ridge.saturating_sub(2));
    let hi = (r + 2).min(ridge + 2).min(n_across - 1);
    let Some(best) = (lo..=hi).max_by(|&i, &j| {
        steep(i)
            .total_cmp(&steep(j))
            .then(j.abs_diff(ridge).cmp(&i.abs_diff(ridge)))
    }) else {
        return r;
    };
    if steep(r) >= 0.5 * steep(best) {
        r
    } else {
        best
    }
}

/// Other steps of the first frame's image across the ROI than the followed edge's at
/// `ridge` (ROI pixels across): the local maxima of the lines' mean absolute difference
/// between neighbouring pixels that are at least a quarter of the followed edge's (a bar
/// over half of the ROI's lines shows at half its contrast; clutter and noise stay far
/// below) and
/// [`MIN_SEPARATION_PX`] from it. The map chooses the edge; what the reading's windows and
/// levels must stay clear of are the image's other steps, which a map may blur into one
/// ridge with the edge (a learned model's map between a beam and a bright bar 5 px above
/// it stays high all the way).
fn image_steps(
    gray: &GrayView<'_>,
    across: Across,
    roi_w: usize,
    roi_h: usize,
    ridge: usize,
) -> Vec<usize> {
    let (n_across, n_along) = across.extents(roi_w, roi_h);
    if n_across < 3 {
        return Vec::new();
    }
    let px = |a: usize, c: usize| gray_at(gray, across, a, c);
    // Step k lies between pixels k and k + 1 across.
    let steps: Vec<f32> = (0..n_across - 1)
        .map(|k| {
            (0..n_along)
                .map(|a| (px(a, k + 1) - px(a, k)).abs())
                .sum::<f32>()
                / n_along as f32
        })
        .collect();
    let own = (ridge.saturating_sub(2)..=(ridge + 1).min(n_across - 2))
        .map(|k| steps[k])
        .fold(0.0f32, f32::max);
    (1..steps.len().saturating_sub(1))
        .filter(|&k| {
            steps[k] >= 0.25 * own
                && steps[k] >= steps[k - 1]
                && steps[k] > steps[k + 1]
                && (k.abs_diff(ridge) >= MIN_SEPARATION_PX
                    && (k + 1).abs_diff(ridge) >= MIN_SEPARATION_PX)
        })
        .map(|k| if k < ridge { k } else { k + 1 })
        .collect()
}

/// The axis across an ROI's edge when the job does not say: the one whose mean profile
/// (rows' for y, columns' for x) varies more, unless the other also holds a strong edge
/// (at least a quarter of the range) and that one is nearer the ROI's centre by
/// [`TIE_PX`]: a user centres an ROI on the edge to measure, and an occluder or a corner
/// crossing it is off-centre (a bar over most of a beam's ROI has the stronger profile).
pub fn across_of(rows: &[f32], cols: &[f32]) -> Across {
    axis_choice(rows, cols).0
}

/// [`across_of`]'s axis, and whether the first frame settles it: one profile varies
/// four times as much as the other, or the other's edge is nearer the centre by
/// [`TIE_PX`]. Where both hold strong edges about as near the centre (an occluder's edge
/// across a beam's, as strong as what is left of the beam's) the larger range decides
/// only for want of anything better, and the job's other ROIs are a better guide (see
/// `pipeline::layout`).
pub fn axis_choice(rows: &[f32], cols: &[f32]) -> (Across, bool) {
    let range = |p: &[f32]| {
        p.iter().copied().fold(f32::MIN, f32::max) - p.iter().copied().fold(f32::MAX, f32::min)
    };
    let (r, c) = (range(rows), range(cols));
    let by_range = if r >= c { Across::Y } else { Across::X };
    if r.min(c) < 0.25 * r.max(c) {
        return (by_range, true);
    }
    let off_centre = |p: &[f32]| {
        let centre = (p.len() as f64 - 1.0) / 2.0;
        choose_edge(p)
            .and_then(Result::ok)
            .map(|e| (e.ridge as f64 - centre).abs())
    };
    match (off_centre(rows), off_centre(cols)) {
        (Some(y), Some(x)) if (y - x).abs() >= TIE_PX => {
            (if y < x { Across::Y } else { Across::X }, true)
        }
        (Some(_), Some(_)) => (by_range, false),
        _ => (by_range, true),
    }
}

/// The means of an ROI's edge map along each of its rows and each of its columns.
pub fn mean_profiles(map: &EdgeView<'_>, roi_w: usize, roi_h: usize) -> (Vec<f32>, Vec<f32>) {
    let e = |x: usize, y: usize| map.data[(map.roi_y + y) * map.width + map.roi_x + x];
    let rows = (0..roi_h)
        .map(|y| (0..roi_w).map(|x| e(x, y)).sum::<f32>() / roi_w as f32)
        .collect();
    let cols = (0..roi_w)
        .map(|x| (0..roi_h).map(|y| e(x, y)).sum::<f32>() / roi_h as f32)
        .collect();
    (rows, cols)
}

/// A mean profile's interior local maxima at least half as strong as the strongest, when
/// the strongest stands at least `min_range` above the floor, in order across; of peaks
/// closer than 4 px, which are one edge, the strongest stands for it (the first across
/// did: a learned map's shoulder 2 px before its ridge stood for the edge, and took the
/// ridge's place with a second shoulder 2 px beyond it as two edges 4 px apart).
pub fn strong_peaks(profile: &[f32], min_range: f32) -> Vec<usize> {
    let floor = profile.iter().copied().fold(f32::MAX, f32::min);
    let top = profile.iter().copied().fold(f32::MIN, f32::max);
    if top.is_nan() || floor.is_nan() || top - floor < min_range {
        return Vec::new();
    }
    let level = floor + 0.5 * (top - floor);
    let mut maxima: Vec<usize> = (1..profile.len().saturating_sub(1))
        .filter(|&i| {
            profile[i] >= level && profile[i] >= profile[i - 1] && profile[i] > profile[i + 1]
        })
        .collect();
    // Strongest first; among equals the first across.
    maxima.sort_by(|&i, &j| profile[j].total_cmp(&profile[i]).then(i.cmp(&j)));
    let mut peaks: Vec<usize> = Vec::new();
    for i in maxima {
        if peaks.iter().all(|&p| p.abs_diff(i) >= 4) {
            peaks.push(i);
        }
    }
    peaks.sort_unstable();
    peaks
}

/// A second edge nearer than this (px) leaves no plateau between the two to read one
/// without the other ([`strong_peaks`] takes peaks within 4 px for one edge already).
pub const MIN_SEPARATION_PX: usize = 4;
/// Two edges whose distances from the ROI's centre differ by less than this (px) leave
/// it open which one the ROI was drawn on.
pub const TIE_PX: f64 = 2.0;

/// What the first frame showed: the edge the reading follows and any others.
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    /// The followed edge's ridge, ROI pixels across, and other strong edges' ridges.
    pub ridge: usize,
    pub others: Vec<usize>,
    /// Lines that see the edge but were left out for a pixel off both levels (a static
    /// occluder crossing them) or a second step in their window or levels (static
    /// clutter's edge beside the edge, see `two_steps`).
    pub crossed: usize,
    /// Strong edges across the other axis (ROI pixels along the followed edge): an
    /// occluder's or a corner's, which hide or bend part of the followed edge.
    pub crossing: Vec<usize>,
    /// The lines' median contrast |B − A|, gray levels, and how many lines see the edge.
    pub contrast: f64,
    pub lines: usize,
    /// The ROI's lines across the edge, read or not.
    pub along: usize,
}

/// The lines' median contrast |B − A|, gray levels (`lines` is not empty).
fn median_contrast(lines: &[Line]) -> f64 {
    let mut contrasts: Vec<f64> = lines.iter().map(|l| (l.high - l.low).abs()).collect();
    contrasts.sort_by(f64::total_cmp);
    contrasts[contrasts.len() / 2]
}

/// The edge an ROI was drawn on, of the strong peaks of its mean profile across.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeChoice {
    pub ridge: usize,
    pub others: Vec<usize>,
}

/// Why two edges cannot be told apart: as near the centre as each other, or too near
/// each other to read one without the other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ambiguity {
    AsNearTheCentre(usize, usize),
    TooClose(usize, usize),
}

impl std::fmt::Display for Ambiguity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Ambiguity::AsNearTheCentre(a, b) => write!(
                f,
                "edges at {a} and {b} px across the ROI are equally near its centre, so it is not clear which one it was drawn on; centre the ROI on one of them"
            ),
            Ambiguity::TooClose(a, b) => write!(
                f,
                "edges at {a} and {b} px across the ROI are less than {MIN_SEPARATION_PX} px apart, too close to read one without the other"
            ),
        }
    }
}

/// The ridge of a mean profile across the edge that the ROI was drawn on: of its strong
/// peaks, the one nearest the profile's centre, where a user centres an ROI. `None`
/// without an edge; an error when two edges cannot be told apart. A faint edge (a
/// quarter of the light) still stands 0.1 above the built-in map's floor, so 0.05 is
/// asked.
pub fn choose_edge(profile: &[f32]) -> Option<Result<EdgeChoice, Ambiguity>> {
    let centre = (profile.len() as f64 - 1.0) / 2.0;
    let mut peaks = strong_peaks(profile, 0.05);
    let distance = |i: usize| (i as f64 - centre).abs();
    peaks.sort_by(|&i, &j| {
        distance(i)
            .total_cmp(&distance(j))
            .then(profile[j].total_cmp(&profile[i]))
    });
    let (&ridge, others) = peaks.split_first()?;
    if let Some(&next) = others.first()
        && distance(next) - distance(ridge) < TIE_PX
    {
        return Some(Err(Ambiguity::AsNearTheCentre(
            ridge.min(next),
            ridge.max(next),
        )));
    }
    if let Some(&near) = others.iter().min_by_key(|&&o| o.abs_diff(ridge))
        && near.abs_diff(ridge) < MIN_SEPARATION_PX
    {
        return Some(Err(Ambiguity::TooClose(ridge.min(near), ridge.max(near))));
    }
    let mut others = others.to_vec();
    others.sort_unstable();
    Some(Ok(EdgeChoice { ridge, others }))
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Fit {
    pub(super) offset: f64,
    pub(super) slope: f64,
    pub(super) std_err: f64,
    /// The robust scale of the residuals, px.
    pub(super) scale: f64,
    pub(super) used: usize,
}

/// How sure the displacements' fit is that the edge moved as a whole, px²: the slope of
/// a displacement along the edge is fitted as if `prior` px² of spread along it had shown
/// none. Within an ROI an edge moves almost rigidly (a beam's slope changes by 1e-4 px/px
/// at its modes), so what a free slope fits is the lines' noise; and where the lines
/// that can be read sit at one end (a bar over the rest of the ROI) that noise,
/// extrapolated to the ROI's centre, was 5× the lines' own (3 lines of 15: 0.16 px a
/// frame). 15 lines spread 18.7 px²: their slope keeps 82 % of its value, and at their
/// centre it changes nothing; 3 neighbouring lines (0.67 px²) keep 14 %.
pub(super) const SLOPE_PRIOR_PX2: f64 = 4.0;

/// Weighted least squares of c = offset + slope·u over (u, c, weight), the slope shrunk
/// toward 0 as if `prior` px² of spread along had shown none (see [`SLOPE_PRIOR_PX2`];
/// 0 for a plain fit).
fn weighted_line(points: &[(f64, f64, f64)], robust: &[f64], prior: f64) -> (f64, f64) {
    let (mut sw, mut su, mut sc) = (0.0, 0.0, 0.0);
    for (&(u, c, w), &r) in points.iter().zip(robust) {
        let w = w * r;
        sw += w;
        su += w * u;
        sc += w * c;
    }
    if sw.is_nan() || sw <= 0.0 {
        return (0.0, 0.0);
    }
    let (mu, mc) = (su / sw, sc / sw);
    let (mut suu, mut suc) = (0.0, 0.0);
    for (&(u, c, w), &r) in points.iter().zip(robust) {
        let w = w * r;
        suu += w * (u - mu) * (u - mu);
        suc += w * (u - mu) * (c - mc);
    }
    let suu = suu + prior * sw;
    let slope = if suu > 1e-12 * sw { suc / suu } else { 0.0 };
    (mc - slope * mu, slope)
}

/// The lines' gains' trend along the edge (offset at 0, slope), by repeated medians
/// (Siegel's line): true lines' gains against the fit's offset follow the motion's own
/// slope along the edge, and the trend stands while up to half the lines depart from it.
/// `judged` holds (line, gain, standard error), `along` a line's position. Every frame,
/// O(lines²): two buffers, and selections instead of sorts.
fn gain_trend(judged: &[(usize, f64, f64)], along: impl Fn(usize) -> f64) -> (f64, f64) {
    let (mut pairs, mut medians) = (Vec::with_capacity(judged.len()), Vec::new());
    for &(i, g, _) in judged {
        pairs.clear();
        pairs.extend(
            judged
                .iter()
                .filter(|&&(j, _, _)| j != i)
                .map(|&(j, h, _)| (h - g) / (along(j) - along(i))),
        );
        medians.push(median_in(&mut pairs).unwrap_or(0.0));
    }
    let slope = median_in(&mut medians).unwrap_or(0.0);
    medians.clear();
    medians.extend(judged.iter().map(|&(i, g, _)| g - slope * along(i)));
    (median_in(&mut medians).unwrap_or(0.0), slope)
}

/// A straight line through (u, c, weight) by iteratively reweighted least squares with
/// Tukey's biweight (c = 4.685 robust scales, the scale 1.4826 × the median absolute
/// residual, at least [`SCALE_FLOOR`]), from the plain weighted fit.
pub(super) fn robust_line(points: &[(f64, f64, f64)], prior: f64) -> Fit {
    robust_fit(points, prior, 0.0).0
}

/// Each point's line without it: the weighted fit of the others, with the robust
/// weights of the fit of all (a downdate of its sums, not a new robust fit: cheap for
/// every line of a 48-line ROI). Where the others cannot fix a line, the fit of all.
fn leave_one_out(
    points: &[(f64, f64, f64)],
    robust: &[f64],
    all: &Fit,
    prior: f64,
) -> Vec<(f64, f64)> {
    let terms = |&(u, c, w): &(f64, f64, f64), r: f64| {
        let w = w * r;
        [w, w * u, w * c, w * u * u, w * u * c]
    };
    let mut total = [0.0; 5];
    for (p, &r) in points.iter().zip(robust) {
        for (t, v) in total.iter_mut().zip(terms(p, r)) {
            *t += v;
        }
    }
    points
        .iter()
        .zip(robust)
        .map(|(p, &r)| {
            let mut s = total;
            for (t, v) in s.iter_mut().zip(terms(p, r)) {
                *t -= v;
            }
            let [sw, su, sc, suu, suc] = s;
            if sw <= 1e-12 * total[0] {
                return (all.offset, all.slope);
            }
            let (mu, mc) = (su / sw, sc / sw);
            let (vuu, vuc) = (suu - sw * mu * mu + prior * sw, suc - sw * mu * mc);
            if vuu <= 1e-9 * sw {
                return (all.offset, all.slope);
            }
            let slope = vuc / vuu;
            (mc - slope * mu, slope)
        })
        .collect()
}

/// [`robust_line`] and the robust weights it ended with, the weights taken at a scale of
/// at least `typical` px (the scale reported is the frame's own). One frame's median
/// absolute residual over 15–20 lines scatters by a quarter about its mean, and where
/// it falls low the biweight turns down lines that only read noise: on a faint sharp
/// step (σ 3 on 24 levels, 19 lines) the fit's variance was 8 % above the plain mean's,
/// 4 % at a scale of at least the typical one.
fn robust_fit(points: &[(f64, f64, f64)], prior: f64, typical: f64) -> (Fit, Vec<f64>) {
    let mut robust = vec![1.0; points.len()];
    let (mut offset, mut slope) = weighted_line(points, &robust, prior);
    let mut scale = SCALE_FLOOR;
    for _ in 0..4 {
        let mut res: Vec<f64> = points
            .iter()
            .map(|&(u, c, _)| (c - offset - slope * u).abs())
            .collect();
        res.sort_by(f64::total_cmp);
        scale = (1.4826 * res[res.len() / 2]).max(SCALE_FLOOR);
        let k = 4.685 * scale.max(typical);
        for (r, &(u, c, _)) in robust.iter_mut().zip(points) {
            let t = (c - offset - slope * u) / k;
            *r = if t.abs() < 1.0 {
                (1.0 - t * t).powi(2)
            } else {
                0.0
            };
        }
        (offset, slope) = weighted_line(points, &robust, prior);
    }
    // Standard error of the offset: the weighted residual scatter over the effective
    // number of lines.
    let (mut sw, mut sw2, mut swr) = (0.0, 0.0, 0.0);
    for (&(u, c, w), &r) in points.iter().zip(&robust) {
        let w = w * r;
        let e = c - offset - slope * u;
        sw += w;
        sw2 += w * w;
        swr += w * e * e;
    }
    let n_eff = if sw2 > 0.0 { sw * sw / sw2 } else { 0.0 };
    let std_err = if n_eff > 2.0 {
        (swr / sw / (n_eff - 2.0)).sqrt()
    } else {
        scale
    };
    let fit = Fit {
        offset,
        slope,
        std_err,
        scale,
        used: robust.iter().filter(|&&r| r > 0.5).count(),
    };
    (fit, robust)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A mean profile of `n` pixels with ridges of `height` at `at`.
    fn profile(n: usize, ridges: &[(usize, f32)]) -> Vec<f32> {
        let mut p = vec![0.05f32; n];
        for &(at, height) in ridges {
            for (i, v) in p.iter_mut().enumerate() {
                let d = i as f32 - at as f32;
                *v += height * (-d * d / 2.0).exp();
            }
        }
        p
    }

    #[test]
    fn the_axis_is_settled_by_range_or_the_centre_and_left_open_between_two_as_central_edges() {
        // One strong profile: settled by range.
        let rows = profile(16, &[(8, 0.9)]);
        let flat = profile(15, &[]);
        assert_eq!(axis_choice(&rows, &flat), (Across::Y, true));
        // Both strong, the column edge off-centre: the centred row edge is followed.
        let cols = profile(15, &[(2, 0.9)]);
        assert_eq!(axis_choice(&rows, &cols), (Across::Y, true));
        // A bar's edge across the columns stronger than what shows of the beam's, both
        // about as far from the centre (3.5 and 5 px): the range picks X, but only for want
        // of better, and the job's other ROIs decide.
        let rows = profile(16, &[(11, 0.3)]);
        let cols = profile(15, &[(2, 0.75)]);
        assert_eq!(axis_choice(&rows, &cols), (Across::X, false));
        assert_eq!(across_of(&rows, &cols), Across::X);
    }

    /// A crop with a horizontal edge at `edge` (crop pixels, from level 40 above to 200
    /// below), seen through a lens of σ `psf`; 40 × 40 with the ROI at (10, 10), 20 × 20.
    fn crop(edge: f64, psf: f64) -> Vec<f32> {
        let (w, h) = (40usize, 40usize);
        let mut v = vec![0f32; w * h];
        for y in 0..h {
            let cover = blurred_overlap(y as f64, y as f64 + 1.0, edge, 1e9, psf);
            for x in 0..w {
                v[y * w + x] = (40.0 + 160.0 * cover) as f32;
            }
        }
        v
    }

    /// An edge map of the crop: a ridge at the edge (the reading only uses it to choose).
    fn map(edge: f64) -> Vec<f32> {
        let (w, h) = (22usize, 22usize);
        let mut v = vec![0f32; w * h];
        for y in 0..h {
            let d = y as f64 + 0.5 - 1.0 - (edge - 10.0);
            for x in 0..w {
                v[y * w + x] = (0.1 + 0.8 * (-d * d / 2.0).exp()) as f32;
            }
        }
        v
    }

    /// The test crops' view: 40 × 40 with the ROI at (10, 10).
    fn gray(data: &[f32]) -> GrayView<'_> {
        GrayView {
            data,
            width: 40,
            height: 40,
            roi_x: 10,
            roi_y: 10,
        }
    }

    fn reading_at(edge: f64, psf: f64) -> EdgeReading {
        reading_with(edge, psf, 3)
    }

    fn reading_with(edge: f64, psf: f64, half: usize) -> EdgeReading {
        read(&crop(edge, psf), &map(edge), half)
    }

    /// The 20 × 20 ROI of a 22 × 22 crop `g` read on the map `m`, windows of ± `half` px.
    fn read(g: &[f32], m: &[f32], half: usize) -> EdgeReading {
        let view = EdgeView {
            data: m,
            width: 22,
            height: 22,
            roi_x: 1,
            roi_y: 1,
        };
        let params = FilterParams {
            window_px: half as u32,
            ..FilterParams::default()
        };
        EdgeReading::new(&gray(g), &view, 20, 20, &params, None).expect("an edge")
    }

    /// A faint, perfectly sharp step (24 gray levels on 40 under noise σ 3 from stream
    /// `seed`, 20 lines of a 40 × 40 crop) at `truth(k)` in frame k, read from its first
    /// frame at `edge` over `frames` frames: the reading, and the variance of its error
    /// after the first 100 frames over the bound σ²/(lines·C²).
    fn faint_step(
        edge: f64,
        seed: u64,
        frames: u64,
        truth: impl Fn(u64) -> f64,
    ) -> (EdgeReading, f64) {
        let noise = crate::rng::Stream::new(seed, 0x5e);
        let frame = |k: u64| {
            let n = noise.child(k);
            (0..40 * 40)
                .map(|i| {
                    let y = (i / 40) as f64;
                    let cover = blurred_overlap(y, y + 1.0, truth(k), 1e9, 0.0);
                    (40.0 + 24.0 * cover + 3.0 * n.normal(i as u64)) as f32
                })
                .collect::<Vec<f32>>()
        };
        let mut r = read(&frame(0), &map(edge), 4);
        let errors: Vec<f64> = (0..frames)
            .map(|k| r.read(&gray(&frame(k))).0.offset - (truth(k) - truth(0)))
            .skip(100)
            .collect();
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let var = errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n;
        (r, var / (9.0 / (20.0 * 24.0 * 24.0)))
    }

    #[test]
    fn a_faint_sharp_step_is_read_sharp_and_near_its_bound() {
        // Low light on a perfectly sharp edge with nothing beside it: a step of 24 gray
        // levels under noise σ 3, 20 lines, the edge moving ±0.3 px slowly and ±0.05 px
        // at a third of the frame rate, near a pixel's edge and inside a pixel. The bound
        // is the edge pixel's own noise, σ²/(lines·C²); a neighbour read where the edge
        // nears a pixel's boundary, the levels' noise and the robust fit cost 35–50 % more
        // (each line reads 1.1–1.3× its own bound, their plain mean 1.25–1.45×).
        // The blur was fitted about the first frame's straight line, whose error the
        // fits keep: at 19.37 it read σ 0.3, and the variance was 4.5× the bound.
        for edge in [19.05, 19.37] {
            let truth =
                |k: u64| edge + 0.3 * (k as f64 * 0.04).sin() + 0.05 * (k as f64 * 2.1).sin();
            let (r, var) = faint_step(edge, 3, 1500, truth);
            assert_eq!(r.blur, 0.0, "edge at {edge}: read as blurred");
            // At 19.37 the edge never leaves pixel 19 (19.02–19.72), whose centre stays
            // within 0.23 px of it: a line takes that pixel for plateau only where the
            // fit misses by more than its 3 s.e. margin, at most 1 % of the frames (one
            // frame of 1500 measured; 175–960 frames on 4 of 19 lines when plateaus were
            // taken about each line's first reading).
            if edge == 19.37 {
                for l in &r.lines {
                    let taken = l.plateau[19][0].1 + l.plateau[19][1].1;
                    assert!(
                        taken <= 15,
                        "line {}: pixel 19 taken for plateau in {taken} frames",
                        l.along
                    );
                }
            }
            // A pixel's own plateau means are its level's: the pixel the edge lies in is
            // never taken for plateau. With plateaus taken about each line's first
            // reading and the blur read as σ 0.3, it was on some lines, 6–9 levels off
            // over 500–1000 frames.
            for l in &r.lines {
                for (c, sides) in l.plateau.iter().enumerate() {
                    for (&(sum, n), level) in sides.iter().zip([40.0, 64.0]) {
                        let off = (sum / f64::from(n.max(1)) - level).abs();
                        assert!(
                            n == 0 || off < 5.0 * 3.0 / f64::from(n).sqrt(),
                            "edge at {edge}: line {} pixel {c}: {off:.2} off its level over {n} frames",
                            l.along
                        );
                    }
                }
            }
            // Every line weighed by its learned contrast (24 levels): the first frame's
            // three pixels a side put the weights anywhere in 0.6–2.1× 24²; learned, they
            // are within 1.2–1.7 % of it (the levels' noise alone, 0.5 %).
            for l in &r.lines {
                assert!(
                    (l.weight / (24.0 * 24.0) - 1.0).abs() < 0.03,
                    "line {}: weight {:.0}",
                    l.along,
                    l.weight
                );
            }
            // The biweight's typical scale is the lines' scatter about the fit: σ/C =
            // 0.125 px a line, up to 1.4× that where a neighbour pixel is read, less the
            // fit's 2 degrees of freedom of 19 (0.150 and 0.112 px measured).
            let typical = r.follow.typical_scale;
            assert!(
                (0.1..0.18).contains(&typical),
                "edge at {edge}: typical scale {typical:.3} px"
            );
            // 1.50× and 1.35× measured (1.64× and 1.57× with the first frame's weights
            // and the biweight at each frame's own scale); the estimate's own s.e. is 4 %
            // (1400 frames).
            assert!(var < 1.65, "edge at {edge}: variance {var:.2}× the bound");
        }
    }

    #[test]
    fn a_barely_moving_sharp_edge_at_a_pixel_s_centre_is_not_read_as_blurred() {
        // Low light on a sharp edge near a pixel's centre that moves ±0.025 px, less than the
        // fits' own error (σ/C over √20 lines: 0.028 px). Binned about the fits, the
        // pixels a little way from the edge lie nearer to it than their bins say (the
        // fits' error, not the edge, sets most of their distance), so the profile looks
        // flatter than a step: fitted so, it read as blurred, and each line read three
        // pixels' noise instead of one.
        for (edge, seed) in [
            (19.5, 3),
            (19.5, 4),
            (19.45, 5),
            (19.5, 7),
            (19.3, 9),
            (19.5, 10),
        ] {
            let truth =
                |k: u64| edge + 0.015 * (k as f64 * 0.05).sin() + 0.01 * (k as f64 * 2.1).sin();
            let (r, var) = faint_step(edge, seed, 600, truth);
            assert_eq!(r.blur, 0.0, "edge at {edge}, noise {seed}: read as blurred");
            // 0.93–1.19× measured; 2.9–4.2× before, each read as σ 0.2–0.35 (three pixels
            // a line). The estimate's own s.e. is 6 % (500 frames): 1.4 is three of them
            // above the largest.
            assert!(
                var < 1.4,
                "edge at {edge}, noise {seed}: variance {var:.2}× the bound"
            );
        }
    }

    #[test]
    fn the_3_by_3_solve_inverts_a_known_system_and_declines_a_singular_one() {
        let m = [[4.0, 1.0, 2.0], [1.0, 3.0, 0.5], [2.0, 0.5, 5.0]];
        let x = [0.3, -1.2, 2.5];
        let r: Vec<f64> = m
            .iter()
            .map(|row| row.iter().zip(&x).map(|(a, b)| a * b).sum())
            .collect();
        let got = solve3(m, [r[0], r[1], r[2]]).expect("a regular system");
        for (g, w) in got.iter().zip(&x) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
        let singular = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]];
        assert_eq!(solve3(singular, [1.0, 2.0, 3.0]), None);
    }

    #[test]
    fn a_clutter_step_beside_a_sharp_edge_is_not_read_as_blur() {
        // Low light on a perfectly sharp edge (background 23, beam 62, noise σ 3, 20
        // lines) inside a pixel, moving ±0.29 px; then with clutter a user's ROI meets.
        // A brighter patch of background (41) whose slanting edge meets the beam's a
        // pixel from it on some lines: binned about each line's own mean position (errors
        // of 0.05–0.1 px a line over 32 frames) the blur read σ 0.1 on the plain edge
        // (2.0× the bound) and, with the patch's lines in, σ 0.5 (5.6×, gain 0.91): the
        // reach took in the static pixel, which never learned its own level. A patch
        // (35) behind the beam on 17 of the 20 lines, reaching a pixel above the edge's
        // pixel: too many lines to leave out as misfits, it read σ 0.8, gain 0.74 and
        // 4.2× the bound (read sharp, with the plateaus taken about the first frame's
        // line, gain 1.12). The bound is σ²/ΣC² over the lines' steps C at the edge (the
        // background's level at `row`).
        let slanted = |x: usize, y: usize| x as f64 >= 24.0 + (18.0 - y as f64) * 0.5;
        let behind = |x: usize, y: usize| x >= 13 && y >= 18;
        type Case<'a> = (&'a str, &'a dyn Fn(usize, usize) -> bool, f64, usize);
        let cases: [Case<'_>; 3] = [
            ("plain", &|_, _| false, 23.0, 18),
            ("slanted patch", &slanted, 41.0, 18),
            ("patch behind", &behind, 35.0, 19),
        ];
        for (name, patch, level, row) in cases {
            let noise = crate::rng::Stream::new(3, 0x5e);
            let truth =
                |k: u64| 19.37 + 0.29 * (k as f64 * 0.06).sin() + 0.01 * (k as f64 * 2.1).sin();
            let background = |x: usize, y: usize| if patch(x, y) { level } else { 23.0 };
            let frame = |k: u64| {
                let n = noise.child(k);
                (0..40 * 40)
                    .map(|i| {
                        let (x, y) = (i % 40, i / 40);
                        let cover = blurred_overlap(y as f64, y as f64 + 1.0, truth(k), 1e9, 0.0);
                        let b = background(x, y);
                        (b + (62.0 - b) * cover + 3.0 * n.normal(i as u64)) as f32
                    })
                    .collect::<Vec<f32>>()
            };
            let mut r = read(&frame(0), &map(19.37), 4);
            let (read, moved): (Vec<f64>, Vec<f64>) = (0..1500u64)
                .map(|k| (r.read(&gray(&frame(k))).0.offset, truth(k) - truth(0)))
                .skip(100)
                .unzip();
            let n = read.len() as f64;
            let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
            let (mr, mm) = (mean(&read), mean(&moved));
            let gain = read
                .iter()
                .zip(&moved)
                .map(|(r, m)| (r - mr) * (m - mm))
                .sum::<f64>()
                / moved.iter().map(|m| (m - mm).powi(2)).sum::<f64>();
            let var = read
                .iter()
                .zip(&moved)
                .map(|(r, m)| ((r - mr) - gain * (m - mm)).powi(2))
                .sum::<f64>()
                / n;
            let bound = 9.0
                / (10..30)
                    .map(|x| (62.0 - background(x, row)).powi(2))
                    .sum::<f64>();
            assert_eq!(r.blur, 0.0, "{name}: read as blurred");
            // 1.006, 1.006 and 1.031 measured; the gain's own s.e. is 0.3 % (0.025 px of
            // noise on 0.2 px rms of motion, 1400 frames). Behind the patch the edge's own
            // pixel, which the edge never leaves, was put on the beam's plateau in up to
            // 18 frames of 1500 (the first, before the levels were learned), and they pull
            // its level toward its mixed values: 0.04 is three of the gain's s.e. above
            // that.
            let tolerance = if name == "patch behind" { 0.04 } else { 0.02 };
            assert!((gain - 1.0).abs() < tolerance, "{name}: gain {gain:.3}");
            // 1.21×, 1.72× and 1.91× measured (the patches' lines hold their step beside
            // the edge); the estimate's own s.e. is 4 % (1400 frames).
            let limit = match name {
                "plain" => 1.35,
                "slanted patch" => 2.0,
                _ => 2.2,
            };
            assert!(
                var < limit * bound,
                "{name}: variance {:.2}× the bound",
                var / bound
            );
        }
    }

    #[test]
    fn noise_does_not_widen_a_sharp_edge_s_reach_and_a_lens_blur_is_still_found() {
        // Low light: a step of 36 gray levels under noise σ 3 (0.083 px a pixel), the edge
        // moving ±0.3 px over the frames the blur is fitted on. On a sharp edge the
        // binned profiles still fit a little blur best (the fits' own error smears them:
        // σ 0.05–0.15 on each of these seeds); the rule must never read it wider than the
        // best fit, and sharper in all. A lens σ 0.5 px must be found to a grid step
        // above and two below: the sharpest blur within three of noise's spreads read
        // 0.40 here, and a reach of 0.5 + 3·0.4 px leaves Φ(−3.4) = 3e-4
        // of a σ 0.5 transition beyond it.
        for (psf, range) in [(0.0, 0.0..=1.5), (0.5, 0.40..=0.55)] {
            let (mut chosen, mut best) = (0.0, 0.0);
            for seed in 0..8 {
                let noise = crate::rng::Stream::new(seed, 0x5e);
                let frame = |k: u64| {
                    let edge = 19.37 + 0.3 * (k as f64 * 0.4).sin();
                    let n = noise.child(k);
                    let (w, h) = (40usize, 40usize);
                    (0..w * h)
                        .map(|i| {
                            let y = (i / w) as f64;
                            let cover = blurred_overlap(y, y + 1.0, edge, 1e9, psf);
                            (40.0 + 36.0 * cover + 3.0 * n.normal(i as u64)) as f32
                        })
                        .collect::<Vec<f32>>()
                };
                let mut r = read(&frame(0), &map(19.37), 4);
                for k in 0..u64::from(BLUR_FRAMES) {
                    let g = frame(k);
                    r.read(&gray(&g));
                }
                assert!(
                    range.contains(&r.blur),
                    "psf {psf}, seed {seed}: blur {}",
                    r.blur
                );
                assert_eq!(r.blur, r.fitted_blur(BLUR_NOISES));
                let b = r.fitted_blur(0.0);
                assert!(r.blur <= b, "psf {psf}, seed {seed}: {} > best {b}", r.blur);
                (chosen, best) = (chosen + r.blur, best + b);
            }
            if psf == 0.0 {
                assert!(chosen < best, "sharp: chosen {chosen}, best {best}");
            }
        }
    }

    #[test]
    fn the_area_reading_is_linear_in_the_edge_at_every_sub_pixel_phase_and_blur() {
        // A window of ±3 px holds a blur of σ ≤ 0.5 px moving ±0.75 px; σ = 0.8 wants ±4
        // (with ±3 its tail beyond the window reads 1e-4 px).
        for (psf, half) in [(0.0, 3), (0.3, 3), (0.5, 3), (0.8, 4)] {
            let start = 19.37;
            let mut r = reading_with(start, psf, half);
            assert_eq!(r.across(), Across::Y);
            let (first, _) = r.follow.base;
            assert!(
                (first - (start - 10.0)).abs() < 1e-4,
                "psf {psf}: first {first}"
            );
            let mut worst = 0f64;
            // From the first frame's position out to +0.75 px, back to −0.75 px and home,
            // 0.025 px a frame.
            for k in 0..=120 {
                let shift = 0.75 * (std::f64::consts::TAU * k as f64 / 120.0).sin();
                let g = crop(start + shift, psf);
                let gray = gray(&g);
                let (loc, _) = r.read(&gray);
                worst = worst.max((loc.offset - shift).abs());
                assert_eq!(loc.lines_used, 20);
            }
            // f32 pixels: 160 levels of contrast to 1e-7 relative, summed over 7 pixels
            // (2e-5 px at most); and a blurred edge's tails: the second pass takes for
            // plateau the pixels beyond 3σ + REREAD_SLACK_SIGMAS·σ of the reach, each side's
            // holding at most σ·φ(z)/z² of the step, z = 3 + REREAD_SLACK_SIGMAS (with a
            // slack of 0.1 px instead, measured 7e-8 px at psf 0, 3.3e-5 at σ 0.3, 9.5e-5
            // at 0.5, 1.6e-4 at 0.8).
            let tail = if psf > 0.0 {
                let z = 3.0 + REREAD_SLACK_SIGMAS;
                let phi = (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
                2.0 * psf * phi / (z * z)
            } else {
                0.0
            };
            let bound = 2e-5 + tail;
            assert!(
                worst < bound,
                "psf {psf}: worst error {worst} px (bound {bound})"
            );
        }
    }

    #[test]
    fn the_field_is_the_plane_whose_likelihood_centres_on_the_located_edge() {
        let mut r = reading_at(20.0, 0.0);
        let g = crop(20.3, 0.0);
        let gray = gray(&g);
        let params = FilterParams::default();
        let (loc, view) = r.read(&gray);
        assert!((loc.offset - 0.3).abs() < 1e-4);
        // At the located edge (ROI y = 10.3) the field reads T; s further, T + σ_RGB.
        let at = |y: f64| {
            let v = (y + 1.0 - 0.5) as usize;
            let f = (y + 1.0 - 0.5) - v as f64;
            let row = |j: usize| view.data[j * view.width + 5] as f64;
            255.0 * (row(v) + f * (row(v + 1) - row(v)))
        };
        assert!((at(10.3) - params.target as f64).abs() < 1e-2);
        let s = params.edge_sigma_px as f64;
        assert!((at(10.3 + s) - params.target as f64 - params.sigma_rgb as f64).abs() < 1e-2);
    }

    /// The reading's gain and its rms error, from a ±`amp` px sinusoid of the edge over
    /// 120 frames of `frame(shift, k)`, `k` the frame's index.
    fn gain_of(mut r: EdgeReading, amp: f64, frame: impl Fn(f64, usize) -> Vec<f32>) -> (f64, f64) {
        let (mut sxy, mut sxx, mut err) = (0.0, 0.0, 0.0);
        for k in 0..120 {
            let shift = amp * (std::f64::consts::TAU * k as f64 / 40.0).sin();
            let g = frame(shift, k);
            let (loc, _) = r.read(&gray(&g));
            sxy += shift * loc.offset;
            sxx += shift * shift;
            err += (loc.offset - shift).powi(2);
        }
        (sxy / sxx, (err / 120.0).sqrt())
    }

    #[test]
    fn a_static_step_beside_the_edge_does_not_shrink_the_reading() {
        // A beam's sharp edge (200 below) at 19.37 passing in front of clutter (110) that
        // begins 4 px above it on a background of 40: the moving step is 90 levels, the
        // window's far level 160 below the beam. Read with the far level the motion
        // comes out at 90/160 of itself.
        let (start, psf) = (19.37, 0.0);
        let frame = |shift: f64, _: usize| -> Vec<f32> {
            let (w, h) = (40usize, 40usize);
            let mut v = vec![0f32; w * h];
            for y in 0..h {
                let cover = blurred_overlap(y as f64, y as f64 + 1.0, start + shift, 1e9, psf);
                let behind = if y >= 15 { 110.0 } else { 40.0 };
                for x in 0..w {
                    v[y * w + x] = (behind + (200.0 - behind) * cover) as f32;
                }
            }
            v
        };
        let g = frame(0.0, 0);
        let m = map(start);
        let r = read(&g, &m, 4);
        assert!(
            (r.setup.contrast - 90.0).abs() < 1.0,
            "{}",
            r.setup.contrast
        );
        let (gain, rms) = gain_of(r, 0.2, frame);
        assert!(
            (gain - 1.0).abs() < 1e-3 && rms < 1e-3,
            "gain {gain}, rms {rms}"
        );
    }

    /// A sharp edge (`beam` below, 40 above) at 19.37 moving 0.3 px, noise σ 4; in the
    /// crop's columns `bad` (the ROI's 20 lines are columns 10–29) clutter of `clutter`
    /// lies behind the beam from row 19 on, so the edge's own pixel shows it beside the
    /// edge. The reading's gain over its first 40 frames, before any line's gain is known
    /// to ±0.02, and over frames 200–300.
    fn clutter_gains(bad: std::ops::Range<usize>, beam: f64, clutter: f64) -> (f64, f64) {
        let (start, amp) = (19.37, 0.3);
        let noise = crate::rng::Stream::new(7, 0x6a);
        let frame = |k: usize, shift: f64| -> Vec<f32> {
            let n = noise.child(k as u64);
            (0..40 * 40)
                .map(|i| {
                    let (x, y) = (i % 40, (i / 40) as f64);
                    let cover = blurred_overlap(y, y + 1.0, start + shift, 1e9, 0.0);
                    let behind = if y >= 19.0 && bad.contains(&x) {
                        clutter
                    } else {
                        40.0
                    };
                    (behind + (beam - behind) * cover + 4.0 * n.normal(i as u64)) as f32
                })
                .collect()
        };
        let mut r = read(&frame(0, 0.0), &map(start), 4);
        let mut sums = [(0.0, 0.0); 2];
        for k in 0..300 {
            let shift = amp * (std::f64::consts::TAU * k as f64 / 40.0).sin();
            let (loc, _) = r.read(&gray(&frame(k, shift)));
            let part = match k {
                0..40 => 0,
                200.. => 1,
                _ => continue,
            };
            sums[part].0 += shift * loc.offset;
            sums[part].1 += shift * shift;
        }
        (sums[0].0 / sums[0].1, sums[1].0 / sums[1].1)
    }

    #[test]
    fn lines_whose_edge_pixel_holds_clutter_are_read_at_their_own_gain_when_few() {
        // Clutter of 120 behind a beam of 200: those lines see a step of 80 where their
        // levels say 160, and read half their motion. One frame's fit holds about
        // 0.007 px of noise (σ/160 over 16–20 lines), so over 100 frames of 0.21 px rms a
        // gain reads to ±0.0035, over 40 to ±0.005. 4 lines of 20: (16 + 4 / 2) / 20 = 0.9
        // as read at first (the biweight turns down part of their weight), then the
        // motion itself.
        let (early, late) = clutter_gains(12..16, 200.0, 120.0);
        assert!(early < 0.97, "early gain {early}");
        assert!((late - 1.0).abs() < 0.015, "late gain {late}");
    }

    #[test]
    fn an_even_split_of_gains_is_settled_where_8_bit_levels_rule_one_side_out() {
        // The ROI's last 10 lines behind clutter that halves their step: both halves
        // read 0.75 of the motion at first. (With the clutter in the ROI's middle,
        // columns 12–21, the two lines left of it read 1.07 of the others' gain and the
        // settled reading 1.02–1.04 of the motion: the clutter's lines' first readings,
        // 0.18 px off, tilt the line the plateaus are judged about, which puts the edge
        // 0.2 px off on those two, and their edge's pixel is taken for the beam's plateau
        // in frames where it still holds the edge. Not the gains' judge.)
        // A beam of 200 on 40, clutter of 120: were the clutter's lines true, the others
        // would read twice the motion, a moving step of 320 levels where 8 bits allow
        // at most 215 (255 − 40) beside their levels' 160. So the clutter's lines are
        // read at their gain, and the reading, once the gains are judged, is the motion.
        let (early, late) = clutter_gains(20..30, 200.0, 120.0);
        assert!((early - 0.75).abs() < 0.02, "early gain {early}");
        assert!((late - 1.0).abs() < 0.015, "late gain {late}");
        // A beam of 120 on 40, clutter of 80: the other reading would need a step of 160
        // beside levels of 80, which 8 bits allow (up to 215). Which half is true is not
        // known, and all are read as they are. (σ 4 on a step of 80: over 1200 frames its
        // windows of 100 read 0.744–0.769.)
        let (early, late) = clutter_gains(20..30, 120.0, 80.0);
        assert!((early - 0.75).abs() < 0.03, "early gain {early}");
        assert!((late - 0.75).abs() < 0.03, "late gain {late}");
    }

    #[test]
    fn lines_at_one_end_of_the_roi_read_the_edge_without_extrapolating_their_noise() {
        // The edge seen on 5 lines at one end of a 20-line ROI (a bar over the rest),
        // each line's pixels with noise σ 2.5 on a step of 160: a line reads about
        // 0.04 px rms, the five together 0.018 at their centre. At the ROI's centre,
        // 7.5 px away, with the slope kept to a third (their 2 px² of spread against
        // the prior's 4) it measured 0.038; with a free slope 0.13.
        let start = 19.37;
        let noise = crate::rng::Stream::new(7, 1);
        let frame = |shift: f64, k: u64| -> Vec<f32> {
            let mut v = crop(start + shift, 0.0);
            let n = noise.child(k);
            for (i, p) in v.iter_mut().enumerate() {
                if i % 40 >= 15 {
                    *p = 20.0; // the bar
                } else {
                    *p += 2.5 * n.normal(i as u64) as f32;
                }
            }
            v
        };
        // The default windows (± 4 px).
        let mut r = read(&frame(0.0, 0), &map(start), 4);
        assert_eq!(r.setup.lines, 5);
        let mut err = 0.0;
        for k in 1..=200u64 {
            let shift = 0.2 * (std::f64::consts::TAU * k as f64 / 40.0).sin();
            let g = frame(shift, k);
            let (loc, _) = r.read(&gray(&g));
            err += (loc.offset - shift).powi(2);
        }
        let rms = (err / 200.0).sqrt();
        assert!(rms < 0.05, "rms {rms}");
    }

    #[test]
    fn weights_taken_at_the_typical_scale_cost_little_on_noise_and_still_ignore_outliers() {
        // 19 lines reading noise σ 0.137 px (a faint step's lines), 4000 frames, paired:
        // the biweight at each frame's own median absolute residual turns down lines that
        // only read noise where that median falls low, at no less than the typical scale
        // it costs the biweight's own 5 %.
        let noise = crate::rng::Stream::new(7, 0x51);
        let sigma = 0.137;
        let (mut plain, mut own, mut typical) = (0.0, 0.0, 0.0);
        let mut excess = Vec::new();
        let frames = 4000;
        for k in 0..frames {
            let n = noise.child(k);
            let points: Vec<(f64, f64, f64)> = (0..19)
                .map(|i| (i as f64 - 9.0, sigma * n.normal(i), 1.0))
                .collect();
            let at_own = robust_fit(&points, SLOPE_PRIOR_PX2, 0.0).0.offset.powi(2);
            let at_typical = robust_fit(&points, SLOPE_PRIOR_PX2, sigma).0.offset.powi(2);
            plain += weighted_line(&points, &[1.0; 19], SLOPE_PRIOR_PX2)
                .0
                .powi(2);
            own += at_own;
            typical += at_typical;
            excess.push(at_own - at_typical);
        }
        // The difference's standard error, in the plain fit's variance.
        let n = frames as f64;
        let mean = excess.iter().sum::<f64>() / n;
        let se = (excess.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
            / n.sqrt()
            / (plain / n);
        let (own, typical) = (own / plain, typical / plain);
        // 1.070 and 1.031 measured; the biweight's efficiency at a known scale is 95 %.
        assert!(
            typical < 1.055,
            "at the typical scale: {typical:.3}× the plain fit's variance"
        );
        assert!(
            own - typical > 3.0 * se,
            "own scale {own:.3}×, typical {typical:.3}× (s.e. {se:.4})"
        );
        // Lines 1.5 px off (an occluder's edge) still count for nothing.
        let mut points: Vec<(f64, f64, f64)> = (0..19)
            .map(|i| (i as f64 - 9.0, sigma * noise.child(frames).normal(i), 1.0))
            .collect();
        for i in [2, 7, 15] {
            points[i].1 += 1.5;
        }
        let (fit, robust) = robust_fit(&points, SLOPE_PRIOR_PX2, sigma);
        assert!([2, 7, 15].iter().all(|&i| robust[i] == 0.0), "{robust:?}");
        assert_eq!(fit.used, 16);
    }

    #[test]
    fn the_robust_line_ignores_lines_that_disagree_with_most() {
        let mut points: Vec<(f64, f64, f64)> = (0..20)
            .map(|i| (i as f64 - 9.5, 0.1 + 0.01 * (i as f64 - 9.5), 1.0))
            .collect();
        points[3].1 = 2.0;
        points[11].1 = -1.5;
        let fit = robust_line(&points, 0.0);
        assert!((fit.offset - 0.1).abs() < 1e-9 && (fit.slope - 0.01).abs() < 1e-9);
        assert_eq!(fit.used, 18);
    }

    #[test]
    fn a_map_ridge_off_the_step_does_not_put_the_levels_on_a_moving_bar() {
        // A beam's sharp edge (200 below a background of 40) at 19.37, and a bright bar
        // (250) whose bottom edge is 5 px above it, moving 0.5 px at a frequency of its
        // own; the map's ridge 2 px into the beam, as a learned map's can stand there.
        // With the rooms taken from the map's ridge, the lines' low levels, beside the
        // step, took in the bar, and every line was refused as faint. (A window stays
        // 2 px short of another step, room for that step's motion within the pixel it
        // was seen in: moving 0.8 px, this bar reaches a level pixel in some frames, and
        // the reading's error is 0.003 px rms.)
        let start = 19.37;
        let frame = |shift: f64, k: usize| -> Vec<f32> {
            let (w, h) = (40usize, 40usize);
            let bar = 0.5 * (std::f64::consts::TAU * k as f64 / 7.0).sin();
            let bottom = start - 5.0 + bar;
            let mut v = vec![0f32; w * h];
            for y in 0..h {
                let (y0, y1) = (y as f64, y as f64 + 1.0);
                let beam = blurred_overlap(y0, y1, start + shift, 1e9, 0.0);
                let over = blurred_overlap(y0, y1, bottom - 3.0, bottom, 0.0);
                for x in 0..w {
                    v[y * w + x] = (40.0 + 160.0 * beam + 210.0 * over) as f32;
                }
            }
            v
        };
        let r = read(&frame(0.0, 0), &map(start + 2.0), 4);
        // Noise-free: exact but for f32 pixels (measured gain 1 + 7e-9, rms 3e-8 px); a
        // bar reaching a level pixel reads 1e-3 px and more.
        let (gain, rms) = gain_of(r, 0.2, frame);
        assert!(
            (gain - 1.0).abs() < 1e-5 && rms < 1e-5,
            "gain {gain}, rms {rms}"
        );
    }

    #[test]
    fn a_window_holding_a_second_step_is_told_from_one_sharp_or_blurred_step() {
        // Noise σ 2.5, the cantilever's.
        let at = |p: &[f32]| two_steps(|c| p[c], 0, p.len(), step_floor(2.5));
        // A clutter patch's edge (79 → 135) 3 px before a beam's (133 → 205): line 4 of
        // `top_06` at scene seed 1.
        assert!(at(&[79.0, 135.0, 144.0, 133.0, 205.0]));
        // One sharp step, split over two pixels by area coverage, and one blurred step.
        assert!(!at(&[75.0, 75.0, 120.0, 205.0, 205.0]));
        assert!(!at(&[75.0, 85.0, 120.0, 170.0, 200.0, 205.0]));
        // Noise around a step of 38 levels (a quarter of the light): above a third of
        // it, below the floor of noise σ 3.
        let dim = [10.0, 23.0, 8.0, 11.0, 49.0, 47.0];
        assert!(two_steps(|c| dim[c], 0, 6, 0.0));
        assert!(!two_steps(|c| dim[c], 0, 6, step_floor(3.0)));
    }

    #[test]
    fn a_line_s_rough_ridge_is_its_map_s_maximum_nearest_the_profile_s_ridge() {
        // Column 0 of `top_06` (scene seed 1, distractor), the student's map: a clutter
        // patch's edge at 4 marked more (0.71) than the beam's at 6–7 (0.60), the ridge 6.
        let map = [
            0.85, 0.76, 0.83, 0.43, 0.71, 0.43, 0.60, 0.44, 0.39, 0.45, 0.19, 0.01, 0.02, 0.0, 0.0,
            0.0f32,
        ];
        assert_eq!(nearest_maximum(|c| map[c], 16, 6, 3, 0.0), 6);
        // A maximum below half the strongest is no ridge; with no maximum in reach, the
        // strongest value there.
        let weak = [0.1, 0.9, 0.2, 0.3, 0.2, 0.1, 0.1f32];
        assert_eq!(nearest_maximum(|c| weak[c], 7, 3, 3, 0.1), 1);
        assert_eq!(nearest_maximum(|c| weak[c], 7, 5, 1, 0.1), 4);
        // Equally near: the stronger.
        let two = [0.1, 0.5, 0.1, 0.7, 0.1f32];
        assert_eq!(nearest_maximum(|c| two[c], 5, 2, 3, 0.0), 3);
    }

    #[test]
    fn of_maxima_within_4_px_the_strongest_stands_for_the_edge() {
        // The student's map across a beam's top edge (between pixels 7 and 8) at a
        // quarter of the light, scene seed 1: shoulders at 5 and 9 beside the ridge at 7.
        let map = [
            0.079, 0.085, 0.077, 0.172, 0.214, 0.507, 0.494, 0.840, 0.680, 0.683, 0.457, 0.245,
            0.132, 0.075, 0.063, 0.060f32,
        ];
        assert_eq!(strong_peaks(&map, 0.05), vec![7]);
        assert_eq!(
            choose_edge(&map),
            Some(Ok(EdgeChoice {
                ridge: 7,
                others: vec![]
            }))
        );
        // Maxima 4 px apart are two edges, the weaker one too.
        let two = profile(20, &[(6, 0.9), (10, 0.5)]);
        assert_eq!(strong_peaks(&two, 0.05), vec![6, 10]);
    }

    #[test]
    fn the_ridge_nearest_the_centre_is_chosen_unless_two_cannot_be_told_apart() {
        let profile = |peaks: &[(usize, f32)]| {
            let mut p = vec![0.1f32; 20];
            for &(i, v) in peaks {
                p[i] = v;
            }
            p
        };
        // The centre is 9.5: 11 is nearer than 4, whichever is stronger.
        assert_eq!(
            choose_edge(&profile(&[(4, 0.9), (11, 0.7)])),
            Some(Ok(EdgeChoice {
                ridge: 11,
                others: vec![4]
            }))
        );
        assert_eq!(choose_edge(&[0.1f32; 20]), None);
        // 8 and 12 are 1.5 and 2.5 from the centre: less than TIE_PX apart in that.
        assert_eq!(
            choose_edge(&profile(&[(8, 0.9), (12, 0.9)])),
            Some(Err(Ambiguity::AsNearTheCentre(8, 12)))
        );
        // 10 and 14: told apart by the centre, and 4 px apart leave a plateau between.
        assert_eq!(
            choose_edge(&profile(&[(10, 0.9), (14, 0.9)])),
            Some(Ok(EdgeChoice {
                ridge: 10,
                others: vec![14]
            }))
        );
    }
}
