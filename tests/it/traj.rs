//! Trajectories: derivatives match finite differences, continuity at knots, and the
//! minimum-snap solution is in fact minimal.

use nalgebra::Vector3;
use osprey::traj::{
    Hover, Lemniscate, MinSnap, Reference, Sequence, Takeoff, TrajError, TrajPoint, Trajectory,
};
use proptest::prelude::*;

fn derivs(p: &TrajPoint) -> [Vector3<f64>; 5] {
    [
        p.pos_w_m,
        p.vel_w_m_s,
        p.acc_w_m_s2,
        p.jerk_w_m_s3,
        p.snap_w_m_s4,
    ]
}

/// Every derivative r = 1..4 equals the central difference of derivative r − 1.
fn assert_derivatives_match_fd(tr: &impl Trajectory, t: f64, what: &str) {
    let h = 1e-5;
    let (lo, mid, hi) = (
        derivs(&tr.sample(t - h)),
        derivs(&tr.sample(t)),
        derivs(&tr.sample(t + h)),
    );
    for r in 1..5 {
        let fd = (hi[r - 1] - lo[r - 1]) / (2.0 * h);
        let tol = 1e-5 * (1.0 + mid[r].norm() + fd.norm());
        assert!(
            (fd - mid[r]).norm() < tol,
            "{what} at t = {t}: derivative {r} analytic {} vs finite difference {}",
            mid[r],
            fd
        );
    }
}

/// Position … snap agree just before and just after `t`.
fn assert_continuous_at(tr: &impl Trajectory, t: f64, upto: usize, what: &str) {
    let d = 1e-9;
    let (a, b) = (derivs(&tr.sample(t - d)), derivs(&tr.sample(t + d)));
    for r in 0..=upto {
        let tol = 1e-5 * (1.0 + a[r].norm());
        assert!(
            (a[r] - b[r]).norm() < tol,
            "{what}: derivative {r} jumps at t = {t}: {} → {}",
            a[r],
            b[r]
        );
    }
}

fn takeoff() -> Takeoff {
    Takeoff::vertical(Vector3::new(0.2, -0.1, 0.0), 1.0, 4.0, 0.3).unwrap()
}

fn lemniscate() -> Lemniscate {
    Lemniscate::new(Vector3::new(0.2, -0.1, 1.0), 1.0, 0.5, 10.0, 3.0, 0.0).unwrap()
}

fn waypoints() -> Vec<Vector3<f64>> {
    vec![
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(1.0, 0.5, 1.2),
        Vector3::new(1.5, -0.5, 1.0),
        Vector3::new(0.5, -1.0, 0.8),
        Vector3::new(0.0, 0.0, 1.0),
    ]
}

fn minsnap() -> MinSnap {
    MinSnap::new(&waypoints(), &[2.0, 1.5, 3.0, 2.5], 0.0).unwrap()
}

#[test]
fn given_a_takeoff_when_sampled_then_it_climbs_rest_to_rest_and_holds() {
    let tr = takeoff();
    let start = tr.sample(0.0);
    assert_eq!(start.pos_w_m, Vector3::new(0.2, -0.1, 0.0));
    let end = tr.sample(4.0);
    assert!((end.pos_w_m - Vector3::new(0.2, -0.1, 1.0)).norm() < 1e-12);
    assert_eq!(tr.sample(100.0).pos_w_m, end.pos_w_m);
    assert_eq!(tr.sample(100.0).vel_w_m_s, Vector3::zeros());
    // peak speed 35/16 · h/T at mid-climb
    assert!((tr.sample(2.0).vel_w_m_s.z - 35.0 / 16.0 / 4.0).abs() < 1e-12);
    assert_eq!(tr.sample(2.0).yaw_rad, 0.3);
    for t in [0.3, 1.0, 2.0, 3.3, 3.9] {
        assert_derivatives_match_fd(&tr, t, "takeoff");
    }
    // jerk-continuous at both ends (snap of a smoothstep is not zero there)
    assert_continuous_at(&tr, 0.0, 3, "takeoff start");
    assert_continuous_at(&tr, 4.0, 3, "takeoff end");
}

#[test]
fn given_a_hover_when_sampled_then_it_is_at_rest_everywhere() {
    let h = Hover::new(Vector3::new(1.0, 2.0, 3.0), 0.5).unwrap();
    for t in [0.0, 1.0, 1e4] {
        assert_eq!(
            h.sample(t),
            TrajPoint::at_rest(Vector3::new(1.0, 2.0, 3.0), 0.5)
        );
    }
    assert!(Hover::new(Vector3::new(f64::NAN, 0.0, 0.0), 0.0).is_err());
}

#[test]
fn given_a_lemniscate_when_sampled_then_it_is_a_figure_eight_at_fixed_height() {
    let tr = lemniscate();
    let c = Vector3::new(0.2, -0.1, 1.0);
    // starts at its centre, at rest up to snap
    let p0 = tr.sample(0.0);
    assert!((p0.pos_w_m - c).norm() < 1e-12);
    for d in &derivs(&p0)[1..] {
        assert!(d.norm() < 1e-12);
    }
    let (mut max_x, mut max_y) = (0.0f64, 0.0f64);
    for k in 0..2000 {
        let p = tr.sample(3.0 + k as f64 * 0.01);
        assert!((p.pos_w_m.z - 1.0).abs() < 1e-12 && p.vel_w_m_s.z == 0.0);
        max_x = max_x.max((p.pos_w_m.x - c.x).abs());
        max_y = max_y.max((p.pos_w_m.y - c.y).abs());
    }
    assert!((max_x - 1.0).abs() < 1e-3 && (max_y - 0.5).abs() < 1e-3);
    // periodic once the ramp is over
    let (a, b) = (tr.sample(7.3), tr.sample(17.3));
    assert!((a.pos_w_m - b.pos_w_m).norm() < 1e-9 && (a.vel_w_m_s - b.vel_w_m_s).norm() < 1e-9);
    // the ramp ends at full speed: |v| at the centre crossing = ω √(a_x² + (2 a_y)²)
    let w = std::f64::consts::TAU / 10.0;
    let t_cross = 5.0 + 1.5; // φ = ω(t − T_r/2) = π
    let v = tr.sample(t_cross).vel_w_m_s.norm();
    assert!((v - w * (1.0f64 + 1.0).sqrt()).abs() < 1e-9, "v = {v}");
}

#[test]
fn given_a_lemniscate_when_differentiated_then_analytic_matches_finite_differences() {
    let tr = lemniscate();
    for t in [0.2, 1.0, 2.5, 2.99, 3.01, 5.0, 9.7, 14.1] {
        assert_derivatives_match_fd(&tr, t, "lemniscate");
    }
    assert_continuous_at(&tr, 3.0, 4, "lemniscate ramp end");
}

/// A leg of finite duration comes to rest: the phase rate ramps down over the last T_r,
/// smooth to snap at both ends of the ramp, and holds the rest point φ = ω (t_s − T_r).
#[test]
fn given_a_lemniscate_that_stops_then_it_ramps_down_to_rest_and_holds() {
    let stop = 20.0;
    let tr = lemniscate().stopping_at(stop).unwrap();
    // Unchanged before the ramp-down.
    let free = lemniscate();
    for t in [0.5, 3.0, 9.0, 16.9] {
        assert_eq!(tr.sample(t), free.sample(t), "t = {t}");
    }
    for t in [17.2, 18.5, 19.9] {
        assert_derivatives_match_fd(&tr, t, "stopping lemniscate");
    }
    assert_continuous_at(&tr, 17.0, 4, "ramp-down start");
    assert_continuous_at(&tr, stop, 4, "rest");
    let w = std::f64::consts::TAU / 10.0;
    let phi = w * (stop - 3.0);
    let c = Vector3::new(0.2, -0.1, 1.0);
    let rest = c + Vector3::new(phi.sin(), 0.5 * (2.0 * phi).sin(), 0.0);
    for t in [stop, stop + 0.5, stop + 100.0] {
        let p = tr.sample(t);
        assert!((p.pos_w_m - rest).norm() < 1e-9, "t = {t}: {}", p.pos_w_m);
        for d in &derivs(&p)[1..] {
            assert!(d.norm() < 1e-9, "t = {t}: not at rest: {d}");
        }
    }
    // No room for both ramps: refused, named.
    let e = lemniscate().stopping_at(5.0).unwrap_err();
    assert!(matches!(e, TrajError::TooShort { .. }), "{e}");
    assert!(e.to_string().contains("ramp up and down"), "{e}");
}

#[test]
fn given_minimum_snap_when_sampled_then_it_passes_every_waypoint_at_its_knot_from_rest_to_rest() {
    let tr = minsnap();
    let knots = tr.knots_s();
    assert_eq!(knots, vec![0.0, 2.0, 3.5, 6.5, 9.0]);
    for (t, w) in knots.iter().zip(waypoints()) {
        assert!((tr.sample(*t).pos_w_m - w).norm() < 1e-9, "waypoint at {t}");
    }
    for t in [0.0, 9.0 - 1e-12] {
        let p = tr.sample(t);
        for r in 1..=3 {
            assert!(
                derivs(&p)[r].norm() < 1e-6,
                "derivative {r} at {t}: {}",
                derivs(&p)[r]
            );
        }
    }
    assert_eq!(tr.duration_s(), Some(9.0));
    assert_eq!(tr.sample(50.0).pos_w_m, *waypoints().last().unwrap());
}

#[test]
fn given_minimum_snap_when_crossing_interior_knots_then_it_is_continuous_to_snap() {
    let tr = minsnap();
    for t in &tr.knots_s()[1..4] {
        assert_continuous_at(&tr, *t, 4, "min-snap knot");
    }
    for t in [0.5, 1.9, 2.1, 4.0, 6.0, 7.7, 8.9] {
        assert_derivatives_match_fd(&tr, t, "min-snap");
    }
}

/// ∫ f over [a, b] by composite Simpson on `n` (even) intervals.
fn integrate_on(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
    let h = (b - a) / n as f64;
    let mut s = f(a) + f(b);
    for k in 1..n {
        s += f(a + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

fn integrate(f: impl Fn(f64) -> f64, t_end: f64, n: usize) -> f64 {
    integrate_on(f, 0.0, t_end, n)
}

#[test]
fn given_minimum_snap_when_perturbed_admissibly_then_the_cost_only_grows() {
    // An admissible perturbation keeps the waypoints and end conditions and stays C³:
    // h(t) = u⁴(1 − u)⁴ on one segment (zero with derivatives 1–3 at both its ends).
    // First-order optimality: ∫ x⁗ h⁗ = 0; and J(x + εh) > J(x) for ε ≠ 0.
    let tr = minsnap();
    let knots = tr.knots_s();
    let total = 9.0;
    let snap = |t: f64| tr.sample(t).snap_w_m_s4;
    let cost = integrate(|t| snap(t).norm_squared(), total, 36_000);
    for seg in 0..4 {
        let (t0, t1) = (knots[seg], knots[seg + 1]);
        let dur = t1 - t0;
        // fourth derivative of u⁴(1−u)⁴ = Σ c_k u^k, c = [0,0,0,0,1,−4,6,−4,1]
        let h4 = |t: f64| {
            if t < t0 || t > t1 {
                return 0.0;
            }
            let u = (t - t0) / dur;
            let c = [1.0, -4.0, 6.0, -4.0, 1.0];
            let mut v = 0.0;
            for (j, cj) in c.iter().enumerate() {
                let k = 4 + j;
                let fall: f64 = ((k - 3)..=k).map(|x| x as f64).product();
                v += cj * fall * u.powi(j as i32);
            }
            v / dur.powi(4)
        };
        for axis in 0..3 {
            // h⁗ jumps at the segment's ends: integrate over the segment alone, where both
            // factors are polynomials (Simpson is then accurate to rounding).
            let cross = integrate_on(|t| snap(t)[axis] * h4(t), t0, t1, 4_000);
            let self_ = integrate_on(|t| h4(t) * h4(t), t0, t1, 4_000);
            // relative to the size of the terms involved
            let scale = (cost * self_).sqrt();
            assert!(
                cross.abs() < 1e-6 * scale,
                "segment {seg} axis {axis}: ⟨x⁗, h⁗⟩ = {cross}"
            );
        }
    }
    // A feasible but non-optimal alternative: stop at every waypoint (smoothstep legs).
    let wps = waypoints();
    let times = [2.0, 1.5, 3.0, 2.5];
    let legs: Vec<(f64, Reference)> = (0..4)
        .map(|i| {
            (
                knots[i],
                Reference::Takeoff(Takeoff::between(wps[i], wps[i + 1], times[i], 0.0).unwrap()),
            )
        })
        .collect();
    let stop_go = Sequence::new(legs).unwrap();
    let stop_go_cost = integrate(
        |t| stop_go.sample(t).snap_w_m_s4.norm_squared(),
        total,
        36_000,
    );
    eprintln!("snap cost: minimum-snap {cost:.3}, stop at every waypoint {stop_go_cost:.3}");
    assert!(cost < stop_go_cost);
}

#[test]
fn given_an_average_speed_when_times_are_allocated_then_segments_follow_distance() {
    let wps = [
        Vector3::zeros(),
        Vector3::new(2.0, 0.0, 0.0),
        Vector3::new(2.0, 0.1, 0.0),
    ];
    let tr = MinSnap::with_average_speed(&wps, 1.0, 0.5, 0.0).unwrap();
    assert_eq!(tr.knots_s(), vec![0.0, 2.0, 2.5]);
}

#[test]
fn bad_trajectory_parameters_are_refused_with_a_reason() {
    let wps = waypoints();
    assert_eq!(
        MinSnap::new(&wps[..1], &[], 0.0),
        Err(TrajError::TooFewWaypoints(1))
    );
    assert!(matches!(
        MinSnap::new(&wps, &[1.0, 1.0], 0.0),
        Err(TrajError::TimesMismatch { .. })
    ));
    assert!(matches!(
        MinSnap::new(&wps, &[1.0, 0.0, 1.0, 1.0], 0.0),
        Err(TrajError::NotPositive { .. })
    ));
    let mut bad = wps.clone();
    bad[2].y = f64::INFINITY;
    assert!(matches!(
        MinSnap::new(&bad, &[1.0; 4], 0.0),
        Err(TrajError::NonFinite(_))
    ));
    assert!(Takeoff::vertical(Vector3::zeros(), 1.0, 0.0, 0.0).is_err());
    assert!(Lemniscate::new(Vector3::zeros(), 1.0, 1.0, -1.0, 0.0, 0.0).is_err());
    assert!(Lemniscate::new(Vector3::zeros(), 1.0, 1.0, 1.0, -1.0, 0.0).is_err());
    let hover = || Reference::Hover(Hover::new(Vector3::zeros(), 0.0).unwrap());
    assert_eq!(
        Sequence::new(vec![(1.0, hover()), (0.5, hover())]),
        Err(TrajError::LegOrder)
    );
}

#[test]
fn given_takeoff_then_lemniscate_when_sequenced_then_the_switch_is_smooth() {
    let seq = Sequence::new(vec![
        (
            0.0,
            Reference::Takeoff(Takeoff::vertical(Vector3::zeros(), 1.0, 5.0, 0.0).unwrap()),
        ),
        (
            5.0,
            Reference::Lemniscate(
                Lemniscate::new(Vector3::new(0.0, 0.0, 1.0), 1.0, 0.5, 12.0, 3.0, 0.0).unwrap(),
            ),
        ),
    ])
    .unwrap();
    assert_continuous_at(&seq, 5.0, 3, "take-off → lemniscate");
    assert_eq!(seq.duration_s(), None);
    assert!((seq.sample(2.5).pos_w_m.z - 0.5).abs() < 1e-12);
}

proptest! {
    /// Random waypoints and times: through every waypoint, continuous to snap at every knot.
    #[test]
    fn random_minimum_snap_is_continuous_to_snap(
        pts in prop::collection::vec(prop::array::uniform3(-3.0f64..3.0), 2..7),
        times in prop::collection::vec(0.5f64..4.0, 6),
    ) {
        let wps: Vec<Vector3<f64>> = pts.iter().map(|p| Vector3::from(*p)).collect();
        let tr = MinSnap::new(&wps, &times[..wps.len() - 1], 0.0).unwrap();
        let knots = tr.knots_s();
        for (t, w) in knots.iter().zip(&wps) {
            prop_assert!((tr.sample(*t).pos_w_m - w).norm() < 1e-7);
        }
        for t in &knots[1..knots.len() - 1] {
            let (a, b) = (derivs(&tr.sample(t - 1e-9)), derivs(&tr.sample(t + 1e-9)));
            for r in 0..5 {
                prop_assert!((a[r] - b[r]).norm() < 1e-5 * (1.0 + a[r].norm()), "r={r} at {t}");
            }
        }
    }
}
