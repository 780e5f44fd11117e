//! Request bodies that stall or trickle: each body is watched for a pause longer than
//! `http.body_idle_timeout_secs` and for a rate below `http.min_body_bytes_per_sec`; a
//! body that breaks either ends with an error, and whatever the handler made of that, the
//! request is answered 408 `request_timeout` and the connection closed. (Headers have
//! their own timeout in the connection, see `app::serve`.)

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::Body;
use axum::extract::{Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use http_body::{Body as HttpBody, Frame, SizeHint};
use tokio::time::{Instant, Sleep};

use super::error::ApiError;
use crate::config::HttpConfig;
use crate::error_code::ErrorCode;

/// Why a body was cut off.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BodyTimedOut(String);

/// The middleware: wraps the body, and turns the response into a 408 if it was cut off.
pub async fn watch_body(State(http): State<HttpConfig>, request: Request, next: Next) -> Response {
    let idle = (http.body_idle_timeout_secs > 0.0)
        .then(|| Duration::from_secs_f64(http.body_idle_timeout_secs));
    let rate = (http.min_body_bytes_per_sec > 0).then(|| {
        (
            http.min_body_bytes_per_sec,
            Duration::from_secs_f64(http.body_rate_window_secs),
        )
    });
    if idle.is_none() && rate.is_none() {
        return next.run(request).await;
    }
    let cut = Arc::new(AtomicBool::new(false));
    let (parts, body) = request.into_parts();
    let watched = Watched {
        inner: body,
        idle,
        rate,
        sleep: idle.map(|d| Box::pin(tokio::time::sleep(d))),
        window_start: Instant::now(),
        window_bytes: 0,
        cut: cut.clone(),
    };
    let response = next
        .run(Request::from_parts(parts, Body::new(watched)))
        .await;
    if !cut.load(Ordering::SeqCst) {
        return response;
    }
    let mut response = ApiError::new(
        StatusCode::REQUEST_TIMEOUT,
        ErrorCode::RequestTimeout,
        format!(
            "the request body stalled: the server waits at most {} s between chunks and needs at least {} bytes/s (http.body_idle_timeout_secs, http.min_body_bytes_per_sec); nothing from this request was stored",
            http.body_idle_timeout_secs, http.min_body_bytes_per_sec
        ),
    )
    .into_response();
    response
        .headers_mut()
        .insert(header::CONNECTION, HeaderValue::from_static("close"));
    response
}

struct Watched {
    inner: Body,
    idle: Option<Duration>,
    rate: Option<(u64, Duration)>,
    sleep: Option<Pin<Box<Sleep>>>,
    window_start: Instant,
    window_bytes: u64,
    cut: Arc<AtomicBool>,
}

impl Watched {
    fn cut_off(&mut self, why: String) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        self.cut.store(true, Ordering::SeqCst);
        self.sleep = None;
        Poll::Ready(Some(Err(axum::Error::new(BodyTimedOut(why)))))
    }
}

impl HttpBody for Watched {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let this = self.get_mut();
        if this.cut.load(Ordering::SeqCst) {
            // Never an end of stream after a cut: a reader that polls again must not take
            // what it has for the whole body.
            return Poll::Ready(Some(Err(axum::Error::new(BodyTimedOut(
                "the body was cut off".into(),
            )))));
        }
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                let now = Instant::now();
                if let Some(data) = frame.data_ref() {
                    this.window_bytes += data.len() as u64;
                }
                if let Some((min_rate, window)) = this.rate {
                    let elapsed = now - this.window_start;
                    if elapsed >= window {
                        let rate = this.window_bytes as f64 / elapsed.as_secs_f64();
                        if rate < min_rate as f64 {
                            return this.cut_off(format!(
                                "the body arrived at {rate:.0} bytes/s, below {min_rate}"
                            ));
                        }
                        this.window_start = now;
                        this.window_bytes = 0;
                    }
                }
                if let (Some(sleep), Some(idle)) = (this.sleep.as_mut(), this.idle) {
                    sleep.as_mut().reset(now + idle);
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(other) => {
                this.sleep = None;
                Poll::Ready(other)
            }
            Poll::Pending => {
                if let Some(sleep) = this.sleep.as_mut()
                    && sleep.as_mut().poll(cx).is_ready()
                {
                    let idle = this.idle.unwrap_or_default().as_secs_f64();
                    return this.cut_off(format!("no body bytes arrived for {idle} s"));
                }
                Poll::Pending
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}
