//! The command-line tool's answers to bad invocations: what an operator or a script sees.

use std::process::Command;

const EXE: &str = env!("CARGO_BIN_EXE_facesynth");

/// A `FACESYNTH_*` variable exported empty is refused, and the refusal names the variable
/// (clap alone names only the flag, which the operator never wrote).
#[test]
fn an_empty_environment_variable_is_named() {
    let out = Command::new(EXE)
        .args(["serve", "--bundle", "/nonexistent/default.facesynth"])
        .env("FACESYNTH_WORKERS", "")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--workers"), "{stderr}");
    assert!(stderr.contains("set but empty in the environment: FACESYNTH_WORKERS"), "{stderr}");
}

/// A bad flag value with no empty variable around gets clap's message alone.
#[test]
fn a_bad_flag_value_gets_no_environment_note() {
    let out = Command::new(EXE).args(["serve", "--workers", "x"]).env_clear().output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("invalid value 'x' for '--workers"), "{stderr}");
    assert!(!stderr.contains("set but empty"), "{stderr}");
}
