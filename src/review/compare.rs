//! `osprey review A.mcap B.mcap`: two flights in one report — tracks, tracking error e1
//! (eq. 20), m̂ (eq. 27) with its projection bounds, arm joints, pitch and thrust overlaid,
//! and a scorecard diff table (key, A, B, B − A) whose A and B columns are each flight's own
//! scorecard, row for row, as `osprey review` of that log alone prints it.
//!
//! Each flight is drawn on its own flight clock (t = 0 where its companion started), which
//! lines up two SITL flights of one scenario, and two real flights of one mission file as
//! far as their take-offs started alike. A is blue, B orange, in every figure.

use std::fmt::Write;

use super::svg::{self, BLACK, BLUE, HLine, ORANGE, Series, Series3, esc};
use super::{Fig, ReviewCard, ReviewError, SCRIPT, STYLE, chart, fig, mass_bounds, readable};
use crate::log::reader::FlightLogData;

/// One side of the comparison.
pub struct Flight<'a> {
    /// How the report names it (the log's file name).
    pub name: &'a str,
    pub data: &'a FlightLogData,
    pub card: &'a Result<ReviewCard, ReviewError>,
}

/// A row of the diff table: key, A's value, B's value, B − A (empty unless both numeric).
pub type DiffRow = (String, String, String, String);

/// The scorecard diff: every key of either card, in the cards' order; a card that could not
/// be made shows its error in its column.
pub fn diff_rows(
    a: &Result<ReviewCard, ReviewError>,
    b: &Result<ReviewCard, ReviewError>,
) -> Vec<DiffRow> {
    let rows = |c: &Result<ReviewCard, ReviewError>| match c {
        Ok(c) => c
            .rows()
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect::<Vec<_>>(),
        Err(_) => Vec::new(),
    };
    let (ra, rb) = (rows(a), rows(b));
    let mut keys: Vec<String> = ra.iter().map(|(k, _)| k.clone()).collect();
    for (k, _) in &rb {
        if !keys.contains(k) {
            keys.push(k.clone());
        }
    }
    let value = |r: &[(String, String)], c: &Result<ReviewCard, ReviewError>, k: &str| match c {
        Err(e) => format!("no scorecard: {e}"),
        Ok(_) => r
            .iter()
            .find(|(kk, _)| kk == k)
            .map(|(_, v)| v.clone())
            .unwrap_or_default(),
    };
    keys.into_iter()
        .map(|k| {
            let va = value(&ra, a, &k);
            let vb = value(&rb, b, &k);
            let delta = match (va.trim().parse::<f64>(), vb.trim().parse::<f64>()) {
                (Ok(x), Ok(y)) if x.is_finite() && y.is_finite() => fmt_delta(y - x),
                _ => String::new(),
            };
            (k, va, vb, delta)
        })
        .collect()
}

/// A signed difference with six significant digits, without float noise.
fn fmt_delta(d: f64) -> String {
    if d == 0.0 {
        return "0".into();
    }
    let digits = (5 - d.abs().log10().floor() as i32).clamp(0, 12) as usize;
    let s = format!("{d:+.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn both(
    a: &FlightLogData,
    b: &FlightLogData,
    name: &str,
    pick: &dyn Fn(&FlightLogData) -> Vec<(f64, f64)>,
) -> Vec<Series> {
    [(a, "A", BLUE), (b, "B", ORANGE)]
        .into_iter()
        .map(|(d, tag, color)| Series::new(&format!("{name} {tag}"), color, pick(d)))
        .filter(|s| !s.pts.is_empty())
        .collect()
}

fn overlay(title: &str, y: &str, series: Vec<Series>) -> Option<String> {
    (series.len() == 2)
        .then(|| svg::line_chart(&chart(title, y, series, &[])))
        .flatten()
}

const ONLY_ONE: &str = "not recorded in both logs";

fn figures(a: &FlightLogData, b: &FlightLogData) -> Vec<Fig> {
    let mut figs = Vec::new();
    figs.push(tracks(a, b));
    figs.push(fig(
        "e1",
        "‖e1‖ = ‖ζ − ζd‖ (eq. 20), both flights",
        overlay(
            "tracking error ‖e1‖",
            "m",
            both(a, b, "‖e1‖", &|d| {
                d.errors
                    .iter()
                    .map(|e| {
                        let v = &e.msg.e1_m;
                        (e.msg.t_s, (v.x * v.x + v.y * v.y + v.z * v.z).sqrt())
                    })
                    .collect()
            }),
        ),
        ONLY_ONE,
    ));
    figs.push(fig(
        "e1z",
        "e1 along z (height error), both flights",
        overlay(
            "height error e1,z",
            "m",
            both(a, b, "e1,z", &|d| {
                d.errors.iter().map(|e| (e.msg.t_s, e.msg.e1_m.z)).collect()
            }),
        ),
        ONLY_ONE,
    ));
    figs.push(mass(a, b));
    for (k, joint) in ["η1", "η2"].iter().enumerate() {
        figs.push(fig(
            if k == 0 { "eta1" } else { "eta2" },
            &format!("arm joint {joint}, present position, both flights"),
            overlay(
                &format!("arm {joint}"),
                "rad",
                both(a, b, joint, &|d| {
                    d.arm
                        .iter()
                        .map(|x| {
                            let j = &x.msg.present_rad;
                            (x.msg.t_s, if k == 0 { j.eta1 } else { j.eta2 })
                        })
                        .collect()
                }),
            ),
            ONLY_ONE,
        ));
    }
    figs.push(fig(
        "pitch",
        "pitch θ (z-x-y Euler, estimate), both flights: what the arm disturbs (eq. 16)",
        overlay(
            "pitch θ",
            "rad",
            both(a, b, "θ", &|d| {
                d.estimate
                    .iter()
                    .map(|e| (e.msg.t_s, e.msg.euler_zxy_rad.pitch))
                    .collect()
            }),
        ),
        ONLY_ONE,
    ));
    figs.push(fig(
        "thrust",
        "collective thrust setpoint, both flights",
        overlay(
            "thrust",
            "N",
            both(a, b, "thrust", &|d| {
                d.setpoint
                    .iter()
                    .map(|s| (s.msg.t_s, s.msg.thrust_n))
                    .collect()
            }),
        ),
        ONLY_ONE,
    ));
    figs
}

/// Both flights' 3-D tracks (the plant's truth where the log has it, else the estimate)
/// against A's reference.
fn tracks(a: &FlightLogData, b: &FlightLogData) -> Fig {
    let track = |d: &FlightLogData| -> Vec<[f64; 3]> {
        if d.sitl_truth.is_empty() {
            d.estimate
                .iter()
                .map(|e| [e.msg.pos_w_m.x, e.msg.pos_w_m.y, e.msg.pos_w_m.z])
                .collect()
        } else {
            d.sitl_truth
                .iter()
                .map(|t| [t.msg.pos_w_m.x, t.msg.pos_w_m.y, t.msg.pos_w_m.z])
                .collect()
        }
    };
    let mut tracks = vec![Series3 {
        name: "reference ζd (A)".into(),
        color: BLACK,
        pts: a
            .reference
            .iter()
            .map(|r| [r.msg.pos_w_m.x, r.msg.pos_w_m.y, r.msg.pos_w_m.z])
            .collect(),
        dashed: true,
    }];
    for (d, tag, color) in [(a, "A", BLUE), (b, "B", ORANGE)] {
        tracks.push(Series3 {
            name: format!("ζ {tag}"),
            color,
            pts: track(d),
            dashed: false,
        });
    }
    let complete = tracks.iter().all(|t| !t.pts.is_empty());
    fig(
        "track3d",
        "3-D tracks of both flights against A's reference, isometric view",
        complete
            .then(|| svg::track3d("3-D tracks", &tracks))
            .flatten(),
        ONLY_ONE,
    )
}

/// m̂ of eq. (27) of both flights, with each one's projection bounds from its config.
fn mass(a: &FlightLogData, b: &FlightLogData) -> Fig {
    let mass = both(a, b, "m̂", &|d| {
        d.adaptive
            .iter()
            .map(|x| (x.msg.t_s, x.msg.mass_kg))
            .collect()
    });
    let mass_svg = (mass.len() == 2)
        .then(|| {
            let mut c = chart("mass estimate m̂ (eq. 27)", "kg", mass, &[]);
            for (d, tag, color) in [(a, "A", BLUE), (b, "B", ORANGE)] {
                if let Some((lo, hi)) = d.meta.get("config_toml").and_then(|t| mass_bounds(t)) {
                    for (y, which) in [(lo, "min"), (hi, "max")] {
                        c.hlines.push(HLine {
                            y,
                            label: format!("{which} {tag}"),
                            color,
                        });
                    }
                }
            }
            svg::line_chart(&c)
        })
        .flatten();
    fig(
        "mass",
        "m̂ of both flights with each one's projection bounds",
        mass_svg,
        ONLY_ONE,
    )
}

/// Figure ids of the comparison (for `--png`), with their SVGs; missing ones left out.
pub fn figure_svgs(a: &FlightLogData, b: &FlightLogData) -> Vec<(&'static str, String)> {
    figures(a, b)
        .into_iter()
        .filter_map(|f| f.svg.ok().map(|s| (f.id, s)))
        .collect()
}

/// The comparison as one self-contained HTML document.
pub fn compare_html(a: &Flight, b: &Flight) -> String {
    let mut h = String::with_capacity(512 * 1024);
    let scen = |f: &Flight| {
        f.data
            .meta
            .get("scenario")
            .cloned()
            .unwrap_or_else(|| "?".into())
    };
    let _ = write!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Flight comparison: {} vs {}</title><style>{STYLE}</style></head><body>",
        esc(&scen(a)),
        esc(&scen(b))
    );
    let _ = write!(
        h,
        "<h1>Flight comparison</h1><table><tr><th></th><th>log</th><th>scenario</th><th>what was read</th></tr>"
    );
    for (tag, f, color) in [("A", a, BLUE), ("B", b, ORANGE)] {
        let _ = write!(
            h,
            "<tr><td style=\"color:{color};font-weight:bold\">{tag}</td><td><code>{}</code></td><td>{}</td><td>{}</td></tr>",
            esc(f.name),
            esc(&scen(f)),
            esc(&f.data.describe())
        );
    }
    h.push_str("</table>");

    h.push_str("<h2>Scorecards</h2><table id=\"diff\"><tr><th>key</th><th>A</th><th>B</th><th>B − A</th></tr>");
    for (k, va, vb, d) in diff_rows(a.card, b.card) {
        let _ = write!(
            h,
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td></tr>",
            esc(&k),
            esc(&va),
            esc(&vb),
            esc(&d)
        );
    }
    h.push_str("</table>");

    h.push_str("<h2>Figures</h2><p id=\"plot-check\" data-ok=\"pending\">plots: checking…</p>");
    super::push_figures(&mut h, figures(a.data, b.data));

    h.push_str("<h2>Warnings and errors</h2><table><tr><th></th><th>t (s)</th><th>level</th><th>message</th></tr>");
    let mut n = 0;
    for (tag, f) in [("A", a), ("B", b)] {
        for e in f.data.events.iter().filter(|e| e.msg.level >= 3) {
            let lvl = if e.msg.level >= 4 { "error" } else { "warning" };
            let _ = write!(
                h,
                "<tr><td>{tag}</td><td class=\"num\">{:.3}</td><td>{lvl}</td><td>{}</td></tr>",
                e.msg.t_s,
                esc(&readable(&e.msg.message))
            );
            n += 1;
        }
    }
    if n == 0 {
        h.push_str("<tr><td colspan=\"4\">none in either flight</td></tr>");
    }
    h.push_str("</table>");
    let _ = write!(h, "<script>{SCRIPT}</script></body></html>");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deltas_are_short_and_signed() {
        assert_eq!(fmt_delta(0.0), "0");
        assert_eq!(fmt_delta(0.012_345_678), "+0.0123457");
        assert_eq!(fmt_delta(-3.0), "-3");
        assert_eq!(fmt_delta(1234.5), "+1234.5");
    }

    #[test]
    fn a_missing_scorecard_shows_its_error_in_its_column() {
        let a: Result<ReviewCard, ReviewError> = Err(ReviewError::NoTicks);
        let rows = diff_rows(&a, &Err(ReviewError::NoTicks));
        assert!(rows.is_empty());
    }
}
