//! Coupled equations of motion, paper eq. (2)–(3): `M(q) ν̇ + C(q,ν)ν + G(q) = B τ`.
//!
//! Coordinates. The configuration is q = (ζ, R, η) with R a unit quaternion (no Euler
//! angles, so no singularity). Velocities are the quasi-velocities
//! `ν = [ζ̇ (world, m/s); ω_B (body rates, rad/s); η̇ (rad/s)]` — the paper's q̇ with the Euler
//! rates Φ̇ replaced by ω_B = T⁻¹Φ̇. Euler–Lagrange in these coordinates (Kane's equations /
//! Boltzmann–Hamel) gives the same physics as eq. (2) without the 1/cos θ of the Euler map.
//!
//! Mass matrix. Eq. (3) sums `Jvᵀ m Jv + Jωᵀ I Jω` over the bodies (quadrotor, link 1,
//! link 2, payload) with body Jacobians. Written in body axes each arm body has
//! `Jv = [Rᵀ, −[r]×, ∂r/∂η]` and `Jω = [0, 1, −ŷ selᵀ]`, so the blocks reduce to composite
//! quantities (total mass, first moment Σ m r, composite inertia about the body origin …)
//! which is what `Model::blocks` accumulates. The literal eq.-(3) sum, with Jacobians
//! finite-differenced from body poses, is checked against it in `tests/plant_model.rs`.
//!
//! Bias. With a_k = Jv ν̇ + c_k, c_k = ω×(ω×r) + 2ω×ṙ + r̈|_{η̈=0}, and Euler's equation per
//! body, `C ν + G = Σ Jvᵀ m (c_k − g_B) + Jωᵀ (I (ω×ω_rel) + ω_k × I ω_k)`, g_B = Rᵀ(−g μ₃).
//!
//! Everything is first computed in "body axes" (ν_B = Tᵀν with T = blkdiag(R, 1, 1)): there
//! M does not depend on the attitude, and the world form is `M = T M_B Tᵀ`, `C ν + G = T b_B`,
//! `B τ = T Q_B`. The integrator solves `M_B (Tᵀν̇) = Q_B − b_B` by eliminating the
//! translational rows by hand (M_B's translational block is m·1) and factoring the remaining
//! 5×5 Schur complement — the inertia about the system CoM — by LDLᵀ.

use nalgebra::{Matrix2, Matrix3, Matrix3x2, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};

use super::error::PlantError;
use super::model::{ArmBodyKin, ArmTrig, Model};

/// 8-vector in the quasi-velocity layout `[ζ̇_W (3), ω_B (3), η̇ (2)]`.
pub type Vector8 = SVector<f64, 8>;
/// 8×8 matrix in the same layout.
pub type Matrix8 = SMatrix<f64, 8, 8>;
/// B of eq. (2): maps τ = [F_q, τ_x, τ_y, τ_z, τ_η1, τ_η2] to generalised forces.
pub type InputMatrix = SMatrix<f64, 8, 6>;

/// Index of ζ̇ (world linear velocity) in an 8-vector.
pub const IDX_VEL: usize = 0;
/// Index of ω_B (body angular rate).
pub const IDX_RATE: usize = 3;
/// Index of η̇ (joint rates).
pub const IDX_JOINT: usize = 6;

/// The generalised configuration q = (ζ, R, η).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Configuration {
    /// ζ: body origin (frame CoM) in the world frame, m.
    pub pos_w_m: Vector3<f64>,
    /// R: body (FLU) → world (z up) rotation.
    pub att_bw: UnitQuaternion<f64>,
    /// η: joint angles, rad (η₁ = 3π/2 hangs the arm down; η₂ relative to link 1).
    pub eta_rad: Vector2<f64>,
}

/// One rigid body's pose, for visualisation, emulators and independent checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    /// Mass, kg.
    pub mass_kg: f64,
    /// CoM in the world frame, m.
    pub com_w_m: Vector3<f64>,
    /// Body-k frame → world rotation.
    pub att_w: Matrix3<f64>,
    /// Principal moments in the body-k frame, kg·m².
    pub inertia_kg_m2: [f64; 3],
}

/// `[v]×` such that `[v]× w = v × w`.
#[inline]
pub(crate) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// M and bias in body axes (see module docs).
#[derive(Debug, Clone, Copy)]
pub(crate) struct BodyTerms {
    pub m: Matrix8,
    pub bias: Vector8,
}

/// The non-trivial blocks of M_B and b_B. M_B's translational block is m·1 and its
/// translation–rotation block is ∓[Σ m r]×, so these few numbers are all of M.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Blocks {
    pub mass: f64,
    /// Σ m r (body axes): first moment of mass about the body origin.
    pub first_moment: Vector3<f64>,
    pub m_v_eta: Matrix3x2<f64>,
    /// Composite inertia about the body origin.
    pub m_ww: Matrix3<f64>,
    pub m_w_eta: Matrix3x2<f64>,
    pub m_eta_eta: Matrix2<f64>,
    pub b_v: Vector3<f64>,
    pub b_w: Vector3<f64>,
    pub b_eta: Vector2<f64>,
}

const Y: Vector3<f64> = Vector3::new(0.0, 1.0, 0.0);

/// T = blkdiag(R, 1₃, 1₂).
fn t_matrix(r: &Matrix3<f64>) -> Matrix8 {
    let mut t = Matrix8::identity();
    t.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    t
}

impl Blocks {
    /// The full 8×8 M_B and b_B.
    pub(crate) fn assemble(&self) -> BodyTerms {
        let mut m = Matrix8::zeros();
        m.fixed_view_mut::<3, 3>(IDX_VEL, IDX_VEL)
            .copy_from(&(Matrix3::identity() * self.mass));
        let s = skew(&self.first_moment);
        // Jv's ω block is −[r]×: M_vω = −[Σmr]×, M_ωv = its transpose = [Σmr]×.
        m.fixed_view_mut::<3, 3>(IDX_VEL, IDX_RATE).copy_from(&(-s));
        m.fixed_view_mut::<3, 3>(IDX_RATE, IDX_VEL).copy_from(&s);
        m.fixed_view_mut::<3, 2>(IDX_VEL, IDX_JOINT)
            .copy_from(&self.m_v_eta);
        m.fixed_view_mut::<2, 3>(IDX_JOINT, IDX_VEL)
            .copy_from(&self.m_v_eta.transpose());
        m.fixed_view_mut::<3, 3>(IDX_RATE, IDX_RATE)
            .copy_from(&self.m_ww);
        m.fixed_view_mut::<3, 2>(IDX_RATE, IDX_JOINT)
            .copy_from(&self.m_w_eta);
        m.fixed_view_mut::<2, 3>(IDX_JOINT, IDX_RATE)
            .copy_from(&self.m_w_eta.transpose());
        m.fixed_view_mut::<2, 2>(IDX_JOINT, IDX_JOINT)
            .copy_from(&self.m_eta_eta);

        let mut bias = Vector8::zeros();
        bias.fixed_rows_mut::<3>(IDX_VEL).copy_from(&self.b_v);
        bias.fixed_rows_mut::<3>(IDX_RATE).copy_from(&self.b_w);
        bias.fixed_rows_mut::<2>(IDX_JOINT).copy_from(&self.b_eta);
        BodyTerms { m, bias }
    }

    /// Solve `M_B y = q_b − b_B` for the free-flying base.
    ///
    /// The translational rows are `m a − c × ω̇ + M_vη η̈ = r_v` (c = Σ m r), so a is
    /// eliminated by hand and only the 5×5 Schur complement (the inertia about the system
    /// CoM, SPD) goes to Cholesky: ~4× cheaper than factoring the 8×8 M.
    #[inline]
    pub(crate) fn solve_free(&self, q_b: &Vector8) -> Result<Vector8, PlantError> {
        let r_v = q_b.fixed_rows::<3>(IDX_VEL) - self.b_v;
        let r_w = q_b.fixed_rows::<3>(IDX_RATE) - self.b_w;
        let r_eta = q_b.fixed_rows::<2>(IDX_JOINT) - self.b_eta;
        let inv_m = 1.0 / self.mass;
        let c = &self.first_moment;
        // a = (r_v + [c]× ω̇ − M_vη η̈)/m substituted into the rotational and joint rows;
        // [c]×[c]× = c cᵀ − |c|² 1 and [c]× M_vη = c × columns, written out.
        let s_ww = self.m_ww + (c * c.transpose() - Matrix3::identity() * c.norm_squared()) * inv_m;
        let d0 = self.m_v_eta.column(0).into_owned();
        let d1 = self.m_v_eta.column(1).into_owned();
        let s_we = self.m_w_eta - Matrix3x2::from_columns(&[c.cross(&d0), c.cross(&d1)]) * inv_m;
        let s_ee = self.m_eta_eta - self.m_v_eta.transpose() * self.m_v_eta * inv_m;
        let mut s = [[0.0; 5]; 5];
        for i in 0..3 {
            for j in 0..3 {
                s[i][j] = s_ww[(i, j)];
            }
            for j in 0..2 {
                s[i][3 + j] = s_we[(i, j)];
                s[3 + j][i] = s_we[(i, j)];
            }
        }
        for i in 0..2 {
            for j in 0..2 {
                s[3 + i][3 + j] = s_ee[(i, j)];
            }
        }
        let rhs_w = r_w - c.cross(&r_v) * inv_m;
        let rhs_e = r_eta - self.m_v_eta.transpose() * r_v * inv_m;
        let x = cholesky_solve(s, [rhs_w.x, rhs_w.y, rhs_w.z, rhs_e.x, rhs_e.y])
            .ok_or(PlantError::MassMatrixNotPositiveDefinite)?;
        let w_dot = Vector3::new(x[0], x[1], x[2]);
        let e_dd = Vector2::new(x[3], x[4]);
        let a = (r_v + c.cross(&w_dot) - self.m_v_eta * e_dd) * inv_m;
        let mut y = Vector8::zeros();
        y.fixed_rows_mut::<3>(IDX_VEL).copy_from(&a);
        y.fixed_rows_mut::<3>(IDX_RATE).copy_from(&w_dot);
        y.fixed_rows_mut::<2>(IDX_JOINT).copy_from(&e_dd);
        Ok(y)
    }

    /// η̈ with the base held still: `M_ηη η̈ = Q_η − b_η`.
    pub(crate) fn solve_fixed_base(&self, q_b: &Vector8) -> Result<Vector2<f64>, PlantError> {
        let r = q_b.fixed_rows::<2>(IDX_JOINT) - self.b_eta;
        let m = &self.m_eta_eta;
        cholesky_solve([[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]], [r.x, r.y])
            .map(|x| Vector2::new(x[0], x[1]))
            .ok_or(PlantError::MassMatrixNotPositiveDefinite)
    }
}

impl Model {
    /// M_B(η) and b_B(η, ω, η̇, g_B) as full matrices.
    pub(crate) fn body_terms(
        &self,
        eta: &Vector2<f64>,
        omega: &Vector3<f64>,
        eta_rate: &Vector2<f64>,
        g_b: &Vector3<f64>,
    ) -> BodyTerms {
        self.blocks(eta, omega, eta_rate, g_b).assemble()
    }

    /// The blocks of M_B and b_B: the hot path of the integrator (inlined so the 240-byte
    /// result is built in place rather than copied out).
    #[inline]
    pub(crate) fn blocks(
        &self,
        eta: &Vector2<f64>,
        omega: &Vector3<f64>,
        eta_rate: &Vector2<f64>,
        g_b: &Vector3<f64>,
    ) -> Blocks {
        let trig = ArmTrig::new(eta);

        // Quadrotor frame: r = 0 and no joint dependence, so it only adds m_q, J, gravity and
        // its own gyroscopic term ω × Jω.
        let mq = self.quad_mass;
        let mut bl = Blocks {
            mass: mq,
            first_moment: Vector3::zeros(),
            m_v_eta: Matrix3x2::zeros(),
            m_ww: self.quad_inertia,
            m_w_eta: Matrix3x2::zeros(),
            m_eta_eta: Matrix2::zeros(),
            b_v: -mq * g_b,
            b_w: omega.cross(&(self.quad_inertia * omega)),
            b_eta: Vector2::zeros(),
        };

        let s12 = eta_rate[0] + eta_rate[1];
        for body in &self.arm {
            let k = body.kinematics(&self.mount, &trig);
            let mk = k.mass;
            bl.mass += mk;
            bl.first_moment += mk * k.r;
            bl.m_v_eta += mk * k.d;
            // Composite inertia about the body origin: I + m(|r|²1 − r rᵀ).
            bl.m_ww += k.inertia_b
                + mk * (Matrix3::identity() * k.r.norm_squared() - k.r * k.r.transpose());
            // Jvᵀ m Jv couples ω and η̇ through m r × ∂r/∂η; Jωᵀ I Jω through −I ŷ selᵀ.
            let iy = k.inertia_b.column(1).into_owned();
            let rxd = Matrix3x2::from_columns(&[
                k.r.cross(&k.d.column(0).into_owned()),
                k.r.cross(&k.d.column(1).into_owned()),
            ]);
            bl.m_w_eta += mk * rxd - iy * k.sel.transpose();
            bl.m_eta_eta += mk * k.d.transpose() * k.d + k.sel * k.sel.transpose() * iy.y;

            // Velocity products: c = ω×(ω×r) + 2ω×ṙ + Σ ∂²r/∂η² η̇η̇.
            let omega_rel = -k.sel.dot(eta_rate) * Y;
            let omega_k = omega + omega_rel;
            let r_dot = k.d * eta_rate;
            let c = omega.cross(&omega.cross(&k.r))
                + 2.0 * omega.cross(&r_dot)
                + k.q1 * (eta_rate[0] * eta_rate[0])
                + k.q2 * (s12 * s12);
            let f = mk * (c - g_b);
            let t = k.inertia_b * omega.cross(&omega_rel) + omega_k.cross(&(k.inertia_b * omega_k));
            bl.b_v += f;
            bl.b_w += k.r.cross(&f) + t;
            bl.b_eta += k.d.transpose() * f - k.sel * t.y;
        }
        bl
    }

    /// Gravity vector in body axes, m/s².
    #[inline]
    pub(crate) fn gravity_b(att_bw: &UnitQuaternion<f64>, gravity_m_s2: f64) -> Vector3<f64> {
        att_bw.inverse_transform_vector(&Vector3::new(0.0, 0.0, -gravity_m_s2))
    }

    /// Generalised mass matrix M(q) of eq. (2)–(3), in the quasi-velocity layout
    /// `[ζ̇_W, ω_B, η̇]` (symmetric positive definite).
    pub fn mass_matrix(&self, q: &Configuration) -> Matrix8 {
        let bt = self.body_terms(
            &q.eta_rad,
            &Vector3::zeros(),
            &Vector2::zeros(),
            &Vector3::zeros(),
        );
        let t = t_matrix(&q.att_bw.to_rotation_matrix().into_inner());
        t * bt.m * t.transpose()
    }

    /// Bias forces C(q,ν)ν + G(q) of eq. (2) in the same layout, for gravity g along −z_W.
    pub fn bias(&self, q: &Configuration, nu: &Vector8, gravity_m_s2: f64) -> Vector8 {
        let omega = nu.fixed_rows::<3>(IDX_RATE).into_owned();
        let eta_rate = nu.fixed_rows::<2>(IDX_JOINT).into_owned();
        let g_b = Self::gravity_b(&q.att_bw, gravity_m_s2);
        let bt = self.body_terms(&q.eta_rad, &omega, &eta_rate, &g_b);
        let t = t_matrix(&q.att_bw.to_rotation_matrix().into_inner());
        t * bt.bias
    }

    /// M(q) and C(q,ν)ν + G(q) from one evaluation of the blocks, for callers that need both
    /// every step (the fast SITL's servo model). Equal bit for bit to [`Self::mass_matrix`]
    /// and [`Self::bias`]: the mass blocks read only η, never ν or g (tested).
    pub fn mass_matrix_and_bias(
        &self,
        q: &Configuration,
        nu: &Vector8,
        gravity_m_s2: f64,
    ) -> (Matrix8, Vector8) {
        let omega = nu.fixed_rows::<3>(IDX_RATE).into_owned();
        let eta_rate = nu.fixed_rows::<2>(IDX_JOINT).into_owned();
        let g_b = Self::gravity_b(&q.att_bw, gravity_m_s2);
        let bt = self.body_terms(&q.eta_rad, &omega, &eta_rate, &g_b);
        let t = t_matrix(&q.att_bw.to_rotation_matrix().into_inner());
        (t * bt.m * t.transpose(), t * bt.bias)
    }

    /// G(q) alone: the bias at ν = 0.
    pub fn gravity_vector(&self, q: &Configuration, gravity_m_s2: f64) -> Vector8 {
        self.bias(q, &Vector8::zeros(), gravity_m_s2)
    }

    /// B of eq. (2): τ = [F_q (N, along body z), τ_q (N·m, body), τ_η (N·m)] ↦ B τ.
    pub fn input_matrix(q: &Configuration) -> InputMatrix {
        let mut b = InputMatrix::zeros();
        let z_w = q.att_bw * Vector3::z();
        b.fixed_view_mut::<3, 1>(IDX_VEL, 0).copy_from(&z_w);
        b.fixed_view_mut::<3, 3>(IDX_RATE, 1)
            .copy_from(&Matrix3::identity());
        b.fixed_view_mut::<2, 2>(IDX_JOINT, 4)
            .copy_from(&Matrix2::identity());
        b
    }

    /// Solve eq. (2) for ν̇ given generalised forces `gen_force` (= Bτ + external, same
    /// layout as ν). Errors if M is not positive definite (only possible with bad data).
    pub fn forward_dynamics(
        &self,
        q: &Configuration,
        nu: &Vector8,
        gen_force: &Vector8,
        gravity_m_s2: f64,
    ) -> Result<Vector8, PlantError> {
        let omega = nu.fixed_rows::<3>(IDX_RATE).into_owned();
        let eta_rate = nu.fixed_rows::<2>(IDX_JOINT).into_owned();
        let g_b = Self::gravity_b(&q.att_bw, gravity_m_s2);
        let bl = self.blocks(&q.eta_rad, &omega, &eta_rate, &g_b);
        let rot = q.att_bw.to_rotation_matrix().into_inner();
        let t = t_matrix(&rot);
        let q_b = t.transpose() * gen_force;
        let y = bl.solve_free(&q_b)?;
        Ok(t * y)
    }

    /// Calls `f(m, p_W, v_W, ω_k (body axes), I_k (body axes))` for every body.
    fn for_each_body(
        &self,
        q: &Configuration,
        nu: &Vector8,
        mut f: impl FnMut(f64, Vector3<f64>, Vector3<f64>, Vector3<f64>, &Matrix3<f64>),
    ) {
        let rot = q.att_bw.to_rotation_matrix().into_inner();
        let v_w = nu.fixed_rows::<3>(IDX_VEL).into_owned();
        let omega = nu.fixed_rows::<3>(IDX_RATE).into_owned();
        let eta_rate = nu.fixed_rows::<2>(IDX_JOINT).into_owned();
        f(self.quad_mass, q.pos_w_m, v_w, omega, &self.quad_inertia);
        let mut kin = [ArmBodyKin::ZERO; 3];
        let n = self.arm_kinematics(&q.eta_rad, &mut kin);
        for k in kin.iter().take(n) {
            // Point velocity from the rigid-body formula, independent of M.
            let v_k = v_w + rot * (omega.cross(&k.r) + k.d * eta_rate);
            let omega_k = omega - k.sel.dot(&eta_rate) * Y;
            f(k.mass, q.pos_w_m + rot * k.r, v_k, omega_k, &k.inertia_b);
        }
    }

    /// Every rigid body in the world frame: quadrotor frame, link 1, link 2, payload.
    pub fn bodies_w(&self, q: &Configuration) -> Vec<BodyPose> {
        let rot = q.att_bw.to_rotation_matrix().into_inner();
        let qi = self.quad_inertia;
        let mut out = vec![BodyPose {
            mass_kg: self.quad_mass,
            com_w_m: q.pos_w_m,
            att_w: rot,
            inertia_kg_m2: [qi[(0, 0)], qi[(1, 1)], qi[(2, 2)]],
        }];
        for body in &self.arm {
            let link = if body.distal { 2 } else { 1 };
            let a = self.link_rotation_b(link, &q.eta_rad);
            let r_b = self.mount
                + body.alpha * super::model::u(q.eta_rad[0])
                + body.beta * super::model::u(q.eta_rad[0] + q.eta_rad[1]);
            out.push(BodyPose {
                mass_kg: body.mass,
                com_w_m: q.pos_w_m + rot * r_b,
                att_w: rot * a,
                inertia_kg_m2: body.inertia,
            });
        }
        out
    }

    /// Kinetic energy Σ ½ m |v_k|² + ½ ω_kᵀ I_k ω_k, J (from point velocities, not from M).
    pub fn kinetic_energy(&self, q: &Configuration, nu: &Vector8) -> f64 {
        let mut ke = 0.0;
        self.for_each_body(q, nu, |m, _, v, w, i| {
            ke += 0.5 * (m * v.norm_squared() + w.dot(&(i * w)));
        });
        ke
    }

    /// Gravitational potential energy Σ m g z_k, J (zero at z = 0).
    pub fn potential_energy(&self, q: &Configuration, gravity_m_s2: f64) -> f64 {
        let mut pe = 0.0;
        self.for_each_body(q, &Vector8::zeros(), |m, p, _, _, _| {
            pe += m * gravity_m_s2 * p.z;
        });
        pe
    }

    /// Total linear momentum Σ m v_k in the world frame, kg·m/s.
    pub fn linear_momentum_w(&self, q: &Configuration, nu: &Vector8) -> Vector3<f64> {
        let mut p = Vector3::zeros();
        self.for_each_body(q, nu, |m, _, v, _, _| p += m * v);
        p
    }

    /// Total angular momentum about the world origin, world frame, kg·m²/s.
    pub fn angular_momentum_w(&self, q: &Configuration, nu: &Vector8) -> Vector3<f64> {
        let rot = q.att_bw.to_rotation_matrix().into_inner();
        let mut h = Vector3::zeros();
        self.for_each_body(q, nu, |m, pos, v, w, i| {
            h += pos.cross(&(m * v)) + rot * (i * w);
        });
        h
    }

    /// System centre of mass in the world frame, m.
    pub fn com_w(&self, q: &Configuration) -> Vector3<f64> {
        let mut s = Vector3::zeros();
        let mut mt = 0.0;
        self.for_each_body(q, &Vector8::zeros(), |m, p, _, _, _| {
            s += m * p;
            mt += m;
        });
        s / mt
    }
}

/// Solve a small SPD system by LDLᵀ (`None` if not positive definite).
///
/// Hand-written for N ≤ 8: on this hot path nalgebra's generic Cholesky and triangular
/// solves cost more than the whole rigid-body assembly, and LDLᵀ with reciprocal pivots
/// needs N divisions and no square roots (their latency dominates at this size).
#[inline]
#[allow(clippy::needless_range_loop)] // index form mirrors the textbook algorithm
pub(crate) fn cholesky_solve<const N: usize>(
    mut a: [[f64; N]; N],
    mut b: [f64; N],
) -> Option<[f64; N]> {
    // Strict lower triangle of `a` ← L (unit diagonal implied); d = D, inv_d = 1/D.
    let mut d = [0.0; N];
    let mut inv_d = [0.0; N];
    for j in 0..N {
        let mut dj = a[j][j];
        for k in 0..j {
            dj -= a[j][k] * a[j][k] * d[k];
        }
        if dj.is_nan() || dj <= 0.0 {
            return None;
        }
        d[j] = dj;
        inv_d[j] = 1.0 / dj;
        for i in (j + 1)..N {
            let mut v = a[i][j];
            for k in 0..j {
                v -= a[i][k] * a[j][k] * d[k];
            }
            a[i][j] = v * inv_d[j];
        }
    }
    // L y = b; y ← D⁻¹ y; Lᵀ x = y.
    for i in 0..N {
        for k in 0..i {
            b[i] -= a[i][k] * b[k];
        }
    }
    for i in 0..N {
        b[i] *= inv_d[i];
    }
    for i in (0..N).rev() {
        for k in (i + 1)..N {
            b[i] -= a[k][i] * b[k];
        }
    }
    Some(b)
}

/// Cholesky solve of an SPD 8×8 system.
pub(crate) fn solve_spd(m: Matrix8, rhs: &Vector8) -> Result<Vector8, PlantError> {
    match m.cholesky() {
        Some(ch) => Ok(ch.solve(rhs)),
        None => Err(PlantError::MassMatrixNotPositiveDefinite),
    }
}
