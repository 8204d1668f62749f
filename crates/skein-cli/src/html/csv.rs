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

/// Reads `path` (a `trajectory.csv` that skein wrote for a run of `steps` steps of `dt_s`
/// seconds and `agents` agents) into the replay's samples. Any malformed line is an error
/// naming its line and column.
pub fn read(path: &Path, agents: usize, steps: u64, dt_s: f64) -> Result<Replay> {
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
    let mut replay = Replay::new(agents, steps);
    let mut values = vec![0.0f64; cols.width];
    let mut rows = 0u64;
    for (n, line) in lines.enumerate() {
        let line_no = n + 2;
        let line = line.with_context(|| format!("cannot read {} at line {line_no}", path.display()))?;
        let mut fields = 0;
        for (k, f) in line.split(',').enumerate() {
            let slot = values.get_mut(k).with_context(|| {
                format!("{}:{line_no}: more than the header's {} columns", path.display(), cols.width)
            })?;
            *slot = f
                .parse::<f64>()
                .with_context(|| format!("{}:{line_no}: column {} (`{f}`) is not a number", path.display(), k + 1))?;
            fields = k + 1;
        }
        if fields != cols.width {
            bail!("{}:{line_no}: {fields} columns, the header has {}", path.display(), cols.width);
        }
        let topology = values[1];
        if topology < 1.0 || topology.fract() != 0.0 {
            bail!("{}:{line_no}: column 2 (topology) is {topology}, expected 1, 2, …", path.display());
        }
        let t = values[0];
        let step = (t / dt_s).round();
        if !(0.0..=steps as f64).contains(&step) {
            bail!("{}:{line_no}: t = {t} s is outside the run (0 to {} s)", path.display(), steps as f64 * dt_s);
        }
        let v3 = |c: usize| Vec3::new(values[c], values[c + 1], values[c + 2]);
        replay.push(step as u64, t, topology as usize - 1, |i| {
            let [p, r, u, uh] = cols.at[i];
            [v3(p), v3(r), v3(u), v3(uh)]
        });
        rows += 1;
    }
    if rows == 0 {
        bail!("{}: no rows after the header", path.display());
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

    #[test]
    fn reads_rows_and_places_errors() {
        let (_d, p) =
            write(&format!("{HEADER}\n0,1,1,2,3,0,0,0,0,0,0,0,0,0,1,2,3\n0.1,2,1,2,4,0,0,0,1,0,0,0,0,0,1,2,3\n"));
        let r = read(&p, 1, 1, 0.1).unwrap();
        assert_eq!(r.samples(), 2);
        let (_d, p) = write(&format!("{HEADER}\n0,1,1,2,x,0,0,0,0,0,0,0,0,0,1,2,3\n"));
        let e = format!("{:#}", read(&p, 1, 1, 0.1).unwrap_err());
        assert!(e.contains("trajectory.csv:2: column 5 (`x`) is not a number"), "{e}");
        let (_d, p) = write(&format!("{HEADER}\n0,1,1,2\n"));
        let e = format!("{:#}", read(&p, 1, 1, 0.1).unwrap_err());
        assert!(e.contains(":2: 4 columns, the header has 17"), "{e}");
        let (_d, p) = write("x,y\n");
        assert!(format!("{:#}", read(&p, 1, 1, 0.1).unwrap_err()).contains("not a skein trajectory"));
        let (_d, p) = write(&format!("{HEADER}\n"));
        assert!(format!("{:#}", read(&p, 2, 1, 0.1).unwrap_err()).contains("has 1 agents, but summary.json says 2"));
    }
}
