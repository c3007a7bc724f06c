//! Plot primitives for the review report: line charts, histograms, an oblique 3-D track
//! and an event timeline, each a self-contained `<svg>` string (no script, no fonts beyond
//! the browser's sans-serif, no external references).
//!
//! Long series are reduced per pixel column to their first, minimum, maximum and last
//! point, so a 10-minute flight at 120 Hz draws the same envelope as the raw samples in a
//! few hundred kB. Non-finite samples break the line rather than draw to a made-up value.

use std::fmt::Write;

pub const W: f64 = 760.0;
pub const H: f64 = 230.0;
const ML: f64 = 62.0;
const MR: f64 = 14.0;
const MT: f64 = 26.0;
const MB: f64 = 38.0;

/// Colours that stay apart for the usual colour-vision deficiencies (Okabe–Ito).
pub const BLUE: &str = "#0072b2";
pub const ORANGE: &str = "#e69f00";
pub const GREEN: &str = "#009e73";
pub const RED: &str = "#d55e00";
pub const PURPLE: &str = "#cc79a7";
pub const GREY: &str = "#777777";
pub const BLACK: &str = "#222222";

/// XML text escape.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

pub struct Series {
    pub name: String,
    pub color: &'static str,
    pub pts: Vec<(f64, f64)>,
    pub dashed: bool,
}

impl Series {
    pub fn new(name: &str, color: &'static str, pts: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            color,
            pts,
            dashed: false,
        }
    }

    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// A horizontal line across the chart (a projection bound).
pub struct HLine {
    pub y: f64,
    pub label: String,
    pub color: &'static str,
}

pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub hlines: Vec<HLine>,
    /// Vertical markers (event times).
    pub vmarks: Vec<f64>,
}

/// "Nice" tick positions covering [lo, hi].
pub fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).abs().max(1e-12);
    let raw = span / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 && out.len() < 50 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" { "0".into() } else { s.into() }
    }
}

/// Finite min/max over the series' y and the lines, with a margin; `None` if nothing is.
fn y_range(series: &[Series], hlines: &[HLine]) -> Option<(f64, f64)> {
    let ys = series
        .iter()
        .flat_map(|s| s.pts.iter().map(|p| p.1))
        .chain(hlines.iter().map(|h| h.y))
        .filter(|y| y.is_finite());
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    if !lo.is_finite() {
        return None;
    }
    let pad = ((hi - lo) * 0.06).max(1e-9 + 1e-3 * hi.abs().max(lo.abs()));
    Some((lo - pad, hi + pad))
}

fn x_range(series: &[Series]) -> Option<(f64, f64)> {
    let (lo, hi) = series
        .iter()
        .flat_map(|s| s.pts.iter().map(|p| p.0))
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if !lo.is_finite() {
        return None;
    }
    Some(if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, lo + 0.5)
    })
}

/// Per pixel column: first, min, max, last (in time order), so the envelope survives.
pub fn decimate(pts: &[(f64, f64)], x0: f64, x1: f64, cols: usize) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    let span = (x1 - x0).max(1e-12);
    let mut bucket: Option<usize> = None;
    let mut group: Vec<(f64, f64)> = Vec::new();
    let flush = |group: &mut Vec<(f64, f64)>, cur: &mut Vec<(f64, f64)>| {
        if group.len() <= 4 {
            cur.append(group);
            return;
        }
        let first = group[0];
        let last = group[group.len() - 1];
        let (mut mn, mut mx) = (first, first);
        for p in group.iter() {
            if p.1 < mn.1 {
                mn = *p;
            }
            if p.1 > mx.1 {
                mx = *p;
            }
        }
        let mut four = vec![first, mn, mx, last];
        four.sort_by(|a, b| a.0.total_cmp(&b.0));
        four.dedup();
        cur.extend(four);
        group.clear();
    };
    for &(x, y) in pts {
        if !(x.is_finite() && y.is_finite()) {
            flush(&mut group, &mut cur);
            if !cur.is_empty() {
                runs.push(std::mem::take(&mut cur));
            }
            bucket = None;
            continue;
        }
        let b = (((x - x0) / span) * cols as f64).floor().max(0.0) as usize;
        if bucket != Some(b) {
            flush(&mut group, &mut cur);
            bucket = Some(b);
        }
        group.push((x, y));
    }
    flush(&mut group, &mut cur);
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

fn frame(out: &mut String, title: &str, w: f64, h: f64) {
    let _ = write!(
        out,
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}" font-family="sans-serif" font-size="11"><rect width="{w}" height="{h}" fill="#ffffff"/><text x="{x}" y="16" font-size="13" font-weight="bold">{t}</text>"##,
        x = ML,
        t = esc(title)
    );
}

/// A line chart; `None` if no series has a finite sample (the caller says what is missing).
pub fn line_chart(c: &Chart) -> Option<String> {
    let (x0, x1) = x_range(&c.series)?;
    let (y0, y1) = y_range(&c.series, &c.hlines)?;
    let pw = W - ML - MR;
    let ph = H - MT - MB;
    let sx = |x: f64| ML + (x - x0) / (x1 - x0) * pw;
    let sy = |y: f64| MT + ph - (y - y0) / (y1 - y0) * ph;
    let mut o = String::with_capacity(16 * 1024);
    frame(&mut o, &c.title, W, H);
    // Grid and ticks.
    for t in ticks(x0, x1, 8) {
        let x = sx(t);
        let _ = write!(
            o,
            r##"<line x1="{x:.1}" y1="{MT}" x2="{x:.1}" y2="{b:.1}" stroke="#e4e4e4"/><text x="{x:.1}" y="{ty:.1}" text-anchor="middle">{l}</text>"##,
            b = MT + ph,
            ty = MT + ph + 14.0,
            l = fmt_tick(t)
        );
    }
    for t in ticks(y0, y1, 5) {
        let y = sy(t);
        let _ = write!(
            o,
            r##"<line x1="{ML}" y1="{y:.1}" x2="{r:.1}" y2="{y:.1}" stroke="#e4e4e4"/><text x="{tx:.1}" y="{yy:.1}" text-anchor="end">{l}</text>"##,
            r = ML + pw,
            tx = ML - 5.0,
            yy = y + 4.0,
            l = fmt_tick(t)
        );
    }
    let _ = write!(
        o,
        r##"<rect x="{ML}" y="{MT}" width="{pw:.1}" height="{ph:.1}" fill="none" stroke="#999999"/><text x="{cx:.1}" y="{by:.1}" text-anchor="middle">{xl}</text><text transform="translate(13 {cy:.1}) rotate(-90)" text-anchor="middle">{yl}</text>"##,
        cx = ML + pw / 2.0,
        by = H - 6.0,
        cy = MT + ph / 2.0,
        xl = esc(&c.x_label),
        yl = esc(&c.y_label)
    );
    for &t in &c.vmarks {
        if t >= x0 && t <= x1 {
            let x = sx(t);
            let _ = write!(
                o,
                r##"<line class="event" x1="{x:.1}" y1="{MT}" x2="{x:.1}" y2="{b:.1}" stroke="#bbbbbb" stroke-dasharray="2 3"/>"##,
                b = MT + ph
            );
        }
    }
    for h in &c.hlines {
        let y = sy(h.y);
        let _ = write!(
            o,
            r##"<line class="bound" x1="{ML}" y1="{y:.1}" x2="{r:.1}" y2="{y:.1}" stroke="{c}" stroke-width="1.2" stroke-dasharray="6 4"/><text x="{tx:.1}" y="{ty:.1}" text-anchor="end" fill="{c}">{l}</text>"##,
            r = ML + pw,
            c = h.color,
            tx = ML + pw - 4.0,
            ty = y - 3.0,
            l = esc(&h.label)
        );
    }
    let cols = pw as usize;
    for s in &c.series {
        for run in decimate(&s.pts, x0, x1, cols) {
            let mut d = String::with_capacity(run.len() * 14);
            // Points that land on the same tenth of a pixel as the previous one add nothing.
            let mut last = String::new();
            for (x, y) in &run {
                let p = format!("{:.1},{:.1} ", sx(*x), sy(*y));
                if p != last {
                    d.push_str(&p);
                    last = p;
                }
            }
            let dash = if s.dashed {
                r#" stroke-dasharray="5 3""#
            } else {
                ""
            };
            if run.len() == 1 {
                let (x, y) = run[0];
                let _ = write!(
                    o,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="1.5" fill="{}"/>"#,
                    sx(x),
                    sy(y),
                    s.color
                );
            } else {
                let _ = write!(
                    o,
                    r#"<polyline fill="none" stroke="{}" stroke-width="1.3"{dash} points="{}"/>"#,
                    s.color,
                    d.trim_end()
                );
            }
        }
    }
    // Legend.
    let mut lx = ML + 8.0;
    for s in &c.series {
        let _ = write!(
            o,
            r#"<line x1="{lx:.1}" y1="{y:.1}" x2="{x2:.1}" y2="{y:.1}" stroke="{c}" stroke-width="2"{dash}/><text x="{tx:.1}" y="{ty:.1}">{n}</text>"#,
            y = MT + 10.0,
            x2 = lx + 16.0,
            c = s.color,
            dash = if s.dashed {
                r#" stroke-dasharray="4 2""#
            } else {
                ""
            },
            tx = lx + 20.0,
            ty = MT + 14.0,
            n = esc(&s.name)
        );
        lx += 30.0 + 6.5 * s.name.chars().count() as f64;
    }
    o.push_str("</svg>");
    Some(o)
}

/// A histogram of the finite values; `None` if there are none. The 99th percentile caps
/// the range (values beyond it are counted in the last bin, which the title says).
pub fn histogram(title: &str, x_label: &str, values: &[f64], color: &str) -> Option<String> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let lo = v[0];
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    let cap = at(0.99);
    let (p50, p99) = (at(0.5), at(0.99));
    let hi = if cap > lo { cap } else { lo + 1.0 };
    let bins = 40usize;
    let mut counts = vec![0u64; bins];
    let mut over = 0u64;
    for x in &v {
        let b = ((x - lo) / (hi - lo) * bins as f64).floor() as usize;
        if *x > hi {
            over += 1;
        }
        counts[b.min(bins - 1)] += 1;
    }
    let cmax = counts.iter().copied().max().unwrap_or(1).max(1) as f64;
    let pw = W - ML - MR;
    let ph = H - MT - MB;
    let mut o = String::new();
    let title = if over > 0 {
        format!("{title}: p50 {p50:.0}, p99 {p99:.0} ({over} samples above p99 in the last bin)")
    } else {
        format!("{title}: p50 {p50:.0}, p99 {p99:.0}")
    };
    frame(&mut o, &title, W, H);
    let bw = pw / bins as f64;
    for (i, c) in counts.iter().enumerate() {
        let h = *c as f64 / cmax * ph;
        let _ = write!(
            o,
            r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{color}"/>"#,
            ML + i as f64 * bw + 0.5,
            MT + ph - h,
            (bw - 1.0).max(0.5),
            h
        );
    }
    for t in ticks(lo, hi, 8) {
        let x = ML + (t - lo) / (hi - lo) * pw;
        let _ = write!(
            o,
            r#"<text x="{x:.1}" y="{y:.1}" text-anchor="middle">{l}</text>"#,
            y = MT + ph + 14.0,
            l = fmt_tick(t)
        );
    }
    for t in ticks(0.0, cmax, 4) {
        let y = MT + ph - t / cmax * ph;
        let _ = write!(
            o,
            r#"<text x="{x:.1}" y="{yy:.1}" text-anchor="end">{l}</text>"#,
            x = ML - 5.0,
            yy = y + 4.0,
            l = fmt_tick(t)
        );
    }
    let _ = write!(
        o,
        r##"<rect x="{ML}" y="{MT}" width="{pw:.1}" height="{ph:.1}" fill="none" stroke="#999999"/><text x="{cx:.1}" y="{by:.1}" text-anchor="middle">{xl}</text><text transform="translate(13 {cy:.1}) rotate(-90)" text-anchor="middle">ticks</text></svg>"##,
        cx = ML + pw / 2.0,
        by = H - 6.0,
        cy = MT + ph / 2.0,
        xl = esc(x_label)
    );
    Some(o)
}

pub struct Series3 {
    pub name: String,
    pub color: &'static str,
    pub pts: Vec<[f64; 3]>,
    pub dashed: bool,
}

/// An oblique (isometric) view of 3-D tracks with the bounding box's floor and axes drawn;
/// `None` if no track has a finite point.
pub fn track3d(title: &str, tracks: &[Series3]) -> Option<String> {
    let (w, h) = (W, 420.0);
    let view = IsoView::fit(tracks, w, h)?;
    let mut o = String::new();
    frame(&mut o, title, w, h);
    view.box_svg(&mut o);
    for t in tracks {
        view.track_svg(&mut o, t);
    }
    let mut lx = 30.0;
    for t in tracks {
        let _ = write!(
            o,
            r#"<line x1="{lx:.1}" y1="{y:.1}" x2="{x2:.1}" y2="{y:.1}" stroke="{c}" stroke-width="2"/><text x="{tx:.1}" y="{ty:.1}">{n}</text>"#,
            y = h - 14.0,
            x2 = lx + 16.0,
            c = t.color,
            tx = lx + 20.0,
            ty = h - 10.0,
            n = esc(&t.name)
        );
        lx += 40.0 + 6.5 * t.name.chars().count() as f64;
    }
    o.push_str("</svg>");
    Some(o)
}

/// Isometric: x to the lower right, y to the upper right, z up (world z-up, DESIGN.md).
fn iso_proj(p: [f64; 3]) -> (f64, f64) {
    let (c30, s30) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
    (p[0] * c30 - p[1] * c30, -(p[2]) - p[0] * s30 - p[1] * s30)
}

/// [`track3d`]'s view: the tracks' bounding box, projected and scaled into the figure.
struct IsoView {
    lo: [f64; 3],
    hi: [f64; 3],
    /// The projected box's top-left corner, the scale (px per m) and the pixel origin.
    u0: f64,
    v0: f64,
    s: f64,
    ox: f64,
    oy: f64,
}

impl IsoView {
    /// The view of every finite point of `tracks` in a `w` × `h` figure (each side of the
    /// box at least 5 cm); `None` without a finite point.
    fn fit(tracks: &[Series3], w: f64, h: f64) -> Option<Self> {
        let fin: Vec<[f64; 3]> = tracks
            .iter()
            .flat_map(|t| t.pts.iter().copied())
            .filter(|p| p.iter().all(|v| v.is_finite()))
            .collect();
        if fin.is_empty() {
            return None;
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &fin {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        for k in 0..3 {
            if hi[k] - lo[k] < 0.05 {
                let c = (hi[k] + lo[k]) / 2.0;
                lo[k] = c - 0.025;
                hi[k] = c + 0.025;
            }
        }
        let corners: Vec<(f64, f64)> = (0..8)
            .map(|i| {
                iso_proj([
                    if i & 1 == 0 { lo[0] } else { hi[0] },
                    if i & 2 == 0 { lo[1] } else { hi[1] },
                    if i & 4 == 0 { lo[2] } else { hi[2] },
                ])
            })
            .collect();
        let (u0, u1, v0, v1) = corners.iter().fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), (u, v)| (a.min(*u), b.max(*u), c.min(*v), d.max(*v)),
        );
        let s = ((w - 60.0) / (u1 - u0)).min((h - 70.0) / (v1 - v0));
        Some(Self {
            lo,
            hi,
            u0,
            v0,
            s,
            ox: 30.0 + ((w - 60.0) - s * (u1 - u0)) / 2.0,
            oy: 40.0 + ((h - 70.0) - s * (v1 - v0)) / 2.0,
        })
    }

    fn to_px(&self, p: [f64; 3]) -> (f64, f64) {
        let (u, v) = iso_proj(p);
        (
            self.ox + (u - self.u0) * self.s,
            self.oy + (v - self.v0) * self.s,
        )
    }

    /// The box's floor, the vertical edges at its corners and the axis labels with ranges.
    fn box_svg(&self, o: &mut String) {
        let (lo, hi) = (self.lo, self.hi);
        // Floor of the box and the vertical edges at its near corners.
        let floor = [
            [lo[0], lo[1], lo[2]],
            [hi[0], lo[1], lo[2]],
            [hi[0], hi[1], lo[2]],
            [lo[0], hi[1], lo[2]],
        ];
        let mut d = String::new();
        for p in floor.iter().chain(std::iter::once(&floor[0])) {
            let (x, y) = self.to_px(*p);
            let _ = write!(d, "{x:.1},{y:.1} ");
        }
        let _ = write!(
            o,
            r##"<polyline fill="#f4f4f4" stroke="#aaaaaa" points="{}"/>"##,
            d.trim_end()
        );
        for c in &floor {
            let (x0, y0) = self.to_px(*c);
            let (x1, y1) = self.to_px([c[0], c[1], hi[2]]);
            let _ = write!(
                o,
                r##"<line x1="{x0:.1}" y1="{y0:.1}" x2="{x1:.1}" y2="{y1:.1}" stroke="#dddddd"/>"##
            );
        }
        // Axis labels with the ranges.
        let label = |o: &mut String, p: [f64; 3], text: String| {
            let (x, y) = self.to_px(p);
            let _ = write!(
                o,
                r##"<text x="{x:.1}" y="{y:.1}" fill="#555555">{}</text>"##,
                esc(&text)
            );
        };
        label(
            o,
            [hi[0], lo[1], lo[2]],
            format!("x {:.2}…{:.2} m", lo[0], hi[0]),
        );
        label(
            o,
            [lo[0], hi[1], lo[2]],
            format!("y {:.2}…{:.2} m", lo[1], hi[1]),
        );
        label(
            o,
            [lo[0], lo[1], hi[2]],
            format!("z {:.2}…{:.2} m", lo[2], hi[2]),
        );
    }

    /// One track as polylines, broken where it is not finite.
    fn track_svg(&self, o: &mut String, t: &Series3) {
        let pts2: Vec<(f64, f64)> = t
            .pts
            .iter()
            .map(|p| {
                if p.iter().all(|v| v.is_finite()) {
                    self.to_px(*p)
                } else {
                    (f64::NAN, f64::NAN)
                }
            })
            .collect();
        // Decimate along the path index (screen space is already what matters).
        let step = (pts2.len() / 1500).max(1);
        let mut d = String::new();
        let dash = if t.dashed {
            r#" stroke-dasharray="5 3""#
        } else {
            ""
        };
        let emit = |d: &mut String, o: &mut String| {
            if d.len() > 8 {
                let _ = write!(
                    o,
                    r#"<polyline fill="none" stroke="{}" stroke-width="1.3"{dash} points="{}"/>"#,
                    t.color,
                    d.trim_end()
                );
            }
            d.clear();
        };
        let mut last = String::new();
        for (x, y) in pts2.iter().step_by(step) {
            if x.is_finite() && y.is_finite() {
                let p = format!("{x:.1},{y:.1} ");
                if p != last {
                    d.push_str(&p);
                    last = p;
                }
            } else {
                emit(&mut d, o);
            }
        }
        emit(&mut d, o);
    }
}

/// Events on a time axis, one row per level, and `bands` (t_from, t_to, level, text) for
/// runs of like events drawn as one bar; `None` without events.
pub fn timeline(
    title: &str,
    events: &[(f64, u8, String)],
    bands: &[(f64, f64, u8, String)],
    t0: f64,
    t1: f64,
) -> Option<String> {
    if events.is_empty() {
        return None;
    }
    let (t0, t1) = if t1 > t0 {
        (t0, t1)
    } else {
        let lo = events.iter().map(|e| e.0).fold(f64::INFINITY, f64::min);
        let hi = events.iter().map(|e| e.0).fold(f64::NEG_INFINITY, f64::max);
        (lo - 1.0, hi.max(lo) + 1.0)
    };
    let h = 170.0;
    let pw = W - ML - MR;
    let sx = |t: f64| ML + (t - t0) / (t1 - t0) * pw;
    let mut o = String::new();
    frame(&mut o, title, W, h);
    let rows = [
        (1u8, "debug", GREY),
        (2, "info", BLUE),
        (3, "warning", ORANGE),
        (4, "error", RED),
        (5, "fatal", BLACK),
    ];
    for (i, (_, name, _)) in rows.iter().enumerate() {
        let y = MT + 10.0 + i as f64 * 20.0;
        let _ = write!(
            o,
            r##"<line x1="{ML}" y1="{y:.1}" x2="{r:.1}" y2="{y:.1}" stroke="#eeeeee"/><text x="{tx:.1}" y="{ty:.1}" text-anchor="end">{name}</text>"##,
            r = ML + pw,
            tx = ML - 5.0,
            ty = y + 4.0
        );
    }
    for (a, b, level, text) in bands {
        let row = rows
            .iter()
            .position(|r| r.0 == *level)
            .unwrap_or(rows.len() - 1);
        let y = MT + 10.0 + row as f64 * 20.0;
        let (xa, xb) = (sx(a.clamp(t0, t1)), sx(b.clamp(t0, t1)));
        let _ = write!(
            o,
            r#"<rect x="{xa:.1}" y="{:.1}" width="{:.1}" height="6" fill="{}" opacity="0.5"><title>{:.3}–{:.3} s: {}</title></rect>"#,
            y - 3.0,
            (xb - xa).max(1.0),
            rows[row].2,
            a,
            b,
            esc(text)
        );
    }
    for (t, level, text) in events {
        let row = rows
            .iter()
            .position(|r| r.0 == *level)
            .unwrap_or(rows.len() - 1);
        let y = MT + 10.0 + row as f64 * 20.0;
        let _ = write!(
            o,
            r#"<circle cx="{:.1}" cy="{y:.1}" r="4" fill="{}"><title>{:.3} s: {}</title></circle>"#,
            sx(t.clamp(t0, t1)),
            rows[row].2,
            t,
            esc(text)
        );
    }
    for t in ticks(t0, t1, 8) {
        let _ = write!(
            o,
            r#"<text x="{x:.1}" y="{y:.1}" text-anchor="middle">{l}</text>"#,
            x = sx(t),
            y = h - 18.0,
            l = fmt_tick(t)
        );
    }
    let _ = write!(
        o,
        r#"<text x="{x:.1}" y="{y:.1}" text-anchor="middle">t (s, flight clock)</text></svg>"#,
        x = ML + pw / 2.0,
        y = h - 4.0
    );
    Some(o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_a_long_series_when_decimated_then_the_extremes_survive() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64 * 1e-3, if i == 54_321 { 9.0 } else { 0.0 }))
            .collect();
        let runs = decimate(&pts, 0.0, 100.0, 700);
        let n: usize = runs.iter().map(Vec::len).sum();
        assert!(n <= 700 * 4, "{n}");
        assert!(runs.iter().flatten().any(|p| p.1 == 9.0));
    }

    #[test]
    fn given_a_nan_then_the_line_breaks_there() {
        let pts = vec![
            (0.0, 1.0),
            (1.0, 2.0),
            (2.0, f64::NAN),
            (3.0, 1.0),
            (4.0, 0.0),
        ];
        assert_eq!(decimate(&pts, 0.0, 4.0, 100).len(), 2);
    }

    #[test]
    fn given_no_finite_sample_then_no_chart_is_drawn() {
        let c = Chart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series::new("a", BLUE, vec![(0.0, f64::NAN)])],
            hlines: vec![],
            vmarks: vec![],
        };
        assert!(line_chart(&c).is_none());
        assert!(histogram("h", "x", &[f64::NAN], BLUE).is_none());
        assert!(track3d("t", &[]).is_none());
        assert!(timeline("e", &[], &[], 0.0, 1.0).is_none());
    }

    #[test]
    fn ticks_are_round_numbers_inside_the_range() {
        assert_eq!(ticks(0.0, 10.0, 5), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = ticks(-0.013, 0.021, 5);
        assert!(t.iter().all(|v| (-0.013..=0.021).contains(v)) && t.len() >= 3);
        assert_eq!(esc("a<b&\"c\""), "a&lt;b&amp;&quot;c&quot;");
    }
}
