//! The corpus of malformed scenarios under tests/malformed/: each file states, in its leading
//! comments, the exit status `skein validate` must give (`# expect-status: N`) and fragments
//! its output must contain (`# expect: TEXT`, usually `FILE:LINE:COL: key.path: message`).
//! Every semantic check of issue 4 has a file here.

use std::path::{Path, PathBuf};
use std::process::Command;

fn corpus() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/malformed");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("tests/malformed exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

struct Expect {
    status: i32,
    fragments: Vec<String>,
}

fn expectations(text: &str) -> Expect {
    let mut e = Expect { status: -1, fragments: Vec::new() };
    for line in text.lines().take_while(|l| l.starts_with('#')) {
        if let Some(f) = line.strip_prefix("# expect: ") {
            e.fragments.push(f.to_string());
        } else if let Some(s) = line.strip_prefix("# expect-status: ") {
            e.status = s.trim().parse().expect("status is a number");
        }
    }
    e
}

#[test]
fn every_malformed_file_gets_its_message() {
    let files = corpus();
    assert!(files.len() >= 60, "the corpus has {} files", files.len());
    let mut failures = Vec::new();
    for path in &files {
        let name = path.file_name().unwrap().to_str().unwrap();
        let text = std::fs::read_to_string(path).unwrap();
        let exp = expectations(&text);
        assert!(exp.status == 0 || exp.status == 2, "{name}: needs `# expect-status: 0|2`");
        assert!(exp.status == 0 || !exp.fragments.is_empty(), "{name}: an error case needs `# expect:` lines");
        let out = Command::new(env!("CARGO_BIN_EXE_skein"))
            .args(["validate", name])
            .current_dir(path.parent().unwrap())
            .output()
            .expect("skein runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let all = format!("{}{}", String::from_utf8_lossy(&out.stdout), stderr);
        if out.status.code() != Some(exp.status) {
            failures.push(format!("{name}: exit {:?}, expected {}\n{all}", out.status.code(), exp.status));
            continue;
        }
        if exp.status == 2 {
            // A rejection always says where and what, never just "error".
            assert!(stderr.starts_with(&format!("error: {name}")), "{name}: {stderr}");
        }
        if name == "valid-base.toml" {
            assert!(stderr.is_empty(), "the base scenario has no warnings: {stderr}");
        }
        for f in &exp.fragments {
            if !all.contains(f.as_str()) {
                failures.push(format!("{name}: output lacks\n    {f}\n  got:\n{all}"));
            }
        }
    }
    assert!(failures.is_empty(), "{} of {} files failed:\n\n{}", failures.len(), files.len(), failures.join("\n\n"));
}

/// `skein run` validates first: the same files are refused before anything runs or is written.
#[test]
fn run_refuses_what_validate_refuses() {
    let tmp = tempfile::tempdir().unwrap();
    for path in corpus().iter().filter(|p| expectations(&std::fs::read_to_string(p).unwrap()).status == 2).take(12) {
        let out = Command::new(env!("CARGO_BIN_EXE_skein"))
            .args(["run", path.to_str().unwrap(), "--out", "o"])
            .current_dir(tmp.path())
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{}", path.display());
        assert!(!tmp.path().join("o").exists(), "{}: nothing is written for a bad scenario", path.display());
    }
}
