//! The review as one self-contained HTML document (no external references of any kind):
//! the log's completeness, the scorecard and where it came from, the paper's figures (and
//! the autopilot's own log beside them), the events folded into phases, the flight's
//! identity (git revision, model hash, config), the messages per topic and the writer's
//! closing record. The figures themselves are `figures.rs`'s; the inline script is the
//! check the browser test reads.

use std::collections::BTreeMap;
use std::fmt::Write;

use super::svg::esc;
use super::{
    CardOrigin, Fig, NOT_RECORDED, ReviewCard, ReviewError, autopilot, event_phases, figures,
    readable,
};
use crate::log::reader::{Completeness, FlightLogData};

pub(super) const STYLE: &str = "body{font-family:sans-serif;margin:24px auto;max-width:820px;color:#222}\
h1{font-size:22px}h2{font-size:17px;margin-top:28px;border-bottom:1px solid #ddd}\
table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ddd;padding:3px 8px;text-align:left}\
td.num{text-align:right;font-family:monospace}figure{margin:14px 0}figcaption{font-size:12px;color:#555}\
.missing{border:1px dashed #bbb;padding:8px;margin:14px 0;font-size:13px;color:#555}\
.warn{background:#fff3cd;border:1px solid #e0c060;padding:8px}.ok{color:#2a7a2a}\
pre{background:#f6f6f6;padding:8px;font-size:12px;overflow:auto;max-height:480px}";

/// The check the browser test reads: every `figure.plot` must hold an SVG with data marks
/// and a non-empty box; it writes the count into `#plot-check` and logs a console error for
/// each failure (a script error leaves the marker unwritten).
pub(super) const SCRIPT: &str = r#"(function(){
var figs=document.querySelectorAll('figure.plot');var drawn=0;
figs.forEach(function(f){var s=f.querySelector('svg');
var n=s?s.querySelectorAll('polyline,circle,rect').length:0;var b=s?s.getBBox():null;
if(s&&n>2&&b.width>0&&b.height>0){drawn++;f.setAttribute('data-drawn','yes');}
else{console.error('plot not drawn: '+f.id);}});
var p=document.getElementById('plot-check');
p.textContent='plots drawn: '+drawn+' of '+figs.length;
p.setAttribute('data-ok',(drawn===figs.length&&figs.length>0)?'yes':'no');
})();"#;

/// Each figure as a `figure.plot` (the browser check's target), or a box saying why not.
pub(super) fn push_figures(h: &mut String, figs: Vec<Fig>) {
    for f in figs {
        match f.svg {
            Ok(s) => {
                let _ = write!(
                    h,
                    "<figure class=\"plot\" id=\"fig-{}\">{s}<figcaption>{}</figcaption></figure>",
                    f.id,
                    esc(&f.caption)
                );
            }
            Err(why) => {
                let _ = write!(
                    h,
                    "<div class=\"missing\" id=\"fig-{}\"><b>{}</b>: {}</div>",
                    f.id,
                    esc(&f.caption),
                    esc(&why)
                );
            }
        }
    }
}

/// The whole report as one HTML document (no external references of any kind).
pub fn report_html(
    d: &FlightLogData,
    card: &Result<ReviewCard, ReviewError>,
    log_name: &str,
) -> String {
    report_html_with(d, card, log_name, None)
}

/// [`report_html`] with the autopilot's own log of the flight beside it.
pub fn report_html_with(
    d: &FlightLogData,
    card: &Result<ReviewCard, ReviewError>,
    log_name: &str,
    autopilot: Option<&autopilot::AutopilotSection>,
) -> String {
    let mut h = String::with_capacity(512 * 1024);
    head_html(&mut h, d, log_name);
    scorecard_html(&mut h, card);
    h.push_str("<h2>Figures</h2><p id=\"plot-check\" data-ok=\"pending\">plots: checking…</p>");
    push_figures(&mut h, figures(d));
    if let Some(a) = autopilot {
        autopilot::section_html(&mut h, &a.path, &a.result);
        push_figures(&mut h, a.figures(d));
    }
    events_html(&mut h, d);
    flight_html(&mut h, d);
    let _ = write!(h, "<script>{SCRIPT}</script></body></html>");
    h
}

/// The title, the log's name and what it holds, and warnings about a log that is not
/// whole (not closed, truncated, messages that did not decode).
fn head_html(h: &mut String, d: &FlightLogData, log_name: &str) {
    let scen = d.meta.get("scenario").map(String::as_str).unwrap_or("?");
    let _ = write!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>Flight review: {}</title><style>{STYLE}</style></head><body>",
        esc(scen)
    );
    let _ = write!(
        h,
        "<h1>Flight review: {}</h1><p>Log <code>{}</code>, {}.</p>",
        esc(scen),
        esc(log_name),
        esc(&d.describe())
    );
    match d.completeness() {
        Completeness::Complete => {}
        Completeness::NotClosed => h.push_str(
            "<p class=\"warn\">The writer did not close this log: it may end early. Everything below is what could be read.</p>",
        ),
        Completeness::Truncated {
            valid_bytes,
            file_bytes,
            reason,
        } => {
            let _ = write!(
                h,
                "<p class=\"warn\">TRUNCATED log: {valid_bytes} of {file_bytes} bytes readable (stopped at: {}). Everything below is what could be read.</p>",
                esc(reason)
            );
        }
    }
    if !d.undecodable.is_empty() {
        let list: Vec<String> = d
            .undecodable
            .iter()
            .map(|(k, v)| format!("{k}: {v}"))
            .collect();
        let _ = write!(
            h,
            "<p class=\"warn\">Messages that did not decode (left out): {}</p>",
            esc(&list.join(", "))
        );
    }
}

/// The scorecard as a table, with where it came from (the simulator's records, checked
/// against the stored card, or the companion's channels alone).
fn scorecard_html(h: &mut String, card: &Result<ReviewCard, ReviewError>) {
    h.push_str("<h2>Scorecard</h2>");
    match card {
        Ok(c) => {
            match &c.origin {
                CardOrigin::Sitl {
                    disagreements,
                    stored,
                } => {
                    if disagreements.is_empty() {
                        h.push_str("<p class=\"ok\">Recomputed from the simulator's records in this log; equal, key by key, to the scorecard <code>osprey sitl</code> printed for this flight.</p>");
                    } else {
                        let _ = write!(
                            h,
                            "<p class=\"warn\">Recomputed from the simulator's records; it differs from the scorecard stored by <code>osprey sitl</code>{}: {}</p>",
                            if stored.is_some() { "" } else { " (none stored)" },
                            esc(&disagreements.join("; "))
                        );
                    }
                }
                CardOrigin::FromLog { .. } => h.push_str(
                    "<p>From the companion's channels, with the mocap pose as the truth (no simulator records in this log); keys the log cannot determine say so.</p>",
                ),
            }
            h.push_str("<table><tr><th>key</th><th>value</th></tr>");
            for (k, v) in c.rows() {
                let _ = write!(h, "<tr><td>{k}</td><td class=\"num\">{}</td></tr>", esc(&v));
            }
            h.push_str("</table>");
        }
        Err(e) => {
            let _ = write!(
                h,
                "<p class=\"warn\">No scorecard: {}</p>",
                esc(&e.to_string())
            );
        }
    }
}

/// The events table, one row per phase ([`event_phases`]).
fn events_html(h: &mut String, d: &FlightLogData) {
    h.push_str("<h2>Events</h2>");
    if d.events.is_empty() {
        h.push_str("<p>No events in this log.</p>");
    } else {
        let phases = event_phases(d);
        let _ = write!(
            h,
            "<p>{} events in {} rows: a run of events of one kind (the same words but for \
             their numbers, e.g. the arm's goals of a mission's tasks) is one phase, shown by \
             its first and last.</p>",
            d.events.len(),
            phases.len()
        );
        h.push_str("<table id=\"events\"><tr><th>t (s)</th><th>level</th><th>source</th><th>message</th></tr>");
        for p in &phases {
            let lvl = ["?", "debug", "info", "warning", "error", "fatal"]
                .get(usize::from(p.first.level))
                .copied()
                .unwrap_or("?");
            let (t, msg) = match p.last {
                Some(last) => (
                    format!("{:.3}–{:.3}", p.first.t_s, last.t_s),
                    format!(
                        "{} … ({} like it; the last: {})",
                        readable(&p.first.message),
                        p.count,
                        readable(&last.message)
                    ),
                ),
                None => (
                    format!("{:.3}", p.first.t_s),
                    readable(&p.first.message).into_owned(),
                ),
            };
            let _ = write!(
                h,
                "<tr><td class=\"num\">{t}</td><td>{lvl}</td><td>{}</td><td>{}</td></tr>",
                esc(&p.first.name),
                esc(&msg)
            );
        }
        h.push_str("</table>");
    }
}

/// The flight's identity (revision, version, model hash, scenario, SITL setup), the
/// messages per topic, the writer's closing record and the effective config.
fn flight_html(h: &mut String, d: &FlightLogData) {
    h.push_str("<h2>Flight</h2><table>");
    let get = |k: &str| {
        d.meta
            .get(k)
            .filter(|v| !v.is_empty())
            .cloned()
            .unwrap_or_else(|| NOT_RECORDED.to_string())
    };
    for k in [
        "git_rev",
        "osprey_version",
        "model_sha256",
        "scenario",
        "mode",
        "created_utc",
        "format_version",
    ] {
        let _ = write!(h, "<tr><td>{k}</td><td>{}</td></tr>", esc(&get(k)));
    }
    if let Some(s) = &d.sitl {
        for k in ["controller", "gains", "attitude", "autopilot", "seed"] {
            if let Some(v) = s.get(k) {
                let _ = write!(h, "<tr><td>sitl {k}</td><td>{}</td></tr>", esc(v));
            }
        }
    }
    h.push_str(
        "</table><h2>Messages per topic</h2><table><tr><th>topic</th><th>messages</th></tr>",
    );
    let counts: BTreeMap<&String, &u64> = d.counts.iter().collect();
    for (k, v) in counts {
        let _ = write!(h, "<tr><td>{}</td><td class=\"num\">{v}</td></tr>", esc(k));
    }
    h.push_str("</table>");
    if let Some(end) = &d.end {
        h.push_str("<h2>Writer's closing record</h2><table>");
        for (k, v) in end {
            let _ = write!(
                h,
                "<tr><td>{}</td><td class=\"num\">{}</td></tr>",
                esc(k),
                esc(v)
            );
        }
        h.push_str("</table>");
    }
    let _ = write!(
        h,
        "<h2>Effective config</h2><pre>{}</pre>",
        esc(&get("config_toml"))
    );
}
