//! The sweep's table: one row per run, its columns, runs.csv and timing.csv, and the
//! statistics of summary.json.
//!
//! The per-run figures come from [`RunSummary`] through one table, [`FIGURES`]: a new summary
//! field becomes a column of runs.csv and a statistic of summary.json with one line there.
//!
//! Cells are written so that they read back exactly: integers as integers, floats with `ryu`
//! (the shortest text that parses back to the same f64; non-finite as `inf`/`-inf`/`NaN`), an
//! absent value (a window no sample fell in) as an empty cell. `sweep-merge` parses shards'
//! rows back and gets the very values the unsharded sweep had, so that both write the same bytes.

use skein::sim::{RunStatus, RunSummary, TrackingWindow};

/// One value of the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cell {
    /// An integer (counts; integer-valued varied keys).
    Int(i64),
    /// A float.
    Float(f64),
    /// No value (e.g. a tracking window no sample fell in).
    Missing,
}

impl Cell {
    /// The cell as text (see the module docs).
    pub fn text(&self) -> String {
        match self {
            Cell::Int(i) => i.to_string(),
            Cell::Float(x) => ryu::Buffer::new().format(*x).to_string(),
            Cell::Missing => String::new(),
        }
    }

    /// Reads [`Cell::text`] back: empty is missing, an integer literal an integer, anything
    /// else a float.
    pub fn parse(s: &str) -> Option<Cell> {
        if s.is_empty() {
            return Some(Cell::Missing);
        }
        if s.bytes().enumerate().all(|(k, b)| b.is_ascii_digit() || (k == 0 && b == b'-')) {
            return s.parse().ok().map(Cell::Int);
        }
        s.parse().ok().map(Cell::Float)
    }

    /// The value as a number, if it is one (NaN counts as none).
    pub fn number(&self) -> Option<f64> {
        match self {
            Cell::Int(i) => Some(*i as f64),
            Cell::Float(x) if !x.is_nan() => Some(*x),
            _ => None,
        }
    }
}

impl serde::Serialize for Cell {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Cell::Int(i) => s.serialize_i64(*i),
            // serde_json writes non-finite floats as null.
            Cell::Float(x) => s.serialize_f64(*x),
            Cell::Missing => s.serialize_none(),
        }
    }
}

impl<'de> serde::Deserialize<'de> for Cell {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(match serde_json::Value::deserialize(d)? {
            serde_json::Value::Number(n) if n.is_i64() => Cell::Int(n.as_i64().unwrap_or_default()),
            serde_json::Value::Number(n) => Cell::Float(n.as_f64().unwrap_or(f64::NAN)),
            _ => Cell::Missing,
        })
    }
}

fn count(n: impl TryInto<i64>) -> Cell {
    n.try_into().map_or(Cell::Missing, Cell::Int)
}

/// Where a figure comes from: the whole run, or each steady-state window (one column per
/// window, named `NAME[start,end)` with the window's bounds in s).
#[derive(Clone, Copy)]
pub enum Source {
    /// One value per run.
    Run(fn(&RunSummary) -> Cell),
    /// One value per tracking window.
    PerWindow(fn(&TrackingWindow) -> Cell),
}

/// The per-run figures, in column order: (name with its unit, where it comes from). Every
/// figure is a column of runs.csv and has min/p1/p50/p99/max in summary.json.
pub const FIGURES: &[(&str, Source)] = &[
    // The closest approach over the run (m; over continuous time for a double integrator, as
    // summary.json's min_distance_m); inf for one agent.
    ("min_distance_m", Source::Run(|s| Cell::Float(s.min_distance_m))),
    // Steps with some pair closer than D_s − 1e-6 m at some time of the step.
    ("violations", Source::Run(|s| count(s.violations))),
    ("violation_episodes", Source::Run(|s| count(s.violation_episode_count))),
    ("infeasible_steps", Source::Run(|s| count(s.qp.infeasible_steps))),
    ("failed_steps", Source::Run(|s| count(s.qp.failed_steps))),
    // Largest ‖p_i − r_ip‖ in each window (m); empty when no sample fell in it.
    ("tracking_max_m", Source::PerWindow(|w| w.max_error_m.map_or(Cell::Missing, Cell::Float))),
    ("final_tracking_error_m", Source::Run(|s| Cell::Float(s.final_tracking_error_m))),
    ("deadlock_events", Source::Run(|s| count(s.deadlock_events))),
    // The world's perturbations (docs/model.md §9); empty in an ideal world.
    ("max_position_error_m", Source::Run(|s| perturbed(s, |p| Cell::Float(p.max_position_error_m)))),
    ("max_velocity_error_mps", Source::Run(|s| perturbed(s, |p| Cell::Float(p.max_velocity_error_mps)))),
    ("max_wind_mps2", Source::Run(|s| perturbed(s, |p| Cell::Float(p.max_wind_mps2)))),
    ("messages_lost", Source::Run(|s| messages(s, |m| count(m.lost)))),
    ("max_message_age_s", Source::Run(|s| messages(s, |m| Cell::Float(m.max_age_used_s)))),
    ("terms_without_message", Source::Run(|s| messages(s, |m| count(m.terms_without_message)))),
];

/// A figure of the run's perturbation report, missing without one.
fn perturbed(s: &RunSummary, f: fn(&skein::sim::PerturbationReport) -> Cell) -> Cell {
    s.perturbations.as_ref().map_or(Cell::Missing, f)
}

/// A figure of the run's message report, missing without links.
fn messages(s: &RunSummary, f: fn(&skein::sim::MessageReport) -> Cell) -> Cell {
    s.perturbations.as_ref().and_then(|p| p.messages.as_ref()).map_or(Cell::Missing, f)
}

/// The name of a window column: `tracking_max_m[10,20)`.
pub fn window_column(name: &str, w: [f64; 2]) -> String {
    format!("{name}[{},{})", w[0], w[1])
}

/// The figure columns of a sweep whose scenario has these tracking `windows` (s).
pub fn figure_columns(windows: &[[f64; 2]]) -> Vec<String> {
    let mut out = Vec::new();
    for (name, src) in FIGURES {
        match src {
            Source::Run(_) => out.push(name.to_string()),
            Source::PerWindow(_) => out.extend(windows.iter().map(|w| window_column(name, *w))),
        }
    }
    out
}

/// The figure cells of one run, in the order of [`figure_columns`].
pub fn figure_cells(s: &RunSummary) -> Vec<Cell> {
    let mut out = Vec::new();
    for (_, src) in FIGURES {
        match src {
            Source::Run(f) => out.push(f(s)),
            Source::PerWindow(f) => out.extend(s.tracking_windows.iter().map(f)),
        }
    }
    out
}

/// One run of the sweep: a row of runs.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Run index i (0-based).
    pub run: u64,
    /// Its seed, `run_seed(S, i)`.
    pub seed: u64,
    /// The value of each `--vary` key, in the order given.
    pub varied: Vec<Cell>,
    /// `completed` or `diverged`.
    pub status: String,
    /// The figures, in the order of [`figure_columns`].
    pub figures: Vec<Cell>,
}

/// The status word of a run.
pub fn status_word(s: RunStatus) -> &'static str {
    match s {
        RunStatus::Completed => "completed",
        RunStatus::Diverged => "diverged",
    }
}

/// The header of runs.csv.
pub fn header(vary_keys: &[String], figures: &[String]) -> Vec<String> {
    let mut h = vec!["run".to_string(), "seed".to_string()];
    h.extend(vary_keys.iter().cloned());
    h.push("status".into());
    h.extend(figures.iter().cloned());
    h
}

/// A CSV field, quoted when it holds a comma, a quote or a line break (RFC 4180).
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A CSV line of `fields`.
pub fn csv_line<S: AsRef<str>>(fields: &[S]) -> String {
    let mut line = fields.iter().map(|f| field(f.as_ref())).collect::<Vec<_>>().join(",");
    line.push('\n');
    line
}

/// Splits one CSV line (RFC 4180 quoting, no line breaks inside fields).
pub fn split_csv_line(line: &str) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut chars = line.chars().peekable();
    let mut quoted = false;
    let mut at_start = true;
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (false, '"') if at_start => {
                quoted = true;
                at_start = false;
            }
            (true, '"') if chars.peek() == Some(&'"') => {
                chars.next();
                cur.push('"');
            }
            (true, '"') => {
                quoted = false;
                if !matches!(chars.peek(), None | Some(',')) {
                    return Err("a quoted field goes on after its closing quote".into());
                }
            }
            (false, ',') => {
                out.push(std::mem::take(&mut cur));
                at_start = true;
            }
            (_, c) => {
                cur.push(c);
                at_start = false;
            }
        }
    }
    if quoted {
        return Err("a quoted field is not closed".into());
    }
    out.push(cur);
    Ok(out)
}

/// runs.csv: the header, then the rows in the order given.
pub fn runs_csv(header: &[String], rows: &[Row]) -> String {
    let mut out = csv_line(header);
    for r in rows {
        let mut f = vec![r.run.to_string(), r.seed.to_string()];
        f.extend(r.varied.iter().map(Cell::text));
        f.push(r.status.clone());
        f.extend(r.figures.iter().map(Cell::text));
        out += &csv_line(&f);
    }
    out
}

/// Reads runs.csv written by [`runs_csv`] with this `header` and `n_varied` varied columns;
/// errors name the line.
pub fn parse_runs_csv(text: &str, header: &[String], n_varied: usize) -> Result<Vec<Row>, String> {
    let mut lines = text.lines().enumerate();
    let Some((_, first)) = lines.next() else { return Err("empty file: expected a header line".into()) };
    let got = split_csv_line(first).map_err(|e| format!("line 1: {e}"))?;
    if got != header {
        return Err(format!("line 1: the header is `{}`, expected `{}`", got.join(","), header.join(",")));
    }
    let mut rows = Vec::new();
    for (k, line) in lines {
        let at = |what: String| format!("line {}: {what}", k + 1);
        let f = split_csv_line(line).map_err(at)?;
        if f.len() != header.len() {
            return Err(at(format!("{} fields, expected {}", f.len(), header.len())));
        }
        let int = |s: &str, name: &str| s.parse::<u64>().map_err(|_| at(format!("{name} `{s}` is not an integer")));
        let cell = |j: usize| Cell::parse(&f[j]).ok_or_else(|| at(format!("{} `{}` is not a number", header[j], f[j])));
        let run = int(&f[0], "run")?;
        let seed = int(&f[1], "seed")?;
        let varied = (2..2 + n_varied).map(cell).collect::<Result<_, _>>()?;
        let status = f[2 + n_varied].clone();
        if status != "completed" && status != "diverged" {
            return Err(at(format!("status `{status}`: expected completed or diverged")));
        }
        let figures = (3 + n_varied..f.len()).map(cell).collect::<Result<_, _>>()?;
        rows.push(Row { run, seed, varied, status, figures });
    }
    Ok(rows)
}

/// One run's wall time: a row of timing.csv.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Run index.
    pub run: u64,
    /// Its seed.
    pub seed: u64,
    /// Wall-clock time of its run loop (s).
    pub wall_s: f64,
}

/// The header of timing.csv.
pub const TIMING_HEADER: [&str; 3] = ["run", "seed", "wall_s"];

/// timing.csv.
pub fn timing_csv(rows: &[Timing]) -> String {
    let mut out = csv_line(&TIMING_HEADER);
    for t in rows {
        out += &csv_line(&[t.run.to_string(), t.seed.to_string(), Cell::Float(t.wall_s).text()]);
    }
    out
}

/// Reads timing.csv.
pub fn parse_timing_csv(text: &str) -> Result<Vec<Timing>, String> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if split_csv_line(h).ok().as_deref() == Some(&TIMING_HEADER.map(String::from)[..]) => {}
        _ => return Err(format!("line 1: expected the header `{}`", TIMING_HEADER.join(","))),
    }
    lines
        .map(|(k, line)| {
            let f = split_csv_line(line).map_err(|e| format!("line {}: {e}", k + 1))?;
            match &f[..] {
                [r, s, w] => match (r.parse(), s.parse(), w.parse()) {
                    (Ok(run), Ok(seed), Ok(wall_s)) => Ok(Timing { run, seed, wall_s }),
                    _ => Err(format!("line {}: expected run,seed,wall_s numbers", k + 1)),
                },
                _ => Err(format!("line {}: {} fields, expected 3", k + 1, f.len())),
            }
        })
        .collect()
}

/// The percentiles summary.json gives, in %.
pub const PERCENTILES: [f64; 3] = [1.0, 50.0, 99.0];

/// The nearest-rank percentile of `sorted` (ascending, non-empty): the ⌈p/100 · n⌉-th
/// smallest value (the smallest for p = 0). Always one of the values, so integer figures stay
/// integers.
pub fn nearest_rank<T: Copy>(sorted: &[T], p: f64) -> T {
    let n = sorted.len();
    // p·n is exact for integer p and any realistic n, and one division rounds correctly, so the
    // ceiling is exact (a quotient that is not an integer is ≥ 0.01 away from one).
    let rank = (p * n as f64 / 100.0).ceil() as usize;
    sorted[rank.clamp(1, n) - 1]
}

/// The statistics of one figure over the runs that have a value for it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FigureStats {
    /// The column name.
    pub name: String,
    /// Runs with a value (absent and NaN cells are left out).
    pub count: usize,
    /// Smallest value.
    pub min: Cell,
    /// Nearest-rank 1st percentile.
    pub p1: Cell,
    /// Nearest-rank median.
    pub p50: Cell,
    /// Nearest-rank 99th percentile.
    pub p99: Cell,
    /// Largest value.
    pub max: Cell,
}

/// The statistics of column `j` of `rows`' figures.
pub fn stats(name: &str, rows: &[Row], j: usize) -> FigureStats {
    let mut v: Vec<(f64, Cell)> =
        rows.iter().filter_map(|r| r.figures.get(j).and_then(|c| c.number().map(|x| (x, *c)))).collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let cells: Vec<Cell> = v.into_iter().map(|(_, c)| c).collect();
    let at = |p: f64| if cells.is_empty() { Cell::Missing } else { nearest_rank(&cells, p) };
    FigureStats {
        name: name.to_string(),
        count: cells.len(),
        min: at(0.0),
        p1: at(PERCENTILES[0]),
        p50: at(PERCENTILES[1]),
        p99: at(PERCENTILES[2]),
        max: cells.last().copied().unwrap_or(Cell::Missing),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_is_the_brute_force_rank() {
        // Brute force: the smallest x such that at least p% of the values are ≤ x.
        let brute = |v: &[i64], p: f64| -> i64 {
            let mut s = v.to_vec();
            s.sort();
            *s.iter().find(|&&x| (s.iter().filter(|&&y| y <= x).count() as f64) * 100.0 >= p * s.len() as f64).unwrap()
        };
        let mut state = 12345u64;
        for n in 1..60usize {
            let v: Vec<i64> = (0..n)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    (state >> 40) as i64 % 17
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort();
            for p in [0.0, 1.0, 10.0, 25.0, 50.0, 75.0, 99.0, 100.0] {
                assert_eq!(nearest_rank(&sorted, p), brute(&v, p), "n = {n}, p = {p}");
            }
        }
        assert_eq!(nearest_rank(&[1, 2, 3, 4], 50.0), 2);
        assert_eq!(nearest_rank(&[1, 2, 3, 4, 5], 50.0), 3);
        assert_eq!(nearest_rank(&[7], 99.0), 7);
    }

    #[test]
    fn cells_and_lines_read_back_exactly() {
        for c in [
            Cell::Int(0),
            Cell::Int(-3),
            Cell::Float(0.1 + 0.2),
            Cell::Float(2.0),
            Cell::Float(1e300),
            Cell::Float(-4.5e-12),
            Cell::Float(f64::INFINITY),
            Cell::Missing,
        ] {
            assert_eq!(Cell::parse(&c.text()), Some(c), "{}", c.text());
        }
        let line = csv_line(&["run", "tracking_max_m[10,20)", "a\"b", ""]);
        assert_eq!(line, "run,\"tracking_max_m[10,20)\",\"a\"\"b\",\n");
        assert_eq!(split_csv_line(line.trim_end()).unwrap(), vec!["run", "tracking_max_m[10,20)", "a\"b", ""]);
        assert!(split_csv_line("\"abc").is_err());
    }

    #[test]
    fn rows_round_trip_through_runs_csv() {
        let h = header(&["safety.gamma".into()], &figure_columns(&[[10.0, 20.0], [40.0, 50.0]]));
        assert_eq!(
            h.join(","),
            "run,seed,safety.gamma,status,min_distance_m,violations,violation_episodes,infeasible_steps,failed_steps,\
             tracking_max_m[10,20),tracking_max_m[40,50),final_tracking_error_m,deadlock_events,max_position_error_m,\
             max_velocity_error_mps,max_wind_mps2,messages_lost,max_message_age_s,terms_without_message"
        );
        let row = Row {
            run: 3,
            seed: 99,
            varied: vec![Cell::Float(1.25)],
            status: "completed".into(),
            figures: vec![
                Cell::Float(2.0001),
                Cell::Int(0),
                Cell::Int(0),
                Cell::Int(1),
                Cell::Int(0),
                Cell::Missing,
                Cell::Float(0.011),
                Cell::Float(1e-9),
                Cell::Int(2),
                Cell::Float(0.21),
                Cell::Float(0.2),
                Cell::Float(1.3),
                Cell::Int(6400),
                Cell::Float(0.25),
                Cell::Missing,
            ],
        };
        let text = runs_csv(&h, std::slice::from_ref(&row));
        assert_eq!(parse_runs_csv(&text, &h, 1).unwrap(), vec![row]);
        let s = stats("x", &[], 0);
        assert_eq!((s.count, s.min), (0, Cell::Missing));
    }
}
