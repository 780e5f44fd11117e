//! Labs as tenants: the API keys (kept as their sha256, each of one lab, some admin), the
//! audit log, and what a lab uses of its quotas. The statements are the same text on
//! both backends (`$N` parameters, which SQLite takes too), so one body serves both.

use async_trait::async_trait;

use super::StoreError;

/// The lab of what was made without a key (no authentication), by a key from the
/// configuration, and before labs existed.
pub const DEFAULT_LAB: &str = "default";

/// A stored API key (its hash, never the key).
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct ApiKeyRow {
    pub id: String,
    pub lab: String,
    pub admin: bool,
    pub created_at: String,
    pub revoked_at: Option<String>,
}

/// One line of the audit log, to be written.
#[derive(Debug, Clone, PartialEq)]
pub struct NewAudit {
    /// The key that acted: an [`ApiKeyRow::id`], `config` for one from the
    /// configuration; none without authentication or from the command line.
    pub key_id: Option<String>,
    /// The lab it acted for (the lab of what it acted on).
    pub lab: String,
    /// `recording.created`, `recording.sealed`, `recording.deleted`, `job.created`,
    /// `job.cancelled`, `key.created`, `key.revoked`.
    pub action: &'static str,
    /// The id acted on.
    pub target: String,
}

/// One line of the audit log, as stored.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct AuditRow {
    pub seq: i64,
    pub at: String,
    pub key_id: Option<String>,
    pub lab: String,
    pub action: String,
    pub target: String,
}

/// What a lab holds now, against its quotas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LabUsage {
    /// Frame bytes of its recordings.
    pub bytes: u64,
    /// Its jobs queued or running.
    pub active_jobs: u64,
}

/// API keys, the audit log and the labs' usage.
#[async_trait]
pub trait TenantStore: Send + Sync {
    /// Stores a new key of `lab` by its `sha256` (hex).
    async fn create_key(
        &self,
        lab: &str,
        admin: bool,
        sha256: &str,
    ) -> Result<ApiKeyRow, StoreError>;

    /// Every key, revoked ones included, oldest first.
    async fn keys(&self) -> Result<Vec<ApiKeyRow>, StoreError>;

    /// Revokes key `id` (revoking it again changes nothing); [`StoreError::KeyNotFound`].
    async fn revoke_key(&self, id: &str) -> Result<ApiKeyRow, StoreError>;

    /// The key (not revoked) whose sha256 is `sha256`.
    async fn active_key(&self, sha256: &str) -> Result<Option<ApiKeyRow>, StoreError>;

    /// Whether any key was ever stored, revoked ones too: once keys are in use, the
    /// service never falls back to no authentication (not even when the last is revoked).
    async fn has_keys(&self) -> Result<bool, StoreError>;

    /// Appends a line to the audit log, stamped now.
    async fn audit(&self, entry: NewAudit) -> Result<(), StoreError>;

    /// The newest `limit` lines, of one lab or (`None`) of all, newest first.
    async fn audit_log(&self, lab: Option<&str>, limit: u32) -> Result<Vec<AuditRow>, StoreError>;

    /// What `lab` holds now.
    async fn lab_usage(&self, lab: &str) -> Result<LabUsage, StoreError>;
}

/// The [`TenantStore`] of a backend whose `pool` field is a sqlx pool.
macro_rules! tenant_store {
    ($store:ty) => {
        #[async_trait]
        impl $crate::store::tenants::TenantStore for $store {
            async fn create_key(
                &self,
                lab: &str,
                admin: bool,
                sha256: &str,
            ) -> Result<$crate::store::tenants::ApiKeyRow, StoreError> {
                let id = uuid::Uuid::now_v7().simple().to_string();
                Ok(sqlx::query_as(
                    "INSERT INTO api_keys (id, lab, admin, sha256, created_at) \
                     VALUES ($1, $2, $3, $4, $5) \
                     RETURNING id, lab, admin, created_at, revoked_at",
                )
                .bind(&id)
                .bind(lab)
                .bind(admin)
                .bind(sha256)
                .bind($crate::time_now())
                .fetch_one(&self.pool)
                .await?)
            }

            async fn keys(&self) -> Result<Vec<$crate::store::tenants::ApiKeyRow>, StoreError> {
                Ok(sqlx::query_as(
                    "SELECT id, lab, admin, created_at, revoked_at FROM api_keys \
                     ORDER BY created_at, id",
                )
                .fetch_all(&self.pool)
                .await?)
            }

            async fn revoke_key(
                &self,
                id: &str,
            ) -> Result<$crate::store::tenants::ApiKeyRow, StoreError> {
                sqlx::query(
                    "UPDATE api_keys SET revoked_at = $2 WHERE id = $1 AND revoked_at IS NULL",
                )
                .bind(id)
                .bind($crate::time_now())
                .execute(&self.pool)
                .await?;
                sqlx::query_as(
                    "SELECT id, lab, admin, created_at, revoked_at FROM api_keys WHERE id = $1",
                )
                .bind(id)
                .fetch_optional(&self.pool)
                .await?
                .ok_or_else(|| StoreError::KeyNotFound(id.to_owned()))
            }

            async fn active_key(
                &self,
                sha256: &str,
            ) -> Result<Option<$crate::store::tenants::ApiKeyRow>, StoreError> {
                Ok(sqlx::query_as(
                    "SELECT id, lab, admin, created_at, revoked_at FROM api_keys \
                     WHERE sha256 = $1 AND revoked_at IS NULL",
                )
                .bind(sha256)
                .fetch_optional(&self.pool)
                .await?)
            }

            async fn has_keys(&self) -> Result<bool, StoreError> {
                let found: Option<(String,)> =
                    sqlx::query_as("SELECT id FROM api_keys LIMIT 1")
                        .fetch_optional(&self.pool)
                        .await?;
                Ok(found.is_some())
            }

            async fn audit(&self, entry: $crate::store::tenants::NewAudit) -> Result<(), StoreError> {
                sqlx::query(
                    "INSERT INTO audit_log (at, key_id, lab, action, target) \
                     VALUES ($1, $2, $3, $4, $5)",
                )
                .bind($crate::time_now())
                .bind(&entry.key_id)
                .bind(&entry.lab)
                .bind(entry.action)
                .bind(&entry.target)
                .execute(&self.pool)
                .await?;
                Ok(())
            }

            async fn audit_log(
                &self,
                lab: Option<&str>,
                limit: u32,
            ) -> Result<Vec<$crate::store::tenants::AuditRow>, StoreError> {
                Ok(sqlx::query_as(
                    "SELECT seq, at, key_id, lab, action, target FROM audit_log \
                     WHERE (CAST($1 AS TEXT) IS NULL OR lab = $1) ORDER BY seq DESC LIMIT $2",
                )
                .bind(lab)
                .bind(limit as i64)
                .fetch_all(&self.pool)
                .await?)
            }

            async fn lab_usage(
                &self,
                lab: &str,
            ) -> Result<$crate::store::tenants::LabUsage, StoreError> {
                let (bytes,): (i64,) = sqlx::query_as(
                    "SELECT CAST(COALESCE(SUM(bytes), 0) AS BIGINT) FROM recordings WHERE lab = $1",
                )
                .bind(lab)
                .fetch_one(&self.pool)
                .await?;
                let (active,): (i64,) = sqlx::query_as(
                    "SELECT COUNT(*) FROM jobs WHERE lab = $1 AND state IN ('queued', 'running')",
                )
                .bind(lab)
                .fetch_one(&self.pool)
                .await?;
                Ok($crate::store::tenants::LabUsage {
                    bytes: bytes as u64,
                    active_jobs: active as u64,
                })
            }
        }
    };
}

pub(super) use tenant_store;
