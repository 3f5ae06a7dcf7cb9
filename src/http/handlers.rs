//! The route handlers: parse, validate, run the core on the worker pool, encode.

use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::extract::rejection::{BytesRejection, PathRejection};
use axum::extract::{Path, State};
use axum::http::header::{
    CACHE_CONTROL, CONTENT_DISPOSITION, CONTENT_ENCODING, CONTENT_TYPE, ETAG, IF_NONE_MATCH, VARY,
};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use tracing::{error, Span};

use crate::http::body::read_json;
use crate::http::gzip;
use crate::http::problem::Problem;
use crate::http::render::{self, Failure, Job};
use crate::http::{metrics, AppState};
use crate::synth::{Model, SynthesizeRequest, TransferRequest};

pub const GLB_TYPE: &str = "model/gltf-binary";
pub const JSON_TYPE: &str = "application/json";
/// A .glb is a pure function of its ETag (program version, bundle id, canonical request).
pub const IMMUTABLE: &str = "public, max-age=31536000, immutable";
/// JSON descriptions of the bundle live at fixed URLs: revalidate with the ETag.
pub const REVALIDATE: &str = "no-cache";
pub const OPENAPI_YAML: &str = include_str!("../../openapi.yaml");

/// A strong entity tag from a cache key (quoted; the key reduced to a hash if it holds
/// characters an entity tag cannot).
pub fn entity_tag(key: &str) -> HeaderValue {
    let safe = !key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.:+".contains(&b));
    let key = if safe { key.to_string() } else { blake3::hash(key.as_bytes()).to_hex().to_string() };
    HeaderValue::from_str(&format!("\"{key}\"")).unwrap_or_else(|_| HeaderValue::from_static("\"invalid\""))
}

/// Whether `If-None-Match` matches `etag` (weak comparison, RFC 9110 §13.1.2).
pub fn not_modified(headers: &HeaderMap, etag: &HeaderValue) -> bool {
    let etag = etag.as_bytes();
    headers.get_all(IF_NONE_MATCH).iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(',')).any(|tag| {
        let tag = tag.trim();
        tag == "*" || tag.strip_prefix("W/").unwrap_or(tag).as_bytes() == etag
    })
}

/// Whether `If-None-Match` names `etag` itself. On the synthesis routes `*` does not count:
/// whether a request has a representation at all (a 200, not a 4xx) is known only once the
/// model has resolved it, so `*` would answer 304 to an invalid request.
fn names_etag(headers: &HeaderMap, etag: &HeaderValue) -> bool {
    let etag = etag.as_bytes();
    headers.get_all(IF_NONE_MATCH).iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(',')).any(|tag| {
        let tag = tag.trim();
        tag.strip_prefix("W/").unwrap_or(tag).as_bytes() == etag
    })
}

fn json_response<T: Serialize>(status: StatusCode, value: &T) -> Response {
    match serde_json::to_vec(value) {
        Ok(body) => (status, [(CONTENT_TYPE, JSON_TYPE)], body).into_response(),
        Err(e) => {
            error!("serializing a response: {e}");
            Problem::internal().into_response()
        }
    }
}

/// The JSON body of a GET with its validator: 304 when the client has it.
fn cached_json(headers: &HeaderMap, etag: HeaderValue, body: Bytes) -> Response {
    if not_modified(headers, &etag) {
        return (StatusCode::NOT_MODIFIED, [(ETAG, etag), (CACHE_CONTROL, HeaderValue::from_static(REVALIDATE))])
            .into_response();
    }
    (
        [
            (CONTENT_TYPE, HeaderValue::from_static(JSON_TYPE)),
            (ETAG, etag),
            (CACHE_CONTROL, HeaderValue::from_static(REVALIDATE)),
        ],
        body,
    )
        .into_response()
}

pub async fn synthesize(
    State(state): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    let request: SynthesizeRequest = match read_json(&headers, body) {
        Ok(r) => r,
        Err(p) => return p.into_response(),
    };
    if let Err(e) = request.output.check() {
        return Problem::from(e).into_response();
    }
    produce(state, &headers, request.canonical(), Job::Synthesize(request)).await
}

pub async fn transfer(
    State(state): State<AppState>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Response {
    let request: TransferRequest = match read_json(&headers, body) {
        Ok(r) => r,
        Err(p) => return p.into_response(),
    };
    if let Err(e) = request.output.check() {
        return Problem::from(e).into_response();
    }
    produce(state, &headers, request.canonical(), Job::Transfer(request)).await
}

/// ETag check, the request resolved, concurrency slot, the job on the pool, the .glb
/// response. `tagged` is the canonical request under its kind (`{"synthesize": …}`), as
/// the provenance records it.
async fn produce(state: AppState, headers: &HeaderMap, tagged: serde_json::Value, job: Job) -> Response {
    let Some(model) = state.model() else { return Problem::not_ready().into_response() };
    let etag = entity_tag(&model.cache_key(&tagged));
    if names_etag(headers, &etag) {
        return (StatusCode::NOT_MODIFIED, [(ETAG, etag), (CACHE_CONTROL, HeaderValue::from_static(IMMUTABLE))])
            .into_response();
    }
    // Before a slot is taken: a request that can never succeed gets its 4xx under load too.
    let resolved = match job.resolve(&model) {
        Ok(resolved) => resolved,
        Err(e) => return Problem::from(e).into_response(),
    };
    let texture = job.texture();
    let Some(permit) = state.pool().try_permit() else {
        state.metrics().overload_rejections.inc();
        return Problem::overloaded().into_response();
    };
    let span = Span::current();
    let worker_state = state.clone();
    let done = state.pool().run(permit, move || {
        let _entered = span.enter();
        let metrics = worker_state.metrics();
        metrics.jobs_in_flight.inc();
        let _in_flight = scopeguard(|| {
            metrics.jobs_in_flight.dec();
        });
        render::run(&model, resolved, texture, metrics)
    });
    match done.await {
        Ok(Ok(Ok(glb))) => glb_response(etag, glb),
        Ok(Ok(Err(Failure::Request(e)))) => Problem::from(e).into_response(),
        Ok(Ok(Err(Failure::Internal(message)))) => {
            error!("{message}");
            Problem::internal().into_response()
        }
        Ok(Err(panic)) => {
            error!(panic = %panic, "the synthesis job panicked");
            Problem::internal().into_response()
        }
        Err(_) => {
            error!("the synthesis job ended without an answer");
            Problem::internal().into_response()
        }
    }
}

/// Runs `f` when dropped (also while unwinding).
fn scopeguard<F: FnOnce()>(f: F) -> impl Drop {
    struct Guard<F: FnOnce()>(Option<F>);
    impl<F: FnOnce()> Drop for Guard<F> {
        fn drop(&mut self) {
            if let Some(f) = self.0.take() {
                f();
            }
        }
    }
    Guard(Some(f))
}

fn glb_response(etag: HeaderValue, glb: Vec<u8>) -> Response {
    let tag = etag.to_str().unwrap_or("").trim_matches('"');
    let stem: String = tag.chars().take(12).collect();
    let disposition = HeaderValue::from_str(&format!("inline; filename=\"face-{stem}.glb\""))
        .unwrap_or_else(|_| HeaderValue::from_static("inline; filename=\"face.glb\""));
    (
        [
            (CONTENT_TYPE, HeaderValue::from_static(GLB_TYPE)),
            (ETAG, etag),
            (CACHE_CONTROL, HeaderValue::from_static(IMMUTABLE)),
            (CONTENT_DISPOSITION, disposition),
        ],
        Body::from(glb),
    )
        .into_response()
}

pub async fn model_description(State(state): State<AppState>, headers: HeaderMap) -> Response {
    let Some(model) = state.model() else { return Problem::not_ready().into_response() };
    let described = state.model_json(&model);
    let coded = described.gzip.as_ref().filter(|_| gzip::accepted(&headers));
    let (body, etag) = coded.unwrap_or(&described.identity);
    let mut response = cached_json(&headers, etag.clone(), body.clone());
    if described.gzip.is_some() {
        // Which body a client gets depends on its Accept-Encoding, so caches must key on it
        // (RFC 9110 §12.5.5), on a 304 too.
        response.headers_mut().insert(VARY, HeaderValue::from_static("accept-encoding"));
        if coded.is_some() && response.status() == StatusCode::OK {
            response.headers_mut().insert(CONTENT_ENCODING, HeaderValue::from_static("gzip"));
        }
    }
    response
}

pub async fn example(
    State(state): State<AppState>,
    headers: HeaderMap,
    id: Result<Path<String>, PathRejection>,
) -> Response {
    let Ok(Path(id)) = id else { return Problem::not_found("no such example").into_response() };
    let Some(model) = state.model() else { return Problem::not_ready().into_response() };
    let Some(value) = model.example(&id) else {
        let shown: String = id.chars().take(64).collect();
        return Problem::not_found(format!("no example `{shown}`; GET /v1/model lists the example ids"))
            .into_response();
    };
    let etag = entity_tag(&model.cache_key(&serde_json::json!({ "example": id })));
    match serde_json::to_vec(&value) {
        Ok(body) => cached_json(&headers, etag, Bytes::from(body)),
        Err(e) => {
            error!("serializing example {id}: {e}");
            Problem::internal().into_response()
        }
    }
}

pub async fn healthz() -> Response {
    json_response(StatusCode::OK, &serde_json::json!({ "status": "ok" }))
}

pub async fn readyz(State(state): State<AppState>) -> Response {
    if state.draining() {
        return Problem::shutting_down().into_response();
    }
    match state.model() {
        Some(model) => {
            json_response(StatusCode::OK, &serde_json::json!({ "status": "ready", "bundle": model.bundle_id() }))
        }
        None => Problem::not_ready().into_response(),
    }
}

pub async fn metrics_text(State(state): State<AppState>) -> Response {
    ([(CONTENT_TYPE, metrics::CONTENT_TYPE)], state.metrics().encode()).into_response()
}

/// The contract, with a validator: a client revalidating it (it is `no-cache`, since a
/// new release changes it) gets a 304 instead of its 50 KB again.
pub async fn openapi(headers: HeaderMap) -> Response {
    static TAG: std::sync::OnceLock<HeaderValue> = std::sync::OnceLock::new();
    let etag = TAG.get_or_init(|| entity_tag(&blake3::hash(OPENAPI_YAML.as_bytes()).to_hex())).clone();
    if not_modified(&headers, &etag) {
        return (StatusCode::NOT_MODIFIED, [(ETAG, etag), (CACHE_CONTROL, HeaderValue::from_static(REVALIDATE))])
            .into_response();
    }
    (
        [
            (CONTENT_TYPE, HeaderValue::from_static("application/yaml")),
            (ETAG, etag),
            (CACHE_CONTROL, HeaderValue::from_static(REVALIDATE)),
        ],
        OPENAPI_YAML,
    )
        .into_response()
}

pub async fn not_found(uri: Uri) -> Response {
    let path: String = uri.path().chars().take(200).collect();
    Problem::not_found(format!("no route {path}; GET /openapi.yaml lists the routes")).into_response()
}

pub async fn method_not_allowed(method: Method, uri: Uri) -> Response {
    let path: String = uri.path().chars().take(200).collect();
    Problem::method_not_allowed(format!("{method} is not allowed on {path}; the Allow header lists the methods"))
        .into_response()
}

/// `GET /v1/model`'s body with its ETag, and its gzip variant with its own (a strong tag
/// names one representation, RFC 9110 §8.8.3), made once per model.
pub(crate) struct Described {
    identity: (Bytes, HeaderValue),
    gzip: Option<(Bytes, HeaderValue)>,
}

pub(crate) fn describe(model: &Arc<Model>) -> Described {
    let body = serde_json::to_vec(model.description()).unwrap_or_else(|e| {
        error!("serializing the model description: {e}");
        b"{}".to_vec()
    });
    let tag = |key: serde_json::Value| entity_tag(&model.cache_key(&key));
    let gzip = gzip::variant(&body)
        .map(|coded| (Bytes::from(coded), tag(serde_json::json!({ "route": "/v1/model", "content-coding": "gzip" }))));
    Described { identity: (Bytes::from(body), tag(serde_json::json!({ "route": "/v1/model" }))), gzip }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entity_tags_and_if_none_match() {
        let tag = entity_tag("abc123");
        assert_eq!(tag, "\"abc123\"");
        assert_eq!(entity_tag("a b\"").len(), 66);
        let mut h = HeaderMap::new();
        assert!(!not_modified(&h, &tag));
        h.insert(IF_NONE_MATCH, HeaderValue::from_static("\"x\", W/\"abc123\""));
        assert!(not_modified(&h, &tag));
        h.insert(IF_NONE_MATCH, HeaderValue::from_static("\"abc12\""));
        assert!(!not_modified(&h, &tag));
        h.insert(IF_NONE_MATCH, HeaderValue::from_static("*"));
        assert!(not_modified(&h, &tag));
        assert!(!names_etag(&h, &tag));
        h.insert(IF_NONE_MATCH, HeaderValue::from_static("*, \"abc123\""));
        assert!(names_etag(&h, &tag));
    }
}
