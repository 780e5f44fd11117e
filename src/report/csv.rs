//! A job's results as CSV tables, for spreadsheets and for modal software that imports
//! tables: the displacement series (one row per frame), the spectra (one row per series
//! and bin), the resonances (one row per peak), and the report's shapes (one row per mode
//! and ROI), MAC (one row per mode and reference shape) and TRAC (one row per series).
//! Numbers are written in Rust's shortest
//! form that reads back to the same `f64`, so a table parsed back equals the JSON it came
//! from; text fields are quoted as RFC 4180 says when they need it. Lines end in CRLF.

use crate::modal::{Frequencies, Report, SeriesSpectrum};
use crate::track::{Displacements, Series, UNITS};

/// The tables by file name, as `GET /v1/jobs/{id}/exports/{name}` and
/// `hedpf run --results` name them.
pub const NAMES: [&str; 6] = [
    "series.csv",
    "spectra.csv",
    "frequencies.csv",
    "shapes.csv",
    "mac.csv",
    "trac.csv",
];

/// One field, quoted where it holds a comma, a quote or a line break.
fn field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_owned()
    }
}

fn line(out: &mut String, fields: &[String]) {
    out.push_str(&fields.join(","));
    out.push_str("\r\n");
}

fn optional(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| x.to_string())
}

fn band(band: Option<u32>) -> String {
    band.map_or_else(String::new, |b| b.to_string())
}

/// A series' column prefix: its ROI, and its band where magnified (`edge@band0`).
fn label(s: &Series) -> String {
    match s.band {
        Some(b) => format!("{}@band{b}", s.roi),
        None => s.roi.clone(),
    }
}

/// `time_s`, then per series `<label>.dx_<units>`, `.dy_`, `.std_x_`, `.std_y_`; row `i`
/// is frame `i`, at `i / fps` seconds.
pub fn series(d: &Displacements) -> String {
    let mut out = String::new();
    let mut header = vec!["time_s".to_owned()];
    for s in &d.series {
        for column in ["dx", "dy", "std_x", "std_y"] {
            header.push(field(&format!("{}.{column}_{}", label(s), d.units)));
        }
    }
    line(&mut out, &header);
    let frames = d.series.iter().map(|s| s.dx.len()).max().unwrap_or(0);
    let at = |v: &[f64], i: usize| v.get(i).map_or_else(String::new, |x| x.to_string());
    for i in 0..frames {
        let mut row = vec![(i as f64 / d.fps).to_string()];
        for s in &d.series {
            for v in [&s.dx, &s.dy, &s.std_x, &s.std_y] {
                row.push(at(v, i));
            }
        }
        line(&mut out, &row);
    }
    out
}

/// `roi,band,direction,frequency_hz,amplitude_px`: every bin of every series' spectrum,
/// series after series.
pub fn spectra(spectra: &[SeriesSpectrum]) -> String {
    let mut out = String::new();
    line(
        &mut out,
        &[
            "roi".into(),
            "band".into(),
            "direction".into(),
            "frequency_hz".into(),
            format!("amplitude_{UNITS}"),
        ],
    );
    for s in spectra {
        let direction = s.direction.as_str();
        for (f, a) in s.frequencies_hz.iter().zip(&s.amplitude) {
            line(
                &mut out,
                &[
                    field(&s.roi),
                    band(s.band),
                    direction.into(),
                    f.to_string(),
                    a.to_string(),
                ],
            );
        }
    }
    out
}

/// `frequency_hz,band,amplitude_px,relative,snr,support`: the resonances, ascending;
/// `support` lists the ROIs behind each, `;`-separated.
pub fn frequencies(f: &Frequencies) -> String {
    let mut out = String::new();
    line(
        &mut out,
        &[
            "frequency_hz".into(),
            "band".into(),
            format!("amplitude_{UNITS}"),
            "relative".into(),
            "snr".into(),
            "support".into(),
        ],
    );
    for p in &f.peaks {
        line(
            &mut out,
            &[
                p.frequency_hz.to_string(),
                band(p.band),
                p.amplitude.to_string(),
                p.relative.to_string(),
                p.snr.to_string(),
                field(&p.support.join(";")),
            ],
        );
    }
    out
}

/// `mode,frequency_hz,band,roi,direction,ods`: each mode's operational deflection shape,
/// a row per mode and ROI (modes numbered from 1 in the report's order, ROIs in the job's
/// order, `rois` naming them); `ods` is empty for an ROI left out of the shapes.
pub fn shapes(report: &Report, rois: &[String]) -> String {
    let mut out = String::new();
    line(
        &mut out,
        &[
            "mode".into(),
            "frequency_hz".into(),
            "band".into(),
            "roi".into(),
            "direction".into(),
            "ods".into(),
        ],
    );
    for (m, mode) in report.modes.iter().enumerate() {
        for (i, value) in mode.ods.iter().enumerate() {
            line(
                &mut out,
                &[
                    (m + 1).to_string(),
                    mode.frequency_hz.to_string(),
                    band(mode.band),
                    field(rois.get(i).map_or("", String::as_str)),
                    report.directions.get(i).map_or("", |d| d.as_str()).into(),
                    optional(*value),
                ],
            );
        }
    }
    out
}

/// `mode,frequency_hz,band,reference,reference_source,reference_frequency_hz,mac`: the MAC
/// of each mode's shape with each reference shape (numbered from 1, in the report's
/// column order), a row per pair; only the header when the job had no reference.
pub fn mac(report: &Report) -> String {
    let mut out = String::new();
    line(
        &mut out,
        &[
            "mode".into(),
            "frequency_hz".into(),
            "band".into(),
            "reference".into(),
            "reference_source".into(),
            "reference_frequency_hz".into(),
            "mac".into(),
        ],
    );
    if let Some(mac) = &report.mac {
        for (m, (mode, row)) in report.modes.iter().zip(&mac.values).enumerate() {
            for (r, (reference, value)) in mac.reference.iter().zip(row).enumerate() {
                line(
                    &mut out,
                    &[
                        (m + 1).to_string(),
                        mode.frequency_hz.to_string(),
                        band(mode.band),
                        (r + 1).to_string(),
                        field(&reference.source),
                        optional(reference.frequency_hz),
                        value.to_string(),
                    ],
                );
            }
        }
    }
    out
}

/// `roi,band,direction,trac,mse_px2`: each series' agreement with its reference series;
/// only the header when the job had none.
pub fn trac(report: &Report) -> String {
    let mut out = String::new();
    line(
        &mut out,
        &[
            "roi".into(),
            "band".into(),
            "direction".into(),
            "trac".into(),
            format!("mse_{UNITS}2"),
        ],
    );
    for t in report.trac.iter().flatten() {
        line(
            &mut out,
            &[
                field(&t.roi),
                band(t.band),
                t.direction.as_str().into(),
                t.trac.to_string(),
                t.mse.to_string(),
            ],
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Direction;

    /// The fields of each CSV line, quotes undone (a reader of RFC 4180's subset this
    /// module writes: no line breaks inside fields).
    pub(crate) fn parse(text: &str) -> Vec<Vec<String>> {
        assert!(text.ends_with("\r\n"), "lines end in CRLF");
        text.split_terminator("\r\n")
            .map(|l| {
                let mut fields = Vec::new();
                let mut cur = String::new();
                let mut quoted = false;
                let mut chars = l.chars().peekable();
                while let Some(c) = chars.next() {
                    match (c, quoted) {
                        ('"', false) if cur.is_empty() => quoted = true,
                        ('"', true) if chars.peek() == Some(&'"') => {
                            cur.push('"');
                            chars.next();
                        }
                        ('"', true) => quoted = false,
                        (',', false) => fields.push(std::mem::take(&mut cur)),
                        (c, _) => cur.push(c),
                    }
                }
                fields.push(cur);
                fields
            })
            .collect()
    }

    fn numbers(column: usize, rows: &[Vec<String>]) -> Vec<f64> {
        rows.iter().map(|r| r[column].parse().unwrap()).collect()
    }

    fn seeded_series(roi: &str, band: Option<u32>, n: usize, seed: u64) -> Series {
        let stream = crate::rng::Stream::new(seed, 3);
        let v = |k: u64| -> Vec<f64> {
            (0..n)
                .map(|i| stream.normal(k * 1000 + i as u64) * 0.37)
                .collect()
        };
        Series {
            roi: roi.into(),
            band,
            dx: v(0),
            dy: v(1),
            std_x: v(2).iter().map(|x| x.abs()).collect(),
            std_y: v(3).iter().map(|x| x.abs()).collect(),
            spread_x: Vec::new(),
            spread_y: Vec::new(),
            ess: Vec::new(),
            quality: Vec::new(),
            dropouts: Vec::new(),
            assessment: Default::default(),
        }
    }

    #[test]
    fn the_series_table_reads_back_to_every_value() {
        let d = Displacements {
            fps: 1500.0,
            units: "px".into(),
            series: vec![
                seeded_series("top, left", None, 7, 1),
                seeded_series("tip \"A\"", Some(2), 7, 2),
            ],
            magnification: Vec::new(),
        };
        let rows = parse(&series(&d));
        assert_eq!(rows.len(), 8, "a header and a row per frame");
        assert_eq!(
            rows[0],
            [
                "time_s",
                "top, left.dx_px",
                "top, left.dy_px",
                "top, left.std_x_px",
                "top, left.std_y_px",
                "tip \"A\"@band2.dx_px",
                "tip \"A\"@band2.dy_px",
                "tip \"A\"@band2.std_x_px",
                "tip \"A\"@band2.std_y_px",
            ]
        );
        let body = &rows[1..];
        assert!(body.iter().all(|r| r.len() == 9));
        let times = numbers(0, body);
        assert_eq!(times, (0..7).map(|i| i as f64 / 1500.0).collect::<Vec<_>>());
        for (k, s) in d.series.iter().enumerate() {
            for (j, v) in [&s.dx, &s.dy, &s.std_x, &s.std_y].into_iter().enumerate() {
                assert_eq!(&numbers(1 + 4 * k + j, body), v, "bit for bit");
            }
        }
    }

    #[test]
    fn the_spectra_and_resonances_read_back_to_every_value() {
        let spectra_in = vec![
            SeriesSpectrum {
                roi: "a".into(),
                band: None,
                direction: Direction::X,
                frequencies_hz: vec![0.0, 0.1, 0.2],
                amplitude: vec![1e-3, 0.5, 1.0 / 3.0],
            },
            SeriesSpectrum {
                roi: "b".into(),
                band: Some(1),
                direction: Direction::Y,
                frequencies_hz: vec![0.0, 0.1, 0.2],
                amplitude: vec![2e-17, 0.25, 7.0],
            },
        ];
        let rows = parse(&spectra(&spectra_in));
        assert_eq!(
            rows[0],
            ["roi", "band", "direction", "frequency_hz", "amplitude_px"]
        );
        assert_eq!(rows.len(), 7);
        assert_eq!(rows[4][..3], ["b", "1", "y"]);
        assert_eq!(rows[1][..3], ["a", "", "x"]);
        let amplitude = numbers(4, &rows[1..]);
        let want: Vec<f64> = spectra_in
            .iter()
            .flat_map(|s| s.amplitude.clone())
            .collect();
        assert_eq!(amplitude, want);

        let f: Frequencies = serde_json::from_value(serde_json::json!({
            "resolution_hz": 1.0, "bin_hz": 0.5, "window": "hann", "detrend": "linear",
            "peaks": [
                { "frequency_hz": 5.123456789, "amplitude": 0.75, "band": null,
                  "relative": 0.98, "snr": 40.5, "support": ["a", "b"] },
                { "frequency_hz": 31.4, "amplitude": 0.01, "band": 0,
                  "relative": 0.5, "snr": 3.0, "support": ["a"] }
            ]
        }))
        .unwrap();
        let rows = parse(&frequencies(&f));
        assert_eq!(
            rows,
            [
                vec![
                    "frequency_hz",
                    "band",
                    "amplitude_px",
                    "relative",
                    "snr",
                    "support"
                ],
                vec!["5.123456789", "", "0.75", "0.98", "40.5", "a;b"],
                vec!["31.4", "0", "0.01", "0.5", "3", "a"],
            ]
        );
    }
    #[test]
    fn the_shapes_mac_and_trac_read_back_to_every_value() {
        let report: Report = serde_json::from_value(serde_json::json!({
            "directions": ["y", "x"],
            "ods_method": "real",
            "modes": [
                { "frequency_hz": 12.345678901, "band": null, "ods": [1.0, null] },
                { "frequency_hz": 77.0, "band": 1, "ods": [-0.123456789012345, 1.0] }
            ],
            "mac": {
                "values": [[0.999912345, 0.01], [2e-5, 0.98765]],
                "reference": [
                    { "source": "cantilever", "frequency_hz": 12.3, "shape": [1.0, 0.5] },
                    { "source": "mode_shapes", "frequency_hz": null, "shape": [0.5, 1.0] }
                ]
            },
            "trac": [
                { "roi": "tip, \"A\"", "band": null, "direction": "y", "trac": 0.9993, "mse": 1.5e-5 }
            ],
            "cantilever": null
        }))
        .unwrap();
        let rows = parse(&shapes(&report, &["tip, \"A\"".into(), "root".into()]));
        assert_eq!(
            rows,
            [
                vec!["mode", "frequency_hz", "band", "roi", "direction", "ods"],
                vec!["1", "12.345678901", "", "tip, \"A\"", "y", "1"],
                vec!["1", "12.345678901", "", "root", "x", ""],
                vec!["2", "77", "1", "tip, \"A\"", "y", "-0.123456789012345"],
                vec!["2", "77", "1", "root", "x", "1"],
            ]
        );
        let rows = parse(&mac(&report));
        assert_eq!(rows.len(), 5, "a header and a row per mode and reference");
        assert_eq!(
            rows[2],
            ["1", "12.345678901", "", "2", "mode_shapes", "", "0.01"]
        );
        assert_eq!(
            rows[3],
            ["2", "77", "1", "1", "cantilever", "12.3", "0.00002"]
        );
        assert_eq!(numbers(6, &rows[1..]), [0.999912345, 0.01, 2e-5, 0.98765]);
        let rows = parse(&trac(&report));
        assert_eq!(
            rows,
            [
                vec!["roi", "band", "direction", "trac", "mse_px2"],
                vec!["tip, \"A\"", "", "y", "0.9993", "0.000015"],
            ]
        );
        let none = Report {
            mac: None,
            trac: None,
            ..report
        };
        assert_eq!(mac(&none).lines().count(), 1, "the header alone");
        assert_eq!(trac(&none).lines().count(), 1);
    }
}
