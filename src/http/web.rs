//! `GET /` and `GET /assets/<name>`: the web front end (web/README.md, "What the service
//! must do to serve it"). No API key is needed here: the key check is on `/v1/*` only.
//!
//! # Where the page comes from
//!
//! `--web-dir` / `FACESYNTH_WEB_DIR` names a built page: `index.html` plus `assets/`. An
//! explicit folder that does not load stops the service at start, with the reason. The
//! default is `web/dist`, relative to the working directory, which a fresh clone does not
//! have. When it is missing and `web/package.json` is next to it, [`Site::build_in_background`]
//! builds it once the service is listening: `npm ci` (skipped when `node_modules` is already
//! up to date with the lock) and then `npm run build` in `web/`. Their output goes to the
//! service log. The API is up meanwhile, and `/` serves the placeholder page, which says what
//! is going on and how to build the page by hand. That covers a missing npm and a failed
//! build too. Several processes building one `web/` at once (the test suite's parallel
//! servers, say) take turns through a lock directory in the temp dir (`BuildLock`).
//! web/ci.sh takes the same lock.
//!
//! # Why the files are held in memory
//!
//! The files are read into memory when loaded, which is cheap because the dist is under
//! 1 MB. tower-http's `ServeDir` would read them per request instead. Reasons:
//! - The page and its assets form one snapshot, checked when it is loaded: every `assets/…`
//!   that index.html names must be there. A rebuild in progress (build.mjs deletes `dist/`
//!   first) therefore never serves a half-written page or a 404 for the page's script.
//! - The headers web/README.md asks for are set once per file: `charset=utf-8` on JS and CSS
//!   (ServeDir's types have none), the two cache policies, strong ETags, the CSP. Gzip
//!   variants are compressed once, not per request.
//! - A request names a file only through an exact lookup in the map of loaded names, so no
//!   request path reaches the file system. That rules out traversal, directory listings and
//!   symlink surprises by construction.
//!
//! A build while the service runs still shows up on the next reload, with no restart: `GET /`
//! compares index.html's modification time and size (one `stat`) with the snapshot's and
//! reloads on a change. A folder that does not load (a build half done) keeps the last good
//! snapshot.

use std::collections::HashMap;
use std::fmt;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError, RwLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context};
use axum::body::{Body, Bytes};
use axum::extract::rejection::PathRejection;
use axum::extract::{Path as UrlPath, State};
use axum::http::header::{
    CACHE_CONTROL, CONTENT_ENCODING, CONTENT_LENGTH, CONTENT_SECURITY_POLICY, CONTENT_TYPE, ETAG, VARY,
    X_CONTENT_TYPE_OPTIONS,
};
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use sha2::{Digest, Sha256};
use tracing::{error, info, warn};

use crate::http::gzip;
use crate::http::handlers::{not_modified, IMMUTABLE};
use crate::http::problem::Problem;

/// The page's folder when `--web-dir` is not given (relative to the working directory).
pub const DEFAULT_WEB_DIR: &str = "web/dist";
/// `Cache-Control` of the page: always revalidated (by ETag), so a new build shows at once.
pub const NO_CACHE: &str = "no-cache";
/// The page's Content-Security-Policy (web/README.md). GLTFLoader reads the embedded texture
/// through a `blob:` URL, and the preset thumbnails are `data:` URLs.
pub const CSP: &str = "default-src 'self'; img-src 'self' data: blob:; connect-src 'self' blob: data:; \
                       base-uri 'none'; form-action 'none'; frame-ancestors 'none'; object-src 'none'";
/// How to build the page by hand (from the repository root).
pub const BUILD_HINT: &str = "cd web && npm ci && npm run build";

/// [`BUILD_HINT`] in HTML.
const HINT_HTML: &str = "cd web &amp;&amp; npm ci &amp;&amp; npm run build";

/// Longest wait for another process's build of the same `web/` folder.
const LOCK_WAIT: Duration = Duration::from_secs(15 * 60);
const NPM_CI_TIMEOUT: Duration = Duration::from_secs(10 * 60);
const NPM_BUILD_TIMEOUT: Duration = Duration::from_secs(3 * 60);

// ---------------------------------------------------------------------------------------
// Files and snapshots

/// One file as served: its bytes, a gzip variant when that is worth it, its type and its tag.
struct File {
    body: Bytes,
    gzip: Option<Bytes>,
    content_type: &'static str,
    /// A hash of the bytes (hex); the ETag is this quoted, with `-gz` for the gzip variant.
    tag: String,
}

impl File {
    fn new(body: Vec<u8>, content_type: &'static str) -> File {
        let tag = blake3::hash(&body).to_hex()[..20].to_string();
        let gzip = compressible(content_type).then(|| gzip::variant(&body)).flatten().map(Bytes::from);
        File { body: Bytes::from(body), gzip, content_type, tag }
    }
}

fn compressible(content_type: &str) -> bool {
    content_type.starts_with("text/")
        || ["application/json", "image/svg+xml", "application/wasm"].iter().any(|t| content_type.starts_with(t))
}

/// The media type of a file in `assets/`, from its extension.
fn content_type(name: &str) -> &'static str {
    let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase()).unwrap_or_default();
    match ext.as_str() {
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "html" => "text/html; charset=utf-8",
        "txt" => "text/plain; charset=utf-8",
        "json" | "map" => "application/json",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "jpg" | "jpeg" => "image/jpeg",
        "webp" => "image/webp",
        "ico" => "image/x-icon",
        "woff2" => "font/woff2",
        "woff" => "font/woff",
        "wasm" => "application/wasm",
        "glb" => "model/gltf-binary",
        _ => "application/octet-stream",
    }
}

/// What identifies one version of index.html without reading it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Stamp {
    modified: Option<SystemTime>,
    len: u64,
}

fn stamp(path: &Path) -> std::io::Result<Stamp> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::new(std::io::ErrorKind::NotFound, "not a file"));
    }
    Ok(Stamp { modified: meta.modified().ok(), len: meta.len() })
}

/// A loaded page: index.html and every file of `assets/`.
struct Snapshot {
    index: File,
    assets: HashMap<String, File>,
    stamp: Stamp,
}

impl Snapshot {
    /// Reads `dir/index.html` and `dir/assets/*`, and checks that every asset the page names
    /// is there.
    fn load(dir: &Path) -> anyhow::Result<Snapshot> {
        let index_path = dir.join("index.html");
        let before = stamp(&index_path).with_context(|| format!("there is no {}", index_path.display()))?;
        let html = std::fs::read(&index_path).with_context(|| format!("reading {}", index_path.display()))?;
        let text = std::str::from_utf8(&html).with_context(|| format!("{} is not UTF-8", index_path.display()))?;
        let referenced = referenced_assets(text);
        let assets_dir = dir.join("assets");
        let mut assets = HashMap::new();
        match std::fs::read_dir(&assets_dir) {
            Ok(entries) => {
                for entry in entries {
                    let entry = entry.with_context(|| format!("listing {}", assets_dir.display()))?;
                    let Some(name) = entry.file_name().to_str().map(str::to_string) else { continue };
                    let path = entry.path();
                    // Follows symlinks (a deployment may link the files); directories and
                    // hidden files are not served.
                    if name.starts_with('.') || !std::fs::metadata(&path).is_ok_and(|m| m.is_file()) {
                        continue;
                    }
                    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
                    let file = File::new(bytes, content_type(&name));
                    assets.insert(name, file);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).with_context(|| format!("listing {}", assets_dir.display())),
        }
        for name in &referenced {
            if !assets.contains_key(name) {
                bail!("{} names assets/{name}, which is not in {}", index_path.display(), assets_dir.display());
            }
        }
        let after =
            stamp(&index_path).with_context(|| format!("{} went away while it was read", index_path.display()))?;
        if after != before {
            bail!("{} changed while it was read (a build in progress?)", index_path.display());
        }
        Ok(Snapshot { index: File::new(html, "text/html; charset=utf-8"), assets, stamp: before })
    }

    fn bytes(&self) -> usize {
        self.index.body.len() + self.assets.values().map(|f| f.body.len()).sum::<usize>()
    }
}

/// The names under `assets/` that the page refers to by relative URL (`"assets/x"`,
/// `'./assets/x'`, `=assets/x`). Query strings and fragments are not part of the name.
fn referenced_assets(html: &str) -> Vec<String> {
    let mut names = Vec::new();
    for (i, _) in html.match_indices("assets/") {
        let before = &html[..i];
        let before = before.strip_suffix("./").unwrap_or(before);
        if !before.ends_with(['"', '\'', '=']) {
            continue;
        }
        let name: String = html[i + "assets/".len()..]
            .chars()
            .take_while(|c| !matches!(c, '"' | '\'' | '?' | '#' | '>' | '<') && !c.is_whitespace())
            .collect();
        if !name.is_empty() && !names.contains(&name) {
            names.push(name);
        }
    }
    names
}

// ---------------------------------------------------------------------------------------
// The site: what `/` serves now

/// What `GET /` and `GET /assets/*` serve. It is shared, and its snapshot is replaced when
/// a build finishes or index.html changes. The default ([`Site::placeholder`]) serves only
/// the placeholder page.
#[derive(Clone)]
pub struct Site(Arc<Inner>);

struct Inner {
    /// The folder served; `None`: the placeholder page only.
    dir: Option<PathBuf>,
    /// `web/`, when [`Site::build_in_background`] should build `dir` there (taken once).
    build: Mutex<Option<PathBuf>>,
    current: RwLock<Current>,
    reloading: Mutex<()>,
    /// The npm process of a build in progress (killed by [`Site::stop_build`]).
    child: Mutex<Option<Child>>,
    /// The build thread, and whether it should stop (shutdown).
    thread: Mutex<Option<JoinHandle<()>>>,
    stopping: AtomicBool,
}

struct Current {
    snapshot: Option<Arc<Snapshot>>,
    /// Why the placeholder page is shown (HTML).
    note: String,
    /// The version of index.html that last failed to load (not retried until it changes).
    failed: Option<Stamp>,
}

impl fmt::Debug for Site {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let current = self.0.current.read().unwrap_or_else(PoisonError::into_inner);
        f.debug_struct("Site")
            .field("dir", &self.0.dir)
            .field("loaded", &current.snapshot.as_ref().map(|s| s.assets.len() + 1))
            .finish()
    }
}

impl Default for Site {
    fn default() -> Self {
        Site::placeholder()
    }
}

impl Site {
    fn with(dir: Option<PathBuf>, snapshot: Option<Snapshot>, note: String) -> Site {
        Site(Arc::new(Inner {
            dir,
            build: Mutex::new(None),
            current: RwLock::new(Current { snapshot: snapshot.map(Arc::new), note, failed: None }),
            reloading: Mutex::new(()),
            child: Mutex::new(None),
            thread: Mutex::new(None),
            stopping: AtomicBool::new(false),
        }))
    }

    /// Serves only the placeholder page (the in-process default: [`Config::default`](crate::http::Config)).
    pub fn placeholder() -> Site {
        let note = format!("This service was started without a web page folder. Build the page with <code>{HINT_HTML}</code> and start <code>facesynth serve</code> from the repository root, or pass <code>--web-dir</code>.");
        Site::with(None, None, note)
    }

    /// An explicit `--web-dir`: it must hold a built page now.
    pub fn open(dir: &Path) -> anyhow::Result<Site> {
        if dir.as_os_str().is_empty() {
            bail!("--web-dir (FACESYNTH_WEB_DIR) is empty: name the folder of the built web page (web/dist after `{BUILD_HINT}`)");
        }
        let snapshot = Snapshot::load(dir).with_context(|| {
            format!(
                "--web-dir {} (FACESYNTH_WEB_DIR) does not hold a built web page; build it with `{BUILD_HINT}` or leave --web-dir out to use {DEFAULT_WEB_DIR}",
                dir.display()
            )
        })?;
        log_loaded(dir, &snapshot);
        Ok(Site::with(Some(dir.to_path_buf()), Some(snapshot), String::new()))
    }

    /// The default folder ([`DEFAULT_WEB_DIR`] under the working directory).
    pub fn default_dir() -> Site {
        Site::at_default(Path::new(DEFAULT_WEB_DIR))
    }

    /// `dir` as the default folder: served when it loads; otherwise, when `package.json` is
    /// next to it, to be built by [`Site::build_in_background`]; otherwise the placeholder.
    fn at_default(dir: &Path) -> Site {
        let web = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")).to_path_buf();
        match Snapshot::load(dir) {
            Ok(snapshot) => {
                log_loaded(dir, &snapshot);
                Site::with(Some(dir.to_path_buf()), Some(snapshot), String::new())
            }
            Err(e) if web.join("package.json").is_file() => {
                info!("web page: {e:#}; it will be built in {} once the service is listening", web.display());
                let note = format!(
                    "The web page is being built (<code>npm ci &amp;&amp; npm run build</code> in <code>{}</code>; the output is in the service log). Reload this page in a minute. To build it by hand: <code>{HINT_HTML}</code>.",
                    escape(&web.display().to_string())
                );
                let site = Site::with(Some(dir.to_path_buf()), None, note);
                *guard(&site.0.build) = Some(web);
                site
            }
            Err(e) => {
                warn!("web page: {e:#}, and there is no {} to build it from: / serves a placeholder page (start the service from the repository root, or pass --web-dir)", web.join("package.json").display());
                let note = format!(
                    "There is no built web page in <code>{}</code> (relative to the service's working directory). Build it with <code>{HINT_HTML}</code> and start <code>facesynth serve</code> from the repository root, or pass <code>--web-dir</code>.",
                    escape(&dir.display().to_string())
                );
                Site::with(Some(dir.to_path_buf()), None, note)
            }
        }
    }

    /// `--web-dir` when given ([`Site::open`]), else the default ([`Site::default_dir`]).
    pub fn from_arg(dir: Option<&Path>) -> anyhow::Result<Site> {
        match dir {
            Some(dir) => Site::open(dir),
            None => Ok(Site::default_dir()),
        }
    }

    /// The folder served, if any.
    pub fn dir(&self) -> Option<&Path> {
        self.0.dir.as_deref()
    }

    /// Whether a page is loaded (else `/` is the placeholder).
    pub fn is_loaded(&self) -> bool {
        self.read().snapshot.is_some()
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Current> {
        self.0.current.read().unwrap_or_else(PoisonError::into_inner)
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, Current> {
        self.0.current.write().unwrap_or_else(PoisonError::into_inner)
    }

    fn snapshot(&self) -> Option<Arc<Snapshot>> {
        self.read().snapshot.clone()
    }

    /// Whether index.html has changed since it was loaded (or last failed to load).
    fn stale(&self) -> bool {
        let Some(dir) = &self.0.dir else { return false };
        let Ok(now) = stamp(&dir.join("index.html")) else { return false };
        let current = self.read();
        current.snapshot.as_ref().map(|s| s.stamp) != Some(now) && current.failed != Some(now)
    }

    /// Loads the folder again when index.html changed. Keeps the current snapshot when the
    /// folder does not load. Returns whether a page is loaded afterwards.
    fn reload(&self) -> bool {
        let Some(dir) = &self.0.dir else { return false };
        let Ok(_one_at_a_time) = self.0.reloading.try_lock() else { return self.is_loaded() };
        if !self.stale() {
            return self.is_loaded();
        }
        match Snapshot::load(dir) {
            Ok(snapshot) => {
                log_loaded(dir, &snapshot);
                let mut current = self.write();
                current.snapshot = Some(Arc::new(snapshot));
                current.failed = None;
                true
            }
            Err(e) => {
                let mut current = self.write();
                current.failed = stamp(&dir.join("index.html")).ok();
                match &current.snapshot {
                    Some(_) => warn!("web page: {e:#}; still serving the page loaded before"),
                    None => warn!("web page: {e:#}"),
                }
                current.snapshot.is_some()
            }
        }
    }

    /// The snapshot to serve, reloaded first when index.html has changed.
    async fn fresh(&self) -> Option<Arc<Snapshot>> {
        if self.stale() {
            let site = self.clone();
            let _ = tokio::task::spawn_blocking(move || site.reload()).await;
        }
        self.snapshot()
    }

    fn set_note(&self, note: String) {
        self.write().note = note;
    }

    /// Starts building the default folder with npm on a background thread, when it was
    /// found missing ([`Site::default_dir`]); does nothing otherwise. Returns at once.
    pub fn build_in_background(&self) {
        let Some(web) = guard(&self.0.build).take() else { return };
        let site = self.clone();
        let spawned = std::thread::Builder::new().name("facesynth-web-build".into()).spawn(move || {
            let started = Instant::now();
            match site.build(&web, "npm") {
                _ if site.0.stopping.load(Ordering::SeqCst) => info!("web page: build stopped"),
                Ok(()) if site.reload() || site.is_loaded() => {
                    let secs = started.elapsed().as_secs_f64();
                    info!("web page: ready after {secs:.1} s; / serves it now");
                }
                Ok(()) => {
                    site.build_failed(&web, "the build finished, but its output does not load (see the log above)")
                }
                Err(e) => site.build_failed(&web, &format!("{e:#}")),
            }
        });
        match spawned {
            Ok(handle) => *guard(&self.0.thread) = Some(handle),
            Err(e) => self.build_failed(Path::new("web"), &format!("cannot start the build thread: {e}")),
        }
    }

    fn build_failed(&self, web: &Path, reason: &str) {
        error!("web page: not built: {reason}. The API is up; / serves a placeholder page until the page is built (`{BUILD_HINT}`)");
        self.set_note(format!(
            "The web page could not be built in <code>{}</code>: {}. Build it by hand with <code>{HINT_HTML}</code>, then reload this page.",
            escape(&web.display().to_string()),
            escape(reason)
        ));
    }

    /// Stops a build in progress at shutdown: kills its npm process group, so no orphan
    /// keeps writing into `web/`, and lets the build thread release the lock (waiting at most
    /// 5 s). The build is redone at the next start.
    pub fn stop_build(&self) {
        self.0.stopping.store(true, Ordering::SeqCst);
        if let Some(mut child) = guard(&self.0.child).take() {
            warn!("web page: stopping the build in progress (it is redone at the next start)");
            kill_tree(&mut child);
        }
        let Some(thread) = guard(&self.0.thread).take() else { return };
        let started = Instant::now();
        while !thread.is_finished() && started.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(20));
        }
        if thread.is_finished() {
            let _ = thread.join();
        }
    }

    /// `npm ci` (when `node_modules` is not up to date with the lock) and `npm run build` in
    /// `web`, under the build lock; nothing when another process built the page meanwhile.
    fn build(&self, web: &Path, npm: &str) -> anyhow::Result<()> {
        let version = match Command::new(npm).arg("--version").stdin(Stdio::null()).output() {
            Ok(out) if out.status.success() => String::from_utf8_lossy(&out.stdout).trim().to_string(),
            Ok(out) => {
                bail!("`{npm} --version` failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr).trim())
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                bail!(
                    "npm is not installed (it is needed once, to build the page): install Node.js 18 or later with npm"
                )
            }
            Err(e) => bail!("cannot run {npm}: {e}"),
        };
        let lock = BuildLock::acquire(web, LOCK_WAIT, &self.0.stopping)?;
        if let Some(dir) = &self.0.dir {
            if Snapshot::load(dir).is_ok() {
                info!("web page: {} was built by another process meanwhile", dir.display());
                return Ok(());
            }
        }
        info!("web page: building it in {} with npm {version}", web.display());
        if node_modules_fresh(web) {
            info!("web page: {}/node_modules is up to date with package-lock.json: no npm ci", web.display());
        } else {
            self.npm(&lock, web, npm, &["ci", "--no-audit", "--no-fund"], NPM_CI_TIMEOUT)?;
        }
        self.npm(&lock, web, npm, &["run", "build"], NPM_BUILD_TIMEOUT)
    }

    /// Runs `npm <args>` in `web`, each line of its output logged, killed after `timeout`.
    fn npm(&self, lock: &BuildLock, web: &Path, npm: &str, args: &[&str], timeout: Duration) -> anyhow::Result<()> {
        let step = format!("npm {}", args.join(" "));
        info!("web page: {step}");
        let mut command = Command::new(npm);
        command
            .args(args)
            .current_dir(web)
            .env("npm_config_update_notifier", "false")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // Its own process group, so that stopping it stops the scripts it runs too.
        #[cfg(unix)]
        std::os::unix::process::CommandExt::process_group(&mut command, 0);
        let mut child = command.spawn().with_context(|| format!("starting {step} in {}", web.display()))?;
        lock.add_pid(child.id());
        let readers: Vec<_> = [
            child.stdout.take().map(|s| Box::new(s) as Box<dyn Read + Send>),
            child.stderr.take().map(|s| Box::new(s) as Box<dyn Read + Send>),
        ]
        .into_iter()
        .flatten()
        .map(|stream| {
            let step = step.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    let line = line.trim_end();
                    if !line.is_empty() {
                        info!("[{step}] {line}");
                    }
                }
            })
        })
        .collect();
        {
            let mut slot = guard(&self.0.child);
            if self.0.stopping.load(Ordering::SeqCst) {
                kill_tree(&mut child);
            } else {
                *slot = Some(child);
            }
        }
        let status = self.wait_child(timeout);
        for reader in readers {
            let _ = reader.join();
        }
        match status {
            Some(Ok(status)) if status.success() => Ok(()),
            Some(Ok(status)) => bail!("{step} in {} failed ({status}; its output is in the log above)", web.display()),
            Some(Err(e)) => bail!("{step}: {e}"),
            None => bail!("{step} was stopped (shutdown, or over its {} s limit)", timeout.as_secs()),
        }
    }

    /// Waits for the build's child; `None` when it was taken by [`Site::stop_build`] or
    /// killed here after `timeout`.
    fn wait_child(&self, timeout: Duration) -> Option<std::io::Result<ExitStatus>> {
        let started = Instant::now();
        loop {
            {
                let mut slot = guard(&self.0.child);
                let child = slot.as_mut()?;
                match child.try_wait() {
                    Ok(Some(status)) => {
                        *slot = None;
                        return Some(Ok(status));
                    }
                    Ok(None) if started.elapsed() > timeout => {
                        kill_tree(child);
                        *slot = None;
                        return None;
                    }
                    Ok(None) => {}
                    Err(e) => {
                        *slot = None;
                        return Some(Err(e));
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// Kills `child` and, on Unix, its process group (the scripts npm runs), then reaps it.
fn kill_tree(child: &mut Child) {
    #[cfg(unix)]
    let _ = Command::new("kill")
        .args(["-KILL", "--", &format!("-{}", child.id())])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    let _ = child.kill();
    let _ = child.wait();
}

fn guard<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

fn log_loaded(dir: &Path, snapshot: &Snapshot) {
    let kb = (snapshot.bytes() as f64 / 1024.0).round();
    let files = snapshot.assets.len() + 1;
    info!("web page: serving {} at / ({files} files, {kb} KiB)", dir.display());
}

/// Whether `web/node_modules` was installed from the current lock: npm's hidden lockfile
/// (`node_modules/.package-lock.json`, written at the end of an install) is not older than
/// package-lock.json and package.json. The same rule as web/ci.sh.
fn node_modules_fresh(web: &Path) -> bool {
    let modified = |p: PathBuf| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let Some(installed) = modified(web.join("node_modules/.package-lock.json")) else { return false };
    [web.join("package-lock.json"), web.join("package.json")]
        .into_iter()
        .all(|p| modified(p).is_some_and(|t| t <= installed))
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

// ---------------------------------------------------------------------------------------
// The build lock

/// A lock on building one `web/` folder, shared by every process on the machine: the
/// directory `$TMPDIR/facesynth-web-build-<16 hex>.lock`, where the hex digits start the
/// SHA-256 of the folder's canonical path. Creating a directory is atomic, and its `pids`
/// file lists the owner and its npm children, one per line. The lock is stale, and is
/// removed, when none of them is alive any more. A build whose service was killed therefore
/// holds the lock until its orphaned npm ends. web/ci.sh uses the same path and format.
#[derive(Debug)]
struct BuildLock {
    path: PathBuf,
}

impl BuildLock {
    fn path_for(web: &Path) -> PathBuf {
        let canonical = std::fs::canonicalize(web).unwrap_or_else(|_| web.to_path_buf());
        let digest = Sha256::digest(canonical.to_string_lossy().as_bytes());
        let hex: String = digest[..8].iter().map(|b| format!("{b:02x}")).collect();
        std::env::temp_dir().join(format!("facesynth-web-build-{hex}.lock"))
    }

    fn acquire(web: &Path, timeout: Duration, stop: &AtomicBool) -> anyhow::Result<BuildLock> {
        let path = BuildLock::path_for(web);
        let started = Instant::now();
        let mut told = false;
        loop {
            match std::fs::create_dir(&path) {
                Ok(()) => {
                    let lock = BuildLock { path };
                    lock.add_pid(std::process::id());
                    return Ok(lock);
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    if lock_is_stale(&path) {
                        warn!("web page: removing the stale build lock {}", path.display());
                        let _ = std::fs::remove_dir_all(&path);
                        continue;
                    }
                    if stop.load(Ordering::SeqCst) {
                        bail!("stopped while waiting for another process's build");
                    }
                    if started.elapsed() > timeout {
                        bail!(
                            "another process has been building {} for over {} s (lock {})",
                            web.display(),
                            timeout.as_secs(),
                            path.display()
                        );
                    }
                    if !told {
                        info!(
                            "web page: another process is building {} (lock {}); waiting for it",
                            web.display(),
                            path.display()
                        );
                        told = true;
                    }
                    std::thread::sleep(Duration::from_millis(250));
                }
                Err(e) => return Err(e).with_context(|| format!("creating the build lock {}", path.display())),
            }
        }
    }

    fn add_pid(&self, pid: u32) {
        let file = std::fs::OpenOptions::new().create(true).append(true).open(self.path.join("pids"));
        if let Err(e) = file.and_then(|mut f| writeln!(f, "{pid}")) {
            warn!("web page: writing to the build lock {}: {e}", self.path.display());
        }
    }
}

impl Drop for BuildLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

fn lock_is_stale(path: &Path) -> bool {
    let pids: Vec<u32> = std::fs::read_to_string(path.join("pids"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect();
    if pids.is_empty() {
        // Just created (its owner writes its pid next), or its owner died before that.
        let age = std::fs::metadata(path).and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok());
        return age.is_none_or(|a| a > Duration::from_secs(10));
    }
    !pids.into_iter().any(process_alive)
}

/// Whether process `pid` is running (a zombie is not: an orphan's zombie may never be
/// reaped in a container without an init).
fn process_alive(pid: u32) -> bool {
    if Path::new("/proc/self/stat").exists() {
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { return false };
        let state = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().next());
        return !matches!(state, Some("Z" | "X") | None);
    }
    Command::new("kill")
        .args(["-0", &pid.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

// ---------------------------------------------------------------------------------------
// Responses

fn respond(file: &File, request: &HeaderMap, cache_control: &'static str, page: bool) -> Response {
    let gzip = file.gzip.as_ref().filter(|_| gzip::accepted(request));
    let (body, tag) = match gzip {
        Some(g) => (g.clone(), format!("\"{}-gz\"", file.tag)),
        None => (file.body.clone(), format!("\"{}\"", file.tag)),
    };
    let etag = HeaderValue::from_str(&tag).unwrap_or_else(|_| HeaderValue::from_static("\"web\""));
    let mut headers = HeaderMap::new();
    headers.insert(CACHE_CONTROL, HeaderValue::from_static(cache_control));
    headers.insert(X_CONTENT_TYPE_OPTIONS, HeaderValue::from_static("nosniff"));
    if file.gzip.is_some() {
        headers.insert(VARY, HeaderValue::from_static("accept-encoding"));
    }
    if page {
        headers.insert(CONTENT_SECURITY_POLICY, HeaderValue::from_static(CSP));
    }
    let not_modified = not_modified(request, &etag);
    headers.insert(ETAG, etag);
    if not_modified {
        return (StatusCode::NOT_MODIFIED, headers).into_response();
    }
    headers.insert(CONTENT_TYPE, HeaderValue::from_static(file.content_type));
    if gzip.is_some() {
        headers.insert(CONTENT_ENCODING, HeaderValue::from_static("gzip"));
    }
    headers.insert(CONTENT_LENGTH, HeaderValue::from(body.len()));
    (headers, Body::from(body)).into_response()
}

const PLACEHOLDER_HEAD: &str = r#"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>facesynth</title>
<style>body{font:16px/1.5 system-ui,sans-serif;max-width:40rem;margin:3rem auto;padding:0 1rem}code{background:#eee;padding:0 .2em}</style>
</head>
<body>
<h1>facesynth</h1>
<p>Statistical local-feature face synthesis (after Zhang &amp; Badler). The web page is not here yet; the API is up:</p>
<ul>
<li><a href="/v1/model"><code>GET /v1/model</code></a>: features, measurements, attributes, examples, presets</li>
<li><code>POST /v1/synthesize</code> with <code>{}</code>: the average head as a <code>.glb</code></li>
<li><a href="/openapi.yaml"><code>GET /openapi.yaml</code></a>: the contract</li>
</ul>
"#;

fn placeholder(note: &str) -> Response {
    let html = format!("{PLACEHOLDER_HEAD}<p id=\"web-status\">{note}</p>\n</body>\n</html>\n");
    ([(CONTENT_TYPE, "text/html; charset=utf-8"), (CACHE_CONTROL, NO_CACHE)], html).into_response()
}

async fn index(State(site): State<Site>, headers: HeaderMap) -> Response {
    match site.fresh().await {
        Some(snapshot) => respond(&snapshot.index, &headers, NO_CACHE, true),
        None => {
            let note = site.read().note.clone();
            placeholder(&note)
        }
    }
}

async fn asset(State(site): State<Site>, name: Result<UrlPath<String>, PathRejection>, headers: HeaderMap) -> Response {
    let name = match name {
        Ok(UrlPath(name)) => name,
        Err(_) => return Problem::not_found("no such web asset").into_response(),
    };
    let snapshot = site.snapshot();
    match snapshot.as_ref().and_then(|s| s.assets.get(&name)) {
        Some(file) => respond(file, &headers, IMMUTABLE, false),
        None => {
            let shown: String = name.chars().take(200).collect();
            Problem::not_found(format!("no web asset assets/{shown}; the page names its assets in GET /"))
                .into_response()
        }
    }
}

/// The routes of the web front end, over `site` (merged into the service's router, whose
/// fallback answers every other path with a 404 problem).
pub fn routes<S: Clone + Send + Sync + 'static>(site: Site) -> Router<S> {
    Router::new().route("/", get(index)).route("/assets/{name}", get(asset)).with_state(site)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::http::auth::ApiKeys;
    use crate::http::problem::PROBLEM_JSON;
    use crate::http::{AppState, Config, ModelSlot};
    use axum::http::{Method, Request};
    use tower::ServiceExt;

    const JS: &str = "console.log('facesynth');\n";

    /// A dist folder: index.html naming a JS and a CSS asset (the CSS large enough to gzip).
    fn dist(root: &Path) -> PathBuf {
        let dir = root.join("dist");
        std::fs::create_dir_all(dir.join("assets")).unwrap();
        std::fs::write(
            dir.join("index.html"),
            r#"<!doctype html><link rel="stylesheet" href="assets/main-AB12.css"><script type="module" src="./assets/main-CD34.js"></script>"#,
        )
        .unwrap();
        std::fs::write(dir.join("assets/main-CD34.js"), JS).unwrap();
        std::fs::write(dir.join("assets/main-AB12.css"), "body { margin: 0 }\n".repeat(200)).unwrap();
        dir
    }

    /// The whole service's router (its fallback and the API key check included).
    fn app(site: Site, keys: Option<&str>) -> Router {
        let config = Config { web: site, api_keys: keys.map(ApiKeys::parse), workers: 1, ..Config::default() };
        crate::http::router(AppState::new(config, ModelSlot::default()).unwrap())
    }

    async fn send(
        app: &Router,
        method: Method,
        uri: &str,
        headers: &[(&str, &str)],
    ) -> (StatusCode, HeaderMap, Vec<u8>) {
        // As a client sends it: without a Host, HTTP/1.1 is refused (RFC 9112 §3.2).
        let mut request = Request::builder().method(method).uri(uri).header("host", "localhost");
        for (k, v) in headers {
            request = request.header(*k, *v);
        }
        let response = app.clone().oneshot(request.body(Body::empty()).unwrap()).await.unwrap();
        let (parts, body) = response.into_parts();
        let bytes = axum::body::to_bytes(body, usize::MAX).await.unwrap();
        (parts.status, parts.headers, bytes.to_vec())
    }

    fn gunzip(bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(bytes).read_to_end(&mut out).unwrap();
        out
    }

    #[tokio::test]
    async fn the_page_and_its_assets_with_their_types_and_cache_policies() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = dist(tmp.path());
        let app = app(Site::open(&dir).unwrap(), None);
        let (status, h, body) = send(&app, Method::GET, "/", &[]).await;
        assert_eq!(status, 200);
        assert_eq!(h[CONTENT_TYPE], "text/html; charset=utf-8");
        assert_eq!(h[CACHE_CONTROL], "no-cache");
        assert_eq!(h[CONTENT_SECURITY_POLICY], CSP);
        assert_eq!(h[X_CONTENT_TYPE_OPTIONS], "nosniff");
        assert_eq!(body, std::fs::read(dir.join("index.html")).unwrap());
        // HEAD: the same headers, no body.
        let (status, head, body) = send(&app, Method::HEAD, "/", &[]).await;
        assert_eq!(status, 200);
        assert!(body.is_empty());
        assert_eq!(head[CONTENT_TYPE], "text/html; charset=utf-8");
        assert_eq!(head[CONTENT_LENGTH], h[CONTENT_LENGTH]);
        assert_eq!(head[ETAG], h[ETAG]);
        // Revalidation of the page.
        let etag = h[ETAG].to_str().unwrap().to_string();
        let (status, h304, body) = send(&app, Method::GET, "/", &[("if-none-match", &etag)]).await;
        assert_eq!(status, 304);
        assert!(body.is_empty());
        assert_eq!(h304[CACHE_CONTROL], "no-cache");

        let (status, h, body) = send(&app, Method::GET, "/assets/main-CD34.js", &[]).await;
        assert_eq!(status, 200);
        assert_eq!(h[CONTENT_TYPE], "text/javascript; charset=utf-8");
        assert_eq!(h[CACHE_CONTROL], "public, max-age=31536000, immutable");
        assert!(h.get(CONTENT_SECURITY_POLICY).is_none() && h.get(CONTENT_ENCODING).is_none());
        assert_eq!(body, JS.as_bytes());
        let (status, h, body) = send(&app, Method::GET, "/assets/main-AB12.css", &[]).await;
        assert_eq!(status, 200);
        assert_eq!(h[CONTENT_TYPE], "text/css; charset=utf-8");
        assert_eq!(h[CACHE_CONTROL], IMMUTABLE);
        assert_eq!(h[VARY], "accept-encoding");
        assert!(h.get(CONTENT_ENCODING).is_none());
        let plain = body;
        assert_eq!(plain.len(), 19 * 200);
        // gzip when asked for, with its own entity tag.
        let (status, hz, body) =
            send(&app, Method::GET, "/assets/main-AB12.css", &[("accept-encoding", "br, gzip")]).await;
        assert_eq!(status, 200);
        assert_eq!(hz[CONTENT_ENCODING], "gzip");
        assert_eq!(hz[CONTENT_LENGTH], body.len().to_string().as_str());
        assert!(body.len() < plain.len() / 4);
        assert_eq!(gunzip(&body), plain);
        assert_ne!(hz[ETAG], h[ETAG]);
        let (status, _, _) =
            send(&app, Method::GET, "/assets/main-AB12.css", &[("if-none-match", h[ETAG].to_str().unwrap())]).await;
        assert_eq!(status, 304);
    }

    #[tokio::test]
    async fn unknown_names_and_traversal_get_a_404_problem() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = dist(tmp.path());
        std::fs::write(tmp.path().join("secret.txt"), "secret").unwrap();
        std::fs::create_dir_all(dir.join("assets/sub")).unwrap();
        std::fs::write(dir.join("assets/sub/x.js"), "x").unwrap();
        std::fs::write(dir.join("assets/.hidden.js"), "x").unwrap();
        let app = app(Site::open(&dir).unwrap(), None);
        for uri in [
            "/assets/nope.js",
            "/assets/",
            "/assets",
            "/assets/sub",
            "/assets/sub/x.js",
            "/assets/.hidden.js",
            "/assets/..%2Findex.html",
            "/assets/..%2F..%2Fsecret.txt",
            "/assets/%2e%2e/%2e%2e/secret.txt",
            "/assets/../../secret.txt",
            "/assets/%ff",
            "/index.html",
            "/dist/index.html",
            "/secret.txt",
        ] {
            let (status, h, body) = send(&app, Method::GET, uri, &[]).await;
            assert_eq!(status, 404, "{uri}");
            assert_eq!(h[CONTENT_TYPE], PROBLEM_JSON, "{uri}");
            let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
            assert_eq!(v["type"], "https://facesynth.invalid/problems/not-found", "{uri}");
            assert!(!String::from_utf8_lossy(&body).contains("secret\""), "{uri}");
        }
        let (status, h, _) = send(&app, Method::POST, "/", &[]).await;
        assert_eq!(status, 405);
        assert_eq!(h[CONTENT_TYPE], PROBLEM_JSON);
    }

    #[tokio::test]
    async fn the_page_needs_no_api_key_but_the_api_does() {
        let tmp = tempfile::tempdir().unwrap();
        let app = app(Site::open(&dist(tmp.path())).unwrap(), Some("key-one\n"));
        assert_eq!(send(&app, Method::GET, "/", &[]).await.0, 200);
        assert_eq!(send(&app, Method::HEAD, "/", &[]).await.0, 200);
        assert_eq!(send(&app, Method::GET, "/assets/main-CD34.js", &[]).await.0, 200);
        assert_eq!(send(&app, Method::GET, "/v1/model", &[]).await.0, 401);
    }

    #[test]
    fn an_explicit_folder_must_hold_a_built_page() {
        let tmp = tempfile::tempdir().unwrap();
        let e = format!("{:#}", Site::open(&tmp.path().join("missing")).unwrap_err());
        assert!(
            e.contains("does not hold a built web page") && e.contains("index.html") && e.contains(BUILD_HINT),
            "{e}"
        );
        assert!(Site::open(Path::new("")).is_err());
        // An index.html that names an asset the folder lacks is refused too.
        let dir = dist(tmp.path());
        std::fs::remove_file(dir.join("assets/main-CD34.js")).unwrap();
        let e = format!("{:#}", Site::open(&dir).unwrap_err());
        assert!(e.contains("names assets/main-CD34.js"), "{e}");
    }

    #[tokio::test]
    async fn a_missing_default_folder_serves_the_placeholder_and_is_built_when_it_can_be() {
        let tmp = tempfile::tempdir().unwrap();
        // No package.json next to it: the placeholder, nothing to build.
        let site = Site::at_default(&tmp.path().join("web/dist"));
        assert!(!site.is_loaded() && guard(&site.0.build).is_none());
        let (status, h, body) = send(&app(site, None), Method::GET, "/", &[]).await;
        assert_eq!((status, h[CONTENT_TYPE].to_str().unwrap()), (StatusCode::OK, "text/html; charset=utf-8"));
        let text = String::from_utf8(body).unwrap();
        assert!(text.contains("npm ci &amp;&amp; npm run build") && text.contains("--web-dir"), "{text}");
        // With package.json: to be built; until then the placeholder says so.
        std::fs::create_dir_all(tmp.path().join("web")).unwrap();
        std::fs::write(tmp.path().join("web/package.json"), "{}").unwrap();
        let site = Site::at_default(&tmp.path().join("web/dist"));
        assert_eq!(guard(&site.0.build).as_deref(), Some(tmp.path().join("web").as_path()));
        let app = app(site.clone(), None);
        let text = String::from_utf8(send(&app, Method::GET, "/", &[]).await.2).unwrap();
        assert!(text.contains("being built"), "{text}");
        assert_eq!(send(&app, Method::GET, "/assets/main-CD34.js", &[]).await.0, 404);
        // Without npm the build fails with a clear reason, shown on the placeholder.
        let e = format!("{:#}", site.build(&tmp.path().join("web"), "facesynth-test-no-such-npm").unwrap_err());
        assert!(e.contains("npm is not installed"), "{e}");
        site.build_failed(&tmp.path().join("web"), &e);
        let text = String::from_utf8(send(&app, Method::GET, "/", &[]).await.2).unwrap();
        assert!(text.contains("could not be built") && text.contains("npm is not installed"), "{text}");
        // A page built by hand meanwhile is served on the next request.
        dist(&tmp.path().join("web"));
        let (status, h, _) = send(&app, Method::GET, "/", &[]).await;
        assert_eq!(status, 200);
        assert_eq!(h[CONTENT_SECURITY_POLICY], CSP);
        assert_eq!(send(&app, Method::GET, "/assets/main-CD34.js", &[]).await.0, 200);
    }

    #[tokio::test]
    async fn a_rebuild_is_picked_up_and_a_broken_one_keeps_the_last_good_page() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = dist(tmp.path());
        let site = Site::open(&dir).unwrap();
        let app = app(site.clone(), None);
        let first = send(&app, Method::GET, "/", &[]).await;
        // A new build: new asset names, a new index.html (another size, so another stamp
        // even within the file system's time resolution).
        std::fs::remove_dir_all(dir.join("assets")).unwrap();
        std::fs::create_dir_all(dir.join("assets")).unwrap();
        std::fs::write(dir.join("assets/main-EF56.js"), JS).unwrap();
        std::fs::write(
            dir.join("index.html"),
            r#"<!doctype html><script type="module" src="assets/main-EF56.js"></script>"#,
        )
        .unwrap();
        let (status, h, body) = send(&app, Method::GET, "/", &[]).await;
        assert_eq!(status, 200);
        assert!(String::from_utf8_lossy(&body).contains("main-EF56.js"));
        assert_ne!(h[ETAG], first.1[ETAG]);
        assert_eq!(send(&app, Method::GET, "/assets/main-EF56.js", &[]).await.0, 200);
        assert_eq!(send(&app, Method::GET, "/assets/main-CD34.js", &[]).await.0, 404);
        // Half a build (index.html names an asset not written yet): the last good page stays.
        std::fs::write(dir.join("index.html"), r#"<script src="assets/main-GH78.js"></script>"#).unwrap();
        let (status, _, body) = send(&app, Method::GET, "/", &[]).await;
        assert_eq!(status, 200);
        assert!(String::from_utf8_lossy(&body).contains("main-EF56.js"));
        assert!(!site.stale(), "a failed load is not retried until index.html changes again");
        // index.html gone (build.mjs deletes dist/ first): still the last good page.
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(send(&app, Method::GET, "/", &[]).await.0, 200);
        assert_eq!(send(&app, Method::GET, "/assets/main-EF56.js", &[]).await.0, 200);
    }

    #[test]
    fn asset_references_in_the_page() {
        let html = r#"<link href="assets/a-1.css"><script src='./assets/b-2.js?v=1'></script><a href=assets/c.png>x</a> my assets/ folder"#;
        assert_eq!(referenced_assets(html), ["a-1.css", "b-2.js", "c.png"]);
        assert_eq!(content_type("x.JS"), "text/javascript; charset=utf-8");
        assert_eq!(content_type("x"), "application/octet-stream");
        assert_eq!(escape(BUILD_HINT), HINT_HTML);
    }

    #[test]
    fn the_build_lock_is_exclusive_and_a_dead_owners_lock_is_taken_over() {
        let tmp = tempfile::tempdir().unwrap();
        let web = tmp.path().join("web");
        std::fs::create_dir_all(&web).unwrap();
        let path = BuildLock::path_for(&web);
        let no = AtomicBool::new(false);
        let first = BuildLock::acquire(&web, Duration::from_secs(1), &no).unwrap();
        assert!(path.is_dir());
        assert_eq!(std::fs::read_to_string(path.join("pids")).unwrap().trim(), std::process::id().to_string());
        assert!(BuildLock::acquire(&web, Duration::from_millis(300), &no).is_err());
        let stop = AtomicBool::new(true);
        let e = BuildLock::acquire(&web, Duration::from_secs(60), &stop).unwrap_err();
        assert!(e.to_string().contains("stopped"), "{e}");
        drop(first);
        assert!(!path.exists());
        // A lock whose processes are all gone is stale.
        let mut dead = Command::new("true").spawn().unwrap();
        let pid = dead.id();
        dead.wait().unwrap();
        std::fs::create_dir(&path).unwrap();
        std::fs::write(path.join("pids"), format!("{pid}\n")).unwrap();
        assert!(lock_is_stale(&path));
        let lock = BuildLock::acquire(&web, Duration::from_secs(1), &no).unwrap();
        assert!(!lock_is_stale(&path));
        drop(lock);
        // A lock just created (no pid written yet) is not.
        std::fs::create_dir(&path).unwrap();
        assert!(!lock_is_stale(&path));
        std::fs::remove_dir_all(&path).unwrap();
        assert!(process_alive(std::process::id()) && !process_alive(pid));
    }

    #[test]
    fn node_modules_is_fresh_when_installed_after_the_lock() {
        let tmp = tempfile::tempdir().unwrap();
        let web = tmp.path();
        std::fs::write(web.join("package.json"), "{}").unwrap();
        std::fs::write(web.join("package-lock.json"), "{}").unwrap();
        assert!(!node_modules_fresh(web));
        std::fs::create_dir_all(web.join("node_modules")).unwrap();
        std::fs::write(web.join("node_modules/.package-lock.json"), "{}").unwrap();
        assert!(node_modules_fresh(web));
        let later = SystemTime::now() + Duration::from_secs(60);
        std::fs::File::options().write(true).open(web.join("package-lock.json")).unwrap().set_modified(later).unwrap();
        assert!(!node_modules_fresh(web));
    }
}
