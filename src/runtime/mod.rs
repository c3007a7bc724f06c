//! The companion runtime: the supervisor ([`supervisor`], the flight's phases and how it
//! ends), the mission ([`mission`], what is flown), the guards ([`guards`], pure failsafe
//! state machines) and the pure control tick ([`tick`]) that `fly`, the wire-mode SITL and
//! the fast SITL all call; the shell ([`run`]) is the I/O around them.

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
