//! Acceptance: M(q) symmetric positive definite for random q, and the equations of motion
//! match the Lagrangian (d/dt ∂L/∂q̇ − ∂L/∂q = Q) at random states.
//!
//! The Lagrangian check is independent of how the crate builds M and the bias: it uses only
//! `kinetic_energy` (a sum over per-body point velocities) and `potential_energy`, written
//! in the paper's own coordinates q = [ζ, φ, θ, ψ, η] (z-x-y Euler angles, eq. 1) at
//! non-singular attitudes, differentiated numerically, and compared with the crate's
//! `forward_dynamics` mapped to Euler rates. The kinetic energy itself is checked against
//! finite-differenced body poses.

use nalgebra::{Matrix3, Rotation3, SVector, Vector2, Vector3};
use osprey_sitl::plant::{
    Configuration, EulerZxy, Model, PayloadParams, Vector8, VehicleParams, quaternion_zxy,
};
use proptest::prelude::*;

type V8 = SVector<f64, 8>;
const G: f64 = 9.80665;

fn model(payload: bool) -> Model {
    let m = Model::new(&VehicleParams::default()).unwrap();
    if payload {
        let p = PayloadParams {
            mass_kg: 0.1,
            inertia_kg_m2: [2e-5, 3e-5, 4e-5],
        };
        m.holding(&p).unwrap()
    } else {
        m
    }
}

fn euler(qe: &V8) -> EulerZxy {
    EulerZxy {
        roll_rad: qe[3],
        pitch_rad: qe[4],
        yaw_rad: qe[5],
    }
}

fn config(qe: &V8) -> Configuration {
    Configuration {
        pos_w_m: Vector3::new(qe[0], qe[1], qe[2]),
        att_bw: quaternion_zxy(&euler(qe)),
        eta_rad: Vector2::new(qe[6], qe[7]),
    }
}

/// ω_B = W(Φ) Φ̇ for R = Rz(ψ) Rx(φ) Ry(θ): each Euler rate about its own axis, carried to
/// body axes through the rotations that follow it.
fn w_matrix(qe: &V8) -> Matrix3<f64> {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), qe[3]).into_inner();
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), qe[4]).into_inner();
    let col_phi = ry.transpose() * Vector3::x();
    let col_theta = Vector3::y();
    let col_psi = ry.transpose() * rx.transpose() * Vector3::z();
    Matrix3::from_columns(&[col_phi, col_theta, col_psi])
}

fn nu(qe: &V8, qe_dot: &V8) -> Vector8 {
    let w = w_matrix(qe) * Vector3::new(qe_dot[3], qe_dot[4], qe_dot[5]);
    Vector8::from([
        qe_dot[0], qe_dot[1], qe_dot[2], w.x, w.y, w.z, qe_dot[6], qe_dot[7],
    ])
}

fn lagrangian(m: &Model, qe: &V8, qe_dot: &V8) -> f64 {
    let c = config(qe);
    m.kinetic_energy(&c, &nu(qe, qe_dot)) - m.potential_energy(&c, G)
}

/// ∂L/∂q̇: L is quadratic in q̇, so a unit central difference is exact (up to rounding).
fn momentum(m: &Model, qe: &V8, qe_dot: &V8) -> V8 {
    V8::from_fn(|i, _| {
        let mut a = *qe_dot;
        let mut b = *qe_dot;
        a[i] += 1.0;
        b[i] -= 1.0;
        0.5 * (lagrangian(m, qe, &a) - lagrangian(m, qe, &b))
    })
}

fn dl_dq(m: &Model, qe: &V8, qe_dot: &V8) -> V8 {
    let eps = 1e-5;
    V8::from_fn(|i, _| {
        let mut a = *qe;
        let mut b = *qe;
        a[i] += eps;
        b[i] -= eps;
        (lagrangian(m, &a, qe_dot) - lagrangian(m, &b, qe_dot)) / (2.0 * eps)
    })
}

fn lagrange_residual(m: &Model, qe: V8, qe_dot: V8, q_nu: Vector8) -> (f64, f64) {
    let c = config(&qe);
    let n = nu(&qe, &qe_dot);
    let nu_dot = m.forward_dynamics(&c, &n, &q_nu, G).unwrap();

    // ν̇ → q̈: Φ̈ = W⁻¹(ω̇ − Ẇ Φ̇), Ẇ Φ̇ by a central difference along Φ̇.
    let phi_dot = Vector3::new(qe_dot[3], qe_dot[4], qe_dot[5]);
    let e = 1e-6;
    let wd = (w_matrix(&(qe + qe_dot * e)) - w_matrix(&(qe - qe_dot * e))) / (2.0 * e);
    let omega_dot = Vector3::new(nu_dot[3], nu_dot[4], nu_dot[5]);
    let w_inv = w_matrix(&qe).try_inverse().unwrap();
    let phi_dd = w_inv * (omega_dot - wd * phi_dot);
    let qe_dd = V8::from([
        nu_dot[0], nu_dot[1], nu_dot[2], phi_dd.x, phi_dd.y, phi_dd.z, nu_dot[6], nu_dot[7],
    ]);

    // d/dt ∂L/∂q̇ along the trajectory through (q, q̇) with acceleration q̈.
    // O(h²) truncation (the joints' accelerations reach 10² rad/s²), rounding ~1e-16/h.
    let h = 1e-5;
    let fwd = momentum(
        m,
        &(qe + qe_dot * h + qe_dd * (0.5 * h * h)),
        &(qe_dot + qe_dd * h),
    );
    let bwd = momentum(
        m,
        &(qe - qe_dot * h + qe_dd * (0.5 * h * h)),
        &(qe_dot - qe_dd * h),
    );
    let dpdt = (fwd - bwd) / (2.0 * h);
    let dldq = dl_dq(m, &qe, &qe_dot);

    // Q in Euler coordinates: Q_q = (∂ν/∂q̇)ᵀ Q_ν.
    let tau = w_matrix(&qe).transpose() * Vector3::new(q_nu[3], q_nu[4], q_nu[5]);
    let q_e = V8::from([
        q_nu[0], q_nu[1], q_nu[2], tau.x, tau.y, tau.z, q_nu[6], q_nu[7],
    ]);

    let residual = dpdt - dldq - q_e;
    let scale = dpdt.norm().max(dldq.norm()).max(q_e.norm());
    (residual.norm(), scale)
}

fn state_strategy() -> impl Strategy<Value = (V8, V8, Vector8)> {
    let q = proptest::collection::vec(-1.0..1.0f64, 8);
    let qd = proptest::collection::vec(-2.0..2.0f64, 8);
    let f = proptest::collection::vec(-1.0..1.0f64, 8);
    (q, qd, f).prop_map(|(q, qd, f)| {
        let mut qe = V8::from_vec(q);
        qe[3] *= 1.2; // φ ∈ (−1.2, 1.2): away from the z-x-y singularity at ±π/2
        qe[4] *= 3.0;
        qe[5] *= 3.0;
        qe[6] = 4.71 + 2.0 * qe[6];
        qe[7] *= 2.5;
        let mut force = Vector8::from_vec(f);
        force[2] += 14.0; // around hover thrust
        force.fixed_rows_mut::<3>(3).scale_mut(0.2);
        force.fixed_rows_mut::<2>(6).scale_mut(0.1);
        (qe, V8::from_vec(qd), force)
    })
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 64,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mass_matrix_is_symmetric_positive_definite(
        (qe, qe_dot, _f) in state_strategy(),
        payload in any::<bool>(),
    ) {
        let m = model(payload);
        let c = config(&qe);
        let mm = m.mass_matrix(&c);
        let asym = (mm - mm.transpose()).norm() / mm.norm();
        prop_assert!(asym < 1e-14, "asymmetry {asym:e}");
        let eig = mm.symmetric_eigenvalues();
        prop_assert!(eig.min() > 0.0, "eigenvalues {eig}");
        prop_assert!(mm.cholesky().is_some());
        // ½ νᵀ M ν is the kinetic energy summed body by body.
        let n = nu(&qe, &qe_dot);
        let ke = m.kinetic_energy(&c, &n);
        prop_assert!((0.5 * n.dot(&(mm * n)) - ke).abs() <= 1e-12 * ke.max(1e-3));
    }

    /// The fast SITL's one-call form is the two separate calls, bit for bit.
    #[test]
    fn mass_matrix_and_bias_equal_the_separate_calls_exactly(
        (qe, qe_dot, _f) in state_strategy(),
        payload in any::<bool>(),
    ) {
        let m = model(payload);
        let c = config(&qe);
        let n = nu(&qe, &qe_dot);
        let (mm, b) = m.mass_matrix_and_bias(&c, &n, G);
        prop_assert_eq!(mm, m.mass_matrix(&c));
        prop_assert_eq!(b, m.bias(&c, &n, G));
    }
}

/// 200 seeded random states (with and without payload): worst relative residual.
#[test]
fn equations_of_motion_match_the_lagrangian() {
    let mut rng = osprey_sitl::rng::Rng::new(42);
    let mut uni = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
    let mut worst = 0.0_f64;
    for case in 0..200 {
        let m = model(case % 2 == 1);
        let qe = V8::from([
            uni(-1.0, 1.0),
            uni(-1.0, 1.0),
            uni(-1.0, 3.0),
            uni(-1.2, 1.2), // φ away from the z-x-y singularity at ±π/2
            uni(-3.0, 3.0),
            uni(-3.0, 3.0),
            uni(2.7, 6.7),
            uni(-2.5, 2.5),
        ]);
        let qe_dot = V8::from_fn(|_, _| uni(-2.0, 2.0));
        let force = Vector8::from([
            uni(-1.0, 1.0),
            uni(-1.0, 1.0),
            uni(10.0, 18.0),
            uni(-0.2, 0.2),
            uni(-0.2, 0.2),
            uni(-0.05, 0.05),
            uni(-0.1, 0.1),
            uni(-0.1, 0.1),
        ]);
        let (res, scale) = lagrange_residual(&m, qe, qe_dot, force);
        worst = worst.max(res / scale);
    }
    println!("Lagrangian residual, worst of 200 states: {worst:.2e} (relative)");
    assert!(worst <= 1e-6, "worst relative residual {worst:e}");
}

/// Rotation vector of a near-identity rotation from its skew part (error O(angle³); the
/// trace/acos route loses half the digits at small angles).
fn vee(r: &Matrix3<f64>) -> Vector3<f64> {
    0.5 * Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    )
}

/// Kinetic energy from `bodies_w` poses differentiated numerically — no shared code with the
/// crate's velocity formulas.
#[test]
fn kinetic_energy_matches_finite_differenced_body_poses() {
    let m = model(true);
    let qe = V8::from([0.3, -0.2, 1.0, 0.4, -0.7, 1.9, 4.0, 0.8]);
    let qe_dot = V8::from([0.5, -0.4, 0.3, 0.7, -0.6, 0.9, 1.5, -2.0]);
    let h = 1e-6;
    let a = m.bodies_w(&config(&(qe + qe_dot * h)));
    let b = m.bodies_w(&config(&(qe - qe_dot * h)));
    let mut ke = 0.0;
    for (pa, pb) in a.iter().zip(&b) {
        let v = (pa.com_w_m - pb.com_w_m) / (2.0 * h);
        // ω in the body's own frame from Rᵀ(t−h) R(t+h) ≈ exp([ω]× 2h).
        let w = vee(&(pb.att_w.transpose() * pa.att_w)) / (2.0 * h);
        let i = pa.inertia_kg_m2;
        ke += 0.5 * pa.mass_kg * v.norm_squared()
            + 0.5 * (i[0] * w.x * w.x + i[1] * w.y * w.y + i[2] * w.z * w.z);
    }
    let crate_ke = m.kinetic_energy(&config(&qe), &nu(&qe, &qe_dot));
    assert!(
        (ke - crate_ke).abs() <= 1e-8 * crate_ke,
        "{ke} vs {crate_ke}"
    );
}

/// The composite-block M equals the literal eq. (3) sum Σ Jvᵀ m Jv + Jωᵀ I Jω with the
/// Jacobians built column by column from finite differences of body poses.
#[test]
fn mass_matrix_equals_eq3_sum_of_body_jacobians() {
    let m = model(true);
    let qe = V8::from([0.1, 0.2, 0.3, -0.3, 0.5, -2.2, 5.0, -1.1]);
    let c = config(&qe);
    let bodies = m.bodies_w(&c);
    let h = 1e-6;
    let mut jv = vec![nalgebra::SMatrix::<f64, 3, 8>::zeros(); bodies.len()];
    let mut jw = jv.clone();
    for k in 0..8 {
        let mut dnu = Vector8::zeros();
        dnu[k] = 1.0;
        // Move along quasi-velocity k for ±h: ζ along ζ̇, R by exp(±h ω_B), η along η̇.
        let shift = |s: f64| {
            let mut cc = c;
            cc.pos_w_m += s * h * Vector3::new(dnu[0], dnu[1], dnu[2]);
            let rot = nalgebra::UnitQuaternion::from_scaled_axis(
                s * h * Vector3::new(dnu[3], dnu[4], dnu[5]),
            );
            cc.att_bw = c.att_bw * rot;
            cc.eta_rad += s * h * Vector2::new(dnu[6], dnu[7]);
            m.bodies_w(&cc)
        };
        let (a, b) = (shift(1.0), shift(-1.0));
        for i in 0..bodies.len() {
            jv[i].set_column(k, &((a[i].com_w_m - b[i].com_w_m) / (2.0 * h)));
            let dr = a[i].att_w * b[i].att_w.transpose();
            jw[i].set_column(k, &(vee(&dr) / (2.0 * h)));
        }
    }
    let mut eq3 = nalgebra::SMatrix::<f64, 8, 8>::zeros();
    for (i, body) in bodies.iter().enumerate() {
        let ii = body.inertia_kg_m2;
        let i_w = body.att_w
            * Matrix3::from_diagonal(&Vector3::new(ii[0], ii[1], ii[2]))
            * body.att_w.transpose();
        eq3 += jv[i].transpose() * body.mass_kg * jv[i] + jw[i].transpose() * i_w * jw[i];
    }
    let mm = m.mass_matrix(&c);
    let err = (eq3 - mm).norm() / mm.norm();
    assert!(err < 1e-8, "relative difference {err:e}");
}

/// The world-form API a computed-torque controller uses is self-consistent:
/// `M(q) ν̇ + (C ν + G) = B τ` for the ν̇ the plant integrates, and `G` is the ν = 0 bias.
#[test]
fn public_mass_matrix_bias_and_input_matrix_reproduce_the_plant() {
    use osprey_sitl::plant::{EnvironmentParams, Plant, PlantInput, PlantState, rotors};
    let mut params = VehicleParams::default();
    params.aero.linear_drag_b_n_s_m = [0.0; 3];
    let env = EnvironmentParams {
        ground_enabled: false,
        ..EnvironmentParams::default()
    };
    let mut rng = osprey_sitl::rng::Rng::new(9);
    let mut uni = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
    for _ in 0..50 {
        let qe = V8::from_fn(|_, _| uni(-1.0, 1.0));
        let c = config(&qe);
        let mut s = PlantState::at_rest(c.pos_w_m);
        s.att_bw = c.att_bw;
        s.eta_rad = Vector2::new(4.71 + 2.0 * qe[6], 2.0 * qe[7]);
        s.vel_w_m_s = Vector3::new(uni(-1.0, 1.0), uni(-1.0, 1.0), uni(-1.0, 1.0));
        s.rate_b_rad_s = Vector3::new(uni(-2.0, 2.0), uni(-2.0, 2.0), uni(-2.0, 2.0));
        s.eta_rate_rad_s = Vector2::new(uni(-2.0, 2.0), uni(-2.0, 2.0));
        s.motor_rad_s = [0, 1, 2, 3].map(|_| uni(300.0, 700.0));
        let plant = Plant::with_state(params.clone(), env.clone(), s).unwrap();
        let input = PlantInput {
            motor_cmd_rad_s: s.motor_rad_s,
            joint_torque_nm: [uni(-0.1, 0.1), uni(-0.1, 0.1)],
        };
        let nu_dot = plant.accelerations(&input).unwrap();

        let m = plant.model();
        let q = s.configuration();
        let wrench = rotors::wrench(&params.rotors, &s.motor_rad_s);
        let tau = nalgebra::SVector::<f64, 6>::from([
            wrench.thrust_n,
            wrench.torque_b_nm.x,
            wrench.torque_b_nm.y,
            wrench.torque_b_nm.z,
            input.joint_torque_nm[0],
            input.joint_torque_nm[1],
        ]);
        let b_tau = Model::input_matrix(&q) * tau;
        let lhs = m.mass_matrix(&q) * nu_dot + m.bias(&q, &s.nu(), env.gravity_m_s2);
        assert!(
            (lhs - b_tau).norm() <= 1e-10 * b_tau.norm(),
            "M ν̇ + b − Bτ = {}",
            lhs - b_tau
        );
        let g = m.gravity_vector(&q, env.gravity_m_s2);
        // G = ∂U/∂q: the world-z force is the total weight.
        assert!((g[2] - m.total_mass_kg() * env.gravity_m_s2).abs() < 1e-12);
    }
}
