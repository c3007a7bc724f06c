//! The companion runtime: the guards ([`guards`], pure failsafe state machines) and the pure
//! control tick ([`tick`]) that `fly`, the wire-mode SITL and the fast SITL all call.

pub mod check;
pub mod guards;
pub mod mission;
pub mod pacer;
pub mod policy_goals;
pub mod run;
pub mod sched;
pub mod supervisor;
pub mod tick;
pub mod timing;
pub mod vision;
