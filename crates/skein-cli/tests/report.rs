//! `skein run --report` and `skein report`: report.html, one self-contained file, checked as a
//! file here and in headless Chromium (tests/browser/report.mjs) when the browser is installed.

mod common;

use common::skein;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn run_report(dir: &Path, args: &[&str]) -> String {
    let out = skein(dir, args);
    assert!(out.status.success(), "{}", stderr(&out));
    std::fs::read_to_string(dir.join("out/report.html")).expect("report.html written")
}

/// The page's text outside its embedded scripts (what the browser parses as markup).
fn markup(html: &str) -> String {
    let mut out = String::new();
    let mut rest = html;
    while let Some(i) = rest.find("<script") {
        out.push_str(&rest[..i]);
        let end = rest[i..].find("</script>").expect("every script is closed") + i + "</script>".len();
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

#[test]
fn paper_report_is_one_small_file_with_every_figure_and_the_replay() {
    let dir = tempfile::tempdir().unwrap();
    let html = run_report(dir.path(), &["run", "paper", "--out", "out", "--report", "--quiet"]);
    assert!(html.len() < 5 * 1024 * 1024, "report.html is {} bytes", html.len());
    // Every figure the run drew is in the page, whole.
    let mut figures = 0;
    for e in std::fs::read_dir(dir.path().join("out")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "svg") {
            let svg = std::fs::read_to_string(&p).unwrap();
            let body = &svg[svg.find("<svg").unwrap()..];
            assert!(html.contains(body), "{} is not inline", p.display());
            figures += 1;
        }
    }
    assert_eq!(figures, 5, "Figs. 2–6 of the paper");
    // The replay: its data, three.js (r169) and the app, each once.
    for id in ["skein-data", "three-src", "orbit-src"] {
        assert_eq!(html.matches(&format!("id=\"{id}\"")).count(), 1, "{id}");
    }
    assert!(html.contains("const t=\"169\""), "three.js r169 is embedded");
    // Nothing outside the page: no external script, style sheet, image or frame, and a content
    // policy that forbids fetching anything.
    let m = markup(&html);
    for tag in ["<link", "<iframe", "<img", "<object", "<embed", " src="] {
        assert!(!m.contains(tag), "the markup has {tag}");
    }
    assert!(m.contains("default-src 'none'"));
    // The summary, in the terminal's words and on its card, and the analysis verdict.
    let s = common::summary(&dir.path().join("out"));
    let (d, pair, at) = (s["min_distance_m"].as_f64().unwrap(), &s["min_distance_pair"], &s["min_distance_time_s"]);
    let (i, j) = (&pair[0], &pair[1]);
    let at = at.as_f64().unwrap();
    assert_eq!(s["measured"], "continuous (exact under zero-order hold)");
    assert!(m.contains(&format!("{d:.4} m between UAVs {i} and {j} at t = {at:.4} s")), "the run's summary text");
    assert!(m.contains(&format!("{d:.4} m (UAVs {i} and {j}, t = {at:.4} s")), "the closest-pair card");
    assert!(m.contains("between samples too (exact under zero-order hold)"), "the measurement card");
    assert!(m.contains("Exponentially stable under any switching"), "the analysis verdict");
    // The data say what the run did: every sample inside the run, the last at its end.
    let data = &html[html.find("id=\"skein-data\">").unwrap() + 16..];
    let data: serde_json::Value = serde_json::from_str(&data[..data.find("</script>").unwrap()]).unwrap();
    let t = data["samples"]["t"].as_array().unwrap();
    assert!(t.len() > 1000 && t.len() <= 2000, "{}", t.len());
    assert_eq!(t.last().unwrap().as_f64(), Some(50.0));
    assert_eq!(data["topologies"].as_array().unwrap().len(), 3);
    assert_eq!(data["samples"]["agents"], 5);
}

/// `skein report DIR` from the outputs gives the very page `run --report` wrote: the samples
/// read back from trajectory.csv are the ones the run kept.
#[test]
fn report_from_the_outputs_equals_the_runs_own() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["run", "hard-switch", "--out", "out", "--report", "--quiet", "--duration", "12"];
    let spec = common::scenarios_dir().join("hard-switch.toml");
    let mut args: Vec<&str> = args.to_vec();
    let spec = spec.display().to_string();
    args[1] = &spec;
    let live = run_report(dir.path(), &args);
    std::fs::remove_file(dir.path().join("out/report.html")).unwrap();
    let out = skein(dir.path(), &["report", "out"]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The run's warnings were printed when it ran, not again.
    assert!(!stderr(&out).contains("warning"), "{}", stderr(&out));
    let again = std::fs::read_to_string(dir.path().join("out/report.html")).unwrap();
    assert!(live == again, "skein report differs from run --report");
}

#[test]
fn report_names_what_is_missing_and_leaves_out_stale_figures() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = skein(d, &["report", "nowhere"]);
    assert_eq!(out.status.code(), Some(1));
    let e = stderr(&out);
    assert!(e.contains("nowhere/summary.json") && e.contains("is nowhere the output folder of `skein run`?"), "{e}");

    let out = skein(d, &["run", "paper", "--out", "out", "--quiet", "--duration", "2", "--no-trajectory"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = skein(d, &["report", "out"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("has no trajectory.csv"), "{}", stderr(&out));

    // A run into the folder with fewer figures: the earlier run's extra figure is left out.
    std::fs::write(d.join("out/fig9_old.svg"), "<svg></svg>").unwrap();
    let old = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
    std::fs::File::options().write(true).open(d.join("out/fig9_old.svg")).unwrap().set_modified(old).unwrap();
    let out = skein(d, &["run", "paper", "--out", "out", "--quiet", "--duration", "2"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = skein(d, &["report", "out"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("fig9_old.svg is older than summary.json"), "{}", stderr(&out));
    let html = std::fs::read_to_string(d.join("out/report.html")).unwrap();
    assert!(!html.contains("fig9_old.svg") && html.contains("fig3_distances.svg"));

    // A summary from another run than the scenario: refused.
    let summary = d.join("out/summary.json");
    let text = std::fs::read_to_string(&summary).unwrap().replace("\"agents\": 5", "\"agents\": 6");
    std::fs::write(&summary, text).unwrap();
    let out = skein(d, &["report", "out"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("they are not from the same run"), "{}", stderr(&out));
}

/// Where the browser test keeps its screenshots.
fn artifacts() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("report-browser");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The Chromium the browser test drives: `$SKEIN_CHROMIUM` when set (it must be there), else
/// the first of `chromium`, `chromium-browser` on PATH. The error says what was looked for.
fn find_chromium() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("SKEIN_CHROMIUM").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        return if p.is_file() {
            Ok(p)
        } else {
            Err(format!("chromium: SKEIN_CHROMIUM={} is not a file", p.display()))
        };
    }
    let names = ["chromium", "chromium-browser"];
    let path = std::env::var_os("PATH").unwrap_or_default();
    for dir in std::env::split_paths(&path) {
        for name in names {
            let p = dir.join(name);
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    Err(format!(
        "chromium: none of {} on PATH (apt-get install chromium, or set SKEIN_CHROMIUM to its executable)",
        names.join(", ")
    ))
}

/// The browser test's tools: node, Chromium and the installed playwright-core, as (the
/// script's folder, Chromium). Without them the test says so and passes, unless
/// SKEIN_REQUIRE_BROWSER=1 (set by .ci/run, which installs them).
fn browser() -> Option<(PathBuf, PathBuf)> {
    let script_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser");
    let chromium = find_chromium();
    let node = Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    let missing: Vec<String> = [
        (!node).then(|| "node".to_string()),
        chromium.as_ref().err().cloned(),
        (!script_dir.join("node_modules/playwright-core").exists())
            .then(|| "playwright-core (npm ci --prefix crates/skein-cli/tests/browser)".to_string()),
    ]
    .into_iter()
    .flatten()
    .collect();
    if let (true, Ok(chromium)) = (missing.is_empty(), chromium) {
        return Some((script_dir, chromium));
    }
    let msg = format!("browser test needs {}", missing.join("; "));
    assert!(std::env::var("SKEIN_REQUIRE_BROWSER").as_deref() != Ok("1"), "SKEIN_REQUIRE_BROWSER=1 but the {msg}");
    eprintln!("skipped: {msg}");
    None
}

fn in_browser((script_dir, chromium): &(PathBuf, PathBuf), report: &Path, name: &str, figures: usize) {
    let shots = artifacts().join(name);
    let out = Command::new("node")
        .env("SKEIN_CHROMIUM", chromium)
        .arg(script_dir.join("report.mjs"))
        .arg(report)
        .arg(&shots)
        .args(["--figures", &figures.to_string()])
        .output()
        .expect("node runs");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    eprintln!("{text}");
    assert!(out.status.success(), "{name}: {text}");
    assert!(shots.with_file_name(format!("{name}-page.png")).exists());
}

#[test]
fn reports_load_and_play_in_headless_chromium() {
    let Some(tools) = browser() else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    run_report(d, &["run", "paper", "--out", "out", "--report", "--quiet"]);
    in_browser(&tools, &d.join("out/report.html"), "paper", 5);
    // 1000 agents: instanced meshes, no trails, the closest-pair figure only.
    let out = skein(
        d,
        &[
            "run",
            "sphere-swap",
            "--agents",
            "1000",
            "--out",
            "big",
            "--report",
            "--quiet",
            "--no-trajectory",
            "--duration",
            "12",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    in_browser(&tools, &d.join("big/report.html"), "sphere-swap-1000", 2);
}

/// `skein report` of a folder whose files are not one run's (issue 23): a trajectory.csv with
/// a frame deleted, duplicated or moved, a value that is not finite (NaN, or 1e400, which
/// reads as inf), an edited scenario.toml, or a summary.json whose `record_every` is not the
/// scenario's. Each is refused (status 1) naming the file and what does not fit, and no page
/// is written; the untouched folder, and a run that diverged, give their page.
#[test]
fn report_refuses_files_that_are_not_from_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = skein(d, &["run", "paper", "--duration", "10", "--out", "base", "--quiet", "--no-figures"]);
    assert!(out.status.success(), "{}", stderr(&out));
    // summary.json names its scenario.toml by FNV-1a 64, computed here from its definition.
    let fnv = std::fs::read(d.join("base/scenario.toml"))
        .unwrap()
        .iter()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    assert_eq!(common::summary(&d.join("base"))["scenario_fnv1a64"], format!("{fnv:016x}"));
    let base_csv = std::fs::read_to_string(d.join("base/trajectory.csv")).unwrap();
    let lines: Vec<&str> = base_csv.lines().collect();
    assert_eq!(lines.len(), 1 + 1001, "the header and steps 0..=1000");
    let set_cell = |line: &str, k: usize, v: &str| {
        let mut c: Vec<&str> = line.split(',').collect();
        c[k] = v;
        c.join(",")
    };
    let t_of = |line: &str| line.split(',').next().unwrap().to_string();
    // Line 300 of the file is step 298.
    let with_lines = |f: &dyn Fn(&mut Vec<String>)| {
        let mut v: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        f(&mut v);
        v.join("\n") + "\n"
    };
    // The t of step k as the file writes it (`k·dt`, shortest decimal), and column names.
    let t = |k: usize| t_of(lines[k + 1]);
    let header: Vec<&str> = lines[0].split(',').collect();
    let cases: Vec<(&str, String, String)> = vec![
        (
            "row-deleted",
            with_lines(&|v| drop(v.remove(299))),
            format!(
                "trajectory.csv:300: t = {} s, but frame 298 of the run is step 298 (t = {} s); this is later: a \
                 frame before this line is missing or out of order",
                t(299),
                t(298)
            ),
        ),
        (
            "nan",
            with_lines(&|v| v[299] = set_cell(&v[299], 2, "NaN")),
            format!("trajectory.csv:300: column 3 ({}) is `NaN`, not a finite number", header[2]),
        ),
        (
            "1e400",
            with_lines(&|v| v[299] = set_cell(&v[299], 5, "1e400")),
            format!("trajectory.csv:300: column 6 ({}) is `1e400`, not a finite number", header[5]),
        ),
        (
            "duplicated-time",
            with_lines(&|v| {
                let t = t_of(&v[299]);
                v[300] = set_cell(&v[300], 0, &t)
            }),
            format!(
                "trajectory.csv:301: t = {} s, but frame 299 of the run is step 299 (t = {} s); this is the time of \
                 the line before: a frame is duplicated",
                t(298),
                t(299)
            ),
        ),
        ("swapped", with_lines(&|v| v.swap(299, 300)), format!("trajectory.csv:300: t = {} s, but frame 298", t(299))),
        (
            "cut-short",
            with_lines(&|v| v.truncate(900)),
            "trajectory.csv: 899 frames, but summary.json and scenario.toml say the run recorded 1001 frames, every \
             step of 0.01 s from t = 0 to step 1000 (t = 10 s)"
                .into(),
        ),
    ];
    let copy = |name: &str| {
        let to = d.join(name);
        std::fs::create_dir_all(&to).unwrap();
        for f in ["summary.json", "timing.json", "scenario.toml", "trajectory.csv"] {
            std::fs::copy(d.join("base").join(f), to.join(f)).unwrap();
        }
        to
    };
    let refused = |name: &str, want: &str| {
        let out = skein(d, &["report", name]);
        let e = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{name}: {e}");
        assert!(e.contains(&format!("{name}/")) && e.contains(want), "{name}: expected `{want}` in\n{e}");
        assert!(!d.join(name).join("report.html").exists(), "{name}: no page");
    };
    for (name, csv, want) in &cases {
        std::fs::write(copy(name).join("trajectory.csv"), csv).unwrap();
        refused(name, want);
    }
    // The scenario edited (γ = 2 → 3): not the one the summary was written from.
    let g = copy("gamma");
    let toml = std::fs::read_to_string(g.join("scenario.toml")).unwrap();
    assert!(toml.contains("gamma = 2.0"), "{toml}");
    std::fs::write(g.join("scenario.toml"), toml.replace("gamma = 2.0", "gamma = 3.0")).unwrap();
    refused("gamma", "gamma/scenario.toml is not the scenario gamma/summary.json was written from");
    // A summary without the hash (an older skein's, or edited): it cannot vouch for the scenario.
    let old = copy("unhashed");
    let text = std::fs::read_to_string(old.join("summary.json")).unwrap();
    let hash_line = text.lines().find(|l| l.contains("\"scenario_fnv1a64\"")).expect("summary.json has the hash");
    let text = text.replace(&format!(",\n{hash_line}"), "").replace(&format!("{hash_line}\n"), "");
    std::fs::write(old.join("summary.json"), text).unwrap();
    refused("unhashed", "unhashed/summary.json has no scenario_fnv1a64");
    // A record_every the summary says skein chose, that the scenario does not have.
    let re = copy("record-every");
    let text = std::fs::read_to_string(re.join("summary.json")).unwrap();
    let text = text.replacen("{\n", "{\n  \"record_every\": 7,\n", 1);
    std::fs::write(re.join("summary.json"), text).unwrap();
    refused("record-every", "says skein chose record_every = 7, but record-every/scenario.toml records every step");

    // The folder as the run left it: a page.
    let out = skein(d, &["report", "base"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(d.join("base/report.html").exists());
    // A run recorded every 7 steps: the last frame is its last step, off that grid.
    let every7 = d.join("every7.toml");
    let paper = std::fs::read_to_string(common::scenarios_dir().join("paper.toml")).unwrap();
    std::fs::write(&every7, paper.replace("[simulation]\n", "[simulation]\nrecord_every = 7\n")).unwrap();
    let out =
        skein(d, &["run", every7.to_str().unwrap(), "--duration", "10", "--out", "seven", "--quiet", "--no-figures"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = skein(d, &["report", "seven"]);
    assert!(out.status.success(), "{}", stderr(&out));
}

/// A run that diverged stopped at its first non-finite value; its folder still gives a page
/// (the frames up to the divergence, and the last may hold what was not finite).
#[test]
fn report_of_a_run_that_diverged() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let regressions = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/regressions");
    for name in ["nan_lie_k1_1e4_paper", "nan_lie_k1_1e6_paper"] {
        let spec = regressions.join(format!("{name}.toml"));
        let out = skein(d, &["run", spec.to_str().unwrap(), "--out", name, "--quiet", "--no-figures"]);
        assert_eq!(out.status.code(), Some(1), "{name}: {}", stderr(&out));
        let s = common::summary(&d.join(name));
        assert_eq!(s["status"], "diverged", "{name}");
        let out = skein(d, &["report", name]);
        assert!(out.status.success(), "{name}: {}", stderr(&out));
        assert!(d.join(name).join("report.html").exists());
    }
}
