//! The 3-D replay's data: decimated samples of the run, packed for the page.
//!
//! A sample holds every agent's position and reference position as f32 (0.1 mm at 1 km, far
//! below what a screen shows) and one bit per agent: whether the filter changed that agent's
//! input at some recorded step of the sample's interval [t_k, t_{k+1}), so that no short
//! intervention falls between samples. The number of samples is set by a byte budget, so a
//! 10 000-agent report stays within about 50 MB, and by [`MAX_SAMPLES`] for small swarms.

use base64::Engine as _;
use serde::Serialize;
use skein::Vec3;

/// Most samples a replay keeps (a 50 s run at dt = 0.01 s: one per 25 ms of flight).
pub const MAX_SAMPLES: u64 = 2000;
/// Bytes of packed samples a replay may hold before base64 (which adds a third): about
/// 40 MB in the page.
pub const SAMPLE_BUDGET_BYTES: u64 = 30_000_000;
/// The filter counts as acting on an agent when ‖u* − û‖ exceeds this (m/s²): far above the
/// solvers' rounding, far below any input that moves an agent visibly.
pub const ACTIVE_TOLERANCE: f64 = 1e-6;

/// Packed bytes per sample for `agents` agents: p and r (6 × f32) and one activity bit each.
fn sample_bytes(agents: usize) -> u64 {
    24 * agents as u64 + (agents as u64).div_ceil(8)
}

/// How many samples a replay of `agents` agents keeps at most.
pub fn sample_limit(agents: usize) -> u64 {
    (SAMPLE_BUDGET_BYTES / sample_bytes(agents).max(1)).clamp(2, MAX_SAMPLES)
}

/// Collects the samples of a run as its frames arrive (from the simulation or from
/// `trajectory.csv`), keeping the first frame at or after every `every`-th step and the last.
#[derive(Debug)]
pub struct Replay {
    agents: usize,
    last_step: u64,
    every: u64,
    next: u64,
    t: Vec<f64>,
    mode: Vec<usize>,
    p: Vec<f32>,
    r: Vec<f32>,
    active: Vec<u8>,
    /// Per agent, whether the filter acted since the last kept sample.
    acting: Vec<bool>,
}

impl Replay {
    /// A replay of `agents` agents over a run of `steps` steps (frames come at steps 0..=steps).
    pub fn new(agents: usize, steps: u64) -> Self {
        let limit = sample_limit(agents);
        Self {
            agents,
            last_step: steps,
            every: steps.div_ceil(limit - 1).max(1),
            next: 0,
            t: Vec::new(),
            mode: Vec::new(),
            p: Vec::new(),
            r: Vec::new(),
            active: Vec::new(),
            acting: vec![false; agents],
        }
    }

    /// One recorded frame: step index, time (s), active topology (0-based), and per agent its
    /// position p_i (m), reference position r_i (m), applied input u*_i and protocol input û_i
    /// (m/s²), given by `agent(i)`.
    pub fn push(&mut self, step: u64, t: f64, mode: usize, agent: impl Fn(usize) -> [Vec3; 4]) {
        let keep = step >= self.next || step == self.last_step;
        if keep && !self.t.is_empty() {
            self.close_sample();
        }
        for (i, acting) in self.acting.iter_mut().enumerate() {
            let [p, r, u, u_hat] = agent(i);
            *acting |= (u - u_hat).norm() > ACTIVE_TOLERANCE;
            if keep {
                self.p.extend(p.iter().map(|&x| x as f32));
                self.r.extend(r.iter().map(|&x| x as f32));
            }
        }
        if keep {
            self.t.push(t);
            self.mode.push(mode);
            self.next = (step / self.every + 1) * self.every;
        }
    }

    /// Ends the open sample's interval: its activity bits.
    fn close_sample(&mut self) {
        let mut bits = vec![0u8; self.agents.div_ceil(8)];
        for (i, a) in self.acting.iter_mut().enumerate() {
            if std::mem::take(a) {
                bits[i / 8] |= 1 << (i % 8);
            }
        }
        self.active.extend(bits);
    }

    /// Number of samples kept.
    #[cfg(test)]
    pub fn samples(&self) -> usize {
        self.t.len()
    }

    /// The samples, packed for the page.
    pub fn finish(mut self) -> Samples {
        if !self.t.is_empty() {
            self.close_sample();
        }
        let b64 = |bytes: &[u8]| base64::engine::general_purpose::STANDARD.encode(bytes);
        let f32s = |v: &[f32]| b64(&v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>());
        Samples {
            agents: self.agents,
            t: self.t,
            mode: self.mode,
            p: f32s(&self.p),
            r: f32s(&self.r),
            active: b64(&self.active),
            every_steps: self.every,
        }
    }
}

/// The packed samples: `p` and `r` are base64 of little-endian f32, sample-major then agent
/// then axis; `active` is base64 of one bit per agent per sample (bit i % 8 of byte i / 8 of
/// the sample's ⌈N/8⌉ bytes).
#[derive(Debug, Serialize)]
pub struct Samples {
    /// Agents N.
    pub agents: usize,
    /// Sample times (s).
    pub t: Vec<f64>,
    /// Active topology per sample (0-based).
    pub mode: Vec<usize>,
    /// Positions (m).
    pub p: String,
    /// Reference positions (m).
    pub r: String,
    /// Whether the filter acted on each agent during each sample's interval.
    pub active: String,
    /// Steps between kept samples (the run may record more often).
    pub every_steps: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(s: &str) -> Vec<u8> {
        base64::engine::general_purpose::STANDARD.decode(s).unwrap()
    }

    fn f32s(s: &str) -> Vec<f32> {
        decode(s).chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
    }

    /// A run of 10 000 steps keeps at most MAX_SAMPLES, spaced evenly, with the last step, and a
    /// filter action at a step between samples lights its sample's interval.
    #[test]
    fn keeps_the_budget_the_last_step_and_actions_between_samples() {
        let steps = 10_000;
        let mut rep = Replay::new(3, steps);
        for k in 0..=steps {
            let t = k as f64 * 0.01;
            rep.push(k, t, (k / 5000) as usize, |i| {
                let p = Vec3::new(i as f64, t, 0.0);
                // Agent 2 is filtered at step 7 only; agent 0 never.
                let u = if i == 2 && k == 7 { Vec3::new(1e-3, 0.0, 0.0) } else { Vec3::zeros() };
                [p, p, u, Vec3::zeros()]
            });
        }
        let n = rep.samples();
        // A whole number of steps apart: between half the limit and the limit.
        assert!(n as u64 <= MAX_SAMPLES && n as u64 > MAX_SAMPLES / 2, "{n}");
        let s = rep.finish();
        assert_eq!(*s.t.last().unwrap(), 100.0);
        assert_eq!(s.mode.last(), Some(&2));
        let p = f32s(&s.p);
        assert_eq!(p.len(), n * 3 * 3);
        // Agent 1 of the last sample is at (1, 100, 0).
        assert_eq!(&p[(n - 1) * 9 + 3..(n - 1) * 9 + 6], &[1.0, 100.0, 0.0]);
        let bits = decode(&s.active);
        assert_eq!(bits.len(), n);
        // Step 7 is not a kept sample, but lies in the interval of sample 7 / every.
        let k = (7 / s.every_steps) as usize;
        assert_ne!(7 % s.every_steps, 0);
        for (j, &b) in bits.iter().enumerate() {
            assert_eq!(b, if j == k { 0b100 } else { 0 }, "sample {j}");
        }
    }

    /// The budget bounds a 10 000-agent replay to about 40 MB of base64.
    #[test]
    fn large_swarms_fit_the_budget() {
        let limit = sample_limit(10_000);
        assert!(limit >= 100, "{limit}");
        let b64 = limit * sample_bytes(10_000) * 4 / 3;
        assert!(b64 <= 41_000_000, "{b64}");
        assert_eq!(sample_limit(5), MAX_SAMPLES);
    }

    /// A tiny input below the tolerance is not an action.
    #[test]
    fn rounding_is_not_an_action() {
        let mut rep = Replay::new(1, 1);
        for k in 0..=1 {
            rep.push(k, k as f64, 0, |_| [Vec3::zeros(), Vec3::zeros(), Vec3::new(1e-9, 0.0, 0.0), Vec3::zeros()]);
        }
        assert!(decode(&rep.finish().active).iter().all(|&b| b == 0));
    }
}
