//! The training loop: DDPG ([`super::ddpg`]) on the environment ([`super::env`]), with a
//! periodic greedy evaluation ([`super::eval`], fewer targets than the acceptance's), the
//! best actor so far kept (by mean eq.-16 return of that evaluation) and checkpoints.

use std::path::PathBuf;

use osprey::arm::observation::ObservationKind;
use osprey::arm::onnx::{Activation, Dense};

use super::ddpg::{Agent, DdpgConfig, DdpgError, Scaling, Transition};
use super::env::{ArmEnv, EnvConfig, EnvError};
use super::eval::{self, EvalConfig, EvalError};

/// Which periodic evaluation's actor is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// The highest mean eq.-16 return (dominated by how fast the reach closes the distance).
    Return,
    /// The lowest mean final end-effector error (a miss of one target counts in full, so
    /// the actor that reaches *every* target is kept; ties broken by return).
    FinalError,
}

impl std::str::FromStr for Selection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "return" => Ok(Selection::Return),
            "final-error" => Ok(Selection::FinalError),
            _ => Err(format!("unknown selection `{s}` (return, final-error)")),
        }
    }
}

/// Everything a training run needs (recorded in the model's JSON).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainConfig {
    pub episodes: usize,
    pub seed: u64,
    pub observation: ObservationKind,
    pub env: EnvConfig,
    pub ddpg: DdpgConfig,
    /// Evaluate every this many episodes (0 = only at the end).
    pub eval_every: usize,
    pub eval_targets: usize,
    pub eval_steps: usize,
    pub select: Selection,
    /// Directory for checkpoints (none = no checkpoints).
    #[serde(skip)]
    pub checkpoint_dir: Option<PathBuf>,
}

impl TrainConfig {
    pub fn new(episodes: usize, seed: u64) -> Self {
        Self {
            episodes,
            seed,
            observation: ObservationKind::Paper,
            env: EnvConfig::default(),
            ddpg: DdpgConfig::default(),
            eval_every: 25,
            eval_targets: 20,
            eval_steps: 200,
            select: Selection::Return,
            checkpoint_dir: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Ddpg(#[from] DdpgError),
    #[error("evaluation: {0}")]
    Eval(String),
    #[error("observation: {0}")]
    Observation(String),
}

impl From<EvalError<String>> for TrainError {
    fn from(e: EvalError<String>) -> Self {
        TrainError::Eval(e.to_string())
    }
}

/// Progress reported after every episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub episode: usize,
    pub episodes: usize,
    pub episode_return: f64,
    pub final_ee_err_m: f64,
    pub critic_loss: f64,
    pub noise: f64,
    /// Set after an evaluation: its mean return and median end-effector error.
    pub eval: Option<(f64, f64)>,
}

/// A finished run: the agent (its actor replaced by the best one evaluated) and history.
pub struct Trained {
    pub agent: Agent,
    pub best_episode: usize,
    pub best_eval_return: f64,
    pub evals: Vec<(usize, f64, f64)>,
    pub env_steps: u64,
}

/// The observation normalisation: fixed from the physical ranges (so a model's spec does not
/// depend on what one run happened to see). Offsets centre the hanging arm's workspace.
pub fn scaling(kind: ObservationKind) -> Scaling {
    // θ, x1, z1, xe, ze, xed, zed, η1, η2, η̇1, η̇2, θ̇, Δη1,ik, Δη2,ik
    let offset = [
        0.0, 0.0, -0.08, 0.0, -0.12, 0.0, -0.12, 4.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ];
    // θ at 0.1 rad, not its typical 0.01: with θ scaled to unit size the first paper-config
    // run (400 episodes) learned a set-point that chased the pitch it caused (policy pitch RMS
    // 6× the IK baseline's); a weaker pitch input keeps that loop's gain down.
    // The IK joint error at 0.5 rad: the last centimetres of a reach are a few hundredths
    // of a radian of it, and the actor has to resolve them.
    let scale = [
        0.1, 0.135, 0.07, 0.24, 0.12, 0.24, 0.12, 1.55, 2.6, 2.0, 2.0, 0.2, 0.5, 0.5,
    ];
    let n = kind.len();
    Scaling {
        offset: offset[..n].to_vec(),
        scale: scale[..n].to_vec(),
    }
}

/// The best actor so far: episode, (score, tie-break) — higher is better — and its weights.
type Best = (usize, (f64, f64), Vec<Vec<f32>>);

/// Train; `progress` is called after every episode.
pub fn train(
    cfg: &TrainConfig,
    mut progress: impl FnMut(&Progress),
) -> Result<Trained, TrainError> {
    let kind = cfg.observation;
    let mut env = ArmEnv::new(cfg.env.clone(), cfg.seed)?;
    let geom = env.geometry();
    let mut agent = Agent::new(cfg.ddpg.clone(), scaling(kind), cfg.seed)?;
    let eval_cfg = EvalConfig {
        env: cfg.env.clone(),
        seed: cfg.seed ^ 0x6576_616c,
        n_targets: cfg.eval_targets,
        episode_steps: cfg.eval_steps,
    };
    let obs_vec = |o: &super::env::ArmObservation| -> Result<Vec<f32>, TrainError> {
        o.vector(kind, &geom)
            .map(|v| v.as_slice().to_vec())
            .map_err(|e| TrainError::Observation(e.to_string()))
    };
    // (episode, selection score — higher is better — and the actor's weights)
    let mut best: Option<Best> = None;
    let mut evals = Vec::new();
    let mut env_steps = 0u64;
    let mut amplitude = 1.0f64;
    for ep in 1..=cfg.episodes {
        let mut obs = obs_vec(&env.reset()?)?;
        agent.noise.reset();
        agent.noise.set_amplitude(amplitude);
        let mut ret = 0.0;
        let mut last_loss = f64::NAN;
        let mut final_err;
        loop {
            let a = agent.explore(&obs)?;
            let s = env.step([f64::from(a[0]), f64::from(a[1])]);
            env_steps += 1;
            let next = obs_vec(&s.obs)?;
            agent.remember(&Transition {
                obs: obs.clone(),
                action: a,
                reward: s.reward as f32,
                next_obs: next.clone(),
                terminal: s.terminal,
            })?;
            if let Some(u) = agent.update()? {
                last_loss = u.critic_loss;
            }
            ret += s.reward;
            final_err = s.truth.ee_err_m;
            obs = next;
            if s.done {
                break;
            }
        }
        amplitude = (amplitude * cfg.ddpg.noise_decay).max(cfg.ddpg.noise_min);
        let mut eval_out = None;
        let due = cfg.eval_every > 0 && ep % cfg.eval_every == 0;
        if due || ep == cfg.episodes {
            let figs =
                eval::policy_episodes(&eval_cfg, kind, &mut |o: &osprey::arm::Observation| {
                    let a = agent.act(o.as_slice()).map_err(|e| e.to_string())?;
                    Ok::<_, String>(eval::Command::Action([f64::from(a[0]), f64::from(a[1])]))
                })?;
            let r = eval::report(&eval_cfg, &figs, &figs);
            evals.push((ep, r.mean_return, r.ee_err_median_m));
            eval_out = Some((r.mean_return, r.ee_err_median_m));
            let mean_final_err =
                figs.iter().map(|f| f.ee_err_m).sum::<f64>() / figs.len().max(1) as f64;
            let score = match cfg.select {
                Selection::Return => (r.mean_return, 0.0),
                Selection::FinalError => (-mean_final_err, r.mean_return),
            };
            if best
                .as_ref()
                .is_none_or(|(_, b, _)| score.partial_cmp(b) == Some(std::cmp::Ordering::Greater))
            {
                let w = agent
                    .actor
                    .layers
                    .iter()
                    .flat_map(|l| {
                        let (w, b) = l.to_vecs().unwrap_or_default();
                        [w, b]
                    })
                    .collect();
                best = Some((ep, score, w));
            }
            if let Some(dir) = &cfg.checkpoint_dir {
                std::fs::create_dir_all(dir).map_err(|e| TrainError::Eval(e.to_string()))?;
                agent.save_checkpoint(&dir.join(format!("ep{ep:05}.safetensors")))?;
            }
        }
        progress(&Progress {
            episode: ep,
            episodes: cfg.episodes,
            episode_return: ret,
            final_ee_err_m: final_err,
            critic_loss: last_loss,
            noise: amplitude,
            eval: eval_out,
        });
    }
    let (best_episode, best_eval_return) = match best {
        Some((ep, r, w)) => {
            for (k, l) in agent.actor.layers.iter().enumerate() {
                let wt = candle_core::Tensor::from_vec(
                    w[2 * k].clone(),
                    l.w.as_tensor().dims(),
                    &candle_core::Device::Cpu,
                )
                .map_err(DdpgError::from)?;
                let bt = candle_core::Tensor::from_vec(
                    w[2 * k + 1].clone(),
                    l.b.as_tensor().dims(),
                    &candle_core::Device::Cpu,
                )
                .map_err(DdpgError::from)?;
                l.w.set(&wt).map_err(DdpgError::from)?;
                l.b.set(&bt).map_err(DdpgError::from)?;
            }
            (
                ep,
                if cfg.select == Selection::Return {
                    r.0
                } else {
                    r.1
                },
            )
        }
        None => (cfg.episodes, f64::NAN),
    };
    Ok(Trained {
        agent,
        best_episode,
        best_eval_return,
        evals,
        env_steps,
    })
}

/// The actor as the ONNX exporter takes it (on the normalised observation, as trained).
pub fn actor_layers(agent: &Agent) -> Result<Vec<(Dense, Activation)>, DdpgError> {
    let n = agent.actor.layers.len();
    let mut out = Vec::with_capacity(n);
    for (k, l) in agent.actor.layers.iter().enumerate() {
        let (weight, bias) = l.to_vecs()?;
        out.push((
            Dense {
                n_in: l.n_in(),
                n_out: l.n_out(),
                weight,
                bias,
            },
            if k + 1 < n {
                Activation::Relu
            } else {
                Activation::Tanh
            },
        ));
    }
    Ok(out)
}
