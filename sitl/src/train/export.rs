//! What `osprey train` makes of a training run, apart from its terminal and files: the
//! command-line options turned into a [`TrainConfig`] and the command the spec records
//! ([`TrainOptions`]), and the trained actor as ONNX bytes with its [`PolicySpec`]
//! ([`export`]; the acceptance evaluation goes in with [`evaluation_spec`]).

use std::path::PathBuf;

use osprey::arm::PolicySpec;
use osprey::arm::observation::ObservationKind;
use osprey::arm::onnx::export_mlp;
use osprey::arm::spec::{
    ActionSpec, EvaluationSpec, FORMAT_VERSION, JointLimitsSpec, ObservationSpec, TensorSpec,
    TrainingSpec, sha256_hex,
};

use super::env::{ActionMode, TargetSampling};
use super::eval::EvalReport;
use super::trainer::{self, TrainConfig, Trained};

/// `osprey train`'s options as given (the CLI's flags, unparsed where the CLI takes text).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainOptions {
    pub episodes: usize,
    pub seed: u64,
    pub out: PathBuf,
    /// `paper`, `extended` or `extended-ik`.
    pub obs: String,
    /// `B1,B2`.
    pub beta: String,
    pub beta_setpoint: f64,
    /// `absolute` or `increment:R`.
    pub action: String,
    /// `joint` or `folded:P:MIN`.
    pub target_sampling: String,
    /// `return` or `final-error`.
    pub select: String,
    pub select_steps: usize,
    pub checkpoints: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum OptionError {
    #[error("--beta takes two numbers, e.g. -95,-50")]
    Beta(#[source] Option<std::num::ParseFloatError>),
    #[error("{0}")]
    Invalid(String),
}

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Actor(#[from] super::ddpg::DdpgError),
    #[error(transparent)]
    Onnx(#[from] osprey::arm::onnx::ExportError),
}

/// The ONNX names of the actor's input and output.
const INPUT: &str = "obs";
const OUTPUT: &str = "action";

impl TrainOptions {
    pub fn observation(&self) -> ObservationKind {
        match self.obs.as_str() {
            "extended" => ObservationKind::Extended,
            "extended-ik" => ObservationKind::ExtendedIk,
            _ => ObservationKind::Paper,
        }
    }

    /// β1, β2 of eq. (16).
    pub fn beta(&self) -> Result<[f64; 2], OptionError> {
        let beta: Vec<f64> = self
            .beta
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| OptionError::Beta(Some(e)))?;
        let [b1, b2] = beta[..] else {
            return Err(OptionError::Beta(None));
        };
        Ok([b1, b2])
    }

    /// The trainer's config for these options.
    pub fn config(&self) -> Result<TrainConfig, OptionError> {
        let bad = |flag: &str, value: &str, e: String| {
            OptionError::Invalid(format!("--{flag} {value}: {e}"))
        };
        let mut cfg = TrainConfig::new(self.episodes, self.seed);
        cfg.observation = self.observation();
        cfg.env.beta = self.beta()?;
        cfg.env.action = self
            .action
            .parse::<ActionMode>()
            .map_err(|e| bad("action", &self.action, e))?;
        cfg.env.beta_setpoint_per_rad = self.beta_setpoint;
        cfg.env.target_sampling = self
            .target_sampling
            .parse()
            .map_err(|e| bad("target-sampling", &self.target_sampling, e))?;
        cfg.checkpoint_dir = self.checkpoints.clone();
        cfg.select = self
            .select
            .parse()
            .map_err(|e| bad("select", &self.select, e))?;
        cfg.eval_steps = self.select_steps.max(1);
        Ok(cfg)
    }

    /// The command the spec records (what reproduces the model), for `cfg` of
    /// [`Self::config`].
    pub fn command(&self, cfg: &TrainConfig) -> String {
        let [b1, b2] = cfg.env.beta;
        let mut command = format!(
            "osprey train --episodes {} --seed {} --out {} --obs {} --beta {},{}",
            self.episodes,
            self.seed,
            self.out.display(),
            self.obs,
            b1,
            b2
        );
        if self.beta_setpoint != 0.0 {
            command.push_str(&format!(" --beta-setpoint {}", self.beta_setpoint));
        }
        if cfg.env.target_sampling != TargetSampling::Joint {
            command.push_str(&format!(
                " --target-sampling {}",
                cfg.env.target_sampling.name()
            ));
        }
        command.push_str(&format!(
            " --action {} --select {} --select-steps {}",
            cfg.env.action.name(),
            self.select,
            cfg.eval_steps
        ));
        command
    }
}

/// A trained actor ready to write: the ONNX bytes and their spec (no evaluation yet).
#[derive(Debug, Clone)]
pub struct Exported {
    pub onnx: Vec<u8>,
    pub spec: PolicySpec,
}

/// The trained actor as ONNX (a 7/… → 64 → 64 → 2 MLP) and the spec that lets the flight
/// runtime use it as training did: observation scaling, action mapping and period, joint
/// limits, and how it was made (`command`, seed, episodes, `train_wall_s`, git revision).
pub fn export(
    cfg: &TrainConfig,
    trained: &Trained,
    command: String,
    train_wall_s: f64,
) -> Result<Exported, ExportError> {
    let layers = trainer::actor_layers(&trained.agent)?;
    let onnx = export_mlp(INPUT, OUTPUT, &layers)?;
    let kind = cfg.observation;
    let limits = JointLimitsSpec {
        min_rad: [cfg.env.joint1_rad[0], cfg.env.joint2_rad[0]],
        max_rad: [cfg.env.joint1_rad[1], cfg.env.joint2_rad[1]],
    };
    let scaling = trainer::scaling(kind);
    let spec = PolicySpec {
        format_version: FORMAT_VERSION,
        input: TensorSpec {
            name: INPUT.into(),
            shape: vec![-1, kind.len() as i64],
        },
        output: TensorSpec {
            name: OUTPUT.into(),
            shape: vec![-1, 2],
        },
        observation: ObservationSpec {
            kind,
            offset: scaling.offset,
            scale: scaling.scale,
        },
        action: ActionSpec {
            mode: cfg.env.action,
            period_s: cfg.env.control_period_s,
            ..ActionSpec::spanning(&limits)
        },
        joint_limits: limits,
        training: TrainingSpec {
            command,
            seed: cfg.seed,
            episodes: cfg.episodes as u32,
            wall_s: train_wall_s,
            git_rev: osprey::GIT_REV.to_string(),
        },
        onnx_sha256: sha256_hex(&onnx),
        evaluation: None,
    };
    Ok(Exported { onnx, spec })
}

/// The figures of the acceptance evaluation the spec records.
pub fn evaluation_spec(r: &EvalReport) -> EvaluationSpec {
    EvaluationSpec {
        ee_err_median_m: r.ee_err_median_m,
        ee_err_p95_m: r.ee_err_p95_m,
        pitch_rms_rad: r.pitch_rms_rad,
        baseline_pitch_rms_rad: r.baseline_pitch_rms_rad,
        ratio: r.ratio,
        eval_seed: r.eval_seed,
        n_targets: r.n_targets as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts() -> TrainOptions {
        TrainOptions {
            episodes: 300,
            seed: 1,
            out: "models/arm_policy.onnx".into(),
            obs: "extended-ik".into(),
            beta: "-95,-50".into(),
            beta_setpoint: 0.0,
            action: "increment:0.2".into(),
            target_sampling: "joint".into(),
            select: "return".into(),
            select_steps: 200,
            checkpoints: None,
        }
    }

    #[test]
    fn the_defaults_record_the_shipped_models_command() {
        let o = opts();
        let cfg = o.config().unwrap();
        assert_eq!(cfg.observation, ObservationKind::ExtendedIk);
        assert_eq!(
            o.command(&cfg),
            "osprey train --episodes 300 --seed 1 --out models/arm_policy.onnx --obs extended-ik \
             --beta -95,-50 --action increment:0.2 --select return --select-steps 200"
        );
    }

    #[test]
    fn bad_options_are_named() {
        let o = TrainOptions {
            beta: "-95".into(),
            ..opts()
        };
        assert_eq!(
            o.config().unwrap_err().to_string(),
            "--beta takes two numbers, e.g. -95,-50"
        );
        let o = TrainOptions {
            action: "sideways".into(),
            ..opts()
        };
        assert!(
            o.config()
                .unwrap_err()
                .to_string()
                .starts_with("--action sideways: ")
        );
    }
}
