//! The report bundle: one zip with a job's result documents (JSON), its tables (CSV),
//! its UFF file, plots drawn here as PNG (the series, the spectra with the resonances
//! marked, each mode's ODS along the ROIs, the MAC matrix as a heat map) and an
//! `index.html` that shows them with the figures, offline (nothing is fetched).

use std::fmt::Write as _;
use std::io::Write as _;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::uff::Node;
use crate::modal::{Frequencies, Report, SeriesSpectrum};
use crate::track::{Direction, Displacements};

/// The bundle's name as an export.
pub const NAME: &str = "bundle.zip";

const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-subset.ttf");
const FAMILY: &str = "sans-serif";

/// What the bundle is made from: the documents as stored (their text is copied in as
/// it is) and decoded, and the exports already made from them.
pub struct Input<'a> {
    pub job: &'a str,
    pub nodes: &'a [Node],
    pub units: &'a str,
    pub displacements: &'a Displacements,
    pub spectra: &'a [SeriesSpectrum],
    pub frequencies: &'a Frequencies,
    pub report: &'a Report,
    /// `(file name, text)`: the JSON documents, e.g. `("report.json", …)`.
    pub documents: Vec<(&'static str, String)>,
    /// `(file name, text)`: the CSV tables and the UFF file.
    pub exports: Vec<(&'static str, String)>,
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type Drawn = Result<(), Box<dyn std::error::Error>>;

fn font_ready() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded font parses"));
    });
}

/// A `width`×`height` plot drawn by `draw`, as PNG.
fn png(width: u32, height: u32, draw: impl FnOnce(&Area<'_>) -> Drawn) -> Result<Vec<u8>, String> {
    font_ready();
    let mut rgb = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        draw(&root).map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    // Flat colours and lines: the best compression makes them a few tens of KB.
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let mut out = Vec::new();
    PngEncoder::new_with_quality(&mut out, CompressionType::Best, FilterType::Adaptive)
        .write_image(&rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

fn colour(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// The range of `values` with a margin, never empty.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

/// The direction each series is analysed in (the report's, by ROI).
fn direction_of(input: &Input<'_>, roi: &str) -> Direction {
    input
        .nodes
        .iter()
        .position(|n| n.name == roi)
        .and_then(|i| input.report.directions.get(i).copied())
        .unwrap_or(Direction::Y)
}

fn series_plot(input: &Input<'_>) -> Result<Vec<u8>, String> {
    let d = input.displacements;
    let plain: Vec<_> = d.series.iter().filter(|s| s.band.is_none()).collect();
    let frames = plain.iter().map(|s| s.dx.len()).max().unwrap_or(0);
    let t_end = (frames.max(2) - 1) as f64 / d.fps;
    fn values<'s>(input: &Input<'_>, s: &'s crate::track::Series) -> &'s [f64] {
        direction_of(input, &s.roi).of(s)
    }
    let (lo, hi) = range(plain.iter().flat_map(|s| values(input, s).iter().copied()));
    png(1200, 520, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Displacement of each ROI (its analysed direction)",
                (FAMILY, 22),
            )
            .margin(14)
            .x_label_area_size(42)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_end, lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(format!("displacement ({})", input.units))
            .label_style((FAMILY, 14))
            .draw()?;
        for (i, s) in plain.iter().enumerate() {
            let c = colour(i);
            let v = values(input, s);
            chart
                .draw_series(LineSeries::new(
                    v.iter().enumerate().map(|(k, y)| (k as f64 / d.fps, *y)),
                    c.stroke_width(1),
                ))?
                .label(format!(
                    "{} ({})",
                    s.roi,
                    direction_of(input, &s.roi).as_str()
                ))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2))
                });
        }
        if plain.len() <= 16 && !plain.is_empty() {
            chart
                .configure_series_labels()
                .label_font((FAMILY, 12))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.4))
                .position(SeriesLabelPosition::UpperRight)
                .draw()?;
        }
        Ok(())
    })
}

fn spectra_plot(input: &Input<'_>) -> Result<Vec<u8>, String> {
    let shown: Vec<_> = input
        .spectra
        .iter()
        .filter(|s| s.band.is_none() && s.direction == direction_of(input, &s.roi))
        .collect();
    let f_end = shown
        .iter()
        .filter_map(|s| s.frequencies_hz.last().copied())
        .fold(1.0f64, f64::max);
    let floor = |a: f64| a.max(1e-9);
    let (lo, hi) = range(
        shown
            .iter()
            .flat_map(|s| s.amplitude.iter().skip(1).map(|a| floor(*a).log10())),
    );
    let (lo, hi) = (10f64.powf(lo), 10f64.powf(hi));
    png(1200, 520, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption("Amplitude spectra, with the resonances found", (FAMILY, 22))
            .margin(14)
            .x_label_area_size(42)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..f_end, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("frequency (Hz)")
            .y_desc(format!("amplitude ({})", input.units))
            .label_style((FAMILY, 14))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()?;
        for (i, s) in shown.iter().enumerate() {
            let c = colour(i);
            chart.draw_series(LineSeries::new(
                s.frequencies_hz
                    .iter()
                    .zip(&s.amplitude)
                    .skip(1)
                    .map(|(f, a)| (*f, floor(*a))),
                c.mix(0.8).stroke_width(1),
            ))?;
        }
        for p in &input.frequencies.peaks {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(p.frequency_hz, lo), (p.frequency_hz, hi)],
                RED.mix(0.6).stroke_width(1),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{:.3} Hz", p.frequency_hz),
                (p.frequency_hz, hi),
                (FAMILY, 13).into_font().color(&RED),
            )))?;
        }
        Ok(())
    })
}

fn ods_plot(input: &Input<'_>, m: usize) -> Result<Vec<u8>, String> {
    let mode = &input.report.modes[m];
    let points: Vec<(f64, f64)> = mode
        .ods
        .iter()
        .zip(input.nodes)
        .filter_map(|(v, n)| v.map(|v| (n.x_px, v)))
        .collect();
    let (x0, x1) = range(input.nodes.iter().map(|n| n.x_px));
    let band = mode.band.map(|b| format!(", band {b}")).unwrap_or_default();
    png(900, 420, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("Mode {}: ODS at {:.4} Hz{band}", m + 1, mode.frequency_hz),
                (FAMILY, 20),
            )
            .margin(14)
            .x_label_area_size(42)
            .y_label_area_size(56)
            .build_cartesian_2d(x0..x1, -1.1..1.1)?;
        chart
            .configure_mesh()
            .x_desc("ROI centre x (px)")
            .y_desc("ODS (max |value| = 1)")
            .label_style((FAMILY, 14))
            .draw()?;
        chart.draw_series(LineSeries::new(
            points.iter().copied(),
            BLUE.stroke_width(2),
        ))?;
        chart.draw_series(points.iter().map(|p| Circle::new(*p, 4, BLUE.filled())))?;
        Ok(())
    })
}

fn mac_plot(input: &Input<'_>) -> Result<Option<Vec<u8>>, String> {
    let Some(mac) = &input.report.mac else {
        return Ok(None);
    };
    let (rows, columns) = (mac.values.len(), mac.reference.len());
    if rows == 0 || columns == 0 {
        return Ok(None);
    }
    let (width, height) = (
        (150 + 100 * columns as u32).max(460),
        110 + 60 * rows as u32,
    );
    png(width, height, |root| {
        // Cells at integer coordinates, their labels drawn beside them (left and below).
        let mut chart = ChartBuilder::on(root)
            .caption("MAC: modes against reference shapes", (FAMILY, 18))
            .margin(12)
            .build_cartesian_2d(-1.0..columns as f64, -0.6..rows as f64)?;
        let label = |text: String, at: (f64, f64)| Text::new(text, at, (FAMILY, 14).into_font());
        for c in 0..columns {
            let f = mac.reference[c]
                .frequency_hz
                .map(|f| format!(" ({f:.1} Hz)"))
                .unwrap_or_default();
            chart.draw_series(std::iter::once(label(
                format!("ref {}{f}", c + 1),
                (c as f64 + 0.08, -0.2),
            )))?;
        }
        for (r, row) in mac.values.iter().enumerate() {
            let y = (rows - 1 - r) as f64;
            chart.draw_series(std::iter::once(label(
                format!("mode {}", r + 1),
                (-0.9, y + 0.6),
            )))?;
            for (c, v) in row.iter().enumerate() {
                let shade = (255.0 * (1.0 - v.clamp(0.0, 1.0))) as u8;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(c as f64, y), (c as f64 + 1.0, y + 1.0)],
                    RGBColor(shade, shade, 255).filled(),
                )))?;
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(c as f64, y), (c as f64 + 1.0, y + 1.0)],
                    BLACK.mix(0.3),
                )))?;
                let ink = if *v > 0.6 { WHITE } else { BLACK };
                chart.draw_series(std::iter::once(Text::new(
                    format!("{v:.3}"),
                    (c as f64 + 0.35, y + 0.6),
                    (FAMILY, 15).into_font().color(&ink),
                )))?;
            }
        }
        Ok(())
    })
    .map(Some)
}

/// `text` with HTML's special characters escaped.
fn esc(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn html(input: &Input<'_>, plots: &[(String, &'static str)], files: &[String]) -> String {
    let mut h = String::new();
    let d = input.displacements;
    let frames = d.series.iter().map(|s| s.dx.len()).max().unwrap_or(0);
    let _ = write!(
        h,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>hedpf job {job}</title>\
         <style>body{{font-family:sans-serif;margin:2em auto;max-width:1240px;color:#222}}\
         table{{border-collapse:collapse;margin:.5em 0 1.5em}}td,th{{border:1px solid #bbb;padding:.25em .6em;text-align:right}}\
         th{{background:#eee}}td.t{{text-align:left}}img{{max-width:100%;border:1px solid #ddd;margin:.3em 0}}\
         .warn{{color:#a40}}</style></head><body><h1>hedpf job {job}</h1>\
         <p>{frames} frames at {fps} fps, {rois} ROIs; displacements in {units}. Frequency resolution {res:.4} Hz \
         (bins of {bin:.4} Hz, {window:?} window).</p>",
        job = esc(input.job),
        fps = d.fps,
        rois = input.nodes.len(),
        units = esc(input.units),
        res = input.frequencies.resolution_hz,
        bin = input.frequencies.bin_hz,
        window = input.frequencies.window,
    );
    h.push_str("<h2>Resonances</h2>");
    if input.frequencies.peaks.is_empty() {
        h.push_str("<p>None above the noise.</p>");
    } else {
        h.push_str("<table><tr><th>mode</th><th>frequency (Hz)</th><th>band</th><th>amplitude</th><th>SNR</th><th>supported by</th></tr>");
        for (k, p) in input.frequencies.peaks.iter().enumerate() {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{:.4}</td><td>{}</td><td>{:.4}</td><td>{:.0}</td><td class=\"t\">{}</td></tr>",
                k + 1,
                p.frequency_hz,
                p.band.map_or("–".into(), |b| b.to_string()),
                p.amplitude,
                p.snr,
                esc(&p.support.join(", "))
            );
        }
        h.push_str("</table>");
    }
    if let Some(mac) = &input.report.mac
        && !mac.reference.is_empty()
    {
        h.push_str("<h2>MAC</h2><table><tr><th></th>");
        for (r, reference) in mac.reference.iter().enumerate() {
            let f = reference
                .frequency_hz
                .map(|f| format!(" ({f:.3} Hz)"))
                .unwrap_or_default();
            let _ = write!(h, "<th>ref {} {}{f}</th>", r + 1, esc(&reference.source));
        }
        h.push_str("</tr>");
        for (m, row) in mac.values.iter().enumerate() {
            let _ = write!(h, "<tr><th>mode {}</th>", m + 1);
            for v in row {
                let _ = write!(h, "<td>{v:.4}</td>");
            }
            h.push_str("</tr>");
        }
        h.push_str("</table>");
    }
    if let Some(trac) = &input.report.trac {
        h.push_str("<h2>TRAC against the reference series</h2><table><tr><th>ROI</th><th>band</th><th>direction</th><th>TRAC</th><th>MSE</th></tr>");
        for t in trac {
            let _ = write!(
                h,
                "<tr><td class=\"t\">{}</td><td>{}</td><td>{}</td><td>{:.5}</td><td>{:.3e}</td></tr>",
                esc(&t.roi),
                t.band.map_or("–".into(), |b| b.to_string()),
                t.direction.as_str(),
                t.trac,
                t.mse
            );
        }
        h.push_str("</table>");
    }
    let mut warnings = Vec::new();
    for s in &d.series {
        let a = &s.assessment;
        if a.verdict != crate::track::quality::Verdict::Good {
            let why: Vec<&str> = a.findings.iter().map(|f| f.message.as_str()).collect();
            warnings.push(format!("{}: {:?}: {}", s.roi, a.verdict, why.join("; ")));
        }
    }
    for l in &input.frequencies.left_out {
        warnings.push(format!("{}: left out of the resonances and shapes", l.roi));
    }
    if !warnings.is_empty() {
        h.push_str("<h2>Warnings</h2><ul class=\"warn\">");
        for w in &warnings {
            let _ = write!(h, "<li>{}</li>", esc(w));
        }
        h.push_str("</ul>");
    }
    h.push_str("<h2>Plots</h2>");
    for (file, title) in plots {
        let _ = write!(
            h,
            "<h3>{}</h3><img src=\"{}\" alt=\"{}\">",
            esc(title),
            esc(file),
            esc(title)
        );
    }
    h.push_str("<h2>Files</h2><ul>");
    for f in files {
        let _ = write!(h, "<li><a href=\"{0}\">{0}</a></li>", esc(f));
    }
    h.push_str("</ul><p>Made by hedpf.</p></body></html>\n");
    h
}

/// The bundle (see the module's documentation), as zip bytes.
pub fn render(input: &Input<'_>) -> Result<Vec<u8>, String> {
    let mut plots: Vec<(String, &'static str, Vec<u8>)> = vec![
        (
            "plots/series.png".into(),
            "Displacement series",
            series_plot(input)?,
        ),
        (
            "plots/spectra.png".into(),
            "Spectra and resonances",
            spectra_plot(input)?,
        ),
    ];
    for m in 0..input.report.modes.len() {
        plots.push((
            format!("plots/ods-mode{}.png", m + 1),
            "Operational deflection shape",
            ods_plot(input, m)?,
        ));
    }
    if let Some(png) = mac_plot(input)? {
        plots.push(("plots/mac.png".into(), "MAC matrix", png));
    }
    // Every text entry once, with its path in the zip: the page links them, the zip holds them.
    let entries: Vec<(String, &str)> = input
        .documents
        .iter()
        .map(|(n, text)| (format!("documents/{n}"), text.as_str()))
        .chain(input.exports.iter().map(|(n, text)| {
            let path = if n.ends_with(".csv") {
                format!("tables/{n}")
            } else {
                (*n).to_owned()
            };
            (path, text.as_str())
        }))
        .collect();
    let files: Vec<String> = entries.iter().map(|(path, _)| path.clone()).collect();
    let titles: Vec<(String, &'static str)> =
        plots.iter().map(|(f, t, _)| (f.clone(), *t)).collect();
    let page = html(input, &titles, &files);

    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut add = |name: &str, bytes: &[u8], o| -> Result<(), String> {
        zip.start_file(name, o).map_err(|e| e.to_string())?;
        zip.write_all(bytes).map_err(|e| e.to_string())
    };
    add("index.html", page.as_bytes(), options)?;
    for (path, text) in &entries {
        add(path, text.as_bytes(), options)?;
    }
    for (name, _, png) in &plots {
        // PNG is compressed already.
        add(name, png, stored)?;
    }
    zip.finish()
        .map(|c| c.into_inner())
        .map_err(|e| e.to_string())
}
