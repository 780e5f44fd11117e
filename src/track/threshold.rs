//! Edge thresholding (the paper's traditional edge-detection baseline, Fig. 6(b, d)): the
//! ROI's edge map is cut into a binary image (Otsu's threshold, or each pixel against
//! its local mean), and the edge is where the edge pixels' centroid lies. Rows (for an
//! edge across x) or columns (across y) without any edge pixel are the pixel dropouts
//! the paper describes, counted per frame.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::Measurement;
use super::particle_filter::EdgeView;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// One threshold for the ROI, Otsu's (the default).
    #[default]
    Otsu,
    /// Each pixel against the mean of the 15 × 15 pixels around it, plus a tenth of the
    /// ROI's largest edge value.
    LocalMean,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Weighting {
    /// Each edge pixel weighs what its edge value exceeds the threshold by: the centroid
    /// moves continuously as pixels cross the threshold (the default).
    #[default]
    Excess,
    /// Every edge pixel weighs 1: the centroid of the binary image as it is, in steps.
    Binary,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ThresholdOptions {
    pub rule: Rule,
    pub weighting: Weighting,
}

pub struct Threshold {
    options: ThresholdOptions,
    width: usize,
    height: usize,
    /// Whether the edge runs along y (so it fixes x); decided on the first frame.
    along_y: Option<bool>,
}

/// Otsu's threshold of values in [0, 1] (256 bins).
fn otsu(values: &[f32]) -> f32 {
    let mut hist = [0u32; 256];
    for &v in values {
        hist[((v.clamp(0.0, 1.0) * 255.0).round()) as usize] += 1;
    }
    let total = values.len() as f64;
    let sum: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &h)| i as f64 * h as f64)
        .sum();
    let (mut w0, mut s0, mut best, mut at) = (0.0f64, 0.0f64, -1.0f64, 0usize);
    for (i, &h) in hist.iter().enumerate() {
        w0 += h as f64;
        s0 += i as f64 * h as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (s0 / w0, (sum - s0) / w1);
        let between = w0 * w1 * (m0 - m1).powi(2);
        if between > best {
            best = between;
            at = i;
        }
    }
    (at as f32 + 0.5) / 255.0
}

impl Threshold {
    pub fn new(options: ThresholdOptions, width: usize, height: usize) -> Self {
        Self {
            options,
            width,
            height,
            along_y: None,
        }
    }

    pub fn step(&mut self, map: &EdgeView<'_>) -> Measurement {
        let (w, h) = (self.width, self.height);
        let roi: Vec<f32> = (0..h)
            .flat_map(|y| {
                let row = (map.roi_y + y) * map.width + map.roi_x;
                map.data[row..row + w].iter().copied()
            })
            .collect();
        let top = roi.iter().copied().fold(0f32, f32::max);
        let thresholds: Vec<f32> = match self.options.rule {
            Rule::Otsu => vec![otsu(&roi); w * h],
            Rule::LocalMean => local_mean(&roi, w, h, 7)
                .into_iter()
                .map(|m| m + 0.1 * top)
                .collect(),
        };
        let weight = |i: usize| {
            let excess = roi[i] - thresholds[i];
            if excess <= 0.0 {
                0.0
            } else {
                match self.options.weighting {
                    Weighting::Excess => excess as f64,
                    Weighting::Binary => 1.0,
                }
            }
        };
        let (mut sw, mut sx, mut sy, mut sxx, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mut rows_hit = vec![false; h];
        let mut cols_hit = vec![false; w];
        for (y, row_hit) in rows_hit.iter_mut().enumerate() {
            for (x, col_hit) in cols_hit.iter_mut().enumerate() {
                let wt = weight(y * w + x);
                if wt > 0.0 {
                    *row_hit = true;
                    *col_hit = true;
                    let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
                    sw += wt;
                    sx += wt * fx;
                    sy += wt * fy;
                    sxx += wt * fx * fx;
                    syy += wt * fy * fy;
                }
            }
        }
        if sw == 0.0 {
            return Measurement {
                x: w as f64 / 2.0,
                y: h as f64 / 2.0,
                dropouts: Some((w.max(h)) as u32),
                ..Measurement::default()
            };
        }
        let (mx, my) = (sx / sw, sy / sw);
        let (vx, vy) = ((sxx / sw - mx * mx).max(0.0), (syy / sw - my * my).max(0.0));
        let along_y = *self.along_y.get_or_insert(vy >= vx);
        let dropouts = if along_y {
            rows_hit.iter().filter(|&&hit| !hit).count()
        } else {
            cols_hit.iter().filter(|&&hit| !hit).count()
        };
        // The centroid's standard error across the edge: the spread of edge pixels about
        // it over √(lines that hold the edge).
        let lines = if along_y { h } else { w } as f64 - dropouts as f64;
        let n = lines.max(1.0).sqrt();
        Measurement {
            x: mx,
            y: my,
            std_x: vx.sqrt() / n,
            std_y: vy.sqrt() / n,
            dropouts: Some(dropouts as u32),
            ..Measurement::default()
        }
    }
}

/// Mean of the (2r + 1)² window around each pixel, edges clamped (summed-area table).
fn local_mean(v: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let mut sat = vec![0f64; (w + 1) * (h + 1)];
    for y in 0..h {
        for x in 0..w {
            sat[(y + 1) * (w + 1) + x + 1] =
                v[y * w + x] as f64 + sat[y * (w + 1) + x + 1] + sat[(y + 1) * (w + 1) + x]
                    - sat[y * (w + 1) + x];
        }
    }
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let s = sat[y1 * (w + 1) + x1] - sat[y0 * (w + 1) + x1] - sat[y1 * (w + 1) + x0]
                + sat[y0 * (w + 1) + x0];
            out.push((s / ((x1 - x0) * (y1 - y0)) as f64) as f32);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn otsu_splits_two_populations() {
        let mut v = vec![0.1f32; 100];
        v.extend(vec![0.8f32; 30]);
        let t = otsu(&v);
        assert!(t > 0.1 && t < 0.8, "{t}");
    }

    #[test]
    fn the_centroid_follows_a_ridge_and_missing_rows_count_as_dropouts() {
        let (w, h) = (20, 10);
        let ridge = |c: f64, hole: bool| -> Vec<f32> {
            (0..h * w)
                .map(|i| {
                    let (x, y) = ((i % w) as f64 + 0.5, i / w);
                    if hole && y == 3 {
                        0.0
                    } else {
                        (-(x - c).powi(2) / 2.0).exp() as f32
                    }
                })
                .collect()
        };
        let mut t = Threshold::new(ThresholdOptions::default(), w, h);
        fn view(data: &[f32], width: usize, height: usize) -> EdgeView<'_> {
            EdgeView {
                data,
                width,
                height,
                roi_x: 0,
                roi_y: 0,
            }
        }
        let a = ridge(8.0, false);
        let m0 = t.step(&view(&a, w, h));
        let b = ridge(8.4, true);
        let m1 = t.step(&view(&b, w, h));
        assert!((m1.x - m0.x - 0.4).abs() < 0.05, "{} → {}", m0.x, m1.x);
        assert_eq!((m0.dropouts, m1.dropouts), (Some(0), Some(1)));
    }
}
