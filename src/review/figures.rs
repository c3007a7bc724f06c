//! The single-flight report's figures (paper Figs. 5–9 and 13–20 where the log holds what
//! they plot): tracking, the arm, the estimates, timing, events. Each group is its own
//! function; [`figures`] puts them in the report's order.

use super::*;

/// The SVGs of the report, in order, each with an id (used by `--png` for file names).
pub(super) fn figures(d: &FlightLogData) -> Vec<Fig> {
    let marks: Vec<f64> = d
        .events
        .iter()
        .filter(|e| e.msg.level >= 3)
        .map(|e| e.msg.t_s)
        .collect();
    let mut figs = tracking(d, &marks);
    figs.extend(arm(d, &marks));
    figs.extend(estimates(d, &marks));
    figs.extend(timing(d, &marks));
    figs.push(events(d));
    figs
}

/// The 3-D track, each axis of the position and the attitude against its reference, and
/// their errors (Figs. 5–7, 13, 14, 16).
fn tracking(d: &FlightLogData, marks: &[f64]) -> Vec<Fig> {
    let mut figs = vec![track3d(d)];
    figs.extend(position(d, marks));
    figs.extend(attitude(d, marks));
    figs
}

/// The 3-D track against the reference (Figs. 5, 13): the plant's truth in a SITL log, the
/// estimate otherwise.
fn track3d(d: &FlightLogData) -> Fig {
    let est = &d.estimate;
    let refs = &d.reference;
    let truth = &d.sitl_truth;
    let has_truth = !truth.is_empty();

    // 3-D track (Figs. 5, 13).
    let mut tracks = vec![Series3 {
        name: "reference ζd".into(),
        color: BLACK,
        pts: refs
            .iter()
            .map(|r| [r.msg.pos_w_m.x, r.msg.pos_w_m.y, r.msg.pos_w_m.z])
            .collect(),
        dashed: true,
    }];
    if has_truth {
        tracks.push(Series3 {
            name: "true ζ (plant)".into(),
            color: BLUE,
            pts: truth
                .iter()
                .map(|t| [t.msg.pos_w_m.x, t.msg.pos_w_m.y, t.msg.pos_w_m.z])
                .collect(),
            dashed: false,
        });
    } else {
        tracks.push(Series3 {
            name: "estimated ζ".into(),
            color: BLUE,
            pts: est
                .iter()
                .map(|e| [e.msg.pos_w_m.x, e.msg.pos_w_m.y, e.msg.pos_w_m.z])
                .collect(),
            dashed: false,
        });
    }
    let tracks: Vec<Series3> = tracks.into_iter().filter(|t| !t.pts.is_empty()).collect();
    fig(
        "track3d",
        "3-D track against the reference (paper Figs. 5, 13), isometric view",
        if tracks.len() == 2 {
            svg::track3d("3-D track", &tracks)
        } else {
            None
        },
        "the position or the reference is not recorded in this log",
    )
}

/// Each axis of the position against the reference (and the truth in a SITL log), and the
/// position error e1 of eq. (20) (Figs. 6, 14).
fn position(d: &FlightLogData, marks: &[f64]) -> Vec<Fig> {
    let mut figs = Vec::new();
    let est = &d.estimate;
    let refs = &d.reference;
    let truth = &d.sitl_truth;
    let has_truth = !truth.is_empty();

    // Positions and errors (Figs. 6, 14).
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        let pick = |p: &crate::log::channels::Xyz| [p.x, p.y, p.z][k];
        let mut s = vec![
            Series::new(
                &format!("{axis}d"),
                BLACK,
                refs.iter()
                    .map(|r| (r.msg.t_s, pick(&r.msg.pos_w_m)))
                    .collect(),
            )
            .dashed(),
            Series::new(
                &format!("{axis} estimate"),
                BLUE,
                est.iter()
                    .map(|e| (e.msg.t_s, pick(&e.msg.pos_w_m)))
                    .collect(),
            ),
        ];
        if has_truth {
            s.push(Series::new(
                &format!("{axis} true"),
                ORANGE,
                truth
                    .iter()
                    .map(|t| (t.msg.t_s, pick(&t.msg.pos_w_m)))
                    .collect(),
            ));
        }
        let id = ["pos_x", "pos_y", "pos_z"][k];
        figs.push(fig(
            id,
            &format!("Position {axis} against the reference (paper Figs. 6, 14)"),
            svg::line_chart(&chart(&format!("position {axis}"), "m", s, marks)),
            NOT_RECORDED,
        ));
    }
    let e1 = |k: usize| -> Vec<(f64, f64)> {
        d.errors
            .iter()
            .map(|e| (e.msg.t_s, [e.msg.e1_m.x, e.msg.e1_m.y, e.msg.e1_m.z][k]))
            .collect()
    };
    let e1n: Vec<(f64, f64)> = d
        .errors
        .iter()
        .map(|e| (e.msg.t_s, v3(&e.msg.e1_m).norm()))
        .collect();
    figs.push(fig(
        "pos_err",
        "Position error e1 = ζ − ζd, estimate against reference (eq. 20; Figs. 6, 14)",
        svg::line_chart(&chart(
            "position error e1",
            "m",
            vec![
                Series::new("e1 x", BLUE, e1(0)),
                Series::new("e1 y", ORANGE, e1(1)),
                Series::new("e1 z", GREEN, e1(2)),
                Series::new("‖e1‖", BLACK, e1n),
            ],
            marks,
        )),
        NOT_RECORDED,
    ));
    figs
}

/// The z-x-y Euler angles (eq. 1) against the setpoint sent, and the attitude errors e3, e5,
/// e7 of eqs. (21)–(22) (Figs. 7, 16).
fn attitude(d: &FlightLogData, marks: &[f64]) -> Vec<Fig> {
    let mut figs = Vec::new();
    let est = &d.estimate;

    // Euler angles and errors (Figs. 7, 16).
    for (k, name) in ["roll φ", "pitch θ", "yaw ψ"].iter().enumerate() {
        let pick = |r: &crate::log::channels::Rpy| [r.roll, r.pitch, r.yaw][k];
        let s = vec![
            Series::new(
                "setpoint",
                BLACK,
                d.setpoint
                    .iter()
                    .map(|s| (s.msg.t_s, pick(&s.msg.euler_zxy_rad)))
                    .collect(),
            )
            .dashed(),
            Series::new(
                "estimate",
                BLUE,
                est.iter()
                    .map(|e| (e.msg.t_s, pick(&e.msg.euler_zxy_rad)))
                    .collect(),
            ),
        ];
        let id = ["att_roll", "att_pitch", "att_yaw"][k];
        figs.push(fig(
            id,
            &format!("Euler angle {name} (z-x-y, eq. 1) against the setpoint sent (Figs. 7, 16)"),
            svg::line_chart(&chart(name, "rad", s, marks)),
            NOT_RECORDED,
        ));
    }
    let ae = |f: fn(&crate::log::channels::TrackingErrorsMsg) -> f64| -> Vec<(f64, f64)> {
        d.errors.iter().map(|e| (e.msg.t_s, f(&e.msg))).collect()
    };
    figs.push(fig(
        "att_err",
        "Attitude errors e3 = φ − φd, e5 = θ − θd, e7 = ψ − ψd (eqs. 21–22; Figs. 7, 16)",
        svg::line_chart(&chart(
            "attitude errors",
            "rad",
            vec![
                Series::new("e3 (roll)", BLUE, ae(|e| e.e3_rad)),
                Series::new("e5 (pitch)", ORANGE, ae(|e| e.e5_rad)),
                Series::new("e7 (yaw)", GREEN, ae(|e| e.e7_rad)),
            ],
            marks,
        )),
        NOT_RECORDED,
    ));
    figs
}

/// The arm's joints, goal against present, and the end-effector error (Figs. 8, 15).
fn arm(d: &FlightLogData, marks: &[f64]) -> Vec<Fig> {
    let mut figs = Vec::new();
    for (k, (id, name)) in [("arm_eta1", "η1 (shoulder)"), ("arm_eta2", "η2 (elbow)")]
        .iter()
        .enumerate()
    {
        let pick = |j: &crate::log::channels::Joints| if k == 0 { j.eta1 } else { j.eta2 };
        figs.push(fig(
            id,
            &format!("Arm joint {name}: goal sent and position read back (Figs. 8, 15)"),
            svg::line_chart(&chart(
                &format!("arm joint {name}"),
                "rad",
                vec![
                    Series::new(
                        "goal",
                        BLACK,
                        d.arm
                            .iter()
                            .map(|a| (a.msg.t_s, pick(&a.msg.goal_rad)))
                            .collect(),
                    )
                    .dashed(),
                    Series::new(
                        "present",
                        BLUE,
                        d.arm
                            .iter()
                            .map(|a| (a.msg.t_s, pick(&a.msg.present_rad)))
                            .collect(),
                    ),
                ],
                marks,
            )),
            "the arm is not recorded in this log (flown without the arm)",
        ));
    }
    figs.push(fig(
        "ee_err",
        "End-effector error ‖p_e − p_e,d‖, p_e,d = ζd + X_e(ηd) (Figs. 8, 15)",
        svg::line_chart(&chart(
            "end-effector error",
            "m",
            vec![Series::new("‖p_e − p_e,d‖", PURPLE, ee_error(d))],
            marks,
        )),
        "not recorded in this log: the end effector's true position is known only to the \
         simulator (a real flight would need the object or the end effector as a mocap body)",
    ));

    figs
}

/// The mass estimate within its projection bounds, the robust term, the thrust (Figs. 9,
/// 16, 20).
fn estimates(d: &FlightLogData, marks: &[f64]) -> Vec<Fig> {
    let mut figs = Vec::new();
    let truth = &d.sitl_truth;
    let has_truth = !truth.is_empty();
    let bounds = d.meta.get("config_toml").and_then(|c| mass_bounds(c));
    let mut ms = vec![Series::new(
        "m̂",
        BLUE,
        d.adaptive
            .iter()
            .map(|a| (a.msg.t_s, a.msg.mass_kg))
            .collect(),
    )];
    if has_truth {
        ms.push(
            Series::new(
                "true total mass",
                BLACK,
                truth
                    .iter()
                    .map(|t| (t.msg.t_s, t.msg.total_mass_kg))
                    .collect(),
            )
            .dashed(),
        );
    }
    let mut mc = chart("mass estimate m̂ (eq. 27)", "kg", ms, marks);
    if let Some((lo, hi)) = bounds {
        mc.hlines = vec![
            HLine {
                y: lo,
                label: format!("projection bound m_min = {lo} kg"),
                color: RED,
            },
            HLine {
                y: hi,
                label: format!("projection bound m_max = {hi} kg"),
                color: RED,
            },
        ];
    }
    figs.push(fig(
        "mass",
        &if bounds.is_some() {
            "Mass estimate with its projection bounds (Figs. 9, 20)".to_string()
        } else {
            "Mass estimate (Figs. 9, 20); projection bounds not recorded in this log".to_string()
        },
        svg::line_chart(&mc),
        NOT_RECORDED,
    ));
    figs.push(fig(
        "disturbance",
        "Robust term along thrust: ω̂ζ and δωζ (eq. 30; Fig. 16). The attitude axes' terms \
         run in the autopilot and are not recorded in this log",
        svg::line_chart(&chart(
            "disturbance estimate (ζ axis)",
            "m/s²",
            vec![
                Series::new(
                    "ω̂ζ",
                    BLUE,
                    d.adaptive
                        .iter()
                        .map(|a| (a.msg.t_s, a.msg.omega_hat.zeta))
                        .collect(),
                ),
                Series::new(
                    "δωζ",
                    ORANGE,
                    d.adaptive
                        .iter()
                        .map(|a| (a.msg.t_s, a.msg.delta_omega.zeta))
                        .collect(),
                )
                .dashed(),
            ],
            marks,
        )),
        NOT_RECORDED,
    ));
    figs.push(fig(
        "thrust",
        "Collective thrust sent with each attitude setpoint",
        svg::line_chart(&chart(
            "thrust setpoint",
            "N",
            vec![Series::new(
                "thrust",
                GREEN,
                d.setpoint
                    .iter()
                    .map(|s| (s.msg.t_s, s.msg.thrust_n))
                    .collect(),
            )],
            marks,
        )),
        NOT_RECORDED,
    ));

    figs
}

/// The loop's compute time and latencies, and the age of the mocap behind each setpoint.
fn timing(d: &FlightLogData, marks: &[f64]) -> Vec<Fig> {
    let mut figs = Vec::new();
    let compute: Vec<f64> = d.timing.iter().map(|t| t.msg.compute_us).collect();
    let lat = latency_us(d);
    figs.push(fig(
        "compute_hist",
        "Loop timing: tick compute time (frame receipt → outputs ready)",
        svg::histogram("tick compute time", "µs", &compute, BLUE),
        NOT_RECORDED,
    ));
    figs.push(fig(
        "latency_hist",
        "Latency: NatNet datagram read → SET_ATTITUDE_TARGET written",
        svg::histogram("read → setpoint latency", "µs", &lat, ORANGE),
        "not recorded in this log (no setpoint was sent)",
    ));
    let ages = timing_samples(d);
    figs.push(fig(
        "mocap_age_t",
        "Mocap age: camera mid-exposure → SET_ATTITUDE_TARGET written, and the reader's backlog",
        svg::line_chart(&chart(
            "age of the data behind each setpoint; longest socket-queue wait per tick",
            "ms",
            vec![
                Series::new(
                    "mocap age",
                    RED,
                    d.timing
                        .iter()
                        .filter_map(|t| t.msg.mocap_age_ms.map(|a| (t.msg.t_s, a)))
                        .collect(),
                ),
                Series::new(
                    "queue delay",
                    GREY,
                    d.timing
                        .iter()
                        .filter_map(|t| t.msg.queue_delay_us.map(|q| (t.msg.t_s, q * 1e-3)))
                        .collect(),
                ),
            ],
            marks,
        )),
        if ages.mocap_age_ms.is_empty() {
            "not recorded in this log (no setpoint was sent, or a log from before mocap ages)"
        } else {
            NOT_RECORDED
        },
    ));
    figs.push(fig(
        "compute_t",
        "Tick compute time over the flight",
        svg::line_chart(&chart(
            "tick compute time",
            "µs",
            vec![Series::new(
                "compute",
                GREY,
                d.timing
                    .iter()
                    .map(|t| (t.msg.t_s, t.msg.compute_us))
                    .collect(),
            )],
            marks,
        )),
        NOT_RECORDED,
    ));

    figs
}

/// The event timeline: runs of one kind of event folded into a bar.
fn events(d: &FlightLogData) -> Fig {
    let mut evs: Vec<(f64, u8, String)> = Vec::new();
    let mut bands: Vec<(f64, f64, u8, String)> = Vec::new();
    for (i, e, total, k) in event_kinds(d) {
        let text = format!("[{}] {}", e.name, readable(&e.message));
        if total > 2 * EVENTS_SHOWN && i > EVENTS_SHOWN && i <= total - EVENTS_SHOWN {
            // One bar for the run in the middle, from its first to its last event.
            match bands.iter_mut().find(|b| b.3 == k) {
                Some(b) => b.1 = e.t_s,
                None => bands.push((e.t_s, e.t_s, e.level, k)),
            }
        } else {
            evs.push((e.t_s, e.level, text));
        }
    }
    let bands: Vec<(f64, f64, u8, String)> = bands
        .into_iter()
        .map(|(a, b, l, k)| (a, b, l, format!("events like: {k}")))
        .collect();
    let (t0, t1) = d
        .timing
        .first()
        .zip(d.timing.last())
        .map_or((0.0, 0.0), |(a, b)| (a.msg.t_s, b.msg.t_s));
    fig(
        "events",
        "Event timeline (guards, mode changes, mission phases; hover a dot for its text)",
        svg::timeline("events", &evs, &bands, t0, t1),
        "no events in this log",
    )
}
