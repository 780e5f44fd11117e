//! Who calls `/v1`: bearer API keys (those of the configuration, and those stored hashed
//! by `hedpf keys`), each of one lab; and the rule that a lab sees only its own: a
//! recording or job of another lab answers 404, as one that does not exist.

use axum::extract::{FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::AppState;
use super::error::ApiError;
use crate::error_code::ErrorCode;
use crate::store::{DEFAULT_LAB, NewAudit, StoreError};

/// The caller of a request: its key (if any), its lab, and whether it sees every lab.
#[derive(Debug, Clone, PartialEq)]
pub struct Caller {
    /// The stored key's id, `config` for a key of the configuration, none without
    /// authentication.
    pub key_id: Option<String>,
    pub lab: String,
    pub admin: bool,
}

impl Caller {
    /// Without authentication (no keys anywhere; loopback only): the default lab, seeing
    /// all.
    fn anonymous() -> Self {
        Self {
            key_id: None,
            lab: DEFAULT_LAB.into(),
            admin: true,
        }
    }

    /// Whether what belongs to `lab` is visible to this caller.
    pub fn sees(&self, lab: &str) -> bool {
        self.admin || self.lab == lab
    }

    /// The lab lists are limited to: none for an admin.
    pub fn lab_filter(&self) -> Option<&str> {
        (!self.admin).then_some(self.lab.as_str())
    }

    /// An audit line: this caller did `action` to `target` of `lab`.
    pub fn did(&self, action: &'static str, lab: &str, target: &str) -> NewAudit {
        NewAudit {
            key_id: self.key_id.clone(),
            lab: lab.to_owned(),
            action,
            target: target.to_owned(),
        }
    }

    /// An `Idempotency-Key` scoped to this caller's lab, so that two labs' keys never
    /// meet (the default lab's keys are stored as sent, as before labs existed).
    pub fn scoped_key(&self, key: Option<String>) -> Option<String> {
        key.map(|k| {
            if self.lab == DEFAULT_LAB {
                k
            } else {
                format!("{}\u{1f}{k}", self.lab)
            }
        })
    }
}

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        Ok(parts
            .extensions
            .get::<Caller>()
            .cloned()
            .unwrap_or_else(Caller::anonymous))
    }
}

/// The hex sha256 of a key, as stored.
pub fn key_hash(key: &str) -> String {
    hex::encode(Sha256::digest(key.as_bytes()))
}

/// Finds the caller (refusing a missing or unknown key where keys exist), then hides
/// the recordings and jobs of other labs behind 404.
pub async fn require_key(
    State(state): State<AppState>,
    mut request: Request,
    next: Next,
) -> Response {
    let presented = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(bearer_token)
        .map(str::to_owned);
    let path = request.uri().path().to_owned();
    let caller = match caller(&state, presented.as_deref()).await {
        Ok(c) => c,
        Err(response) => return response,
    };
    if let Err(e) = visible(&state, &caller, &path).await {
        return e.into_response();
    }
    request.extensions_mut().insert(caller);
    next.run(request).await
}

async fn caller(state: &AppState, presented: Option<&str>) -> Result<Caller, Response> {
    let keys = &state.config.api_keys;
    // Without keys in the configuration, the store says whether authentication is on.
    if keys.is_empty()
        && !state
            .store
            .has_keys()
            .await
            .map_err(|e| ApiError::from(e).into_response())?
    {
        return Ok(Caller::anonymous());
    }
    let Some(key) = presented else {
        return Err(unauthorized(
            "this service needs `Authorization: Bearer <key>`",
        ));
    };
    if keys
        .iter()
        .any(|k| constant_time_eq(k.as_bytes(), key.as_bytes()))
    {
        // The operator's keys, from the configuration: the default lab, seeing all.
        return Ok(Caller {
            key_id: Some("config".into()),
            lab: DEFAULT_LAB.into(),
            admin: true,
        });
    }
    match state.store.active_key(&key_hash(key)).await {
        Ok(Some(row)) => Ok(Caller {
            key_id: Some(row.id),
            lab: row.lab,
            admin: row.admin,
        }),
        Ok(None) => Err(unauthorized("the API key is not valid")),
        Err(e) => Err(ApiError::from(e).into_response()),
    }
}

/// A recording or job named by the path (`/recordings/{id}…`, `/jobs/{id}…`) that
/// belongs to a lab the caller does not see reads as one that does not exist.
async fn visible(state: &AppState, caller: &Caller, path: &str) -> Result<(), ApiError> {
    if caller.admin {
        return Ok(());
    }
    let mut segments = path.trim_start_matches('/').split('/');
    let (Some(kind), Some(raw)) = (segments.next(), segments.next()) else {
        return Ok(());
    };
    // As the handlers' path extractor reads it.
    let id = &percent_decoded(raw);
    let lab = match kind {
        "recordings" => match state.store.recording(id).await {
            Ok(row) => row.lab,
            Err(_) => return Ok(()),
        },
        "jobs" => match state.store.job(id).await {
            Ok(row) => row.lab,
            Err(_) => return Ok(()),
        },
        _ => return Ok(()),
    };
    if caller.sees(&lab) {
        return Ok(());
    }
    Err(match kind {
        "recordings" => StoreError::RecordingNotFound(id.to_owned()),
        _ => StoreError::JobNotFound(id.to_owned()),
    }
    .into())
}

/// `text` with its `%XX` escapes decoded (invalid ones and bad UTF-8 kept as they are).
fn percent_decoded(text: &str) -> String {
    let bytes = text.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        if bytes[i] == b'%'
            && i + 2 < bytes.len()
            && let (Some(h), Some(l)) = (hex(bytes[i + 1]), hex(bytes[i + 2]))
        {
            out.push((h * 16 + l) as u8);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).unwrap_or_else(|_| text.to_owned())
}

fn unauthorized(detail: &str) -> Response {
    let mut response =
        ApiError::new(StatusCode::UNAUTHORIZED, ErrorCode::Unauthorized, detail).into_response();
    response.headers_mut().insert(
        header::WWW_AUTHENTICATE,
        header::HeaderValue::from_static("Bearer"),
    );
    response
}

/// The token of an `Authorization: Bearer <token>` value; the scheme's name is
/// case-insensitive (RFC 9110 §11.1).
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.trim_start().split_once([' ', '\t'])?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim())
        .filter(|t| !t.is_empty())
}

/// Compares without an early exit, so the time taken says nothing about the key.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::bearer_token;

    #[test]
    fn the_scheme_is_case_insensitive_and_the_token_exact() {
        for value in ["Bearer k1", "bearer k1", "BEARER  k1 ", "Bearer\tk1"] {
            assert_eq!(bearer_token(value), Some("k1"), "{value:?}");
        }
        for value in ["Basic k1", "Bearerk1", "Bearer ", "k1"] {
            assert_eq!(bearer_token(value), None, "{value:?}");
        }
    }
}
