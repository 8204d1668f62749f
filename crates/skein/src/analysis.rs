//! The whole-system stability analysis behind `skein analyze` (model §4, §6): Theorem 1(b) per
//! topology, the sampled-data check at the scenario's dt ([`crate::stability::sampled`]), the
//! references' feasibility (Theorem 1(a)) and continuity at phase changes (Theorems 2–3), and
//! Theorem 3's Lyapunov certificate on the topologies the switching signal uses.
//!
//! # Sizing: what is computed at which N
//! The parts cost very different amounts, so each is sized before it runs ([`plan`]) and
//! whatever is not computed is listed in [`AnalysisReport::skipped`] with the reason — never
//! left out silently:
//! - **Laplacian spectra** (Theorem 1(b), sampled data): exact from structure at any N for
//!   acyclic and circulant graphs (rings, stars, paths, complete graphs, trees), O(N + E);
//!   otherwise a dense O(N³) eigen-decomposition up to
//!   [`AnalysisSettings::max_dense_agents`] (default 500 agents, about 0.3 s), and past it
//!   Theorem 1 is *not decided* for that topology and the sampled-data check covers λ = 0 only
//!   (see [`crate::stability::theorem1`]).
//! - **Theorem 3's SDP** has (2N)×(2N) blocks per mode and its cost grows like N⁶ (measured: a
//!   solve of one 40×40 block, N = 20, takes about 3 s); it runs only when the block dimension
//!   is at most [`AnalysisSettings::max_sdp_dimension`] (default 40, i.e. N ≤ 20). Past it no
//!   P_h is computed (they would hold 4N² numbers each). A scenario that never switches then
//!   still gets a verdict from Theorem 1 alone (a fixed topology needs no Lyapunov function).
//!   Without a common P, the dwell-time search over M P's at once runs only up to
//!   [`MAX_DWELL_UNKNOWNS`] unknowns (two modes: N ≤ 14; three: N ≤ 11).
//! - **Reference feasibility** evaluates every agent's reference at `feasibility_samples`
//!   instants per phase, capped at `feasibility_budget` agent-samples per phase (so large
//!   swarms are sampled at fewer instants; the count used is reported).
//!
//! [`plan`] also estimates the time of the remaining long parts, so that a caller can warn
//! before starting, and [`analyze_with_progress`] reports progress through a callback (the
//! library prints nothing).

use crate::protocol::Gains;
use crate::reference::FormationPlan;
use crate::sim::System;
use crate::stability::sampled::{check_spectrum_sampled, SampledReport};
use crate::stability::theorem1::{check_topology_with, laplacian_spectrum, spectrum_method};
use crate::stability::{
    analyse_topologies_observed, error_system, verify_certificate, CertificateCheck, Coordinates, LmiSettings,
    SpectrumMethod, TopologyReport, Work,
};
use serde::{Deserialize, Serialize};

/// Finite-difference step for the feasibility check (s).
const FD_STEP_S: f64 = 1e-4;
/// Mismatch below which a reference counts as feasible (m/s, m/s²): far above the central
/// difference's truncation and rounding error for smooth references, far below any modelling slip.
pub const FEASIBILITY_TOL: f64 = 1e-5;

/// Theorem 1(a) in one phase: how far the reference's stated derivatives are from the
/// derivatives of its position and velocity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseFeasibility {
    /// Phase index k (0-based).
    pub phase: usize,
    /// Phase start (s).
    pub start_s: f64,
    /// Phase end (s): the next phase's start, or the horizon.
    pub end_s: f64,
    /// max over agents and samples of ‖r_iv − d r_ip/dt‖ (m/s).
    pub max_velocity_mismatch: f64,
    /// max over agents and samples of ‖r_ia − d r_iv/dt‖ (m/s²).
    pub max_acceleration_mismatch: f64,
}

/// Theorem 1(a) over the whole plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feasibility {
    /// Whether every mismatch is below [`FEASIBILITY_TOL`].
    pub holds: bool,
    /// Instants sampled per phase (each at every agent).
    pub samples_per_phase: usize,
    /// Largest velocity mismatch over phases (m/s).
    pub max_velocity_mismatch: f64,
    /// Largest acceleration mismatch over phases (m/s²).
    pub max_acceleration_mismatch: f64,
    /// Per phase.
    pub phases: Vec<PhaseFeasibility>,
}

/// The reference's jump at one phase change (model §4 continuity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Continuity {
    /// Phase index k ≥ 1 that starts here.
    pub phase: usize,
    /// t_k (s).
    pub time_s: f64,
    /// max over agents of ‖r_ip(t_k⁺) − r_ip(t_k⁻)‖ (m).
    pub position_jump_m: f64,
    /// max over agents of ‖r_iv(t_k⁺) − r_iv(t_k⁻)‖ (m/s).
    pub velocity_jump_mps: f64,
    /// False when a jump breaks the continuity that Theorems 2–3 assume.
    pub continuous: bool,
}

/// Checks Theorem 1(a) on `samples` instants per phase over [0, horizon_s] by central
/// differences of the reference itself (never of the simulation).
pub fn feasibility(plan: &FormationPlan, horizon_s: f64, samples: usize) -> Feasibility {
    let phases = plan.phases();
    let mut out = Vec::with_capacity(phases.len());
    let h = FD_STEP_S;
    for (k, ph) in phases.iter().enumerate() {
        let end = phases.get(k + 1).map_or(horizon_s, |n| n.start_s).max(ph.start_s);
        let (mut mv, mut ma) = (0.0f64, 0.0f64);
        // Stay 2h inside the phase so every difference sees one phase only.
        let (lo, hi) = (ph.start_s + 2.0 * h, end - 2.0 * h);
        if hi > lo {
            for s in 0..samples {
                let t = lo + (hi - lo) * (s as f64 + 0.5) / samples as f64;
                for i in 0..plan.agents() {
                    let (r, rp, rm) = (plan.reference(i, t), plan.reference(i, t + h), plan.reference(i, t - h));
                    mv = mv.max((r.v - (rp.p - rm.p) / (2.0 * h)).norm());
                    ma = ma.max((r.a - (rp.v - rm.v) / (2.0 * h)).norm());
                }
            }
        }
        out.push(PhaseFeasibility {
            phase: k,
            start_s: ph.start_s,
            end_s: end,
            max_velocity_mismatch: mv,
            max_acceleration_mismatch: ma,
        });
    }
    let mv = out.iter().map(|p| p.max_velocity_mismatch).fold(0.0, f64::max);
    let ma = out.iter().map(|p| p.max_acceleration_mismatch).fold(0.0, f64::max);
    Feasibility {
        holds: mv < FEASIBILITY_TOL && ma < FEASIBILITY_TOL,
        samples_per_phase: samples,
        max_velocity_mismatch: mv,
        max_acceleration_mismatch: ma,
        phases: out,
    }
}

/// The jump at every phase change; `continuous` when both jumps are below 1e-9.
pub fn continuity(plan: &FormationPlan) -> Vec<Continuity> {
    (1..plan.phases().len())
        .map(|k| {
            let (pj, vj) = plan.jump_at(k);
            Continuity {
                phase: k,
                time_s: plan.phases()[k].start_s,
                position_jump_m: pj,
                velocity_jump_mps: vj,
                continuous: pj < 1e-9 && vj < 1e-9,
            }
        })
        .collect()
}

/// Settings of [`analyze`] (defaults in brackets; module docs for the sizing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnalysisSettings {
    /// Theorem 3's searches \[`LmiSettings::default()` with `max_dwell_unknowns` =
    /// [`MAX_DWELL_UNKNOWNS`]\].
    pub lmi: LmiSettings,
    /// Largest N whose Laplacian is decomposed densely when the graph has no structure
    /// \[[`crate::stability::MAX_DENSE_AGENTS`] = 500\].
    pub max_dense_agents: usize,
    /// Largest LMI block dimension n for Theorem 3 — 2N, or 2(N − 1) when k1 = k2 = 0
    /// \[[`MAX_SDP_DIMENSION`] = 40\].
    pub max_sdp_dimension: usize,
    /// Reference samples per phase for Theorem 1(a) \[2000\].
    pub feasibility_samples: usize,
    /// At most this many agent-samples (N × instants) per phase, and at least 16 instants
    /// \[1 000 000\].
    pub feasibility_budget: usize,
}

/// Default of [`AnalysisSettings::max_sdp_dimension`]: n ≤ 40, i.e. N ≤ 20 agents when
/// k1, k2 > 0 — one solve of the common-P problem then takes a few seconds (measured: 2.8 s
/// for one mode, 4.4 s for two, at N = 20).
pub const MAX_SDP_DIMENSION: usize = 40;

/// Default cap on the dwell-time search's unknowns M·n(n+1)/2 in [`AnalysisSettings::lmi`]:
/// 820, those of one 40×40 P, so that each of its tens of solves costs about as much as a
/// common-P solve at the dimension limit (two modes: N ≤ 14; three: N ≤ 11).
pub const MAX_DWELL_UNKNOWNS: usize = 820;

impl Default for AnalysisSettings {
    fn default() -> Self {
        Self {
            lmi: LmiSettings { max_dwell_unknowns: MAX_DWELL_UNKNOWNS, ..LmiSettings::default() },
            max_dense_agents: crate::stability::MAX_DENSE_AGENTS,
            max_sdp_dimension: MAX_SDP_DIMENSION,
            feasibility_samples: 2000,
            feasibility_budget: 1_000_000,
        }
    }
}

/// Rough speeds behind [`AnalysisPlan`]'s estimates, measured on one core of the development
/// machine (x86-64, release build); a guide for warnings, not a promise.
mod speed {
    /// Dense real Schur of an N×N Laplacian: seconds per N³ (0.29 s at N = 500).
    pub const DENSE_S_PER_N3: f64 = 2.6e-9;
    /// One SDP margin solve with u unknowns and one Lyapunov block: seconds per u³ (2.8 s at
    /// u = 820, N = 20); each further block adds half of that.
    pub const SDP_S_PER_UNKNOWN3: f64 = 5e-9;
    /// One reference evaluation of one agent (position, velocity, acceleration).
    pub const REFERENCE_S: f64 = 2.5e-8;
}

/// Theorem 3's SDP as sized before solving.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SdpPlan {
    /// The modes (topologies) the switching signal uses.
    pub modes: Vec<String>,
    /// LMI block dimension n: 2N, or 2(N − 1) in disagreement coordinates.
    pub dimension: usize,
    /// Unknowns of the common-P problem: n(n+1)/2.
    pub unknowns: usize,
    /// Unknowns of the multiple-Lyapunov (dwell-time) problem: M·n(n+1)/2.
    pub dwell_unknowns: usize,
    /// Whether it runs: `dimension` ≤ [`AnalysisSettings::max_sdp_dimension`].
    pub run: bool,
    /// Whether the dwell-time search may run if no common P exists: `dwell_unknowns` ≤
    /// [`LmiSettings::max_dwell_unknowns`].
    pub dwell_allowed: bool,
    /// Estimated time of one common-P solve (s); the common-α search needs one to about
    /// fifteen.
    pub seconds_per_solve: f64,
    /// Estimated time of one dwell-time solve (s), rougher than the common-P one (calibrated
    /// on common-P solves only); that search needs tens of them.
    pub seconds_per_dwell_solve: f64,
}

/// What [`analyze`] will compute, sized before it starts (module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalysisPlan {
    /// Agents N.
    pub agents: usize,
    /// How each topology's spectrum will be obtained, in scenario order.
    pub spectra: Vec<SpectrumMethod>,
    /// Estimated time of the dense spectra (s).
    pub dense_spectra_s: f64,
    /// Reference instants per phase.
    pub feasibility_samples: usize,
    /// Estimated time of the reference checks (s).
    pub references_s: f64,
    /// Theorem 3.
    pub sdp: SdpPlan,
}

impl AnalysisPlan {
    /// Estimated time of the work that is certain to run (s): the dense spectra, the reference
    /// checks and one SDP solve (a lower bound when the SDP runs).
    pub fn minimum_s(&self) -> f64 {
        self.dense_spectra_s + self.references_s + if self.sdp.run { self.sdp.seconds_per_solve } else { 0.0 }
    }
}

/// The stage [`analyze_with_progress`] is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Laplacian spectra and Theorem 1(b); `done`/`total` count topologies.
    Spectra,
    /// Reference feasibility; `done`/`total` count phases.
    References,
    /// Theorem 3's SDP; `done` counts solves, `total` is unknown.
    Theorem3,
}

/// One progress report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// The stage.
    pub stage: Stage,
    /// Units done in this stage.
    pub done: usize,
    /// Units in this stage, when known.
    pub total: Option<usize>,
}

/// Which part of the analysis a [`Skipped`] entry is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Part {
    /// Theorem 1(b) on a topology (its spectrum was not computed).
    Theorem1,
    /// The sampled-data check on a topology: only λ = 0 was checked.
    SampledData,
    /// Theorem 3's SDP.
    Theorem3,
}

/// A part of the analysis that was not computed, or only in part, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Skipped {
    /// Which part.
    pub part: Part,
    /// The topologies it concerns.
    pub topologies: Vec<String>,
    /// Why, with the size and the limit.
    pub reason: String,
}

/// Theorem 3 as `skein analyze` reports it: the certificate plus the schedule's own dwell.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LyapunovSummary {
    /// A common quadratic Lyapunov function exists (any switching is stable).
    pub common_exists: bool,
    /// Its best certified rate α (1/s).
    pub common_alpha: Option<f64>,
    /// A verified certificate is reported.
    pub certified: bool,
    /// The certificate's α (1/s).
    pub alpha: f64,
    /// The certificate's μ (1 with a common P).
    pub mu: f64,
    /// Smallest certified dwell time τ* = ln μ/α (s); 0 with a common P.
    pub min_dwell_s: Option<f64>,
    /// The switching signal's dwell τ_d (s); `None` when it never switches.
    pub schedule_dwell_s: Option<f64>,
    /// τ_d > τ* (or no switching at all, or a common P).
    pub dwell_ok: bool,
    /// Guaranteed decay rate of V, α − ln μ/τ_d (1/s), when `dwell_ok`.
    pub guaranteed_rate: Option<f64>,
    /// −max Re eig(F_h) per topology (1/s).
    pub decay_rates: Vec<f64>,
    /// Error coordinates of the matrices (full ε, or the disagreement η when k1 = k2 = 0).
    pub coordinates: Option<Coordinates>,
    /// Topologies the switching signal uses, in the order of `P` (Theorem 3 is about these).
    pub modes: Vec<String>,
    /// The P_h (2N×2N per axis, rows), certifying `alpha` and `mu`.
    #[serde(rename = "P")]
    pub p: Vec<Vec<Vec<f64>>>,
    /// The certificate re-checked with plain eigenvalues.
    pub check: CertificateCheck,
    /// SDP solves and Newton steps spent.
    pub work: Work,
    /// No common P exists and the dwell-time search was skipped for its size (see
    /// [`AnalysisReport::skipped`]); then `certified` is false.
    pub dwell_search_skipped: bool,
}

/// Everything `skein analyze` reports (model §6).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalysisReport {
    /// Scenario name.
    pub scenario: String,
    /// Number of agents N.
    pub agents: usize,
    /// Gains analysed.
    pub gains: Gains,
    /// Theorem 1(b) per topology (`theorem1` is null where the spectrum was skipped).
    pub topologies: Vec<TopologyReport>,
    /// The sampled-data check at the scenario's dt, per topology.
    pub sampled: Vec<SampledReport>,
    /// Theorem 1(a) on the references.
    pub feasibility: Feasibility,
    /// Jumps at phase changes.
    pub continuity: Vec<Continuity>,
    /// Theorem 3 on the modes the signal uses; None when its SDP was skipped (see `skipped`).
    pub lyapunov: Option<LyapunovSummary>,
    /// The modes the signal uses (Theorem 3 is about these).
    pub modes: Vec<String>,
    /// Parts not computed, or only in part, with the reason (module docs).
    pub skipped: Vec<Skipped>,
}

impl AnalysisReport {
    /// Theorem 1 holds on every topology (false if it fails or is undecided on any).
    pub fn theorem1_holds(&self) -> bool {
        self.topologies.iter().all(|t| t.theorem1.is_some_and(|t| t.holds))
    }

    /// Every reference change is continuous.
    pub fn continuous(&self) -> bool {
        self.continuity.iter().all(|c| c.continuous)
    }

    /// The sampled closed loop is stable at the scenario's dt on every topology checked.
    pub fn sampled_stable(&self) -> bool {
        self.sampled.iter().all(|s| s.check.stable)
    }
}

/// The topologies the switching signal uses, as indices in scenario order.
fn used_modes(system: &System) -> Vec<usize> {
    let mut used: Vec<usize> = system.schedule().pieces().map(|(_, m)| m).collect();
    used.sort_unstable();
    used.dedup();
    used
}

/// Sizes every part of [`analyze`] and estimates the time of the long ones (module docs).
/// Cheap: O(N + E) per topology.
pub fn plan(system: &System, settings: &AnalysisSettings) -> AnalysisPlan {
    let n = system.agents();
    let spectra: Vec<SpectrumMethod> =
        system.topologies().iter().map(|t| spectrum_method(t, settings.max_dense_agents)).collect();
    let dense = spectra.iter().filter(|m| **m == SpectrumMethod::Dense).count();
    let dense_spectra_s = dense as f64 * speed::DENSE_S_PER_N3 * (n as f64).powi(3);
    let samples = feasibility_samples(n, settings);
    let phases = system.plan().phases().len();
    let references_s = (phases * samples * n) as f64 * 3.0 * speed::REFERENCE_S;
    let modes = used_modes(system);
    let consensus = crate::stability::theorem1::is_consensus_only(system.gains());
    let dimension = if consensus { 2 * n.saturating_sub(1) } else { 2 * n };
    let per_p = dimension * (dimension + 1) / 2;
    let m = modes.len();
    // Blocks: P ⪰ tI and one Lyapunov block per mode (common P); per-mode P's, Lyapunov
    // blocks and the M(M − 1) pair blocks P_h ⪯ μP_g (dwell).
    let solve_s = |u: usize, blocks: usize| speed::SDP_S_PER_UNKNOWN3 * (u as f64).powi(3) * blocks as f64 / 2.0;
    AnalysisPlan {
        agents: n,
        spectra,
        dense_spectra_s,
        feasibility_samples: samples,
        references_s,
        sdp: SdpPlan {
            modes: modes.iter().map(|&k| system.topologies()[k].name().to_string()).collect(),
            dimension,
            unknowns: per_p,
            dwell_unknowns: m * per_p,
            run: dimension <= settings.max_sdp_dimension,
            dwell_allowed: m.saturating_mul(per_p) <= settings.lmi.max_dwell_unknowns,
            seconds_per_solve: solve_s(per_p, 1 + m),
            seconds_per_dwell_solve: solve_s(m * per_p, m * (m + 1)) / m.max(1) as f64,
        },
    }
}

/// A duration for messages: seconds, minutes, hours, days or years.
pub fn human_duration(s: f64) -> String {
    const YEAR: f64 = 365.25 * 86400.0;
    if !s.is_finite() {
        "forever".into()
    } else if s < 1.0 {
        format!("{s:.2} s")
    } else if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else if s < 2.0 * 86400.0 {
        format!("{:.0} h", s / 3600.0)
    } else if s < YEAR {
        format!("{:.0} days", s / 86400.0)
    } else {
        format!("{:.0e} years", s / YEAR)
    }
}

fn feasibility_samples(n: usize, settings: &AnalysisSettings) -> usize {
    settings.feasibility_samples.min((settings.feasibility_budget / n.max(1)).max(16))
}

/// [`analyze_with_progress`] without progress reports.
pub fn analyze(system: &System, settings: &AnalysisSettings) -> AnalysisReport {
    analyze_with_progress(system, settings, &mut |_| {})
}

/// Analyses a whole system, sized by `settings` (module docs): Theorem 1 per topology, the
/// sampled-data check at the scenario's dt, the references, and Theorem 3 on the topology set
/// with the realised switching signal's dwell. `progress` is called as work proceeds.
pub fn analyze_with_progress(
    system: &System,
    settings: &AnalysisSettings,
    progress: &mut dyn FnMut(Progress),
) -> AnalysisReport {
    let gains = *system.gains();
    let n = system.agents();
    let dt = system.sim().dt_s;
    let sized = plan(system, settings);
    let mut skipped = Vec::new();

    let count = system.topologies().len();
    progress(Progress { stage: Stage::Spectra, done: 0, total: Some(count) });
    let mut topologies = Vec::with_capacity(count);
    let mut sampled = Vec::with_capacity(count);
    for (k, t) in system.topologies().iter().enumerate() {
        let spectrum = laplacian_spectrum(t, settings.max_dense_agents);
        sampled.push(check_spectrum_sampled(t.name(), &spectrum, &gains, dt));
        topologies.push(check_topology_with(t, &gains, spectrum));
        progress(Progress { stage: Stage::Spectra, done: k + 1, total: Some(count) });
    }
    let undecided: Vec<String> = topologies.iter().filter(|t| t.theorem1.is_none()).map(|t| t.name.clone()).collect();
    if !undecided.is_empty() {
        let why = format!(
            "the Laplacian has no structure skein exploits (acyclic or circulant) and N = {n} is above the dense \
             eigen-decomposition limit of {} agents (O(N³) time, estimated at {} per topology)",
            settings.max_dense_agents,
            human_duration(speed::DENSE_S_PER_N3 * (n as f64).powi(3))
        );
        skipped.push(Skipped {
            part: Part::Theorem1,
            topologies: undecided.clone(),
            reason: format!("not decided: {why}"),
        });
        let checked = if crate::stability::theorem1::is_consensus_only(&gains) {
            "no eigenvalue was checked (with k1 = k2 = 0 the one known eigenvalue, λ = 0, is excluded)"
        } else {
            "only the eigenvalue λ = 0 (shared by every Laplacian) was checked, so the spectral radius is a lower \
             bound and the largest stable dt an upper bound"
        };
        skipped.push(Skipped { part: Part::SampledData, topologies: undecided, reason: format!("{checked}: {why}") });
    }

    let phases = system.plan().phases().len();
    progress(Progress { stage: Stage::References, done: 0, total: Some(phases) });
    let horizon = system.steps() as f64 * dt;
    let feasibility = feasibility(system.plan(), horizon, sized.feasibility_samples);
    progress(Progress { stage: Stage::References, done: phases, total: Some(phases) });

    // Only the modes the signal actually uses matter for Theorem 3.
    let used = used_modes(system);
    let set: Vec<_> = used.iter().map(|&m| system.topologies()[m].clone()).collect();
    let lyapunov = if sized.sdp.run {
        let mut solves = 0;
        progress(Progress { stage: Stage::Theorem3, done: 0, total: None });
        let mut on_solve = || {
            solves += 1;
            progress(Progress { stage: Stage::Theorem3, done: solves, total: None });
        };
        let report = analyse_topologies_observed(&set, &gains, &settings.lmi, &mut on_solve);
        if report.dwell_search_skipped {
            skipped.push(Skipped {
                part: Part::Theorem3,
                topologies: sized.sdp.modes.clone(),
                reason: format!(
                    "no common Lyapunov function, and the dwell-time search was not run: {} P_h of {d}×{d} are {} \
                     unknowns, past the limit of {} (each of its tens of solves estimated at {}), so no τ* \
                     is reported",
                    sized.sdp.modes.len(),
                    sized.sdp.dwell_unknowns,
                    settings.lmi.max_dwell_unknowns,
                    human_duration(sized.sdp.seconds_per_dwell_solve),
                    d = sized.sdp.dimension
                ),
            });
        }
        let check = verify_certificate(&error_system(&set, &gains).matrices, &report);
        let schedule_dwell_s = system.schedule().dwell_time();
        let dwell_ok =
            report.certified && (report.common_exists || schedule_dwell_s.is_none_or(|d| report.dwell_ok(d)));
        let guaranteed_rate = if !dwell_ok {
            None
        } else if report.common_exists || schedule_dwell_s.is_none() {
            Some(report.alpha)
        } else {
            schedule_dwell_s.and_then(|d| report.guaranteed_rate(d))
        };
        Some(LyapunovSummary {
            common_exists: report.common_exists,
            common_alpha: report.common_alpha,
            certified: report.certified,
            alpha: report.alpha,
            mu: report.mu,
            min_dwell_s: report.min_dwell_s,
            schedule_dwell_s,
            dwell_ok,
            guaranteed_rate,
            decay_rates: report.decay_rates.clone(),
            coordinates: report.coordinates,
            modes: sized.sdp.modes.clone(),
            p: report.p.clone(),
            check,
            work: report.work,
            dwell_search_skipped: report.dwell_search_skipped,
        })
    } else {
        let d = sized.sdp.dimension;
        let limit = settings.max_sdp_dimension;
        // n = 2N, or 2(N − 1) in disagreement coordinates.
        let max_n = if d == 2 * n { limit / 2 } else { limit / 2 + 1 };
        let mut reason = format!(
            "not computed: its SDP has {d}×{d} blocks ({} unknowns per P; N = {n}), past the limit of \
             {limit}×{limit} (N ≤ {}); the cost grows like N⁶ (one solve estimated at {}), so no P_h, α, μ or \
             dwell time τ* is reported",
            sized.sdp.unknowns,
            max_n,
            human_duration(sized.sdp.seconds_per_solve)
        );
        if used.len() == 1 {
            reason += "; with one topology the system never switches and Theorem 1 alone decides stability";
        }
        skipped.push(Skipped { part: Part::Theorem3, topologies: sized.sdp.modes.clone(), reason });
        None
    };

    AnalysisReport {
        scenario: system.name.clone(),
        agents: n,
        gains,
        topologies,
        sampled,
        feasibility,
        continuity: continuity(system.plan()),
        lyapunov,
        modes: sized.sdp.modes,
        skipped,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::{Centre, Phase, Shape, Transition};
    use crate::Vec3;

    fn plan(transition: Transition, shift: f64) -> FormationPlan {
        let c = Centre::helix(Vec3::new(0.0, 0.0, 2.0), 4.0, 0.3, 0.0, 0.1);
        let p0 = Phase {
            start_s: 0.0,
            centre: c.clone(),
            offsets: Shape::Polygon { radius: 2.0, phase_deg: 0.0 }.offsets(4).unwrap(),
            transition: Transition::Hard,
        };
        let p1 = Phase {
            start_s: 10.0,
            centre: Centre { time_shift_s: shift, ..c },
            offsets: Shape::Line { spacing: 2.5, direction: [1.0, 0.0, 0.0] }.offsets(4).unwrap(),
            transition,
        };
        FormationPlan::new(4, vec![p0, p1]).unwrap()
    }

    #[test]
    fn analytic_references_are_feasible() {
        let f = feasibility(&plan(Transition::Smooth { duration_s: 4.0 }, 2.0), 30.0, 400);
        assert!(f.holds, "{f:?}");
        assert_eq!(f.phases.len(), 2);
        assert_eq!(f.phases[1].end_s, 30.0);
    }

    #[test]
    fn hard_switch_is_flagged_and_smooth_is_not() {
        let hard = continuity(&plan(Transition::Hard, 2.0));
        assert_eq!(hard.len(), 1);
        assert!(!hard[0].continuous && hard[0].position_jump_m > 0.5 && hard[0].velocity_jump_mps > 0.0);
        let smooth = continuity(&plan(Transition::Smooth { duration_s: 4.0 }, 2.0));
        assert!(smooth[0].continuous, "{smooth:?}");
    }

    use crate::scenario::{Dwell, SwitchingSpec, TopologySpec};

    fn k_nearest(n: usize) -> crate::sim::System {
        let mut sc = crate::builtin::sphere_swap(n);
        sc.topologies = vec![TopologySpec::KNearest { name: "kn".into(), k: 3, weight: 1.0, mutual: false }];
        sc.build().unwrap()
    }

    /// Whatever is not computed is named in `skipped` (no silent omission).
    fn assert_nothing_silent(r: &AnalysisReport) {
        let named =
            |part: Part, t: &str| r.skipped.iter().any(|s| s.part == part && s.topologies.iter().any(|x| x == t));
        for t in &r.topologies {
            assert_eq!(t.theorem1.is_none(), named(Part::Theorem1, &t.name), "{}", t.name);
        }
        for s in &r.sampled {
            assert_eq!(!s.complete, named(Part::SampledData, &s.name), "{}", s.name);
        }
        let theorem3 = r.skipped.iter().any(|s| s.part == Part::Theorem3);
        assert_eq!(r.lyapunov.as_ref().is_none_or(|l| l.dwell_search_skipped), theorem3);
    }

    /// Regression (issue 11): `skein analyze sphere-swap` ran Theorem 3's SDP on 2000×2000
    /// blocks. The ring's spectrum is exact at any N and the SDP is skipped and reported.
    #[test]
    fn large_ring_decides_theorem1_and_skips_the_sdp() {
        let sys = crate::builtin::sphere_swap(1000).build().unwrap();
        let settings = AnalysisSettings::default();
        let p = super::plan(&sys, &settings);
        assert_eq!(p.spectra, vec![SpectrumMethod::Circulant]);
        assert_eq!((p.sdp.dimension, p.sdp.run), (2000, false));
        assert_eq!(p.sdp.unknowns, 2000 * 2001 / 2);
        assert_eq!(p.dense_spectra_s, 0.0);
        let r = analyze(&sys, &settings);
        let t = &r.topologies[0];
        assert_eq!((t.spectrum, t.eigenvalues.len()), (SpectrumMethod::Circulant, 1000));
        assert!(t.theorem1.unwrap().holds);
        assert!(r.sampled[0].complete && r.sampled[0].check.stable);
        assert!(r.lyapunov.is_none());
        assert_eq!(r.skipped.len(), 1);
        assert_eq!(r.skipped[0].part, Part::Theorem3);
        assert!(r.skipped[0].reason.contains("2000×2000"), "{}", r.skipped[0].reason);
        assert!(r.feasibility.holds && r.feasibility.samples_per_phase == 1000);
        assert_nothing_silent(&r);
        let v = serde_json::to_value(&r).unwrap();
        assert!(v["lyapunov"].is_null());
        assert_eq!(v["skipped"][0]["part"], "theorem3");
        assert_eq!(v["topologies"][0]["spectrum"], "circulant");
    }

    /// Past the dense limit, a graph without structure gets no Theorem-1 verdict and a
    /// sampled-data check on λ = 0 only, both reported as skipped.
    #[test]
    fn unstructured_graph_past_the_dense_limit_is_undecided_not_guessed() {
        let sys = k_nearest(12);
        let settings = AnalysisSettings { max_dense_agents: 8, max_sdp_dimension: 0, ..AnalysisSettings::default() };
        assert_eq!(super::plan(&sys, &settings).spectra, vec![SpectrumMethod::Skipped]);
        let r = analyze(&sys, &settings);
        let t = &r.topologies[0];
        assert_eq!(t.spectrum, SpectrumMethod::Skipped);
        assert!(t.theorem1.is_none() && t.eigenvalues.is_empty() && t.checks.is_empty());
        assert!(!r.theorem1_holds());
        let s = &r.sampled[0];
        assert!(!s.complete && s.check.eigenvalues == 1);
        assert_eq!(s.check.at_lambda, Some(crate::stability::Cplx { re: 0.0, im: 0.0 }));
        assert_nothing_silent(&r);
        // With the limit above N the same graph is decomposed and decided.
        let full = analyze(&sys, &AnalysisSettings { max_dense_agents: 12, ..settings });
        assert_eq!(full.topologies[0].spectrum, SpectrumMethod::Dense);
        assert!(full.topologies[0].theorem1.is_some() && full.sampled[0].complete);
        assert_nothing_silent(&full);
    }

    /// Progress goes through every stage in order, and the Theorem-3 count is the number of
    /// SDP solves the report says were spent.
    #[test]
    fn progress_reports_every_stage() {
        let sys = crate::builtin::sphere_swap(4).build().unwrap();
        let mut seen: Vec<Progress> = Vec::new();
        let r = analyze_with_progress(&sys, &AnalysisSettings::default(), &mut |p| seen.push(p));
        let stages: Vec<Stage> = seen.iter().map(|p| p.stage).collect();
        let first = |s: Stage| stages.iter().position(|x| *x == s).unwrap();
        assert!(first(Stage::Spectra) < first(Stage::References) && first(Stage::References) < first(Stage::Theorem3));
        let l = r.lyapunov.as_ref().unwrap();
        let solves = seen.iter().filter(|p| p.stage == Stage::Theorem3).map(|p| p.done).max().unwrap();
        assert!(l.work.solves >= 1);
        assert_eq!(solves, l.work.solves);
        assert!(seen.iter().any(|p| p.stage == Stage::Spectra && p.done == 1 && p.total == Some(1)));
        assert!(r.skipped.is_empty());
        assert_nothing_silent(&r);
    }

    /// Without a common P the dwell-time search is bounded by `max_dwell_unknowns`, and when it
    /// is skipped the report says so instead of "no certificate".
    #[test]
    fn dwell_search_past_its_size_is_skipped_and_reported() {
        let mut sc = crate::builtin::sphere_swap(3);
        sc.gains = Gains { k1: 0.7, k2: 0.45, k3: 2.6, k4: 0.08 };
        let edges = |name: &str, e: &[[usize; 2]], w: &[f64]| TopologySpec::Edges {
            name: name.into(),
            edges: e.to_vec(),
            weights: Some(w.to_vec()),
        };
        sc.topologies = vec![
            edges("A", &[[2, 1], [1, 2], [1, 3], [2, 3]], &[1.2, 3.4, 3.6, 3.8]),
            edges("B", &[[2, 1], [3, 1], [1, 2]], &[3.6, 4.1, 1.6]),
        ];
        sc.switching = Some(SwitchingSpec::Periodic { cycle: vec!["A".into(), "B".into()], dwell_s: Dwell::One(4.0) });
        let sys = sc.build().unwrap();
        // Two P's of 6×6: 42 unknowns.
        let mut settings = AnalysisSettings::default();
        assert_eq!(super::plan(&sys, &settings).sdp.dwell_unknowns, 42);
        settings.lmi.max_dwell_unknowns = 41;
        assert!(!super::plan(&sys, &settings).sdp.dwell_allowed);
        let r = analyze(&sys, &settings);
        let l = r.lyapunov.as_ref().unwrap();
        assert!(!l.common_exists && l.dwell_search_skipped && !l.certified);
        assert_eq!(r.skipped.len(), 1);
        assert!(r.skipped[0].reason.contains("dwell-time search was not run"));
        assert_nothing_silent(&r);
        settings.lmi.max_dwell_unknowns = 42;
        let r = analyze(&sys, &settings);
        let l = r.lyapunov.as_ref().unwrap();
        assert!(l.certified && !l.dwell_search_skipped && l.dwell_ok, "{l:?}");
        assert!(r.skipped.is_empty());
    }

    #[test]
    fn durations_read_naturally() {
        assert_eq!(human_duration(0.25), "0.25 s");
        assert_eq!(human_duration(42.0), "42 s");
        assert_eq!(human_duration(600.0), "10 min");
        assert_eq!(human_duration(3.0 * 3600.0), "3 h");
        assert_eq!(human_duration(10.0 * 86400.0), "10 days");
        assert!(human_duration(3e16).ends_with("years"));
    }
}
