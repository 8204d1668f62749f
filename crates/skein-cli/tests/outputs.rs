//! Output files are whole or absent (issue 11): a run that fails while writing leaves no
//! truncated file under a real name and no temporary file, and its error names the real file.

use std::path::Path;
use std::process::Command;

mod common;
use common::*;

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// Every file in `dir` is whole: summary.json and timing.json parse, scenario.toml is a whole
/// TOML document, each figure is a closed SVG document, trajectory.csv has a row per step after
/// its header; nothing else is there.
fn assert_all_whole(dir: &Path, steps: usize) {
    for name in names(dir) {
        let text = std::fs::read_to_string(dir.join(&name)).unwrap();
        match name.as_str() {
            "summary.json" | "timing.json" => {
                serde_json::from_str::<serde_json::Value>(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            "scenario.toml" => {
                text.parse::<toml::Table>().unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            "trajectory.csv" => assert_eq!(text.lines().count(), 1 + steps + 1, "{name}: rows"),
            n if n.ends_with(".svg") => assert!(text.trim_end().ends_with("</svg>"), "{name} is cut short"),
            other => panic!("{other}: not an output (a temporary file left behind?)"),
        }
    }
}

/// A file-size limit makes writes fail partway, as a full disk does (`ulimit -f`, with
/// SIGXFSZ ignored so that the write returns EFBIG). The limit lets summary.json and the
/// topology figure through and stops trajectory.csv (megabytes).
#[cfg(unix)]
#[test]
fn a_write_failing_partway_leaves_only_whole_files() {
    let tmp = tempfile::tempdir().unwrap();
    let limited = |out: &str| {
        Command::new("sh")
            .args(["-c", "trap '' XFSZ; ulimit -f 64 && exec \"$0\" \"$@\""])
            .arg(env!("CARGO_BIN_EXE_skein"))
            .args(["run", "head-on", "--quiet", "--out", out])
            .current_dir(tmp.path())
            .output()
            .expect("sh runs")
    };
    let out = limited("o");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("error: cannot write o/trajectory.csv: File too large"), "{stderr}");
    assert!(!stderr.contains(".tmp"), "the message names the real file only: {stderr}");
    let dir = tmp.path().join("o");
    assert!(!dir.join("trajectory.csv").exists(), "no truncated trajectory.csv");
    assert!(names(&dir).contains(&"summary.json".to_string()), "{:?}", names(&dir));
    let steps = 6000; // head-on: 60 s at dt = 0.01 s
    assert_all_whole(&dir, steps);

    // Over a complete earlier run, a failing one keeps the earlier files whole.
    let full = skein(tmp.path(), &["run", "head-on", "--quiet", "--out", "p"]);
    assert!(full.status.success(), "{}", String::from_utf8_lossy(&full.stderr));
    assert_all_whole(&tmp.path().join("p"), steps);
    let out = limited("p");
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(names(&tmp.path().join("p")).len(), 9);
    assert_all_whole(&tmp.path().join("p"), steps);
}

/// A folder the run may not write into: the error names the first file, nothing is left.
/// Root ignores a folder's mode (CAP_DAC_OVERRIDE), as CI's root does: there the run is started
/// by `setpriv` (util-linux) with that capability (and CAP_DAC_READ_SEARCH) dropped from its
/// bounding set, so that the mode applies to it as to any user. Never skipped.
#[cfg(unix)]
#[test]
fn a_read_only_folder_is_an_error_naming_the_file() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("o");
    std::fs::create_dir(&dir).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o555)).unwrap();
    let enforced = std::fs::write(dir.join("probe"), "").is_err();
    let _ = std::fs::remove_file(dir.join("probe"));
    let args = ["run", "head-on", "--quiet", "--duration", "1", "--out", "o"];
    let mut cmd = if enforced {
        Command::new(env!("CARGO_BIN_EXE_skein"))
    } else {
        let mut c = Command::new("setpriv");
        c.args(["--bounding-set=-dac_override,-dac_read_search", "--", env!("CARGO_BIN_EXE_skein")]);
        c
    };
    let out = cmd.args(args).current_dir(tmp.path()).output().unwrap_or_else(|e| {
        panic!("permissions are not enforced for this user (root?), and setpriv (util-linux), which drops that privilege for the run, cannot start: {e}")
    });
    let stderr = String::from_utf8_lossy(&out.stderr);
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("error: cannot create o/trajectory.csv: Permission denied"), "{stderr}");
    assert!(names(&dir).is_empty(), "{:?}", names(&dir));
}

/// `skein init` onto a full device: written in place (a device is not replaced), and the
/// error names it.
#[cfg(target_os = "linux")]
#[test]
fn init_onto_a_full_device_names_it() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["init", "/dev/full", "--force"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.starts_with("error: cannot write /dev/full: No space left on device"), "{stderr}");
    use std::os::unix::fs::FileTypeExt;
    assert!(Path::new("/dev/full").metadata().unwrap().file_type().is_char_device(), "still the device");
}

/// `skein init` writes the file whole, with the usual permissions, and leaves no temporary.
#[test]
fn init_writes_one_whole_file() {
    let tmp = tempfile::tempdir().unwrap();
    let out = skein(tmp.path(), &["init", "s.toml", "--template", "full"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(names(tmp.path()), ["s.toml"]);
    let text = std::fs::read_to_string(tmp.path().join("s.toml")).unwrap();
    let shown = String::from_utf8(skein(tmp.path(), &["init", "-", "--template", "full"]).stdout).unwrap();
    let name_line = shown.lines().find(|l| l.starts_with("name = ")).unwrap();
    assert_eq!(text, shown.replacen(name_line, "name = \"s\"", 1), "the whole template, named after the file");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::File::create(tmp.path().join("plain")).unwrap();
        let mode = |n: &str| std::fs::metadata(tmp.path().join(n)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode("s.toml"), mode("plain"), "as File::create makes them, not 0600");
    }
}
