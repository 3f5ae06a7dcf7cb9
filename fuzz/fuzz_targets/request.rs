//! Fuzz target: request parsing and parameter resolution of `POST /v1/synthesize` and
//! `POST /v1/transfer`, fed arbitrary bytes as the request body.
//!
//! For every input, as the handlers do (src/http/handlers.rs):
//! 1. `facesynth::http::body::parse::<T>` for both request types: it must return a
//!    request or a 4xx problem (never panic, never a 5xx), and a problem's body must
//!    serialize;
//! 2. an accepted request's canonical form (`canonical()`, what the ETag hashes) must
//!    parse again to a request with the same canonical form (a canonical form that moved
//!    on a second pass would give one file two ETags);
//! 3. when `FACESYNTH_FUZZ_BUNDLE` names a bundle (load a small one: `facesynth build
//!    --count 24 --seed 5`), the model resolves the request (`Model::synthesize` /
//!    `Model::transfer`: completion of measurements and attributes, examples, presets,
//!    random draws, range checks, the synthesis): a face or a 4xx, never a panic; and the
//!    request rebuilt from its canonical form gets the same answer, the same face or a
//!    refusal too (an invalid request must never share an ETag with a valid one). Valid
//!    mesh levels are evaluated at level 0 (the level only picks which precomputed mesh is
//!    filled in, not how the parameters resolve) to keep the rate of executions up;
//!    invalid ones are passed on as they are, to be refused.
//!
//! Without the variable (or with it empty) only steps 1 and 2 run.

#![no_main]

use std::sync::OnceLock;

use facesynth::http::body::parse;
use facesynth::http::problem::Problem;
use facesynth::synth::{Face, Model, RequestError, SynthesizeRequest, TransferRequest};
use libfuzzer_sys::fuzz_target;
use serde_json::Value;

fn model() -> Option<&'static Model> {
    static MODEL: OnceLock<Option<Model>> = OnceLock::new();
    MODEL
        .get_or_init(|| {
            let path = std::env::var_os("FACESYNTH_FUZZ_BUNDLE").filter(|p| !p.is_empty())?;
            let model = Model::open(std::path::Path::new(&path))
                .unwrap_or_else(|e| panic!("FACESYNTH_FUZZ_BUNDLE={}: {e}", path.to_string_lossy()));
            eprintln!("fuzzing parameter resolution with bundle {}", model.bundle_id());
            Some(model)
        })
        .as_ref()
}

fn client_error(p: &Problem, data: &[u8]) {
    assert!(p.status.is_client_error(), "{} for {:?}: {}", p.status, String::from_utf8_lossy(data), p.detail);
    let body: Value = serde_json::from_str(&p.body()).expect("a problem body is JSON");
    assert_eq!(body["status"], p.status.as_u16());
}

/// Parses `data` as `T`; on success checks that the canonical form (`canonical`, tagged
/// `{kind: …}`) is a fixed point, and returns the request with the one rebuilt from it.
fn parsed<T>(data: &[u8], kind: &str, canonical: fn(&T) -> Value) -> Option<(T, T)>
where
    T: serde::de::DeserializeOwned + serde::Serialize,
{
    match parse::<T>(data) {
        Ok(request) => {
            let form = canonical(&request);
            let text = serde_json::to_vec(&form[kind]).expect("canonical JSON serializes");
            let again = parse::<T>(&text).unwrap_or_else(|p| {
                panic!("the canonical form {} is refused: {} {}", String::from_utf8_lossy(&text), p.status, p.detail)
            });
            assert_eq!(canonical(&again), form, "canonical form {}", String::from_utf8_lossy(&text));
            Some((request, again))
        }
        Err(p) => {
            client_error(&p, data);
            None
        }
    }
}

/// The model's answers to a request and to the one rebuilt from its canonical form agree:
/// both a face (the same one) or both refused.
fn same_answer(original: Result<Face, RequestError>, rebuilt: Result<Face, RequestError>, data: &[u8]) {
    match (original, rebuilt) {
        (Ok(a), Ok(b)) => {
            // Bit patterns, so that a NaN (a bug of its own) does not read as a difference.
            let bits = |f: &Face| f.positions.iter().flatten().map(|x| x.to_bits()).collect::<Vec<u32>>();
            assert!(
                bits(&a) == bits(&b) && a.texture == b.texture,
                "canonical form changed the face: {:?}",
                String::from_utf8_lossy(data)
            );
            assert_eq!(a.provenance, b.provenance);
        }
        (Err(e), Err(_)) => client_error(&Problem::from(e), data),
        (a, b) => panic!(
            "a request and its canonical form got different answers ({} / {}): {:?}",
            a.is_ok(),
            b.is_ok(),
            String::from_utf8_lossy(data)
        ),
    }
}

fn cheap_level(level: &mut u8) {
    if *level <= 2 {
        *level = 0;
    }
}

fuzz_target!(|data: &[u8]| {
    let synthesize = parsed::<SynthesizeRequest>(data, "synthesize", SynthesizeRequest::canonical);
    let transfer = parsed::<TransferRequest>(data, "transfer", TransferRequest::canonical);
    let Some(model) = model() else { return };
    if let Some((mut request, mut rebuilt)) = synthesize {
        cheap_level(&mut request.output.level);
        cheap_level(&mut rebuilt.output.level);
        same_answer(model.synthesize(&request), model.synthesize(&rebuilt), data);
    }
    if let Some((mut request, mut rebuilt)) = transfer {
        cheap_level(&mut request.output.level);
        cheap_level(&mut rebuilt.output.level);
        same_answer(model.transfer(&request), model.transfer(&rebuilt), data);
    }
});
