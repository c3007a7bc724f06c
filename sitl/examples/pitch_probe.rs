//! Why the shipped arm policy takes bounded joint-rate actions: the pitch disturbance of a
//! scripted reach on the acceptance evaluation's targets (noise off, the servo model, 25 s
//! episodes) when the IK solution is approached at a capped joint rate. `inf` is the IK
//! baseline of `osprey train --eval` (the goal sent at once; the servo profile then moves at
//! its own 2 rad/s). Run: `cargo run --release -p osprey-sitl --example pitch_probe -- 30`
//! (30 targets).
use osprey_sitl::train::env::{ArmEnv, EnvConfig, ik_setpoint};
use osprey_sitl::train::eval::{self, EvalConfig};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let base = EnvConfig::default();
    let mut cfg = EvalConfig::acceptance(&base);
    cfg.n_targets = n;
    let env_cfg = ArmEnv::noise_free(&cfg.env);
    for rate in [f64::INFINITY, 2.0, 1.0, 0.5, 0.3, 0.2] {
        let mut env = ArmEnv::new(env_cfg.clone(), cfg.seed).unwrap();
        let ts = eval::targets(&cfg, &env);
        let (mut sq, mut ns, mut mx) = (0.0, 0u64, 0.0f64);
        let mut errs = vec![];
        let mut late_sq = 0.0;
        let mut late_n = 0u64;
        for t in ts {
            let obs = env.reset_to(t).unwrap();
            let goal = ik_setpoint(env.config(), &env.geometry(), t, obs.eta_rad).unwrap();
            let mut sp = obs.eta_rad;
            let mut e = 0.0;
            for k in 0..cfg.episode_steps {
                let d = rate * env.config().control_period_s;
                for j in 0..2 {
                    sp[j] += (goal[j] - sp[j]).clamp(-d, d);
                }
                let s = env.step_setpoint(sp);
                sq += s.truth.pitch_sq_sum;
                ns += s.truth.samples;
                mx = mx.max(s.truth.max_abs_pitch_rad);
                if k > 300 {
                    late_sq += s.truth.pitch_sq_sum;
                    late_n += s.truth.samples;
                }
                e = s.truth.ee_err_m;
            }
            errs.push(e);
        }
        errs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!(
            "rate {rate:>5}: pitch rms {:.3} mrad max {:.2} mrad, late(>15s) rms {:.3} mrad, ee med {:.2} cm max {:.2} cm",
            1e3 * (sq / ns as f64).sqrt(),
            1e3 * mx,
            1e3 * (late_sq / late_n as f64).sqrt(),
            100.0 * errs[errs.len() / 2],
            100.0 * errs[errs.len() - 1]
        );
    }
}
