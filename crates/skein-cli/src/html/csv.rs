//! The replay's samples from a finished run's `trajectory.csv` (`skein report OUT_DIR`).

use super::replay::Replay;
use anyhow::{bail, Context, Result};
use skein::Vec3;
use std::io::BufRead;
use std::path::Path;

/// Column of each agent's p, r, u* and û x-components (y and z follow).
struct Columns {
    agents: usize,
    /// Per agent: [p, r, u, uhat] x columns.
    at: Vec<[usize; 4]>,
    width: usize,
}

fn columns(header: &str, path: &Path) -> Result<Columns> {
    let names: Vec<&str> = header.trim_end().split(',').collect();
    if names.len() < 2 || names[0] != "t_s" || names[1] != "topology" {
        bail!("{}:1: not a skein trajectory: expected the header to start with `t_s,topology`", path.display());
    }
    let find = |name: &str| names.iter().position(|n| *n == name);
    let mut at = Vec::new();
    for i in 1.. {
        let Some(p) = find(&format!("p{i}_x")) else { break };
        let mut cols = [p, 0, 0, 0];
        for (k, q) in ["r", "u", "uhat"].iter().enumerate() {
            cols[k + 1] = find(&format!("{q}{i}_x")).with_context(|| {
                format!("{}:1: column `{q}{i}_x` is missing (agent {i} has `p{i}_x`)", path.display())
            })?;
        }
        for c in cols {
            for (d, ax) in ["x", "y", "z"].iter().enumerate() {
                let want = names[c].replace("_x", &format!("_{ax}"));
                if names.get(c + d) != Some(&want.as_str()) {
                    bail!("{}:1: expected column `{want}` at position {}", path.display(), c + d + 1);
                }
            }
        }
        at.push(cols);
    }
    Ok(Columns { agents: at.len(), at, width: names.len() })
}

/// The frames a run recorded, as the simulator records them (`skein::sim::System::step`):
/// every `every`-th step from 0, and the last step of the run. A run that diverged stopped at
/// step d: when a position or velocity was no longer finite, the frames end before d; when an
/// input was not, the frame of step d is the last, and may hold the values that were not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    /// The time step (s).
    pub dt_s: f64,
    /// `simulation.record_every`.
    pub every: u64,
    /// The last step recorded at a multiple of `every`, if any.
    regular_last: Option<u64>,
    /// The step recorded after those: the run's last step, off the grid of `every`.
    extra: Option<u64>,
    /// Whether the last frame may hold non-finite values (a run that diverged on an input).
    last_may_be_nonfinite: bool,
}

impl Frames {
    /// The frames of `summary`'s run, recorded every `every` steps of `dt_s` seconds (both from
    /// its scenario).
    pub fn of(summary: &skein::sim::RunSummary, every: u64, dt_s: f64) -> Self {
        use skein::sim::Quantity as Q;
        let every = every.max(1);
        match &summary.divergence {
            None => {
                let end = summary.steps;
                Frames {
                    dt_s,
                    every,
                    regular_last: Some(end / every * every),
                    extra: (!end.is_multiple_of(every)).then_some(end),
                    last_may_be_nonfinite: false,
                }
            }
            Some(d) => {
                // The steps before d on the grid; then d itself when an input (not the state
                // d began with) was not finite.
                let on_input = matches!(d.quantity, Q::ProtocolInput | Q::FilteredInput);
                Frames {
                    dt_s,
                    every,
                    regular_last: d.step.checked_sub(1).map(|e| e / every * every),
                    extra: on_input.then_some(d.step),
                    last_may_be_nonfinite: on_input,
                }
            }
        }
    }

    /// How many frames the run recorded.
    pub fn count(&self) -> u64 {
        self.regular_last.map_or(0, |l| l / self.every + 1) + self.extra.is_some() as u64
    }

    /// The step of frame `i` (0-based), if the run recorded that many.
    pub fn step(&self, i: u64) -> Option<u64> {
        let regular = self.regular_last.map_or(0, |l| l / self.every + 1);
        if i < regular {
            Some(i * self.every)
        } else if i == regular {
            self.extra
        } else {
            None
        }
    }

    /// The last recorded step.
    pub fn last(&self) -> Option<u64> {
        self.extra.or(self.regular_last)
    }
}

/// "every step", or "every k steps".
pub fn every_steps(k: u64) -> String {
    if k == 1 {
        "every step".into()
    } else {
        format!("every {k} steps")
    }
}

/// Reads `path` (a `trajectory.csv` that skein wrote for a run of `agents` agents whose frames
/// are `frames`, of `steps` steps) into the replay's samples. Any malformed line is an error
/// naming its line and column, and so is any line that is not the frame the run recorded
/// there: a time that is not its step's t = k·dt (a frame missing, duplicated or out of order),
/// a value that is not finite (but in the last frame of a run that diverged on an input), or
/// more or fewer frames than the run recorded.
pub fn read(path: &Path, agents: usize, steps: u64, frames: &Frames) -> Result<Replay> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut lines = std::io::BufReader::with_capacity(1 << 20, file).lines();
    let header = match lines.next() {
        Some(h) => h.with_context(|| format!("cannot read {}", path.display()))?,
        None => bail!("{}: empty file", path.display()),
    };
    let cols = columns(&header, path)?;
    if cols.agents != agents {
        bail!("{}:1: has {} agents, but summary.json says {agents}", path.display(), cols.agents);
    }
    let names: Vec<&str> = header.trim_end().split(',').collect();
    let which = || {
        format!(
            "summary.json and scenario.toml say the run recorded {} frames, {} of {} s from t = 0{}",
            frames.count(),
            every_steps(frames.every),
            frames.dt_s,
            frames.last().map_or(String::new(), |l| format!(" to step {l} (t = {} s)", l as f64 * frames.dt_s))
        )
    };
    let mut replay = Replay::new(agents, steps);
    let mut values = vec![0.0f64; cols.width];
    let mut rows = 0u64;
    let mut previous_t: Option<f64> = None;
    for (n, line) in lines.enumerate() {
        let line_no = n + 2;
        let line = line.with_context(|| format!("cannot read {} at line {line_no}", path.display()))?;
        let mut fields = 0;
        let mut nonfinite = None;
        for (k, f) in line.split(',').enumerate() {
            let slot = values.get_mut(k).with_context(|| {
                format!("{}:{line_no}: more than the header's {} columns", path.display(), cols.width)
            })?;
            *slot = f
                .parse::<f64>()
                .with_context(|| format!("{}:{line_no}: column {} (`{f}`) is not a number", path.display(), k + 1))?;
            if !slot.is_finite() && nonfinite.is_none() {
                nonfinite = Some((k, f.to_string()));
            }
            fields = k + 1;
        }
        if fields != cols.width {
            bail!("{}:{line_no}: {fields} columns, the header has {}", path.display(), cols.width);
        }
        let t = values[0];
        let Some(step) = frames.step(rows) else {
            bail!(
                "{}:{line_no}: a frame (t = {t} s) after the run's last: {}; this file is not that run's",
                path.display(),
                which()
            );
        };
        let want = step as f64 * frames.dt_s;
        if t.to_bits() != want.to_bits() {
            let what = match previous_t {
                Some(p) if t == p => "the time of the line before: a frame is duplicated".to_string(),
                Some(p) if t < p => format!("before the line before's t = {p} s: frames are out of order"),
                _ if t > want => "later: a frame before this line is missing or out of order".to_string(),
                _ => "another time".to_string(),
            };
            bail!(
                "{}:{line_no}: t = {t} s, but frame {rows} of the run is step {step} (t = {want} s); this is {what} ({})",
                path.display(),
                which()
            );
        }
        let last_frame = Some(step) == frames.last();
        if let Some((k, text)) = nonfinite.filter(|_| !(last_frame && frames.last_may_be_nonfinite)) {
            bail!(
                "{}:{line_no}: column {} ({}) is `{text}`, not a finite number; the run's recorded values are finite \
                 (only the last frame of a run that diverged on an input may hold one that is not)",
                path.display(),
                k + 1,
                names.get(k).copied().unwrap_or("?")
            );
        }
        let topology = values[1];
        if topology < 1.0 || topology.fract() != 0.0 {
            bail!("{}:{line_no}: column 2 (topology) is {topology}, expected 1, 2, …", path.display());
        }
        let v3 = |c: usize| Vec3::new(values[c], values[c + 1], values[c + 2]);
        replay.push(step, t, topology as usize - 1, |i| {
            let [p, r, u, uh] = cols.at[i];
            [v3(p), v3(r), v3(u), v3(uh)]
        });
        previous_t = Some(t);
        rows += 1;
    }
    if rows == 0 {
        bail!("{}: no rows after the header", path.display());
    }
    if rows != frames.count() {
        bail!("{}: {rows} frames, but {}: frames are missing (or the file was cut short)", path.display(), which());
    }
    Ok(replay)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("trajectory.csv");
        std::fs::write(&p, text).unwrap();
        (dir, p)
    }

    const HEADER: &str =
        "t_s,topology,p1_x,p1_y,p1_z,v1_x,v1_y,v1_z,u1_x,u1_y,u1_z,uhat1_x,uhat1_y,uhat1_z,r1_x,r1_y,r1_z";

    /// Every step of a run of `steps` steps of 0.1 s, recorded.
    fn every_step(steps: u64) -> Frames {
        Frames { dt_s: 0.1, every: 1, regular_last: Some(steps), extra: None, last_may_be_nonfinite: false }
    }

    #[test]
    fn reads_rows_and_places_errors() {
        let (_d, p) =
            write(&format!("{HEADER}\n0,1,1,2,3,0,0,0,0,0,0,0,0,0,1,2,3\n0.1,2,1,2,4,0,0,0,1,0,0,0,0,0,1,2,3\n"));
        let r = read(&p, 1, 1, &every_step(1)).unwrap();
        assert_eq!(r.samples(), 2);
        let (_d, p) = write(&format!("{HEADER}\n0,1,1,2,x,0,0,0,0,0,0,0,0,0,1,2,3\n"));
        let e = format!("{:#}", read(&p, 1, 1, &every_step(1)).unwrap_err());
        assert!(e.contains("trajectory.csv:2: column 5 (`x`) is not a number"), "{e}");
        let (_d, p) = write(&format!("{HEADER}\n0,1,1,2\n"));
        let e = format!("{:#}", read(&p, 1, 1, &every_step(1)).unwrap_err());
        assert!(e.contains(":2: 4 columns, the header has 17"), "{e}");
        let (_d, p) = write("x,y\n");
        assert!(format!("{:#}", read(&p, 1, 1, &every_step(1)).unwrap_err()).contains("not a skein trajectory"));
        let (_d, p) = write(&format!("{HEADER}\n"));
        let e = format!("{:#}", read(&p, 2, 1, &every_step(1)).unwrap_err());
        assert!(e.contains("has 1 agents, but summary.json says 2"), "{e}");
    }

    /// The frames a run records: the grid of `every` and the last step, or up to a divergence.
    #[test]
    fn frames_follow_the_recording_rule() {
        let run = skein::scenario::Scenario::builtin("paper").unwrap().with_duration(0.1).build().unwrap();
        let base = run.run(&mut skein::sim::NoObserver);
        let summary = |steps: u64, diverged: Option<(u64, skein::sim::Quantity)>| skein::sim::RunSummary {
            steps,
            divergence: diverged.map(|(step, quantity)| skein::sim::Divergence {
                step,
                time_s: step as f64 * 0.1,
                agent: 1,
                quantity,
                value: "NaN".into(),
            }),
            ..base.clone()
        };
        let steps = |f: Frames| (0..f.count() + 1).map(|i| f.step(i)).collect::<Vec<_>>();
        use skein::sim::Quantity as Q;
        let done = Frames::of(&summary(10, None), 3, 0.1);
        assert_eq!(steps(done), [Some(0), Some(3), Some(6), Some(9), Some(10), None]);
        assert!(!done.last_may_be_nonfinite);
        assert_eq!(steps(Frames::of(&summary(9, None), 3, 0.1)), [Some(0), Some(3), Some(6), Some(9), None]);
        let input = Frames::of(&summary(10, Some((7, Q::FilteredInput))), 3, 0.1);
        assert_eq!(steps(input), [Some(0), Some(3), Some(6), Some(7), None]);
        assert!(input.last_may_be_nonfinite);
        let state = Frames::of(&summary(10, Some((7, Q::Position))), 3, 0.1);
        assert_eq!(steps(state), [Some(0), Some(3), Some(6), None]);
        assert_eq!(Frames::of(&summary(10, Some((0, Q::Velocity))), 3, 0.1).count(), 0);
    }

    /// A file that is not the frames of the run: each refusal says what and where.
    #[test]
    fn frames_that_are_not_the_runs_are_refused() {
        let row = |t: &str, x: &str| format!("{t},1,{x},2,3,0,0,0,0,0,0,0,0,0,1,2,3\n");
        let file = |rows: &[String]| write(&format!("{HEADER}\n{}", rows.concat()));
        let err = |rows: &[String], frames: &Frames| {
            let (_d, p) = file(rows);
            format!("{:#}", read(&p, 1, 2, frames).unwrap_err())
        };
        let f = every_step(2);
        let e = err(&[row("0", "1"), row("0.2", "1")], &f);
        assert!(e.contains(":3: t = 0.2 s, but frame 1 of the run is step 1 (t = 0.1 s)"), "{e}");
        assert!(e.contains("a frame before this line is missing or out of order"), "{e}");
        let e = err(&[row("0", "1"), row("0", "1"), row("0.1", "1")], &f);
        assert!(e.contains(":3: t = 0 s") && e.contains("a frame is duplicated"), "{e}");
        let e = err(&[row("0", "1"), row("0.1", "NaN"), row("0.2", "1")], &f);
        assert!(e.contains(":3: column 3 (p1_x) is `NaN`, not a finite number"), "{e}");
        let e = err(&[row("0", "1"), row("0.1", "1e400"), row("0.2", "1")], &f);
        assert!(e.contains(":3: column 3 (p1_x) is `1e400`"), "{e}");
        let e = err(&[row("0", "1"), row("0.1", "1")], &f);
        assert!(
            e.contains("trajectory.csv: 2 frames, but summary.json and scenario.toml say the run recorded 3"),
            "{e}"
        );
        let e = err(&[row("0", "1"), row("0.1", "1"), row("0.2", "1"), row("0.30000000000000004", "1")], &f);
        assert!(e.contains(":5: a frame (t = 0.30000000000000004 s) after the run's last"), "{e}");
        // The last frame of a run that diverged on an input holds what was not finite.
        let input = Frames { extra: Some(2), regular_last: Some(1), last_may_be_nonfinite: true, ..f };
        let (_d, p) = file(&[row("0", "1"), row("0.1", "1"), row("0.2", "NaN")]);
        assert_eq!(read(&p, 1, 2, &input).unwrap().samples(), 3);
        let e = err(&[row("0", "1"), row("0.1", "inf"), row("0.2", "NaN")], &input);
        assert!(e.contains(":3: column 3 (p1_x) is `inf`"), "{e}");
    }
}
