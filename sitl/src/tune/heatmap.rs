//! The stage-1 heatmap: mean cost over the cases for every (m_min, m_max) of the bounds grid,
//! as a self-contained SVG (no script, no external font or stylesheet). Colour is on a log
//! scale between the best and the worst finite cost (the costs span orders of magnitude once
//! a bound cuts off a true mass); cells whose bounds exclude a true mass are marked "✗", the
//! best cell is outlined, and the paper's [0.8, 1.8] kg is given below the grid.

use super::{Report, Setting, SettingScore, Stage};

const CELL: f64 = 78.0;
const LEFT: f64 = 90.0;
const TOP: f64 = 60.0;

/// Five stops of the viridis colour map (perceptually ordered, readable in grey).
const STOPS: [(f64, [u8; 3]); 5] = [
    (0.0, [68, 1, 84]),
    (0.25, [59, 82, 139]),
    (0.5, [33, 145, 140]),
    (0.75, [94, 201, 98]),
    (1.0, [253, 231, 37]),
];

/// The colour for `t` in [0, 1] (0 = best).
pub fn colour(t: f64) -> String {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let mut rgb = STOPS[4].1;
    for w in STOPS.windows(2) {
        let (a, ca) = w[0];
        let (b, cb) = w[1];
        if t <= b {
            let u = (t - a) / (b - a);
            rgb = std::array::from_fn(|i| {
                (f64::from(ca[i]) + u * (f64::from(cb[i]) - f64::from(ca[i]))).round() as u8
            });
            break;
        }
    }
    format!("#{:02x}{:02x}{:02x}", rgb[0], rgb[1], rgb[2])
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The SVG document.
pub fn svg(report: &Report) -> String {
    let g = Grid::of(report);
    let w = (LEFT + CELL * g.maxs.len() as f64 + 140.0).max(860.0);
    let h = TOP + CELL * g.mins.len() as f64 + 110.0;
    let mut o = String::new();
    o.push_str(&format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">\n"
    ));
    o.push_str(&format!(
        "<title>osprey tune: cost over m_min × m_max</title>\n<rect x=\"0\" y=\"0\" width=\"{w}\" height=\"{h}\" fill=\"white\"/>\n"
    ));
    let c = &report.spec.centre;
    o.push_str(&format!(
        "<text x=\"{LEFT}\" y=\"22\" font-size=\"15\" font-weight=\"bold\">Mean cost per setting (lower is better), ρm {} d {} ε {}</text>\n",
        c.rho_m, c.robust_d_m_s2, c.robust_eps_m_s
    ));
    o.push_str(&format!(
        "<text x=\"{LEFT}\" y=\"42\">{} cases, true masses {} kg; ✗ = bounds exclude a true mass</text>\n",
        report.spec.cases.len(),
        esc(&report
            .spec
            .true_masses_kg()
            .iter()
            .map(|m| format!("{m:.2}"))
            .collect::<Vec<_>>()
            .join(", "))
    ));
    g.cells_svg(&mut o);
    g.axes_svg(&mut o);
    g.colour_bar_svg(&mut o);
    notes_svg(&mut o, report, g.bottom());
    o.push_str("</svg>\n");
    o
}

/// The bounds grid of stage 1 as the heatmap lays it out.
struct Grid<'a> {
    cells: Vec<&'a SettingScore>,
    /// m_min of the rows, ascending downwards.
    mins: Vec<f64>,
    /// m_max of the columns, ascending rightwards.
    maxs: Vec<f64>,
    /// The best and the worst finite cost: the ends of the colour scale.
    lo: f64,
    hi: f64,
    /// The best cell's setting (outlined).
    best: Option<Setting>,
}

impl<'a> Grid<'a> {
    fn of(report: &'a Report) -> Self {
        let cells: Vec<_> = report
            .stage1
            .iter()
            .filter(|s| s.stage == Stage::Bounds)
            .collect();
        let mut mins: Vec<f64> = cells.iter().map(|s| s.setting.mass_min_kg).collect();
        let mut maxs: Vec<f64> = cells.iter().map(|s| s.setting.mass_max_kg).collect();
        for v in [&mut mins, &mut maxs] {
            v.sort_by(f64::total_cmp);
            v.dedup();
        }
        let finite: Vec<f64> = cells
            .iter()
            .map(|s| s.cost)
            .filter(|c| c.is_finite())
            .collect();
        let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = finite.iter().copied().fold(0.0, f64::max);
        let best = cells
            .iter()
            .filter(|s| s.cost.is_finite())
            .min_by(|a, b| super::better(a, b))
            .map(|s| s.setting);
        Self {
            cells,
            mins,
            maxs,
            lo,
            hi,
            best,
        }
    }

    /// A cost's place on the log colour scale, 0 (best) to 1 (worst, or failed).
    fn scale(&self, c: f64) -> f64 {
        let (lo, hi) = (self.lo, self.hi);
        if !c.is_finite() {
            1.0
        } else if hi > lo && lo > 0.0 {
            (c / lo).ln() / (hi / lo).ln()
        } else {
            0.0
        }
    }

    /// The grid's lower edge.
    fn bottom(&self) -> f64 {
        TOP + CELL * self.mins.len() as f64
    }

    /// Every cell: its colour, cost and ✗, the best outlined; a grey cell where the grid has
    /// no setting (m_min ≥ m_max).
    fn cells_svg(&self, o: &mut String) {
        // Rows: m_min ascending downwards; columns: m_max ascending rightwards.
        for (r, &mmin) in self.mins.iter().enumerate() {
            let y = TOP + CELL * r as f64;
            o.push_str(&format!(
                "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{mmin:.2}</text>\n",
                LEFT - 8.0,
                y + CELL / 2.0 + 4.0
            ));
            for (k, &mmax) in self.maxs.iter().enumerate() {
                let x = LEFT + CELL * k as f64;
                let Some(s) = self
                    .cells
                    .iter()
                    .find(|s| s.setting.mass_min_kg == mmin && s.setting.mass_max_kg == mmax)
                else {
                    o.push_str(&format!(
                        "<rect x=\"{x}\" y=\"{y}\" width=\"{CELL}\" height=\"{CELL}\" fill=\"#dddddd\" class=\"cell empty\"/>\n"
                    ));
                    continue;
                };
                let t = self.scale(s.cost);
                let fill = colour(t);
                let ink = if t > 0.6 { "black" } else { "white" };
                let is_best = self.best == Some(s.setting);
                o.push_str(&format!(
                    "<rect x=\"{x}\" y=\"{y}\" width=\"{CELL}\" height=\"{CELL}\" fill=\"{fill}\" stroke=\"{}\" stroke-width=\"{}\" class=\"cell\"><title>[{mmin}, {mmax}] kg: cost {:.3}, worst case {:.3}</title></rect>\n",
                    if is_best { "red" } else { "white" },
                    if is_best { 4 } else { 1 },
                    s.cost,
                    s.cost_worst
                ));
                let label = if s.cost.is_finite() {
                    format!("{:.2}", s.cost)
                } else {
                    "failed".into()
                };
                o.push_str(&format!(
                    "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" fill=\"{ink}\">{label}</text>\n",
                    x + CELL / 2.0,
                    y + CELL / 2.0 + 4.0
                ));
                if !s.contains_truth {
                    o.push_str(&format!(
                        "<text x=\"{}\" y=\"{}\" text-anchor=\"end\" fill=\"{ink}\">✗</text>\n",
                        x + CELL - 6.0,
                        y + 16.0
                    ));
                }
            }
        }
    }

    /// The m_max labels under the columns and both axis titles.
    fn axes_svg(&self, o: &mut String) {
        let (mins, maxs) = (&self.mins, &self.maxs);
        let grid_bottom = self.bottom();
        for (k, &mmax) in maxs.iter().enumerate() {
            o.push_str(&format!(
                "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{mmax:.2}</text>\n",
                LEFT + CELL * k as f64 + CELL / 2.0,
                grid_bottom + 18.0
            ));
        }
        o.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">m_max, kg</text>\n",
            LEFT + CELL * maxs.len() as f64 / 2.0,
            grid_bottom + 38.0
        ));
        o.push_str(&format!(
            "<text x=\"20\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 20 {})\">m_min, kg</text>\n",
            TOP + CELL * mins.len() as f64 / 2.0,
            TOP + CELL * mins.len() as f64 / 2.0
        ));
    }

    /// The colour bar right of the grid, labelled with the best and the worst finite cost.
    fn colour_bar_svg(&self, o: &mut String) {
        let (lo, hi) = (self.lo, self.hi);
        let bx = LEFT + CELL * self.maxs.len() as f64 + 30.0;
        let bh = CELL * self.mins.len() as f64;
        for i in 0..20 {
            let t = i as f64 / 19.0;
            o.push_str(&format!(
                "<rect x=\"{bx}\" y=\"{}\" width=\"20\" height=\"{}\" fill=\"{}\"/>\n",
                TOP + bh * t,
                bh / 20.0 + 0.5,
                colour(t)
            ));
        }
        o.push_str(&format!(
            "<text x=\"{}\" y=\"{}\">{:.2}</text>\n<text x=\"{}\" y=\"{}\">{:.2}</text>\n",
            bx + 26.0,
            TOP + 10.0,
            if lo.is_finite() { lo } else { 0.0 },
            bx + 26.0,
            TOP + bh,
            hi
        ));
    }
}

/// Below the grid: the paper's bounds and the recommendation, with their costs.
fn notes_svg(o: &mut String, report: &Report, grid_bottom: f64) {
    if let Some(p) = report.paper() {
        o.push_str(&format!(
            "<text x=\"{LEFT}\" y=\"{}\">paper's bounds [{}, {}] kg at the same gains: cost {:.2}{}</text>\n",
            grid_bottom + 62.0,
            p.setting.mass_min_kg,
            p.setting.mass_max_kg,
            p.cost,
            if p.contains_truth { "" } else { " (excludes a true mass)" }
        ));
    }
    let r = report.recommended();
    o.push_str(&format!(
        "<text x=\"{LEFT}\" y=\"{}\">recommended: [{}, {}] kg, ρm {}, d {}, ε {}: cost {:.2} (red outline: best bounds at these gains)</text>\n",
        grid_bottom + 82.0,
        r.setting.mass_min_kg,
        r.setting.mass_max_kg,
        r.setting.rho_m,
        r.setting.robust_d_m_s2,
        r.setting.robust_eps_m_s,
        r.cost
    ));
}
