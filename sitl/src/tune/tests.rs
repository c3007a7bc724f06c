use super::*;
use osprey::config::PositionConfig;

fn centre() -> Centre {
    Centre::new(1.34, &PositionConfig::default(), "test")
}

#[test]
fn given_the_cost_terms_when_combined_then_each_has_its_documented_weight() {
    assert_eq!(run_cost(0.01, Some(0.02), 0.0, 0, false), 3.0);
    assert_eq!(run_cost(0.0, None, 0.5, 0, false), 0.5 * W_PIN);
    assert_eq!(run_cost(0.0, None, 0.0, 2, false), 2.0 * W_FAILSAFE);
    assert_eq!(run_cost(0.0, None, 0.0, 0, true), W_CRASH);
    assert_eq!(run_cost(f64::NAN, None, 0.0, 0, false), f64::INFINITY);
}

#[test]
fn given_values_when_rounded_then_they_print_short() {
    assert_eq!(round_to(0.65 * 1.34, 0.01), 0.87);
    assert_eq!(round_to(1.1 * 1.84, 0.01), 2.02);
    assert_eq!(sig3(0.3 * 0.5), 0.15);
    assert_eq!(sig3(2.0 / 3.0), 0.667);
    assert_eq!(sig3(7.07), 7.07);
    assert_eq!(sig3(1234.5), 1230.0);
}

#[test]
fn given_the_default_spec_then_the_grids_hold_208_flights_and_the_paper_bounds() {
    let spec = SweepSpec::default_sweep(centre(), None, 70.0).unwrap();
    let s1 = spec.stage1();
    assert_eq!(s1.len(), 26);
    assert_eq!(s1.last(), Some(&spec.paper()));
    assert_eq!(
        (spec.paper().mass_min_kg, spec.paper().mass_max_kg),
        PAPER_BOUNDS_KG
    );
    let s2 = spec.stage2(&s1[0]);
    assert_eq!(s2.len(), 26);
    assert!(!s2.contains(&s1[0]), "stage 2 does not refly the centre");
    assert_eq!(spec.total_runs(), 208);
    // Both kinds of bounds are in the grid: some contain every true mass, some cut one off.
    assert_eq!(spec.true_masses_kg(), vec![1.34, 1.59, 1.84]);
    let contains = |s: &Setting| spec.true_masses_kg().iter().all(|&m| s.contains(m));
    assert!(s1.iter().any(contains));
    assert!(s1.iter().any(|s| !contains(s)));
    assert!(!contains(&spec.paper()), "1.84 kg is outside [0.8, 1.8]");
    // Every case is a valid 70 s scenario with its payload picked and dropped.
    for c in &spec.cases {
        assert_eq!(c.scenario.duration_s, 70.0);
        assert_eq!(
            c.scenario.payload.len(),
            if c.payload_kg > 0.0 { 2 } else { 0 }
        );
    }
    assert_eq!(spec.cases[2].scenario.payload[0].t_s, 25.2);
}

#[test]
fn given_a_setting_when_applied_then_the_initial_estimate_is_inside_its_bounds() {
    let s = Setting {
        mass_min_kg: 1.5,
        mass_max_kg: 2.0,
        rho_m: 0.6,
        robust_d_m_s2: 0.1,
        robust_eps_m_s: 1.0,
    };
    let p = s.apply(&PositionConfig::default(), 1.34);
    assert_eq!(p.mass_initial_kg, 1.5);
    assert_eq!(
        (p.rho_m, p.robust_d_m_s2, p.robust_eps_m_s),
        (0.6, 0.1, 1.0)
    );
    let mut v = Vec::new();
    p.validate(&mut v);
    assert!(v.is_empty(), "{v:?}");
    // The snippet is a config the loader accepts, with exactly these values.
    let cfg = Config::from_toml_str(&s.snippet(1.34), std::path::Path::new("snippet")).unwrap();
    assert!(cfg.validate().is_empty());
    assert_eq!(cfg.position.mass_min_kg, 1.5);
    assert_eq!(cfg.position.robust_eps_m_s, 1.0);
}

#[test]
fn given_a_bad_centre_when_swept_then_a_typed_error_names_it() {
    let mut c = centre();
    c.mass_kg = f64::NAN;
    let spec = SweepSpec::quick(c, None, 20.0).unwrap();
    let e = sweep(spec, &Config::default(), Some(1), &|| {}).unwrap_err();
    assert!(e.to_string().contains("centre mass"), "{e}");
}

/// Real flights: a 0.5 kg payload lifts the vehicle's total mass to 1.84 kg, above the
/// paper's 1.8 kg bound, so m̂ is pinned there while it is carried; bounds that contain it
/// never pin.
#[test]
fn given_a_half_kilo_payload_when_flown_then_the_paper_bounds_pin_and_wider_ones_do_not() {
    let spec = SweepSpec {
        cases: vec![Case::new(Figure::HoverReach, 0.5, 4, 24.0).unwrap()],
        ..SweepSpec::quick(centre(), None, 24.0).unwrap()
    };
    let case = &spec.cases[0];
    let base = Config::default();
    let paper = fly(&spec, &base, &spec.paper(), case).unwrap();
    let wide = Setting {
        mass_min_kg: 1.0,
        mass_max_kg: 2.2,
        ..spec.paper()
    };
    let wide = fly(&spec, &base, &wide, case).unwrap();
    assert!(!paper.crashed && !wide.crashed);
    // Carried from 8.6 s to 17 s of 24 (after a 5 s take-off): about 40 % of the window.
    assert!(paper.pinned_frac > 0.2, "{paper:?}");
    assert_eq!(wide.pinned_frac, 0.0, "{wide:?}");
    // The cost ranks the bounds that contain the mass first. Not by tracking alone: on PX4's
    // default inner loop (the emulator's since it was flown against PX4 SITL) the pick at
    // full reach swings the vehicle, and an m̂ pinned just under the true mass clamps the
    // overshoot of the estimate — paper 19.0 cm RMS after the pick and drop, wide 20.7 cm
    // (2026-12-22); ArduPilot SITL showed the same (sitl/firmware/README.md). The pinned
    // fraction is what makes the paper's bounds the worse setting.
    assert!(wide.cost < paper.cost, "{wide:?} vs {paper:?}");
}

#[test]
fn given_a_finished_sweep_then_csv_and_heatmap_hold_every_setting() {
    // The smallest real sweep: one short case, 2 × 2 bounds + paper, ρm halved.
    let mut spec = SweepSpec::quick(centre(), None, 20.0).unwrap();
    spec.cases = vec![Case::new(Figure::Lemniscate, 0.0, 1, 13.0).unwrap()];
    assert!(
        Case::new(Figure::Lemniscate, 0.1, 1, 13.0).is_err(),
        "pick before take-off ends"
    );
    assert!(
        Case::new(Figure::Lemniscate, 0.0, 1, 12.0).is_err(),
        "no room to ramp up and down and rest"
    );
    spec.grid.m_min = vec![0.65, 0.9];
    spec.grid.m_max = vec![1.1, 1.5];
    let total = spec.total_runs();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let r = sweep(spec, &Config::default(), Some(2), &|| {
        done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(done.into_inner(), total);
    assert_eq!(r.runs, total);
    assert_eq!(r.ranked.len(), 6);
    for w in r.ranked.windows(2) {
        assert!(w[0].cost <= w[1].cost);
    }
    let csv = r.csv();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 7);
    let cols = lines[0].split(',').count();
    assert!(lines.iter().all(|l| l.split(',').count() == cols), "{csv}");
    assert!(lines[1].starts_with("1,"));
    let svg = r.heatmap_svg();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert_eq!(svg.matches("class=\"cell\"").count(), 4);
    assert!(svg.contains("paper's bounds [0.8, 1.8] kg"));
    assert_eq!(svg.matches("stroke=\"red\"").count(), 1);
}

#[test]
fn colour_map_runs_from_dark_to_bright() {
    assert_eq!(heatmap::colour(0.0), "#440154");
    assert_eq!(heatmap::colour(1.0), "#fde725");
    assert_eq!(heatmap::colour(f64::NAN), "#fde725");
}
