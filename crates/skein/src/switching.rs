//! Switching signals σ(t): which topology is active when (model §3).
//!
//! σ is piecewise constant and right-continuous. A [`SwitchingSignal`] describes it; a
//! [`Schedule`] is its realisation on a horizon, with every switching instant on a step boundary.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Errors in a switching signal (caller mistakes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwitchingError {
    /// A signal needs at least one mode / entry.
    #[error("the switching signal has no modes")]
    NoModes,
    /// A mode index outside the topology set.
    #[error("mode {mode} does not exist (there are {modes} topologies)")]
    UnknownMode { mode: usize, modes: usize },
    /// A dwell that is not finite and positive, or shorter than one step.
    #[error("dwell {dwell_s} s must be finite and at least one step ({dt_s} s)")]
    BadDwell { dwell_s: f64, dt_s: f64 },
    /// A switching instant that is not a multiple of dt.
    #[error("switching instant {time_s} s is not a multiple of dt = {dt_s} s")]
    OffGrid { time_s: f64, dt_s: f64 },
    /// Table entries out of order, or not starting at 0.
    #[error("table entry {index} at {time_s} s is out of order (entries must start at 0 s and increase)")]
    TableOrder { index: usize, time_s: f64 },
    /// Random signal bounds inverted.
    #[error("random signal: max dwell {max_s} s is below min dwell {min_s} s")]
    DwellBounds { min_s: f64, max_s: f64 },
}

/// A switching signal (model §3). Modes are 0-based indices into the topology set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum SwitchingSignal {
    /// Cycle through `modes`, staying `dwell_s[k]` in entry k (one value: the same dwell for all).
    Periodic {
        /// The cycle of modes.
        modes: Vec<usize>,
        /// Dwell per entry (s): one value, or one per entry.
        dwell_s: Vec<f64>,
    },
    /// An explicit table of (time s, mode); the first entry at 0 s.
    Table {
        /// (start time s, mode) pairs in increasing time.
        entries: Vec<(f64, usize)>,
    },
    /// A seeded random sequence: each dwell uniform in [min_dwell_s, max_dwell_s] (rounded up to
    /// a multiple of dt), each new mode uniform among the others.
    Random {
        /// Modes to draw from.
        modes: Vec<usize>,
        /// Minimum dwell (s).
        min_dwell_s: f64,
        /// Maximum dwell (s).
        max_dwell_s: f64,
        /// Seed of the ChaCha8 generator.
        seed: u64,
    },
}

/// The realised switching signal: mode `modes[k]` is active on steps `[steps[k], steps[k+1])`.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    dt: f64,
    steps: Vec<u64>,
    modes: Vec<usize>,
}

impl SwitchingSignal {
    /// Realises the signal on [0, horizon_s] with step `dt_s`, for a set of `mode_count` topologies.
    pub fn schedule(&self, mode_count: usize, horizon_s: f64, dt_s: f64) -> Result<Schedule, SwitchingError> {
        let check_mode = |m: usize| {
            if m < mode_count {
                Ok(m)
            } else {
                Err(SwitchingError::UnknownMode { mode: m, modes: mode_count })
            }
        };
        let check_dwell = |d: f64| {
            if d.is_finite() && d >= dt_s * (1.0 - 1e-9) {
                Ok(d)
            } else {
                Err(SwitchingError::BadDwell { dwell_s: d, dt_s })
            }
        };
        let horizon_steps = (horizon_s / dt_s).ceil() as u64;
        let mut steps = Vec::new();
        let mut modes = Vec::new();
        match self {
            SwitchingSignal::Periodic { modes: cycle, dwell_s } => {
                if cycle.is_empty() || dwell_s.is_empty() {
                    return Err(SwitchingError::NoModes);
                }
                let dwell_steps: Vec<u64> = (0..cycle.len())
                    .map(|k| {
                        let d = check_dwell(if dwell_s.len() == 1 { dwell_s[0] } else { dwell_s[k % dwell_s.len()] })?;
                        crate::step_index(d, dt_s).ok_or(SwitchingError::OffGrid { time_s: d, dt_s })
                    })
                    .collect::<Result<_, _>>()?;
                for &m in cycle {
                    check_mode(m)?;
                }
                let mut k = 0u64;
                let mut e = 0usize;
                while k <= horizon_steps {
                    steps.push(k);
                    modes.push(cycle[e]);
                    k += dwell_steps[e];
                    e = (e + 1) % cycle.len();
                }
            }
            SwitchingSignal::Table { entries } => {
                if entries.is_empty() {
                    return Err(SwitchingError::NoModes);
                }
                for (idx, &(t, m)) in entries.iter().enumerate() {
                    check_mode(m)?;
                    let ok_order = if idx == 0 { t == 0.0 } else { t > entries[idx - 1].0 };
                    if !t.is_finite() || !ok_order {
                        return Err(SwitchingError::TableOrder { index: idx, time_s: t });
                    }
                    let k = crate::step_index(t, dt_s).ok_or(SwitchingError::OffGrid { time_s: t, dt_s })?;
                    if idx > 0 && k == steps[idx - 1] {
                        return Err(SwitchingError::BadDwell { dwell_s: t - entries[idx - 1].0, dt_s });
                    }
                    steps.push(k);
                    modes.push(m);
                }
            }
            SwitchingSignal::Random { modes: pool, min_dwell_s, max_dwell_s, seed } => {
                if pool.is_empty() {
                    return Err(SwitchingError::NoModes);
                }
                for &m in pool {
                    check_mode(m)?;
                }
                check_dwell(*min_dwell_s)?;
                check_dwell(*max_dwell_s)?;
                if max_dwell_s < min_dwell_s {
                    return Err(SwitchingError::DwellBounds { min_s: *min_dwell_s, max_s: *max_dwell_s });
                }
                let lo = (min_dwell_s / dt_s - 1e-9).ceil() as u64;
                let hi = ((max_dwell_s / dt_s + 1e-9).floor() as u64).max(lo);
                let mut rng = ChaCha8Rng::seed_from_u64(*seed);
                let mut k = 0u64;
                let mut current = pool[rng.random_range(0..pool.len())];
                while k <= horizon_steps {
                    steps.push(k);
                    modes.push(current);
                    k += rng.random_range(lo..=hi);
                    if pool.len() > 1 {
                        let mut next = pool[rng.random_range(0..pool.len() - 1)];
                        if next == current {
                            next = pool[pool.len() - 1];
                        }
                        current = next;
                    }
                }
            }
        }
        Ok(Schedule { dt: dt_s, steps, modes })
    }
}

impl Schedule {
    /// A constant signal (one topology for ever).
    pub fn constant(mode: usize, dt_s: f64) -> Self {
        Self { dt: dt_s, steps: vec![0], modes: vec![mode] }
    }

    /// Mode active at step `k` (right-continuous: a switch at step k is active from k on).
    pub fn mode_at_step(&self, k: u64) -> usize {
        self.modes[self.steps.partition_point(|&s| s <= k) - 1]
    }

    /// Mode active at time `t` (s).
    pub fn mode_at(&self, t: f64) -> usize {
        self.mode_at_step((t / self.dt + 1e-9).floor().max(0.0) as u64)
    }

    /// Instants (s) at which the mode actually changes, excluding t = 0.
    pub fn switch_times(&self) -> Vec<f64> {
        let mut out = Vec::new();
        for k in 1..self.steps.len() {
            if self.modes[k] != self.modes[k - 1] {
                out.push(self.steps[k] as f64 * self.dt);
            }
        }
        out
    }

    /// Dwell time τ_d: the shortest interval between two consecutive switches (s), counting
    /// t = 0 as the first; `None` when the signal never switches.
    pub fn dwell_time(&self) -> Option<f64> {
        let times = self.switch_times();
        let mut prev = 0.0;
        let mut best: Option<f64> = None;
        for t in times {
            let d = t - prev;
            best = Some(best.map_or(d, |b: f64| b.min(d)));
            prev = t;
        }
        best
    }

    /// (start step, mode) pieces.
    pub fn pieces(&self) -> impl Iterator<Item = (u64, usize)> + '_ {
        self.steps.iter().copied().zip(self.modes.iter().copied())
    }

    /// Step length (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periodic_cycle_is_right_continuous() {
        let s = SwitchingSignal::Periodic { modes: vec![0, 1, 2], dwell_s: vec![3.0] }.schedule(3, 50.0, 0.01).unwrap();
        assert_eq!(s.mode_at(0.0), 0);
        assert_eq!(s.mode_at(2.99), 0);
        assert_eq!(s.mode_at(3.0), 1);
        assert_eq!(s.mode_at(6.0), 2);
        assert_eq!(s.mode_at(9.0), 0);
        assert_eq!(s.mode_at_step(299), 0);
        assert_eq!(s.mode_at_step(300), 1);
        assert_eq!(s.switch_times().len(), 16);
        assert!((s.dwell_time().unwrap() - 3.0).abs() < 1e-12);
    }

    #[test]
    fn table_and_errors() {
        let s = SwitchingSignal::Table { entries: vec![(0.0, 1), (0.5, 0), (2.0, 1)] }.schedule(2, 10.0, 0.01).unwrap();
        assert_eq!(s.mode_at(0.49), 1);
        assert_eq!(s.mode_at(0.5), 0);
        assert_eq!(s.mode_at(7.0), 1);
        assert!((s.dwell_time().unwrap() - 0.5).abs() < 1e-12);
        let off = SwitchingSignal::Table { entries: vec![(0.0, 0), (0.005, 1)] }.schedule(2, 1.0, 0.01);
        assert!(matches!(off, Err(SwitchingError::OffGrid { .. })));
        let bad = SwitchingSignal::Table { entries: vec![(0.0, 0), (1.0, 5)] }.schedule(2, 1.0, 0.01);
        assert_eq!(bad, Err(SwitchingError::UnknownMode { mode: 5, modes: 2 }));
        let order = SwitchingSignal::Table { entries: vec![(0.0, 0), (2.0, 1), (1.0, 0)] }.schedule(2, 5.0, 0.01);
        assert!(matches!(order, Err(SwitchingError::TableOrder { index: 2, .. })));
        let short = SwitchingSignal::Periodic { modes: vec![0, 1], dwell_s: vec![0.001] }.schedule(2, 5.0, 0.01);
        assert!(matches!(short, Err(SwitchingError::BadDwell { .. })));
    }

    #[test]
    fn random_signal_respects_min_dwell_and_seed() {
        let sig = SwitchingSignal::Random { modes: vec![0, 1, 2], min_dwell_s: 0.5, max_dwell_s: 2.0, seed: 7 };
        let a = sig.schedule(3, 100.0, 0.01).unwrap();
        let b = sig.schedule(3, 100.0, 0.01).unwrap();
        assert_eq!(a, b);
        assert!(a.dwell_time().unwrap() >= 0.5 - 1e-12);
        let times = a.switch_times();
        for w in times.windows(2) {
            assert!(w[1] - w[0] <= 2.0 + 1e-9);
        }
        // Consecutive pieces differ in mode.
        let pieces: Vec<_> = a.pieces().collect();
        assert!(pieces.windows(2).all(|w| w[0].1 != w[1].1));
    }
}
