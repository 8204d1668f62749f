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
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("out/summary.json")).unwrap()).unwrap();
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

/// The browser test's tools: node, Chromium and the installed playwright-core. Without them
/// the test says so and passes, unless SKEIN_REQUIRE_BROWSER=1 (set by .ci/run, which
/// installs them).
fn browser() -> Option<PathBuf> {
    let script_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser");
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let node = Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    let missing: Vec<&str> = [
        (!node).then_some("node"),
        (!Path::new(&chromium).exists()).then_some("chromium (apt-get install chromium)"),
        (!script_dir.join("node_modules/playwright-core").exists())
            .then_some("playwright-core (npm ci --prefix crates/skein-cli/tests/browser)"),
    ]
    .into_iter()
    .flatten()
    .collect();
    if missing.is_empty() {
        return Some(script_dir);
    }
    let msg = format!("browser test needs {}", missing.join(", "));
    assert!(std::env::var("SKEIN_REQUIRE_BROWSER").as_deref() != Ok("1"), "{msg}");
    eprintln!("skipped: {msg}");
    None
}

fn in_browser(script_dir: &Path, report: &Path, name: &str, figures: usize) {
    let shots = artifacts().join(name);
    let out = Command::new("node")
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
    let Some(script_dir) = browser() else { return };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    run_report(d, &["run", "paper", "--out", "out", "--report", "--quiet"]);
    in_browser(&script_dir, &d.join("out/report.html"), "paper", 5);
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
    in_browser(&script_dir, &d.join("big/report.html"), "sphere-swap-1000", 2);
}
