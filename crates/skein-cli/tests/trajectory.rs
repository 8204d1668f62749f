//! trajectory.csv holds exactly the run: every value parses back to the very f64 of an
//! independent in-process run of the same scenario.

use skein::sim::{Frame, Observer};
use skein_cli::load;
use std::path::Path;
use std::process::Command;

/// Rows as the library produced them: t, topology (1-based), then per agent p, v, u, û, r.
#[derive(Default)]
struct Rows(Vec<(f64, usize, Vec<f64>)>);

impl Observer for Rows {
    fn frame(&mut self, f: &Frame<'_>) {
        let mut v = Vec::new();
        for i in 0..f.p.len() {
            for q in [f.p[i], f.v[i], f.u[i], f.u_hat[i], f.r[i].p] {
                v.extend(q.iter().copied());
            }
        }
        self.0.push((f.t, f.mode + 1, v));
    }
}

fn check_against_library(args: &[&str], scenario: &str, duration: f64, cbf: bool) {
    let tmp = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_skein"))
        .args(args)
        .args(["--out", "o", "--quiet", "--duration", &duration.to_string()])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let (_, sc) =
        load::load_with(scenario, load::Overrides { duration_s: Some(duration), ..Default::default() }).unwrap();
    let sc = skein::scenario::Scenario { safety: skein::safety::SafetySettings { enabled: cbf, ..sc.safety }, ..sc };
    let system = sc.build().unwrap();
    let mut want = Rows::default();
    system.run(&mut want);

    let text = std::fs::read_to_string(Path::new(tmp.path()).join("o/trajectory.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let agents = system.agents();
    assert_eq!(header.len(), 2 + 15 * agents);
    assert_eq!(&header[..5], ["t_s", "topology", "p1_x", "p1_y", "p1_z"]);
    assert_eq!(header[2 + 15 * agents - 1], format!("r{agents}_z"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), want.0.len(), "one row per frame");
    assert!(rows.len() >= 1000, "a run long enough to span more than one chunk of the writer");
    for (k, (line, (t, mode, values))) in rows.iter().zip(&want.0).enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), header.len(), "row {k}");
        assert_eq!(cells[0].parse::<f64>().unwrap().to_bits(), t.to_bits(), "row {k} t: {}", cells[0]);
        assert_eq!(cells[1].parse::<usize>().unwrap(), *mode, "row {k} topology");
        for (c, (cell, v)) in cells[2..].iter().zip(values).enumerate() {
            let got: f64 = cell.parse().unwrap_or_else(|e| panic!("row {k} column {}: {cell:?}: {e}", c + 2));
            assert_eq!(got.to_bits(), v.to_bits(), "row {k} column {} ({}): {cell} vs {v}", c + 2, header[c + 2]);
        }
    }
}

#[test]
fn paper_trajectory_is_bit_exact() {
    check_against_library(&["run", "paper"], "paper", 20.0, true);
}

#[test]
fn paper_without_filter_trajectory_is_bit_exact() {
    check_against_library(&["run", "paper", "--no-cbf"], "paper", 10.0, false);
}

/// A write error (here a full disk) is an error naming the file, not a short file.
#[cfg(target_os = "linux")]
#[test]
fn trajectory_write_error_is_reported() {
    let tmp = tempfile::tempdir().unwrap();
    std::os::unix::fs::symlink("/dev/full", tmp.path().join("trajectory.csv")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_skein"))
        .args(["run", "paper", "--duration", "2", "--quiet", "--out", "."])
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("cannot write") && err.contains("trajectory.csv"), "{err}");
}
