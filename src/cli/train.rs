//! `osprey train [--episodes N] [--seed S] [--out models/arm_policy.onnx]
//! [--obs paper|extended|extended-ik] [--beta B1,B2] [--action absolute|increment:R]
//! [--target-sampling joint|folded:P:MIN]`: train the DDPG arm policy in the
//! simulator (`osprey_sitl::train`, needs `--features train`), export the actor to ONNX and
//! write its spec (`arm_policy.json`: training command, seed, git revision, sha256,
//! evaluation figures).
//!
//! `osprey train --eval models/arm_policy.onnx [--json]`: evaluate a model through ONNX
//! Runtime (works without the `train` feature) on 100 random reachable targets from a fixed,
//! printed seed, beside the IK baseline (`osprey_sitl::train::eval`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use osprey::arm::ArmPolicy;

use osprey_sitl::train::env::EnvConfig;
use osprey_sitl::train::eval::{self, Command, EvalConfig, EvalReport};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Episodes of 500 steps (the paper trains 1000).
    #[arg(long, default_value_t = 300)]
    pub episodes: usize,
    /// Seed of everything random in training (targets, noise, weights, replay sampling).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where to write the ONNX model (the spec goes beside it as .json).
    #[arg(long, default_value = "models/arm_policy.onnx")]
    pub out: PathBuf,
    /// Observation: the paper's ξ, the extended vector (ξ + joint angles and rates, pitch
    /// rate), or `extended-ik` (extended + the joint error to the nearest IK solution; the
    /// shipped default: the only one to meet every acceptance figure, docs/src/training.md).
    #[arg(long, default_value = "extended-ik", value_parser = ["paper", "extended", "extended-ik"])]
    pub obs: String,
    /// Reward gains β1,β2 of eq. (16) (the paper's -95,-50).
    #[arg(long, default_value = "-95,-50", allow_hyphen_values = true)]
    pub beta: String,
    /// Not in the paper: reward per radian of set-point change per step (≤ 0; 0 = eq. 16).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub beta_setpoint: f64,
    /// How an action becomes joint set-points: `absolute` (the paper: the set-points
    /// themselves, spanning the joint limits) or `increment:R` (a step of at most R rad/s ·
    /// the 50 ms period from the previous set-point; the shipped default: docs/src/training.md).
    #[arg(long, default_value = "increment:0.2")]
    pub action: String,
    /// How training draws targets: `joint` (joint angles uniform in the limits) or
    /// `folded:P:MIN` (a share P with the elbow folded by at least MIN rad). The evaluation
    /// always draws joint-uniform targets from its fixed seed.
    #[arg(long, default_value = "joint")]
    pub target_sampling: String,
    /// Which periodic evaluation's actor to export: `return` (highest mean eq.-16 return) or
    /// `final-error` (lowest mean final end-effector error).
    #[arg(long, default_value = "return")]
    pub select: String,
    /// Steps of each periodic evaluation's episodes (20 targets from a training-only seed).
    #[arg(long, default_value_t = 200)]
    pub select_steps: usize,
    /// Evaluate this model (ONNX Runtime) instead of training.
    #[arg(long)]
    pub eval: Option<PathBuf>,
    /// With --eval: print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// With --eval: number of targets (the acceptance uses 100).
    #[arg(long, default_value_t = eval::EVAL_TARGETS)]
    pub targets: usize,
    /// With --eval: steps per episode (default: the environment's 500).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Write checkpoints (actor, critic, targets; safetensors) into this directory.
    #[arg(long)]
    pub checkpoints: Option<PathBuf>,
}

/// The spec path for a model path (`x.onnx` → `x.json`).
pub fn spec_path(onnx: &Path) -> PathBuf {
    onnx.with_extension("json")
}

pub fn run(args: TrainArgs) -> anyhow::Result<ExitCode> {
    if let Some(model) = &args.eval {
        return run_eval(model, &args);
    }
    train(&args)
}

fn print_report(r: &EvalReport, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!(
            "eval seed {} · {} targets · {} steps each (noise off)",
            r.eval_seed, r.n_targets, r.episode_steps
        );
        println!(
            "ee error: median {:.4} m, p95 {:.4} m, max {:.4} m",
            r.ee_err_median_m, r.ee_err_p95_m, r.ee_err_max_m
        );
        println!(
            "pitch RMS: policy {:.5} rad, IK baseline {:.5} rad, ratio {:.2}",
            r.pitch_rms_rad, r.baseline_pitch_rms_rad, r.ratio
        );
        println!("mean return {:.1}, crashed {}", r.mean_return, r.crashed);
    }
    Ok(())
}

fn run_eval(model: &Path, args: &TrainArgs) -> anyhow::Result<ExitCode> {
    let report = evaluate_model(model, args.targets, args.steps)?;
    if !args.json {
        eprintln!(
            "evaluating {} (eval seed {})",
            model.display(),
            report.eval_seed
        );
    }
    print_report(&report, args.json)?;
    Ok(ExitCode::SUCCESS)
}

/// Evaluate an ONNX model with its spec, through ONNX Runtime.
pub fn evaluate_model(
    model: &Path,
    targets: usize,
    steps: Option<usize>,
) -> anyhow::Result<EvalReport> {
    let json = spec_path(model);
    let mut policy = ArmPolicy::load(model, &json)
        .with_context(|| format!("loading the policy {}", model.display()))?;
    let spec = policy.spec().clone();
    // The environment the model was trained in: its joint limits, action mapping and period.
    let env = EnvConfig {
        joint1_rad: [spec.joint_limits.min_rad[0], spec.joint_limits.max_rad[0]],
        joint2_rad: [spec.joint_limits.min_rad[1], spec.joint_limits.max_rad[1]],
        action: spec.action.mode,
        control_period_s: spec.action.period_s,
        ..EnvConfig::default()
    };
    let mut cfg = EvalConfig {
        n_targets: targets,
        ..EvalConfig::acceptance(&env)
    };
    if let Some(n) = steps {
        cfg.episode_steps = n.max(1);
    }
    let kind = spec.observation.kind;
    // The raw action: the environment maps it with the spec's mode (the same formula as
    // `PolicySpec::setpoint_rad`, which the flight runtime uses, tested in both crates).
    eval::evaluate(&cfg, kind, |o: &osprey::arm::Observation| {
        policy
            .action(o)
            .map(|a| Command::Action([f64::from(a[0]), f64::from(a[1])]))
    })
    .map_err(|e| anyhow::anyhow!("{e}"))
}

#[cfg(not(feature = "train"))]
fn train(_args: &TrainArgs) -> anyhow::Result<ExitCode> {
    eprintln!(
        "error: this osprey was built without the trainer; rebuild with `--features train`:\n  \
         cargo run --release --features train -- train ..."
    );
    Ok(ExitCode::from(super::EXIT_USAGE))
}

#[cfg(feature = "train")]
fn train(args: &TrainArgs) -> anyhow::Result<ExitCode> {
    use osprey_sitl::train::export::{self, TrainOptions};
    use osprey_sitl::train::trainer;
    use std::time::Instant;

    let wall = Instant::now();
    let opts = TrainOptions {
        episodes: args.episodes,
        seed: args.seed,
        out: args.out.clone(),
        obs: args.obs.clone(),
        beta: args.beta.clone(),
        beta_setpoint: args.beta_setpoint,
        action: args.action.clone(),
        target_sampling: args.target_sampling.clone(),
        select: args.select.clone(),
        select_steps: args.select_steps,
        checkpoints: args.checkpoints.clone(),
    };
    let cfg = opts.config()?;
    let command = opts.command(&cfg);
    eprintln!("{command}");
    let bar = indicatif::ProgressBar::new(args.episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} ep · {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut last_eval = String::from("eval –");
    let trained = trainer::train(&cfg, |p| {
        if let Some((ret, err)) = p.eval {
            last_eval = format!("eval return {ret:.0}, ee median {:.1} cm", err * 100.0);
            let line = format!(
                "episode {:>5}: {last_eval}, critic loss {:.3}",
                p.episode, p.critic_loss
            );
            // Not a terminal (a log file, CI): the bar is hidden, print the line plainly.
            if bar.is_hidden() {
                eprintln!("{line}");
            } else {
                bar.println(line);
            }
        }
        bar.set_message(format!(
            "return {:.0} · final ee {:.1} cm · {last_eval}",
            p.episode_return,
            p.final_ee_err_m * 100.0
        ));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let train_wall_s = wall.elapsed().as_secs_f64();
    eprintln!(
        "trained {} episodes ({} env steps, {} updates) in {:.0} s; best eval at episode {}",
        args.episodes, trained.env_steps, trained.agent.updates, train_wall_s, trained.best_episode
    );

    let export::Exported { onnx, mut spec } =
        export::export(&cfg, &trained, command, train_wall_s)?;
    if let Some(dir) = args.out.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    std::fs::write(&args.out, &onnx).with_context(|| format!("writing {}", args.out.display()))?;
    let json = spec_path(&args.out);
    std::fs::write(&json, spec.to_json())?;
    // The acceptance evaluation, on the exported model through ONNX Runtime.
    let r = evaluate_model(&args.out, eval::EVAL_TARGETS, None)?;
    spec.evaluation = Some(export::evaluation_spec(&r));
    std::fs::write(&json, spec.to_json())?;
    print_report(&r, false)?;
    eprintln!(
        "wrote {} and {} ({:.0} s wall in all)",
        args.out.display(),
        json.display(),
        wall.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
