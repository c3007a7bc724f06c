//! Training the arm policy (paper Sec. III-A): the environment ([`env`]) and its targets
//! ([`targets`]), the evaluation shared by `osprey train` and `osprey train --eval`
//! ([`eval`]), and — with the `train` feature, which brings in candle — the DDPG trainer
//! ([`ddpg`], [`trainer`]) and what `osprey train` exports of it (`export`: options → config,
//! the ONNX actor and its spec).

#[cfg(feature = "train")]
pub mod ddpg;
pub mod env;
pub mod eval;
#[cfg(feature = "train")]
pub mod export;
pub mod targets;
#[cfg(feature = "train")]
pub mod trainer;
