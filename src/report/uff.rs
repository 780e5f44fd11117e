//! A job's results in the Universal File Format (ASCII), the format modal software
//! (ME'scope, pyEMA/sdypy, MATLAB toolboxes) imports: dataset 2411 for the ROI centres as
//! nodes, 58 for every displacement series (time response) and every spectrum, and 55
//! for each mode's operational deflection shape at its frequency.
//!
//! Coordinates are the image's: x to the right, y down, z into the scene (right-handed),
//! in mm where the recording has a pixel size, else in px; displacements and spectra use
//! the same unit. Node `n` is the job's `n`-th ROI (from 1); a series' direction is `1`
//! (+x) or `2` (+y). A magnified band's records have load case `band + 1`, the plain
//! series' load case 0. The fixed columns are the format's own: the series' values and
//! node coordinates in double precision (`E20.12`, `D25.16`, 13 and 17 digits), the
//! abscissa's start and step and the shapes in `E13.5` (6 digits), as the format has them.

use crate::modal::{Report, SeriesSpectrum};
use crate::track::{Direction, Displacements};

/// An ROI as a node: its name and its centre in px.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub name: String,
    pub x_px: f64,
    pub y_px: f64,
}

impl Node {
    /// The centres of a job's ROIs.
    pub fn of_rois(rois: &[crate::job::RoiSpec]) -> Vec<Node> {
        rois.iter()
            .map(|r| Node {
                name: r.name.clone(),
                x_px: r.x as f64 + r.width as f64 / 2.0,
                y_px: r.y as f64 + r.height as f64 / 2.0,
            })
            .collect()
    }
}

/// What the UFF file is made from.
#[derive(Debug, Clone, Copy)]
pub struct Input<'a> {
    /// Named in each record's ID lines.
    pub job: &'a str,
    /// The job's ROIs, in its order.
    pub nodes: &'a [Node],
    /// The recording's pixel size: where given, coordinates and displacements are in mm.
    pub pixel_size_mm: Option<f64>,
    pub displacements: &'a Displacements,
    pub spectra: &'a [SeriesSpectrum],
    pub report: &'a Report,
}

/// The file's name as an export.
pub const NAME: &str = "results.uff";

/// `x` in Fortran's `1PEw.d` form (`-1.23457E-03`), right-aligned in `width` columns,
/// with `letter` before the exponent (`E`, or `D` for double precision). A magnitude
/// under 1e-99 is written as 0, so that every exponent has two digits and the columns
/// stay fixed (a reader parses a three-digit exponent's Fortran form, `1.0-120`, as text).
fn fortran(x: f64, width: usize, decimals: usize, letter: char) -> String {
    let x = if x.abs() < 1e-99 { 0.0 } else { x };
    let text = format!("{x:.decimals$e}");
    let (mantissa, exponent) = text.split_once('e').expect("`{:e}` writes an exponent");
    let exponent: i32 = exponent.parse().expect("an integer exponent");
    let sign = if exponent < 0 { '-' } else { '+' };
    format!(
        "{:>width$}",
        format!("{mantissa}{letter}{sign}{:02}", exponent.abs())
    )
}

fn e13(x: f64) -> String {
    fortran(x, 13, 5, 'E')
}

fn e20(x: f64) -> String {
    fortran(x, 20, 12, 'E')
}

/// An ID line: printable ASCII, at most 80 columns (a name's other characters become `?`).
fn id(text: &str) -> String {
    let clean: String = text
        .chars()
        .map(|c| {
            if c.is_ascii_graphic() || c == ' ' {
                c
            } else {
                '?'
            }
        })
        .take(80)
        .collect();
    if clean.trim().is_empty() {
        "NONE".to_owned()
    } else {
        clean
    }
}

/// A 10-column entity name (no spaces).
fn entity(text: &str) -> String {
    let clean: String = text
        .chars()
        .map(|c| if c.is_ascii_graphic() { c } else { '_' })
        .take(10)
        .collect();
    if clean.is_empty() {
        "NONE".to_owned()
    } else {
        clean
    }
}

struct Writer {
    out: String,
}

impl Writer {
    fn line(&mut self, text: &str) {
        self.out.push_str(text);
        self.out.push('\n');
    }

    fn begin(&mut self, dataset: u32) {
        self.line("    -1");
        self.line(&format!("{dataset:>6}"));
    }

    fn end(&mut self) {
        self.line("    -1");
    }

    /// `values` in `per_line` fields of `format`.
    fn values(
        &mut self,
        values: impl Iterator<Item = f64>,
        per_line: usize,
        format: fn(f64) -> String,
    ) {
        let mut row = String::new();
        for (i, v) in values.enumerate() {
            row.push_str(&format(v));
            if (i + 1) % per_line == 0 {
                self.line(&std::mem::take(&mut row));
            }
        }
        if !row.is_empty() {
            self.line(&row);
        }
    }
}

/// A dataset 58 axis record: `(I10,3I5,2(1X,20A1))`.
fn axis(kind: u32, length_exponent: i32, label: &str, units: &str) -> String {
    format!(
        "{kind:>10}{length_exponent:>5}{:>5}{:>5} {label:<20} {units:<20}",
        0, 0
    )
}

/// One function at a node's DOF (dataset 58): real, double precision, even abscissa.
struct Function<'a> {
    id1: String,
    id2: String,
    /// 1: time response; 12: spectrum.
    kind: u32,
    number: usize,
    load_case: u32,
    roi: &'a str,
    node: usize,
    direction: Direction,
    start: f64,
    step: f64,
    /// 17: time; 18: frequency.
    abscissa: (u32, &'static str, &'static str),
    ordinate_label: &'static str,
    units: &'a str,
    values: Vec<f64>,
}

impl Writer {
    fn function(&mut self, f: Function<'_>) {
        self.begin(58);
        self.line(&id(&f.id1));
        self.line(&id(&f.id2));
        self.line("NONE");
        self.line("NONE");
        self.line("NONE");
        let direction = match f.direction {
            Direction::X => 1,
            Direction::Y => 2,
        };
        self.line(&format!(
            "{:>5}{:>10}{:>5}{:>10} {:<10}{:>10}{:>4} {:<10}{:>10}{:>4}",
            f.kind,
            f.number,
            0,
            f.load_case,
            entity(f.roi),
            f.node,
            direction,
            "NONE",
            0,
            0
        ));
        self.line(&format!(
            "{:>10}{:>10}{:>10}{}{}{}",
            4,
            f.values.len(),
            1,
            e13(f.start),
            e13(f.step),
            e13(0.0)
        ));
        let (kind, label, units) = f.abscissa;
        self.line(&axis(kind, 0, label, units));
        // 8: displacement, length to the power 1.
        self.line(&axis(8, 1, f.ordinate_label, f.units));
        self.line(&axis(0, 0, "NONE", "NONE"));
        self.line(&axis(0, 0, "NONE", "NONE"));
        self.values(f.values.into_iter(), 4, e20);
        self.end();
    }
}

/// The UFF file of a job's results (see the module's documentation).
pub fn render(input: Input<'_>) -> String {
    let scale = input.pixel_size_mm.unwrap_or(1.0);
    let units = if input.pixel_size_mm.is_some() {
        "mm"
    } else {
        "px"
    };
    let node_of = |roi: &str| {
        input
            .nodes
            .iter()
            .position(|n| n.name == roi)
            .map(|i| i + 1)
    };
    let load_case = |band: Option<u32>| band.map_or(0, |b| b + 1);
    let band_text = |band: Option<u32>| band.map_or_else(String::new, |b| format!(" band {b}"));
    let mut w = Writer { out: String::new() };

    // Nodes: label, export and displacement coordinate systems (1: global Cartesian),
    // colour; then the coordinates.
    w.begin(2411);
    for (i, n) in input.nodes.iter().enumerate() {
        w.line(&format!("{:>10}{:>10}{:>10}{:>10}", i + 1, 1, 1, 11));
        w.line(
            &[n.x_px * scale, n.y_px * scale, 0.0]
                .map(|c| fortran(c, 25, 16, 'D'))
                .concat(),
        );
    }
    w.end();

    let mut number = 0;
    let d = input.displacements;
    for s in &d.series {
        let Some(node) = node_of(&s.roi) else {
            continue;
        };
        for (direction, values) in [(Direction::X, &s.dx), (Direction::Y, &s.dy)] {
            number += 1;
            w.function(Function {
                id1: format!(
                    "displacement {}{} {}",
                    s.roi,
                    band_text(s.band),
                    direction.as_str()
                ),
                id2: format!("hedpf job {}", input.job),
                kind: 1,
                number,
                load_case: load_case(s.band),
                roi: &s.roi,
                node,
                direction,
                start: 0.0,
                step: 1.0 / d.fps,
                abscissa: (17, "Time", "s"),
                ordinate_label: "Displacement",
                units,
                values: values.iter().map(|v| v * scale).collect(),
            });
        }
    }
    for s in input.spectra {
        let Some(node) = node_of(&s.roi) else {
            continue;
        };
        let start = s.frequencies_hz.first().copied().unwrap_or(0.0);
        let step = match s.frequencies_hz.as_slice() {
            [a, b, ..] => b - a,
            _ => 0.0,
        };
        number += 1;
        w.function(Function {
            id1: format!(
                "amplitude spectrum {}{} {}",
                s.roi,
                band_text(s.band),
                s.direction.as_str()
            ),
            id2: format!("hedpf job {}", input.job),
            kind: 12,
            number,
            load_case: load_case(s.band),
            roi: &s.roi,
            node,
            direction: s.direction,
            start,
            step,
            abscissa: (18, "Frequency", "Hz"),
            ordinate_label: "Amplitude",
            units,
            values: s.amplitude.iter().map(|v| v * scale).collect(),
        });
    }

    // Each ODS as a normal-mode shape (analysis type 2) of 3 translations per node (data
    // characteristic 2), displacement (8), real (2); an ROI left out of the shapes has no
    // node line.
    for (m, mode) in input.report.modes.iter().enumerate() {
        w.begin(55);
        w.line(&id(&format!(
            "operational deflection shape {} at {} Hz{}",
            m + 1,
            mode.frequency_hz,
            band_text(mode.band)
        )));
        w.line(&id(&format!("hedpf job {}", input.job)));
        w.line("NONE");
        w.line("NONE");
        w.line("NONE");
        w.line(&format!(
            "{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}",
            1, 2, 2, 8, 2, 3
        ));
        w.line(&format!(
            "{:>10}{:>10}{:>10}{:>10}",
            2,
            4,
            load_case(mode.band),
            m + 1
        ));
        w.line(&[mode.frequency_hz, 0.0, 0.0, 0.0].map(e13).concat());
        for (i, value) in mode.ods.iter().enumerate() {
            let Some(value) = value else { continue };
            let along = input
                .report
                .directions
                .get(i)
                .copied()
                .unwrap_or(Direction::Y);
            let (x, y) = match along {
                Direction::X => (*value, 0.0),
                Direction::Y => (0.0, *value),
            };
            w.line(&format!("{:>10}", i + 1));
            w.line(&[x, y, 0.0].map(e13).concat());
        }
        w.end();
    }
    w.out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modal::ModeReport;
    use crate::modal::shapes::OdsMethod;

    #[test]
    fn numbers_take_fortran_columns() {
        assert_eq!(e13(0.00123456789), "  1.23457E-03");
        assert_eq!(e13(-12345.6), " -1.23456E+04");
        assert_eq!(e13(0.0), "  0.00000E+00");
        assert_eq!(e20(1.0 / 3.0), "  3.333333333333E-01");
        assert_eq!(e20(-2.5e-120), "  0.000000000000E+00");
        assert_eq!(fortran(640.5, 25, 16, 'D'), "   6.4050000000000000D+02");
        for x in [1e-300, -7.0, 123.456, 9.9e98, -1e-99] {
            assert_eq!(e13(x).len(), 13);
            assert_eq!(e20(x).len(), 20);
        }
    }

    #[test]
    fn names_become_printable_columns() {
        assert_eq!(id("tip \"A\"\tö"), "tip \"A\"??");
        assert_eq!(id("   "), "NONE");
        assert_eq!(entity("a long roi name"), "a_long_roi");
    }

    #[test]
    fn every_record_is_delimited_and_its_columns_fixed() {
        let series = |roi: &str, band| crate::track::Series {
            roi: roi.into(),
            band,
            dx: vec![0.1, -0.2, 0.3, 0.0, 0.5],
            dy: vec![1.0, 2.0, 3.0, 4.0, 5.0],
            std_x: vec![0.0; 5],
            std_y: vec![0.0; 5],
            spread_x: Vec::new(),
            spread_y: Vec::new(),
            ess: Vec::new(),
            quality: Vec::new(),
            dropouts: Vec::new(),
            assessment: Default::default(),
        };
        let d = Displacements {
            fps: 250.0,
            units: "px".into(),
            series: vec![series("a", None), series("b", None), series("a", Some(0))],
            magnification: Vec::new(),
        };
        let spectra = [SeriesSpectrum {
            roi: "b".into(),
            band: None,
            direction: Direction::X,
            frequencies_hz: vec![0.0, 50.0, 100.0],
            amplitude: vec![0.01, 0.2, 0.03],
        }];
        let report = Report {
            directions: vec![Direction::Y, Direction::X],
            ods_method: OdsMethod::Real,
            modes: vec![ModeReport {
                frequency_hz: 50.0,
                band: None,
                ods: vec![Some(1.0), None],
            }],
            left_out: Vec::new(),
            mac: None,
            trac: None,
            cantilever: None,
        };
        let nodes = [
            Node {
                name: "a".into(),
                x_px: 10.0,
                y_px: 20.5,
            },
            Node {
                name: "b".into(),
                x_px: 30.0,
                y_px: 20.5,
            },
        ];
        let text = render(Input {
            job: "j1",
            nodes: &nodes,
            pixel_size_mm: Some(0.5),
            displacements: &d,
            spectra: &spectra,
            report: &report,
        });
        let lines: Vec<&str> = text.lines().collect();
        let starts: Vec<usize> = (0..lines.len())
            .filter(|&i| lines[i] == "    -1" && (i == 0 || lines[i - 1] == "    -1"))
            .collect();
        // 2411, six series records, one spectrum, one shape.
        let kinds: Vec<&str> = starts.iter().map(|&i| lines[i + 1]).collect();
        assert_eq!(
            kinds,
            [
                "  2411", "    58", "    58", "    58", "    58", "    58", "    58", "    58",
                "    55"
            ]
        );
        assert_eq!(
            lines[3],
            "   5.0000000000000000D+00   1.0250000000000000D+01   0.0000000000000000D+00"
        );
        // The first series: node 1, +x, 5 points 4 ms apart, displacement in mm.
        assert_eq!(
            lines[14],
            "    1         1    0         0 a                  1   1 NONE               0   0"
        );
        assert_eq!(
            lines[15],
            "         4         5         1  0.00000E+00  4.00000E-03  0.00000E+00"
        );
        assert_eq!(
            lines[17].trim_end(),
            "         8    1    0    0 Displacement         mm"
        );
        assert_eq!(
            lines[20],
            "  5.000000000000E-02 -1.000000000000E-01  1.500000000000E-01  0.000000000000E+00"
        );
        assert_eq!(lines[21], "  2.500000000000E-01");
        // The band's series: load case 1.
        assert!(text.contains("    1         5    0         1 a "), "{text}");
        // The shape: node 1 along y, node 2 left out.
        let shape = &lines[*starts.last().unwrap()..];
        assert_eq!(
            shape[9],
            "  5.00000E+01  0.00000E+00  0.00000E+00  0.00000E+00"
        );
        assert_eq!(
            &shape[10..13],
            [
                "         1",
                "  0.00000E+00  1.00000E+00  0.00000E+00",
                "    -1"
            ]
        );
    }
}
