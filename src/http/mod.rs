//! The HTTP service (design §5; openapi.yaml is the contract, docs/api.md the overview).
//!
//! A thin layer: parse and validate the body ([`body`]), check the ETag, take a
//! concurrency slot ([`pool`]), run the synchronous core on the worker pool
//! ([`render`]), answer with the .glb or a problem+json ([`problem`]).
//!
//! Middleware, outermost first: request id, tracing span, access log and metrics
//! (`observe`); CORS (when configured); the request deadline (408 while it waits for more of
//! the body, else 504); the 64 KiB body limit;
//! the API key check (every path under `/v1/`, before the router's 404 and 405, [`auth`]).
//!
//! Connections are served by hyper's HTTP/1 server directly ([`serve`]), not
//! `axum::serve`, which has no header read timeout.

pub mod auth;
pub mod body;
pub mod config;
mod gzip;
mod handlers;
pub mod metrics;
pub mod pool;
pub mod problem;
mod render;
pub mod web;

use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::task::Poll;
use std::time::{Duration, Instant};

use anyhow::Context;
use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::header::{
    AUTHORIZATION, CONNECTION, CONTENT_DISPOSITION, CONTENT_LENGTH, CONTENT_TYPE, ETAG, HOST, IF_NONE_MATCH,
    RETRY_AFTER,
};
use axum::http::{HeaderName, HeaderValue, Method, StatusCode};
use axum::middleware::{from_fn, from_fn_with_state, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::serve::ListenerExt;
use axum::Router;
use http_body::{Frame, SizeHint};
use tower_http::cors::{AllowOrigin, CorsLayer};
use tracing::{debug, error, info, info_span, warn, Instrument};

pub use config::{Config, Cors, LogFormat, ServeArgs};
pub use handlers::{GLB_TYPE, IMMUTABLE, OPENAPI_YAML};
pub use render::GENERATOR;

use crate::http::metrics::{Metrics, RequestLabels, RouteLabels};
use crate::http::pool::Pool;
use crate::http::problem::Problem;
use crate::synth::Model;

/// Where the model appears once it is loaded; the service answers `/readyz` (and `/v1/*`)
/// with 503 until then.
pub type ModelSlot = Arc<OnceLock<Arc<Model>>>;

pub const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

/// Shared by every request.
#[derive(Clone)]
pub struct AppState(Arc<Inner>);

struct Inner {
    config: Config,
    model: ModelSlot,
    model_json: OnceLock<handlers::Described>,
    metrics: Metrics,
    pool: Pool,
    /// What [`serve`] was last told: from [`Phase::Draining`] on, `/readyz` answers 503
    /// and every answer closes its connection. Read here rather than copied by `serve`, so
    /// that it holds from the moment the phase is sent.
    phase: tokio::sync::watch::Receiver<Phase>,
}

impl AppState {
    pub fn new(config: Config, model: ModelSlot) -> std::io::Result<AppState> {
        // No one will send: the service stays in `Phase::Serving`.
        AppState::with_phases(config, model, tokio::sync::watch::channel(Phase::Serving).1)
    }
    fn with_phases(
        config: Config,
        model: ModelSlot,
        phase: tokio::sync::watch::Receiver<Phase>,
    ) -> std::io::Result<AppState> {
        let pool = Pool::new(config.workers, config.max_concurrency)?;
        Ok(AppState(Arc::new(Inner {
            config,
            model,
            model_json: OnceLock::new(),
            metrics: Metrics::new(),
            pool,
            phase,
        })))
    }
    /// Whether a shutdown has begun (its delay is running).
    pub fn draining(&self) -> bool {
        *self.0.phase.borrow() != Phase::Serving
    }
    pub fn config(&self) -> &Config {
        &self.0.config
    }
    pub fn model(&self) -> Option<Arc<Model>> {
        self.0.model.get().cloned()
    }
    pub fn metrics(&self) -> &Metrics {
        &self.0.metrics
    }
    pub fn pool(&self) -> &Pool {
        &self.0.pool
    }
    fn model_json(&self, model: &Arc<Model>) -> &handlers::Described {
        self.0.model_json.get_or_init(|| handlers::describe(model))
    }
}

/// The whole service as a router (for `axum::serve`, or driven directly in benchmarks).
pub fn app(config: Config, model: ModelSlot) -> std::io::Result<Router> {
    let state = AppState::new(config, model)?;
    Ok(router(state))
}

fn router(state: AppState) -> Router {
    let v1 = Router::new()
        .route("/v1/synthesize", post(handlers::synthesize).layer(from_fn(body::refuse_before_reading)))
        .route("/v1/transfer", post(handlers::transfer).layer(from_fn(body::refuse_before_reading)))
        .route("/v1/model", get(handlers::model_description))
        .route("/v1/examples/{id}", get(handlers::example));
    let ops = Router::new()
        .route("/healthz", get(handlers::healthz))
        .route("/readyz", get(handlers::readyz))
        .route("/metrics", get(handlers::metrics_text))
        .route("/openapi.yaml", get(handlers::openapi));
    let routes = v1
        .merge(ops)
        .merge(web::routes(state.config().web.clone()))
        .fallback(handlers::not_found)
        .method_not_allowed_fallback(handlers::method_not_allowed)
        .with_state(state.clone());
    // The key is checked around the routed service as a whole, before any routing: a
    // layer on the routes runs inside each route's method router, which adds `Allow` to
    // a wrong method's answer, so a 401 there would show which methods the path has.
    // So an unknown `/v1` path, or a wrong method on a real one, is a bare 401 without a
    // key, like a real route's.
    let mut router = Router::new()
        .fallback_service(routes)
        .layer(from_fn_with_state(state.clone(), auth::require_key))
        .layer(DefaultBodyLimit::max(body::MAX_BODY_BYTES))
        .layer(from_fn_with_state(state.clone(), deadline));
    if let Some(cors) = cors_layer(&state.config().cors) {
        router = router.layer(cors);
    }
    router.layer(from_fn_with_state(state.clone(), observe)).with_state(state)
}

fn cors_layer(cors: &Cors) -> Option<CorsLayer> {
    let origin = match cors {
        Cors::Off => return None,
        Cors::Any => AllowOrigin::any(),
        Cors::Origins(list) => AllowOrigin::list(list.clone()),
    };
    let x_api_key = HeaderName::from_static("x-api-key");
    Some(
        CorsLayer::new()
            .allow_origin(origin)
            .allow_methods([Method::GET, Method::HEAD, Method::POST])
            .allow_headers([CONTENT_TYPE, AUTHORIZATION, IF_NONE_MATCH, x_api_key, REQUEST_ID])
            .expose_headers([ETAG, REQUEST_ID, CONTENT_DISPOSITION, RETRY_AFTER])
            .max_age(Duration::from_secs(86_400)),
    )
}

/// The request deadline: a request still unanswered after the configured timeout gets
/// 408 when the service was waiting for more of its body right then (the client stalled,
/// RFC 9110 §15.5.9; with `Connection: close`, as it advises), else 504 (the service
/// was too slow, or its handler does not read bodies). A synthesis job, if any, still
/// finishes on the pool (holding its concurrency slot until then).
async fn deadline(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let limit = state.config().request_timeout;
    let (request, waiting) = watch_body(request);
    match tokio::time::timeout(limit, next.run(request)).await {
        Ok(response) => response,
        Err(_) if waiting.load(Ordering::Acquire) => {
            warn!(timeout_ms = limit.as_millis() as u64, "request body not received in time");
            Problem::body_timeout(limit.as_millis()).into_response()
        }
        Err(_) => {
            warn!(timeout_ms = limit.as_millis() as u64, "request timed out");
            Problem::timeout(limit.as_millis()).into_response()
        }
    }
}

/// The request with its body wrapped in a [`WatchedBody`], and the flag that says
/// whether the handler is waiting for the client to send more of it.
fn watch_body(request: Request) -> (Request, Arc<AtomicBool>) {
    let (parts, body) = request.into_parts();
    let waiting = Arc::new(AtomicBool::new(false));
    let watched = WatchedBody { inner: body, waiting: waiting.clone() };
    (Request::from_parts(parts, Body::new(watched)), waiting)
}

/// A request body that records whether its last read found nothing yet (the client has
/// more to send and is not sending it), so that the deadline can tell a stalled client
/// from a slow service.
struct WatchedBody {
    inner: Body,
    waiting: Arc<AtomicBool>,
}

impl HttpBody for WatchedBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        self.waiting.store(polled.is_pending(), Ordering::Release);
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// The caller's `X-Request-Id` when it is 1–128 visible ASCII characters, else a new one.
fn request_id(request: &Request) -> HeaderValue {
    if let Some(v) = request.headers().get(&REQUEST_ID) {
        let b = v.as_bytes();
        if !b.is_empty() && b.len() <= 128 && b.iter().all(|c| (0x21..=0x7e).contains(c)) {
            return v.clone();
        }
    }
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    static KEY: OnceLock<[u8; 32]> = OnceLock::new();
    let key = KEY.get_or_init(|| {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        *blake3::hash(format!("{}:{}:{:?}", now.as_nanos(), std::process::id(), Instant::now()).as_bytes()).as_bytes()
    });
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let hex = blake3::keyed_hash(key, &n.to_le_bytes()).to_hex();
    HeaderValue::from_str(&hex[..20]).unwrap_or_else(|_| HeaderValue::from_static("0"))
}

/// RFC 9112 §3.2: a server must refuse, with a 400, an HTTP/1.1 request without a `Host`,
/// any request with more than one, and one whose `Host` is not a host and optional port
/// (hyper passes all three through). An empty `Host` is allowed.
fn host_problem(request: &Request) -> Option<Problem> {
    let hosts: Vec<_> = request.headers().get_all(HOST).iter().collect();
    if hosts.len() > 1 {
        return Some(Problem::bad_host(format!("the request has {} Host headers; send one", hosts.len())));
    }
    if let Some(host) = hosts.first() {
        let valid = host.is_empty()
            || host.to_str().is_ok_and(|h| {
                // `Authority` does not check the port: `a:`, `a:b` and `a:99999` parse.
                h.parse::<axum::http::uri::Authority>()
                    .is_ok_and(|a| !h.contains('@') && (a.as_str() == a.host() || a.port_u16().is_some()))
            });
        if !valid {
            let shown = String::from_utf8_lossy(host.as_bytes()).chars().take(64).collect::<String>();
            return Some(Problem::bad_host(format!("the Host header {shown:?} is not a host and optional port")));
        }
    }
    (hosts.is_empty() && request.version() == axum::http::Version::HTTP_11)
        .then(|| Problem::bad_host("an HTTP/1.1 request needs a Host header (RFC 9112 §3.2)"))
}

/// Decrements a gauge when dropped (a request whose client went away included).
struct InFlight<'a>(&'a prometheus_client::metrics::gauge::Gauge);

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.dec();
    }
}

/// Request id in and out, a span around the request (every log line of it carries the
/// id), one access log line, and the request metrics.
async fn observe(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
    let started = Instant::now();
    let id = request_id(&request);
    request.headers_mut().insert(REQUEST_ID, id.clone());
    // Labels from fixed sets only: a client's invented method or path must not make a series.
    let method = metrics::method_of(request.method());
    let route = metrics::route_of(request.uri().path());
    let logged_method: String = request.method().as_str().chars().take(32).collect();
    let path: String = request.uri().path().chars().take(200).collect();
    let span = info_span!("request", id = id.to_str().unwrap_or(""), method = %logged_method, path = %path);
    let metrics = state.metrics();
    metrics.in_flight.inc();
    let _in_flight = InFlight(&metrics.in_flight);
    let mut response = match host_problem(&request) {
        Some(problem) => problem.into_response(),
        None => next.run(request).instrument(span.clone()).await,
    };
    let seconds = started.elapsed().as_secs_f64();
    let status = response.status().as_u16();
    response.headers_mut().insert(REQUEST_ID, id);
    if response.status() == StatusCode::NOT_MODIFIED {
        // axum gives a HEAD answer the Content-Length of its (empty) body; a 304 may carry
        // only the length of the 200 it stands for (RFC 9110 §8.6), so none at all.
        response.headers_mut().remove(CONTENT_LENGTH);
    }
    if state.draining() {
        // hyper closes the connection after this answer, so a client or proxy holding it
        // open reconnects, and the load balancer sends it elsewhere.
        response.headers_mut().insert(CONNECTION, HeaderValue::from_static("close"));
    }
    metrics.requests.get_or_create(&RequestLabels { route, method, status }).inc();
    metrics.duration.get_or_create(&RouteLabels { route }).observe(seconds);
    span.in_scope(|| info!(status, ms = (seconds * 1e4).round() / 10.0, "served"));
    response
}

/// Where a running [`serve`] is in its life, sent to it on a `tokio::sync::watch` channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Serving,
    /// Go on serving for `config.shutdown_delay` with `/readyz` answering 503 and every
    /// answer closing its connection, then stop (at once when the delay is 0).
    Draining,
    /// Stop accepting now and let the requests in flight finish.
    Stopping,
    /// Stop at once, leaving any request still in flight unanswered: what an operator who
    /// cannot wait out the grace period asks for.
    Abandoning,
}

/// Serves `model` (once it is in the slot) on `listener` until `phases` says to stop (or
/// its sender is dropped), then lets in-flight requests finish: for at most the request
/// timeout plus 5 s, and only until `phases` says [`Phase::Abandoning`].
///
/// Each connection is HTTP/1.1 (what `axum::serve` offered with axum's default features)
/// with a header read timeout: a client that has not sent a whole request head within
/// `config.header_read_timeout` of the server starting to read one (a new connection, or
/// an idle keep-alive connection after its last answer) is disconnected, without an
/// answer, however it drips its bytes.
pub async fn serve(
    listener: tokio::net::TcpListener,
    config: Config,
    model: ModelSlot,
    mut phases: tokio::sync::watch::Receiver<Phase>,
) -> std::io::Result<()> {
    let grace = config.request_timeout + Duration::from_millis(config::SHUTDOWN_MARGIN_MS);
    let header_read_timeout = config.header_read_timeout;
    let delay = config.shutdown_delay;
    let app = router(AppState::with_phases(config, model, phases.clone())?);
    let mut listener = listener.tap_io(|tcp| {
        // Responses go out in more than one write: without this, Nagle's algorithm and
        // delayed ACKs would add tens of milliseconds to each.
        let _ = tcp.set_nodelay(true);
    });
    // `stop` tells the connections to finish; each holds a receiver of `open` until it is
    // closed, so `open.closed()` resolves when the last one is.
    let (stop, stopping) = tokio::sync::watch::channel(false);
    let (open, connection) = tokio::sync::watch::channel(());
    let mut drain_ends: Option<tokio::time::Instant> = None;
    loop {
        match *phases.borrow_and_update() {
            Phase::Serving => {}
            Phase::Draining if delay.is_zero() => break,
            Phase::Draining => {
                if drain_ends.is_none() {
                    info!(delay_ms = delay.as_millis() as u64, "not ready: serving on for the shutdown delay");
                    drain_ends = Some(tokio::time::Instant::now() + delay);
                }
            }
            Phase::Stopping | Phase::Abandoning => break,
        }
        let drain_over = async {
            match drain_ends {
                Some(at) => tokio::time::sleep_until(at).await,
                None => std::future::pending().await,
            }
        };
        let (tcp, _remote) = tokio::select! {
            accepted = axum::serve::Listener::accept(&mut listener) => accepted,
            changed = phases.changed() => match changed {
                Ok(()) => continue,
                Err(_) => break,
            },
            () = drain_over => break,
        };
        let service = hyper_util::service::TowerToHyperService::new(app.clone());
        let mut stopping = stopping.clone();
        let connection = connection.clone();
        tokio::spawn(async move {
            let mut http1 = hyper::server::conn::http1::Builder::new();
            http1.timer(hyper_util::rt::TokioTimer::new()).header_read_timeout(header_read_timeout);
            let conn = http1.serve_connection(hyper_util::rt::TokioIo::new(tcp), service);
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                result = conn.as_mut() => {
                    if let Some(e) = result.err().filter(hyper::Error::is_parse) {
                        debug!(error = %e, "malformed request head: hyper answered it (an empty 400 or 431) or closed the connection");
                    }
                }
                () = async { drop(stopping.wait_for(|stop| *stop).await) } => {
                    // Closes an idle connection at once, a busy one after its answer.
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
            drop(connection);
        });
    }
    // The listener closes at once: new connections are refused.
    drop(listener);
    drop(connection);
    stop.send_replace(true);
    let abandon = async {
        // A dropped sender abandons nothing: the grace period runs its course.
        if phases.wait_for(|p| *p == Phase::Abandoning).await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    tokio::select! {
        () = open.closed() => Ok(()),
        () = tokio::time::sleep(grace) => {
            warn!(grace_ms = grace.as_millis() as u64, "requests still in flight after the grace period; stopping anyway");
            Ok(())
        }
        () = abandon => {
            warn!(connections = open.receiver_count(), "told to stop at once: leaving the requests in flight unanswered");
            Ok(())
        }
    }
}

/// SIGTERM and Ctrl-C, as one stream of shutdown signals: each takes the shutdown one
/// step further (see `shutdown_steps`).
/// Both streams are registered once, so a signal between two calls is not lost.
struct Signals {
    #[cfg(unix)]
    term: Option<tokio::signal::unix::Signal>,
    #[cfg(unix)]
    interrupt: Option<tokio::signal::unix::Signal>,
}

impl Signals {
    fn new() -> Signals {
        #[cfg(unix)]
        use tokio::signal::unix::{signal, SignalKind};
        Signals {
            #[cfg(unix)]
            term: signal(SignalKind::terminate()).ok(),
            #[cfg(unix)]
            interrupt: signal(SignalKind::interrupt()).ok(),
        }
    }

    async fn next(&mut self) {
        /// The next signal of a stream, or never when it could not be registered.
        #[cfg(unix)]
        async fn recv(stream: &mut Option<tokio::signal::unix::Signal>) {
            match stream {
                Some(s) => drop(s.recv().await),
                None => std::future::pending::<()>().await,
            }
        }
        #[cfg(unix)]
        let (ctrl_c, term) = (recv(&mut self.interrupt), recv(&mut self.term));
        #[cfg(not(unix))]
        let ctrl_c = async {
            if tokio::signal::ctrl_c().await.is_err() {
                std::future::pending::<()>().await;
            }
        };
        #[cfg(not(unix))]
        let term = std::future::pending::<()>();
        tokio::select! {
            () = ctrl_c => info!("Ctrl-C: shutting down"),
            () = term => info!("SIGTERM: shutting down"),
        }
    }
}

/// The phases that successive shutdown signals send: with a shutdown delay, the first
/// starts it and the second ends it (the listener closes, the requests in flight finish);
/// without one, the first closes the listener at once. The signal after that stops the
/// process at once, so that an operator need not wait out the grace period (up to the
/// request timeout plus 5 s) for a request that is stuck.
fn shutdown_steps(delay: Duration) -> &'static [Phase] {
    if delay.is_zero() {
        &[Phase::Stopping, Phase::Abandoning]
    } else {
        &[Phase::Draining, Phase::Stopping, Phase::Abandoning]
    }
}

fn init_logging(format: LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi);
    // A subscriber may already be set (e.g. by a test harness): keep it.
    let _ = match format {
        LogFormat::Json => builder.json().flatten_event(true).with_current_span(true).with_span_list(false).try_init(),
        LogFormat::Text => builder.try_init(),
    };
}

/// Panics are caught per request; this also puts them in the log, with the request's span.
fn log_panics() {
    std::panic::set_hook(Box::new(|info| {
        let message = pool::panic_message(info.payload());
        let location = info.location().map(|l| format!("{}:{}", l.file(), l.line())).unwrap_or_default();
        error!(panic = %message, location = %location, "panic");
    }));
}

/// Why `facesynth serve` must build the default bundle before serving it: it is missing,
/// or it is in another bundle format (written by an older or newer facesynth), which this
/// program cannot read and which is only ever a build of the default population. A
/// damaged bundle is not rebuilt: its error is reported.
fn default_bundle_build_reason(path: &std::path::Path) -> Option<&'static str> {
    if !path.exists() {
        Some("missing")
    } else if matches!(
        crate::bundle::Bundle::open_unverified(path),
        Err(crate::bundle::BundleError::WrongVersion { .. })
    ) {
        Some("in another bundle format")
    } else {
        None
    }
}

fn load_model(bundle: Option<PathBuf>) -> anyhow::Result<Model> {
    let path = match bundle {
        Some(path) => path,
        None => {
            let path = PathBuf::from(crate::synth::DEFAULT_BUNDLE);
            if let Some(reason) = default_bundle_build_reason(&path) {
                info!(bundle = %path.display(), "the default bundle is {reason}: building it (this takes a few minutes)");
                crate::synth::build_default_bundle(&path, reason)
                    .with_context(|| format!("building the default bundle {}", path.display()))?;
            }
            path
        }
    };
    Model::open(&path).with_context(|| format!("cannot serve {}", path.display()))
}

/// `facesynth serve`: binds first (so `/healthz` answers at once), opens the bundle in the
/// background (`/readyz` is 503 until then), serves until SIGTERM or Ctrl-C, exits 0.
/// A bundle that cannot be opened stops the process with an error.
pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    init_logging(args.log);
    log_panics();
    let config = Config::from_args(&args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("facesynth-io")
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(&args.addr)
            .await
            .with_context(|| format!("cannot listen on {} (FACESYNTH_ADDR)", args.addr))?;
        let addr = listener.local_addr()?;
        info!(
            %addr,
            workers = config.workers,
            max_concurrency = config.max_concurrency,
            api_keys = config.api_keys.as_ref().map_or(0, |k| k.len()),
            "listening on http://{addr}"
        );
        let web = config.web.clone();
        web.build_in_background();
        let slot = ModelSlot::default();
        let (failed_tx, failed_rx) = tokio::sync::oneshot::channel::<anyhow::Error>();
        let loading = slot.clone();
        std::thread::Builder::new()
            .name("facesynth-load".into())
            // A panic while loading is a failure like any other: without the catch the
            // sender would be dropped unsent and the service would stay not ready for ever.
            .spawn(move || {
                match std::panic::catch_unwind(|| load_model(args.bundle)).unwrap_or_else(|payload| {
                    Err(anyhow::anyhow!("loading the model panicked: {}", pool::panic_message(payload.as_ref())))
                }) {
                    Ok(model) => {
                        let id = model.bundle_id().to_string();
                        let _ = loading.set(Arc::new(model));
                        let ms = (started.elapsed().as_secs_f64() * 1e4).round() / 10.0;
                        info!(bundle = %id, ms_since_start = ms, "ready: serving bundle {id} ({ms} ms after start)");
                    }
                    Err(e) => {
                        let _ = failed_tx.send(e);
                    }
                }
            })
            .context("starting the loader thread")?;
        let failure = Arc::new(Mutex::new(None::<anyhow::Error>));
        let failed = failure.clone();
        let (phase, phases) = tokio::sync::watch::channel(Phase::Serving);
        let mut signals = Signals::new();
        let steps = shutdown_steps(config.shutdown_delay);
        tokio::spawn(async move {
            // Resolves only with a loading error (a loaded model drops the sender; a panic
            // is sent as an error).
            let mut failed_rx = std::pin::pin!(async move {
                match failed_rx.await {
                    Ok(e) => e,
                    Err(_) => std::future::pending().await,
                }
            });
            let record = |e: anyhow::Error| {
                error!("the model could not be loaded; stopping");
                if let Ok(mut slot) = failed.lock() {
                    *slot = Some(e);
                }
            };
            let mut step = 0;
            let mut loading = true;
            while step < steps.len() {
                tokio::select! {
                    () = signals.next() => {
                        match (step, steps[step]) {
                            (_, Phase::Abandoning) => info!("a further signal: stopping at once"),
                            (1.., Phase::Stopping) => info!("a second signal: no more new requests"),
                            _ => {}
                        }
                        phase.send_replace(steps[step]);
                        step += 1;
                    }
                    e = &mut failed_rx, if loading => {
                        record(e);
                        loading = false;
                        step = steps.iter().position(|p| *p == Phase::Stopping).expect("a step");
                        phase.send_replace(steps[step]);
                        step += 1;
                    }
                }
            }
        });
        let served = serve(listener, config, slot, phases).await.context("serving");
        web.stop_build();
        served?;
        if let Some(e) = failure.lock().ok().and_then(|mut f| f.take()) {
            return Err(e);
        }
        info!("stopped");
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A default bundle in another format is rebuilt; a missing one is built; a good or a
    /// damaged one is opened (and a damaged one then reports its error).
    #[test]
    fn the_default_bundle_is_built_when_missing_or_in_another_format() {
        use crate::bundle::BundleWriter;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("default.facesynth");
        assert_eq!(default_bundle_build_reason(&path), Some("missing"));
        let mut w = BundleWriter::new(serde_json::json!({}));
        w.add_f32("x", &[1], &[1.0]);
        w.write(&path).unwrap();
        assert_eq!(default_bundle_build_reason(&path), None);
        // A format-1 file, as that version wrote it.
        let a = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1], &[0u8; 4]).unwrap();
        let header =
            format!(r#"{{"magic":"facesynth-bundle","format_version":1,"id":"{}","model":{{}}}}"#, "0".repeat(64));
        let meta = std::collections::HashMap::from([("facesynth".to_string(), header)]);
        std::fs::write(&path, safetensors::serialize([("x", a)], Some(meta)).unwrap()).unwrap();
        assert_eq!(default_bundle_build_reason(&path), Some("in another bundle format"));
        std::fs::write(&path, b"not a bundle").unwrap();
        assert_eq!(default_bundle_build_reason(&path), None);
    }
    use crate::http::auth::ApiKeys;
    use axum::http::StatusCode;
    use tower::ServiceExt;

    async fn status(app: &Router, method: &str, uri: &str, key: Option<&str>) -> u16 {
        // As a client sends it: without a Host, HTTP/1.1 is refused (RFC 9112 §3.2).
        let mut request = Request::builder().method(method).uri(uri).header("host", "localhost");
        if let Some(key) = key {
            request = request.header("x-api-key", key);
        }
        app.clone().oneshot(request.body(Body::empty()).unwrap()).await.unwrap().status().as_u16()
    }

    /// A body whose client sent `first` and then stopped sending.
    struct Stalled {
        first: Option<Bytes>,
    }

    impl HttpBody for Stalled {
        type Data = Bytes;
        type Error = axum::Error;

        fn poll_frame(
            mut self: Pin<&mut Self>,
            _: &mut std::task::Context<'_>,
        ) -> Poll<Option<Result<Frame<Bytes>, axum::Error>>> {
            match self.first.take() {
                Some(bytes) => Poll::Ready(Some(Ok(Frame::data(bytes)))),
                None => Poll::Pending,
            }
        }
    }

    /// The deadline around three handlers: two read their whole body and answer at once
    /// or after 5 s, one never reads its body and answers after 5 s.
    fn behind_the_deadline(timeout: Duration) -> Router {
        let state =
            AppState::new(Config { request_timeout: timeout, workers: 1, ..Config::default() }, ModelSlot::default())
                .unwrap();
        Router::new()
            .route("/echo", post(|body: Bytes| async move { body }))
            .route(
                "/slow",
                post(|body: Bytes| async move {
                    tokio::time::sleep(Duration::from_secs(5)).await;
                    body
                }),
            )
            .route(
                "/ignores-body",
                post(|| async {
                    tokio::time::sleep(Duration::from_secs(5)).await;
                }),
            )
            .layer(from_fn_with_state(state.clone(), deadline))
            .with_state(state)
    }

    async fn answer(app: &Router, uri: &str, body: Body) -> Response {
        app.clone().oneshot(Request::builder().method("POST").uri(uri).body(body).unwrap()).await.unwrap()
    }

    #[tokio::test]
    async fn a_stalled_body_is_408_and_closes_the_connection_and_a_slow_answer_is_504() {
        let app = behind_the_deadline(Duration::from_millis(100));
        let stalled = answer(&app, "/echo", Body::new(Stalled { first: Some(Bytes::from_static(b"{\"ba")) })).await;
        assert_eq!(stalled.status(), StatusCode::REQUEST_TIMEOUT);
        assert_eq!(stalled.headers()["connection"], "close");
        let text = axum::body::to_bytes(stalled.into_body(), 1 << 16).await.unwrap();
        let problem: serde_json::Value = serde_json::from_slice(&text).unwrap();
        assert!(problem["type"].as_str().unwrap().ends_with("/body-timeout"), "{problem}");
        assert!(problem["detail"].as_str().unwrap().contains("100 ms"), "{problem}");

        // The whole body arrived (at once, or with no body at all): the service was slow.
        for body in [Body::from("{}"), Body::empty()] {
            let slow = answer(&app, "/slow", body).await;
            assert_eq!(slow.status(), StatusCode::GATEWAY_TIMEOUT);
            assert!(!slow.headers().contains_key("connection"));
        }
        // A stalled body that the handler is not waiting for is not the client's fault.
        let ignored = answer(&app, "/ignores-body", Body::new(Stalled { first: None })).await;
        assert_eq!(ignored.status(), StatusCode::GATEWAY_TIMEOUT);
        // And within the limit nothing changes.
        let quick = answer(&app, "/echo", Body::from("{}")).await;
        assert_eq!(quick.status(), StatusCode::OK);
        assert_eq!(axum::body::to_bytes(quick.into_body(), 16).await.unwrap(), "{}");
    }

    #[tokio::test]
    async fn with_keys_every_v1_path_and_method_is_401_before_404_or_405() {
        let keyed = Config { api_keys: Some(ApiKeys::parse("k1\n")), workers: 1, ..Config::default() };
        let app = router(AppState::new(keyed, ModelSlot::default()).unwrap());
        for (method, uri, with_key) in [
            ("GET", "/v1/synthesize", 405),
            ("DELETE", "/v1/model", 405),
            ("M123", "/v1/transfer", 405),
            ("POST", "/v1/nope", 404),
            ("GET", "/v1", 404),
            ("GET", "/v1/examples/S001/x", 404),
            // Past the key check (what comes next is the handlers' business; 0: not 401).
            ("POST", "/v1/synthesize", 0),
            ("GET", "/v1/model", 0),
        ] {
            assert_eq!(status(&app, method, uri, None).await, 401, "{method} {uri}");
            assert_eq!(status(&app, method, uri, Some("k2")).await, 401, "{method} {uri}");
            let got = status(&app, method, uri, Some("k1")).await;
            if with_key == 0 {
                assert_ne!(got, 401, "{method} {uri}");
            } else {
                assert_eq!(got, with_key, "{method} {uri}");
            }
        }
        // The public paths and unknown paths outside /v1 are as without keys.
        for (method, uri, expected) in
            [("GET", "/healthz", 200), ("GET", "/openapi.yaml", 200), ("GET", "/nope", 404), ("POST", "/healthz", 405)]
        {
            assert_eq!(status(&app, method, uri, None).await, expected, "{method} {uri}");
        }
        // Without keys nothing changes.
        let open = router(AppState::new(Config { workers: 1, ..Config::default() }, ModelSlot::default()).unwrap());
        assert_eq!(status(&open, "GET", "/v1/synthesize", None).await, 405);
        assert_eq!(status(&open, "POST", "/v1/nope", None).await, 404);
    }
}
