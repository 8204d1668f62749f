//! `skein run --trajectory-format parquet`: trajectory.parquet, the rows of trajectory.csv in
//! long form (built with the cargo feature `parquet`).
//!
//! One row per recorded frame and agent, ordered by time then agent, with the columns
//!
//! `t_s` (f64), `topology` (i32, 1-based), `agent` (i32, 1-based), `p_x p_y p_z v_x v_y v_z u_x
//! u_y u_z uhat_x uhat_y uhat_z r_x r_y r_z` (f64), then the run's further columns (`pmeas_x` …,
//! f64) under the CSV's names without the agent number.
//!
//! Long, not wide: the CSV's width grows with the agents (15 001 columns at 1000 agents), and a
//! Parquet file pays per column and row group in its footer and in every reader. In long form
//! the schema is the same for every run of a plant and world, a data-frame library filters or
//! groups by `agent` directly (`df[df.agent == 3]`, `df.group_by("agent")`), and
//! `df.pivot(index="t_s", columns="agent")` gives the CSV's shape back. Every value is the
//! f64 the CSV prints, bit for bit.
//!
//! Values are BYTE_STREAM_SPLIT-encoded and compressed with Snappy (the pure-Rust `snap`, the
//! lightest codec to build): 97 MB for the 1000-agent sphere-swap, whose CSV is 292 MB. Row groups of
//! [`ROW_GROUP_ROWS`] rows are written as the rows arrive on the writer thread, so the run is
//! never held in memory. The file appears under its name only when complete.

use anyhow::{Context as _, Result};
use arrow_array::{ArrayRef, Float64Array, Int32Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, Encoding};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;
use skein_cli::atomic::AtomicFile;
use std::io::BufWriter;
use std::sync::Arc;

/// Rows per row group (about 40 MB of values at 18 columns).
pub const ROW_GROUP_ROWS: usize = 256 * 1024;
/// Rows gathered before they are handed to the Parquet writer as one batch.
const BATCH_ROWS: usize = 64 * 1024;
/// The standard quantities per agent, in the CSV's order.
const QUANTITIES: [&str; 5] = ["p", "v", "u", "uhat", "r"];

/// trajectory.parquet being written (on the trajectory writer thread).
pub struct ParquetTrajectory {
    writer: ArrowWriter<BufWriter<AtomicFile>>,
    schema: Arc<Schema>,
    agents: usize,
    /// Values per agent in a wide row (15 + further columns).
    per_agent: usize,
    t: Vec<f64>,
    topology: Vec<i32>,
    agent: Vec<i32>,
    /// One vector per value column.
    values: Vec<Vec<f64>>,
}

impl ParquetTrajectory {
    /// Starts the file for `agents` agents with the further columns `columns` (their CSV names
    /// without the agent number).
    pub fn new(file: AtomicFile, agents: usize, columns: &[String]) -> Result<Self> {
        let mut fields = vec![
            Field::new("t_s", DataType::Float64, false),
            Field::new("topology", DataType::Int32, false),
            Field::new("agent", DataType::Int32, false),
        ];
        for q in QUANTITIES {
            for ax in ["x", "y", "z"] {
                fields.push(Field::new(format!("{q}_{ax}"), DataType::Float64, false));
            }
        }
        for c in columns {
            fields.push(Field::new(c.clone(), DataType::Float64, false));
        }
        // Measured values have all-different mantissas: dictionaries do not pay and Snappy finds
        // little to take; BYTE_STREAM_SPLIT (each byte of the f64 in its own stream) lets it
        // take the runs of equal signs and exponents. Time, topology and agent repeat: those
        // keep the dictionary.
        let mut props = WriterProperties::builder().set_dictionary_enabled(false);
        for f in &fields[3..] {
            props = props.set_column_encoding(ColumnPath::from(f.name().as_str()), Encoding::BYTE_STREAM_SPLIT);
        }
        for name in ["t_s", "topology", "agent"] {
            props = props.set_column_dictionary_enabled(ColumnPath::from(name), true);
        }
        let props = props
            .set_compression(Compression::SNAPPY)
            .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
            .set_created_by(format!("skein {}", env!("CARGO_PKG_VERSION")))
            .build();
        let schema = Arc::new(Schema::new(fields));
        let sink = BufWriter::with_capacity(1 << 20, file);
        let writer =
            ArrowWriter::try_new(sink, schema.clone(), Some(props)).context("cannot start the Parquet writer")?;
        let per_agent = 3 * QUANTITIES.len() + columns.len();
        Ok(Self {
            writer,
            schema,
            agents,
            per_agent,
            t: Vec::new(),
            topology: Vec::new(),
            agent: Vec::new(),
            values: vec![Vec::new(); per_agent],
        })
    }

    /// Appends wide rows (per row: t, then each agent's values, as in the CSV) with their
    /// 0-based topologies.
    pub fn push_rows(&mut self, values: &[f64], modes: &[usize]) -> Result<()> {
        let width = 1 + self.per_agent * self.agents;
        for (row, &mode) in values.chunks_exact(width).zip(modes) {
            for i in 0..self.agents {
                self.t.push(row[0]);
                self.topology.push(i32::try_from(mode + 1).context("topology index beyond i32")?);
                self.agent.push(i32::try_from(i + 1).context("agent number beyond i32")?);
                let a = &row[1 + i * self.per_agent..1 + (i + 1) * self.per_agent];
                for (col, &x) in self.values.iter_mut().zip(a) {
                    col.push(x);
                }
            }
            if self.t.len() >= BATCH_ROWS {
                self.flush_batch()?;
            }
        }
        Ok(())
    }

    fn flush_batch(&mut self) -> Result<()> {
        if self.t.is_empty() {
            return Ok(());
        }
        let mut arrays: Vec<ArrayRef> = vec![
            Arc::new(Float64Array::from(std::mem::take(&mut self.t))),
            Arc::new(Int32Array::from(std::mem::take(&mut self.topology))),
            Arc::new(Int32Array::from(std::mem::take(&mut self.agent))),
        ];
        for col in &mut self.values {
            arrays.push(Arc::new(Float64Array::from(std::mem::take(col))));
        }
        let batch = RecordBatch::try_new(self.schema.clone(), arrays)?;
        self.writer.write(&batch)?;
        Ok(())
    }

    /// Writes the last rows and the footer; returns the file, complete, for its commit.
    pub fn finish(mut self) -> Result<AtomicFile> {
        self.flush_batch()?;
        let sink = self.writer.into_inner()?;
        sink.into_inner().map_err(|e| e.into_error().into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::Array;
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    /// More rows than a row group, fed in small chunks: several row groups, every value and
    /// its place exact, and the file only under its name once finished.
    #[test]
    fn rows_span_row_groups_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("trajectory.parquet");
        let (agents, columns) = (3usize, vec!["wind_x".to_string()]);
        let per_agent = 16;
        let width = 1 + per_agent * agents;
        let frames = ROW_GROUP_ROWS / agents * 2 + 7;
        let value = |f: usize, i: usize, c: usize| {
            f64::from_bits(((f * 131 + i * 17 + c) as u64) << 20 | 0x3ff0_0000_0000_0000)
        };
        let mut pq = ParquetTrajectory::new(AtomicFile::create(&path).unwrap(), agents, &columns).unwrap();
        for start in (0..frames).step_by(5) {
            let (mut values, mut modes) = (Vec::new(), Vec::new());
            for f in start..(start + 5).min(frames) {
                values.push(f as f64 * 0.01);
                for i in 0..agents {
                    values.extend((0..per_agent).map(|c| value(f, i, c)));
                }
                modes.push(f % 3);
            }
            assert_eq!(values.len(), modes.len() * width);
            pq.push_rows(&values, &modes).unwrap();
        }
        assert!(!path.exists(), "the file appears only when complete");
        pq.finish().unwrap().commit().unwrap();

        let builder = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).unwrap()).unwrap();
        assert_eq!(builder.metadata().num_row_groups(), 3);
        let names: Vec<String> = builder.schema().fields().iter().map(|f| f.name().clone()).collect();
        assert_eq!(names.len(), 3 + per_agent);
        assert_eq!((names[3].as_str(), names[17].as_str(), names[18].as_str()), ("p_x", "r_z", "wind_x"));
        let mut k = 0;
        for batch in builder.build().unwrap() {
            let batch = batch.unwrap();
            let col = |c: usize| batch.column(c).clone();
            for r in 0..batch.num_rows() {
                let (f, i) = (k / agents, k % agents);
                let t = col(0);
                let t = t.as_any().downcast_ref::<Float64Array>().unwrap();
                assert_eq!(t.value(r).to_bits(), (f as f64 * 0.01).to_bits());
                let topo = col(1);
                assert_eq!(topo.as_any().downcast_ref::<Int32Array>().unwrap().value(r), (f % 3 + 1) as i32);
                let agent = col(2);
                assert_eq!(agent.as_any().downcast_ref::<Int32Array>().unwrap().value(r), (i + 1) as i32);
                for c in 0..per_agent {
                    let a = col(3 + c);
                    let got = a.as_any().downcast_ref::<Float64Array>().unwrap().value(r);
                    assert_eq!(got.to_bits(), value(f, i, c).to_bits(), "frame {f} agent {i} column {c}");
                }
                k += 1;
            }
        }
        assert_eq!(k, frames * agents);
    }
}
