//! `GET /`: the web front end. A placeholder page for now; when `web/dist` exists, replace
//! [`routes`] with a static file service over it (e.g. tower-http's `ServeDir`, which needs
//! its `fs` feature) and keep the rest of the service unchanged.

use axum::http::header::{CACHE_CONTROL, CONTENT_TYPE};
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;

const PLACEHOLDER: &str = r#"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>facesynth</title>
<style>body{font:16px/1.5 system-ui,sans-serif;max-width:40rem;margin:3rem auto;padding:0 1rem}code{background:#eee;padding:0 .2em}</style>
</head>
<body>
<h1>facesynth</h1>
<p>Statistical local-feature face synthesis (after Zhang &amp; Badler). The web page is not built yet; the API is up:</p>
<ul>
<li><a href="/v1/model"><code>GET /v1/model</code></a>: features, measurements, attributes, examples, presets</li>
<li><code>POST /v1/synthesize</code> with <code>{}</code>: the average head as a <code>.glb</code></li>
<li><a href="/openapi.yaml"><code>GET /openapi.yaml</code></a>: the contract</li>
</ul>
</body>
</html>
"#;

async fn index() -> impl IntoResponse {
    ([(CONTENT_TYPE, "text/html; charset=utf-8"), (CACHE_CONTROL, "no-cache")], PLACEHOLDER)
}

/// The routes of the web front end (state-free, merged into the service's router).
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new().route("/", get(index))
}
