//! Gain design: propose k1..k4 in a box that satisfy Theorem 1(b) on every topology and
//! maximise the certified rate of Theorem 3.
//!
//! # Method
//! 1. **Grid on Theorem 1.** `grid_per_axis` values per gain (evenly spaced over the box) —
//!    `grid_per_axis⁴` candidates, less those without neighbour coupling (below). For each,
//!    Theorem 1(b) is checked on every topology from the Laplacian spectra computed once;
//!    candidates that pass are ranked by the smallest Theorem-1 decay rate over the topologies
//!    (cheap: a few quadratic roots each).
//! 2. **LMI on the best few.** The `top_candidates` best are scored with the LMI certificate
//!    (below); the best becomes the start point.
//! 3. **Pattern search.** A compass search in box-normalised coordinates: poll ±step along each
//!    gain, move to the first improvement, halve the step when none improves, until the step
//!    falls below `min_step` or `max_lmi_evaluations` is spent. Polls that fail Theorem 1 are
//!    rejected without an LMI; once the incumbent has a common P, a poll whose Theorem-1 bound
//!    2·min decay cannot beat the incumbent's α is also skipped (α ≤ 2·decay always), and no
//!    dwell-time search is run for candidates without one (they cannot win).
//!
//! # Scores (compared lexicographically, tier first)
//! - [`DesignObjective::MaxAlpha`]: tier 3 = a common Lyapunov function exists, value its best
//!   certified α; tier 2 = only a dwell-time certificate, value −τ*; tier 1 = Theorem 1 holds
//!   but nothing is certified; tier 0 = Theorem 1 fails (value: min decay rate).
//! - [`DesignObjective::MinDwell`]: tier 2 as above (smallest τ*), and tier 3 = a common P
//!   exists. There τ* = 0 for every such candidate, so **the objective is degenerate**: it
//!   cannot rank them. Ranking them by the Theorem-1 decay rate alone (as this design once did)
//!   proposed k3 = k4 = 0 on the paper's set — with no neighbour terms all modes are the same
//!   matrix, a common P is trivial and the own-tracking mode is fastest, but the protocol then
//!   no longer holds the shape. So tier 3 is ranked by the certified α of the common P, exactly
//!   as `MaxAlpha` does: the fastest convergence that is guaranteed under any switching, which
//!   is what τ* = 0 promises. The report says so ([`DesignReport::degenerate`]) whenever the
//!   proposal has τ* = 0. (With this rule the two objectives rank every candidate alike; they
//!   differ in what the report calls the result.)
//!
//! # Neighbour coupling
//! Unless the bounds force k3 = k4 = 0 (both upper bounds 0), candidates with k3 = k4 = 0 are
//! never scored or proposed, under either objective ([`DesignReport::coupling_required`]):
//! without k3, k4 the agents track their own references independently and nothing keeps the
//! formation together when one is pushed off (model §5). When the certified α is set by the
//! own-tracking mode λ = 0 (z² + k2z + k1, the common case), α does not depend on k3, k4, and
//! the coupling proposed is simply where the search stopped among equally good gains.
//!
//! The final gains are re-analysed with the caller's full [`LmiSettings`], and the report holds
//! that verified [`LyapunovReport`].
//!
//! With k1 = k2 = 0 in the box the consensus candidates are analysed in disagreement
//! coordinates (see [`super`]); their rates refer to those coordinates.

use super::lyapunov::{alpha_cap, analyse_topologies, best_common_alpha, min_dwell, LmiSettings};
use super::theorem1::{laplacian_spectrum, theorem1_from_eigenvalues, Theorem1};
use super::{error_system, LyapunovReport};
use crate::graph::Topology;
use crate::protocol::Gains;
use nalgebra::Complex;
use serde::{Deserialize, Serialize};

/// Closed intervals (lo, hi) for each gain, lo ≤ hi, all ≥ 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GainBounds {
    /// k1 range (1/s²).
    pub k1: (f64, f64),
    /// k2 range (1/s).
    pub k2: (f64, f64),
    /// k3 range (1/s²).
    pub k3: (f64, f64),
    /// k4 range (1/s).
    pub k4: (f64, f64),
}

impl GainBounds {
    fn ranges(&self) -> [(f64, f64); 4] {
        [self.k1, self.k2, self.k3, self.k4]
    }

    fn valid(&self) -> bool {
        self.ranges().iter().all(|&(lo, hi)| lo.is_finite() && hi.is_finite() && lo >= 0.0 && lo <= hi)
    }

    fn gains(&self, u: &[f64; 4]) -> Gains {
        let r = self.ranges();
        let k = |i: usize| r[i].0 + u[i].clamp(0.0, 1.0) * (r[i].1 - r[i].0);
        Gains { k1: k(0), k2: k(1), k3: k(2), k4: k(3) }
    }
}

/// What the design optimises (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DesignObjective {
    /// Largest certified rate α of a common Lyapunov function (else smallest τ*).
    MaxAlpha,
    /// Smallest certified dwell time τ* (0 with a common P; ties at 0 are broken by the
    /// certified α, module docs).
    MinDwell,
}

/// Search settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignSettings {
    /// Grid values per gain (≥ 2).
    pub grid_per_axis: usize,
    /// Grid candidates scored with the LMI before the pattern search.
    pub top_candidates: usize,
    /// Cap on LMI-scored candidates, grid and pattern search together.
    pub max_lmi_evaluations: usize,
    /// Smallest pattern step, in box-normalised units.
    pub min_step: f64,
    /// Settings of the LMI scoring during the search (looser by default).
    pub search_lmi: LmiSettings,
    /// Settings of the final analysis of the chosen gains.
    pub final_lmi: LmiSettings,
}

impl Default for DesignSettings {
    fn default() -> Self {
        let search_lmi = LmiSettings {
            alpha_rel_tol: 1e-3,
            mu_rel_tol: 2e-3,
            mu_rel_tol_coarse: 1e-2,
            alpha_grid: 4,
            refine_iters: 4,
            ..LmiSettings::default()
        };
        Self {
            grid_per_axis: 5,
            top_candidates: 3,
            max_lmi_evaluations: 40,
            min_step: 1.0 / 64.0,
            search_lmi,
            final_lmi: LmiSettings::default(),
        }
    }
}

/// One evaluated candidate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Candidate {
    /// The gains.
    pub gains: Gains,
    /// Theorem 1(b) holds on every topology.
    pub theorem1_holds: bool,
    /// min over topologies of the Theorem-1 decay rate (1/s).
    pub min_decay_rate: f64,
    /// Whether the LMI scoring ran (false: Theorem 1 failed, or pruned).
    pub lmi_scored: bool,
    /// A common Lyapunov function exists (when scored).
    pub common_exists: Option<bool>,
    /// Best common α found during the search (MaxAlpha, when a common P exists).
    pub common_alpha: Option<f64>,
    /// τ* found during the search (when no common P exists and a certificate was found).
    pub min_dwell_s: Option<f64>,
    /// Score tier (module docs).
    pub tier: u8,
    /// Score value within the tier (larger is better).
    pub value: f64,
}

impl Candidate {
    fn better_than(&self, other: &Candidate) -> bool {
        (self.tier, self.value) > (other.tier, other.value)
    }
}

/// The design's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DesignReport {
    /// The objective used.
    pub objective: DesignObjective,
    /// The box searched.
    pub bounds: GainBounds,
    /// Proposed gains (meaningful when `found`).
    pub gains: Gains,
    /// Gains satisfying Theorem 1 on every topology with a verified certificate were found.
    pub found: bool,
    /// Topology names, in the order given.
    pub topologies: Vec<String>,
    /// Theorem 1(b) per topology at the proposed gains.
    pub theorem1: Vec<Theorem1>,
    /// Theorem 3 at the proposed gains (full settings, verified certificate).
    pub lyapunov: Option<LyapunovReport>,
    /// Grid candidates checked against Theorem 1.
    pub grid_points: usize,
    /// Grid candidates passing Theorem 1 on every topology.
    pub grid_feasible: usize,
    /// Candidates scored with the LMI (grid top and pattern search).
    pub lmi_evaluations: usize,
    /// The best candidate's score during the search.
    pub best: Option<Candidate>,
    /// Every LMI-scored candidate, in evaluation order.
    pub history: Vec<Candidate>,
    /// True when the bounds allow k3 > 0 or k4 > 0: then no candidate with k3 = k4 = 0 (no
    /// neighbour coupling) was scored or proposed (module docs).
    pub coupling_required: bool,
    /// Set when the objective could not rank the proposal (module docs): what was degenerate
    /// and what the design did instead.
    pub degenerate: Option<Degeneracy>,
}

/// A degenerate objective, and the tie-break used instead (module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Degeneracy {
    /// Why the objective cannot rank the candidates.
    pub reason: String,
    /// What the design ranked them by instead.
    pub instead: String,
    /// LMI-scored candidates with τ* = 0 (a common Lyapunov function), of `scored`.
    pub tied: usize,
    /// LMI-scored candidates.
    pub scored: usize,
}

struct Evaluator<'a> {
    topologies: &'a [Topology],
    spectra: Vec<(Vec<Complex<f64>>, bool)>,
    settings: &'a DesignSettings,
    lmi_evaluations: usize,
    history: Vec<Candidate>,
}

impl Evaluator<'_> {
    fn theorem1(&self, g: &Gains) -> (bool, f64) {
        let mut holds = true;
        let mut decay = f64::INFINITY;
        for (eig, tree) in &self.spectra {
            let (_, t) = theorem1_from_eigenvalues(eig, *tree, g);
            holds &= t.holds;
            decay = decay.min(t.decay_rate);
        }
        (holds, decay)
    }

    fn cheap(&self, g: Gains) -> Candidate {
        let (holds, decay) = self.theorem1(&g);
        Candidate {
            gains: g,
            theorem1_holds: holds,
            min_decay_rate: decay,
            lmi_scored: false,
            common_exists: None,
            common_alpha: None,
            min_dwell_s: None,
            tier: if holds { 1 } else { 0 },
            value: decay,
        }
    }

    /// Full score; `incumbent_alpha` allows the MaxAlpha pruning.
    fn score(&mut self, g: Gains, incumbent: Option<&Candidate>) -> Candidate {
        let mut c = self.cheap(g);
        if !c.theorem1_holds || self.lmi_evaluations >= self.settings.max_lmi_evaluations {
            return c;
        }
        let f = error_system(self.topologies, &g).matrices;
        let lmi = &self.settings.search_lmi;
        // Both objectives rank tier 3 by the common α (module docs), and α ≤ 2·decay always.
        if let Some(inc) = incumbent {
            if inc.tier == 3 && alpha_cap(&f, lmi) <= inc.value {
                return c;
            }
        }
        self.lmi_evaluations += 1;
        c.lmi_scored = true;
        let r = best_common_alpha(&f, lmi);
        c.common_alpha = r.exists.then_some(r.alpha);
        let common = r.exists;
        c.common_exists = Some(common);
        if common {
            c.tier = 3;
            c.value = r.alpha;
            c.min_dwell_s = Some(0.0);
        } else if incumbent.is_some_and(|inc| inc.tier == 3) {
            // Cannot beat an incumbent with a common P: skip the (costly) dwell-time search.
        } else if let (Some(d), _) = min_dwell(&f, lmi) {
            c.tier = 2;
            c.value = -d.tau;
            c.min_dwell_s = Some(d.tau);
        }
        self.history.push(c.clone());
        c
    }
}

/// Proposes gains in `bounds` satisfying Theorem 1(b) on every topology and optimising the
/// certified rate (module docs). All topologies must have the same number of agents.
pub fn design_gains(
    topologies: &[Topology],
    bounds: GainBounds,
    objective: DesignObjective,
    settings: &DesignSettings,
) -> DesignReport {
    let mut report = DesignReport {
        objective,
        bounds,
        gains: Gains { k1: 0.0, k2: 0.0, k3: 0.0, k4: 0.0 },
        found: false,
        topologies: topologies.iter().map(|t| t.name().to_string()).collect(),
        theorem1: Vec::new(),
        lyapunov: None,
        grid_points: 0,
        grid_feasible: 0,
        lmi_evaluations: 0,
        best: None,
        history: Vec::new(),
        coupling_required: bounds.k3.1 > 0.0 || bounds.k4.1 > 0.0,
        degenerate: None,
    };
    // Candidates without neighbour terms are out unless the bounds force them (module docs).
    let coupling_required = report.coupling_required;
    let admissible = |g: &Gains| !coupling_required || g.k3 > 0.0 || g.k4 > 0.0;
    let same_size = topologies.windows(2).all(|w| w[0].agents() == w[1].agents());
    if topologies.is_empty() || !same_size || !bounds.valid() {
        return report;
    }
    let mut ev = Evaluator {
        topologies,
        // Exact from structure where it applies (no size limit: the caller bounds N).
        spectra: topologies
            .iter()
            .map(|t| (laplacian_spectrum(t, usize::MAX).eigenvalues, t.has_spanning_tree()))
            .collect(),
        settings,
        lmi_evaluations: 0,
        history: Vec::new(),
    };

    // 1. Grid on Theorem 1.
    let k = settings.grid_per_axis.max(2);
    let axis: Vec<f64> = (0..k).map(|i| i as f64 / (k - 1) as f64).collect();
    let mut feasible: Vec<([f64; 4], Candidate)> = Vec::new();
    for &a in &axis {
        for &b in &axis {
            for &c in &axis {
                for &d in &axis {
                    let u = [a, b, c, d];
                    if !admissible(&bounds.gains(&u)) {
                        continue;
                    }
                    report.grid_points += 1;
                    let cand = ev.cheap(bounds.gains(&u));
                    if cand.theorem1_holds {
                        feasible.push((u, cand));
                    }
                }
            }
        }
    }
    report.grid_feasible = feasible.len();
    feasible.sort_by(|x, y| y.1.min_decay_rate.total_cmp(&x.1.min_decay_rate));

    // 2. LMI scores of the best few.
    let mut best: Option<([f64; 4], Candidate)> = None;
    for (u, cand) in feasible.iter().take(settings.top_candidates.max(1)) {
        let s = ev.score(cand.gains, best.as_ref().map(|b| &b.1));
        if best.as_ref().is_none_or(|b| s.better_than(&b.1)) {
            best = Some((*u, s));
        }
    }

    // 3. Pattern search from the best.
    if let Some((mut u, mut inc)) = best.clone() {
        let mut step = 0.5 / (k - 1) as f64;
        let mut seen: Vec<[f64; 4]> = vec![u];
        while step >= settings.min_step && ev.lmi_evaluations < settings.max_lmi_evaluations {
            let mut improved = false;
            // Poll order: by the cheap Theorem-1 decay, best first.
            let mut polls: Vec<([f64; 4], Candidate)> = Vec::new();
            for i in 0..4 {
                for sign in [1.0, -1.0] {
                    let mut v = u;
                    v[i] = (v[i] + sign * step).clamp(0.0, 1.0);
                    if v == u || seen.iter().any(|s| s == &v) || !admissible(&bounds.gains(&v)) {
                        continue;
                    }
                    seen.push(v);
                    let c = ev.cheap(bounds.gains(&v));
                    if c.theorem1_holds {
                        polls.push((v, c));
                    }
                }
            }
            polls.sort_by(|x, y| y.1.min_decay_rate.total_cmp(&x.1.min_decay_rate));
            for (v, c) in polls {
                let s = ev.score(c.gains, Some(&inc));
                if s.lmi_scored && s.better_than(&inc) {
                    u = v;
                    inc = s;
                    improved = true;
                    break;
                }
            }
            if !improved {
                step *= 0.5;
            }
        }
        best = Some((u, inc));
    }

    report.lmi_evaluations = ev.lmi_evaluations;
    report.history = ev.history;
    if objective == DesignObjective::MinDwell && best.as_ref().is_some_and(|b| b.1.tier == 3) {
        let tied = report.history.iter().filter(|c| c.tier == 3).count();
        report.degenerate = Some(Degeneracy {
            reason: format!(
                "the dwell time cannot rank these gains: {tied} of the {} scored candidates have a common Lyapunov \
                 function, so τ* = 0 for all of them",
                report.history.len()
            ),
            instead: format!(
                "ranked them by the certified rate α of the common Lyapunov function (as --objective max-alpha){}",
                if report.coupling_required { ", keeping neighbour coupling (k3 = k4 = 0 excluded)" } else { "" }
            ),
            tied,
            scored: report.history.len(),
        });
    }
    if let Some((_, cand)) = best {
        report.gains = cand.gains;
        report.theorem1 =
            ev.spectra.iter().map(|(eig, tree)| theorem1_from_eigenvalues(eig, *tree, &cand.gains).1).collect();
        if cand.theorem1_holds {
            let ly = analyse_topologies(topologies, &cand.gains, &settings.final_lmi);
            report.found = ly.certified;
            report.lyapunov = Some(ly);
        }
        report.best = Some(cand);
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Edge;
    use crate::stability::verify_certificate;

    fn paper_topologies() -> Vec<Topology> {
        let e = |f: usize, t: usize| Edge { from: f - 1, to: t - 1, weight: 1.0 };
        vec![
            Topology::from_edges("G1", 5, &[e(1, 2), e(1, 3), e(2, 4), e(3, 5)]).unwrap(),
            Topology::from_edges("G2", 5, &[e(1, 2), e(2, 3), e(3, 4), e(4, 5), e(5, 1)]).unwrap(),
            Topology::from_edges("G3", 5, &[e(2, 1), e(3, 2), e(4, 3), e(5, 4), e(1, 5)]).unwrap(),
        ]
    }

    #[test]
    fn design_on_the_paper_set_beats_the_paper_gains() {
        let topo = paper_topologies();
        let bounds = GainBounds { k1: (0.2, 2.0), k2: (0.5, 3.0), k3: (0.1, 1.5), k4: (0.1, 2.0) };
        let settings = DesignSettings { grid_per_axis: 3, max_lmi_evaluations: 12, ..DesignSettings::default() };
        let r = design_gains(&topo, bounds, DesignObjective::MaxAlpha, &settings);
        assert!(r.found, "{r:?}");
        assert!(r.theorem1.iter().all(|t| t.holds));
        let ly = r.lyapunov.as_ref().unwrap();
        assert!(ly.common_exists);
        let f = error_system(&topo, &r.gains).matrices;
        assert!(verify_certificate(&f, ly).ok);
        // The paper's gains are inside the box; the design must do at least as well as
        // their certified α. Both α are found by the final analysis' bisection, each within
        // `alpha_rel_tol` below its true best, so that is the only slack owed.
        let final_lmi = settings.final_lmi;
        let paper = analyse_topologies(&topo, &Gains::PAPER, &final_lmi);
        assert!(ly.alpha >= paper.alpha * (1.0 - final_lmi.alpha_rel_tol), "{} vs paper {}", ly.alpha, paper.alpha);
        let g = r.gains;
        for (v, (lo, hi)) in g.as_array().iter().zip(bounds.ranges()) {
            assert!(*v >= lo && *v <= hi);
        }
        eprintln!(
            "design: {:?} alpha {} (paper gains {}), {} LMI evaluations",
            g, ly.alpha, paper.alpha, r.lmi_evaluations
        );
    }

    #[test]
    fn min_dwell_objective_and_infeasible_boxes() {
        let topo = paper_topologies();
        // Gains on a ring with tiny own gains and large neighbour position gain fail Theorem 1.
        let bad = GainBounds { k1: (0.01, 0.01), k2: (0.01, 0.01), k3: (5.0, 6.0), k4: (0.0, 0.0) };
        let r = design_gains(&topo, bad, DesignObjective::MinDwell, &DesignSettings::default());
        assert!(!r.found);
        assert_eq!(r.grid_feasible, 0);
        let ok = GainBounds { k1: (0.5, 1.5), k2: (1.0, 3.0), k3: (0.2, 1.0), k4: (0.5, 1.5) };
        let settings = DesignSettings { grid_per_axis: 2, max_lmi_evaluations: 4, ..DesignSettings::default() };
        let r = design_gains(&topo, ok, DesignObjective::MinDwell, &settings);
        assert!(r.found);
        assert_eq!(r.lyapunov.as_ref().unwrap().min_dwell_s, Some(0.0));
        // Invalid boxes are refused.
        let inverted = GainBounds { k1: (2.0, 1.0), ..ok };
        assert!(!design_gains(&topo, inverted, DesignObjective::MaxAlpha, &settings).found);
    }

    /// The CLI's default box (`skein design`).
    const CLI_BOUNDS: GainBounds = GainBounds { k1: (0.1, 4.0), k2: (0.1, 6.0), k3: (0.0, 2.0), k4: (0.0, 3.0) };

    /// Regression (issue 11): `skein design paper --objective min-dwell` proposed
    /// k3 = k4 = 0, because every candidate had τ* = 0 and the tie-break (Theorem-1 decay)
    /// preferred no neighbour terms. Now the coupling is kept, the degeneracy is reported and
    /// the tie-break is the certified α.
    #[test]
    fn min_dwell_keeps_neighbour_coupling_and_reports_the_degeneracy() {
        let topo = paper_topologies();
        let settings = DesignSettings { grid_per_axis: 3, max_lmi_evaluations: 12, ..DesignSettings::default() };
        let r = design_gains(&topo, CLI_BOUNDS, DesignObjective::MinDwell, &settings);
        assert!(r.found, "{r:?}");
        assert!(r.gains.k3 > 0.0 || r.gains.k4 > 0.0, "dropped the neighbour terms: {:?}", r.gains);
        assert!(r.coupling_required);
        assert!(r.history.iter().all(|c| c.gains.k3 > 0.0 || c.gains.k4 > 0.0));
        let ly = r.lyapunov.as_ref().unwrap();
        assert_eq!(ly.min_dwell_s, Some(0.0));
        let d = r.degenerate.as_ref().expect("τ* = 0 everywhere is reported");
        assert!(d.tied >= 1 && d.tied <= d.scored && d.scored == r.history.len());
        // The fallback ranks like max-alpha, so it does at least as well as the paper's gains
        // (inside this box) on the certified α.
        // (Both α from the final analysis: `alpha_rel_tol` is the bisection's slack, as above.)
        let final_lmi = settings.final_lmi;
        let paper = analyse_topologies(&topo, &Gains::PAPER, &final_lmi);
        assert!(ly.alpha >= paper.alpha * (1.0 - final_lmi.alpha_rel_tol), "{} vs paper {}", ly.alpha, paper.alpha);
        // max-alpha reports no degeneracy, and keeps the coupling too.
        let m = design_gains(&topo, CLI_BOUNDS, DesignObjective::MaxAlpha, &settings);
        assert!(m.degenerate.is_none() && (m.gains.k3 > 0.0 || m.gains.k4 > 0.0));
        // Bounds that force k3 = k4 = 0 are obeyed (and the degeneracy is still reported).
        let forced = GainBounds { k3: (0.0, 0.0), k4: (0.0, 0.0), ..CLI_BOUNDS };
        let f = design_gains(&topo, forced, DesignObjective::MinDwell, &settings);
        assert!(f.found && !f.coupling_required && f.degenerate.is_some());
        assert_eq!((f.gains.k3, f.gains.k4), (0.0, 0.0));
    }
}
