//! PX4's offboard-loss fallback, as the emulated PX4 applies it.
//!
//! PX4 main (`commander/failsafe/failsafe.cpp`): when the offboard signal has been lost for
//! `COM_OF_LOSS_T` in OFFBOARD, `checkModeFallback` picks the mode of `COM_OBL_RC_ACT`
//! (`fromOffboardLossActParam`; default 0 = Position, and any unknown value is Position
//! too). The fallback cannot be deferred (no `COM_FAIL_ACT_T` Hold first: PX4 SITL switched
//! within 12 ms) and clears when its condition clears: once setpoints arrive again, PX4
//! is back in OFFBOARD by itself.
//!
//! Position and Altitude need manual control. Without a remote (PX4 SITL, and Osprey's
//! SITL world) their flight task cannot run ("Matching flight task was not able to run"),
//! and the position controller flies its failsafe setpoint instead
//! (`MulticopterPositionControl::generateFailsafeSetpoint`): zero horizontal velocity while
//! the velocity estimate is valid (level otherwise), descent at `MPC_LAND_SPEED`.
//!
//! Measured in PX4 SITL (hover at 0.65 m, MAVLink link silent 3 s, `firmware_failsafes`
//! ULog): offboard lost 1.05 s into the silence, nav state POSCTL, descended at 0.7 m/s,
//! touched down, and 0.01 s after the setpoints returned it was in OFFBOARD again and the
//! companion's setpoints flew it back up. The companion heard none of it.

/// PX4 main modes (px4_custom_mode.h), as custom_mode = main << 16 | sub << 24.
pub const ALTCTL: u32 = 2 << 16;
pub const POSCTL: u32 = 3 << 16;
pub const AUTO_LAND: u32 = (4 << 16) | (6 << 24);

/// What PX4 does when the offboard signal is lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OffboardLossAction {
    /// Switch to this mode (custom mode) until the signal returns.
    Mode { custom: u32, name: &'static str },
    /// `COM_OBL_RC_ACT` 7: disarm, in the air too.
    Disarm,
}

/// `fromOffboardLossActParam` for the values the emulator models: 0 (and anything PX4 does
/// not know) Position, 1 Altitude, 4 Land, 7 Disarm. Stabilized (2), Return (3), Hold (5)
/// and Terminate (6) were not measured: Return and Hold cannot run under mocap alone (they
/// need a global position) and PX4 falls back further; the emulator lands for them, which
/// the docs table says.
pub fn offboard_loss_action(com_obl_rc_act: f64) -> OffboardLossAction {
    use OffboardLossAction::{Disarm, Mode};
    let v = com_obl_rc_act.round();
    if v == 1.0 {
        Mode {
            custom: ALTCTL,
            name: "Altitude",
        }
    } else if v == 7.0 {
        Disarm
    } else if (2.0..=6.0).contains(&v) {
        Mode {
            custom: AUTO_LAND,
            name: "Land",
        }
    } else {
        Mode {
            custom: POSCTL,
            name: "Position",
        }
    }
}

/// The modes whose flight task needs sticks: without a remote PX4 flies the failsafe
/// setpoint in them.
pub fn needs_manual_control(custom: u32) -> bool {
    matches!(custom >> 16, 1 | 2 | 3 | 5 | 7) && custom >> 24 == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn com_obl_rc_act_maps_as_px4_main_and_unknown_values_are_position() {
        let m = |v| offboard_loss_action(v);
        assert_eq!(
            m(0.0),
            OffboardLossAction::Mode {
                custom: POSCTL,
                name: "Position"
            }
        );
        assert_eq!(
            m(1.0),
            OffboardLossAction::Mode {
                custom: ALTCTL,
                name: "Altitude"
            }
        );
        assert_eq!(
            m(4.0),
            OffboardLossAction::Mode {
                custom: AUTO_LAND,
                name: "Land"
            }
        );
        assert_eq!(m(7.0), OffboardLossAction::Disarm);
        assert_eq!(m(42.0), m(0.0));
        assert_eq!(m(-1.0), m(0.0));
        assert_eq!(m(f64::NAN), m(0.0));
    }

    #[test]
    fn manual_modes_need_sticks_and_auto_and_offboard_do_not() {
        assert!(needs_manual_control(POSCTL));
        assert!(needs_manual_control(ALTCTL));
        assert!(needs_manual_control(7 << 16));
        assert!(!needs_manual_control(6 << 16));
        assert!(!needs_manual_control(AUTO_LAND));
        assert!(!needs_manual_control((4 << 16) | (3 << 24)));
    }
}
