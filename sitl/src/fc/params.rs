//! The parameter protocol as each firmware speaks it
//! (<https://mavlink.io/en/services/parameter.html>).
//!
//! PX4 sets MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE: an INT32 parameter's bytes are put
//! in the float field unchanged. ArduPilot sets PARAM_ENCODE_C_CAST: the integer is converted
//! to a float. A companion that decodes with the wrong rule reads GUID_OPTIONS = 8 as
//! 1.1e-44, or COM_OBL_RC_ACT = 4 as 5.6e-45.

use ::mavlink::dialects::ardupilotmega::MavParamType;

use super::Personality;

#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub name: String,
    pub value: f64,
    pub ty: MavParamType,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    personality: Personality,
    list: Vec<Param>,
}

impl Params {
    /// The parameters the emulator knows, with the firmware defaults.
    pub fn defaults(personality: Personality) -> Self {
        use MavParamType::{
            MAV_PARAM_TYPE_INT8 as I8, MAV_PARAM_TYPE_INT16 as I16, MAV_PARAM_TYPE_INT32 as I32,
            MAV_PARAM_TYPE_REAL32 as F,
        };
        let p = |name: &str, value: f64, ty| Param {
            name: name.into(),
            value,
            ty,
        };
        let list = match personality {
            Personality::Px4 => vec![
                p("COM_OF_LOSS_T", 1.0, F),
                // Auto-disarm this long after the land detector says landed, s.
                p("COM_DISARM_LAND", 2.0, F),
                // Offboard-loss action, PX4's default 0 = Position (`fc::px4_failsafe`):
                // 1 = Altitude, 2 = Stabilized, 3 = Return, 4 = Land, 5 = Hold, 7 = Disarm.
                p("COM_OBL_RC_ACT", 0.0, I32),
                p("EKF2_EV_CTRL", 15.0, I32),
                p("EKF2_HGT_REF", 3.0, I32),
                p("EKF2_EV_DELAY", 0.0, F),
                // The position controller's gains, as AUTO.LAND's horizontal hold uses them.
                p("MPC_XY_P", 0.95, F),
                p("MPC_XY_VEL_P_ACC", 1.8, F),
                p("MPC_TILTMAX_LND", 12.0, F),
                // The tilt limit of the offboard-loss failsafe's velocity hold.
                p("MPC_TILTMAX_AIR", 45.0, F),
            ],
            Personality::Ardupilot => vec![
                p("GUID_OPTIONS", 0.0, I32),
                p("GUID_TIMEOUT", 3.0, F),
                // ArduPilot's defaults: off, 5 s, GCS system 255 (the vehicle file,
                // `hw/ardupilot.parm`, turns it on for the companion).
                p("FS_GCS_ENABLE", 0.0, I8),
                p("FS_GCS_TIMEOUT", 5.0, F),
                p("MAV_GCS_SYSID", 255.0, I16),
                p("VISO_TYPE", 1.0, I8),
                p("EK3_SRC1_POSXY", 6.0, I8),
                p("EK3_SRC1_POSZ", 6.0, I8),
                p("EK3_SRC1_YAW", 6.0, I8),
                p("PSC_POSXY_P", 1.0, F),
                p("PSC_VELXY_P", 2.0, F),
                // Angle boost on GUIDED_NOGPS thrust: ArduPilot's default on.
                p("ATC_ANGLE_BOOST", 1.0, I8),
            ],
        };
        Self { personality, list }
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn get(&self, name: &str) -> Option<f64> {
        self.list.iter().find(|p| p.name == name).map(|p| p.value)
    }

    pub fn by_index(&self, i: usize) -> Option<&Param> {
        self.list.get(i)
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.list.iter().position(|p| p.name == name)
    }

    /// Set an existing parameter; `false` if the name is unknown.
    pub fn set(&mut self, name: &str, value: f64) -> bool {
        match self.list.iter_mut().find(|p| p.name == name) {
            Some(p) => {
                p.value = value;
                true
            }
            None => false,
        }
    }

    /// The value as this firmware puts it in PARAM_VALUE.param_value.
    pub fn wire_value(&self, p: &Param) -> f32 {
        let int = !matches!(p.ty, MavParamType::MAV_PARAM_TYPE_REAL32);
        match (self.personality, int) {
            (Personality::Px4, true) => f32::from_bits(p.value as i32 as u32),
            _ => p.value as f32,
        }
    }

    /// PARAM_SET.param_value back to a number, by the same rule.
    pub fn from_wire(&self, ty: MavParamType, v: f32) -> f64 {
        let int = !matches!(ty, MavParamType::MAV_PARAM_TYPE_REAL32);
        match (self.personality, int) {
            (Personality::Px4, true) => f64::from(v.to_bits() as i32),
            _ => f64::from(v),
        }
    }
}
