//! The report stage: a finished run's outputs (the displacements, the modal stage's
//! results, the magnified bands' preview strips) as the documents the store keeps and
//! the API serves, each serialised here and nowhere else; [`csv`] writes them as tables,
//! [`uff`] as a Universal File, [`bundle`] zips them with plots and a page;
//! [`exports`] makes every export of a job at once.

pub mod bundle;
pub mod csv;
pub mod uff;

use crate::modal::{self, ModalResults, ModalSpec};
use crate::track::Displacements;

/// The documents a succeeded job keeps: displacements and the modal stage's (JSON), and
/// the PNG preview strips of its magnified bands.
#[derive(Debug, Clone, PartialEq)]
pub struct Documents {
    pub displacements: String,
    pub modal: ModalDocuments,
    pub previews: Vec<Preview>,
}

impl Documents {
    pub fn new(
        displacements: &Displacements,
        modal: &ModalResults,
        previews: Vec<Preview>,
    ) -> serde_json::Result<Self> {
        Ok(Self {
            displacements: serde_json::to_string(displacements)?,
            modal: ModalDocuments::new(modal)?,
            previews,
        })
    }
}

/// The modal stage's documents of a job: `spectra`, `frequencies` and `report`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModalDocuments {
    pub spectra: String,
    pub frequencies: String,
    pub report: String,
}

impl ModalDocuments {
    /// The three documents as stored, when all three are (a job that succeeded before
    /// they were kept has none).
    pub fn complete(
        spectra: Option<String>,
        frequencies: Option<String>,
        report: Option<String>,
    ) -> Option<Self> {
        Some(Self {
            spectra: spectra?,
            frequencies: frequencies?,
            report: report?,
        })
    }

    pub fn new(results: &ModalResults) -> serde_json::Result<Self> {
        Ok(Self {
            spectra: serde_json::to_string(&results.spectra)?,
            frequencies: serde_json::to_string(&results.frequencies)?,
            report: serde_json::to_string(&results.report)?,
        })
    }

    /// The modal stage run over stored displacements (for a job kept before its modal
    /// documents were).
    pub fn analyse(spec: &ModalSpec, displacements: &Displacements) -> serde_json::Result<Self> {
        Self::new(&modal::analyse(spec, displacements))
    }
}

/// A strip of one band's frames for one ROI, as PNG: the crops the edge model sees,
/// original on top, magnified below, frames left to right.
#[derive(Debug, Clone, PartialEq)]
pub struct Preview {
    pub band: u32,
    pub roi: String,
    /// The frame indices shown, left to right.
    pub frames: Vec<usize>,
    pub png: Vec<u8>,
}

/// What a job's exports are made from: its stored documents' text, its ROIs and its
/// recording's pixel size.
pub struct ExportSources<'a> {
    pub job: &'a str,
    pub rois: &'a [crate::job::RoiSpec],
    pub pixel_size_mm: Option<f64>,
    pub displacements: &'a str,
    pub spectra: &'a str,
    pub frequencies: &'a str,
    pub report: &'a str,
}

/// Every export by file name, as `GET /v1/jobs/{id}/exports/{name}` serves them: the CSV
/// tables, `results.uff` and `bundle.zip` (which holds the others, the documents, plots
/// and a page).
pub fn exports(src: &ExportSources<'_>) -> Result<Vec<(&'static str, Vec<u8>)>, String> {
    let read = |e: serde_json::Error| format!("a stored document cannot be read: {e}");
    let displacements: Displacements = serde_json::from_str(src.displacements).map_err(read)?;
    let spectra: Vec<modal::SeriesSpectrum> = serde_json::from_str(src.spectra).map_err(read)?;
    let frequencies: modal::Frequencies = serde_json::from_str(src.frequencies).map_err(read)?;
    let report: modal::Report = serde_json::from_str(src.report).map_err(read)?;
    let names: Vec<String> = src.rois.iter().map(|r| r.name.clone()).collect();
    let nodes = uff::Node::of_rois(src.rois);
    let text: Vec<(&'static str, String)> = vec![
        ("series.csv", csv::series(&displacements)),
        ("spectra.csv", csv::spectra(&spectra)),
        ("frequencies.csv", csv::frequencies(&frequencies)),
        ("shapes.csv", csv::shapes(&report, &names)),
        ("mac.csv", csv::mac(&report)),
        ("trac.csv", csv::trac(&report)),
        (
            uff::NAME,
            uff::render(uff::Input {
                job: src.job,
                nodes: &nodes,
                pixel_size_mm: src.pixel_size_mm,
                displacements: &displacements,
                spectra: &spectra,
                report: &report,
            }),
        ),
    ];
    let zip = bundle::render(&bundle::Input {
        job: src.job,
        nodes: &nodes,
        units: crate::track::UNITS,
        displacements: &displacements,
        spectra: &spectra,
        frequencies: &frequencies,
        report: &report,
        documents: vec![
            ("displacements.json", src.displacements.to_owned()),
            ("spectra.json", src.spectra.to_owned()),
            ("frequencies.json", src.frequencies.to_owned()),
            ("report.json", src.report.to_owned()),
        ],
        exports: text.clone(),
    })?;
    let mut out: Vec<(&'static str, Vec<u8>)> =
        text.into_iter().map(|(n, t)| (n, t.into_bytes())).collect();
    out.push((bundle::NAME, zip));
    Ok(out)
}
