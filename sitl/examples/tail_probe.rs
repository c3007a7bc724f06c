//! Per-target figures of a policy on the acceptance evaluation's targets (the same seed,
//! noise off, 500 steps): prints every target the policy ends more than 2 cm from, with the
//! IK solution, where the joints ended, and the error after 10 s and at the end — to see
//! where a policy's p95 comes from. Run:
//! `cargo run --release -p osprey-sitl --example tail_probe -- models/arm_policy.onnx`.
use osprey::arm::ArmPolicy;
use osprey_sitl::train::env::{ArmEnv, EnvConfig, ik_setpoint};
use osprey_sitl::train::eval::{self, EvalConfig};
fn main() {
    let onnx = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let mut p = ArmPolicy::load(&onnx, &onnx.with_extension("json")).unwrap();
    let spec = p.spec().clone();
    let base = EnvConfig {
        action: spec.action.mode,
        control_period_s: spec.action.period_s,
        ..EnvConfig::default()
    };
    let cfg = EvalConfig::acceptance(&base);
    let mut env = ArmEnv::new(ArmEnv::noise_free(&cfg.env), cfg.seed).unwrap();
    let ts = eval::targets(&cfg, &env);
    let kind = spec.observation.kind;
    for (i, t) in ts.iter().enumerate() {
        let mut obs = env.reset_to(*t).unwrap();
        let ik = ik_setpoint(env.config(), &env.geometry(), *t, obs.eta_rad);
        let mut e = 0.0;
        let mut e10 = 0.0;
        for k in 0..cfg.episode_steps {
            let o = obs.vector(kind, &env.geometry()).unwrap();
            let a = p.action(&o).unwrap();
            let s = env.step([f64::from(a[0]), f64::from(a[1])]);
            e = s.truth.ee_err_m;
            if k == 200 {
                e10 = e;
            }
            obs = s.obs;
        }
        let q = env.joint_angles_rad();
        if e > 0.02 {
            println!(
                "#{i} target ({:.3},{:.3}) ik {:?} end q ({:.2},{:.2}) err10s {:.3} err {:.3}",
                t[0],
                t[1],
                ik.map(|q| [
                    (q[0] * 100.0).round() / 100.0,
                    (q[1] * 100.0).round() / 100.0
                ]),
                q[0],
                q[1],
                e10,
                e
            );
        }
    }
}
