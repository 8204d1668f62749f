//! Deadlock detection and resolution for CBF-QP filters (SPEC §6).
//!
//! A CBF-QP can stall symmetric configurations: each agent's filtered input cancels the
//! component of û that points into its neighbour, and nothing moves it sideways. The rule here
//! is general, not tuned to one scenario:
//!
//! - **Detect.** Agent i is *stalled* at a step when its tracking error ‖e_i^p‖ exceeds
//!   `error_m`, it is not closing on its reference (d‖e_i^p‖/dt > −`progress_mps`) and the
//!   filter is modifying its input (‖u*_i − û_i‖ > `modification_mps2`). Stalled for `hold_s`
//!   in a row, it is *deadlocked*.
//! - **Resolve.** A deadlocked agent adds to its nominal input a lateral acceleration
//!   `lateral_gain·max(‖û_i‖, 0.5 m/s²)` along ẑ × b̂, b̂ the unit direction towards its most
//!   binding constraint (largest QP multiplier; x̂ × b̂ when b̂ is vertical). Every agent turns
//!   the same way about what blocks it — a roundabout rule — so a symmetric pair circulates past
//!   each other instead of pushing head-on. The filter still sees the perturbed û, so safety is
//!   never traded for progress.
//! - **Release.** When the agent has been un-stalled (error below `error_m`, or the filter no
//!   longer modifying its input) for `hold_s / 2`, the perturbation stops.

use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Deadlock rule parameters (defaults in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeadlockSettings {
    /// Whether stalls are detected and resolved (default: true).
    pub enabled: bool,
    /// Tracking error above which an agent can be stalled (m) (default: 0.3).
    pub error_m: f64,
    /// Closing speed on the reference below which there is no progress (m/s) (default: 0.05).
    pub progress_mps: f64,
    /// Filter modification ‖u* − û‖ that counts as blocking (m/s²) (default: 0.01).
    pub modification_mps2: f64,
    /// How long a stall must last to be a deadlock (s) (default: 1.0).
    pub hold_s: f64,
    /// Lateral acceleration as a multiple of ‖û‖ (default: 1.0).
    pub lateral_gain: f64,
}

impl Default for DeadlockSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            error_m: 0.3,
            progress_mps: 0.05,
            modification_mps2: 0.01,
            hold_s: 1.0,
            lateral_gain: 1.0,
        }
    }
}

impl DeadlockSettings {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), super::SafetyError> {
        for (name, v) in [
            ("deadlock.error_m", self.error_m),
            ("deadlock.progress_mps", self.progress_mps),
            ("deadlock.modification_mps2", self.modification_mps2),
            ("deadlock.hold_s", self.hold_s),
            ("deadlock.lateral_gain", self.lateral_gain),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(super::SafetyError::Bad { name, value: v, why: "must be finite and ≥ 0" });
            }
        }
        Ok(())
    }
}

/// Per-agent stall timers and flags.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeadlockState {
    timer: Vec<f64>,
    active: Vec<bool>,
    towards: Vec<Option<Vec3>>,
    /// How many times an agent entered deadlock.
    pub events: usize,
    /// Agent-steps spent resolving deadlocks.
    pub active_steps: usize,
}

impl DeadlockState {
    /// State for `n` agents.
    pub fn new(n: usize) -> Self {
        Self { timer: vec![0.0; n], active: vec![false; n], towards: vec![None; n], events: 0, active_steps: 0 }
    }

    /// Whether agent `i` is currently being resolved.
    pub fn is_active(&self, i: usize) -> bool {
        self.active[i]
    }

    /// Updates the timers from the last step and perturbs `u_hat` of deadlocked agents.
    ///
    /// `ep`, `ev`: tracking errors now; `modification[i]` = ‖u*_i − û_i‖ of the last step;
    /// `blockers[i]`: unit direction towards agent i's most binding constraint last step.
    pub fn resolve(
        &mut self,
        s: &DeadlockSettings,
        ep: &[Vec3],
        ev: &[Vec3],
        modification: &[f64],
        blockers: &[Option<Vec3>],
        dt: f64,
        u_hat: &mut [Vec3],
    ) {
        if !s.enabled {
            return;
        }
        for i in 0..u_hat.len() {
            if let Some(b) = blockers[i] {
                self.towards[i] = Some(b);
            }
            let err = ep[i].norm();
            let closing = if err > 0.0 { ep[i].dot(&ev[i]) / err } else { 0.0 };
            let blocked = modification[i] > s.modification_mps2;
            let stalled = err > s.error_m && closing > -s.progress_mps && blocked;
            if self.active[i] {
                let clear = err <= s.error_m || !blocked;
                self.timer[i] = if clear { self.timer[i] + dt } else { 0.0 };
                if self.timer[i] >= 0.5 * s.hold_s {
                    self.active[i] = false;
                    self.timer[i] = 0.0;
                }
            } else {
                self.timer[i] = if stalled { self.timer[i] + dt } else { 0.0 };
                if self.timer[i] >= s.hold_s {
                    self.active[i] = true;
                    self.timer[i] = 0.0;
                    self.events += 1;
                }
            }
            if self.active[i] {
                if let Some(b) = self.towards[i] {
                    let mut side = Vec3::z().cross(&b);
                    if side.norm() < 0.1 {
                        side = Vec3::x().cross(&b);
                    }
                    let side = side.normalize();
                    u_hat[i] += side * (s.lateral_gain * u_hat[i].norm().max(0.5));
                    self.active_steps += 1;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stall_triggers_after_hold_and_turns_the_same_way_about_the_blocker() {
        let s = DeadlockSettings::default();
        let mut st = DeadlockState::new(2);
        // Two agents facing each other along x, each 2 m from its goal, not moving, blocked.
        let ep = [Vec3::new(-2.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0)];
        let ev = [Vec3::zeros(); 2];
        let blockers = [Some(Vec3::x()), Some(-Vec3::x())];
        let mut steps = 0;
        loop {
            let mut u = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
            st.resolve(&s, &ep, &ev, &[1.0, 1.0], &blockers, 0.01, &mut u);
            steps += 1;
            if st.is_active(0) {
                // Opposite lateral pushes: they circulate about each other.
                assert!(u[0].y > 0.9 && u[1].y < -0.9, "{u:?}");
                break;
            }
            assert_eq!(u[0], Vec3::new(1.0, 0.0, 0.0));
            assert!(steps < 200);
        }
        assert!((99..=101).contains(&steps), "{steps}");
        assert_eq!(st.events, 2);
    }

    #[test]
    fn progress_or_free_input_is_no_stall() {
        let s = DeadlockSettings::default();
        let mut st = DeadlockState::new(1);
        for _ in 0..500 {
            let mut u = [Vec3::x()];
            // Closing on the reference at 0.5 m/s: not stalled even though the filter acts.
            st.resolve(
                &s,
                &[Vec3::new(-2.0, 0.0, 0.0)],
                &[Vec3::new(0.5, 0.0, 0.0)],
                &[1.0],
                &[Some(Vec3::x())],
                0.01,
                &mut u,
            );
            // Not blocked: not stalled either.
            st.resolve(&s, &[Vec3::new(-2.0, 0.0, 0.0)], &[Vec3::zeros()], &[0.0], &[None], 0.01, &mut u);
        }
        assert_eq!(st.events, 0);
    }
}
