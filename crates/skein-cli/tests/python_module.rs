//! The Python module's test suite (crates/skein-py/tests, pytest), run by `cargo test` against
//! this build of the `skein` command, with which it compares summaries, trajectories and
//! messages.
//!
//! The interpreter is `$SKEIN_PYTHON`, else the repository's `.venv/bin/python` when there is
//! one (README, "Use it from Python"), else `python3`. Skipped, with a line saying why, when it cannot import
//! skein and pytest — unless SKEIN_REQUIRE_PYTHON_MODULE=1 (CI), when that fails the test.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

const SETUP: &str = "python3 -m venv .venv && .venv/bin/pip install './crates/skein-py[test]'";

#[test]
fn python_module_test_suite() {
    let venv = repo().join(".venv/bin/python");
    let python = match std::env::var_os("SKEIN_PYTHON") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ if venv.exists() => venv,
        _ => PathBuf::from("python3"),
    };
    let probe = Command::new(&python).args(["-c", "import skein, pytest"]).output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        let why = match &probe {
            Ok(o) => String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("").trim().to_string(),
            Err(e) => format!("{}: {e}", python.display()),
        };
        if std::env::var("SKEIN_REQUIRE_PYTHON_MODULE").as_deref() == Ok("1") {
            panic!(
                "SKEIN_REQUIRE_PYTHON_MODULE=1 but {} cannot import skein and pytest ({why}): {SETUP}",
                python.display()
            );
        }
        println!("skipped: the Python module is not installed for {} ({why}): {SETUP}", python.display());
        return;
    }
    let out = Command::new(&python)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "crates/skein-py/tests"])
        .current_dir(repo())
        .env("SKEIN_BIN", env!("CARGO_BIN_EXE_skein"))
        // Every comparison with the command runs: none may skip for want of the binary.
        .env("SKEIN_REQUIRE_CLI", "1")
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "pytest crates/skein-py/tests failed:\n{text}");
    println!("{}", text.lines().last().unwrap_or(""));
}
