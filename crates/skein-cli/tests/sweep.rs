//! `skein sweep` and `skein sweep-merge` end to end: results independent of threads and
//! shards, merges byte for byte, missing shards named, run i equal to `skein run` with run i's
//! seed, and bad `--vary` arguments rejected before any run.

mod common;

use common::{scenarios_dir, skein};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The paper's scenario cut to 4 s, with random switching (no seed of its own, so
/// `simulation.seed` changes the run), a formation switch at 2 s and two windows.
fn short_scenario(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(scenarios_dir().join("paper.toml")).unwrap();
    let periodic = "[switching]\nkind = \"periodic\"\ncycle = [\"G1\", \"G2\", \"G3\"]\ndwell_s = 3.0\n";
    assert!(text.contains(periodic));
    let text = text
        .replace(periodic, "[switching]\nkind = \"random\"\nmin_dwell_s = 0.3\nmax_dwell_s = 0.9\n")
        .replace("start_s = 20.0", "start_s = 1.5")
        .replace(
            "transition = { kind = \"smooth\", duration_s = 5.0 }",
            "transition = { kind = \"smooth\", duration_s = 1.0 }",
        )
        .replace("duration_s = 50.0", "duration_s = 4.0")
        .replace("windows = [[10.0, 20.0], [40.0, 50.0]]", "windows = [[1.0, 2.0], [3.0, 4.0]]");
    let path = dir.join("short.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// A fresh temporary folder, removed when dropped — also when the test fails.
fn tmp(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(&format!("skein-sweep-test-{name}-")).tempdir().unwrap()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "status {:?}\nstdout: {}\nstderr: {}", o.status, text(&o.stdout), text(&o.stderr));
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

const VARY: [&str; 4] = ["--vary", "safety.gamma=uniform(1,3)", "--vary", "gains.k3=normal(0.5,0.1)"];

fn sweep(dir: &Path, scenario: &Path, out: &str, extra: &[&str]) -> Output {
    let mut args = vec!["sweep", scenario.to_str().unwrap(), "--runs", "9", "--seed", "42", "--jitter", "0.2"];
    args.extend(VARY);
    args.extend(["--out", out, "--quiet"]);
    args.extend(extra);
    skein(dir, &args)
}

#[test]
fn results_do_not_depend_on_threads_or_shards() {
    let tmpdir = tmp("shards");
    let dir = tmpdir.path().to_path_buf();
    let sc = short_scenario(&dir);
    ok(&sweep(&dir, &sc, "one", &["--threads", "1"]));
    ok(&sweep(&dir, &sc, "two", &["--threads", "2"]));
    // report.html holds the figures and the tables: no wall time, no folder name.
    for f in ["runs.csv", "summary.json", "report.html"] {
        assert_eq!(read(&dir.join("one").join(f)), read(&dir.join("two").join(f)), "{f}");
    }
    let page = read(&dir.join("one/report.html"));
    assert_eq!(page.matches("<svg").count(), 4, "the four distributions inline");
    assert!(!page.contains("<script"), "a sweep's page is static");
    assert!(page.contains("The 9 runs closest to collision"));
    for f in [
        "timing.csv",
        "min_distance_hist.svg",
        "min_distance_cdf.svg",
        "tracking_error_hist.svg",
        "tracking_error_cdf.svg",
    ] {
        assert!(dir.join("one").join(f).is_file(), "{f}");
    }
    let runs = read(&dir.join("one/runs.csv"));
    assert_eq!(runs.lines().count(), 10);
    assert!(runs.starts_with(
        "run,seed,safety.gamma,gains.k3,status,min_distance_m,violations,violation_episodes,infeasible_steps,\
         failed_steps,\"tracking_max_m[1,2)\",\"tracking_max_m[3,4)\",final_tracking_error_m,deadlock_events,\
         max_position_error_m,max_velocity_error_mps,max_wind_mps2,messages_lost,max_message_age_s,terms_without_message\n"
    ));
    assert!(!runs.contains("wall"), "no wall time in runs.csv");
    let summary: serde_json::Value = serde_json::from_str(&read(&dir.join("one/summary.json"))).unwrap();
    assert_eq!(summary["counts"]["runs"], 9);
    assert_eq!(summary["base_seed"], 42);
    assert_eq!(summary["figures"][0]["name"], "min_distance_m");

    // Four shards into one folder, merged: the same bytes.
    for k in 0..4 {
        ok(&sweep(&dir, &sc, "sharded", &["--shard", &format!("{k}/4"), "--threads", "1"]));
    }
    for k in 0..4 {
        assert!(dir.join(format!("sharded/shard-{k}-of-4/shard.json")).is_file());
    }
    ok(&skein(&dir, &["sweep-merge", "sharded", "--quiet"]));
    for f in ["runs.csv", "summary.json", "report.html"] {
        assert_eq!(read(&dir.join("one").join(f)), read(&dir.join("sharded").join(f)), "merged {f}");
    }
    assert_eq!(read(&dir.join("sharded/timing.csv")).lines().count(), 10);

    // The environment picks the same shard as --shard: Slurm (ids from 10) and Kubernetes.
    let env_sweep = |out: &str, vars: &[(&str, &str)]| {
        let mut args = vec!["sweep", sc.to_str().unwrap(), "--runs", "9", "--seed", "42", "--jitter", "0.2"];
        args.extend(VARY);
        args.extend(["--out", out, "--quiet"]);
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_skein"));
        cmd.args(&args).current_dir(&dir);
        for v in [
            "SLURM_ARRAY_TASK_ID",
            "SLURM_ARRAY_TASK_COUNT",
            "SLURM_ARRAY_TASK_MIN",
            "SLURM_ARRAY_TASK_STEP",
            "JOB_COMPLETION_INDEX",
            "SKEIN_SHARD_COUNT",
        ] {
            cmd.env_remove(v);
        }
        cmd.envs(vars.iter().copied());
        cmd.output().unwrap()
    };
    let slurm = [("SLURM_ARRAY_TASK_ID", "11"), ("SLURM_ARRAY_TASK_COUNT", "4"), ("SLURM_ARRAY_TASK_MIN", "10")];
    ok(&env_sweep("slurm", &slurm));
    assert_eq!(read(&dir.join("slurm/shard-1-of-4/runs.csv")), read(&dir.join("sharded/shard-1-of-4/runs.csv")));
    ok(&env_sweep("k8s", &[("JOB_COMPLETION_INDEX", "2"), ("SKEIN_SHARD_COUNT", "4")]));
    assert_eq!(read(&dir.join("k8s/shard-2-of-4/runs.csv")), read(&dir.join("sharded/shard-2-of-4/runs.csv")));
    let o = env_sweep("bad-env", &[("JOB_COMPLETION_INDEX", "x"), ("SKEIN_SHARD_COUNT", "4")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("JOB_COMPLETION_INDEX=\"x\""), "{}", text(&o.stderr));
    // Slurm's and Kubernetes' variables at once: refused, naming both, before anything runs.
    let both = [slurm[0], slurm[1], ("JOB_COMPLETION_INDEX", "2"), ("SKEIN_SHARD_COUNT", "4")];
    let o = env_sweep("both", &both);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o.stderr));
    let e = text(&o.stderr);
    assert!(e.contains("SLURM_ARRAY_TASK_ID=\"11\"") && e.contains("JOB_COMPLETION_INDEX=\"2\""), "{e}");
    assert!(!dir.join("both").exists(), "nothing written");

    // A shard's table edited by hand after it ran: the merge refuses it, naming the shard and
    // the file, and writes nothing.
    for (file, edit) in [("runs.csv", 5), ("timing.csv", 2)] {
        let edited = dir.join(format!("edited-{file}"));
        for k in 0..4 {
            let (from, to) = (dir.join(format!("sharded/shard-{k}-of-4")), edited.join(format!("shard-{k}-of-4")));
            std::fs::create_dir_all(&to).unwrap();
            for f in ["runs.csv", "timing.csv", "shard.json"] {
                std::fs::copy(from.join(f), to.join(f)).unwrap();
            }
        }
        let path = edited.join("shard-1-of-4").join(file);
        let mut lines: Vec<String> = read(&path).lines().map(str::to_string).collect();
        let mut cells: Vec<String> = lines[1].split(',').map(str::to_string).collect();
        cells[edit] = "9.5".into();
        lines[1] = cells.join(",");
        std::fs::write(&path, lines.join("\n") + "\n").unwrap();
        let o = skein(&dir, &["sweep-merge", edited.to_str().unwrap()]);
        let e = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{file}: {e}");
        assert!(e.contains(&format!("shard-1-of-4/{file}: shard 1 of 4's {file} is not the one it wrote")), "{e}");
        assert!(!edited.join("summary.json").exists() && !edited.join("runs.csv").exists(), "{file}: nothing written");
    }

    // A missing shard: the merge names it and its runs and writes nothing.
    let partial = dir.join("partial");
    std::fs::create_dir_all(&partial).unwrap();
    for k in [0, 1, 2] {
        let from = dir.join(format!("sharded/shard-{k}-of-4"));
        let to = partial.join(format!("shard-{k}-of-4"));
        std::fs::create_dir_all(&to).unwrap();
        for f in ["runs.csv", "timing.csv", "shard.json"] {
            std::fs::copy(from.join(f), to.join(f)).unwrap();
        }
    }
    let o = skein(&dir, &["sweep-merge", "partial"]);
    assert_eq!(o.status.code(), Some(1));
    let e = text(&o.stderr);
    assert!(e.contains("missing 1 of 4 shards (3): runs 3, 7 of 9 are not there"), "{e}");
    assert!(!partial.join("summary.json").exists() && !partial.join("runs.csv").exists());
    // The shards present are untouched and still valid.
    assert_eq!(read(&partial.join("shard-0-of-4/runs.csv")), read(&dir.join("sharded/shard-0-of-4/runs.csv")));
    // With --allow-missing: the runs there, and the summary says what is missing.
    ok(&skein(&dir, &["sweep-merge", "partial", "--allow-missing", "--quiet"]));
    let s: serde_json::Value = serde_json::from_str(&read(&partial.join("summary.json"))).unwrap();
    assert_eq!(s["missing"]["runs"], 2);
    assert_eq!(s["missing"]["shards"], serde_json::json!([3]));
    assert_eq!(s["counts"]["runs"], 7);

    // Duplicate and conflicting shards are refused.
    let o = skein(&dir, &["sweep-merge", "sharded/shard-0-of-4", "partial/shard-0-of-4", "--out", "dup"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("shard 0 of 4 is given twice"), "{}", text(&o.stderr));
    let mut args = vec!["sweep", sc.to_str().unwrap(), "--runs", "9", "--seed", "43", "--shard", "3/4"];
    args.extend(["--out", "other", "--quiet", "--jitter", "0.2"]);
    args.extend(VARY);
    ok(&skein(&dir, &args));
    let o = skein(&dir, &["sweep-merge", "partial", "other", "--out", "mixed"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("shards of different sweeps: base_seed: 42 vs 43"), "{}", text(&o.stderr));
    assert!(!dir.join("mixed").exists());
}

/// The raw text of `"key": VALUE` in a JSON file.
fn json_raw(json: &str, key: &str) -> String {
    let at = json.find(&format!("\"{key}\": ")).unwrap_or_else(|| panic!("{key} in {json}")) + key.len() + 4;
    json[at..].split([',', '\n']).next().unwrap().to_string()
}

#[test]
fn run_i_is_skein_run_with_run_is_seed() {
    let tmpdir = tmp("seed");
    let dir = tmpdir.path().to_path_buf();
    let sc = short_scenario(&dir);
    ok(&skein(&dir, &["sweep", sc.to_str().unwrap(), "--runs", "3", "--seed", "5", "--out", "s", "--quiet"]));
    let runs = read(&dir.join("s/runs.csv"));
    let header: Vec<&str> = runs.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "min_distance_m").unwrap();
    let base = read(&sc);
    let mut distinct = std::collections::HashSet::new();
    for line in runs.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (i, seed, min_d) = (f[0], f[1], f[col]);
        distinct.insert(min_d.to_string());
        let file = dir.join(format!("run{i}.toml"));
        std::fs::write(&file, base.replace("[simulation]\n", &format!("[simulation]\nseed = {seed}\n"))).unwrap();
        let out = format!("run{i}");
        ok(&skein(&dir, &["run", file.to_str().unwrap(), "--out", &out, "--quiet", "--no-trajectory", "--no-figures"]));
        let summary = read(&dir.join(&out).join("summary.json"));
        assert_eq!(json_raw(&summary, "min_distance_m"), min_d, "run {i} (seed {seed})");
    }
    assert!(distinct.len() > 1, "the seed changes the random switching, so the runs differ: {runs}");
}

#[test]
fn bad_vary_arguments_fail_before_any_run() {
    let tmpdir = tmp("bad");
    let dir = tmpdir.path().to_path_buf();
    let sc = short_scenario(&dir);
    let scs = sc.to_str().unwrap();
    let fail = |vary: &str| {
        let o = skein(&dir, &["sweep", scs, "--runs", "5", "--seed", "1", "--vary", vary, "--out", "never"]);
        assert_eq!(o.status.code(), Some(2), "{vary}: {}", text(&o.stderr));
        assert!(!dir.join("never").exists(), "{vary}: no output written");
        text(&o.stderr)
    };
    let line_of = |key: &str| read(&sc).lines().position(|l| l.starts_with(key)).unwrap() + 1;

    // Malformed distributions: command-line errors naming --vary.
    for (vary, what) in [
        ("safety.gamma=uniform(3,1)", "uniform(a,b) needs a < b, found a = 3, b = 1"),
        ("safety.gamma=normal(0,-1)", "s ≥ 0, found s = -1"),
        ("safety.gamma=choice()", "choice() needs at least one value"),
        ("safety.gamma=foo(1)", "unknown distribution `foo`"),
        ("safety.gamma=uniform(1,two)", "argument 2: `two` is not a number"),
        ("safety.gamma", "expected KEY=DIST"),
        ("safety..gamma=uniform(1,2)", "empty key segment"),
    ] {
        let e = fail(vary);
        assert!(e.contains("--vary") && e.contains(what), "{vary}: {e}");
    }

    // Keys: unknown (with a did-you-mean), through a non-table, not numeric, out of range.
    let e = fail("safety.gamam=uniform(1,3)");
    assert!(e.contains("--vary safety.gamam=uniform(1,3)") && e.contains("did you mean `gamma`?"), "{e}");
    let e = fail("gains.k1.x=uniform(1,3)");
    assert!(e.contains("gains.k1.x: gains.k1 is a number (1), not a table"), "{e}");
    let e = fail("safety.cbf=uniform(1,3)");
    assert!(e.contains("safety.cbf: is a string (\"second-order\"), not a number"), "{e}");
    let e = fail("agents[9].p[0]=uniform(0,1)");
    assert!(e.contains("index 9 is out of range: agents has 5 elements"), "{e}");
    let e = fail("simulation.seed=choice(1,2)");
    assert!(e.contains("vary --seed instead"), "{e}");

    // A value out of range: the diagnostic a bad key gets, placed in the file, naming --vary.
    let e = fail("safety.gamma=uniform(-1,3)");
    let l = line_of("gamma = ");
    assert!(e.contains(&format!("short.toml:{l}:9: safety.gamma:")), "{e}");
    assert!(e.contains("value -1.0 from `--vary safety.gamma=uniform(-1,3)`, its lower end"), "{e}");
    let e = fail("phases[1].start_s=choice(1.5,0)");
    assert!(
        e.contains("phases[1].start_s")
            && e.contains("value 0 from `--vary phases[1].start_s=choice(1.5,0)`, choice 2"),
        "{e}"
    );
    // An integer key: uniform draws are not integers; choice keeps them.
    let e = fail("simulation.record_every=uniform(1,3)");
    assert!(e.contains("simulation.record_every") && e.contains("expected a non-negative integer"), "{e}");
    ok(&skein(
        &dir,
        &[
            "sweep",
            scs,
            "--runs",
            "2",
            "--seed",
            "1",
            "--vary",
            "simulation.record_every=choice(1,2)",
            "--out",
            "int",
            "--quiet",
        ],
    ));
    // A key the file leaves at its default is known to the format: it can be varied.
    ok(&skein(
        &dir,
        &[
            "sweep",
            scs,
            "--runs",
            "2",
            "--seed",
            "1",
            "--vary",
            "safety.accel_max=uniform(20,30)",
            "--out",
            "opt",
            "--quiet",
        ],
    ));
}
