//! Optional API keys for `/v1/*`: `Authorization: Bearer <key>` or `X-API-Key: <key>`.
//!
//! The check covers every path under `/v1/`, routes or not, whatever the method, so a
//! caller without a key gets 401 for all of them and cannot tell which exist (a 405 or a
//! 404 would say so). Everything else (`/`, `/assets/*`, `/healthz`, `/readyz`,
//! `/metrics`, `/openapi.yaml`) is public.
//!
//! Keys are held only as blake3 hashes; a presented key is hashed once and compared with
//! every stored hash in constant time (`blake3::Hash`'s `==`), without stopping at a match,
//! so neither the key's content nor its position in the file shows in the timing.

use std::path::Path;

use anyhow::Context;
use axum::extract::{Request, State};
use axum::http::header::AUTHORIZATION;
use axum::http::HeaderMap;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::http::problem::Problem;
use crate::http::AppState;

#[derive(Clone)]
pub struct ApiKeys {
    hashes: Vec<blake3::Hash>,
}

impl std::fmt::Debug for ApiKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ApiKeys({} keys)", self.hashes.len())
    }
}

impl ApiKeys {
    /// One key per line; blank lines and lines starting with `#` are skipped, surrounding
    /// whitespace is trimmed.
    pub fn parse(text: &str) -> ApiKeys {
        let hashes = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(|k| blake3::hash(k.as_bytes()))
            .collect();
        ApiKeys { hashes }
    }

    /// Reads a keys file; a file without any key is refused (it would lock every client out).
    pub fn load(path: &Path) -> anyhow::Result<ApiKeys> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the API keys file {} (FACESYNTH_API_KEYS_FILE)", path.display()))?;
        // A key cannot hold whitespace (a bearer token has none); such a line is most
        // likely a key with a trailing comment, which would otherwise be taken whole as the
        // key and lock its client out without a word.
        if let Some((number, _)) = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .find(|(_, l)| !l.starts_with('#') && l.contains(char::is_whitespace))
        {
            anyhow::bail!(
                "line {number} of the API keys file {} holds whitespace inside a key: one key per line, \
                 comments on lines of their own starting with `#`",
                path.display()
            );
        }
        let keys = ApiKeys::parse(&text);
        if keys.is_empty() {
            anyhow::bail!("the API keys file {} holds no key (one key per line, `#` comments)", path.display());
        }
        Ok(keys)
    }

    pub fn len(&self) -> usize {
        self.hashes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.hashes.is_empty()
    }

    /// Whether `presented` is one of the keys (constant time in its content).
    pub fn accepts(&self, presented: &str) -> bool {
        let h = blake3::hash(presented.as_bytes());
        self.hashes.iter().fold(false, |found, k| found | (*k == h))
    }

    /// The keys a request presents: its bearer token and its `X-API-Key`, either of which
    /// may be the one (a gateway in front may send `Authorization` with a token of its own).
    pub fn presented(headers: &HeaderMap) -> impl Iterator<Item = &str> {
        let bearer = headers.get(AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| {
            let (scheme, key) = v.trim().split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then(|| key.trim())
        });
        let x_api_key = headers.get("x-api-key").and_then(|v| v.to_str().ok()).map(str::trim);
        bearer.into_iter().chain(x_api_key)
    }
}

/// Whether a path is guarded by the API keys: `/v1` and everything under it.
pub fn guarded(path: &str) -> bool {
    path.strip_prefix("/v1").is_some_and(|rest| rest.is_empty() || rest.starts_with('/'))
}

/// Middleware around the whole router, its fallbacks included (so it runs whether or not
/// a route and method match): for a [`guarded`] path, 401 unless keys are off or the
/// request presents one.
pub async fn require_key(State(state): State<AppState>, request: Request, next: Next) -> Response {
    if let (Some(keys), true) = (&state.config().api_keys, guarded(request.uri().path())) {
        if !ApiKeys::presented(request.headers()).any(|key| keys.accepts(key)) {
            return Problem::unauthorized().into_response();
        }
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    #[test]
    fn keys_file_lines_comments_and_matching() {
        let keys = ApiKeys::parse("# service keys\n  alpha-1  \n\n#beta\ngamma\n");
        assert_eq!(keys.len(), 2);
        assert!(keys.accepts("alpha-1") && keys.accepts("gamma"));
        assert!(!keys.accepts("beta") && !keys.accepts("alpha") && !keys.accepts("") && !keys.accepts("#beta"));
        assert!(ApiKeys::parse("# nothing\n\n").is_empty());
    }

    #[test]
    fn everything_under_v1_is_guarded_and_nothing_else() {
        for p in ["/v1", "/v1/", "/v1/synthesize", "/v1/nope", "/v1/examples/S001/x", "/v1//model"] {
            assert!(guarded(p), "{p}");
        }
        for p in
            ["/", "/assets/main.js", "/healthz", "/readyz", "/metrics", "/openapi.yaml", "/v10", "/v1x", "//v1/model"]
        {
            assert!(!guarded(p), "{p}");
        }
    }

    #[test]
    fn a_key_is_taken_from_bearer_and_x_api_key() {
        let presented = |h: &HeaderMap| ApiKeys::presented(h).map(str::to_owned).collect::<Vec<_>>();
        let mut h = HeaderMap::new();
        assert!(presented(&h).is_empty());
        h.insert(AUTHORIZATION, HeaderValue::from_static("Bearer  k1 "));
        assert_eq!(presented(&h), ["k1"]);
        h.insert(AUTHORIZATION, HeaderValue::from_static("Basic abc"));
        assert!(presented(&h).is_empty());
        h.insert("x-api-key", HeaderValue::from_static("k2"));
        assert_eq!(presented(&h), ["k2"]);
        // A gateway's own bearer token beside the client's key does not hide the key.
        h.insert(AUTHORIZATION, HeaderValue::from_static("Bearer gateway-token"));
        assert_eq!(presented(&h), ["gateway-token", "k2"]);
    }
}
