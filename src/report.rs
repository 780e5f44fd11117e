//! The report stage: a finished run's outputs (the displacements, the modal stage's
//! results, the magnified bands' preview strips) as the documents the store keeps and
//! the API serves, each serialised here and nowhere else; [`csv`] writes them as tables.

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
