//! `skein run --mcap FILE`: the run as an MCAP file that Foxglove opens (README, "Foxglove").
//!
//! Messages are JSON; each channel names a JSON schema stored in the file: the Foxglove schemas
//! `foxglove.SceneUpdate` and `foxglove.PoseInFrame` (vendored unchanged in
//! `crates/skein-cli/schemas/foxglove/`, MIT), and skein's own `skein.Metrics` and `skein.Cbf`
//! (`crates/skein-cli/schemas/skein/`). Every recorded frame (`simulation.record_every`) gives
//! one message on each of:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/agents` | foxglove.SceneUpdate | one entity `agent/<i>` per agent: a sphere of diameter D_s, blue, orange while the filter acts on that agent (‖u_i − û_i‖ > 0) |
//! | `/references` | foxglove.SceneUpdate | one entity `references`: a small sphere at each r_ip |
//! | `/topology` | foxglove.SceneUpdate | one entity `topology`: a LINE_LIST with a segment p_j → p_i per edge j → i of the active topology G_σ |
//! | `/agents/<i>/pose` | foxglove.PoseInFrame | p_i, identity orientation (only up to [`POSE_MAX_AGENTS`] agents) |
//! | `/metrics` | skein.Metrics | the step's closest approach (over its hold, between samples too, when the run is so measured), its pair, time and margin to D_s; the closest pair at the sample; largest tracking error; clearances over the step |
//! | `/cbf` | skein.Cbf | the filter's step: active, infeasible, failed, solves, max slack; per agent acting and ‖u − û‖ |
//!
//! and, once at t = 0 when the scenario has obstacles, `/obstacles` (foxglove.SceneUpdate, a
//! sphere per obstacle). `/topology` is published at every frame, not only when σ switches:
//! its segments join the agents' current positions, which move. It is left out when a topology
//! has more than [`TOPOLOGY_MAX_EDGES`] edges (the file's metadata says so). Everything is in
//! the fixed frame `world` (metres); there are no transforms.
//!
//! Times: a message's log and publish times are t·10⁹ ns from the run's start (rounded), and
//! the same time is its `timestamp` {sec, nsec}. Numbers are written as the shortest decimal
//! that parses back to the exact f64, as in trajectory.csv; a value that is not finite (a
//! diverged run) is `null`. The file holds no wall-clock time: the same scenario gives the same
//! bytes.
//!
//! Like trajectory.csv, the file is formatted and written on a thread of its own, and appears
//! under its name only when complete ([`skein_cli::atomic`]).

use anyhow::{anyhow, Context as _, Result};
use skein::sim::{Frame, System};
use skein_cli::atomic::AtomicFile;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

/// Largest agent count for which `/agents/<i>/pose` channels are written (one channel each).
pub const POSE_MAX_AGENTS: usize = 50;
/// Largest edge count of a topology for which `/topology` is written.
pub const TOPOLOGY_MAX_EDGES: usize = 20_000;
/// Frames in flight to the writer thread.
const FRAMES_IN_FLIGHT: usize = 16;
/// Uncompressed bytes per MCAP chunk.
const CHUNK_BYTES: u64 = 4 << 20;

const SCENE_UPDATE: &str = include_str!("../schemas/foxglove/SceneUpdate.json");
const POSE_IN_FRAME: &str = include_str!("../schemas/foxglove/PoseInFrame.json");
const METRICS: &str = include_str!("../schemas/skein/Metrics.json");
const CBF: &str = include_str!("../schemas/skein/Cbf.json");

/// Colour of an agent the filter leaves alone, and of one it acts on (RGBA).
const CALM: [f64; 4] = [0.2, 0.55, 1.0, 0.85];
const ACTING: [f64; 4] = [1.0, 0.45, 0.1, 0.95];
const REFERENCE: [f64; 4] = [0.3, 0.9, 0.4, 0.8];
const EDGE: [f64; 4] = [0.85, 0.85, 0.85, 0.6];
const OBSTACLE: [f64; 4] = [0.9, 0.2, 0.2, 0.35];

/// What the writer needs to know about the run besides its frames.
pub struct RunInfo {
    agents: usize,
    safety_distance_m: f64,
    cbf: bool,
    /// Per topology: its name and edges (from, to), 0-based.
    topologies: Vec<(String, Vec<(usize, usize)>)>,
    /// Names of the environment constraints, in the order of the metrics' clearances.
    constraints: Vec<String>,
    /// Obstacles: centre and radius (m).
    obstacles: Vec<([f64; 3], f64)>,
    /// Further metadata (key, value) stored in the file.
    metadata: BTreeMap<String, String>,
}

impl RunInfo {
    /// The facts of `system` the file shows.
    pub fn of(system: &System) -> Self {
        let safety = system.safety();
        let constraints = skein::sim::metrics::environment(safety)
            .iter()
            .map(|e| match e.what {
                skein::safety::Constraint::Obstacle { index } => format!("obstacle {}", index + 1),
                other => other.to_string(),
            })
            .collect();
        let topologies = system
            .topologies()
            .iter()
            .map(|t| (t.name().to_string(), t.edges().iter().map(|e| (e.from, e.to)).collect()))
            .collect();
        let sim = system.sim();
        let mut metadata = BTreeMap::new();
        metadata.insert("scenario".into(), system.name.clone());
        metadata.insert("agents".into(), system.agents().to_string());
        metadata.insert("dt_s".into(), sim.dt_s.to_string());
        metadata.insert("steps".into(), system.steps().to_string());
        metadata.insert("record_every".into(), sim.record_every.to_string());
        metadata.insert("safety_distance_m".into(), safety.safety_distance_m.to_string());
        metadata.insert("cbf".into(), safety.enabled.to_string());
        metadata.insert("frame_id".into(), "world".into());
        metadata.insert("skein_version".into(), env!("CARGO_PKG_VERSION").into());
        Self {
            agents: system.agents(),
            safety_distance_m: safety.safety_distance_m,
            cbf: safety.enabled,
            topologies,
            constraints,
            obstacles: safety.obstacles.iter().map(|o| (o.centre, o.radius)).collect(),
            metadata,
        }
    }

    /// Whether `/topology` is written: every topology small enough.
    fn draws_topology(&self) -> bool {
        self.topologies.iter().all(|(_, e)| e.len() <= TOPOLOGY_MAX_EDGES)
    }
}

/// One recorded frame, copied for the writer thread.
struct FrameMsg {
    step: u64,
    t: f64,
    mode: usize,
    /// Positions, then reference positions: 3 values per agent each.
    p: Vec<f64>,
    r: Vec<f64>,
    /// ‖u_i − û_i‖ per agent.
    correction: Vec<f64>,
    closest: Option<(f64, usize, usize)>,
    closest_time_s: f64,
    closest_sampled: Option<(f64, usize, usize)>,
    clearance: Vec<(f64, usize)>,
    max_error_m: f64,
    filter: skein::safety::FilterStep,
}

/// The simulation side of the MCAP stream: copies frames and hands them to the writer.
pub struct McapStream {
    tx: Option<SyncSender<FrameMsg>>,
    writer: McapWriter,
}

/// The MCAP file being written by its own thread.
pub struct McapWriter {
    path: PathBuf,
    handle: Option<JoinHandle<Result<McapStats>>>,
}

/// What was written: messages per topic.
#[derive(Debug, Clone, Default)]
pub struct McapStats {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
}

impl McapWriter {
    /// Waits until every message is written and the file is in place; any error names the
    /// file, and then no file of that name was written.
    pub fn wait(mut self) -> Result<McapStats> {
        let handle = self.handle.take().expect("joined only here or on drop");
        match handle.join() {
            Ok(r) => r,
            Err(_) => Err(anyhow!("the writer of {} panicked", self.path.display())),
        }
    }
}

impl Drop for McapWriter {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl McapStream {
    /// Starts writing `path` for the run described by `info`.
    pub fn start(path: &Path, info: RunInfo) -> Result<Self> {
        let file = AtomicFile::create(path)?;
        let (tx, rx) = sync_channel::<FrameMsg>(FRAMES_IN_FLIGHT);
        let name = path.display().to_string();
        let handle = std::thread::Builder::new()
            .name("run.mcap".into())
            .spawn(move || {
                let (file, stats) = write_all(file, &info, rx).with_context(|| format!("cannot write {name}"))?;
                file.commit()?;
                Ok(stats)
            })
            .context("cannot start the MCAP writer thread")?;
        Ok(Self { tx: Some(tx), writer: McapWriter { path: path.to_path_buf(), handle: Some(handle) } })
    }

    /// Hands a recorded frame to the writer.
    pub fn push(&mut self, f: &Frame<'_>) {
        let Some(tx) = &self.tx else { return };
        let mut p = Vec::with_capacity(3 * f.p.len());
        let mut r = Vec::with_capacity(3 * f.p.len());
        for (pi, ri) in f.p.iter().zip(f.r) {
            p.extend_from_slice(pi.as_slice());
            r.extend_from_slice(ri.p.as_slice());
        }
        let correction = f.u.iter().zip(f.u_hat).map(|(u, uh)| (u - uh).norm()).collect();
        let m = f.metrics;
        let msg = FrameMsg {
            step: f.step,
            t: f.t,
            mode: f.mode,
            p,
            r,
            correction,
            closest: m.closest,
            closest_time_s: m.closest_time_s,
            closest_sampled: m.closest_sampled,
            clearance: m.clearance.clone(),
            max_error_m: m.max_error_m,
            filter: m.filter,
        };
        if tx.send(msg).is_err() {
            self.tx = None; // the writer stopped on an error; wait() reports it
        }
    }

    /// Closes the stream: the writer finishes the file.
    pub fn close(mut self) -> McapWriter {
        drop(self.tx.take());
        let handle = self.writer.handle.take();
        McapWriter { path: self.writer.path.clone(), handle }
    }
}

/// Channels of the file, with their ids.
struct Channels {
    agents: u16,
    references: u16,
    topology: Option<u16>,
    poses: Vec<u16>,
    metrics: u16,
    cbf: u16,
    obstacles: Option<u16>,
}

type Sink = ::mcap::write::NoSeek<BufWriter<AtomicFile>>;

/// The writer thread: channels first, then each frame's messages; returns the file, complete,
/// for its commit.
fn write_all(file: AtomicFile, info: &RunInfo, rx: Receiver<FrameMsg>) -> Result<(AtomicFile, McapStats)> {
    let sink: Sink = ::mcap::write::NoSeek::new(BufWriter::with_capacity(1 << 20, file));
    let options = ::mcap::WriteOptions::new()
        .profile("")
        .library(format!("skein {}", env!("CARGO_PKG_VERSION")))
        .compression(Some(::mcap::Compression::Lz4))
        .chunk_size(Some(CHUNK_BYTES))
        .disable_seeking(true);
    let mut w = options.create(sink)?;
    let json = BTreeMap::new();
    let scene = w.add_schema("foxglove.SceneUpdate", "jsonschema", SCENE_UPDATE.as_bytes())?;
    let pose = w.add_schema("foxglove.PoseInFrame", "jsonschema", POSE_IN_FRAME.as_bytes())?;
    let metrics = w.add_schema("skein.Metrics", "jsonschema", METRICS.as_bytes())?;
    let cbf = w.add_schema("skein.Cbf", "jsonschema", CBF.as_bytes())?;
    let ch = Channels {
        agents: w.add_channel(scene, "/agents", "json", &json)?,
        references: w.add_channel(scene, "/references", "json", &json)?,
        topology: info.draws_topology().then(|| w.add_channel(scene, "/topology", "json", &json)).transpose()?,
        poses: if info.agents <= POSE_MAX_AGENTS {
            (1..=info.agents)
                .map(|i| w.add_channel(pose, &format!("/agents/{i}/pose"), "json", &json))
                .collect::<Result<_, _>>()?
        } else {
            Vec::new()
        },
        metrics: w.add_channel(metrics, "/metrics", "json", &json)?,
        cbf: w.add_channel(cbf, "/cbf", "json", &json)?,
        obstacles: (!info.obstacles.is_empty())
            .then(|| w.add_channel(scene, "/obstacles", "json", &json))
            .transpose()?,
    };
    let mut metadata = info.metadata.clone();
    let omitted = |what: &str, why: String| format!("{what} not written: {why}");
    if ch.topology.is_none() {
        metadata.insert(
            "topology".into(),
            omitted("/topology", format!("a topology has more than {TOPOLOGY_MAX_EDGES} edges")),
        );
    }
    if ch.poses.is_empty() {
        metadata.insert(
            "poses".into(),
            omitted("/agents/<i>/pose", format!("more than {POSE_MAX_AGENTS} agents (see /agents)")),
        );
    }
    w.write_metadata(&::mcap::records::Metadata { name: "skein".into(), metadata })?;

    let mut out = Out { w, seq: BTreeMap::new(), stats: McapStats::default(), names: BTreeMap::new() };
    for (id, topic) in
        [(ch.agents, "/agents"), (ch.references, "/references"), (ch.metrics, "/metrics"), (ch.cbf, "/cbf")]
    {
        out.names.insert(id, topic.to_string());
    }
    if let Some(id) = ch.topology {
        out.names.insert(id, "/topology".into());
    }
    if let Some(id) = ch.obstacles {
        out.names.insert(id, "/obstacles".into());
    }
    for (i, &id) in ch.poses.iter().enumerate() {
        out.names.insert(id, format!("/agents/{}/pose", i + 1));
    }
    let mut buf = String::new();
    let mut first = true;
    while let Ok(f) = rx.recv() {
        let ns = time_ns(f.t);
        if first {
            if let Some(id) = ch.obstacles {
                obstacles_json(&mut buf, ns, info);
                out.write(id, ns, &buf)?;
            }
            first = false;
        }
        agents_json(&mut buf, ns, info, &f);
        out.write(ch.agents, ns, &buf)?;
        references_json(&mut buf, ns, info, &f);
        out.write(ch.references, ns, &buf)?;
        if let Some(id) = ch.topology {
            topology_json(&mut buf, ns, info, &f);
            out.write(id, ns, &buf)?;
        }
        for (i, &id) in ch.poses.iter().enumerate() {
            pose_json(&mut buf, ns, &f.p[3 * i..3 * i + 3]);
            out.write(id, ns, &buf)?;
        }
        metrics_json(&mut buf, ns, info, &f);
        out.write(ch.metrics, ns, &buf)?;
        cbf_json(&mut buf, ns, info, &f);
        out.write(ch.cbf, ns, &buf)?;
    }
    let Out { mut w, stats, .. } = out;
    w.finish()?;
    let file = w.into_inner().into_inner().into_inner().map_err(|e| e.into_error())?;
    Ok((file, stats))
}

/// The writer with per-channel sequence numbers and counts.
struct Out {
    w: ::mcap::Writer<Sink>,
    seq: BTreeMap<u16, u32>,
    stats: McapStats,
    names: BTreeMap<u16, String>,
}

impl Out {
    fn write(&mut self, channel_id: u16, ns: u64, data: &str) -> Result<()> {
        let seq = self.seq.entry(channel_id).or_insert(0);
        let header = ::mcap::records::MessageHeader { channel_id, sequence: *seq, log_time: ns, publish_time: ns };
        *seq += 1;
        self.w.write_to_known_channel(&header, data.as_bytes())?;
        *self.stats.messages.entry(self.names[&channel_id].clone()).or_insert(0) += 1;
        Ok(())
    }
}

/// t (s, ≥ 0) in nanoseconds, rounded.
fn time_ns(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

/// Appends `x` as JSON: the shortest decimal that parses back to it, `null` if not finite.
fn num(o: &mut String, x: f64) {
    if x.is_finite() {
        o.push_str(ryu::Buffer::new().format(x));
    } else {
        o.push_str("null");
    }
}

fn stamp(o: &mut String, ns: u64) {
    o.push_str(&format!("{{\"sec\":{},\"nsec\":{}}}", ns / 1_000_000_000, ns % 1_000_000_000));
}

fn vec3(o: &mut String, key: &str, v: &[f64]) {
    o.push('"');
    o.push_str(key);
    o.push_str("\":{\"x\":");
    num(o, v[0]);
    o.push_str(",\"y\":");
    num(o, v[1]);
    o.push_str(",\"z\":");
    num(o, v[2]);
    o.push('}');
}

fn color(o: &mut String, c: [f64; 4]) {
    o.push_str("\"color\":{\"r\":");
    num(o, c[0]);
    o.push_str(",\"g\":");
    num(o, c[1]);
    o.push_str(",\"b\":");
    num(o, c[2]);
    o.push_str(",\"a\":");
    num(o, c[3]);
    o.push('}');
}

/// A pose at `p` with identity orientation.
fn pose(o: &mut String, p: &[f64]) {
    o.push_str("\"pose\":{");
    vec3(o, "position", p);
    o.push_str(",\"orientation\":{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}");
}

fn sphere(o: &mut String, p: &[f64], diameter: f64, c: [f64; 4]) {
    o.push('{');
    pose(o, p);
    o.push(',');
    vec3(o, "size", &[diameter; 3]);
    o.push(',');
    color(o, c);
    o.push('}');
}

/// A JSON string literal.
fn string(o: &mut String, s: &str) {
    o.push_str(&serde_json::Value::String(s.to_string()).to_string());
}

/// A SceneEntity with every field the schema requires: `spheres` and `lines` are written by
/// `fill`, given which of the two it is writing.
fn entity(o: &mut String, ns: u64, id: &str, metadata: &[(&str, &str)], fill: impl Fn(&mut String, &str)) {
    o.push_str("{\"timestamp\":");
    stamp(o, ns);
    o.push_str(",\"frame_id\":\"world\",\"id\":");
    string(o, id);
    o.push_str(",\"lifetime\":{\"sec\":0,\"nsec\":0},\"frame_locked\":false,\"metadata\":[");
    for (k, (key, value)) in metadata.iter().enumerate() {
        if k > 0 {
            o.push(',');
        }
        o.push_str("{\"key\":");
        string(o, key);
        o.push_str(",\"value\":");
        string(o, value);
        o.push('}');
    }
    o.push_str("],\"arrows\":[],\"cubes\":[],\"spheres\":[");
    fill(o, "spheres");
    o.push_str("],\"cylinders\":[],\"lines\":[");
    fill(o, "lines");
    o.push_str("],\"triangles\":[],\"texts\":[],\"models\":[]}");
}

fn agents_json(o: &mut String, ns: u64, info: &RunInfo, f: &FrameMsg) {
    o.clear();
    o.push_str("{\"deletions\":[],\"entities\":[");
    for i in 0..info.agents {
        if i > 0 {
            o.push(',');
        }
        let acting = f.correction[i] > 0.0;
        let state = if acting { "acting" } else { "free" };
        entity(o, ns, &format!("agent/{}", i + 1), &[("filter", state)], |o, what| {
            if what == "spheres" {
                sphere(o, &f.p[3 * i..3 * i + 3], info.safety_distance_m, if acting { ACTING } else { CALM });
            }
        });
    }
    o.push_str("]}");
}

fn references_json(o: &mut String, ns: u64, info: &RunInfo, f: &FrameMsg) {
    o.clear();
    o.push_str("{\"deletions\":[],\"entities\":[");
    entity(o, ns, "references", &[], |o, what| {
        if what == "spheres" {
            for i in 0..info.agents {
                if i > 0 {
                    o.push(',');
                }
                sphere(o, &f.r[3 * i..3 * i + 3], 0.2 * info.safety_distance_m, REFERENCE);
            }
        }
    });
    o.push_str("]}");
}

fn topology_json(o: &mut String, ns: u64, info: &RunInfo, f: &FrameMsg) {
    o.clear();
    let (name, edges) = &info.topologies[f.mode];
    let mode = (f.mode + 1).to_string();
    o.push_str("{\"deletions\":[],\"entities\":[");
    entity(o, ns, "topology", &[("topology", &mode), ("name", name)], |o, what| {
        if what == "lines" {
            // LINE_LIST: segment p_j → p_i per edge j → i.
            o.push_str("{\"type\":2,");
            pose(o, &[0.0; 3]);
            o.push_str(",\"thickness\":2,\"scale_invariant\":true,\"points\":[");
            for (k, &(j, i)) in edges.iter().enumerate() {
                if k > 0 {
                    o.push(',');
                }
                for (n, a) in [j, i].into_iter().enumerate() {
                    if n > 0 {
                        o.push(',');
                    }
                    let p = &f.p[3 * a..3 * a + 3];
                    o.push_str("{\"x\":");
                    num(o, p[0]);
                    o.push_str(",\"y\":");
                    num(o, p[1]);
                    o.push_str(",\"z\":");
                    num(o, p[2]);
                    o.push('}');
                }
            }
            o.push_str("],");
            color(o, EDGE);
            o.push_str(",\"colors\":[],\"indices\":[]}");
        }
    });
    o.push_str("]}");
}

fn obstacles_json(o: &mut String, ns: u64, info: &RunInfo) {
    o.clear();
    o.push_str("{\"deletions\":[],\"entities\":[");
    for (k, (c, radius)) in info.obstacles.iter().enumerate() {
        if k > 0 {
            o.push(',');
        }
        entity(o, ns, &format!("obstacle/{}", k + 1), &[], |o, what| {
            if what == "spheres" {
                sphere(o, c, 2.0 * radius, OBSTACLE);
            }
        });
    }
    o.push_str("]}");
}

fn pose_json(o: &mut String, ns: u64, p: &[f64]) {
    o.clear();
    o.push_str("{\"timestamp\":");
    stamp(o, ns);
    o.push_str(",\"frame_id\":\"world\",");
    pose(o, p);
    o.push('}');
}

fn head(o: &mut String, ns: u64, f: &FrameMsg) {
    o.clear();
    o.push_str("{\"timestamp\":");
    stamp(o, ns);
    o.push_str(",\"t_s\":");
    num(o, f.t);
    o.push_str(&format!(",\"step\":{}", f.step));
}

fn metrics_json(o: &mut String, ns: u64, info: &RunInfo, f: &FrameMsg) {
    head(o, ns, f);
    o.push_str(&format!(",\"topology\":{},\"topology_name\":", f.mode + 1));
    string(o, &info.topologies[f.mode].0);
    o.push_str(",\"closest_m\":");
    match f.closest {
        Some((d, i, j)) => {
            num(o, d);
            o.push_str(&format!(",\"closest_pair\":[{},{}],\"closest_time_s\":", i + 1, j + 1));
            num(o, f.closest_time_s);
            o.push_str(",\"closest_margin_m\":");
            num(o, d - info.safety_distance_m);
        }
        None => o.push_str("null,\"closest_pair\":null,\"closest_time_s\":null,\"closest_margin_m\":null"),
    }
    o.push_str(",\"closest_sampled_m\":");
    match f.closest_sampled {
        Some((d, i, j)) => {
            num(o, d);
            o.push_str(&format!(",\"closest_sampled_pair\":[{},{}]", i + 1, j + 1));
        }
        None => o.push_str("null,\"closest_sampled_pair\":null"),
    }
    o.push_str(",\"max_tracking_error_m\":");
    num(o, f.max_error_m);
    o.push_str(",\"min_clearance_m\":");
    match f.clearance.iter().map(|c| c.0).reduce(f64::min) {
        Some(c) => num(o, c),
        None => o.push_str("null"),
    }
    o.push_str(",\"clearance\":[");
    for (k, &(c, agent)) in f.clearance.iter().enumerate() {
        if k > 0 {
            o.push(',');
        }
        o.push_str("{\"constraint\":");
        let name = info.constraints.get(k).cloned().unwrap_or_else(|| format!("constraint {}", k + 1));
        string(o, &name);
        o.push_str(",\"clearance_m\":");
        num(o, c);
        o.push_str(&format!(",\"agent\":{}}}", agent + 1));
    }
    o.push_str("]}");
}

fn cbf_json(o: &mut String, ns: u64, info: &RunInfo, f: &FrameMsg) {
    head(o, ns, f);
    let s = &f.filter;
    let acting = f.correction.iter().filter(|&&c| c > 0.0).count();
    o.push_str(&format!(
        ",\"enabled\":{},\"active\":{},\"infeasible\":{},\"failed\":{},\"solves\":{},\"max_slack\":",
        info.cbf, s.active, s.infeasible, s.failed, s.solves
    ));
    num(o, s.max_slack);
    o.push_str(&format!(",\"acting_count\":{acting},\"acting\":["));
    for (i, &c) in f.correction.iter().enumerate() {
        if i > 0 {
            o.push(',');
        }
        o.push_str(if c > 0.0 { "true" } else { "false" });
    }
    o.push_str("],\"correction_mps2\":[");
    for (i, &c) in f.correction.iter().enumerate() {
        if i > 0 {
            o.push(',');
        }
        num(o, c);
    }
    o.push_str("]}");
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every message kind is valid JSON; numbers round-trip and non-finite values are null.
    #[test]
    fn messages_are_json_with_exact_numbers() {
        let info = RunInfo {
            agents: 2,
            safety_distance_m: 2.0,
            cbf: true,
            topologies: vec![("ring \"a\"".into(), vec![(0, 1), (1, 0)])],
            constraints: vec!["obstacle 1".into()],
            obstacles: vec![([1.0, 2.0, 3.0], 0.5)],
            metadata: BTreeMap::new(),
        };
        let f = FrameMsg {
            step: 3,
            t: 0.1 + 0.2,
            mode: 0,
            p: vec![0.1, -1e-10, 5e300, f64::NAN, 1.0, 2.0],
            r: vec![0.0; 6],
            correction: vec![0.0, 0.25],
            closest: Some((1.5, 0, 1)),
            closest_time_s: 0.305,
            closest_sampled: Some((1.75, 0, 1)),
            clearance: vec![(-0.125, 1)],
            max_error_m: 0.5,
            filter: Default::default(),
        };
        let ns = time_ns(f.t);
        assert_eq!(ns, 300_000_000);
        let mut o = String::new();
        let mut parse = |write: &dyn Fn(&mut String)| {
            write(&mut o);
            serde_json::from_str::<serde_json::Value>(&o).unwrap_or_else(|e| panic!("{e}: {o}"))
        };
        let a = parse(&|o| agents_json(o, ns, &info, &f));
        let s = &a["entities"][0]["spheres"][0];
        assert_eq!(s["pose"]["position"]["x"].as_f64().unwrap().to_bits(), 0.1f64.to_bits());
        assert_eq!(s["pose"]["position"]["y"].as_f64().unwrap(), -1e-10);
        assert!(a["entities"][1]["spheres"][0]["pose"]["position"]["x"].is_null());
        assert_eq!(a["entities"][1]["metadata"][0]["value"], "acting");
        assert_eq!(a["entities"][0]["timestamp"]["nsec"], 300_000_000);
        let t = parse(&|o| topology_json(o, ns, &info, &f));
        assert_eq!(t["entities"][0]["lines"][0]["points"].as_array().unwrap().len(), 4);
        assert_eq!(t["entities"][0]["metadata"][1]["value"], "ring \"a\"");
        let m = parse(&|o| metrics_json(o, ns, &info, &f));
        assert_eq!(m["closest_pair"], serde_json::json!([1, 2]));
        assert_eq!(m["closest_margin_m"], -0.5);
        assert_eq!((m["closest_time_s"].as_f64(), m["closest_sampled_m"].as_f64()), (Some(0.305), Some(1.75)));
        assert_eq!(m["closest_sampled_pair"], serde_json::json!([1, 2]));
        assert_eq!(m["min_clearance_m"], -0.125);
        assert_eq!(m["t_s"].as_f64().unwrap().to_bits(), (0.1f64 + 0.2).to_bits());
        let c = parse(&|o| cbf_json(o, ns, &info, &f));
        assert_eq!(c["acting"], serde_json::json!([false, true]));
        assert_eq!(c["acting_count"], 1);
        let colour = |c: &serde_json::Value| ["r", "g", "b", "a"].map(|k| c[k].as_f64().unwrap());
        let position = |p: &serde_json::Value| ["x", "y", "z"].map(|k| p["position"][k].as_f64().unwrap());
        let obstacles = parse(&|o| obstacles_json(o, ns, &info));
        let e = &obstacles["entities"].as_array().unwrap()[..];
        assert_eq!(e.len(), 1);
        assert_eq!(e[0]["id"], "obstacle/1");
        assert_eq!(e[0]["frame_id"], "world");
        let s = &e[0]["spheres"][0];
        assert_eq!(position(&s["pose"]), [1.0, 2.0, 3.0]);
        assert_eq!(s["size"], serde_json::json!({"x": 1.0, "y": 1.0, "z": 1.0}), "the diameter, 2 × 0.5 m");
        assert_eq!(colour(&s["color"]), OBSTACLE);
        let pose = parse(&|o| pose_json(o, ns, &f.p[..3]));
        assert_eq!(pose["frame_id"], "world");
        assert_eq!(pose["timestamp"], serde_json::json!({"sec": 0, "nsec": 300_000_000}));
        let [x, y, z] = position(&pose["pose"]);
        // (serde_json reads 5e300 to within an ulp; the writer's text is ryu's exact shortest.)
        assert!(x == 0.1 && y == -1e-10 && (z / 5e300 - 1.0).abs() <= f64::EPSILON, "{pose}");
        assert_eq!(pose["pose"]["orientation"], serde_json::json!({"x": 0, "y": 0, "z": 0, "w": 1}));
        let refs = parse(&|o| references_json(o, ns, &info, &f));
        let spheres = refs["entities"][0]["spheres"].as_array().unwrap();
        assert_eq!(refs["entities"][0]["id"], "references");
        assert_eq!(spheres.len(), 2, "one per agent");
        for s in spheres {
            assert_eq!(position(&s["pose"]), [0.0; 3]);
            // A fifth of D_s = 2 m (0.2 · 2 rounds to 0.4 in f64).
            assert_eq!(s["size"]["x"].as_f64(), Some(0.2 * 2.0));
            assert_eq!(colour(&s["color"]), REFERENCE);
        }
    }
}
