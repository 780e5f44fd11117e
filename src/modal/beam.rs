//! A clamped-free Euler–Bernoulli beam: its analytic bending frequencies and mode shapes,
//! and a finite-element model of it (two-node Hermite beam elements, consistent mass),
//! as the paper's Table 2 describes for its aluminium cantilever.

use std::f64::consts::{PI, TAU};

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// βL of the first clamped-free bending modes (roots of 1 + cos βL cosh βL = 0).
const BETA_L: [f64; 6] = [
    1.875_104_068_711_961,
    4.694_091_132_974_175,
    7.854_757_438_237_613,
    10.995_540_734_875_467,
    14.137_168_391_046_47,
    17.278_759_532_088_237,
];

/// βL of the k-th (0-based) clamped-free bending mode: the k-th root of
/// 1 + cos βL · cosh βL = 0; beyond the table, by Newton's method from the asymptote
/// (2k + 1)π/2.
pub fn beta_l(k: usize) -> f64 {
    if let Some(b) = BETA_L.get(k) {
        return *b;
    }
    // In the form cos z + 1/cosh z = 0, which stays well scaled for large z.
    let f = |z: f64| z.cos() + 1.0 / z.cosh();
    let df = |z: f64| -z.sin() - z.tanh() / z.cosh();
    let mut z = (2 * k + 1) as f64 * PI / 2.0;
    for _ in 0..50 {
        let step = f(z) / df(z);
        z -= step;
        if step.abs() < 1e-15 * z {
            break;
        }
    }
    z
}

/// The k-th clamped-free mode shape at ξ = x/L ∈ [0, 1], normalised to 1 at the tip
/// (where a cantilever's modes have their largest deflection). Written so that it stays
/// accurate for high modes, where cosh and sinh cancel.
pub fn mode_shape(k: usize, xi: f64) -> f64 {
    let b = beta_l(k);
    // φ(z) = cosh bz − cos bz − σ (sinh bz − sin bz), σ = (cosh b + cos b)/(sinh b + sin b).
    // cosh bz − σ sinh bz = [e^{−bz}(1 + σ) + e^{bz}(1 − σ)] / 2 with 1 − σ computed
    // without cancellation.
    let denom = b.sinh() + b.sin();
    let one_minus_sigma = (b.sin() - b.cos() - (-b).exp()) / denom;
    let sigma = 1.0 - one_minus_sigma;
    let raw = |z: f64| {
        let bz = b * z;
        let hyper = 0.5 * ((-bz).exp() * (1.0 + sigma) + bz.exp() * one_minus_sigma);
        hyper - bz.cos() + sigma * bz.sin()
    };
    raw(xi) / raw(1.0)
}

/// The cross-section of the beam; `height_m` is the depth in the plane of bending.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum Section {
    /// A solid rectangle.
    Rectangle { width_m: f64, height_m: f64 },
    /// A rectangular tube of uniform wall thickness.
    Tube {
        width_m: f64,
        height_m: f64,
        wall_m: f64,
    },
    /// Any section, by its area and second moment of area about the bending axis.
    General { area_m2: f64, second_moment_m4: f64 },
}

impl Section {
    /// (area m², second moment of area m⁴), or why the section is not physical.
    pub fn properties(&self) -> Result<(f64, f64), String> {
        let positive = |v: &[f64]| v.iter().all(|x| x.is_finite() && *x > 0.0);
        match *self {
            Section::Rectangle { width_m, height_m } => {
                if !positive(&[width_m, height_m]) {
                    return Err("width_m and height_m must be > 0".into());
                }
                Ok((width_m * height_m, width_m * height_m.powi(3) / 12.0))
            }
            Section::Tube {
                width_m,
                height_m,
                wall_m,
            } => {
                if !positive(&[width_m, height_m, wall_m]) || 2.0 * wall_m >= width_m.min(height_m)
                {
                    return Err("sides must be > 0 and the wall less than half of each".into());
                }
                let (wi, hi) = (width_m - 2.0 * wall_m, height_m - 2.0 * wall_m);
                Ok((
                    width_m * height_m - wi * hi,
                    (width_m * height_m.powi(3) - wi * hi.powi(3)) / 12.0,
                ))
            }
            Section::General {
                area_m2,
                second_moment_m4,
            } => {
                if !positive(&[area_m2, second_moment_m4]) {
                    return Err("area_m2 and second_moment_m4 must be > 0".into());
                }
                Ok((area_m2, second_moment_m4))
            }
        }
    }
}

/// A uniform clamped-free beam.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beam {
    pub length_m: f64,
    pub youngs_modulus_pa: f64,
    pub density_kg_m3: f64,
    pub area_m2: f64,
    pub second_moment_m4: f64,
}

impl Beam {
    /// The beam of the paper's Table 2: aluminium (2.7 g/cm³, 69 GPa), 132 cm long, read
    /// as a 50 × 25 mm rectangular tube with 3 mm walls bending across its 25 mm depth.
    /// Table 2 does not say which way the section bends; its FE frequencies (Table 3:
    /// 14.95, 93.10, 261.70, 498.50 Hz) lie 6–10 % below this reading's.
    pub fn table2() -> Self {
        let (area_m2, second_moment_m4) = Section::Tube {
            width_m: 0.05,
            height_m: 0.025,
            wall_m: 0.003,
        }
        .properties()
        .expect("a valid section");
        Self {
            length_m: 1.32,
            youngs_modulus_pa: 69e9,
            density_kg_m3: 2700.0,
            area_m2,
            second_moment_m4,
        }
    }

    /// √(EI / ρA L⁴), rad/s: ω_k = (β_k L)² times this.
    fn omega_scale(&self) -> f64 {
        (self.youngs_modulus_pa * self.second_moment_m4
            / (self.density_kg_m3 * self.area_m2 * self.length_m.powi(4)))
        .sqrt()
    }

    /// The first `count` analytic bending frequencies, Hz.
    pub fn frequencies_hz(&self, count: usize) -> Vec<f64> {
        (0..count)
            .map(|k| beta_l(k).powi(2) * self.omega_scale() / TAU)
            .collect()
    }

    /// Mode `k`'s analytic shape at positions `x_m` from the clamp (tip = 1).
    pub fn shape_at(&self, k: usize, x_m: &[f64]) -> Vec<f64> {
        x_m.iter()
            .map(|x| mode_shape(k, (x / self.length_m).clamp(0.0, 1.0)))
            .collect()
    }

    /// The finite-element model with `elements` equal elements.
    pub fn finite_elements(&self, elements: usize) -> FeModel {
        FeModel::new(self, elements)
    }
}

/// Eigen-solution of a finite-element cantilever: frequencies ascending, and each mode's
/// nodal deflections and rotations, in a non-dimensional form (L = EI = ρA = 1).
#[derive(Debug, Clone)]
pub struct FeModel {
    pub elements: usize,
    pub frequencies_hz: Vec<f64>,
    /// Per mode: (deflection, rotation·L) at nodes 0..=elements (node 0 is the clamp).
    modes: Vec<Vec<(f64, f64)>>,
    length_m: f64,
}

impl FeModel {
    fn new(beam: &Beam, elements: usize) -> Self {
        let ne = elements.max(1);
        let l = 1.0 / ne as f64;
        // Element matrices, DOFs (w₁, θ₁, w₂, θ₂), EI = ρA = 1.
        let ke = {
            let (a, b, c) = (12.0 / l.powi(3), 6.0 / l.powi(2), 1.0 / l);
            [
                [a, b, -a, b],
                [b, 4.0 * c, -b, 2.0 * c],
                [-a, -b, a, -b],
                [b, 2.0 * c, -b, 4.0 * c],
            ]
        };
        let me = {
            let s = l / 420.0;
            [
                [156.0 * s, 22.0 * l * s, 54.0 * s, -13.0 * l * s],
                [
                    22.0 * l * s,
                    4.0 * l * l * s,
                    13.0 * l * s,
                    -3.0 * l * l * s,
                ],
                [54.0 * s, 13.0 * l * s, 156.0 * s, -22.0 * l * s],
                [
                    -13.0 * l * s,
                    -3.0 * l * l * s,
                    -22.0 * l * s,
                    4.0 * l * l * s,
                ],
            ]
        };
        // Assemble without the clamped node's two DOFs.
        let n = 2 * ne;
        let mut k = vec![vec![0.0; n]; n];
        let mut m = vec![vec![0.0; n]; n];
        for e in 0..ne {
            for i in 0..4 {
                for j in 0..4 {
                    let (gi, gj) = (2 * e + i, 2 * e + j);
                    if gi < 2 || gj < 2 {
                        continue;
                    }
                    k[gi - 2][gj - 2] += ke[i][j];
                    m[gi - 2][gj - 2] += me[i][j];
                }
            }
        }
        let (values, vectors) = generalized_eigen(&k, &m);
        let scale = beam.omega_scale();
        let frequencies_hz = values
            .iter()
            .map(|v| v.max(0.0).sqrt() * scale / TAU)
            .collect();
        let modes = vectors
            .iter()
            .map(|v| {
                let mut nodes = vec![(0.0, 0.0)];
                nodes.extend(v.chunks(2).map(|c| (c[0], c[1])));
                // Tip deflection positive and 1, as the analytic shapes.
                let tip = nodes[ne].0;
                let s = if tip != 0.0 { 1.0 / tip } else { 1.0 };
                nodes.iter().map(|(w, t)| (w * s, t * s)).collect()
            })
            .collect();
        Self {
            elements: ne,
            frequencies_hz,
            modes,
            length_m: beam.length_m,
        }
    }

    /// Mode `k`'s deflection at positions `x_m`, by the elements' Hermite shape functions.
    pub fn shape_at(&self, k: usize, x_m: &[f64]) -> Vec<f64> {
        let nodes = &self.modes[k];
        let l = 1.0 / self.elements as f64;
        x_m.iter()
            .map(|x| {
                let xi = (x / self.length_m).clamp(0.0, 1.0);
                let e = ((xi / l) as usize).min(self.elements - 1);
                let s = xi / l - e as f64;
                let (w1, t1) = nodes[e];
                let (w2, t2) = nodes[e + 1];
                let h1 = 1.0 - 3.0 * s * s + 2.0 * s.powi(3);
                let h2 = l * (s - 2.0 * s * s + s.powi(3));
                let h3 = 3.0 * s * s - 2.0 * s.powi(3);
                let h4 = l * (-s * s + s.powi(3));
                h1 * w1 + h2 * t1 + h3 * w2 + h4 * t2
            })
            .collect()
    }
}

/// Solves K v = λ M v for symmetric K and symmetric positive definite M: Cholesky of M,
/// then the Jacobi method on L⁻¹ K L⁻ᵀ. Eigenvalues ascending, with M-orthonormal vectors.
fn generalized_eigen(k: &[Vec<f64>], m: &[Vec<f64>]) -> (Vec<f64>, Vec<Vec<f64>>) {
    let n = k.len();
    // M = L Lᵀ.
    let mut l = vec![vec![0.0; n]; n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = m[i][j] - (0..j).map(|p| l[i][p] * l[j][p]).sum::<f64>();
            l[i][j] = if i == j {
                s.max(f64::MIN_POSITIVE).sqrt()
            } else {
                s / l[j][j]
            };
        }
    }
    // Solve L y = b (forward) and Lᵀ y = b (backward).
    let forward = |b: &[f64]| {
        let mut y = vec![0.0; n];
        for i in 0..n {
            y[i] = (b[i] - (0..i).map(|p| l[i][p] * y[p]).sum::<f64>()) / l[i][i];
        }
        y
    };
    let backward = |b: &[f64]| {
        let mut y = vec![0.0; n];
        for i in (0..n).rev() {
            y[i] = (b[i] - (i + 1..n).map(|p| l[p][i] * y[p]).sum::<f64>()) / l[i][i];
        }
        y
    };
    // C = L⁻¹ K L⁻ᵀ: columns of L⁻¹ K, then rows.
    let lk: Vec<Vec<f64>> = (0..n)
        .map(|j| forward(&(0..n).map(|i| k[i][j]).collect::<Vec<_>>()))
        .collect(); // lk[j] = column j of L⁻¹K
    // Row i of C = L⁻¹ (L⁻¹K)ᵀ column i, i.e. L⁻¹ applied to row i of L⁻¹K.
    let c: Vec<Vec<f64>> = (0..n)
        .map(|i| forward(&(0..n).map(|j| lk[j][i]).collect::<Vec<_>>()))
        .collect();
    let (values, vectors) = jacobi_eigen(c);
    let mut pairs: Vec<(f64, Vec<f64>)> = values
        .into_iter()
        .zip(vectors)
        .map(|(v, y)| (v, backward(&y)))
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    pairs.into_iter().unzip()
}

/// Cyclic Jacobi rotations of a symmetric matrix until its off-diagonal part vanishes;
/// eigenvalues and (unit) eigenvectors.
fn jacobi_eigen(mut a: Vec<Vec<f64>>) -> (Vec<f64>, Vec<Vec<f64>>) {
    let n = a.len();
    let mut v: Vec<Vec<f64>> = (0..n)
        .map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect())
        .collect();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let diag: f64 = (0..n).map(|i| a[i][i] * a[i][i]).sum();
        if off <= 1e-30 * diag {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let cs = 1.0 / (t * t + 1.0).sqrt();
                let sn = t * cs;
                for row in a.iter_mut() {
                    let (arp, arq) = (row[p], row[q]);
                    row[p] = cs * arp - sn * arq;
                    row[q] = sn * arp + cs * arq;
                }
                let (low, high) = a.split_at_mut(q);
                for (apr, aqr) in low[p].iter_mut().zip(high[0].iter_mut()) {
                    let (x, y) = (*apr, *aqr);
                    *apr = cs * x - sn * y;
                    *aqr = sn * x + cs * y;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = cs * vp - sn * vq;
                    row[q] = sn * vp + cs * vq;
                }
            }
        }
    }
    let values = (0..n).map(|i| a[i][i]).collect();
    let vectors = (0..n).map(|j| (0..n).map(|i| v[i][j]).collect()).collect();
    (values, vectors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_l_are_the_roots_of_the_frequency_equation() {
        let known = [1.875_104_07, 4.694_091_13, 7.854_757_44, 10.995_540_73];
        for (k, b) in known.iter().enumerate() {
            assert!((beta_l(k) - b).abs() < 1e-7, "mode {k}: {}", beta_l(k));
        }
        for k in 0..30 {
            let b = beta_l(k);
            assert!((1.0 + b.cos() * b.cosh()).abs() / b.cosh() < 1e-12);
        }
    }

    #[test]
    fn shapes_are_zero_at_the_clamp_one_at_the_tip_with_k_nodes() {
        for k in 0..12 {
            assert!(mode_shape(k, 0.0).abs() < 1e-9);
            assert!((mode_shape(k, 1.0) - 1.0).abs() < 1e-9);
            let samples: Vec<f64> = (1..=2000)
                .map(|i| mode_shape(k, i as f64 / 2000.0))
                .collect();
            let crossings = samples.windows(2).filter(|w| w[0] * w[1] < 0.0).count();
            assert_eq!(crossings, k, "mode {k} has {crossings} nodes");
            assert!(samples.iter().all(|v| v.abs() <= 1.0 + 1e-9));
        }
        // The second mode's node is at x/L = 0.7834.
        assert!(mode_shape(1, 0.7834).abs() < 2e-3);
    }

    #[test]
    fn twenty_elements_give_the_analytic_frequencies_and_shapes_of_table_2() {
        let beam = Beam::table2();
        let analytic = beam.frequencies_hz(4);
        let fe = beam.finite_elements(20);
        for (k, &a) in analytic.iter().enumerate() {
            let rel = (fe.frequencies_hz[k] - a).abs() / a;
            assert!(rel < 5e-3, "mode {k}: FE {} vs {}", fe.frequencies_hz[k], a);
            // FE with consistent mass is stiffer: it never undershoots.
            assert!(fe.frequencies_hz[k] >= a * (1.0 - 1e-9));
            let x: Vec<f64> = (0..=40).map(|i| beam.length_m * i as f64 / 40.0).collect();
            let mac = super::super::shapes::mac_real(&fe.shape_at(k, &x), &beam.shape_at(k, &x));
            assert!(mac > 0.9999, "mode {k}: MAC {mac}");
        }
        // The first frequency by hand: (1.8751²/2π)·√(EI/ρAL⁴).
        let (a, i) = (
            0.05 * 0.025 - 0.044 * 0.019,
            (0.05 * 0.025f64.powi(3) - 0.044 * 0.019f64.powi(3)) / 12.0,
        );
        let f1 = 1.875_104_07f64.powi(2) / TAU * (69e9 * i / (2700.0 * a * 1.32f64.powi(4))).sqrt();
        assert!((analytic[0] - f1).abs() < 1e-6 * f1);
    }

    #[test]
    fn sections_refuse_what_cannot_exist() {
        assert!(
            Section::Rectangle {
                width_m: 0.0,
                height_m: 1.0
            }
            .properties()
            .is_err()
        );
        assert!(
            Section::Tube {
                width_m: 0.02,
                height_m: 0.02,
                wall_m: 0.01
            }
            .properties()
            .is_err()
        );
        let (a, i) = Section::Rectangle {
            width_m: 0.02,
            height_m: 0.01,
        }
        .properties()
        .unwrap();
        assert!((a - 2e-4).abs() < 1e-15 && (i - 0.02 * 1e-6 / 12.0).abs() < 1e-18);
    }
}
