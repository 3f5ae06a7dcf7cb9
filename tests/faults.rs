//! Fault tests of `facesynth serve` (issue 7, item 4), each on the real binary over real
//! TCP on an ephemeral port:
//!
//! - SIGTERM under load: requests in flight finish with 200 and a whole .glb, the listener
//!   is closed at once (new connections are refused), the process exits 0;
//! - the bundle file replaced by rename while serving: the running process keeps its
//!   mapping of the old file (same bundle id in /readyz, the provenance and the ETags,
//!   byte-identical bodies), and a process started afterwards serves the new one;
//! - a truncated bundle at start: non-zero exit within seconds, the message names the
//!   file and the truncation;
//! - a missing bundle (`--bundle` or `FACESYNTH_BUNDLE`): non-zero exit within seconds,
//!   the message names the path, and nothing is built.
//!
//! Bundles: two small ones built once by the CLI (24 subjects, seeds 5 and 6, ≈15 s each,
//! in parallel when two tests need them), or `FACESYNTH_TEST_BUNDLE` /
//! `FACESYNTH_TEST_BUNDLE_B` to reuse them while iterating (B must differ from A).

mod common;
use common::{client, collect_stderr, finish_slow_request, start_slow_request, wait_for_exit};
use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Barrier, Mutex, OnceLock};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const EXE: &str = env!("CARGO_BIN_EXE_facesynth");

/// Every variable `facesynth serve` reads: removed from the child's environment so that the
/// caller's shell cannot change a test.
const SERVICE_VARS: [&str; 10] = [
    "FACESYNTH_BUNDLE",
    "FACESYNTH_ADDR",
    "FACESYNTH_MAX_CONCURRENCY",
    "FACESYNTH_WORKERS",
    "FACESYNTH_REQUEST_TIMEOUT_MS",
    "FACESYNTH_HEADER_READ_TIMEOUT_MS",
    "FACESYNTH_API_KEYS_FILE",
    "FACESYNTH_CORS_ORIGINS",
    "FACESYNTH_LOG",
    "RUST_LOG",
];

// ---------------------------------------------------------------------------------------
// Fixtures

fn build_small(var: &str, name: &str, seed: &str) -> PathBuf {
    if let Some(path) = std::env::var_os(var) {
        return PathBuf::from(path);
    }
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fault-tests");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let started = Instant::now();
    let out = Command::new(EXE)
        .current_dir(ROOT)
        .args(["build", "--count", "24", "--seed", seed, "--out", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "facesynth build: {}", String::from_utf8_lossy(&out.stderr));
    eprintln!("built {} in {:.1} s", path.display(), started.elapsed().as_secs_f64());
    path
}

/// The small bundle (24 subjects, seed 5).
fn bundle() -> &'static Path {
    static BUNDLE: OnceLock<PathBuf> = OnceLock::new();
    BUNDLE.get_or_init(|| build_small("FACESYNTH_TEST_BUNDLE", "a.facesynth", "5"))
}

/// Another small bundle (seed 6): a different bundle id.
fn other_bundle() -> &'static Path {
    static BUNDLE: OnceLock<PathBuf> = OnceLock::new();
    BUNDLE.get_or_init(|| build_small("FACESYNTH_TEST_BUNDLE_B", "b.facesynth", "6"))
}

/// A `facesynth serve` process with its stderr collected; killed when dropped.
struct Server {
    child: Child,
    addr: String,
    log: Arc<Mutex<Vec<String>>>,
}

/// How a process that was meant to fail ended.
struct Ended {
    status: ExitStatus,
    log: String,
    after: Duration,
}

fn serve_command(args: &[&str], env: &[(&str, &str)], cwd: &Path) -> Command {
    let mut cmd = Command::new(EXE);
    cmd.current_dir(cwd).arg("serve").args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped());
    for var in SERVICE_VARS {
        cmd.env_remove(var);
    }
    cmd.env("RUST_LOG", "info");
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd
}

impl Server {
    /// Starts `serve --bundle BUNDLE --addr 127.0.0.1:0` and waits for /readyz.
    fn start(bundle: &Path, env: &[(&str, &str)]) -> Server {
        let mut child =
            serve_command(&["--bundle", bundle.to_str().unwrap(), "--addr", "127.0.0.1:0"], env, Path::new(ROOT))
                .spawn()
                .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = mpsc::channel();
        collect_stderr(&mut child, log.clone(), tx);
        let addr = match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(addr) => addr,
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("no `listening on` line within 30 s:\n{}", log.lock().unwrap().join("\n"));
            }
        };
        let server = Server { child, addr, log };
        server.wait_ready();
        server
    }

    fn wait_ready(&self) {
        let started = Instant::now();
        loop {
            if let Ok(r) = client().get(self.url("/readyz")).send() {
                if r.status() == 200 {
                    return;
                }
            }
            assert!(started.elapsed() < Duration::from_secs(60), "not ready after 60 s:\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn logs(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    fn pid(&self) -> String {
        self.child.id().to_string()
    }

    /// A synthesize request: its status, ETag and body.
    fn synthesize(&self, body: &Value) -> (u16, String, Vec<u8>) {
        let r = client()
            .post(self.url("/v1/synthesize"))
            .header("content-type", "application/json")
            .body(body.to_string())
            .send()
            .unwrap();
        let status = r.status().as_u16();
        let etag = r.headers().get("etag").and_then(|v| v.to_str().ok()).unwrap_or("").to_string();
        (status, etag, r.bytes().unwrap().to_vec())
    }

    fn get_json(&self, path: &str) -> Value {
        let r = client().get(self.url(path)).send().unwrap();
        assert_eq!(r.status(), 200, "GET {path}");
        r.json().unwrap()
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        wait_for_exit(&mut self.child, timeout)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs `serve` where it is expected to stop by itself; kills it after `limit`.
fn run_to_failure(args: &[&str], env: &[(&str, &str)], cwd: &Path, limit: Duration) -> Ended {
    let started = Instant::now();
    let mut child = serve_command(args, env, cwd).spawn().unwrap();
    let log = Arc::new(Mutex::new(Vec::new()));
    let (tx, _rx) = mpsc::channel();
    collect_stderr(&mut child, log.clone(), tx);
    let status = wait_for_exit(&mut child, limit);
    let after = started.elapsed();
    let Some(status) = status else {
        let _ = child.kill();
        let _ = child.wait();
        panic!("`serve {}` still running after {limit:?}:\n{}", args.join(" "), log.lock().unwrap().join("\n"));
    };
    // The reader thread sees end of file once the process is gone.
    std::thread::sleep(Duration::from_millis(100));
    let log = log.lock().unwrap().join("\n");
    Ended { status, log, after }
}

fn signal(pid: &str, name: &str) {
    let ok = Command::new("kill").args([&format!("-{name}"), pid]).status().unwrap();
    assert!(ok.success(), "kill -{name} {pid}");
}

/// The provenance of a .glb: `asset.extras.facesynth` of its JSON chunk.
fn provenance(glb: &[u8]) -> Value {
    assert!(
        glb.len() > 20 && &glb[..4] == b"glTF",
        "not a glTF binary: {:?}",
        String::from_utf8_lossy(&glb[..glb.len().min(200)])
    );
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    assert_eq!(&glb[16..20], b"JSON");
    let json: Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    json["asset"]["extras"]["facesynth"].clone()
}

// ---------------------------------------------------------------------------------------
// SIGTERM under load

/// 8 clients post synthesis requests back to back while 8 more requests are held open
/// mid-body; SIGTERM; the held requests are then completed: every one gets 200 and a
/// whole .glb, the load clients see only 200s (or a closed connection once the server has
/// stopped accepting), a new connection is refused, and the process exits 0.
#[test]
fn sigterm_under_load_finishes_requests_in_flight_refuses_new_connections_and_exits_0() {
    let mut server = Server::start(bundle(), &[]);
    let stop = Arc::new(AtomicBool::new(false));
    let start = Arc::new(Barrier::new(9));
    let mut load = Vec::new();
    for client_no in 0..8u64 {
        let (url, stop, start) = (server.url("/v1/synthesize"), stop.clone(), start.clone());
        load.push(std::thread::spawn(move || {
            let client = client();
            let (mut ok, mut refused, mut other) = (0usize, 0usize, Vec::new());
            start.wait();
            for i in 0.. {
                if stop.load(Ordering::Relaxed) || i > 5_000 {
                    break;
                }
                let body = json!({"random": {"seed": client_no * 100_000 + i}}).to_string();
                match client.post(&url).header("content-type", "application/json").body(body).send() {
                    Ok(r) if r.status() == 200 => {
                        let glb = r.bytes().unwrap();
                        assert_eq!(&glb[..4], b"glTF");
                        ok += 1;
                    }
                    Ok(r) => other.push(r.status().as_u16()),
                    // After SIGTERM: the listener is gone and idle keep-alive connections are closed.
                    Err(_) => {
                        refused += 1;
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
            }
            (ok, refused, other)
        }));
    }
    start.wait();
    std::thread::sleep(Duration::from_millis(500));

    // 8 requests in flight: their bodies are half sent.
    let bodies: Vec<String> = (0..8)
        .map(|i| json!({"features": {"nose": {"caricature": 1.0 + 0.1 * i as f64}}, "random": {"seed": i}}).to_string())
        .collect();
    let held: Vec<TcpStream> = bodies.iter().enumerate().map(|(i, b)| start_slow_request(&server.addr, b, i)).collect();
    std::thread::sleep(Duration::from_millis(200));

    let signalled = Instant::now();
    signal(&server.pid(), "TERM");
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        server.wait_exit(Duration::ZERO).is_none(),
        "the server exited with requests in flight:\n{}",
        server.logs()
    );

    // The listener is closed at once: a new connection is refused (or reset before any answer).
    match TcpStream::connect(&server.addr) {
        Err(e) => assert_eq!(e.kind(), ErrorKind::ConnectionRefused, "{e}"),
        Ok(mut s) => {
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let _ = s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n");
            let mut buf = Vec::new();
            let _ = s.read_to_end(&mut buf);
            panic!("a new connection was accepted after SIGTERM: {:?}", String::from_utf8_lossy(&buf));
        }
    }
    stop.store(true, Ordering::Relaxed);

    // The held requests finish normally.
    let mut seeds = Vec::new();
    for (stream, body) in held.into_iter().zip(&bodies) {
        let (status, glb) = finish_slow_request(stream, body);
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&glb));
        seeds.push(provenance(&glb)["request"]["random"]["seed"].clone());
    }
    assert_eq!(seeds, (0..8).map(|i| json!(i)).collect::<Vec<_>>());

    let (mut ok, mut refused) = (0, 0);
    for t in load {
        let (o, r, other) = t.join().unwrap();
        assert!(other.is_empty(), "a load client got statuses other than 200: {other:?}");
        ok += o;
        refused += r;
    }
    assert!(ok >= 8, "only {ok} requests served under load");

    let exit = server.wait_exit(Duration::from_secs(20)).expect("no exit within 20 s of the last request");
    let took = signalled.elapsed();
    assert_eq!(exit.code(), Some(0), "{}", server.logs());
    std::thread::sleep(Duration::from_millis(100));
    let logs = server.logs();
    assert!(logs.contains("SIGTERM") && logs.contains("stopped"), "{logs}");
    assert!(!logs.contains("panic"), "{logs}");
    eprintln!("SIGTERM under load: {ok} served, {refused} refused after the signal, 8/8 held requests 200, exit 0 after {took:?}");
}

// ---------------------------------------------------------------------------------------
// The bundle replaced by rename while serving

#[test]
fn a_bundle_renamed_over_the_served_file_does_not_change_the_running_process() {
    let dir = tempfile::tempdir().unwrap();
    let served = dir.path().join("served.facesynth");
    std::fs::copy(bundle(), &served).unwrap();
    let mut server = Server::start(&served, &[]);
    let old_id = server.get_json("/readyz")["bundle"].as_str().unwrap().to_string();
    let model_etag = client().get(server.url("/v1/model")).send().unwrap().headers()["etag"].clone();

    let requests = [
        json!({}),
        json!({"random": {"seed": 11}}),
        json!({"features": {"nose": {"caricature": 1.5}}, "output": {"level": 1}}),
    ];
    let before: Vec<_> = requests.iter().map(|r| server.synthesize(r)).collect();
    for ((status, _, glb), r) in before.iter().zip(&requests) {
        assert_eq!(*status, 200, "{r}");
        assert_eq!(provenance(glb)["bundle"], old_id.as_str());
    }

    // A new bundle written next to it and renamed over it, as a deployment would.
    let tmp = dir.path().join(".served.facesynth.tmp");
    std::fs::copy(other_bundle(), &tmp).unwrap();
    std::fs::rename(&tmp, &served).unwrap();
    std::thread::sleep(Duration::from_millis(200));

    let after: Vec<_> = requests.iter().map(|r| server.synthesize(r)).collect();
    for ((b, a), r) in before.iter().zip(&after).zip(&requests) {
        assert_eq!(a.0, 200, "{r}");
        assert_eq!(a.1, b.1, "the ETag of {r} changed");
        assert!(a.2 == b.2, "the body of {r} changed after the rename");
    }
    // A request it has not seen before is also made from the old bundle.
    let (status, _, glb) = server.synthesize(&json!({"random": {"seed": 12}}));
    assert_eq!(status, 200);
    assert_eq!(provenance(&glb)["bundle"], old_id.as_str());
    assert_eq!(server.get_json("/readyz")["bundle"], old_id.as_str());
    assert_eq!(client().get(server.url("/v1/model")).send().unwrap().headers()["etag"], model_etag);
    assert!(server.wait_exit(Duration::ZERO).is_none(), "the server stopped:\n{}", server.logs());

    // A process started now serves the new bundle, with a new id and new ETags.
    let fresh = Server::start(&served, &[]);
    let new_id = fresh.get_json("/readyz")["bundle"].as_str().unwrap().to_string();
    assert_ne!(new_id, old_id);
    let (status, etag, glb) = fresh.synthesize(&requests[1]);
    assert_eq!(status, 200);
    assert_ne!(etag, before[1].1);
    assert_eq!(provenance(&glb)["bundle"], new_id.as_str());
    // And the old process still answers with the old one.
    assert_eq!(server.synthesize(&requests[1]).2, before[1].2);

    signal(&server.pid(), "TERM");
    assert_eq!(server.wait_exit(Duration::from_secs(20)).and_then(|s| s.code()), Some(0), "{}", server.logs());
}

// ---------------------------------------------------------------------------------------
// Bad bundles at start

#[test]
fn a_truncated_bundle_at_start_is_a_clear_error_and_a_non_zero_exit_within_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(bundle()).unwrap();
    let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let total = bytes.len().to_string();
    // (cut, expected size named in the message)
    let cuts = [
        (bytes.len() - 1, total.as_str()),
        (bytes.len() / 2, total.as_str()),
        (header_end, total.as_str()),
        (header_end / 2, ""),
        (5, "8"),
    ];
    for (at, expected) in cuts {
        let cut = dir.path().join(format!("cut-{at}.facesynth"));
        std::fs::write(&cut, &bytes[..at]).unwrap();
        let ended = run_to_failure(
            &["--bundle", cut.to_str().unwrap(), "--addr", "127.0.0.1:0"],
            &[],
            Path::new(ROOT),
            Duration::from_secs(20),
        );
        assert!(!ended.status.success(), "cut at {at}: {:?}", ended.status);
        assert!(ended.after < Duration::from_secs(5), "cut at {at}: took {:?}", ended.after);
        assert!(
            ended.log.contains(&format!("cut-{at}.facesynth")),
            "cut at {at}: the file is not named:\n{}",
            ended.log
        );
        assert!(ended.log.contains("is truncated"), "cut at {at}:\n{}", ended.log);
        assert!(ended.log.contains(&format!("it is {at} bytes")), "cut at {at}:\n{}", ended.log);
        if !expected.is_empty() {
            assert!(ended.log.contains(&format!("declares {expected}")), "cut at {at}:\n{}", ended.log);
        }
        assert!(!ended.log.contains("panic"), "cut at {at}:\n{}", ended.log);
    }
    // An empty file is named as such.
    let empty = dir.path().join("empty.facesynth");
    std::fs::write(&empty, b"").unwrap();
    let ended = run_to_failure(
        &["--bundle", empty.to_str().unwrap(), "--addr", "127.0.0.1:0"],
        &[],
        Path::new(ROOT),
        Duration::from_secs(20),
    );
    assert!(!ended.status.success());
    assert!(ended.log.contains("empty.facesynth") && ended.log.contains("empty"), "{}", ended.log);
}

#[test]
fn a_missing_bundle_is_a_clear_error_and_nothing_is_built() {
    // Run in an empty folder: were the default bundle built, models/ would appear here.
    let cwd = tempfile::tempdir().unwrap();
    let missing = cwd.path().join("nowhere").join("missing.facesynth");
    let flag = ["--bundle", missing.to_str().unwrap(), "--addr", "127.0.0.1:0"];
    let env_only = ["--addr", "127.0.0.1:0"];
    for (args, env) in [(&flag[..], vec![]), (&env_only[..], vec![("FACESYNTH_BUNDLE", missing.to_str().unwrap())])] {
        let ended = run_to_failure(args, &env, cwd.path(), Duration::from_secs(20));
        assert!(!ended.status.success(), "{:?}", ended.status);
        assert!(ended.after < Duration::from_secs(5), "took {:?}", ended.after);
        assert!(ended.log.contains("missing.facesynth"), "the path is not named:\n{}", ended.log);
        assert!(ended.log.contains("No such file"), "{}", ended.log);
        assert!(!ended.log.to_lowercase().contains("building"), "a build was attempted:\n{}", ended.log);
        assert!(!ended.log.contains("panic"), "{}", ended.log);
        let left: Vec<_> = std::fs::read_dir(cwd.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "serve wrote {left:?} into its working folder");
    }
}
