//! The vehicle the emulated flight controller flies, behind a small trait so that the
//! coupled plant ([`super::plant_vehicle::PlantVehicle`]: `sitl/src/plant` flown through the
//! inner loop of `sitl/src/inner`) and the protocol tests' stand-in share the protocol side.

use nalgebra::{UnitQuaternion, Vector3};

/// How the autopilot reads SET_ATTITUDE_TARGET.thrust.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ThrustCommand {
    /// PX4, or ArduPilot with GUID_OPTIONS bit 3: collective thrust, 0..1 of maximum.
    Normalised(f64),
    /// ArduPilot without GUID_OPTIONS bit 3: 0.5 = hold altitude, 0 = full descent rate,
    /// 1 = full climb rate (WPNAV/PILOT speed limits).
    ClimbRate(f64),
    /// Failsafe descent at the firmware's land speed.
    Descend,
    /// Motors at idle (disarmed).
    Idle,
    /// Motor speeds straight from a real autopilot's mixer (rad/s, in the plant's rotor
    /// order): the firmware runs its own attitude loop and allocation; the emulated inner
    /// loop is bypassed.
    Motors([f64; 4]),
}

/// What the flight controller's inner loop is asked to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleCommand {
    /// Desired attitude, body FRD → NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    pub thrust: ThrustCommand,
}

/// What the flight controller needs from the vehicle: advance under a command, and report
/// the attitude its IMU/AHRS would report. (Position comes from the vision input through the
/// emulated EKF, as on the real vehicle under mocap.) `Any` so that the owner of a
/// [`super::FlightController`] can reach its concrete vehicle (the plant's truth).
pub trait Vehicle: Send + std::any::Any {
    fn step(&mut self, cmd: &VehicleCommand, dt_s: f64);
    /// Attitude, body FRD → NED.
    fn attitude_ned_frd(&self) -> UnitQuaternion<f64>;
    /// Body angular rate, FRD, rad/s.
    fn rates_frd_rad_s(&self) -> Vector3<f64>;
    /// Rotor speeds, rad/s, in the vehicle's rotor order (PX4's `actuator_outputs` in the
    /// emulator's ULog); `None` for a vehicle without rotors.
    fn rotor_speeds_rad_s(&self) -> Option<Vec<f64>> {
        None
    }
    /// The rotors' top speed, rad/s (ArduPilot's `RCOU` PWM in the emulator's DataFlash log
    /// is scaled by it); `None` for a vehicle without rotors.
    fn rotor_speed_max_rad_s(&self) -> Option<f64> {
        None
    }
    /// The land detector: on the ground and settled (the autopilot disarms in its landing
    /// mode when this holds).
    fn landed(&self) -> bool {
        false
    }
    /// The land detector says flying: a disarm command is refused unless forced, as both
    /// firmwares refuse it. A vehicle without a land detector never says so.
    fn flying(&self) -> bool {
        false
    }
    /// Called when the autopilot arms (reset integrators, estimates).
    fn on_arm(&mut self) {}
}

/// A kinematic stand-in for protocol tests: the attitude *is* the last command (perfect,
/// instantaneous tracking) and the rates are the finite difference of that. It has no
/// dynamics, mass, thrust or arm: it does not fly anything, and nothing learnt from it says
/// how the real plant behaves.
#[derive(Debug, Clone)]
pub struct KinematicStandIn {
    q: UnitQuaternion<f64>,
    rates: Vector3<f64>,
    pub last_thrust: Option<ThrustCommand>,
}

impl Default for KinematicStandIn {
    fn default() -> Self {
        Self {
            q: UnitQuaternion::identity(),
            rates: Vector3::zeros(),
            last_thrust: None,
        }
    }
}

impl Vehicle for KinematicStandIn {
    fn step(&mut self, cmd: &VehicleCommand, dt_s: f64) {
        if dt_s > 0.0 {
            // Body rate that takes q to the command in dt: ω = log(q⁻¹ q_cmd) / dt.
            let dq = self.q.inverse() * cmd.q_ned_frd;
            self.rates = dq.scaled_axis() / dt_s;
        }
        self.q = cmd.q_ned_frd;
        self.last_thrust = Some(cmd.thrust);
    }

    fn attitude_ned_frd(&self) -> UnitQuaternion<f64> {
        self.q
    }

    fn rates_frd_rad_s(&self) -> Vector3<f64> {
        self.rates
    }
}
