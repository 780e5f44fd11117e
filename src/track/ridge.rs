//! HED-PF's reading of magnified crops: the edge map's ridge, located line by line.
//!
//! Magnification (the PMM of `crate::magnify`) moves each level of the steerable pyramid
//! by α times its band-passed phase and leaves the low-pass residual as it was. A reading
//! that is linear in the image, such as the area of [`super::subpixel`], weighs a
//! band-pass level by the integral of its kernel, which is zero: over a window wider than
//! the levels it reads the residual's motion, the unmagnified one. What shows the
//! magnified motion is where the gradient is strongest, the ridge of the edge map: the
//! magnified edge's transition is many pixels wide (a blurred step where the clipping
//! levels are left out, `magnification.min_wavelength_px`; ghosts where they are not),
//! and moves by α·δ, many pixels a second.
//!
//! On the map as it is, the filter's likelihood (eq. 17) is as wide and as faint as that
//! ridge, and the cloud lags the motion (the paper's square at α = 20 with the clipping
//! levels left out: 11.3 px of the ideal magnification's 17.2). So each line's ridge is
//! located instead, by a least-squares parabola through the map about its maximum near
//! where the edge is expected, the lines' displacements are combined by the robust
//! straight-line fit of the sub-pixel reading, and the filter reads the plane about that
//! line, as it does there.

use super::particle_filter::{EdgeView, FilterParams};
use super::subpixel::{
    Across, FirstEdge, Follow, Located, Unreadable, fewest_lines, map_at, robust_line, solve3,
};

/// The narrowest ridge read here: a parabola's half-width of 2 px, a ridge some 3.5 px
/// wide at half height, about twice the builtin model's ridge on a sharp edge (2 px).
/// A narrower ridge is the first frame's own sharp edge (magnified crops begin as the
/// frames are, unless `magnification.min_wavelength_px` leaves levels out), and a
/// parabola through three points of it locks to the pixels: on the two-tone square
/// (±3 px magnified) the in-band gain fell from 10.35 to 9.88 of 11. Such crops are read
/// on the map, as before.
const MIN_HALF: usize = 2;

/// The narrowest likelihood about a located ridge, px (the job's `edge_sigma_px` where
/// wider). The ridge is located no finer (see [`locate`]), and with the cloud spread by
/// the map's 2.5 px a frame a likelihood of 0.05 px left 2.5 % of M effective on the
/// paper's square at α = 20, near `low_ess`; 0.2 px leaves 10 %, for the same series.
const RIDGE_SIGMA_PX: f32 = 0.2;

/// The reading of one magnified ROI, set up on its first map.
#[derive(Debug, Clone)]
pub struct RidgeReading {
    /// The line the lines' ridges are fitted to, frame to frame, and the filter's field.
    follow: Follow,
    /// The lines that see the edge.
    lines: Vec<RidgeLine>,
    /// The parabola's half-width, px: half the first frame's ridge half-width at half
    /// height.
    half: usize,
}

/// One line across the edge that sees its ridge.
#[derive(Debug, Clone, Copy)]
struct RidgeLine {
    /// Its index along the ROI.
    index: usize,
    /// Its offset from the ROI's centre along the edge, px.
    along: f64,
    /// Its ridge's position across on the first frame, ROI px.
    first: f64,
    /// The ridge's height above the map's floor, squared.
    weight: f64,
}

impl RidgeReading {
    /// Sets the reading up on the first frame's map: the axis across the edge (`given`,
    /// or the one the map varies more along), the ridge nearest the ROI's centre, and the
    /// lines that see it.
    pub fn new(
        map: &EdgeView<'_>,
        roi_w: usize,
        roi_h: usize,
        params: &FilterParams,
        given: Option<Across>,
    ) -> Result<Self, Unreadable> {
        let first = FirstEdge::find(map, roi_w, roi_h, given)?;
        let (across, (profile, _)) = (first.across, first.profiles());
        let (n_across, n_along) = across.extents(roi_w, roi_h);
        let ridge = first.choice.ridge;
        // The ridge's half-width at half height above the profile's floor.
        let floor = profile.iter().copied().fold(f32::MAX, f32::min);
        let level = floor + 0.5 * (profile[ridge] - floor);
        let reach = |step: isize| {
            let mut i = ridge as isize;
            while (0..n_across as isize).contains(&(i + step))
                && profile[(i + step) as usize] >= level
            {
                i += step;
            }
            (i - ridge as isize).unsigned_abs()
        };
        let half_width = (reach(-1) + reach(1)) as f64 / 2.0 + 0.5;
        let half = ((half_width / 2.0).round() as usize).clamp(1, (n_across / 4).max(1));
        if half < MIN_HALF {
            return Err(Unreadable::Sharp);
        }
        let centre = n_along as f64 / 2.0;
        let at = |a: usize, c: usize| map_at(map, across, a, c);
        let mut lines: Vec<RidgeLine> = Vec::new();
        for a in 0..n_along {
            let Some(first) = locate(&at, a, n_across, ridge as f64 + 0.5, 3.0, half) else {
                continue;
            };
            let height = (at(a, (first as usize).min(n_across - 1)) - floor).max(0.0) as f64;
            lines.push(RidgeLine {
                index: a,
                along: a as f64 + 0.5 - centre,
                first,
                weight: height * height,
            });
        }
        // A line whose ridge is much weaker than the median one does not see the edge.
        let mut weights: Vec<f64> = lines.iter().map(|l| l.weight).collect();
        weights.sort_by(f64::total_cmp);
        let median = weights.get(weights.len() / 2).copied().unwrap_or(0.0);
        lines.retain(|l| l.weight > 0.25 * median && l.weight > 0.0);
        if lines.len() < fewest_lines(n_along) {
            return Err(Unreadable::TooFewLines {
                clipped: 0,
                faint: n_along - lines.len(),
            });
        }
        let points: Vec<(f64, f64, f64)> =
            lines.iter().map(|l| (l.along, l.first, l.weight)).collect();
        let fit = robust_line(&points, 0.0);
        let edge_sigma = params.edge_sigma_px.max(RIDGE_SIGMA_PX);
        Ok(Self {
            follow: Follow::new(
                across,
                (fit.offset, fit.slope),
                centre,
                0.0,
                roi_w,
                roi_h,
                params,
                edge_sigma,
            ),
            lines,
            half,
        })
    }

    /// The axis across the edge.
    pub fn across(&self) -> Across {
        self.follow.across
    }

    /// Reads one frame's map (the first included) and returns the field for the filter.
    pub fn read(&mut self, map: &EdgeView<'_>) -> (Located, EdgeView<'_>) {
        let across = self.follow.across;
        let (n_across, _) = self.follow.extents();
        let (offset_p, slope_p) = self.follow.predicted();
        // How far from its prediction a ridge is looked for: the parabola's reach, two
        // pixels, and three times the fits' rms miss.
        let search = self.half as f64 + 2.0 + 3.0 * self.follow.miss.sqrt();
        let at = |a: usize, c: usize| map_at(map, across, a, c);
        let points: Vec<(f64, f64, f64)> = self
            .lines
            .iter()
            .filter_map(|l| {
                let predicted = l.first + offset_p + slope_p * l.along;
                let c = locate(&at, l.index, n_across, predicted, search, self.half)?;
                Some((l.along, c - l.first, l.weight))
            })
            .collect();
        // Too few ridges this frame: the last reading is held.
        let fit = self.follow.fit(&points);
        self.follow.conclude(fit)
    }
}

/// The ridge's position across line `a` (ROI px, pixel centres at +0.5): the map's
/// strongest value within `search` px of `predicted`, refined by the vertex of the
/// least-squares parabola through the values within `half` px of it. `None` where the
/// strongest value lies at the ROI's end (the ridge may be beyond it) or the values make
/// no maximum.
fn locate(
    at: &impl Fn(usize, usize) -> f32,
    a: usize,
    n_across: usize,
    predicted: f64,
    search: f64,
    half: usize,
) -> Option<f64> {
    let lo = (predicted - search).floor().max(0.0) as usize;
    let hi = ((predicted + search).ceil() as usize).min(n_across - 1);
    if lo >= hi {
        return None;
    }
    let top = (lo..=hi).max_by(|&i, &j| at(a, i).total_cmp(&at(a, j)))?;
    if top == 0 || top + 1 == n_across {
        return None;
    }
    // The parabola through the values about the top pixel's centre, then again about
    // each vertex found, the window's end pixels weighed by how much of them lies within
    // `half` + ½ px of it: a window that moves continuously with the ridge, not by whole
    // pixels. A parabola through a Gaussian ridge of σ 3 px then misses its centre by up
    // to 0.016 px over the sub-pixel phases (0.027 px about the top pixel alone), of σ
    // 8 px by 0.0024 px.
    let h = half as f64 + 0.5;
    let mut centre = top as f64 + 0.5;
    for _ in 0..PARABOLA_PASSES {
        let from = (centre - h - 1.0).floor().max(0.0) as usize;
        let to = ((centre + h + 1.0).ceil() as usize).min(n_across - 1);
        // Normal equations of v = p0 + p1·t + p2·t², t = x − centre.
        let mut m = [[0.0f64; 3]; 3];
        let mut b = [0.0f64; 3];
        for i in from..=to {
            let t = i as f64 + 0.5 - centre;
            let w = (h + 0.5 - t.abs()).clamp(0.0, 1.0);
            if w == 0.0 {
                continue;
            }
            let v = at(a, i) as f64;
            let basis = [1.0, t, t * t];
            for (row, &br) in m.iter_mut().zip(&basis) {
                for (cell, &bc) in row.iter_mut().zip(&basis) {
                    *cell += w * br * bc;
                }
            }
            for (rhs, &br) in b.iter_mut().zip(&basis) {
                *rhs += w * br * v;
            }
        }
        let [_, p1, p2] = solve3(m, b)?;
        if p2 >= 0.0 {
            return None;
        }
        let vertex = (-p1 / (2.0 * p2)).clamp(-1.0, 1.0);
        centre += vertex;
    }
    Some(centre)
}

/// Fits of [`locate`]'s parabola, each about the last one's vertex.
const PARABOLA_PASSES: usize = 4;

#[cfg(test)]
mod tests {
    use super::*;

    /// A map over a 20 × 80 ROI (and a pixel round it) with a ridge across y of height
    /// 0.3 and σ `width` px at `edge` (ROI px), as the builtin model gives a wide
    /// magnified edge.
    fn map(edge: f64, width: f64) -> Vec<f32> {
        let (w, h) = (22usize, 82usize);
        (0..w * h)
            .map(|i| {
                let d = (i / w) as f64 + 0.5 - 1.0 - edge;
                (0.05 + 0.3 * (-d * d / (2.0 * width * width)).exp()) as f32
            })
            .collect()
    }

    fn view(data: &[f32]) -> EdgeView<'_> {
        EdgeView {
            data,
            width: 22,
            height: 82,
            roi_x: 1,
            roi_y: 1,
        }
    }

    #[test]
    fn a_wide_ridge_moving_many_pixels_a_frame_is_followed_to_a_hundredth_of_a_pixel() {
        // As narrow as a sharp edge's ridge, it is left to the map.
        let sharp = map(40.37, 1.0);
        let r = RidgeReading::new(&view(&sharp), 20, 80, &FilterParams::default(), None);
        assert!(matches!(r, Err(Unreadable::Sharp)), "{r:?}");
        // A parabola through a Gaussian's top misses its centre at some sub-pixel phases
        // (peak locking), less on a wider ridge: measured 0.016 px at σ 3, 0.0024 px at
        // σ 8, small beside α·δ.
        for (width, bound) in [(3.0, 0.02), (8.0, 0.004)] {
            let start = 40.37;
            let first = map(start, width);
            let mut r = RidgeReading::new(&view(&first), 20, 80, &FilterParams::default(), None)
                .expect("a ridge");
            assert_eq!(r.across(), Across::Y);
            let mut worst = 0f64;
            for k in 0..=120 {
                // ±15 px, 2.4 px a frame at its fastest.
                let shift = 15.0 * (std::f64::consts::TAU * k as f64 / 40.0).sin();
                let m = map(start + shift, width);
                let (loc, _) = r.read(&view(&m));
                assert_eq!(loc.lines_used, 20, "σ {width}, frame {k}");
                worst = worst.max((loc.offset - shift).abs());
            }
            assert!(worst < bound, "σ {width}: worst error {worst} px");
        }
    }

    #[test]
    fn a_map_without_a_ridge_is_not_read() {
        let flat = vec![0.1f32; 22 * 82];
        let r = RidgeReading::new(&view(&flat), 20, 80, &FilterParams::default(), None);
        assert!(matches!(r, Err(Unreadable::NoEdge)), "{r:?}");
    }
}
