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
    let closing = pytest_closing_line(&text).unwrap_or_else(|| panic!("no closing line from pytest:\n{text}"));
    // The suite's conftest turns skips into failures under the flag; this holds the line to it
    // as well, so that no skip (nor a run of no test) is ever counted as a pass.
    if std::env::var("SKEIN_REQUIRE_PYTHON_MODULE").as_deref() == Ok("1") {
        if let Err(why) = nothing_skipped(closing) {
            panic!("SKEIN_REQUIRE_PYTHON_MODULE=1 but pytest {why}: `{closing}`\n{text}");
        }
    }
    println!("{closing}");
}

/// pytest's closing line (`== 110 passed, 2 skipped in 9.81s ==`, or `110 passed in …` with -q).
fn pytest_closing_line(text: &str) -> Option<&str> {
    text.lines()
        .rev()
        .map(str::trim)
        .find(|l| l.contains(" passed") || l.contains(" failed") || l.contains("no tests ran"))
}

/// Err with what was not run when the closing line counts skipped, deselected or xfailed tests,
/// or no passed one.
fn nothing_skipped(closing: &str) -> Result<(), String> {
    for word in ["skipped", "deselected", "xfailed", "xpassed", "no tests ran"] {
        if closing.contains(word) {
            return Err(format!("reports {word} tests"));
        }
    }
    if !closing.contains(" passed") {
        return Err("reports no passed test".into());
    }
    Ok(())
}

/// The check on pytest's closing line, on the lines pytest writes.
#[test]
fn a_closing_line_with_skips_is_refused() {
    let text = "....s.\n110 passed, 2 skipped in 9.81s\n";
    let line = pytest_closing_line(text).unwrap();
    assert_eq!(line, "110 passed, 2 skipped in 9.81s");
    assert_eq!(nothing_skipped(line), Err("reports skipped tests".to_string()));
    assert!(nothing_skipped("===== 3 passed, 1 deselected in 0.1s =====").is_err());
    assert!(nothing_skipped("1 passed, 1 xfailed in 0.2s").is_err());
    assert!(nothing_skipped("no tests ran in 0.01s").is_err());
    assert_eq!(nothing_skipped("112 passed in 20.50s"), Ok(()));
    assert_eq!(pytest_closing_line("x\n"), None);
}
