//! A succeeded job's results as stored: its displacements, modal documents and preview
//! strips, read one at a time (the spectra are far larger than the rest).

use async_trait::async_trait;

use super::{ResultStore, SqliteStore, StoreError};
use crate::report::{ModalDocuments, Preview};

/// Which of the modal documents.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModalPart {
    Spectra,
    Frequencies,
    Report,
}

/// What a succeeded job has stored, with the spec it ran.
#[derive(Debug, Clone)]
pub struct StoredResults {
    pub spec: String,
    pub displacements: String,
    pub modal: Option<ModalDocuments>,
}

#[async_trait]
impl ResultStore for SqliteStore {
    async fn displacements(&self, id: &str) -> Result<String, StoreError> {
        super::shared::succeeded_job(self, id).await?;
        let (text,): (String,) =
            sqlx::query_as("SELECT displacements FROM job_results WHERE job_id = ?")
                .bind(id)
                .fetch_one(&self.pool)
                .await?;
        Ok(text)
    }

    async fn preview(
        &self,
        id: &str,
        band: u32,
        roi: Option<&str>,
    ) -> Result<Option<Preview>, StoreError> {
        super::shared::succeeded_job(self, id).await?;
        // Without an ROI, the job's first: the strips of a band are written in ROI order.
        let row: Option<(String, String, Vec<u8>)> = sqlx::query_as(
            "SELECT roi, frames, png FROM job_previews WHERE job_id = ?1 AND band = ?2 \
             AND (?3 IS NULL OR roi = ?3) ORDER BY rowid LIMIT 1",
        )
        .bind(id)
        .bind(band as i64)
        .bind(roi)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|(roi, frames, png)| Preview {
            band,
            roi,
            frames: serde_json::from_str(&frames).unwrap_or_default(),
            png,
        }))
    }

    async fn modal_document(
        &self,
        id: &str,
        part: ModalPart,
    ) -> Result<Option<String>, StoreError> {
        super::shared::succeeded_job(self, id).await?;
        let query = match part {
            ModalPart::Spectra => "SELECT spectra FROM job_results WHERE job_id = ?",
            ModalPart::Frequencies => "SELECT frequencies FROM job_results WHERE job_id = ?",
            ModalPart::Report => "SELECT report FROM job_results WHERE job_id = ?",
        };
        let (text,): (Option<String>,) =
            sqlx::query_as(query).bind(id).fetch_one(&self.pool).await?;
        Ok(text)
    }

    async fn results(&self, id: &str) -> Result<StoredResults, StoreError> {
        let job = super::shared::succeeded_job(self, id).await?;
        let (displacements, spectra, frequencies, report): (
            String,
            Option<String>,
            Option<String>,
            Option<String>,
        ) = sqlx::query_as(
            "SELECT displacements, spectra, frequencies, report FROM job_results WHERE job_id = ?",
        )
        .bind(id)
        .fetch_one(&self.pool)
        .await?;
        Ok(StoredResults {
            spec: job.spec,
            displacements,
            modal: ModalDocuments::complete(spectra, frequencies, report),
        })
    }

    async fn keep_modal(&self, id: &str, modal: &ModalDocuments) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE job_results SET spectra = ?, frequencies = ?, report = ? \
             WHERE job_id = ? AND (spectra IS NULL OR frequencies IS NULL OR report IS NULL)",
        )
        .bind(&modal.spectra)
        .bind(&modal.frequencies)
        .bind(&modal.report)
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(())
    }
}
