//! `skein run --mcap FILE`: the file read back by the mcap crate's own reader and by an
//! independent one (the Python `mcap` package, `tests/python/check_mcap.py`), each compared
//! with the same run's summary.json and trajectory.csv.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Python packages the independent check needs, pinned (CI installs exactly these).
const PIP: &str = "pip install mcap==1.6.0 jsonschema==4.26.0";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Runs `skein run paper` into `dir` with `--mcap dir/run.mcap`.
fn run_paper(dir: &Path) -> PathBuf {
    let mcap = dir.join("run.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_skein"))
        .args(["run", "paper", "--quiet", "--no-figures", "--out"])
        .arg(dir)
        .arg("--mcap")
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(out.status.success(), "skein run failed: {}", String::from_utf8_lossy(&out.stderr));
    mcap
}

fn csv_rows(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(dir.join("trajectory.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_string).collect();
    (header, lines.map(|l| l.split(',').map(str::to_string).collect()).collect())
}

/// The mcap crate's reader: the summary's channels, schemas and counts, every message counted
/// per topic and against trajectory.csv's rows and times, positions decoded against the CSV.
#[test]
fn paper_mcap_reads_back_with_the_mcap_crate() {
    let dir = tempfile::tempdir().unwrap();
    let path = run_paper(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap()).unwrap();
    let (n, steps) = (summary["agents"].as_u64().unwrap() as usize, summary["steps"].as_u64().unwrap());
    let (header, rows) = csv_rows(dir.path());
    // The paper scenario records every step.
    assert_eq!(rows.len() as u64, steps + 1);

    let s = mcap::Summary::read(&bytes).unwrap().expect("a summary section");
    let mut want: BTreeMap<String, &str> = BTreeMap::new();
    for t in ["/agents", "/references", "/topology"] {
        want.insert(t.into(), "foxglove.SceneUpdate");
    }
    want.insert("/metrics".into(), "skein.Metrics");
    want.insert("/cbf".into(), "skein.Cbf");
    for i in 1..=n {
        want.insert(format!("/agents/{i}/pose"), "foxglove.PoseInFrame");
    }
    let got: BTreeMap<String, String> =
        s.channels.values().map(|c| (c.topic.clone(), c.schema.as_ref().unwrap().name.clone())).collect();
    assert_eq!(got, want.iter().map(|(k, v)| (k.clone(), v.to_string())).collect::<BTreeMap<_, _>>());
    for c in s.channels.values() {
        assert_eq!(c.message_encoding, "json", "{}", c.topic);
        assert_eq!(c.schema.as_ref().unwrap().encoding, "jsonschema", "{}", c.topic);
    }
    let stats = s.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, (want.len() * rows.len()) as u64);
    for (id, count) in &stats.channel_message_counts {
        assert_eq!(*count, rows.len() as u64, "{}", s.channels[id].topic);
    }
    assert!(s.chunk_indexes.iter().all(|c| c.compression == "lz4"), "chunks are LZ4-compressed");

    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let topic = m.channel.topic.clone();
        let k = counts.entry(topic.clone()).or_insert(0);
        let row = &rows[*k];
        *k += 1;
        let t: f64 = row[0].parse().unwrap();
        assert_eq!(m.log_time, (t * 1e9).round() as u64, "{topic}");
        assert_eq!(m.publish_time, m.log_time);
        if *k % 500 != 1 {
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        let at = |i: usize, q: &str, ax: &str| row[col(&format!("{q}{i}_{ax}"))].parse::<f64>().unwrap();
        match topic.as_str() {
            "/agents" => {
                for i in 1..=n {
                    let e = &v["entities"][i - 1];
                    assert_eq!(e["id"], format!("agent/{i}"));
                    for ax in ["x", "y", "z"] {
                        let x = e["spheres"][0]["pose"]["position"][ax].as_f64().unwrap();
                        assert_eq!(x.to_bits(), at(i, "p", ax).to_bits(), "agent {i} {ax} at t = {t}");
                    }
                }
            }
            "/metrics" => {
                assert_eq!(v["t_s"].as_f64().unwrap().to_bits(), t.to_bits());
                assert_eq!(v["topology"].to_string(), row[1], "t = {t}");
            }
            _ => {}
        }
    }
    assert_eq!(counts.len(), want.len());
    assert!(counts.values().all(|&c| c == rows.len()), "{counts:?}");

    // Nothing else in the folder but what the run writes: no temporary file left.
    let mut names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(names, ["run.mcap", "scenario.toml", "summary.json", "timing.json", "trajectory.csv"]);

    // No wall-clock time in the file: the same scenario gives the same bytes.
    let again = tempfile::tempdir().unwrap();
    assert!(std::fs::read(run_paper(again.path())).unwrap() == bytes, "the MCAP file reproduces");
}

/// The independent reader: the Python `mcap` package, through tests/python/check_mcap.py.
/// Skipped (with a line saying so) when the packages are missing, unless
/// SKEIN_REQUIRE_PYTHON=1, as CI sets.
#[test]
fn paper_mcap_reads_back_with_python_mcap() {
    let probe = Command::new("python3").args(["-c", "import mcap, jsonschema"]).output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        let why = match &probe {
            Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
            Err(e) => format!("python3: {e}"),
        };
        if std::env::var("SKEIN_REQUIRE_PYTHON").as_deref() == Ok("1") {
            panic!("SKEIN_REQUIRE_PYTHON=1 but the Python packages are missing ({why}): {PIP}");
        }
        println!("skipped: python mcap not installed ({PIP}): {why}");
        return;
    }
    for (name, file) in [("paper", "paper.toml"), ("obstacles", "obstacles.toml")] {
        let dir = tempfile::tempdir().unwrap();
        let mcap = if name == "paper" {
            run_paper(dir.path())
        } else {
            let mcap = dir.path().join("run.mcap");
            let out = Command::new(env!("CARGO_BIN_EXE_skein"))
                .args(["run", name, "--quiet", "--no-figures", "--out"])
                .arg(dir.path())
                .arg("--mcap")
                .arg(&mcap)
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            mcap
        };
        let script = repo().join("crates/skein-cli/tests/python/check_mcap.py");
        let out = Command::new("python3")
            .arg(&script)
            .arg(&mcap)
            .arg(dir.path())
            .arg(repo().join("scenarios").join(file))
            .output()
            .unwrap();
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "check_mcap.py on {name} failed:\n{stdout}{stderr}");
        assert!(stdout.starts_with("check_mcap: ok"), "{stdout}");
        println!("{name}: {}", stdout.trim());
    }
}

/// A file that cannot be written is an error naming it (exit status 1), and no file of that
/// name is left behind; a folder given as the file is refused.
#[test]
fn unwritable_mcap_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = |mcap: &Path| {
        Command::new(env!("CARGO_BIN_EXE_skein"))
            .args(["run", "head-on", "--quiet", "--no-figures", "--no-trajectory", "--out"])
            .arg(dir.path())
            .arg("--mcap")
            .arg(mcap)
            .output()
            .unwrap()
    };
    #[cfg(target_os = "linux")]
    {
        let out = run(Path::new("/dev/full"));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains("cannot write /dev/full"), "{err}");
    }
    let out = run(dir.path());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains(&dir.path().display().to_string()), "{err}");
}
