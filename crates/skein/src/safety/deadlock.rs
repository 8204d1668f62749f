//! Deadlock detection and resolution for CBF-QP filters (model §7). Off by default: it is
//! skein's addition to the paper's method, which has none.
//!
//! A CBF-QP can stall symmetric configurations: each agent's filtered input cancels the
//! component of û that points into its neighbour, and nothing moves it sideways. The rule here
//! is general, not tuned to one scenario:
//!
//! - **Detect.** Agent i is *stalled* at a step when its tracking error ‖e_i^p‖ exceeds
//!   `error_m`, it is not closing on its reference (d‖e_i^p‖/dt > −`progress_mps`), the
//!   filter is modifying its input (‖u*_i − û_i‖ > `modification_mps2`) and what holds it — its
//!   most binding constraint — is near: another agent within (1 + `proximity`)·D_s, or an
//!   obstacle, the floor or the ceiling within `proximity`·D_s. Stalled for `hold_s` in a row,
//!   it is *deadlocked*. (A speed limit or the acceleration box is never a deadlock, and the
//!   proximity test keeps the rule out of fast encounters that the filter brakes from afar.)
//! - **Resolve.** A deadlocked agent adds to its nominal input a lateral acceleration of
//!   magnitude a = min(`lateral_gain`·max(‖û_i‖, 0.5 m/s²), `max_accel_mps2`), along ẑ × b̂, b̂
//!   the unit direction towards its most binding constraint (largest QP multiplier; x̂ × b̂
//!   when b̂ is vertical). Every agent turns the same way about what blocks it — a roundabout
//!   rule — so a symmetric pair circulates past each other instead of pushing head-on. The
//!   filter still sees the perturbed û, so safety is never traded for progress.
//! - **Release.** The push stops once the agent has been clear for `hold_s / 2` — its error
//!   below `error_m`, or closing on its reference faster than `progress_mps`, or the filter no
//!   longer modifying its input — and in any case after `max_s` of pushing. Either way the
//!   agent must then stall for a full `hold_s` again before it is pushed again.
//!
//! **Why it cannot drive agents away.** The push is at most `max_accel_mps2`, it lasts at
//! most `max_s`, and between events lies at least `hold_s` without it. It therefore acts on
//! the protocol as a bounded, intermittent disturbance, and the protocol's error system
//! (exponentially stable under Theorem 1 / Theorem 3) keeps the tracking error within a
//! multiple of the bound divided by its decay rate — it cannot feed itself without limit. An
//! earlier rule scaled the push with ‖û‖ with no bound in size or time; as the error it caused
//! grew, so did ‖û‖ and the push, and it drove agents millions of metres away (the regression
//! tests replay those scenarios). The proximity test keeps it out of encounters that the filter
//! brakes from afar, where there is no deadlock to resolve.
//!
//! Within an event the push follows ‖û‖ rather than its size when the event began: a crowd
//! that jams with small nominal inputs and then falls behind its references needs a push that
//! grows with them (held to twice its first size, with `max_s` = 5 s, the push left a
//! 3000-agent `sphere-swap` 22 m from its goals at the end of the hold; following ‖û‖ for up
//! to 10 s, within 2 mm).

use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Deadlock rule parameters (defaults in brackets).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeadlockSettings {
    /// Whether stalls are detected and resolved (default: false, as in the paper).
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
    /// Largest lateral acceleration (m/s²) (default: 100.0).
    pub max_accel_mps2: f64,
    /// Longest one resolution lasts before the push stops (s) (default: 10.0).
    pub max_s: f64,
    /// How near what holds an agent must be for a stall, as a fraction of D_s beyond the
    /// keep-out distance (default: 0.5).
    pub proximity: f64,
}

impl Default for DeadlockSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            error_m: 0.3,
            progress_mps: 0.05,
            modification_mps2: 0.01,
            hold_s: 1.0,
            lateral_gain: 1.0,
            max_accel_mps2: 100.0,
            max_s: 10.0,
            proximity: 0.5,
        }
    }
}

impl DeadlockSettings {
    /// The rule with its default parameters, switched on.
    pub fn on() -> Self {
        Self { enabled: true, ..Self::default() }
    }

    /// The parameters by name, as scenario files spell them (`deadlock.<name>`).
    pub fn parameters(&self) -> [(&'static str, f64); 8] {
        [
            ("error_m", self.error_m),
            ("progress_mps", self.progress_mps),
            ("modification_mps2", self.modification_mps2),
            ("hold_s", self.hold_s),
            ("lateral_gain", self.lateral_gain),
            ("max_accel_mps2", self.max_accel_mps2),
            ("max_s", self.max_s),
            ("proximity", self.proximity),
        ]
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), super::SafetyError> {
        for (name, v) in self.parameters() {
            if !(v.is_finite() && v >= 0.0) {
                let name = match name {
                    "error_m" => "deadlock.error_m",
                    "progress_mps" => "deadlock.progress_mps",
                    "modification_mps2" => "deadlock.modification_mps2",
                    "hold_s" => "deadlock.hold_s",
                    "lateral_gain" => "deadlock.lateral_gain",
                    "max_accel_mps2" => "deadlock.max_accel_mps2",
                    "max_s" => "deadlock.max_s",
                    _ => "deadlock.proximity",
                };
                return Err(super::SafetyError::Bad { name, value: v, why: "must be finite and ≥ 0" });
            }
        }
        Ok(())
    }
}

/// One agent's stall timers and flags.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeadlockAgent {
    /// Time stalled (inactive) or time clear (active) in a row (s).
    timer: f64,
    /// Time pushed in the current event (s).
    pushed: f64,
    active: bool,
    towards: Option<Vec3>,
    /// How many times the agent entered deadlock.
    pub events: usize,
    /// Events that ended because they reached `max_s`.
    pub expired: usize,
    /// Steps spent resolving deadlocks.
    pub active_steps: usize,
}

impl DeadlockAgent {
    /// Whether the agent is currently being resolved.
    pub fn is_active(&self) -> bool {
        self.active
    }

    /// Updates the timers from the last step and perturbs `u_hat` (m/s²) if the agent is
    /// deadlocked.
    ///
    /// `ep`, `ev`: its tracking errors now (m, m/s); `modification` = ‖u* − û‖ of its last step
    /// (m/s²); `blocker`: its most binding constraint last step, and `near` whether that is
    /// within the proximity of the rule (see the module docs; [`super::SafetySettings::gap_from`]).
    #[allow(clippy::too_many_arguments)]
    pub fn resolve(
        &mut self,
        s: &DeadlockSettings,
        ep: Vec3,
        ev: Vec3,
        modification: f64,
        blocker: Option<super::Blocker>,
        near: bool,
        dt: f64,
        u_hat: &mut Vec3,
    ) {
        if !s.enabled {
            return;
        }
        if let Some(b) = blocker {
            self.towards = Some(b.towards);
        }
        let err = ep.norm();
        let closing = if err > 0.0 { ep.dot(&ev) / err } else { 0.0 };
        let blocked = modification > s.modification_mps2;
        if self.active {
            let clear = err <= s.error_m || !blocked || closing <= -s.progress_mps;
            self.timer = if clear { self.timer + dt } else { 0.0 };
            self.pushed += dt;
            let released = self.timer >= 0.5 * s.hold_s;
            if released || self.pushed >= s.max_s {
                self.active = false;
                self.timer = 0.0;
                self.expired += !released as usize;
            }
        } else {
            let stalled = err > s.error_m && closing > -s.progress_mps && blocked && near;
            self.timer = if stalled { self.timer + dt } else { 0.0 };
            if self.timer >= s.hold_s {
                self.active = true;
                self.timer = 0.0;
                self.pushed = 0.0;
                self.events += 1;
            }
        }
        if self.active {
            if let Some(b) = self.towards {
                let mut side = Vec3::z().cross(&b);
                if side.norm() < 0.1 {
                    side = Vec3::x().cross(&b);
                }
                let side = side.normalize();
                // A non-finite û is left to the simulator to report, not turned into a push.
                let push = (s.lateral_gain * u_hat.norm().max(0.5)).min(s.max_accel_mps2);
                if push.is_finite() {
                    *u_hat += side * push;
                }
                self.active_steps += 1;
            }
        }
    }
}

/// A swarm's stall timers, one [`DeadlockAgent`] per agent, over arrays indexed by agent: for the
/// tests below (each agent's controller keeps its own [`DeadlockAgent`]).
#[cfg(test)]
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeadlockState {
    /// Per agent.
    pub agents: Vec<DeadlockAgent>,
}

#[cfg(test)]
impl DeadlockState {
    /// State for `n` agents.
    pub fn new(n: usize) -> Self {
        Self { agents: vec![DeadlockAgent::default(); n] }
    }

    /// Whether agent `i` is currently being resolved.
    pub fn is_active(&self, i: usize) -> bool {
        self.agents[i].active
    }

    /// How many times an agent entered deadlock, over all agents.
    pub fn events(&self) -> usize {
        self.agents.iter().map(|a| a.events).sum()
    }

    /// [`DeadlockAgent::resolve`] for every agent, from arrays indexed by agent.
    #[allow(clippy::too_many_arguments)]
    pub fn resolve(
        &mut self,
        s: &DeadlockSettings,
        ep: &[Vec3],
        ev: &[Vec3],
        modification: &[f64],
        blockers: &[Option<super::Blocker>],
        near: &[bool],
        dt: f64,
        u_hat: &mut [Vec3],
    ) {
        for (i, (a, u)) in self.agents.iter_mut().zip(u_hat.iter_mut()).enumerate() {
            a.resolve(s, ep[i], ev[i], modification[i], blockers[i], near[i], dt, u);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::{Blocker, Constraint};

    fn blocker(towards: Vec3) -> Option<Blocker> {
        Some(Blocker { what: Constraint::Agent { index: 0 }, towards })
    }

    #[test]
    fn stall_triggers_after_hold_and_turns_the_same_way_about_the_blocker() {
        let s = DeadlockSettings::on();
        let mut st = DeadlockState::new(2);
        // Two agents facing each other along x, each 2 m from its goal, not moving, blocked.
        let ep = [Vec3::new(-2.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0)];
        let ev = [Vec3::zeros(); 2];
        let blockers = [blocker(Vec3::x()), blocker(-Vec3::x())];
        let mut steps = 0;
        loop {
            let mut u = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
            st.resolve(&s, &ep, &ev, &[1.0, 1.0], &blockers, &[true, true], 0.01, &mut u);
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
        assert_eq!(st.events(), 2);
    }

    #[test]
    fn off_by_default() {
        let mut st = DeadlockState::new(1);
        for _ in 0..500 {
            let mut u = [Vec3::x()];
            let (ep, ev) = ([Vec3::new(-2.0, 0.0, 0.0)], [Vec3::zeros()]);
            st.resolve(&DeadlockSettings::default(), &ep, &ev, &[1.0], &[blocker(Vec3::x())], &[true], 0.01, &mut u);
            assert_eq!(u[0], Vec3::x());
        }
        assert_eq!(st.events(), 0);
    }

    #[test]
    fn progress_or_free_input_is_no_stall() {
        let s = DeadlockSettings::on();
        let mut st = DeadlockState::new(1);
        for _ in 0..500 {
            let mut u = [Vec3::x()];
            // Closing on the reference at 0.5 m/s: not stalled even though the filter acts.
            st.resolve(
                &s,
                &[Vec3::new(-2.0, 0.0, 0.0)],
                &[Vec3::new(0.5, 0.0, 0.0)],
                &[1.0],
                &[blocker(Vec3::x())],
                &[true],
                0.01,
                &mut u,
            );
            // Not blocked: not stalled either.
            st.resolve(&s, &[Vec3::new(-2.0, 0.0, 0.0)], &[Vec3::zeros()], &[0.0], &[None], &[true], 0.01, &mut u);
        }
        assert_eq!(st.events(), 0);
    }

    /// A blocker far away (a fast encounter the filter brakes from afar) is no stall.
    #[test]
    fn a_far_blocker_is_no_stall() {
        let s = DeadlockSettings::on();
        let mut st = DeadlockState::new(1);
        for _ in 0..500 {
            let mut u = [Vec3::x()];
            st.resolve(
                &s,
                &[Vec3::new(-2.0, 0.0, 0.0)],
                &[Vec3::zeros()],
                &[1.0],
                &[blocker(Vec3::x())],
                &[false],
                0.01,
                &mut u,
            );
            assert_eq!(u[0], Vec3::x());
        }
        assert_eq!(st.events(), 0);
    }

    /// However large the nominal input (it grows with the error the push itself causes), the
    /// push never exceeds `max_accel_mps2`; it lasts at most `max_s`, and the agent must stall
    /// a whole `hold_s` again before the next push.
    #[test]
    fn the_push_is_bounded_in_size_and_time() {
        let s = DeadlockSettings::on();
        let dt = 0.01;
        let mut st = DeadlockState::new(1);
        let (mut pushing, mut longest, mut run, mut gap, mut shortest_gap) =
            (0usize, 0usize, 0usize, 0usize, usize::MAX);
        for k in 0..5000 {
            // A stall that never resolves, with a nominal input growing without bound.
            let big = 10f64.powi(k / 500);
            let mut u = [Vec3::x() * big];
            st.resolve(
                &s,
                &[Vec3::new(-big, 0.0, 0.0)],
                &[Vec3::zeros()],
                &[1.0],
                &[blocker(Vec3::x())],
                &[true],
                dt,
                &mut u,
            );
            let push = (u[0] - Vec3::x() * big).norm();
            assert!(push <= s.max_accel_mps2 * (1.0 + 1e-12) + 1e-9 * big, "step {k}: push {push}");
            if st.is_active(0) {
                pushing += 1;
                run += 1;
                longest = longest.max(run);
                if gap > 0 {
                    shortest_gap = shortest_gap.min(gap);
                }
                gap = 0;
            } else {
                run = 0;
                gap += 1;
            }
        }
        let steps = |t: f64| (t / dt).round() as usize;
        assert!(longest <= steps(s.max_s) + 1, "pushed {longest} steps in a row");
        assert!(shortest_gap + 1 >= steps(s.hold_s), "only {shortest_gap} steps between pushes");
        assert!(
            pushing > 0 && st.agents.iter().map(|a| a.expired).sum::<usize>() > 1,
            "the stall never resolves, so events expire: {}",
            st.agents.iter().map(|a| a.expired).sum::<usize>()
        );
    }

    /// Once the agent closes on its reference again, the push stops after `hold_s / 2`.
    #[test]
    fn the_push_stops_when_progress_resumes() {
        let s = DeadlockSettings::on();
        let mut st = DeadlockState::new(1);
        let stalled = |st: &mut DeadlockState, ev: Vec3| {
            let mut u = [Vec3::x()];
            st.resolve(&s, &[Vec3::new(-2.0, 0.0, 0.0)], &[ev], &[1.0], &[blocker(Vec3::x())], &[true], 0.01, &mut u);
        };
        while !st.is_active(0) {
            stalled(&mut st, Vec3::zeros());
        }
        let mut steps = 0;
        while st.is_active(0) {
            stalled(&mut st, Vec3::new(0.5, 0.0, 0.0));
            steps += 1;
        }
        assert!((49..=51).contains(&steps), "{steps}");
        assert_eq!(st.agents.iter().map(|a| a.expired).sum::<usize>(), 0);
    }
}
