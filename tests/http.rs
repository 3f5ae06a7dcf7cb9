//! The HTTP service over real TCP: `facesynth serve` started as a process on an ephemeral
//! port (one per test, each with its own settings) on a small bundle built once by the
//! CLI, checked against openapi.yaml and the issue's cases.
//!
//! Needs `python3` with PyYAML and jsonschema (openapi.yaml → JSON, schema validation,
//! `openapi_spec_validator` when present) and `node` (the Khronos glTF-Validator in
//! tools/gltf-validator, installed with `npm ci` when missing).

mod common;
use common::{client, collect_stderr, finish_slow_request, start_slow_request, wait_for_exit};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Barrier, Mutex, OnceLock};
use std::time::{Duration, Instant};

use facesynth::synth::Model;
use reqwest::blocking::Response;
use reqwest::StatusCode;
use serde_json::{json, Value};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const EXE: &str = env!("CARGO_BIN_EXE_facesynth");

// ---------------------------------------------------------------------------------------
// Fixtures

/// The small bundle: 24 subjects, seed 5, built once per test run (or
/// `FACESYNTH_TEST_BUNDLE` to reuse one while iterating).
fn bundle() -> &'static Path {
    static BUNDLE: OnceLock<PathBuf> = OnceLock::new();
    BUNDLE.get_or_init(|| {
        if let Some(path) = std::env::var_os("FACESYNTH_TEST_BUNDLE") {
            return PathBuf::from(path);
        }
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("http-tests");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("small.facesynth");
        let out = Command::new(EXE)
            .current_dir(ROOT)
            .args(["build", "--count", "24", "--seed", "5", "--out", path.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(out.status.success(), "facesynth build: {}", String::from_utf8_lossy(&out.stderr));
        path
    })
}

fn model() -> &'static Model {
    static MODEL: OnceLock<Model> = OnceLock::new();
    MODEL.get_or_init(|| Model::open(bundle()).unwrap())
}

const SERVICE_VARS: [&str; 11] = [
    "FACESYNTH_BUNDLE",
    "FACESYNTH_ADDR",
    "FACESYNTH_MAX_CONCURRENCY",
    "FACESYNTH_WORKERS",
    "FACESYNTH_REQUEST_TIMEOUT_MS",
    "FACESYNTH_HEADER_READ_TIMEOUT_MS",
    "FACESYNTH_SHUTDOWN_DELAY_MS",
    "FACESYNTH_API_KEYS_FILE",
    "FACESYNTH_CORS_ORIGINS",
    "FACESYNTH_LOG",
    "RUST_LOG",
];

/// A `facesynth serve` process; killed when dropped.
struct Server {
    child: Child,
    base: String,
    log: Arc<Mutex<Vec<String>>>,
}

impl Server {
    /// Starts a server on `bundle` with these environment variables and waits for /readyz.
    fn start(env: &[(&str, &str)]) -> Server {
        let server = Server::spawn(bundle(), env).unwrap_or_else(|(status, log)| {
            panic!("the server exited ({status:?}) before listening:\n{}", log.join("\n"))
        });
        server.wait_ready();
        server
    }

    /// Spawns a server; `Err((exit status, log))` when it stops before listening.
    #[allow(clippy::type_complexity)]
    fn spawn(bundle: &Path, env: &[(&str, &str)]) -> Result<Server, (Option<ExitStatus>, Vec<String>)> {
        let mut cmd = Command::new(EXE);
        cmd.current_dir(ROOT)
            .args(["serve", "--bundle", bundle.to_str().unwrap(), "--addr", "127.0.0.1:0"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        for var in SERVICE_VARS {
            cmd.env_remove(var);
        }
        cmd.env("RUST_LOG", "info");
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = mpsc::channel();
        collect_stderr(&mut child, log.clone(), tx);
        match rx.recv_timeout(Duration::from_secs(60)) {
            Ok(addr) => Ok(Server { child, base: format!("http://{addr}"), log }),
            Err(_) => {
                let status = wait_for_exit(&mut child, Duration::from_secs(5));
                if status.is_none() {
                    let _ = child.kill();
                }
                std::thread::sleep(Duration::from_millis(100));
                let lines = log.lock().unwrap().clone();
                Err((status, lines))
            }
        }
    }

    fn wait_ready(&self) {
        let started = Instant::now();
        let client = client();
        loop {
            if let Ok(r) = client.get(self.url("/readyz")).send() {
                if r.status() == StatusCode::OK {
                    return;
                }
            }
            assert!(started.elapsed() < Duration::from_secs(60), "not ready after 60 s:\n{}", self.logs().join("\n"));
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    fn addr(&self) -> String {
        self.base.trim_start_matches("http://").to_string()
    }

    fn logs(&self) -> Vec<String> {
        self.log.lock().unwrap().clone()
    }

    fn signal(&self, name: &str) {
        let ok = Command::new("kill").args([&format!("-{name}"), &self.child.id().to_string()]).status().unwrap();
        assert!(ok.success());
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        wait_for_exit(&mut self.child, timeout)
    }

    fn post(&self, path: &str, body: &Value) -> Response {
        client().post(self.url(path)).header("content-type", "application/json").body(body.to_string()).send().unwrap()
    }

    fn synthesize(&self, body: &Value) -> Vec<u8> {
        let r = self.post("/v1/synthesize", body);
        assert_eq!(r.status(), 200, "{body}: {}", r.text().unwrap_or_default());
        r.bytes().unwrap().to_vec()
    }

    fn get(&self, path: &str) -> Response {
        client().get(self.url(path)).send().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn essence(r: &Response) -> String {
    r.headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .map(|v| v.split(';').next().unwrap_or("").trim().to_ascii_lowercase())
        .unwrap_or_default()
}

fn header(r: &Response, name: &str) -> Option<String> {
    r.headers().get(name).and_then(|v| v.to_str().ok()).map(str::to_string)
}

/// A problem+json response: its status and body.
fn problem(r: Response) -> (u16, Value) {
    let status = r.status().as_u16();
    assert_eq!(essence(&r), "application/problem+json", "status {status}");
    let body: Value = r.json().unwrap();
    assert_eq!(body["status"], status);
    assert!(body["type"].as_str().unwrap().starts_with("https://facesynth.invalid/problems/"), "{body}");
    assert!(body["title"].is_string() && body["detail"].is_string(), "{body}");
    (status, body)
}

fn problem_type(body: &Value) -> &str {
    body["type"].as_str().unwrap().rsplit('/').next().unwrap()
}

// ---------------------------------------------------------------------------------------
// GLB

struct Glb {
    json: Value,
    bin: Vec<u8>,
}

impl Glb {
    fn parse(bytes: &[u8]) -> Glb {
        let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap()) as usize;
        assert_eq!(&bytes[..4], b"glTF");
        assert_eq!(u32_at(4), 2);
        assert_eq!(u32_at(8), bytes.len());
        let json_len = u32_at(12);
        assert_eq!(&bytes[16..20], b"JSON");
        let json: Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
        let bin_at = 20 + json_len;
        let bin_len = u32_at(bin_at);
        assert_eq!(&bytes[bin_at + 4..bin_at + 8], b"BIN\0");
        Glb { json, bin: bytes[bin_at + 8..bin_at + 8 + bin_len].to_vec() }
    }

    fn view(&self, index: usize) -> &[u8] {
        let v = &self.json["bufferViews"][index];
        let start = v["byteOffset"].as_u64().unwrap_or(0) as usize;
        &self.bin[start..start + v["byteLength"].as_u64().unwrap() as usize]
    }

    fn primitive(&self) -> &Value {
        &self.json["meshes"][0]["primitives"][0]
    }

    fn accessor(&self, index: &Value) -> &Value {
        &self.json["accessors"][index.as_u64().unwrap() as usize]
    }

    /// POSITION in millimetres.
    fn positions_mm(&self) -> Vec<[f32; 3]> {
        let a = self.accessor(&self.primitive()["attributes"]["POSITION"]);
        let data =
            &self.view(a["bufferView"].as_u64().unwrap() as usize)[a["byteOffset"].as_u64().unwrap_or(0) as usize..];
        (0..a["count"].as_u64().unwrap() as usize)
            .map(|i| {
                let f = |k: usize| f32::from_le_bytes(data[i * 12 + k * 4..i * 12 + k * 4 + 4].try_into().unwrap());
                [f(0) * 1000.0, f(1) * 1000.0, f(2) * 1000.0]
            })
            .collect()
    }

    fn triangle_count(&self) -> usize {
        self.accessor(&self.primitive()["indices"])["count"].as_u64().unwrap() as usize / 3
    }

    fn image(&self) -> (String, image::DynamicImage) {
        let img = &self.json["images"][0];
        let bytes = self.view(img["bufferView"].as_u64().unwrap() as usize);
        (img["mimeType"].as_str().unwrap().to_string(), image::load_from_memory(bytes).unwrap())
    }

    fn provenance(&self) -> &Value {
        &self.json["asset"]["extras"]["facesynth"]
    }
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum::<f64>().sqrt()
}

/// Runs the Khronos glTF-Validator over files; panics with its report on any error.
fn validate_glb(files: &[PathBuf]) {
    let tool = Path::new(ROOT).join("tools/gltf-validator");
    static INSTALL: OnceLock<()> = OnceLock::new();
    INSTALL.get_or_init(|| {
        if !tool.join("node_modules/gltf-validator").exists() {
            let out = Command::new("npm")
                .args(["ci", "--no-audit", "--no-fund", "--prefix", tool.to_str().unwrap()])
                .output()
                .expect("npm (Node.js) is needed to install the glTF-Validator");
            assert!(out.status.success(), "npm ci: {}", String::from_utf8_lossy(&out.stderr));
        }
    });
    let out = Command::new("node").arg(tool.join("validate.mjs")).args(files).output().unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "glTF-Validator:\n{report}{}", String::from_utf8_lossy(&out.stderr));
}

// ---------------------------------------------------------------------------------------
// openapi.yaml

fn python(script: &str, args: &[&str], stdin: &[u8]) -> Vec<u8> {
    let mut child = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 (with PyYAML and jsonschema) is needed to read and check openapi.yaml");
    child.stdin.take().unwrap().write_all(stdin).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "python3: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

fn spec() -> &'static Value {
    static SPEC: OnceLock<Value> = OnceLock::new();
    SPEC.get_or_init(|| {
        let json = python(
            "import json, sys, yaml; json.dump(yaml.safe_load(open(sys.argv[1], encoding='utf-8')), sys.stdout)",
            &[&format!("{ROOT}/openapi.yaml")],
            b"",
        );
        serde_json::from_slice(&json).unwrap()
    })
}

const VALIDATE: &str = r#"
import json, sys
from jsonschema import Draft202012Validator
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012
data = json.load(sys.stdin)
registry = Registry().with_resource("urn:openapi", Resource.from_contents(data["spec"], default_specification=DRAFT202012))
out = []
for item in data["items"]:
    v = Draft202012Validator({"$ref": "urn:openapi#" + item["pointer"]}, registry=registry)
    errors = sorted(v.iter_errors(item["instance"]), key=lambda e: list(e.absolute_path))
    out.append(["/" + "/".join(map(str, e.absolute_path)) + ": " + e.message for e in errors[:5]])
json.dump(out, sys.stdout)
"#;

/// Validates instances against schemas of the spec (by JSON pointer); panics listing
/// every failure.
fn validate_json(items: &[(String, Value, String)]) {
    if items.is_empty() {
        return;
    }
    let payload = json!({
        "spec": spec(),
        "items": items.iter().map(|(p, v, _)| json!({"pointer": uri_fragment(p), "instance": v})).collect::<Vec<_>>(),
    });
    let out: Vec<Vec<String>> = serde_json::from_slice(&python(VALIDATE, &[], payload.to_string().as_bytes())).unwrap();
    let failures: Vec<String> = items
        .iter()
        .zip(out)
        .filter(|(_, e)| !e.is_empty())
        .map(|((pointer, _, what), errors)| format!("{what} against {pointer}:\n    {}", errors.join("\n    ")))
        .collect();
    assert!(failures.is_empty(), "schema violations:\n{}", failures.join("\n"));
}

fn uri_fragment(pointer: &str) -> String {
    pointer.replace('%', "%25").replace('{', "%7B").replace('}', "%7D").replace(' ', "%20")
}

fn token(s: &str) -> String {
    s.replace('~', "~0").replace('/', "~1")
}

/// Follows a `$ref` within the spec: (pointer, value).
fn deref(pointer: String, value: &Value) -> (String, &Value) {
    match value.get("$ref").and_then(Value::as_str) {
        Some(r) => {
            let p = r.trim_start_matches('#').to_string();
            let v = spec().pointer(&p).unwrap_or_else(|| panic!("dangling $ref {r}"));
            deref(p, v)
        }
        None => (pointer, value),
    }
}

/// An operation's responses: status → (pointer, response object).
fn responses(path: &str, method: &str) -> BTreeMap<String, (String, &'static Value)> {
    let base = format!("/paths/{}/{method}/responses", token(path));
    spec()
        .pointer(&base)
        .unwrap()
        .as_object()
        .unwrap()
        .iter()
        .map(|(status, r)| (status.clone(), deref(format!("{base}/{}", token(status)), r)))
        .collect()
}

/// The status whose response has an example named `name`, with that example's value
/// (200 when none has).
fn expected_for(path: &str, method: &str, name: &str) -> (u16, Option<Value>) {
    let mut found = Vec::new();
    for (status, (_, response)) in responses(path, method) {
        for media in response["content"].as_object().into_iter().flat_map(|c| c.values()) {
            if let Some(example) = media["examples"].get(name) {
                found.push((status.parse().unwrap(), Some(deref(String::new(), example).1["value"].clone())));
            }
        }
    }
    assert!(found.len() <= 1, "{method} {path}: example {name} has more than one response");
    // A request example that no response example names is answered 200.
    found.pop().unwrap_or((200, None))
}

/// Checks one response against the operation's documentation; returns the schema checks
/// to run on its JSON body.
fn check_documented(
    path: &str,
    method: &str,
    what: &str,
    r: Response,
    expected: Option<(u16, Option<Value>)>,
) -> Vec<(String, Value, String)> {
    let status = r.status().as_u16();
    let docs = responses(path, method);
    let (pointer, response) =
        docs.get(&status.to_string()).unwrap_or_else(|| panic!("{what}: status {status} is not documented"));
    assert!(header(&r, "x-request-id").is_some(), "{what}: no X-Request-Id");
    if let Some((want, _)) = &expected {
        assert_eq!(status, *want, "{what}: {}", r.text().unwrap_or_default());
        return check_body(pointer, response, what, r, expected.and_then(|e| e.1));
    }
    check_body(pointer, response, what, r, None)
}

fn check_body(
    pointer: &str,
    response: &Value,
    what: &str,
    r: Response,
    example: Option<Value>,
) -> Vec<(String, Value, String)> {
    let content = essence(&r);
    let Some(media) = response.get("content").and_then(Value::as_object) else {
        assert!(r.bytes().unwrap().is_empty(), "{what}: a body where none is documented");
        return Vec::new();
    };
    assert!(media.contains_key(&content), "{what}: content type {content} is not one of {:?}", media.keys());
    if !content.ends_with("json") {
        assert!(!r.bytes().unwrap().is_empty(), "{what}: empty body");
        return Vec::new();
    }
    let body: Value = r.json().unwrap_or_else(|e| panic!("{what}: body is not JSON: {e}"));
    if let (Some(example), true) = (example, content == "application/problem+json") {
        for key in ["type", "status", "pointer"] {
            assert_eq!(body.get(key), example.get(key), "{what}: `{key}` differs from the documented example: {body}");
        }
    }
    vec![(format!("{pointer}/content/{}/schema", token(&content)), body, what.to_string())]
}

#[test]
fn the_spec_is_valid_openapi_and_served_verbatim() {
    let have_validator = Command::new("python3")
        .args(["-c", "import openapi_spec_validator"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if have_validator {
        let out = Command::new("python3")
            .args(["-m", "openapi_spec_validator", &format!("{ROOT}/openapi.yaml")])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    } else {
        eprintln!("openapi_spec_validator is not installed: the spec's structure is not checked");
    }
    assert_eq!(spec()["openapi"], "3.1.0");
    let server = Server::start(&[]);
    let r = server.get("/openapi.yaml");
    assert_eq!(essence(&r), "application/yaml");
    assert_eq!(r.text().unwrap(), std::fs::read_to_string(format!("{ROOT}/openapi.yaml")).unwrap());
}

/// Every documented example (and the examples' schemas) against the running server.
#[test]
fn the_server_keeps_the_contract_of_openapi_yaml() {
    let server = Server::start(&[]);
    let mut checks = Vec::new();
    let paths = spec()["paths"].as_object().unwrap();
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            let m = method.to_uppercase();
            let request_examples = op.pointer("/requestBody/content/application~1json/examples");
            let param_examples: Vec<(&String, &Value)> = op["parameters"]
                .as_array()
                .into_iter()
                .flatten()
                .filter(|p| p["in"] == "path")
                .flat_map(|p| p["examples"].as_object().into_iter().flatten())
                .collect();
            if let Some(examples) = request_examples {
                let schema = format!("/paths/{}/{method}/requestBody/content/application~1json/schema", token(path));
                for (name, example) in examples.as_object().unwrap() {
                    let what = format!("{m} {path} example {name}");
                    let expected = expected_for(path, method, name);
                    let body = match (example.get("value"), example.get("x-raw-body")) {
                        (Some(v), _) => {
                            if expected.0 < 300 {
                                checks.push((schema.clone(), v.clone(), format!("{what} (request)")));
                            }
                            v.to_string()
                        }
                        (None, Some(raw)) => raw.as_str().unwrap().to_string(),
                        _ => panic!("{what}: neither value nor x-raw-body"),
                    };
                    let r = client()
                        .request(m.parse().unwrap(), server.url(path))
                        .header("content-type", "application/json")
                        .body(body)
                        .send()
                        .unwrap();
                    if expected.0 == 200 && path.starts_with("/v1/") && m == "POST" {
                        assert_eq!(header(&r, "cache-control").as_deref(), Some(facesynth::http::IMMUTABLE), "{what}");
                        let etag = header(&r, "etag").unwrap();
                        assert!(etag.len() == 66 && etag.starts_with('"'), "{what}: ETag {etag}");
                        let disposition = header(&r, "content-disposition").unwrap();
                        assert_eq!(disposition, format!("inline; filename=\"face-{}.glb\"", &etag[1..13]));
                    }
                    checks.extend(check_documented(path, method, &what, r, Some(expected)));
                }
            } else if !param_examples.is_empty() {
                for (name, example) in param_examples {
                    let value = example["value"].as_str().unwrap();
                    let concrete = path.replace("{id}", value);
                    let what = format!("{m} {concrete} example {name}");
                    let expected = expected_for(path, method, name);
                    let r = client().request(m.parse().unwrap(), server.url(&concrete)).send().unwrap();
                    checks.extend(check_documented(path, method, &what, r, Some(expected)));
                }
            } else {
                let what = format!("{m} {path}");
                let r = client().request(m.parse().unwrap(), server.url(path)).send().unwrap();
                assert_eq!(r.status(), 200, "{what}");
                checks.extend(check_documented(path, method, &what, r, None));
            }
            // Documented response examples are instances of their schemas.
            for (status, (pointer, response)) in responses(path, method) {
                for (ct, media) in response["content"].as_object().into_iter().flatten() {
                    let schema = format!("{pointer}/content/{}/schema", token(ct));
                    if let Some(e) = media.get("example") {
                        checks.push((schema.clone(), e.clone(), format!("{m} {path} {status} example")));
                    }
                    for (name, e) in media["examples"].as_object().into_iter().flatten() {
                        checks.push((
                            schema.clone(),
                            e["value"].clone(),
                            format!("{m} {path} {status} example {name}"),
                        ));
                    }
                }
            }
        }
    }
    // Routes and methods the spec does not have answer with documented problems.
    let problem_schema = "/components/schemas/Problem".to_string();
    for (method, path, status) in
        [("GET", "/v2/synthesize", 404), ("GET", "/v1/synthesize", 405), ("DELETE", "/v1/model", 405)]
    {
        let r = client().request(method.parse().unwrap(), server.url(path)).send().unwrap();
        assert_eq!(r.status(), status, "{method} {path}");
        if status == 405 {
            assert!(header(&r, "allow").is_some(), "{method} {path}: no Allow");
        }
        let (_, body) = problem(r);
        checks.push((problem_schema.clone(), body, format!("{method} {path}")));
    }
    let r = client().get(server.url("/v1/model")).send().unwrap();
    let etag = header(&r, "etag").unwrap();
    let r = client().get(server.url("/v1/model")).header("if-none-match", &etag).send().unwrap();
    checks.extend(check_documented("/v1/model", "get", "GET /v1/model revalidated", r, Some((304, None))));
    validate_json(&checks);
}

/// A web page fetches `/v1/model` (64 kB of JSON on the default model) on every load; a
/// client that takes gzip gets it in about a quarter of that, under its own ETag, and one
/// that does not, as before.
#[test]
fn the_model_description_is_gzipped_for_clients_that_take_it() {
    let server = Server::start(&[]);
    let plain = client().get(server.url("/v1/model")).send().unwrap();
    assert_eq!(header(&plain, "content-encoding"), None);
    assert_eq!(header(&plain, "vary").as_deref(), Some("accept-encoding"));
    let plain_tag = header(&plain, "etag").unwrap();
    let plain = plain.bytes().unwrap();
    let coded = client().get(server.url("/v1/model")).header("accept-encoding", "br, gzip;q=0.8").send().unwrap();
    assert_eq!(coded.status(), 200);
    assert_eq!(header(&coded, "content-encoding").as_deref(), Some("gzip"));
    assert_eq!(header(&coded, "vary").as_deref(), Some("accept-encoding"));
    assert_eq!(header(&coded, "content-type").as_deref(), Some("application/json"));
    let coded_tag = header(&coded, "etag").unwrap();
    assert_ne!(coded_tag, plain_tag, "two representations, one tag");
    let coded = coded.bytes().unwrap();
    assert!(coded.len() * 2 < plain.len(), "{} of {} bytes", coded.len(), plain.len());
    let mut decoded = Vec::new();
    flate2::read::GzDecoder::new(&coded[..]).read_to_end(&mut decoded).unwrap();
    assert_eq!(decoded, plain);
    // Each tag revalidates its own representation.
    let again = client()
        .get(server.url("/v1/model"))
        .header("accept-encoding", "gzip")
        .header("if-none-match", &coded_tag)
        .send()
        .unwrap();
    assert_eq!(again.status(), 304);
    assert_eq!(header(&again, "vary").as_deref(), Some("accept-encoding"));
    let other = client().get(server.url("/v1/model")).header("if-none-match", &coded_tag).send().unwrap();
    assert_eq!(other.status(), 200, "the gzip tag does not validate the plain body");
    // gzip refused by its q-value: the plain body.
    let refused = client().get(server.url("/v1/model")).header("accept-encoding", "gzip;q=0, br").send().unwrap();
    assert_eq!(header(&refused, "content-encoding"), None);
    assert_eq!(refused.bytes().unwrap(), plain);
}

// ---------------------------------------------------------------------------------------
// Synthesis

#[test]
fn the_average_head_at_each_level_matches_the_model_and_validates() {
    let server = Server::start(&[]);
    let description: Value = server.get("/v1/model").json().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for level in 0..=2u64 {
        let bytes = server.synthesize(&json!({"output": {"level": level}}));
        let glb = Glb::parse(&bytes);
        let info = &description["levels"][level as usize];
        assert_eq!(info["level"], level);
        let vertices = info["vertices"].as_u64().unwrap() as usize;
        let positions = glb.positions_mm();
        // The seam duplicates follow the level's own vertices.
        assert!(positions.len() >= vertices && positions.len() < vertices + vertices / 5, "level {level}");
        assert_eq!(glb.triangle_count() as u64, info["triangles"].as_u64().unwrap(), "level {level}");
        let (mime, image) = glb.image();
        assert_eq!(mime, "image/png");
        assert_eq!((image.width(), image.height()), (800, 505));
        assert_eq!(glb.provenance()["bundle"], description["bundle"]);
        assert_eq!(glb.json["asset"]["generator"], facesynth::http::GENERATOR);
        let file = dir.path().join(format!("average-{level}.glb"));
        std::fs::write(&file, &bytes).unwrap();
        files.push(file);
    }
    let jpeg = server.synthesize(&json!({"output": {"level": 1, "texture": {"format": "jpeg", "quality": 70}}}));
    let (mime, image) = Glb::parse(&jpeg).image();
    assert_eq!((mime.as_str(), image.width(), image.height()), ("image/jpeg", 800, 505));
    let file = dir.path().join("jpeg.glb");
    std::fs::write(&file, &jpeg).unwrap();
    files.push(file);
    let transfer = server.post(
        "/v1/transfer",
        &json!({"source": {"base": "S012"}, "features": [{"feature": "nose", "from": {"example": "S003"}, "mode": "exact"}]}),
    );
    assert_eq!(transfer.status(), 200);
    let file = dir.path().join("transfer.glb");
    std::fs::write(&file, transfer.bytes().unwrap()).unwrap();
    files.push(file);
    validate_glb(&files);
}

fn measurement_stats(description: &Value, id: &str) -> Value {
    description["features"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| f["measurements"].as_array().unwrap())
        .find(|m| m["id"] == id)
        .unwrap()
        .clone()
}

#[test]
fn a_nose_one_sd_wider_is_measured_so_and_the_eyes_keep_their_measurements() {
    let server = Server::start(&[]);
    let model = model();
    let stats = measurement_stats(model.description(), "nose_width");
    let (mean, sd) = (stats["mean"].as_f64().unwrap(), stats["sd"].as_f64().unwrap());
    let range = stats["max"].as_f64().unwrap() - stats["min"].as_f64().unwrap();
    let target = mean + sd;
    let wide = Glb::parse(&server.synthesize(&json!({"features": {"nose": {"measurements": {"nose_width": target}}}})));
    let average = Glb::parse(&server.synthesize(&json!({})));
    let n = model.level(2).vertex_count;
    let measured = model.measure_positions(&wide.positions_mm()[..n]).unwrap();
    let j = facesynth::anthropometry::MEASUREMENTS.iter().position(|m| m.id == "nose_width").unwrap();
    assert!(
        (measured[j] - target).abs() <= 0.05 * range,
        "nose width {:.2} mm for a target of {target:.2} (range {range:.2})",
        measured[j]
    );
    let (a, b) = (average.positions_mm(), wide.positions_mm());
    // The nose's blend runs on over the eyes' border (their inner corners are ~4 mm from
    // the nose), landmarks included, but no farther than its zone, so the eyes'
    // measurements are kept by the correction step, the eyes giving way a little: each
    // within a quarter of the SD the nose was moved by (the intercanthal width moved
    // 0.33 SD when the eyes simply followed the blend).
    let eyes = model.region_vertices(2, "eyes").unwrap();
    let zone = model.blend_zone(2, "nose").unwrap();
    assert!(!eyes.is_empty());
    let farthest =
        eyes.iter().filter(|v| !zone.contains(v)).map(|&v| distance(a[v as usize], b[v as usize])).fold(0.0, f64::max);
    assert!(farthest < 0.25, "eye-region vertices outside the nose's blend zone moved up to {farthest:.3} mm");
    let before = model.measure_positions(&a[..n]).unwrap();
    for (k, def) in facesynth::anthropometry::MEASUREMENTS.iter().enumerate() {
        if def.feature.name() == "eyes" {
            let sd = measurement_stats(model.description(), def.id)["sd"].as_f64().unwrap();
            let change = (measured[k] - before[k]).abs() / sd;
            assert!(change < 0.25, "{} changed by {change:.2} SD with the nose's width", def.id);
        }
    }
    let nose = model.region_vertices(2, "nose").unwrap();
    assert!(nose.iter().any(|&v| distance(a[v as usize], b[v as usize]) > 0.1), "the nose did not change");
}

#[test]
fn an_exact_nose_transfer_copies_the_nose_and_moves_only_what_it_reaches() {
    let server = Server::start(&[]);
    let model = model();
    let source = Glb::parse(&server.synthesize(&json!({"base": "S012"}))).positions_mm();
    let target = Glb::parse(&server.synthesize(&json!({"base": "S003"}))).positions_mm();
    let r = server.post(
        "/v1/transfer",
        &json!({"source": {"base": "S012"}, "features": [{"feature": "nose", "from": {"example": "S003"}, "mode": "exact"}]}),
    );
    assert_eq!(r.status(), 200);
    let result = Glb::parse(&r.bytes().unwrap()).positions_mm();
    let nose = model.region_vertices(2, "nose").unwrap();
    let worst = nose.iter().map(|&v| distance(result[v as usize], target[v as usize])).fold(0.0, f64::max);
    assert!(worst <= 0.1, "the nose is {worst:.3} mm from S003's");
    // Nothing moves beyond the nose's blend zone but the neighbours it reaches, which
    // keep their measurements by giving way within their regions and blend zones.
    let zone = model.blend_zone(2, "nose").unwrap();
    let mut touched = vec![false; model.level(2).vertex_count];
    for &v in nose.iter().chain(zone) {
        touched[v as usize] = true;
    }
    // On and on: a neighbour giving way reaches the next (the mouth the chin).
    let mut moving = vec!["nose"];
    while let Some(next) = ["eyes", "mouth", "chin"].into_iter().find(|&g| {
        !moving.contains(&g) && {
            let region = model.region_vertices(2, g).unwrap();
            moving.iter().any(|&f| region.iter().any(|v| model.blend_zone(2, f).unwrap().binary_search(v).is_ok()))
        }
    }) {
        moving.push(next);
        for &v in model.region_vertices(2, next).unwrap().iter().chain(model.blend_zone(2, next).unwrap()) {
            touched[v as usize] = true;
        }
    }
    let moved = (0..touched.len()).filter(|&v| !touched[v] && distance(result[v], source[v]) > 1e-3).count();
    assert_eq!(moved, 0, "vertices beyond the nose's reach moved");
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_another_seed_another_face() {
    let server = Server::start(&[]);
    let r1 = server.post("/v1/synthesize", &json!({"random": {"seed": 7}}));
    let etag1 = header(&r1, "etag").unwrap();
    let a = r1.bytes().unwrap();
    let r2 = server.post("/v1/synthesize", &json!({"random": {"seed": 7}}));
    assert_eq!(header(&r2, "etag").unwrap(), etag1);
    assert!(r2.bytes().unwrap() == a, "the same seed gave different bytes");
    let r3 = server.post("/v1/synthesize", &json!({"random": {"seed": 8}}));
    assert_ne!(header(&r3, "etag").unwrap(), etag1);
    let c = Glb::parse(&r3.bytes().unwrap()).positions_mm();
    let moved = Glb::parse(&a).positions_mm().iter().zip(&c).filter(|(p, q)| distance(**p, **q) > 0.1).count();
    assert!(moved > 100, "another seed gave (nearly) the same face: {moved} vertices moved");
    // Posting the recorded request again gives the same file.
    let glb = Glb::parse(&a);
    let request = &glb.provenance()["request"];
    assert_eq!(glb.provenance()["kind"], "synthesize");
    assert!(server.synthesize(request) == a.to_vec(), "posting the recorded request gave other bytes");
}

// ---------------------------------------------------------------------------------------
// Errors

#[test]
fn every_error_names_its_status_type_and_pointer() {
    let server = Server::start(&[]);
    let big = format!("{{\"base\": \"{}\"}}", "x".repeat(70 * 1024));
    let deep = format!("{}{}", "[".repeat(5000), "]".repeat(5000));
    let nan = r#"{"features": {"nose": {"measurements": {"nose_width": NaN}}}}"#;
    // (route, Content-Type, body, status, problem type, pointer)
    type Case<'a> = (&'a str, Option<&'a str>, String, u16, &'a str, Option<&'a str>);
    let cases: Vec<Case> = vec![
        ("/v1/synthesize", Some("application/json"), "{".into(), 400, "malformed-json", None),
        ("/v1/synthesize", Some("application/json"), "".into(), 400, "malformed-json", None),
        ("/v1/synthesize", Some("application/json"), "{} {}".into(), 400, "malformed-json", None),
        ("/v1/synthesize", Some("application/json"), deep, 422, "invalid-field", Some("")),
        ("/v1/synthesize", Some("application/json"), big, 413, "body-too-large", None),
        ("/v1/synthesize", None, "{}".into(), 415, "unsupported-media-type", None),
        ("/v1/synthesize", Some("text/plain"), "{}".into(), 415, "unsupported-media-type", None),
        ("/v1/synthesize", Some("application/json; charset=latin1"), "{}".into(), 415, "unsupported-media-type", None),
        (
            "/v1/synthesize",
            Some("application/json; charset=utf-8"),
            nan.into(),
            422,
            "out-of-range",
            Some("/features/nose/measurements/nose_width"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"mouth": {"caricature": -Infinity}}}"#.into(),
            422,
            "out-of-range",
            Some("/features/mouth/caricature"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"chin": {"texture": {"chin_skin_dark": Infinity}}}}"#.into(),
            422,
            "out-of-range",
            Some("/features/chin/texture/chin_skin_dark"),
        ),
        ("/v1/synthesize", Some("application/json"), r#"{"bsae": 1}"#.into(), 422, "invalid-field", Some("/bsae")),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"nose": {"measurments": {}}}}"#.into(),
            422,
            "invalid-field",
            Some("/features/nose/measurments"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"output": {"texture": {"format": "gif"}}}"#.into(),
            422,
            "invalid-field",
            Some("/output/texture/format"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"output": {"texture": {"format": "jpeg", "quality": 0}}}"#.into(),
            422,
            "out-of-range",
            Some("/output/texture/quality"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"output": {"level": 300}}"#.into(),
            422,
            "out-of-range",
            Some("/output/level"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"output": {"level": 3}}"#.into(),
            422,
            "out-of-range",
            Some("/output/level"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"output": [1]}"#.into(),
            422,
            "invalid-field",
            Some("/output"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"random": {"seed": -1}}"#.into(),
            422,
            "out-of-range",
            Some("/random/seed"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"random": {}}"#.into(),
            422,
            "invalid-field",
            Some("/random/seed"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"nose": {"measurements": {"nose_width": 36, "nose_width": 37}}}}"#.into(),
            422,
            "invalid-field",
            Some("/features/nose/measurements/nose_width"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"nose": {"measurements": {"nose_width": 36}, "normalized": {"nose_width": 0.8}}}}"#.into(),
            422,
            "invalid-field",
            Some("/features/nose/normalized/nose_width"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"nose": {"measurements": {"nose_width": 1e999}}}}"#.into(),
            422,
            "out-of-range",
            Some("/features/nose/measurements/nose_width"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"nose": {"measurements": {"nose_width": 90}}}}"#.into(),
            422,
            "out-of-range",
            Some("/features/nose/measurements/nose_width"),
        ),
        (
            "/v1/synthesize",
            Some("application/json"),
            r#"{"features": {"ears": {}}}"#.into(),
            422,
            "invalid-field",
            Some("/features/ears"),
        ),
        ("/v1/synthesize", Some("application/json"), r#"{"base": "S999"}"#.into(), 404, "not-found", Some("/base")),
        ("/v1/transfer", Some("application/json"), "{}".into(), 422, "invalid-field", Some("/features")),
        (
            "/v1/transfer",
            Some("application/json"),
            r#"{"features": [{"feature": "nose", "from": {"example": "S999"}}]}"#.into(),
            404,
            "not-found",
            Some("/features/0/from/example"),
        ),
        (
            "/v1/transfer",
            Some("application/json"),
            r#"{"features": [{"feature": "nose", "from": {"example": "S003"}, "mode": "copy"}]}"#.into(),
            422,
            "invalid-field",
            Some("/features/0/mode"),
        ),
        (
            "/v1/transfer",
            Some("application/json"),
            r#"{"source": {"features": {"nose": {"caricature": NaN}}}, "features": []}"#.into(),
            422,
            "out-of-range",
            Some("/source/features/nose/caricature"),
        ),
    ];
    for (path, content_type, body, status, kind, pointer) in cases {
        let mut request = client().post(server.url(path)).body(body.clone());
        if let Some(ct) = content_type {
            request = request.header("content-type", ct);
        }
        let (got, problem) = problem(request.send().unwrap());
        let shown: String = body.chars().take(80).collect();
        assert_eq!(got, status, "{path} {shown}: {problem}");
        assert_eq!(problem_type(&problem), kind, "{path} {shown}: {problem}");
        assert_eq!(problem["pointer"].as_str(), pointer, "{path} {shown}: {problem}");
    }
    // A body refused before it is read leaves the connection unusable, and says so.
    let r = client()
        .post(server.url("/v1/synthesize"))
        .header("content-type", "application/json")
        .body("x".repeat(70 * 1024))
        .send()
        .unwrap();
    assert_eq!((r.status().as_u16(), header(&r, "connection").as_deref()), (413, Some("close")));
    // Contradicting measurements, each within its range: a long mandible half-length
    // with a short mandibular arc.
    let description: Value = server.get("/v1/model").json().unwrap();
    let at = |id: &str, sds: f64| {
        let m = measurement_stats(&description, id);
        m["mean"].as_f64().unwrap() + sds * m["sd"].as_f64().unwrap()
    };
    let (long, short) = (at("mandible_half_length", 3.0), at("mandibular_arc", -3.0));
    let (status, body) = problem(server.post(
        "/v1/synthesize",
        &json!({"features": {"chin": {"measurements": {"mandible_half_length": long, "mandibular_arc": short}}}}),
    ));
    assert_eq!((status, problem_type(&body)), (422, "out-of-range"), "{body}");
    assert!(body["detail"].as_str().unwrap().contains("contradict"), "{body}");
    let (status, body) = problem(server.get("/v1/examples/S999"));
    assert_eq!((status, problem_type(&body)), (404, "not-found"));
    let (status, body) = problem(server.get("/nope"));
    assert_eq!((status, problem_type(&body)), (404, "not-found"));
    let r = server.get("/v1/transfer");
    assert_eq!(header(&r, "allow").as_deref(), Some("POST"));
    let (status, body) = problem(r);
    assert_eq!((status, problem_type(&body)), (405, "method-not-allowed"));
}

/// A small bounded fuzz: mutated requests never get a 5xx (or crash the server).
#[test]
fn mutated_requests_never_get_a_server_error() {
    let server = Server::start(&[]);
    let values = [
        json!(null),
        json!(true),
        json!(-1),
        json!(0),
        json!(1e308),
        json!(-1e308),
        json!(18446744073709551615u64),
        json!(0.5),
        json!(""),
        json!("S001"),
        json!("x".repeat(5000)),
        json!([]),
        json!([1, "a"]),
        json!({}),
        json!({"a": 1}),
    ];
    let templates = [
        json!({"base": "S001", "features": {"nose": {"measurements": {"nose_width": 36.0}, "normalized": {"nose_height": 0.9},
               "texture": {"nose_redness": 0.5}, "caricature": 1.2}}, "random": {"seed": 3, "features": ["eyes"]},
               "output": {"level": 1, "texture": {"format": "jpeg", "quality": 50}}}),
    ];
    let transfer = json!({"source": {"base": "S002"}, "features": [{"feature": "mouth", "from": {"preset": "mouth-2"},
                          "shape": true, "texture": false, "mode": "exact"}], "output": {"level": 0}});
    fn leaves(v: &Value, pointer: String, out: &mut Vec<String>) {
        match v {
            Value::Object(o) => o.iter().for_each(|(k, c)| leaves(c, format!("{pointer}/{k}"), out)),
            Value::Array(a) => a.iter().enumerate().for_each(|(i, c)| leaves(c, format!("{pointer}/{i}"), out)),
            _ => {}
        }
        out.push(pointer);
    }
    let mut sent = 0;
    for (path, template) in [("/v1/synthesize", &templates[0]), ("/v1/transfer", &transfer)] {
        let mut pointers = Vec::new();
        leaves(template, String::new(), &mut pointers);
        for pointer in pointers.iter().filter(|p| !p.is_empty()) {
            for value in &values {
                let mut body = template.clone();
                *body.pointer_mut(pointer).unwrap() = value.clone();
                let r = server.post(path, &body);
                assert!(r.status().as_u16() < 500, "{path} with {pointer} = {value}: {}", r.status());
                sent += 1;
            }
        }
    }
    assert!(sent > 100);
    assert_eq!(server.get("/healthz").status(), 200);
}

// ---------------------------------------------------------------------------------------
// Operations

#[test]
fn etags_are_computed_without_synthesizing_and_304_carries_no_body() {
    let server = Server::start(&[]);
    let r = server.post("/v1/synthesize", &json!({}));
    let etag = header(&r, "etag").unwrap();
    assert!(r.bytes().unwrap().len() > 1000);
    // The same request spelt with its defaults has the same ETag.
    let spelt = json!({"base": "average", "features": {}, "output": {"level": 2, "texture": {"format": "png"}}});
    for body in [json!({}), spelt] {
        let r = client()
            .post(server.url("/v1/synthesize"))
            .header("content-type", "application/json")
            .header("if-none-match", format!("\"other\", {etag}"))
            .body(body.to_string())
            .send()
            .unwrap();
        assert_eq!(r.status(), 304, "{body}");
        assert_eq!(header(&r, "etag").as_deref(), Some(etag.as_str()));
        assert_eq!(header(&r, "cache-control").as_deref(), Some(facesynth::http::IMMUTABLE));
        assert!(r.bytes().unwrap().is_empty());
    }
    let metrics = server.get("/metrics").text().unwrap();
    let count = metrics.lines().find(|l| l.starts_with("synthesis_stage_seconds_count{stage=\"shape\"}")).unwrap();
    assert!(count.ends_with(" 1"), "a 304 ran the synthesis: {count}");
    let other = server.post("/v1/synthesize", &json!({"output": {"level": 1}}));
    assert_ne!(header(&other, "etag").unwrap(), etag);
    let r = client().get(server.url("/v1/examples/S001")).send().unwrap();
    let tag = header(&r, "etag").unwrap();
    assert_eq!(header(&r, "cache-control").as_deref(), Some("no-cache"));
    let r = client().get(server.url("/v1/examples/S001")).header("if-none-match", &tag).send().unwrap();
    assert_eq!(r.status(), 304);
    // The contract revalidates too.
    let r = server.get("/openapi.yaml");
    let tag = header(&r, "etag").unwrap();
    let r = client().get(server.url("/openapi.yaml")).header("if-none-match", &tag).send().unwrap();
    assert_eq!(r.status(), 304);
    // A 304 to HEAD carries no Content-Length: it would have to be the 200's (RFC 9110 §8.6).
    let r = client().head(server.url("/v1/model")).header("if-none-match", "*").send().unwrap();
    assert_eq!(r.status(), 304);
    assert_eq!(header(&r, "content-length"), None);
}

#[test]
fn overload_is_refused_with_retry_after_and_the_server_recovers() {
    let server = Server::start(&[("FACESYNTH_MAX_CONCURRENCY", "2"), ("FACESYNTH_WORKERS", "1")]);
    let url = server.url("/v1/synthesize");
    let barrier = Arc::new(Barrier::new(40));
    let threads: Vec<_> = (0..40)
        .map(|i| {
            let (url, barrier) = (url.clone(), barrier.clone());
            std::thread::spawn(move || {
                let client = client();
                // Every fourth asks for an example there is none of: never servable, so
                // it is answered 404 whatever the load, not 503.
                let body = if i % 4 == 3 { json!({"base": "S999"}) } else { json!({"random": {"seed": i}}) };
                let body = body.to_string();
                barrier.wait();
                let r = client.post(&url).header("content-type", "application/json").body(body).send().unwrap();
                let status = r.status().as_u16();
                let retry = header(&r, "retry-after");
                let kind = if status == 503 { Some(problem_type(&problem(r).1).to_string()) } else { None };
                (status, retry, kind)
            })
        })
        .collect();
    let results: Vec<_> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    let (hopeless, results): (Vec<_>, Vec<_>) = results.into_iter().enumerate().partition(|(i, _)| i % 4 == 3);
    let results: Vec<_> = results.into_iter().map(|(_, r)| r).collect();
    assert!(hopeless.iter().all(|(_, r)| r.0 == 404), "unknown examples under load: {hopeless:?}");
    let ok = results.iter().filter(|r| r.0 == 200).count();
    let refused: Vec<_> = results.iter().filter(|r| r.0 == 503).collect();
    assert_eq!(ok + refused.len(), 30, "other statuses: {results:?}");
    assert!(ok >= 1, "nothing was served");
    assert!(!refused.is_empty(), "30 concurrent requests with 2 slots were all served");
    for r in &refused {
        assert_eq!(r.1.as_deref(), Some("1"));
        assert_eq!(r.2.as_deref(), Some("overloaded"));
    }
    assert_eq!(server.get("/healthz").status(), 200);
    assert_eq!(server.post("/v1/synthesize", &json!({})).status(), 200);
    let metrics = server.get("/metrics").text().unwrap();
    let line = metrics.lines().find(|l| l.starts_with("overload_rejections_total")).unwrap();
    assert_eq!(line, format!("overload_rejections_total {}", refused.len()));
    assert!(metrics.contains("synthesis_jobs_in_flight 0"), "{metrics}");
}

#[test]
fn api_keys_guard_v1_only() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys");
    std::fs::write(&keys, "# the service's keys\nkey-one\n\n  key-two  \n#key-three\n").unwrap();
    let server = Server::start(&[("FACESYNTH_API_KEYS_FILE", keys.to_str().unwrap())]);
    for path in ["/v1/model", "/v1/examples/S001"] {
        let (status, body) = problem(server.get(path));
        assert_eq!((status, problem_type(&body)), (401, "unauthorized"), "{path}");
        for (name, value) in
            [("authorization", "Bearer key-three"), ("authorization", "Bearer key-on"), ("x-api-key", "key-twoo")]
        {
            let r = client().get(server.url(path)).header(name, value).send().unwrap();
            assert_eq!(r.status(), 401, "{path} {name}: {value}");
            assert_eq!(header(&r, "www-authenticate").as_deref(), Some("Bearer"));
        }
        for (name, value) in
            [("authorization", "Bearer key-one"), ("authorization", "bearer key-two"), ("x-api-key", "key-two")]
        {
            let r = client().get(server.url(path)).header(name, value).send().unwrap();
            assert_eq!(r.status(), 200, "{path} {name}: {value}");
        }
        // Behind a gateway that sends its own bearer token, the client's X-API-Key counts.
        let r = client()
            .get(server.url(path))
            .header("authorization", "Bearer the-gateways-own")
            .header("x-api-key", "key-one")
            .send()
            .unwrap();
        assert_eq!(r.status(), 200, "{path} with a gateway's bearer token and a good X-API-Key");
    }
    let r = server.post("/v1/synthesize", &json!({}));
    assert_eq!(r.status(), 401);
    let r = client()
        .post(server.url("/v1/synthesize"))
        .header("content-type", "application/json")
        .header("authorization", "Bearer key-one")
        .body("{}")
        .send()
        .unwrap();
    assert_eq!(r.status(), 200);
    for path in ["/healthz", "/readyz", "/metrics", "/openapi.yaml", "/"] {
        assert_eq!(server.get(path).status(), 200, "{path}");
    }
    // A keys file without a key is refused at start.
    std::fs::write(&keys, "# none\n").unwrap();
    let mut cmd = Command::new(EXE);
    for var in SERVICE_VARS {
        cmd.env_remove(var);
    }
    let out = cmd
        .args(["serve", "--bundle", bundle().to_str().unwrap(), "--addr", "127.0.0.1:0"])
        .env("FACESYNTH_API_KEYS_FILE", &keys)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("holds no key"));
    // So is a key with a comment after it, which would lock its client out unseen.
    std::fs::write(&keys, "# service keys\nkey-one\nkey-two # the web front end\n").unwrap();
    let out = cmd.output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("line 3 of the API keys file") && stderr.contains("whitespace inside a key"), "{stderr}");
}

#[test]
fn cors_preflight_and_exposed_headers() {
    let server = Server::start(&[("FACESYNTH_CORS_ORIGINS", "http://app.test, https://other.test:8443")]);
    let r = client()
        .request(reqwest::Method::OPTIONS, server.url("/v1/synthesize"))
        .header("origin", "http://app.test")
        .header("access-control-request-method", "POST")
        .header("access-control-request-headers", "content-type, authorization")
        .send()
        .unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    assert_eq!(header(&r, "access-control-allow-origin").as_deref(), Some("http://app.test"));
    let methods = header(&r, "access-control-allow-methods").unwrap().to_ascii_uppercase();
    assert!(methods.contains("POST") && methods.contains("GET"), "{methods}");
    let allowed = header(&r, "access-control-allow-headers").unwrap().to_ascii_lowercase();
    assert!(allowed.contains("content-type") && allowed.contains("authorization"), "{allowed}");
    let r = client()
        .post(server.url("/v1/synthesize"))
        .header("origin", "https://other.test:8443")
        .header("content-type", "application/json")
        .body("{}")
        .send()
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(header(&r, "access-control-allow-origin").as_deref(), Some("https://other.test:8443"));
    let exposed = header(&r, "access-control-expose-headers").unwrap().to_ascii_lowercase();
    assert!(exposed.contains("etag") && exposed.contains("x-request-id"), "{exposed}");
    let r = client().get(server.url("/v1/model")).header("origin", "http://evil.test").send().unwrap();
    assert!(header(&r, "access-control-allow-origin").is_none());
    // Without configuration there are no CORS headers.
    let plain = Server::start(&[]);
    let r = client().get(plain.url("/v1/model")).header("origin", "http://app.test").send().unwrap();
    assert!(header(&r, "access-control-allow-origin").is_none());
}

#[test]
fn sigterm_lets_the_request_in_flight_finish_then_exits_0() {
    let mut server = Server::start(&[]);
    let body = json!({"features": {"nose": {"caricature": 1.4}}}).to_string();
    let stream = start_slow_request(&server.addr(), &body, 1);
    std::thread::sleep(Duration::from_millis(300));
    server.signal("TERM");
    std::thread::sleep(Duration::from_millis(300));
    assert!(server.wait_exit(Duration::ZERO).is_none(), "the server exited with a request in flight");
    let (status, glb) = finish_slow_request(stream, &body);
    assert_eq!(status, 200);
    Glb::parse(&glb);
    let exit = server.wait_exit(Duration::from_secs(20)).expect("the server did not exit after SIGTERM");
    assert_eq!(exit.code(), Some(0), "{}", server.logs().join("\n"));
    std::thread::sleep(Duration::from_millis(100));
    let logs = server.logs().join("\n");
    assert!(logs.contains("SIGTERM") && logs.contains("stopped"), "{logs}");
}

/// A signal during the grace period stops the server at once: with a request held
/// mid-body, the first SIGTERM waits for it (up to the 10 s request timeout plus 5 s), a
/// second one ends the wait, and the held request gets no answer.
#[test]
fn a_second_sigterm_during_the_grace_period_stops_at_once() {
    let mut server = Server::start(&[]);
    let body = json!({"features": {"nose": {"caricature": 1.4}}}).to_string();
    let mut stream = start_slow_request(&server.addr(), &body, 1);
    std::thread::sleep(Duration::from_millis(300));
    server.signal("TERM");
    std::thread::sleep(Duration::from_millis(500));
    assert!(server.wait_exit(Duration::ZERO).is_none(), "the server exited with a request in flight");
    server.signal("TERM");
    let signalled = Instant::now();
    let exit = server.wait_exit(Duration::from_secs(5)).expect("a second SIGTERM did not cut the grace period short");
    eprintln!("exited {:?} after the second SIGTERM", signalled.elapsed());
    assert_eq!(exit.code(), Some(0), "{}", server.logs().join("\n"));
    let mut rest = Vec::new();
    let _ = stream.read_to_end(&mut rest);
    assert!(rest.is_empty(), "the abandoned request was answered: {:?}", String::from_utf8_lossy(&rest));
    std::thread::sleep(Duration::from_millis(100));
    let logs = server.logs().join("\n");
    assert!(logs.contains("a further signal: stopping at once"), "{logs}");
    assert!(logs.contains("leaving the requests in flight unanswered connections=1"), "{logs}");
}

/// With a shutdown delay the steps are three: the first SIGTERM starts the delay, the
/// second ends it (the request held mid-body is waited for), the third stops at once.
#[test]
fn with_a_shutdown_delay_the_third_sigterm_stops_at_once() {
    let mut server = Server::start(&[("FACESYNTH_SHUTDOWN_DELAY_MS", "60000")]);
    let body = json!({"features": {"nose": {"caricature": 1.3}}}).to_string();
    let _held = start_slow_request(&server.addr(), &body, 1);
    std::thread::sleep(Duration::from_millis(300));
    for signal in 1..=2 {
        server.signal("TERM");
        std::thread::sleep(Duration::from_millis(500));
        assert!(server.wait_exit(Duration::ZERO).is_none(), "the server exited after signal {signal}");
    }
    server.signal("TERM");
    let exit = server.wait_exit(Duration::from_secs(5)).expect("a third SIGTERM did not stop the server at once");
    assert_eq!(exit.code(), Some(0), "{}", server.logs().join("\n"));
    std::thread::sleep(Duration::from_millis(100));
    let logs = server.logs().join("\n");
    for line in
        ["not ready: serving on for the shutdown delay", "a second signal", "a further signal: stopping at once"]
    {
        assert!(logs.contains(line), "no {line:?} in {logs}");
    }
}

/// With a shutdown delay, SIGTERM turns `/readyz` to 503 while the service goes on
/// answering (each answer closing its connection, so that a proxy reconnects elsewhere);
/// a second SIGTERM stops it long before the 60 s delay is over.
#[test]
fn a_shutdown_delay_keeps_serving_not_ready_until_a_second_signal() {
    let mut server = Server::start(&[("FACESYNTH_SHUTDOWN_DELAY_MS", "60000")]);
    let client = client();
    let before = client.get(server.url("/readyz")).send().unwrap();
    assert_eq!(before.status(), 200);
    assert_eq!(header(&before, "connection"), None);
    server.signal("TERM");
    let started = Instant::now();
    let (status, body) = loop {
        let (status, body) = problem_or_ok(client.get(server.url("/readyz")).send().unwrap());
        if status == 503 {
            break (status, body);
        }
        assert!(started.elapsed() < Duration::from_secs(10), "/readyz still {status} 10 s after SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!((status, problem_type(&body)), (503, "shutting-down"));
    // Still serving, on new connections too, and every answer closes its connection.
    let r = client
        .post(server.url("/v1/synthesize"))
        .header("content-type", "application/json")
        .body(r#"{"features": {"nose": {"caricature": 1.2}}}"#)
        .send()
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(header(&r, "connection").as_deref(), Some("close"));
    Glb::parse(&r.bytes().unwrap());
    assert_eq!(client.get(server.url("/healthz")).send().unwrap().status(), 200);
    assert!(server.wait_exit(Duration::ZERO).is_none(), "the server exited during its shutdown delay");
    server.signal("TERM");
    let exit = server.wait_exit(Duration::from_secs(20)).expect("a second SIGTERM did not end the 60 s delay");
    assert_eq!(exit.code(), Some(0), "{}", server.logs().join("\n"));
    std::thread::sleep(Duration::from_millis(100));
    let logs = server.logs().join("\n");
    assert!(logs.contains("not ready: serving on for the shutdown delay") && logs.contains("second signal"), "{logs}");
}

/// The delay ends by itself: once it is over the listener is closed and `serve` returns.
#[test]
fn a_shutdown_delay_ends_by_itself_and_then_the_listener_closes() {
    use facesynth::http::{serve, Config, ModelSlot, Phase};
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let addr = listener.local_addr().unwrap();
    let slot = ModelSlot::default();
    let _ = slot.set(Arc::new(Model::open(bundle()).unwrap()));
    let config = Config { shutdown_delay: Duration::from_millis(300), ..Config::default() };
    let (phase, phases) = tokio::sync::watch::channel(Phase::Serving);
    let server = runtime.spawn(serve(listener, config, slot, phases));
    let client = client();
    assert_eq!(client.get(format!("http://{addr}/readyz")).send().unwrap().status(), 200);
    phase.send(Phase::Draining).unwrap();
    let draining = Instant::now();
    let (status, body) = problem(client.get(format!("http://{addr}/readyz")).send().unwrap());
    assert_eq!((status, problem_type(&body)), (503, "shutting-down"));
    // A new connection during the delay is still served.
    assert_eq!(reqwest::blocking::Client::new().get(format!("http://{addr}/healthz")).send().unwrap().status(), 200);
    runtime.block_on(server).unwrap().unwrap();
    assert!(
        draining.elapsed() >= Duration::from_millis(300),
        "serve returned {:?} into a 300 ms delay",
        draining.elapsed()
    );
    let refused = std::net::TcpStream::connect(addr).unwrap_err();
    assert_eq!(refused.kind(), std::io::ErrorKind::ConnectionRefused, "{refused}");
    drop(phase);
}

/// `(status, JSON body)` of a `/readyz` answer, a problem or not.
fn problem_or_ok(r: Response) -> (u16, Value) {
    if r.status() == StatusCode::OK {
        (200, r.json().unwrap())
    } else {
        problem(r)
    }
}

#[test]
fn a_body_that_stops_arriving_gets_408_after_the_timeout_and_the_connection_closes() {
    let server = Server::start(&[("FACESYNTH_REQUEST_TIMEOUT_MS", "400")]);
    // Half of a 40-byte body on a keep-alive connection; the rest never comes.
    let mut stream = std::net::TcpStream::connect(server.addr()).unwrap();
    let head =
        "POST /v1/synthesize HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 40\r\n\r\n";
    stream.write_all(format!("{head}{{\"base\": \"aver").as_bytes()).unwrap();
    std::thread::sleep(Duration::from_millis(900));
    // The answer is already there (or comes at once), and the server closes the
    // connection after it (end of stream, not the read timeout).
    stream.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let mut response = Vec::new();
    let closed = stream.read_to_end(&mut response);
    let text = String::from_utf8_lossy(&response);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(text.contains("application/problem+json") && text.contains("problems/body-timeout"), "{text}");
    assert!(text.to_ascii_lowercase().contains("\r\nconnection: close\r\n"), "{text}");
    assert!(closed.is_ok(), "the connection stayed open after the 408: {closed:?}");
    assert_eq!(server.post("/v1/synthesize", &json!({"output": {"level": 0}})).status(), 200);
}

#[test]
fn a_truncated_bundle_stops_the_server_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let cut = dir.path().join("cut.facesynth");
    let bytes = std::fs::read(bundle()).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let (status, log) = match Server::spawn(&cut, &[]) {
        Ok(mut server) => {
            let status = server.wait_exit(Duration::from_secs(30));
            std::thread::sleep(Duration::from_millis(100));
            (status, server.logs())
        }
        Err(e) => e,
    };
    let status = status.expect("the server kept running on a truncated bundle");
    assert!(!status.success());
    let log = log.join("\n");
    assert!(log.contains("truncated") && log.contains("cut.facesynth"), "{log}");
    let missing = Server::spawn(&dir.path().join("missing.facesynth"), &[]);
    let (status, _) = match missing {
        Ok(mut server) => (server.wait_exit(Duration::from_secs(30)), Vec::new()),
        Err(e) => e,
    };
    assert!(!status.expect("kept running without a bundle").success());
}

#[test]
fn request_ids_metrics_and_json_logs() {
    let server = Server::start(&[("FACESYNTH_LOG", "json")]);
    let r = client()
        .post(server.url("/v1/synthesize"))
        .header("content-type", "application/json")
        .header("x-request-id", "test-id-42")
        .body("{}")
        .send()
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(header(&r, "x-request-id").as_deref(), Some("test-id-42"));
    let a = header(&server.get("/healthz"), "x-request-id").unwrap();
    let b = header(&server.get("/healthz"), "x-request-id").unwrap();
    assert!(a != b && a.len() >= 16, "{a} {b}");
    let bad = client().get(server.url("/healthz")).header("x-request-id", "x".repeat(200)).send().unwrap();
    assert_ne!(header(&bad, "x-request-id").unwrap(), "x".repeat(200));
    let metrics = server.get("/metrics");
    assert!(essence(&metrics).contains("openmetrics"), "{}", essence(&metrics));
    let text = metrics.text().unwrap();
    for needle in [
        r#"http_requests_total{route="/v1/synthesize",method="POST",status="200"} 1"#,
        r#"http_request_duration_seconds_count{route="/v1/synthesize"} 1"#,
        r#"synthesis_stage_seconds_count{stage="shape"} 1"#,
        r#"synthesis_stage_seconds_count{stage="texture"} 1"#,
        r#"synthesis_stage_seconds_count{stage="encode_texture"} 1"#,
        r#"synthesis_stage_seconds_count{stage="write_glb"} 1"#,
        "glb_bytes_count 1",
        "http_requests_in_flight 1",
        "overload_rejections_total 0",
    ] {
        assert!(text.contains(needle), "{needle} missing from\n{text}");
    }
    std::thread::sleep(Duration::from_millis(100));
    let logs = server.logs();
    let parsed: Vec<Value> = logs
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("a log line is not JSON ({e}): {l}")))
        .collect();
    assert!(parsed.iter().any(|l| l["message"].as_str().unwrap_or("").starts_with("ready")));
    let served = parsed
        .iter()
        .find(|l| l["span"]["id"] == "test-id-42" && l["message"] == "served")
        .unwrap_or_else(|| panic!("no access log line with the request id:\n{}", logs.join("\n")));
    assert_eq!(served["status"], 200);
}

// ---------------------------------------------------------------------------------------
// In process: readiness before the model is loaded

#[test]
fn readiness_waits_for_the_model_while_health_answers_at_once() {
    use facesynth::http::{serve, Config, ModelSlot, Phase};
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let slot = ModelSlot::default();
    let (phase, phases) = tokio::sync::watch::channel(Phase::Serving);
    let server = runtime.spawn(serve(listener, Config::default(), slot.clone(), phases));
    let client = client();
    assert_eq!(client.get(format!("{base}/healthz")).send().unwrap().status(), 200);
    let r = client.get(format!("{base}/readyz")).send().unwrap();
    assert_eq!(header(&r, "retry-after").as_deref(), Some("1"));
    let (status, body) = problem(r);
    assert_eq!((status, problem_type(&body)), (503, "not-ready"));
    let post = |body: &str| {
        client
            .post(format!("{base}/v1/synthesize"))
            .header("content-type", "application/json")
            .body(body.to_string())
            .send()
            .unwrap()
    };
    let (status, body) = problem(post("{}"));
    assert_eq!((status, problem_type(&body)), (503, "not-ready"));
    // A request that is wrong whatever the model is refused for what it is.
    assert_eq!(problem(post(r#"{"bsae": 1}"#)).0, 422);
    assert_eq!(problem(client.get(format!("{base}/v1/model")).send().unwrap()).0, 503);
    let _ = slot.set(Arc::new(Model::open(bundle()).unwrap()));
    assert_eq!(client.get(format!("{base}/readyz")).send().unwrap().status(), 200);
    assert_eq!(post("{}").status(), 200);
    phase.send(Phase::Stopping).unwrap();
    runtime.block_on(server).unwrap().unwrap();
}

// ---------------------------------------------------------------------------------------
// Operational limits: metric labels, slow request heads, API keys before routing

/// `(route, method)` of every `http_requests_total` series.
fn request_series(metrics: &str) -> Vec<(String, String)> {
    let label = |line: &str, name: &str| {
        let start = line.find(&format!("{name}=\"")).unwrap_or_else(|| panic!("no {name} in {line}")) + name.len() + 2;
        line[start..start + line[start..].find('"').unwrap()].to_string()
    };
    metrics
        .lines()
        .filter(|l| l.starts_with("http_requests_total{"))
        .map(|l| (label(l, "route"), label(l, "method")))
        .collect()
}

#[test]
fn invented_methods_and_paths_make_no_metric_series() {
    let server = Server::start(&[]);
    let long = "Q".repeat(2000);
    let methods = ["M123", "PROPFIND", "get", "INVENTEDVERB", long.as_str()];
    let paths = ["/x", "/v1/probe-abc123", "/v1/examples/S001/deeper-xyz", "/assets/unlisted-qwe.js", "/v1/synthesize"];
    for method in methods {
        let method = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        for path in paths {
            let r = client().request(method.clone(), server.url(path)).send().unwrap();
            assert!(r.status() == 404 || r.status() == 405, "{method} {path}: {}", r.status());
        }
    }
    for path in paths {
        assert_eq!(client().delete(server.url(path)).send().unwrap().status().as_u16() / 100, 4, "{path}");
    }
    let text = server.get("/metrics").text().unwrap();
    let labels = methods.iter().map(|m| format!("method=\"{m}\""));
    for name in
        labels.chain(["probe-abc123", "deeper-xyz", "unlisted-qwe", "route=\"/x\"", long.as_str()].map(String::from))
    {
        assert!(!text.contains(&name), "{} is in /metrics:\n{text}", &name[..name.len().min(40)]);
    }
    let standard = ["GET", "HEAD", "POST", "PUT", "DELETE", "CONNECT", "OPTIONS", "TRACE", "PATCH", "other"];
    let routes = [
        "/v1/synthesize",
        "/v1/transfer",
        "/v1/model",
        "/v1/examples/{id}",
        "/healthz",
        "/readyz",
        "/metrics",
        "/openapi.yaml",
        "/",
        "other",
    ];
    let series = request_series(&text);
    for (route, method) in &series {
        assert!(routes.contains(&route.as_str()), "route label {route}:\n{text}");
        assert!(standard.contains(&method.as_str()), "method label {method}:\n{text}");
    }
    // The 25 requests with invented methods went into three series: 404 on the three
    // unknown paths, 405 on an asset (a route, but not one with its own label) and on
    // /v1/synthesize.
    assert!(text.contains(r#"http_requests_total{route="other",method="other",status="404"} 15"#), "{text}");
    assert!(text.contains(r#"http_requests_total{route="other",method="other",status="405"} 5"#), "{text}");
    assert!(text.contains(r#"http_requests_total{route="/v1/synthesize",method="other",status="405"} 5"#), "{text}");
    assert!(text.contains(r#"http_requests_total{route="/v1/synthesize",method="DELETE",status="405"} 1"#), "{text}");
}

/// Reads until the server closes the connection: `Ok(bytes)` when it did (EOF or reset),
/// `Err` when the read timed out first.
fn read_until_closed(stream: &mut std::net::TcpStream) -> Result<Vec<u8>, std::io::Error> {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return Ok(got),
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(e.kind(), std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::ConnectionAborted) =>
            {
                return Ok(got)
            }
            Err(e) => return Err(e),
        }
    }
}

/// A body declared too large, or of the wrong media type, is refused from the request
/// head alone: at once (well inside the request timeout, which would otherwise end the
/// wait with 408), without `100 Continue` for a client that asked whether to send it.
#[test]
fn an_oversized_or_mistyped_body_is_refused_before_it_is_sent() {
    let server = Server::start(&[("FACESYNTH_REQUEST_TIMEOUT_MS", "20000")]);
    for (content_type, length, status) in [
        ("application/json", 99_999_999, "413"),
        ("application/json", 70_000, "413"),
        ("text/plain", 500, "415"),
        ("application/json\r\nContent-Encoding: gzip", 500, "415"),
        // Twice the same length, which HTTP allows.
        ("application/json\r\nContent-Length: 70000", 70_000, "413"),
    ] {
        let mut stream = std::net::TcpStream::connect(server.addr()).unwrap();
        stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let head = format!(
            "POST /v1/synthesize HTTP/1.1\r\nHost: x\r\nContent-Type: {content_type}\r\nContent-Length: {length}\r\nExpect: 100-continue\r\n\r\n"
        );
        stream.write_all(head.as_bytes()).unwrap();
        // The answer, up to the end of its problem document (the connection may stay
        // open for the body it never asked for).
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        while !String::from_utf8_lossy(&got).trim_end().ends_with('}') {
            match stream.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) => panic!("{content_type} {length}: no answer without the body within 10 s ({e})"),
            }
        }
        let text = String::from_utf8_lossy(&got);
        assert!(text.starts_with(&format!("HTTP/1.1 {status} ")), "{content_type} {length}: {text}");
        assert!(!text.contains("100 Continue"), "{text}");
    }
    let identity = client()
        .post(server.url("/v1/synthesize"))
        .header("content-type", "application/json")
        .header("content-encoding", "identity, ")
        .body("{}")
        .send()
        .unwrap();
    assert_eq!(identity.status(), 200, "Content-Encoding: identity refused");
}

#[test]
fn a_stalled_or_dripped_request_head_is_disconnected_after_the_header_timeout() {
    let server = Server::start(&[("FACESYNTH_HEADER_READ_TIMEOUT_MS", "1000")]);
    // A partial head, then nothing: the server closes the connection without an answer.
    let mut stalled = std::net::TcpStream::connect(server.addr()).unwrap();
    stalled.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    stalled.write_all(b"POST /v1/synthesize HTTP/1.1\r\nHost: x\r\n").unwrap();
    let got = read_until_closed(&mut stalled).expect("the server kept a stalled request head open for 30 s");
    assert!(got.is_empty(), "{}", String::from_utf8_lossy(&got));
    // A head dripped a byte at a time (well inside the timeout each) is cut off all the same.
    let mut dripped = std::net::TcpStream::connect(server.addr()).unwrap();
    dripped.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    dripped.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ").unwrap();
    let mut reader = dripped.try_clone().unwrap();
    let (done_tx, done_rx) = mpsc::channel();
    let reading = std::thread::spawn(move || {
        let result = read_until_closed(&mut reader);
        let _ = done_tx.send(());
        result
    });
    // At most 30 s of dripping; the write fails once the server has gone.
    for _ in 0..150 {
        if done_rx.recv_timeout(Duration::from_millis(200)).is_ok() || dripped.write_all(b"a").is_err() {
            break;
        }
    }
    let got = reading.join().unwrap().expect("the server kept a dripped request head open for 30 s");
    assert!(got.is_empty(), "{}", String::from_utf8_lossy(&got));
    // A whole head is served as before, on a new connection as on a kept-alive one.
    let mut whole = std::net::TcpStream::connect(server.addr()).unwrap();
    whole.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    whole.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\nGET /healthz HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let got = read_until_closed(&mut whole).expect("an idle kept-alive connection stays open no longer either");
    let text = String::from_utf8_lossy(&got);
    assert_eq!(text.matches("HTTP/1.1 200 OK").count(), 2, "{text}");
    assert_eq!(server.get("/healthz").status(), 200);
}

#[test]
fn a_request_without_one_host_header_is_refused() {
    let server = Server::start(&[]);
    let send = |head: &str| {
        let mut stream = std::net::TcpStream::connect(server.addr()).unwrap();
        stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        stream.write_all(head.as_bytes()).unwrap();
        String::from_utf8_lossy(&read_until_closed(&mut stream).expect("answered and closed")).into_owned()
    };
    let missing = send("GET /healthz HTTP/1.1\r\nConnection: close\r\n\r\n");
    assert!(missing.starts_with("HTTP/1.1 400"), "{missing}");
    assert!(missing.contains("problems/bad-host") && missing.contains("needs a Host header"), "{missing}");
    let twice = send("GET /healthz HTTP/1.1\r\nHost: a\r\nHost: b\r\nConnection: close\r\n\r\n");
    assert!(twice.starts_with("HTTP/1.1 400") && twice.contains("2 Host headers"), "{twice}");
    for bad in ["a, b", "user@a", "a b:80", "a:", "a:b", "a:99999"] {
        let listed = send(&format!("GET /healthz HTTP/1.1\r\nHost: {bad}\r\nConnection: close\r\n\r\n"));
        assert!(listed.starts_with("HTTP/1.1 400") && listed.contains("is not a host and optional port"), "{listed}");
    }
    for good in ["", "[::1]:8080", "facesynth.example:443"] {
        let served = send(&format!("GET /healthz HTTP/1.1\r\nHost: {good}\r\nConnection: close\r\n\r\n"));
        assert!(served.starts_with("HTTP/1.1 200"), "Host {good:?}: {served}");
    }
    // Before the key check and the router: no route or key is looked at.
    let routed = send("POST /v1/nope HTTP/1.1\r\nConnection: close\r\nContent-Length: 0\r\n\r\n");
    assert!(routed.contains("problems/bad-host"), "{routed}");
    // HTTP/1.0 had no Host requirement; one Host is served.
    let old = send("GET /healthz HTTP/1.0\r\n\r\n");
    assert!(old.starts_with("HTTP/1.0 200") || old.starts_with("HTTP/1.1 200"), "{old}");
    let one = send("GET /healthz HTTP/1.1\r\nHost: a\r\nConnection: close\r\n\r\n");
    assert!(one.starts_with("HTTP/1.1 200"), "{one}");
}

#[test]
fn with_api_keys_unknown_v1_paths_and_wrong_methods_are_401_too() {
    let dir = tempfile::tempdir().unwrap();
    let keys = dir.path().join("keys");
    std::fs::write(&keys, "key-one\n").unwrap();
    let server = Server::start(&[("FACESYNTH_API_KEYS_FILE", keys.to_str().unwrap())]);
    let send = |method: reqwest::Method, path: &str, key: Option<&str>| {
        let mut r = client().request(method, server.url(path)).header("content-type", "application/json").body("{}");
        if let Some(key) = key {
            r = r.header("authorization", format!("Bearer {key}"));
        }
        r.send().unwrap()
    };
    use reqwest::Method as M;
    for (method, path) in [
        (M::GET, "/v1/synthesize"),
        (M::POST, "/v1/nope"),
        (M::POST, "/v1/synthesize"),
        (M::DELETE, "/v1/model"),
        (M::GET, "/v1"),
        (M::GET, "/v1/examples/S001/x"),
    ] {
        for key in [None, Some("key-two")] {
            let r = send(method.clone(), path, key);
            assert_eq!(header(&r, "www-authenticate").as_deref(), Some("Bearer"), "{method} {path}");
            assert_eq!(header(&r, "allow"), None, "{method} {path}: a 401 shows the route's methods");
            let (status, body) = problem(r);
            assert_eq!((status, problem_type(&body)), (401, "unauthorized"), "{method} {path} {key:?}");
        }
    }
    let wrong_method = send(M::GET, "/v1/synthesize", Some("key-one"));
    assert_eq!((wrong_method.status().as_u16(), header(&wrong_method, "allow").as_deref()), (405, Some("POST")));
    assert_eq!(send(M::POST, "/v1/nope", Some("key-one")).status(), 404);
    assert_eq!(send(M::POST, "/v1/synthesize", Some("key-one")).status(), 200);
    for path in ["/healthz", "/readyz", "/metrics", "/openapi.yaml", "/"] {
        assert_eq!(send(M::GET, path, None).status(), 200, "{path}");
    }
    assert_eq!(send(M::GET, "/nope", None).status(), 404);
}

// ---------------------------------------------------------------------------------------
// Error details: documented text and API words

/// Every problem example documented for a request example of the synthesize and transfer
/// routes carries the `detail` the server gives for that request (the numbers of a range
/// depend on the bundle: the documented ones are the default bundle's, so there only the
/// text around them is compared).
#[test]
fn documented_problem_details_are_what_the_server_says() {
    let server = Server::start(&[]);
    let range = |s: &str| -> String {
        let mut out = String::new();
        let mut in_number = false;
        for c in s.chars() {
            let digit = c.is_ascii_digit() || (in_number && c == '.');
            if !digit {
                out.push(c);
            } else if !in_number {
                out.push('#');
            }
            in_number = digit;
        }
        out
    };
    let mut compared = 0;
    for path in ["/v1/synthesize", "/v1/transfer"] {
        let examples = spec()
            .pointer(&format!("/paths/{}/post/requestBody/content/application~1json/examples", token(path)))
            .and_then(Value::as_object)
            .unwrap();
        for (name, example) in examples {
            let (status, Some(documented)) = expected_for(path, "post", name) else { continue };
            let body = match (example.get("value"), example.get("x-raw-body")) {
                (Some(v), _) => v.to_string(),
                (None, Some(raw)) => raw.as_str().unwrap().to_string(),
                _ => panic!("{path} {name}: neither value nor x-raw-body"),
            };
            let r =
                client().post(server.url(path)).header("content-type", "application/json").body(body).send().unwrap();
            let (got, problem) = problem(r);
            assert_eq!(got, status, "{path} {name}: {problem}");
            let (want, have) = (documented["detail"].as_str().unwrap(), problem["detail"].as_str().unwrap());
            if name == "out_of_range" {
                assert_eq!(range(have), range(want), "{path} {name}: the server says {have:?}");
            } else {
                assert_eq!(have, want, "{path} {name}: the documented detail differs from the server's");
            }
            compared += 1;
        }
    }
    assert!(compared >= 15, "only {compared} documented problem examples were compared");
    // The documented version is the program's.
    assert_eq!(spec()["info"]["version"], env!("CARGO_PKG_VERSION"));
}

/// Shape errors name what the API expects, not Rust's types, and point at the member at
/// fault, below the texture object too.
#[test]
fn shape_errors_speak_the_api_and_point_at_the_member() {
    let server = Server::start(&[]);
    let cases: [(&str, &str, &str, &str, &str); 13] = [
        (
            "/v1/synthesize",
            r#"{"features": {"nose": {"caricature": "x"}}}"#,
            "invalid-field",
            "/features/nose/caricature",
            r#"invalid type: string "x", expected a number"#,
        ),
        (
            "/v1/synthesize",
            r#"{"output": {"level": "x"}}"#,
            "invalid-field",
            "/output/level",
            r#"invalid type: string "x", expected an integer: 0, 1 or 2"#,
        ),
        (
            "/v1/synthesize",
            r#"{"random": {"seed": "x"}}"#,
            "invalid-field",
            "/random/seed",
            r#"invalid type: string "x", expected an integer from 0 to 18446744073709551615"#,
        ),
        ("/v1/synthesize", "42", "invalid-field", "", "invalid type: integer `42`, expected an object"),
        (
            "/v1/synthesize",
            r#"{"output": {"texture": "png"}}"#,
            "invalid-field",
            "/output/texture",
            r#"invalid type: string "png", expected an object with a `format` of "png" or "jpeg""#,
        ),
        (
            "/v1/synthesize",
            r#"{"output": {"texture": {"format": "png", "quality": 50}}}"#,
            "invalid-field",
            "/output/texture/quality",
            "a png texture takes no members besides `format` (`quality` applies to jpeg)",
        ),
        (
            "/v1/synthesize",
            r#"{"output": {"level": -1}}"#,
            "out-of-range",
            "/output/level",
            "the mesh level must be 0, 1 or 2, got -1",
        ),
        (
            "/v1/synthesize",
            r#"{"output": {"level": 99999999999999999999}}"#,
            "out-of-range",
            "/output/level",
            "the mesh level must be 0, 1 or 2, got 1e20",
        ),
        (
            "/v1/synthesize",
            r#"{"random": {"seed": 18446744073709551616}}"#,
            "out-of-range",
            "/random/seed",
            "the seed must be an integer from 0 to 18446744073709551615, got 1.84467e19 as read (numbers are read \
             as doubles: a seed near 2^64 written with a fraction or an exponent, 18446744073709551615.0, is \
             rounded to 2^64 and must be written as digits only; 18446744073709551616 and above are out of range)",
        ),
        (
            "/v1/synthesize",
            r#"{"output": {"texture": {"format": "jpeg", "quality": 50.5}}}"#,
            "invalid-field",
            "/output/texture/quality",
            "invalid type: number `50.5`, expected an integer from 1 to 100",
        ),
        (
            "/v1/synthesize",
            r#"{"output": {"texture": {"format": "jpeg", "quality": 300}}}"#,
            "out-of-range",
            "/output/texture/quality",
            "the JPEG quality must be 1–100, got 300",
        ),
        (
            "/v1/transfer",
            r#"{"features": {}}"#,
            "invalid-field",
            "/features",
            "invalid type: object, expected an array",
        ),
        (
            "/v1/transfer",
            r#"{"features": [{"feature": "nose", "from": "S001", "mode": "exact"}]}"#,
            "invalid-field",
            "/features/0/from",
            r#"invalid type: string "S001", expected an object"#,
        ),
    ];
    for (path, body, kind, pointer, detail) in cases {
        let r = client().post(server.url(path)).header("content-type", "application/json").body(body).send().unwrap();
        let (status, problem) = problem(r);
        assert_eq!(
            (status, problem_type(&problem), problem["pointer"].as_str(), problem["detail"].as_str()),
            (422, kind, Some(pointer), Some(detail)),
            "{path} {body}"
        );
        for rust in
            ["f64", "u8", "u64", "struct ", "enum ", "sequence", "a map", "floating point", "there are no fields"]
        {
            assert!(!detail.contains(rust), "{path} {body}: {detail}");
        }
    }
}

/// A forensic store or a cache files a face under its ETag: requests for the same face in
/// other words (explicit defaults, a list in another order, `1.0` for an integer) get the
/// same ETag and the same bytes, and a different face a different ETag.
#[test]
fn requests_for_the_same_face_in_other_words_share_the_etag_and_the_bytes() {
    let server = Server::start(&[]);
    let answer = |body: Value| {
        let r = server.post("/v1/synthesize", &body);
        assert_eq!(r.status().as_u16(), 200, "{body}");
        (header(&r, "etag").unwrap(), r.bytes().unwrap().to_vec())
    };
    let groups = [
        vec![
            json!({"features": {"nose": {"measurements": {"nose_width": 36}}}, "output": {"level": 0}}),
            json!({"features": {"nose": {"measurements": {"nose_width": 36.0}, "caricature": 1}, "eyes": {}},
                   "base": "average", "output": {"level": 0.0, "texture": {"format": "png"}}}),
        ],
        vec![
            json!({"random": {"seed": 11}, "output": {"level": 0}}),
            json!({"random": {"seed": 11.0, "features": ["mouth", "chin", "nose", "eyes", "nose"]}, "output": {"level": 0}}),
        ],
        vec![
            json!({"random": {"seed": 11, "features": ["eyes", "nose"]}, "output": {"level": 0}}),
            json!({"random": {"seed": 11, "features": ["nose", "eyes"]}, "output": {"level": 0}}),
        ],
    ];
    let mut etags = Vec::new();
    for group in &groups {
        let (etag, bytes) = answer(group[0].clone());
        for other in &group[1..] {
            let (e, b) = answer(other.clone());
            assert_eq!(e, etag, "{other} and {}", group[0]);
            assert!(b == bytes, "{other} and {} gave other bytes", group[0]);
        }
        etags.push(etag);
    }
    etags.sort();
    etags.dedup();
    assert_eq!(etags.len(), groups.len(), "different faces shared an ETag");

    let transfer = |items: Value| {
        let r = server.post("/v1/transfer", &json!({"features": items, "output": {"level": 0}}));
        assert_eq!(r.status().as_u16(), 200, "{items}");
        (header(&r, "etag").unwrap(), r.bytes().unwrap().to_vec())
    };
    let description: Value = server.get("/v1/model").json().unwrap();
    let example = description["examples"][0]["id"].as_str().unwrap().to_string();
    let nose = json!({"feature": "nose", "from": {"example": example}});
    let chin = json!({"feature": "chin", "from": {"example": example}, "mode": "exact"});
    assert!(
        transfer(json!([nose, chin])) == transfer(json!([chin, nose])),
        "the order of the items changed the answer"
    );
}
