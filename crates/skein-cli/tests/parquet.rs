//! `skein run --trajectory-format parquet`: trajectory.parquet read back with the parquet
//! crate's reader, every value compared bit for bit with trajectory.csv of the same run (with
//! `--features parquet`); without the feature, a clear refusal.

use std::path::Path;
use std::process::{Command, Output};

fn skein(args: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skein")).args(args).arg("--out").arg(out).output().unwrap()
}

/// Without the feature the format is refused before anything runs, saying how to get it.
#[cfg(not(feature = "parquet"))]
#[test]
fn parquet_without_the_feature_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = skein(&["run", "paper", "--quiet", "--trajectory-format", "parquet"], dir.path());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--trajectory-format parquet") && err.contains("--features parquet"), "{err}");
    assert_eq!(std::fs::read_dir(dir.path()).map_or(0, |d| d.count()), 0, "nothing written");
}

#[cfg(feature = "parquet")]
mod with_parquet {
    use super::*;
    use arrow_array::{Array, Float64Array, Int32Array};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    /// Runs `args` twice, as CSV and as Parquet, and compares every value.
    fn same_values(args: &[&str]) {
        let (csv_dir, pq_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let base: Vec<&str> = [&["run"], args, &["--quiet", "--no-figures"]].concat();
        let out = skein(&base, csv_dir.path());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let out = skein(&[&base[..], &["--trajectory-format", "parquet"]].concat(), pq_dir.path());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(!pq_dir.path().join("trajectory.csv").exists());
        assert_eq!(
            std::fs::read(csv_dir.path().join("summary.json")).unwrap(),
            std::fs::read(pq_dir.path().join("summary.json")).unwrap(),
            "the same run"
        );

        let text = std::fs::read_to_string(csv_dir.path().join("trajectory.csv")).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        // Agents, and the per-agent column names without the agent number (`p_x`, `pmeas_x`).
        let n: usize = (1..).take_while(|i| header.contains(&format!("p{i}_x").as_str())).count();
        let per_agent = (header.len() - 2) / n;
        let names: Vec<String> = header[2..2 + per_agent]
            .iter()
            // Agent 1's columns: `p1_x` → `p_x` (standard), `pmeas_x1` → `pmeas_x` (further).
            .map(|h| match h.strip_suffix('1') {
                Some(c) => c.to_string(),
                None => h.replacen("1_", "_", 1),
            })
            .collect();

        let file = std::fs::File::open(pq_dir.path().join("trajectory.parquet")).unwrap();
        let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
        let schema = builder.schema().clone();
        let fields: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
        let want: Vec<&str> =
            ["t_s", "topology", "agent"].into_iter().chain(names.iter().map(String::as_str)).collect();
        assert_eq!(fields, want);
        let mut k = 0usize; // long row index
        for batch in builder.build().unwrap() {
            let batch = batch.unwrap();
            let f64s: Vec<&Float64Array> = (3..batch.num_columns())
                .map(|c| batch.column(c).as_any().downcast_ref::<Float64Array>().unwrap())
                .collect();
            let t = batch.column(0).as_any().downcast_ref::<Float64Array>().unwrap();
            let topo = batch.column(1).as_any().downcast_ref::<Int32Array>().unwrap();
            let agent = batch.column(2).as_any().downcast_ref::<Int32Array>().unwrap();
            for r in 0..batch.num_rows() {
                let (row, i) = (&rows[k / n], k % n);
                assert_eq!(t.value(r).to_bits(), row[0].parse::<f64>().unwrap().to_bits(), "t, long row {k}");
                assert_eq!(topo.value(r).to_string(), row[1], "topology, long row {k}");
                assert_eq!(agent.value(r) as usize, i + 1, "agent, long row {k}");
                for (c, col) in f64s.iter().enumerate() {
                    let cell = row[2 + i * per_agent + c];
                    let x: f64 = cell.parse().unwrap();
                    let got = col.value(r);
                    assert!(
                        got.to_bits() == x.to_bits() || (got.is_nan() && x.is_nan()),
                        "{} of agent {} at t = {}: parquet {got:?}, csv {cell}",
                        names[c],
                        i + 1,
                        row[0]
                    );
                }
                k += 1;
            }
        }
        assert_eq!(k, rows.len() * n, "every CSV value is in the Parquet file");
    }

    #[test]
    fn paper_parquet_equals_csv() {
        same_values(&["paper"]);
    }

    /// A perturbed world: the measured states, actuator output and wind columns as well.
    #[test]
    fn perturbed_columns_parquet_equal_csv() {
        same_values(&["paper-robust", "--duration", "20"]);
    }

    /// 20 agents: more rows than one batch.
    #[test]
    fn many_agents_parquet_equal_csv() {
        same_values(&["sphere-swap", "--agents", "20"]);
    }
}
