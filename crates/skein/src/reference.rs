//! Switched reference trajectories (model §4): centre trajectories, formation shapes, phases and
//! the C² smooth blend between phases.
//!
//! Every reference is built from analytic primitives, so r_iv = d r_ip/dt and r_ia = d r_iv/dt
//! hold exactly inside a phase (Theorem 1(a)): derivatives are computed, never differenced.

use crate::Vec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Errors in a formation plan or shape (caller mistakes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    /// A plan needs at least one phase.
    #[error("the formation plan has no phases")]
    NoPhases,
    /// Phases must start in strictly increasing order, the first at t = 0.
    #[error("phase {index} starts at {start_s} s, not after the previous phase ({previous_s} s)")]
    PhasesOutOfOrder { index: usize, start_s: f64, previous_s: f64 },
    /// The first phase must start at 0 s.
    #[error("the first phase starts at {0} s; it must start at 0 s")]
    FirstPhaseNotAtZero(f64),
    /// A smooth transition longer than its phase, or not positive.
    #[error("phase {index}: smooth transition of {duration_s} s must be > 0 and end before the next phase")]
    BadTransition { index: usize, duration_s: f64 },
    /// Explicit offsets do not match the number of agents.
    #[error("shape gives {given} offsets for {agents} agents")]
    OffsetCount { given: usize, agents: usize },
    /// A shape parameter out of range.
    #[error("shape parameter `{name}` = {value} is invalid: {why}")]
    BadShapeParameter { name: &'static str, value: f64, why: &'static str },
    /// A non-finite number in a trajectory.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// Waypoints that do not define a path.
    #[error("waypoints: {0}")]
    Waypoints(String),
}

/// The state of one reference at one time: position r_p (m), velocity r_v (m/s),
/// acceleration r_a (m/s²).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RefState {
    /// Reference position r_ip (m).
    pub p: Vec3,
    /// Reference velocity r_iv (m/s).
    pub v: Vec3,
    /// Reference acceleration r_ia (m/s²).
    pub a: Vec3,
}

/// One sinusoid `amplitude · sin(omega · t + phase)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sine {
    /// Amplitude (m).
    pub amplitude: f64,
    /// Angular frequency ω (rad/s).
    pub omega: f64,
    /// Phase φ (rad) (default: 0).
    #[serde(default)]
    pub phase: f64,
}

/// A scalar signal of time: a polynomial Σ c_k t^k plus a sum of sinusoids.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisSignal {
    /// Polynomial coefficients c_0, c_1, … in m, m/s, m/s², … (default: none).
    #[serde(default)]
    pub poly: Vec<f64>,
    /// Sinusoids added to the polynomial (default: none).
    #[serde(default)]
    pub sines: Vec<Sine>,
}

impl AxisSignal {
    /// A constant value (m).
    pub fn constant(c: f64) -> Self {
        Self { poly: vec![c], sines: Vec::new() }
    }

    /// Value and first two derivatives at `t` (s): (m, m/s, m/s²).
    pub fn eval(&self, t: f64) -> [f64; 3] {
        // Horner for the polynomial and its derivatives together.
        let (mut f, mut d1, mut d2) = (0.0, 0.0, 0.0);
        for &c in self.poly.iter().rev() {
            d2 = d2 * t + 2.0 * d1;
            d1 = d1 * t + f;
            f = f * t + c;
        }
        for s in &self.sines {
            let (sn, cs) = (s.omega * t + s.phase).sin_cos();
            f += s.amplitude * sn;
            d1 += s.amplitude * s.omega * cs;
            d2 -= s.amplitude * s.omega * s.omega * sn;
        }
        [f, d1, d2]
    }

    fn is_finite(&self) -> bool {
        self.poly.iter().all(|c| c.is_finite())
            && self.sines.iter().all(|s| s.amplitude.is_finite() && s.omega.is_finite() && s.phase.is_finite())
    }
}

/// How a waypoint path starts and ends (see [`WaypointPath`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaypointEnds {
    /// Zero velocity at the first and last waypoint (clamped spline); the centre rests at the
    /// end points outside the waypoint times (default).
    #[default]
    Rest,
    /// Zero acceleration at the end points (natural spline); outside the waypoint times the
    /// centre moves on with the end velocity, so the path is C² everywhere.
    Natural,
}

/// A C² piecewise-cubic polynomial through waypoints (t_k, p_k), k = 0..m, per axis: the
/// cubic spline with the end conditions of [`WaypointEnds`]. Before t_0 and after t_m the centre
/// moves in a straight line with the end velocity (at rest for [`WaypointEnds::Rest`]).
/// Position, velocity and acceleration are all computed analytically from the spline.
#[derive(Debug, Clone, PartialEq)]
pub struct WaypointPath {
    times: Vec<f64>,
    points: Vec<[f64; 3]>,
    /// Second derivatives M_k at the knots, per axis.
    second: Vec<[f64; 3]>,
    ends: WaypointEnds,
}

impl WaypointPath {
    /// The spline through `points[k]` at `times_s[k]` (strictly increasing, at least two).
    pub fn new(times_s: Vec<f64>, points: Vec<[f64; 3]>, ends: WaypointEnds) -> Result<Self, ReferenceError> {
        if times_s.len() != points.len() {
            return Err(ReferenceError::Waypoints(format!("{} times for {} points", times_s.len(), points.len())));
        }
        if times_s.len() < 2 {
            return Err(ReferenceError::Waypoints("a path needs at least two waypoints".into()));
        }
        if !times_s.iter().all(|t| t.is_finite()) || !points.iter().flatten().all(|c| c.is_finite()) {
            return Err(ReferenceError::NonFinite("waypoints"));
        }
        if let Some(k) = (1..times_s.len()).find(|&k| times_s[k] <= times_s[k - 1]) {
            return Err(ReferenceError::Waypoints(format!(
                "waypoint time {} s is not after the previous one ({} s)",
                times_s[k],
                times_s[k - 1]
            )));
        }
        let m = times_s.len() - 1;
        let h: Vec<f64> = (0..m).map(|k| times_s[k + 1] - times_s[k]).collect();
        let mut second = vec![[0.0; 3]; m + 1];
        for ax in 0..3 {
            let y: Vec<f64> = points.iter().map(|p| p[ax]).collect();
            let slope: Vec<f64> = (0..m).map(|k| (y[k + 1] - y[k]) / h[k]).collect();
            // Tridiagonal system in M_0..M_m: sub a, diagonal b, super c, right-hand side d.
            let (mut a, mut b, mut c, mut d) = (vec![0.0; m + 1], vec![0.0; m + 1], vec![0.0; m + 1], vec![0.0; m + 1]);
            for k in 1..m {
                a[k] = h[k - 1];
                b[k] = 2.0 * (h[k - 1] + h[k]);
                c[k] = h[k];
                d[k] = 6.0 * (slope[k] - slope[k - 1]);
            }
            match ends {
                WaypointEnds::Rest => {
                    b[0] = 2.0 * h[0];
                    c[0] = h[0];
                    d[0] = 6.0 * slope[0];
                    a[m] = h[m - 1];
                    b[m] = 2.0 * h[m - 1];
                    d[m] = -6.0 * slope[m - 1];
                }
                WaypointEnds::Natural => {
                    b[0] = 1.0;
                    b[m] = 1.0;
                }
            }
            // Thomas algorithm (the matrix is strictly diagonally dominant).
            for k in 1..=m {
                let w = a[k] / b[k - 1];
                b[k] -= w * c[k - 1];
                d[k] -= w * d[k - 1];
            }
            let mut x = vec![0.0; m + 1];
            x[m] = d[m] / b[m];
            for k in (0..m).rev() {
                x[k] = (d[k] - c[k] * x[k + 1]) / b[k];
            }
            for k in 0..=m {
                second[k][ax] = x[k];
            }
        }
        if !second.iter().flatten().all(|c| c.is_finite()) {
            return Err(ReferenceError::NonFinite("waypoint spline"));
        }
        Ok(Self { times: times_s, points, second, ends })
    }

    /// The waypoint times (s).
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// The waypoints (m).
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The end conditions.
    pub fn ends(&self) -> WaypointEnds {
        self.ends
    }

    /// Position, velocity and acceleration of segment `k` at `t`, per axis.
    #[allow(clippy::needless_range_loop)]
    fn segment(&self, k: usize, t: f64) -> [[f64; 3]; 3] {
        let (t0, t1) = (self.times[k], self.times[k + 1]);
        let h = t1 - t0;
        let (l, r) = (t1 - t, t - t0);
        let mut out = [[0.0; 3]; 3];
        for ax in 0..3 {
            let (m0, m1) = (self.second[k][ax], self.second[k + 1][ax]);
            let (y0, y1) = (self.points[k][ax], self.points[k + 1][ax]);
            let (c0, c1) = (y0 / h - m0 * h / 6.0, y1 / h - m1 * h / 6.0);
            out[0][ax] = m0 * l * l * l / (6.0 * h) + m1 * r * r * r / (6.0 * h) + c0 * l + c1 * r;
            out[1][ax] = -m0 * l * l / (2.0 * h) + m1 * r * r / (2.0 * h) - c0 + c1;
            out[2][ax] = m0 * l / h + m1 * r / h;
        }
        out
    }

    /// [position, velocity, acceleration] at `t` (s), per axis.
    pub fn eval(&self, t: f64) -> [[f64; 3]; 3] {
        let m = self.times.len() - 1;
        let (first, last) = (self.times[0], self.times[m]);
        // Outside the waypoint times: a straight line from the end waypoint (exactly) with the
        // spline's end velocity (zero for `Rest`).
        let extrapolate = |k: usize, knot: usize| {
            let at = self.times[knot];
            let v = match self.ends {
                WaypointEnds::Rest => [0.0; 3],
                WaypointEnds::Natural => self.segment(k, at)[1],
            };
            let mut out = [[0.0; 3]; 3];
            for ax in 0..3 {
                out[1][ax] = v[ax];
                out[0][ax] = self.points[knot][ax] + v[ax] * (t - at);
            }
            out
        };
        if t <= first {
            extrapolate(0, 0)
        } else if t >= last {
            extrapolate(m - 1, m)
        } else {
            let k = self.times.partition_point(|&x| x <= t).saturating_sub(1).min(m - 1);
            self.segment(k, t)
        }
    }
}

/// A centre trajectory c(t + shift): per axis a polynomial plus sinusoids, plus an optional
/// waypoint path (the terms add up).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Centre {
    /// x(t) (m).
    pub x: AxisSignal,
    /// y(t) (m).
    pub y: AxisSignal,
    /// z(t) (m).
    pub z: AxisSignal,
    /// A C² path through waypoints, added to the axis signals (default: none).
    pub path: Option<WaypointPath>,
    /// Time shift: the centre is evaluated at t + shift (s) (default: 0).
    pub time_shift_s: f64,
}

impl Centre {
    /// A fixed point.
    pub fn constant(p: Vec3) -> Self {
        Self {
            x: AxisSignal::constant(p.x),
            y: AxisSignal::constant(p.y),
            z: AxisSignal::constant(p.z),
            ..Self::default()
        }
    }

    /// Straight line p0 + v·t.
    pub fn line(p0: Vec3, v: Vec3) -> Self {
        let ax = |a: f64, b: f64| AxisSignal { poly: vec![a, b], sines: Vec::new() };
        Self { x: ax(p0.x, v.x), y: ax(p0.y, v.y), z: ax(p0.z, v.z), ..Self::default() }
    }

    /// Horizontal circle of radius `r` (m) about `c` at angular rate `omega` (rad/s), at angle
    /// `phase` (rad, from +x) at t = 0.
    pub fn circle(c: Vec3, r: f64, omega: f64, phase: f64) -> Self {
        Self::helix(c, r, omega, phase, 0.0)
    }

    /// Horizontal circle of radius `r` (m) about `c` at angular rate `omega` (rad/s), starting at
    /// angle `phase` (rad); with `climb` (m/s) ≠ 0 a helix.
    pub fn helix(c: Vec3, r: f64, omega: f64, phase: f64, climb: f64) -> Self {
        Self {
            x: AxisSignal { poly: vec![c.x], sines: vec![Sine { amplitude: r, omega, phase: phase + PI / 2.0 }] },
            y: AxisSignal { poly: vec![c.y], sines: vec![Sine { amplitude: r, omega, phase }] },
            z: AxisSignal { poly: vec![c.z, climb], sines: Vec::new() },
            ..Self::default()
        }
    }

    /// The C² path through `path`'s waypoints.
    pub fn waypoints(path: WaypointPath) -> Self {
        Self { path: Some(path), ..Self::default() }
    }

    /// The centre's position, velocity and acceleration at `t` (s).
    pub fn eval(&self, t: f64) -> RefState {
        let t = t + self.time_shift_s;
        let [x, y, z] = [self.x.eval(t), self.y.eval(t), self.z.eval(t)];
        let mut r =
            RefState { p: Vec3::new(x[0], y[0], z[0]), v: Vec3::new(x[1], y[1], z[1]), a: Vec3::new(x[2], y[2], z[2]) };
        if let Some(path) = &self.path {
            let [p, v, a] = path.eval(t);
            r.p += Vec3::from(p);
            r.v += Vec3::from(v);
            r.a += Vec3::from(a);
        }
        r
    }

    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite() && self.time_shift_s.is_finite()
    }
}

/// A formation shape: per-agent offsets δ_i from the centre (model §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Shape {
    /// Explicit offsets, one per agent (m).
    Offsets {
        /// δ_i for i = 1..N (m).
        offsets: Vec<[f64; 3]>,
    },
    /// V / wedge: agent 1 at the apex, then alternately right and left arms behind it, in the
    /// horizontal plane, the apex pointing along `heading_deg` (from +x, counter-clockwise).
    Wedge {
        /// Distance between successive agents along an arm (m).
        spacing: f64,
        /// Half-angle between an arm and the backward axis (deg) (default: 45).
        #[serde(default = "default_half_angle")]
        half_angle_deg: f64,
        /// Direction the apex points (deg from +x) (default: 0).
        #[serde(default)]
        heading_deg: f64,
    },
    /// A line through the centre along `direction`, agents `spacing` apart, centred.
    Line {
        /// Distance between neighbours (m).
        spacing: f64,
        /// Line direction (normalised internally) (default: [0, 1, 0]).
        #[serde(default = "default_line_direction")]
        direction: [f64; 3],
    },
    /// Regular polygon (circle) of radius `radius` in the horizontal plane: agent i (1-based)
    /// at angle `phase_deg + 360°·(i−1)/N`.
    Polygon {
        /// Circumradius s (m).
        radius: f64,
        /// Angle of agent 1 (deg from +x) (default: 0).
        #[serde(default)]
        phase_deg: f64,
    },
    /// Horizontal grid, filled row by row, centred on the centre.
    Grid {
        /// Agents per row.
        columns: usize,
        /// Distance between neighbours (m).
        spacing: f64,
    },
    /// Points spread evenly on a sphere of radius `radius` (Fibonacci lattice).
    Sphere {
        /// Sphere radius (m).
        radius: f64,
    },
}

fn default_half_angle() -> f64 {
    45.0
}
fn default_line_direction() -> [f64; 3] {
    [0.0, 1.0, 0.0]
}

impl Shape {
    /// The offsets δ_i for `n` agents (m).
    pub fn offsets(&self, n: usize) -> Result<Vec<Vec3>, ReferenceError> {
        let positive = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ReferenceError::BadShapeParameter { name, value: v, why: "must be finite and > 0" })
            }
        };
        let out: Vec<Vec3> = match self {
            Shape::Offsets { offsets } => {
                if offsets.len() != n {
                    return Err(ReferenceError::OffsetCount { given: offsets.len(), agents: n });
                }
                offsets.iter().map(|o| Vec3::new(o[0], o[1], o[2])).collect()
            }
            Shape::Wedge { spacing, half_angle_deg, heading_deg } => {
                positive("spacing", *spacing)?;
                if !(half_angle_deg.is_finite() && *half_angle_deg > 0.0 && *half_angle_deg < 90.0) {
                    return Err(ReferenceError::BadShapeParameter {
                        name: "half_angle_deg",
                        value: *half_angle_deg,
                        why: "must be in (0, 90)",
                    });
                }
                let (h, a) = (heading_deg.to_radians(), half_angle_deg.to_radians());
                let back = Vec3::new(-h.cos(), -h.sin(), 0.0);
                let side = Vec3::new(-h.sin(), h.cos(), 0.0);
                (0..n)
                    .map(|i| {
                        let rank = i.div_ceil(2) as f64;
                        let sign = if i % 2 == 1 { -1.0 } else { 1.0 };
                        (back * a.cos() + side * (sign * a.sin())) * (rank * spacing)
                    })
                    .collect()
            }
            Shape::Line { spacing, direction } => {
                positive("spacing", *spacing)?;
                let d = Vec3::new(direction[0], direction[1], direction[2]);
                let norm = d.norm();
                if !(norm.is_finite() && norm > 0.0) {
                    return Err(ReferenceError::BadShapeParameter {
                        name: "direction",
                        value: norm,
                        why: "must be a finite non-zero vector",
                    });
                }
                let d = d / norm;
                let mid = (n as f64 - 1.0) / 2.0;
                (0..n).map(|i| d * ((i as f64 - mid) * spacing)).collect()
            }
            Shape::Polygon { radius, phase_deg } => {
                positive("radius", *radius)?;
                let ph = phase_deg.to_radians();
                (0..n)
                    .map(|i| {
                        let ang = ph + 2.0 * PI * i as f64 / n as f64;
                        Vec3::new(radius * ang.cos(), radius * ang.sin(), 0.0)
                    })
                    .collect()
            }
            Shape::Grid { columns, spacing } => {
                positive("spacing", *spacing)?;
                if *columns == 0 {
                    return Err(ReferenceError::BadShapeParameter {
                        name: "columns", value: 0.0, why: "must be ≥ 1"
                    });
                }
                let rows = n.div_ceil(*columns);
                let (cx, cy) = ((*columns.min(&n) as f64 - 1.0) / 2.0, (rows as f64 - 1.0) / 2.0);
                (0..n)
                    .map(|i| {
                        Vec3::new(((i % columns) as f64 - cx) * spacing, ((i / columns) as f64 - cy) * spacing, 0.0)
                    })
                    .collect()
            }
            Shape::Sphere { radius } => {
                positive("radius", *radius)?;
                let golden = PI * (3.0 - 5f64.sqrt());
                (0..n)
                    .map(|i| {
                        let z = if n == 1 { 0.0 } else { 1.0 - 2.0 * (i as f64 + 0.5) / n as f64 };
                        let r = (1.0 - z * z).sqrt();
                        let th = golden * i as f64;
                        Vec3::new(r * th.cos(), r * th.sin(), z) * *radius
                    })
                    .collect()
            }
        };
        if out.iter().any(|v| !v.iter().all(|c| c.is_finite())) {
            return Err(ReferenceError::NonFinite("shape offsets"));
        }
        Ok(out)
    }
}

/// How a phase begins (model §4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Transition {
    /// The reference switches at once and may jump (breaks Theorems 2–3's continuity).
    #[default]
    Hard,
    /// The quintic blend b(τ) = 10τ³ − 15τ⁴ + 6τ⁵ from the previous phase over `duration_s`.
    Smooth {
        /// Transition length T (s).
        duration_s: f64,
    },
}

/// One phase k of a formation plan, with offsets already resolved for the agents.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    /// Start time t_k (s).
    pub start_s: f64,
    /// Centre trajectory c_k.
    pub centre: Centre,
    /// Offsets δ_i^k (m), one per agent.
    pub offsets: Vec<Vec3>,
    /// How the phase begins.
    pub transition: Transition,
}

/// The blend b(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and its first two derivatives in τ, clamped to [0, 1].
pub fn blend(tau: f64) -> [f64; 3] {
    if tau <= 0.0 {
        return [0.0, 0.0, 0.0];
    }
    if tau >= 1.0 {
        return [1.0, 0.0, 0.0];
    }
    let t2 = tau * tau;
    let t3 = t2 * tau;
    [t3 * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * tau + t2), 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)]
}

/// The per-time part of every agent's reference ([`FormationPlan::at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefsAt {
    /// Active phase k.
    pub phase: usize,
    /// Phase k's centre state.
    pub centre: RefState,
    /// During a smooth transition: phase k−1's centre state and the blend b, ḃ, b̈ (1, 1/s, 1/s²).
    pub blend_from: Option<(RefState, [f64; 3])>,
}

/// A formation plan: phases k = 0, 1, … starting at t_k (model §4).
#[derive(Debug, Clone, PartialEq)]
pub struct FormationPlan {
    agents: usize,
    phases: Vec<Phase>,
}

impl FormationPlan {
    /// Validates the phases (order, transitions, offsets, finiteness) for `agents` agents.
    pub fn new(agents: usize, phases: Vec<Phase>) -> Result<Self, ReferenceError> {
        if phases.is_empty() {
            return Err(ReferenceError::NoPhases);
        }
        if phases[0].start_s != 0.0 {
            return Err(ReferenceError::FirstPhaseNotAtZero(phases[0].start_s));
        }
        for (k, ph) in phases.iter().enumerate() {
            if !ph.start_s.is_finite() || !ph.centre.is_finite() {
                return Err(ReferenceError::NonFinite("phase start or centre"));
            }
            if ph.offsets.len() != agents {
                return Err(ReferenceError::OffsetCount { given: ph.offsets.len(), agents });
            }
            if k > 0 && ph.start_s <= phases[k - 1].start_s {
                return Err(ReferenceError::PhasesOutOfOrder {
                    index: k,
                    start_s: ph.start_s,
                    previous_s: phases[k - 1].start_s,
                });
            }
            if let Transition::Smooth { duration_s } = ph.transition {
                let next = phases.get(k + 1).map_or(f64::INFINITY, |n| n.start_s);
                if !(duration_s.is_finite() && duration_s > 0.0 && ph.start_s + duration_s <= next) {
                    return Err(ReferenceError::BadTransition { index: k, duration_s });
                }
            }
        }
        Ok(Self { agents, phases })
    }

    /// Number of agents.
    pub fn agents(&self) -> usize {
        self.agents
    }

    /// The phases.
    pub fn phases(&self) -> &[Phase] {
        &self.phases
    }

    /// Index of the phase active at `t` (s).
    pub fn phase_at(&self, t: f64) -> usize {
        self.phases.partition_point(|p| p.start_s <= t).saturating_sub(1)
    }

    /// Reference of agent `i` in phase `k` alone (no blending), at `t` (s).
    pub fn phase_reference(&self, k: usize, i: usize, t: f64) -> RefState {
        let ph = &self.phases[k];
        let mut r = ph.centre.eval(t);
        r.p += ph.offsets[i];
        r
    }

    /// Reference r_i(t) of agent `i` (0-based) at `t` (s), blended during smooth transitions:
    /// r = (1−b)·r^{k−1} + b·r^k, with velocity and acceleration by the product rule.
    pub fn reference(&self, i: usize, t: f64) -> RefState {
        self.reference_from(&self.at(t), i)
    }

    /// What every agent's reference at `t` (s) is built from: the active phase's centre and,
    /// during a smooth transition, the previous phase's and the blend — evaluated once for all
    /// agents (the centre is the expensive part).
    pub fn at(&self, t: f64) -> RefsAt {
        let k = self.phase_at(t);
        let ph = &self.phases[k];
        let blend_from = match ph.transition {
            Transition::Smooth { duration_s } if k > 0 && t < ph.start_s + duration_s => {
                let [b, db, ddb] = blend((t - ph.start_s) / duration_s);
                let (db, ddb) = (db / duration_s, ddb / (duration_s * duration_s));
                Some((self.phases[k - 1].centre.eval(t), [b, db, ddb]))
            }
            _ => None,
        };
        RefsAt { phase: k, centre: ph.centre.eval(t), blend_from }
    }

    /// Agent `i`'s reference from [`Self::at`]: exactly [`Self::reference`].
    pub fn reference_from(&self, at: &RefsAt, i: usize) -> RefState {
        let k = at.phase;
        let mut now = at.centre;
        now.p += self.phases[k].offsets[i];
        match at.blend_from {
            Some((centre, [b, db, ddb])) => {
                let mut prev = centre;
                prev.p += self.phases[k - 1].offsets[i];
                let dp = now.p - prev.p;
                let dv = now.v - prev.v;
                RefState {
                    p: prev.p + dp * b,
                    v: prev.v + dv * b + dp * db,
                    a: prev.a + (now.a - prev.a) * b + dv * (2.0 * db) + dp * ddb,
                }
            }
            None => now,
        }
    }

    /// The jump r_i(t_k⁺) − r_i(t_k⁻) in position (m) and velocity (m/s) at phase `k` ≥ 1,
    /// largest over agents (zero for smooth transitions; model §4 continuity).
    pub fn jump_at(&self, k: usize) -> (f64, f64) {
        let t = self.phases[k].start_s;
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..self.agents {
            let before = self.phase_reference(k - 1, i, t);
            let after = self.reference(i, t);
            worst.0 = worst.0.max((after.p - before.p).norm());
            worst.1 = worst.1.max((after.v - before.v).norm());
        }
        worst
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_matches_finite_differences_and_endpoints() {
        let h = 1e-5;
        for k in 1..100 {
            let t = k as f64 / 100.0;
            let [_, d1, d2] = blend(t);
            let fd1 = (blend(t + h)[0] - blend(t - h)[0]) / (2.0 * h);
            let fd2 = (blend(t + h)[1] - blend(t - h)[1]) / (2.0 * h);
            assert!((d1 - fd1).abs() < 1e-8, "t={t}");
            assert!((d2 - fd2).abs() < 1e-6, "t={t}");
        }
        // C² at both ends.
        for tau in [1e-9, 1.0 - 1e-9] {
            let b = blend(tau);
            assert!(b[1].abs() < 1e-6 && b[2].abs() < 1e-6);
        }
        assert_eq!(blend(0.5)[0], 0.5);
    }

    fn two_phase_plan(transition: Transition) -> FormationPlan {
        let c0 = Centre {
            x: AxisSignal { poly: vec![0.0, 0.5], sines: vec![] },
            y: AxisSignal { poly: vec![], sines: vec![Sine { amplitude: 1.5, omega: 0.1, phase: 0.0 }] },
            z: AxisSignal { poly: vec![2.0, 0.05], sines: vec![] },
            ..Centre::default()
        };
        let c1 = Centre { time_shift_s: 5.0, ..c0.clone() };
        let p0 = Phase {
            start_s: 0.0,
            centre: c0,
            offsets: Shape::Line { spacing: 2.0, direction: [0.0, 1.0, 0.0] }.offsets(3).unwrap(),
            transition: Transition::Hard,
        };
        let p1 = Phase {
            start_s: 20.0,
            centre: c1,
            offsets: Shape::Polygon { radius: 3.0, phase_deg: 72.0 }.offsets(3).unwrap(),
            transition,
        };
        FormationPlan::new(3, vec![p0, p1]).unwrap()
    }

    /// Theorem 1(a): r_v = dr_p/dt and r_a = dr_v/dt, including inside the blend.
    #[test]
    fn reference_derivatives_match_finite_differences() {
        let plan = two_phase_plan(Transition::Smooth { duration_s: 5.0 });
        let h = 1e-5;
        for i in 0..3 {
            for k in 0..500 {
                let t = 0.013 + k as f64 * 0.1;
                let r = plan.reference(i, t);
                let (rp, rm) = (plan.reference(i, t + h), plan.reference(i, t - h));
                assert!(((rp.p - rm.p) / (2.0 * h) - r.v).norm() < 1e-7, "t={t}");
                assert!(((rp.v - rm.v) / (2.0 * h) - r.a).norm() < 1e-6, "t={t}");
            }
        }
    }

    #[test]
    fn smooth_transition_is_continuous_and_hard_one_jumps() {
        let smooth = two_phase_plan(Transition::Smooth { duration_s: 5.0 });
        let (jp, jv) = smooth.jump_at(1);
        assert!(jp < 1e-12 && jv < 1e-12);
        let hard = two_phase_plan(Transition::Hard);
        let (jp, _) = hard.jump_at(1);
        assert!(jp > 1.0);
        // After the transition the reference is phase 1 alone.
        let r = smooth.reference(2, 26.0);
        assert_eq!(r, smooth.phase_reference(1, 2, 26.0));
    }

    #[test]
    fn helix_is_a_circle_with_climb() {
        let c = Centre::helix(Vec3::new(1.0, 2.0, 3.0), 2.0, 0.5, 0.3, 0.1);
        for k in 0..20 {
            let t = k as f64 * 0.7;
            let r = c.eval(t);
            let rel = r.p - Vec3::new(1.0, 2.0, 3.0 + 0.1 * t);
            assert!((rel.norm() - 2.0).abs() < 1e-12);
            assert!((r.v.xy().norm() - 1.0).abs() < 1e-12); // speed r·ω
            assert!((r.a.norm() - 0.5).abs() < 1e-12); // centripetal r·ω²
        }
    }

    #[test]
    fn shapes_have_expected_geometry() {
        let pent = Shape::Polygon { radius: 3.0, phase_deg: 72.0 }.offsets(5).unwrap();
        for (i, o) in pent.iter().enumerate() {
            let ang = 2.0 * PI * (i as f64 + 1.0) / 5.0;
            assert!((o - Vec3::new(3.0 * ang.cos(), 3.0 * ang.sin(), 0.0)).norm() < 1e-12);
        }
        let grid = Shape::Grid { columns: 3, spacing: 2.0 }.offsets(6).unwrap();
        let mean: Vec3 = grid.iter().sum::<Vec3>() / 6.0;
        assert!(mean.norm() < 1e-12);
        assert!((grid[1] - grid[0]).norm() == 2.0 && (grid[3] - grid[0]).norm() == 2.0);
        let wedge = Shape::Wedge { spacing: 2.0, half_angle_deg: 45.0, heading_deg: 0.0 }.offsets(5).unwrap();
        assert_eq!(wedge[0], Vec3::zeros());
        assert!((wedge[1].y + wedge[2].y).abs() < 1e-12 && wedge[1].x < 0.0 && (wedge[3].norm() - 4.0).abs() < 1e-12);
        let sphere = Shape::Sphere { radius: 10.0 }.offsets(50).unwrap();
        assert!(sphere.iter().all(|o| (o.norm() - 10.0).abs() < 1e-9));
        let line = Shape::Line { spacing: 1.5, direction: [0.0, 0.0, 2.0] }.offsets(4).unwrap();
        assert!((line[0].z + 2.25).abs() < 1e-12 && (line[3].z - 2.25).abs() < 1e-12);
        assert!(Shape::Offsets { offsets: vec![[0.0; 3]; 2] }.offsets(3).is_err());
        assert!(Shape::Polygon { radius: -1.0, phase_deg: 0.0 }.offsets(3).is_err());
    }

    #[test]
    fn plan_rejects_bad_phases() {
        let mut plan = two_phase_plan(Transition::Hard);
        let mut phases = plan.phases.clone();
        phases[1].start_s = 0.0;
        assert!(matches!(FormationPlan::new(3, phases.clone()), Err(ReferenceError::PhasesOutOfOrder { .. })));
        phases[1].start_s = 20.0;
        phases[1].transition = Transition::Smooth { duration_s: -1.0 };
        assert!(matches!(FormationPlan::new(3, phases), Err(ReferenceError::BadTransition { .. })));
        plan.phases[0].start_s = 1.0;
        assert!(FormationPlan::new(3, plan.phases).is_err());
    }

    /// The waypoint spline passes through its waypoints, its derivatives are exact, it is C²
    /// across knots, and the ends behave as documented.
    #[test]
    fn waypoint_spline_interpolates_with_exact_derivatives() {
        let times = vec![0.0, 4.0, 7.0, 12.0];
        let points = vec![[0.0, 0.0, 2.0], [5.0, 1.0, 3.0], [6.0, 6.0, 3.0], [0.0, 8.0, 2.0]];
        for ends in [WaypointEnds::Rest, WaypointEnds::Natural] {
            let path = WaypointPath::new(times.clone(), points.clone(), ends).unwrap();
            let c = Centre::waypoints(path);
            for (t, p) in times.iter().zip(&points) {
                assert!((c.eval(*t).p - Vec3::from(*p)).norm() < 1e-12, "{ends:?} at {t}");
            }
            let h = 1e-5;
            for k in 0..160 {
                let t = -2.0 + k as f64 * 0.1 + 0.0123;
                let r = c.eval(t);
                let (rp, rm) = (c.eval(t + h), c.eval(t - h));
                assert!(((rp.p - rm.p) / (2.0 * h) - r.v).norm() < 1e-6, "{ends:?} v at {t}");
                assert!(((rp.v - rm.v) / (2.0 * h) - r.a).norm() < 1e-5, "{ends:?} a at {t}");
            }
            // C² at the interior knots: both sides agree.
            for t in [4.0, 7.0] {
                let (l, r) = (c.eval(t - 1e-9), c.eval(t + 1e-9));
                assert!((l.a - r.a).norm() < 1e-6 && (l.v - r.v).norm() < 1e-6);
            }
            match ends {
                WaypointEnds::Rest => {
                    assert!(c.eval(0.0).v.norm() < 1e-12 && c.eval(12.0).v.norm() < 1e-12);
                    assert_eq!(c.eval(20.0).p, Vec3::new(0.0, 8.0, 2.0));
                }
                WaypointEnds::Natural => {
                    assert!(c.eval(0.0).a.norm() < 1e-9 && c.eval(12.0).a.norm() < 1e-9);
                    let v = c.eval(12.0).v;
                    assert!((c.eval(14.0).p - (Vec3::new(0.0, 8.0, 2.0) + v * 2.0)).norm() < 1e-9);
                }
            }
        }
        assert!(WaypointPath::new(vec![0.0], vec![[0.0; 3]], WaypointEnds::Rest).is_err());
        assert!(WaypointPath::new(vec![0.0, 0.0], vec![[0.0; 3]; 2], WaypointEnds::Rest).is_err());
        assert!(WaypointPath::new(vec![0.0, 1.0], vec![[0.0; 3]], WaypointEnds::Rest).is_err());
        assert!(WaypointPath::new(vec![0.0, 1.0], vec![[f64::NAN, 0.0, 0.0]; 2], WaypointEnds::Rest).is_err());
    }
}
