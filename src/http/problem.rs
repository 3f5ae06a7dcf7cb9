//! Errors as `application/problem+json` (RFC 9457): one constructor per documented
//! `type`, each with its status and title (openapi.yaml `components/schemas/Problem`).

use axum::http::header::{HeaderName, HeaderValue, CONNECTION, CONTENT_TYPE, RETRY_AFTER, WWW_AUTHENTICATE};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::synth::{RequestError, RequestErrorKind};

/// Where the problem types live; a type URI is this plus the suffix (`out-of-range`).
pub const TYPE_BASE: &str = "https://facesynth.invalid/problems/";
pub const PROBLEM_JSON: &str = "application/problem+json";

/// One refused or failed request.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub status: StatusCode,
    /// The `type` suffix, e.g. `invalid-field`.
    pub kind: &'static str,
    pub title: &'static str,
    pub detail: String,
    /// A JSON pointer (RFC 6901) into the request body, when one member is at fault.
    pub pointer: Option<String>,
    /// Extra response headers (`Retry-After`, `WWW-Authenticate`, `Allow`).
    pub headers: Vec<(HeaderName, HeaderValue)>,
}

#[derive(Serialize)]
struct Body<'a> {
    #[serde(rename = "type")]
    type_: String,
    title: &'a str,
    status: u16,
    detail: &'a str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pointer: Option<&'a str>,
}

impl Problem {
    fn new(status: StatusCode, kind: &'static str, title: &'static str, detail: impl Into<String>) -> Problem {
        Problem { status, kind, title, detail: detail.into(), pointer: None, headers: Vec::new() }
    }

    pub fn with_pointer(mut self, pointer: impl Into<String>) -> Problem {
        self.pointer = Some(pointer.into());
        self
    }

    pub(crate) fn with_header(mut self, name: HeaderName, value: &'static str) -> Problem {
        self.headers.push((name, HeaderValue::from_static(value)));
        self
    }

    pub fn type_uri(&self) -> String {
        format!("{TYPE_BASE}{}", self.kind)
    }

    /// The problem document as JSON text.
    pub fn body(&self) -> String {
        let body = Body {
            type_: self.type_uri(),
            title: self.title,
            status: self.status.as_u16(),
            detail: &self.detail,
            pointer: self.pointer.as_deref(),
        };
        serde_json::to_string(&body).unwrap_or_default()
    }

    pub fn malformed_json(detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::BAD_REQUEST, "malformed-json", "Malformed JSON", detail)
    }

    pub fn unauthorized() -> Problem {
        Problem::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "Missing or wrong API key",
            "this service needs an API key: send `Authorization: Bearer <key>` or `X-API-Key: <key>`",
        )
        .with_header(WWW_AUTHENTICATE, "Bearer")
    }

    /// HTTP/1.1 needs exactly one `Host` (RFC 9112 §3.2): without it, or with two, which
    /// site the request is for is unknown, and a proxy in front may have routed it by the
    /// other one.
    pub fn bad_host(detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::BAD_REQUEST, "bad-host", "Missing or repeated Host header", detail)
    }

    pub fn not_found(detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::NOT_FOUND, "not-found", "Not found", detail)
    }

    pub fn method_not_allowed(detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::METHOD_NOT_ALLOWED, "method-not-allowed", "Method not allowed", detail)
    }

    pub fn body_too_large(limit: usize) -> Problem {
        Problem::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body-too-large",
            "Request body too large",
            format!("the request body is over the limit of {} KiB", limit / 1024),
        )
    }

    pub fn unsupported_media_type(detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported-media-type", "Unsupported media type", detail)
    }

    pub fn invalid_field(pointer: impl Into<String>, detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid-field", "Invalid field", detail).with_pointer(pointer)
    }

    pub fn out_of_range(pointer: impl Into<String>, detail: impl Into<String>) -> Problem {
        Problem::new(StatusCode::UNPROCESSABLE_ENTITY, "out-of-range", "Value out of the accepted range", detail)
            .with_pointer(pointer)
    }

    pub fn overloaded() -> Problem {
        Problem::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            "Service overloaded",
            "every synthesis slot is busy; retry after the delay in Retry-After",
        )
        .with_header(RETRY_AFTER, "1")
    }

    pub fn not_ready() -> Problem {
        Problem::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "not-ready",
            "Service not ready",
            "the model bundle is still being opened; retry after the delay in Retry-After",
        )
        .with_header(RETRY_AFTER, "1")
    }

    /// `/readyz` during a shutdown's delay: the replica still serves, but should get no
    /// new traffic.
    pub fn shutting_down() -> Problem {
        Problem::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting-down",
            "Service shutting down",
            "this replica is stopping and takes no new traffic; send requests to another",
        )
    }

    pub fn timeout(ms: u128) -> Problem {
        Problem::new(
            StatusCode::GATEWAY_TIMEOUT,
            "timeout",
            "Request timed out",
            format!("the request took longer than the service's limit of {ms} ms"),
        )
    }

    /// With `Connection: close`: the rest of the body, should it come, is not a request.
    pub fn body_timeout(ms: u128) -> Problem {
        Problem::new(
            StatusCode::REQUEST_TIMEOUT,
            "body-timeout",
            "Request body not received in time",
            format!("the request body had not all arrived when the service's limit of {ms} ms ran out"),
        )
        .with_header(CONNECTION, "close")
    }

    pub fn internal() -> Problem {
        Problem::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "Internal error",
            "the service failed on this request; it has been logged with the request id",
        )
    }
}

impl From<RequestError> for Problem {
    fn from(e: RequestError) -> Problem {
        let RequestError { kind, pointer, detail } = e;
        match kind {
            RequestErrorKind::InvalidField => Problem::invalid_field(pointer, detail),
            RequestErrorKind::OutOfRange => Problem::out_of_range(pointer, detail),
            RequestErrorKind::NotFound => Problem::not_found(detail).with_pointer(pointer),
        }
    }
}

impl IntoResponse for Problem {
    fn into_response(self) -> Response {
        let body = self.body();
        let mut response =
            (self.status, [(CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON))], body).into_response();
        for (name, value) in self.headers {
            response.headers_mut().insert(name, value);
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_body_has_the_rfc_9457_members_in_order() {
        let p = Problem::out_of_range("/features/nose/measurements/nose_width", "too wide");
        assert_eq!(
            p.body(),
            r#"{"type":"https://facesynth.invalid/problems/out-of-range","title":"Value out of the accepted range","status":422,"detail":"too wide","pointer":"/features/nose/measurements/nose_width"}"#
        );
        let v: serde_json::Value = serde_json::from_str(&Problem::malformed_json("x").body()).unwrap();
        assert!(v.get("pointer").is_none());
    }

    #[test]
    fn request_errors_map_onto_their_status_and_pointer() {
        for (e, status, kind) in [
            (RequestError::invalid("/base", "no"), 422, "invalid-field"),
            (RequestError::out_of_range("/output/level", "no"), 422, "out-of-range"),
            (RequestError::not_found("/base", "no example S999"), 404, "not-found"),
        ] {
            let pointer = e.pointer.clone();
            let p = Problem::from(e);
            assert_eq!(p.status.as_u16(), status);
            assert_eq!(p.kind, kind);
            assert_eq!(p.pointer.as_deref(), Some(pointer.as_str()));
        }
    }

    #[test]
    fn openapi_states_the_crate_version() {
        let yaml = include_str!("../../openapi.yaml");
        let info = yaml.split("\ninfo:\n").nth(1).expect("openapi.yaml has an `info:` block");
        let version = info
            .lines()
            .take_while(|l| l.starts_with(' ') || l.is_empty())
            .find_map(|l| l.strip_prefix("  version: "))
            .expect("`info` has a `version`");
        assert_eq!(version.trim().trim_matches(['\'', '"']), env!("CARGO_PKG_VERSION"));
    }

    #[test]
    fn responses_carry_the_media_type_and_extra_headers() {
        let r = Problem::overloaded().into_response();
        assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(r.headers()[CONTENT_TYPE], PROBLEM_JSON);
        assert_eq!(r.headers()[RETRY_AFTER], "1");
        let r = Problem::unauthorized().into_response();
        assert_eq!(r.headers()[WWW_AUTHENTICATE], "Bearer");
    }
}
