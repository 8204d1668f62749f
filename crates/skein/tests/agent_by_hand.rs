//! N [`AgentController`]s driven by hand — no `System` — through the paper scenario in
//! decentralized mode reproduce the simulator's run bit for bit: the controller is the unit the
//! simulator runs, with nothing of the filter hidden in the world around it.

use skein::agent::{AgentController, Message, Observation};
use skein::plant::DoubleIntegrator;
use skein::protocol::TrackingError;
use skein::safety::{FilterMode, Sensed};
use skein::scenario::Scenario;
use skein::sim::{Frame, Observer};
use skein::Vec3;

/// Every recorded p, v, u*, û of a run, as bits.
#[derive(Default)]
struct Bits(Vec<[u64; 12]>);

fn bits(p: Vec3, v: Vec3, u: Vec3, u_hat: Vec3) -> [u64; 12] {
    let mut out = [0; 12];
    for (k, x) in p.iter().chain(v.iter()).chain(u.iter()).chain(u_hat.iter()).enumerate() {
        out[k] = x.to_bits();
    }
    out
}

impl Observer for Bits {
    fn frame(&mut self, f: &Frame<'_>) {
        for i in 0..f.p.len() {
            self.0.push(bits(f.p[i], f.v[i], f.u[i], f.u_hat[i]));
        }
    }
}

fn scenario(text: &str, sensing_range_m: Option<f64>, duration_s: f64) -> Scenario {
    let mut sc: Scenario = toml::from_str(text).expect("a shipped scenario parses");
    sc.safety.mode = FilterMode::Decentralized;
    sc.safety.sensing_range_m = sensing_range_m;
    sc.simulation.duration_s = duration_s;
    sc
}

/// The hand-driven run: references and errors from the plan, messages over the active
/// topology, sensing within R_sense, each agent's controller, the exact double-integrator step.
fn by_hand(sc: &Scenario) -> (Bits, usize) {
    let sys = sc.build().expect("builds");
    let (n, dt) = (sys.agents(), sc.simulation.dt_s);
    let ctrl = AgentController::new(sc.gains, sc.safety.clone(), dt).expect("valid settings");
    let mut agents: Vec<_> = (0..n).map(|i| ctrl.state(i)).collect();
    let mut p = sys.initial_positions().to_vec();
    let mut v: Vec<Vec3> = sc.agents.iter().map(|a| Vec3::from(a.v)).collect();
    let range = sc.safety.sensing_range_m.unwrap_or(f64::INFINITY);
    let mut out = Bits::default();
    let mut held = 0;
    for k in 0..=sys.steps() {
        let t = k as f64 * dt;
        let g = &sys.topologies()[sys.schedule().mode_at_step(k)];
        let refs: Vec<_> = (0..n).map(|i| sys.plan().reference(i, t)).collect();
        let errors: Vec<_> = (0..n).map(|i| TrackingError { ep: p[i] - refs[i].p, ev: v[i] - refs[i].v }).collect();
        let mut u = vec![Vec3::zeros(); n];
        for i in 0..n {
            let obs = Observation {
                t,
                p: p[i],
                v: v[i],
                reference: refs[i],
                neighbours: g
                    .in_neighbours(i)
                    .iter()
                    .map(|&(j, a)| Message { from: j, weight: a, error: errors[j] })
                    .collect(),
                sensed: (0..n)
                    .filter(|&j| j != i && (p[i] - p[j]).norm() <= range)
                    .map(|j| Sensed { index: j, p: p[j], v: v[j] })
                    .collect(),
            };
            let cmd = ctrl.control(&mut agents[i], &obs);
            held += cmd.report.filter.active as usize;
            u[i] = cmd.u;
            out.0.push(bits(p[i], v[i], cmd.u, cmd.u_hat));
        }
        if k < sys.steps() {
            for i in 0..n {
                DoubleIntegrator::advance(&mut p[i], &mut v[i], u[i], dt);
            }
        }
    }
    (out, held)
}

fn same_as_system(text: &str, sensing_range_m: Option<f64>, duration_s: f64) {
    let sc = scenario(text, sensing_range_m, duration_s);
    assert_eq!(sc.simulation.record_every, 1, "every step is compared");
    let mut want = Bits::default();
    let summary = sc.build().unwrap().run(&mut want);
    let (got, held) = by_hand(&sc);
    assert_eq!(got.0.len(), want.0.len());
    // The filter must have had work to do, or the comparison says little about it.
    assert!(held > 100 && summary.qp.active_steps > 100, "{held} held agent-steps");
    let n = sc.agents.len();
    if let Some(k) = (0..want.0.len()).find(|&k| got.0[k] != want.0[k]) {
        panic!("step {} agent {}: by hand {:?}, System {:?}", k / n, k % n, got.0[k], want.0[k]);
    }
}

#[test]
fn paper_decentralized_by_hand_is_the_system_bit_for_bit() {
    same_as_system(include_str!("../../../scenarios/paper.toml"), None, 30.0);
}

/// With the deadlock rule on (its timers, pushes and proximity test live in each agent's
/// state) and a finite sensing range (each agent senses only the agents within it).
#[test]
fn paper_plus_with_a_sensing_range_by_hand_is_the_system_bit_for_bit() {
    same_as_system(include_str!("../../../scenarios/paper-plus.toml"), Some(6.0), 30.0);
}
