//! Straight edges in an edge map: the long, nearly horizontal or vertical lines (a beam's
//! side, a plate's rim) along which ROIs are proposed, the paper's semi-autonomous step of
//! placing feature windows on the structure's edges. A Hough vote over small tilts, then
//! each voted line traced along the map for the longest run that supports it.

use serde::Serialize;

/// Which way a straight edge runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Orientation {
    /// Along x (a horizontal beam's side): it measures motion in y.
    Horizontal,
    /// Along y: it measures motion in x.
    Vertical,
}

/// One straight run of edge pixels, in map pixel coordinates (pixel centres).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StraightEdge {
    pub orientation: Orientation,
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    /// Its length along its orientation's axis, pixels.
    pub length_px: f64,
    /// The mean edge value along it, in the map's units (0 to 1).
    pub mean_strength: f64,
}

impl StraightEdge {
    /// Where the line is across its orientation at `along` (x for a horizontal edge).
    pub fn across_at(&self, along: f64) -> f64 {
        let (a0, a1, c0, c1) = match self.orientation {
            Orientation::Horizontal => (self.x0, self.x1, self.y0, self.y1),
            Orientation::Vertical => (self.y0, self.y1, self.x0, self.x1),
        };
        if a1 == a0 {
            return c0;
        }
        c0 + (c1 - c0) * (along - a0) / (a1 - a0)
    }

    /// Start and end along its orientation's axis.
    pub fn span(&self) -> (f64, f64) {
        match self.orientation {
            Orientation::Horizontal => (self.x0, self.x1),
            Orientation::Vertical => (self.y0, self.y1),
        }
    }
}

/// How lines are looked for.
#[derive(Debug, Clone, Copy)]
pub struct LineSearch {
    /// Largest tilt from the axis, degrees.
    pub max_tilt_deg: f64,
    /// Tilt step of the vote, degrees.
    pub tilt_step_deg: f64,
    /// A pixel votes (and supports a line) where its value is at least this share of the
    /// map's largest value, and at least `min_value`.
    pub level: f32,
    /// The least value that votes, whatever the map's largest: a map of clutter alone
    /// has no edges.
    pub min_value: f32,
    /// The shortest run kept, pixels.
    pub min_length: usize,
    /// Gaps up to this many pixels do not break a run (an occluder's shadow, a weak spot).
    pub max_gap: usize,
    /// How many edges to return at most, strongest (length × mean value) first.
    pub max_edges: usize,
}

impl Default for LineSearch {
    fn default() -> Self {
        Self {
            max_tilt_deg: 10.0,
            tilt_step_deg: 0.5,
            level: 0.3,
            min_value: 0.25,
            min_length: 32,
            max_gap: 4,
            max_edges: 8,
        }
    }
}

/// Lines closer than this (pixels, at both ends and the centre) are one edge.
const SAME_LINE_PX: f64 = 5.0;

/// The map seen with `u` along an orientation and `v` across it.
struct Axes<'a> {
    map: &'a [f32],
    width: usize,
    orientation: Orientation,
    along_n: usize,
    across_n: usize,
}

impl Axes<'_> {
    fn at(&self, u: usize, v: usize) -> f32 {
        match self.orientation {
            Orientation::Horizontal => self.map[v * self.width + u],
            Orientation::Vertical => self.map[u * self.width + v],
        }
    }
}

/// The strongest straight edges of `map` (`width` × `height`, row-major), strongest first.
pub fn straight_edges(
    map: &[f32],
    width: usize,
    height: usize,
    search: &LineSearch,
) -> Vec<StraightEdge> {
    assert_eq!(map.len(), width * height, "map size");
    let top = map.iter().copied().fold(0.0f32, f32::max);
    if top <= 0.0 || width == 0 || height == 0 {
        return Vec::new();
    }
    let threshold = (search.level * top).max(search.min_value);
    let mut edges = Vec::new();
    for orientation in [Orientation::Horizontal, Orientation::Vertical] {
        let (along_n, across_n) = match orientation {
            Orientation::Horizontal => (width, height),
            Orientation::Vertical => (height, width),
        };
        let axes = Axes {
            map,
            width,
            orientation,
            along_n,
            across_n,
        };
        edges.extend(lines_along(&axes, threshold, search));
    }
    edges.sort_by(|a, b| {
        (b.length_px * b.mean_strength).total_cmp(&(a.length_px * a.mean_strength))
    });
    edges.truncate(search.max_edges);
    edges
}

fn lines_along(axes: &Axes<'_>, threshold: f32, search: &LineSearch) -> Vec<StraightEdge> {
    if axes.along_n < search.min_length {
        return Vec::new();
    }
    let centre = (axes.along_n as f64 - 1.0) / 2.0;
    let steps = (search.max_tilt_deg / search.tilt_step_deg).floor() as i64;
    let slopes: Vec<f64> = (-steps..=steps)
        .map(|k| (k as f64 * search.tilt_step_deg).to_radians().tan())
        .collect();
    let reach = (slopes.iter().fold(0.0f64, |m, s| m.max(s.abs())) * centre).ceil() as i64 + 1;
    let bins = axes.across_n + 2 * reach as usize;
    let mut votes = vec![0.0f64; slopes.len() * bins];
    for v in 0..axes.across_n {
        for u in 0..axes.along_n {
            let w = axes.at(u, v);
            if w < threshold {
                continue;
            }
            let du = u as f64 - centre;
            for (k, s) in slopes.iter().enumerate() {
                let bin = (v as f64 - s * du).round() as i64 + reach;
                votes[k * bins + bin as usize] += w as f64;
            }
        }
    }
    // Lines from the strongest vote down; each one found silences the votes of lines
    // within a few pixels of it, at any tilt, so that one edge (however blurred) is found
    // once.
    let floor = search.min_length as f64 * threshold as f64;
    let mut found: Vec<StraightEdge> = Vec::new();
    for _ in 0..4 * search.max_edges {
        let (best, &score) = votes
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("votes");
        if score < floor {
            break;
        }
        let (k, bin) = (best / bins, best % bins);
        let (slope, offset) = (slopes[k], bin as f64 - reach as f64);
        for (kk, s) in slopes.iter().enumerate() {
            for b in 0..bins {
                // Where line (kk, b) is at this line's ends and centre.
                let at = |du: f64, s: f64, o: f64| o + s * du;
                let o = b as f64 - reach as f64;
                let near = [-centre, 0.0, centre]
                    .iter()
                    .all(|&du| (at(du, *s, o) - at(du, slope, offset)).abs() <= SAME_LINE_PX);
                if near {
                    votes[kk * bins + b] = 0.0;
                }
            }
        }
        if let Some(edge) = trace(axes, slope, offset, centre, threshold, search)
            && !found.iter().any(|f| retraces(&edge, f))
        {
            found.push(edge);
        }
    }
    found
}

/// Whether `edge` mostly runs along `other` (a tilted line that crossed a found edge and
/// traced a stretch of it): at least half of its length within [`SAME_LINE_PX`] of it.
fn retraces(edge: &StraightEdge, other: &StraightEdge) -> bool {
    let (a, b) = edge.span();
    let (oa, ob) = other.span();
    let samples = 16;
    let near = (0..=samples)
        .map(|i| a + (b - a) * i as f64 / samples as f64)
        .filter(|&u| u >= oa && u <= ob)
        .filter(|&u| (edge.across_at(u) - other.across_at(u)).abs() <= SAME_LINE_PX)
        .count();
    2 * near > samples
}

/// The longest run of `axes` that supports the line `v = offset + slope (u - centre)`.
fn trace(
    axes: &Axes<'_>,
    slope: f64,
    offset: f64,
    centre: f64,
    threshold: f32,
    search: &LineSearch,
) -> Option<StraightEdge> {
    let line = |u: f64| offset + slope * (u - centre);
    let support: Vec<f32> = (0..axes.along_n)
        .map(|u| {
            let v = line(u as f64).round() as i64;
            (v - 1..=v + 1)
                .filter(|&v| v >= 0 && (v as usize) < axes.across_n)
                .map(|v| axes.at(u, v as usize))
                .fold(0.0f32, f32::max)
        })
        .collect();
    let mut best: Option<(usize, usize)> = None;
    let mut run: Option<(usize, usize)> = None;
    for (u, &s) in support.iter().enumerate() {
        if s < threshold {
            continue;
        }
        run = match run {
            Some((a, b)) if u - b <= search.max_gap + 1 => Some((a, u)),
            _ => Some((u, u)),
        };
        let (a, b) = run.expect("run");
        if best.is_none_or(|(ba, bb)| b - a > bb - ba) {
            best = Some((a, b));
        }
    }
    let (a, b) = best?;
    let length = b - a + 1;
    if length < search.min_length {
        return None;
    }
    let mean = support[a..=b].iter().map(|&s| s as f64).sum::<f64>() / length as f64;
    let (u0, u1) = (a as f64, b as f64);
    let (x0, y0, x1, y1) = match axes.orientation {
        Orientation::Horizontal => (u0, line(u0), u1, line(u1)),
        Orientation::Vertical => (line(u0), u0, line(u1), u1),
    };
    Some(StraightEdge {
        orientation: axes.orientation,
        x0,
        y0,
        x1,
        y1,
        length_px: length as f64,
        mean_strength: mean,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    /// A map with soft lines (a Gaussian across, value 1 at the centre) and seeded clutter.
    fn map_with(
        width: usize,
        height: usize,
        lines: &[(Orientation, f64, f64, f64, f64)],
        seed: u64,
    ) -> Vec<f32> {
        let rng = Stream::new(seed, 0);
        let mut map: Vec<f32> = (0..width * height)
            .map(|i| 0.15 * rng.uniform(i as u64) as f32)
            .collect();
        for &(o, position, tilt_deg, from, to) in lines {
            let slope = tilt_deg.to_radians().tan();
            for y in 0..height {
                for x in 0..width {
                    let (u, v) = match o {
                        Orientation::Horizontal => (x as f64, y as f64),
                        Orientation::Vertical => (y as f64, x as f64),
                    };
                    if u < from || u > to {
                        continue;
                    }
                    let d = v - (position + slope * (u - from));
                    let e = (-d * d / 2.0).exp() as f32;
                    let m = &mut map[y * width + x];
                    *m = m.max(e);
                }
            }
        }
        map
    }

    #[test]
    fn finds_a_beams_sides_and_a_post_with_their_ends() {
        use Orientation::*;
        let (w, h) = (240, 120);
        let lines = [
            (Horizontal, 40.0, 0.0, 20.0, 219.0),
            (Horizontal, 60.0, 0.0, 20.0, 219.0),
            (Vertical, 200.0, 0.0, 70.0, 115.0),
        ];
        let map = map_with(w, h, &lines, 7);
        let edges = straight_edges(&map, w, h, &LineSearch::default());
        assert_eq!(edges.len(), 3, "{edges:#?}");
        for (o, position, _, from, to) in lines {
            let e = edges
                .iter()
                .find(|e| e.orientation == o && (e.across_at(from) - position).abs() < 0.75)
                .unwrap_or_else(|| panic!("{o:?} at {position}: {edges:#?}"));
            let (a, b) = e.span();
            assert!((a - from).abs() <= 2.0 && (b - to).abs() <= 2.0, "{e:?}");
            assert!(e.mean_strength > 0.9, "{e:?}");
        }
        // Strongest first: the two long sides before the short post.
        assert_eq!(edges[2].orientation, Vertical);
    }

    #[test]
    fn follows_a_tilted_edge_and_bridges_a_short_gap_but_not_a_long_one() {
        let (w, h) = (300, 100);
        // 4° tilt, with a 3-px gap (bridged) and a 30-px gap (not).
        let mut map = map_with(
            w,
            h,
            &[(Orientation::Horizontal, 20.0, 4.0, 10.0, 289.0)],
            3,
        );
        for y in 0..h {
            for x in (100..103).chain(200..230) {
                map[y * w + x] = 0.0;
            }
        }
        let edges = straight_edges(&map, w, h, &LineSearch::default());
        let e = &edges[0];
        assert_eq!(e.orientation, Orientation::Horizontal);
        let (a, b) = e.span();
        assert!((a - 10.0).abs() <= 2.0 && (b - 199.0).abs() <= 2.0, "{e:?}");
        let want = |x: f64| 20.0 + 4f64.to_radians().tan() * (x - 10.0);
        for x in [a, b, (a + b) / 2.0] {
            assert!((e.across_at(x) - want(x)).abs() < 0.75, "{e:?} at {x}");
        }
    }

    #[test]
    fn a_map_of_clutter_alone_has_no_edges() {
        let map = map_with(200, 100, &[], 11);
        assert!(straight_edges(&map, 200, 100, &LineSearch::default()).is_empty());
        assert!(straight_edges(&vec![0.0; 100], 10, 10, &LineSearch::default()).is_empty());
    }
}
