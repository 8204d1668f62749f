//! Closed pipes (issue 11): `skein … | head` must stop quietly — exit status 0, no panic, no
//! `error:` — for every command that prints, whatever it prints.
//!
//! Most tests give the command a stdout whose reader is gone before it starts, so that its
//! every write fails with EPIPE whatever the output's size and timing (a reader that reads a
//! line and leaves may be too late: a small output fits in the pipe's buffer). One test does
//! read a line first, as `head -1` does, on an output many times the pipe's buffer.
//!
//! skein handles EPIPE as an error and exits with status 0 (it does not restore SIGPIPE's
//! default, which would end it by signal), so these tests require a status of exactly 0.

#![cfg(unix)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Output, Stdio};

/// The write end of a pipe with no reader: `true` held the read end and has exited.
fn readerless_pipe() -> Stdio {
    let mut reader = Command::new("true").stdin(Stdio::piped()).spawn().expect("`true` runs");
    let write_end = reader.stdin.take().unwrap();
    reader.wait().unwrap();
    Stdio::from(write_end)
}

/// Runs skein in `dir` with stdout a pipe nobody reads; stderr captured.
fn skein_into_closed_pipe(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skein"))
        .args(args)
        .current_dir(dir)
        .stdout(readerless_pipe())
        .stderr(Stdio::piped())
        .output()
        .expect("skein runs")
}

/// Exit status 0, no panic and no error on stderr; with `silent`, nothing on stderr at all
/// (commands with warnings or progress notes say those anyway).
fn assert_quiet(args: &[&str], out: &Output, silent: bool) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    for bad in ["panicked", "error:", "Broken pipe", "os error"] {
        assert!(!stderr.contains(bad), "{args:?}: `{bad}` on stderr:\n{stderr}");
    }
    assert!(!silent || stderr.is_empty(), "{args:?}: {stderr}");
    assert_eq!(out.status.code(), Some(0), "{args:?}: {:?}\n{stderr}", out.status);
}

/// The reported case: the analysis as JSON, and as tables.
#[test]
fn analyze_into_a_closed_pipe_is_quiet() {
    let tmp = tempfile::tempdir().unwrap();
    for args in [&["analyze", "paper", "--json"][..], &["analyze", "paper"]] {
        let out = skein_into_closed_pipe(tmp.path(), args);
        assert_quiet(args, &out, true);
    }
}

#[test]
fn validate_init_help_into_a_closed_pipe_are_quiet() {
    let tmp = tempfile::tempdir().unwrap();
    for args in [
        &["validate", "paper", "head-on"][..],
        &["validate", "--strict", "paper"],
        &["init", "-", "--template", "full"],
        &["init", "--list"],
        &["--help"],
        &["--version"],
        &["run", "--help"],
    ] {
        let out = skein_into_closed_pipe(tmp.path(), args);
        assert_quiet(args, &out, true);
    }
}

/// A run prints its summary after writing its files: they are all there, whole, and no
/// temporary file is left; with --quiet there is nothing to print at all.
#[test]
fn run_and_compare_into_a_closed_pipe_are_quiet_and_complete() {
    let tmp = tempfile::tempdir().unwrap();
    for (args, dir) in [
        (&["run", "head-on", "--duration", "2", "--out", "o"][..], "o"),
        (&["run", "head-on", "--duration", "2", "--out", "q", "--quiet"], "q"),
    ] {
        let out = skein_into_closed_pipe(tmp.path(), args);
        assert_quiet(args, &out, false);
        let mut files: Vec<String> = std::fs::read_dir(tmp.path().join(dir))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert_eq!(files.len(), 9, "{files:?}");
        assert!(files.iter().all(|f| !f.starts_with('.')), "no temporary file: {files:?}");
        let summary = std::fs::read_to_string(tmp.path().join(dir).join("summary.json")).unwrap();
        serde_json::from_str::<serde_json::Value>(&summary).expect("summary.json whole");
    }
    let args = ["compare", "head-on", "--duration", "2", "--out", "c"];
    let out = skein_into_closed_pipe(tmp.path(), &args);
    assert_quiet(&args, &out, false);
    assert!(tmp.path().join("c/no-cbf/summary.json").is_file());
}

#[test]
fn bench_into_a_closed_pipe_is_quiet() {
    let tmp = tempfile::tempdir().unwrap();
    for args in [
        &["bench", "--quick", "--cases", "filter-step/10"][..],
        &["bench", "--quick", "--json", "--cases", "filter-step/10"],
    ] {
        let out = skein_into_closed_pipe(tmp.path(), args);
        assert_quiet(args, &out, false);
    }
}

/// As `| head -1` does: read one line, then close. The output (about 150 kB) is many times
/// the pipe's buffer, so the writes after the close fail, whenever it happens.
#[test]
fn reader_leaving_after_one_line_is_quiet() {
    let tmp = tempfile::tempdir().unwrap();
    let mut args = vec!["validate"];
    args.extend(vec!["paper"; 1500]);
    let mut child = Command::new(env!("CARGO_BIN_EXE_skein"))
        .args(&args)
        .current_dir(tmp.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
    assert!(first.starts_with("<built-in paper>: ok"), "{first}");
    // The reader is dropped here: the pipe is closed.
    let out = child.wait_with_output().unwrap();
    assert_quiet(&args[..1], &out, true);
}

/// The verdict of `validate` covers every file, even when stdout's reader left first.
#[test]
fn validate_verdict_survives_a_closed_stdout() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("bad.toml"), "name = 3\n").unwrap();
    let out = skein_into_closed_pipe(tmp.path(), &["validate", "paper", "bad.toml"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.starts_with("error: bad.toml:1:8: name:"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// With stderr closed as well, a failing command still exits with its status, unpanicked
/// (a panic would be status 101).
#[test]
fn closed_stderr_keeps_the_exit_status() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("bad.toml"), "name = 3\n").unwrap();
    let status = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_skein"))
            .args(args)
            .current_dir(tmp.path())
            .stdout(readerless_pipe())
            .stderr(readerless_pipe())
            .status()
            .unwrap()
            .code()
    };
    assert_eq!(status(&["validate", "bad.toml", "paper"]), Some(2));
    assert_eq!(status(&["run", "head-on", "--duration", "1", "--out", "o"]), Some(0));
    assert_eq!(
        status(&["run", "sphere-swap", "--agents", "60", "--duration", "0.5", "--out", "s", "--quiet"]),
        Some(0)
    );
    assert_eq!(status(&["bench", "--cases", "nosuch"]), Some(2));
}
