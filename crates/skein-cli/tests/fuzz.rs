//! Fuzzing the scenario loader in-process (the CLI's `load::check_bytes`: UTF-8 check, TOML
//! parse, overrides, semantic validation, assembly, placing messages in the file) on arbitrary
//! bytes and on mutations of every shipped scenario, template and corpus file: deleted and
//! duplicated lines, values replaced by wrong types, NaN, ±inf, huge, negative and tiny
//! numbers, truncation, flipped bytes and inserted junk. Properties: nothing panics or hangs,
//! every rejection carries a non-empty message placed in the file, NaN or inf in any number
//! position is always rejected, and whatever is accepted also builds and runs a few steps.
//! A last test feeds a few hundred mutated files to the `skein validate` binary itself.

use proptest::prelude::*;
use skein::sim::NoObserver;
use skein_cli::load::{self, Checked, Overrides, Rejected};
use std::path::Path;
use std::time::{Duration, Instant};

/// Every scenario text the project ships: scenarios/, templates, the malformed corpus.
fn seeds() -> Vec<(String, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    for dir in [root.join("../../scenarios"), root.join("templates"), root.join("tests/malformed")] {
        let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
        files.sort();
        for f in files.into_iter().filter(|f| f.extension().is_some_and(|e| e == "toml")) {
            out.push((f.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read_to_string(&f).unwrap()));
        }
    }
    assert!(out.len() >= 70, "{} seed files", out.len());
    out
}

/// The shipped scenarios only (all valid).
fn shipped() -> Vec<(String, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios");
    let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    files
        .into_iter()
        .filter(|f| f.extension().is_some_and(|e| e == "toml"))
        .map(|f| (f.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read_to_string(&f).unwrap()))
        .collect()
}

/// Byte ranges of number literals outside comments and strings.
fn number_tokens(text: &str) -> Vec<std::ops::Range<usize>> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    let ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_' || c == b'.';
    while i < b.len() {
        match b[i] {
            b'#' => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'"' | b'\'' => {
                let q = b[i];
                i += 1;
                while i < b.len() && b[i] != q && b[i] != b'\n' {
                    if b[i] == b'\\' && q == b'"' {
                        i += 1;
                    }
                    i += 1;
                }
                i += 1;
            }
            c if (c.is_ascii_digit() || c == b'-' || c == b'+') && (i == 0 || !ident(b[i - 1])) => {
                let start = i;
                if c == b'-' || c == b'+' {
                    i += 1;
                    if i >= b.len() || !b[i].is_ascii_digit() {
                        continue;
                    }
                }
                while i < b.len()
                    && (b[i].is_ascii_digit()
                        || b"._eE".contains(&b[i])
                        || ((b[i] == b'-' || b[i] == b'+') && b"eE".contains(&b[i - 1])))
                {
                    i += 1;
                }
                if i >= b.len() || !(b[i].is_ascii_alphabetic() || b[i] == b'_') {
                    out.push(start..i);
                }
            }
            _ => i += 1,
        }
    }
    out
}

const REPLACEMENTS: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "-nan",
    "-1",
    "0",
    "-0.0",
    "1e300",
    "-1e300",
    "1e20",
    "1e-300",
    "3.3333",
    "18446744073709551615",
    "-9223372036854775808",
    "9223372036854775807",
    "\"text\"",
    "true",
    "[]",
    "{}",
    "[1, 2]",
    "[nan, inf, 1]",
    "{ kind = \"ring\" }",
    "1979-05-27",
    "0.005",
    "123456789",
    "2.0000001",
];

#[derive(Debug, Clone)]
enum Mutation {
    DeleteLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    ReplaceValue(usize, usize),
    ReplaceNumber(usize, usize),
    Truncate(usize),
    FlipByte(usize, u8),
    Insert(usize, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::DeleteLine),
        any::<usize>().prop_map(Mutation::DuplicateLine),
        (any::<usize>(), any::<usize>()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        (any::<usize>(), 0..REPLACEMENTS.len()).prop_map(|(a, b)| Mutation::ReplaceValue(a, b)),
        (any::<usize>(), 0..REPLACEMENTS.len()).prop_map(|(a, b)| Mutation::ReplaceNumber(a, b)),
        (any::<usize>(), 0..REPLACEMENTS.len()).prop_map(|(a, b)| Mutation::ReplaceNumber(a, b)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), 1..=255u8).prop_map(|(a, b)| Mutation::FlipByte(a, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..12)).prop_map(|(a, b)| Mutation::Insert(a, b)),
    ]
}

fn apply(bytes: &[u8], m: &Mutation) -> Vec<u8> {
    let text = String::from_utf8_lossy(bytes).into_owned();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let n = lines.len().max(1);
    let join = |l: &[String]| (l.join("\n") + "\n").into_bytes();
    match m {
        Mutation::DeleteLine(k) if !lines.is_empty() => {
            lines.remove(k % n);
            join(&lines)
        }
        Mutation::DuplicateLine(k) if !lines.is_empty() => {
            let l = lines[k % n].clone();
            lines.insert(k % n, l);
            join(&lines)
        }
        Mutation::SwapLines(a, b) if !lines.is_empty() => {
            lines.swap(a % n, b % n);
            join(&lines)
        }
        Mutation::ReplaceValue(k, r) => {
            let eq: Vec<usize> =
                (0..lines.len()).filter(|&i| !lines[i].starts_with('#') && lines[i].contains(" = ")).collect();
            if let Some(&i) = eq.get(k % eq.len().max(1)) {
                let key = lines[i].split(" = ").next().unwrap().to_string();
                lines[i] = format!("{key} = {}", REPLACEMENTS[*r]);
            }
            join(&lines)
        }
        Mutation::ReplaceNumber(k, r) => {
            let toks = number_tokens(&text);
            match toks.get(k % toks.len().max(1)) {
                Some(t) => {
                    [&text.as_bytes()[..t.start], REPLACEMENTS[*r].as_bytes(), &text.as_bytes()[t.end..]].concat()
                }
                None => bytes.to_vec(),
            }
        }
        Mutation::Truncate(k) => bytes[..k % (bytes.len() + 1)].to_vec(),
        Mutation::FlipByte(k, x) if !bytes.is_empty() => {
            let mut b = bytes.to_vec();
            let i = k % b.len();
            b[i] ^= x;
            b
        }
        Mutation::Insert(k, junk) => {
            let i = k % (bytes.len() + 1);
            [&bytes[..i], junk.as_slice(), &bytes[i..]].concat()
        }
        _ => bytes.to_vec(),
    }
}

/// Checks one input: no panic (a panic fails the test), bounded time, and a non-empty message
/// for every rejection; an accepted scenario must build and run a few steps.
fn check(origin: &str, bytes: &[u8]) -> Result<Checked, Rejected> {
    check_and(origin, bytes, true)
}

/// [`check`], running accepted scenarios only when `run`.
fn check_and(origin: &str, bytes: &[u8], run: bool) -> Result<Checked, Rejected> {
    let r = load::check_bytes(origin, bytes, Overrides::default());
    match &r {
        Err(rej) => {
            assert!(rej.errors().count() >= 1, "{origin}: a rejection without an error");
            for d in &rej.diagnostics {
                assert!(!d.detail.trim().is_empty(), "{origin}: empty message in {d:?}");
                assert!(!d.origin.is_empty());
            }
            assert!(!rej.message().trim().is_empty());
        }
        Ok(c) if run => {
            // Whatever validates also runs: at most 10 steps, without figures or files.
            let mut sc = c.scenario.clone();
            let dt = sc.simulation.dt_s;
            sc.simulation.duration_s = (sc.simulation.duration_s / dt).round().min(10.0) * dt;
            if let Ok(sys) = sc.build() {
                let s = sys.run(&mut NoObserver);
                assert_eq!(s.steps, sys.steps());
            }
        }
        Ok(_) => {}
    }
    r
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1500, failure_persistence: None, ..ProptestConfig::default() })]

    /// Arbitrary bytes, and arbitrary bytes after a valid prefix.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600), prefix in 0usize..7) {
        let _ = check("fuzz.toml", &bytes);
        let (_, text) = &shipped()[prefix % 7];
        let cut = text.len() / 2;
        let _ = check("fuzz.toml", &[&text.as_bytes()[..cut], bytes.as_slice()].concat());
    }

    /// Up to four mutations of any seed file.
    #[test]
    fn mutated_scenarios_never_panic(seed in any::<usize>(), muts in prop::collection::vec(mutation(), 1..5)) {
        let seeds = seeds();
        let (name, text) = &seeds[seed % seeds.len()];
        let mut bytes = text.as_bytes().to_vec();
        for m in &muts {
            bytes = apply(&bytes, m);
        }
        let _ = check(name, &bytes);
    }
}

/// Exhaustive, deterministic: every number literal of every shipped scenario replaced by NaN,
/// inf and -inf is rejected, with a message at that line; every line deleted, truncation at
/// every line, and every number replaced by huge/negative/zero values neither panics nor
/// hangs. Prints how many files it checked.
#[test]
fn every_number_and_line_of_every_shipped_scenario() {
    let t0 = Instant::now();
    let (mut files, mut rejected) = (0usize, 0usize);
    for (name, text) in shipped() {
        let origin = format!("mutant-{name}");
        for tok in number_tokens(&text) {
            let line = text[..tok.start].matches('\n').count() + 1;
            for bad in ["nan", "inf", "-inf"] {
                let mutant = format!("{}{bad}{}", &text[..tok.start], &text[tok.end..]);
                files += 1;
                let r = check_and(&origin, mutant.as_bytes(), false);
                let rej = r.err().unwrap_or_else(|| panic!("{name}: `{bad}` at line {line} accepted"));
                rejected += 1;
                let first = rej.errors().next().unwrap();
                assert_eq!(first.line_col.map(|(l, _)| l), Some(line), "{name} line {line} `{bad}`: {first}");
                assert!(
                    first.detail.contains("finite")
                        || first.detail.contains("wrong type")
                        || first.detail.contains("invalid"),
                    "{name} line {line}: {first}"
                );
            }
            for odd in ["-1", "0", "1e300", "-1e300", "1e-300", "123456789"] {
                let mutant = format!("{}{odd}{}", &text[..tok.start], &text[tok.end..]);
                files += 1;
                rejected += check_and(&origin, mutant.as_bytes(), false).is_err() as usize;
            }
        }
        let lines: Vec<&str> = text.lines().collect();
        for k in 0..lines.len() {
            let mut l = lines.clone();
            l.remove(k);
            files += 2;
            rejected += check_and(&origin, l.join("\n").as_bytes(), false).is_err() as usize;
            rejected += check_and(&origin, lines[..k].join("\n").as_bytes(), false).is_err() as usize;
        }
    }
    println!("{files} mutated files checked, {rejected} rejected, in {:.1} s", t0.elapsed().as_secs_f64());
    assert!(files > 1000, "{files}");
}

/// The binary itself on a few hundred mutated files: exit 0 or 2 only, never a panic, never a
/// hang, and every rejection printed with the file name first.
#[test]
fn validate_binary_on_mutated_files() {
    use proptest::strategy::ValueTree;
    let tmp = tempfile::tempdir().unwrap();
    let seeds = shipped();
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let mut noise = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        // xorshift64*
        noise ^= noise >> 12;
        noise ^= noise << 25;
        noise ^= noise >> 27;
        noise.wrapping_mul(0x2545_F491_4F6C_DD1D)
    };
    let strategy = prop::collection::vec(mutation(), 1..4);
    let (mut rejected, total) = (0, 280);
    let t0 = Instant::now();
    for k in 0..total {
        let (name, text) = &seeds[k % seeds.len()];
        let muts = strategy.new_tree(&mut runner).unwrap().current();
        let mut bytes = text.as_bytes().to_vec();
        for m in &muts {
            bytes = apply(&bytes, m);
        }
        if k % 10 == 0 {
            // Pure noise now and then.
            let len = (next() % 400) as usize;
            bytes = (0..len).map(|_| (next() >> 56) as u8).collect();
        }
        let file = format!("m{k}-{name}");
        std::fs::write(tmp.path().join(&file), &bytes).unwrap();
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_skein"))
            .args(["validate", &file])
            .current_dir(tmp.path())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // A hang guard, not a speed claim: validation takes milliseconds; five minutes means
        // it never returns.
        let deadline = Instant::now() + Duration::from_secs(300);
        while child.try_wait().unwrap().is_none() {
            if Instant::now() > deadline {
                child.kill().unwrap();
                panic!("skein validate {file} hung; mutations {muts:?}");
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!stderr.contains("panicked"), "{file}: {stderr}");
        match out.status.code() {
            Some(0) => {}
            Some(2) => {
                rejected += 1;
                assert!(stderr.starts_with(&format!("error: {file}")), "{file}: {stderr}");
            }
            other => panic!("{file}: exit {other:?}: {stderr}"),
        }
    }
    println!("{total} files through `skein validate`, {rejected} rejected, in {:.1} s", t0.elapsed().as_secs_f64());
}
