//! The report's tables: what each column reads from a result, and their Markdown, LaTeX and HTML.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use eval::results::{EvalResult, GradientsResult};
use eval::stats::MeanCi;

use super::*;

/// Mean and sample SD of the values present.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stat {
    pub mean: f64,
    pub sd: Option<f64>,
    pub n: usize,
}

pub fn stat(xs: &[f64]) -> Option<Stat> {
    if xs.is_empty() {
        return None;
    }
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let sd = (n > 1).then(|| (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt());
    Some(Stat { mean, sd, n })
}

/// How a column's value is read from an evaluation and printed.
pub(super) struct Column {
    pub(super) title: &'static str,
    pub(super) latex: &'static str,
    pub(super) value: fn(&EvalResult) -> Option<f64>,
    pub(super) scale: f64,
    pub(super) decimals: usize,
    /// A quantity of the geometry report, which exists only for heads with a latent Gaussian
    /// (`HeadKind::has_latent_gaussian`); other heads' cells read `n/a`, not `missing`.
    pub(super) gaussian_only: bool,
}

pub(super) const fn col(
    title: &'static str,
    latex: &'static str,
    value: fn(&EvalResult) -> Option<f64>,
    scale: f64,
    decimals: usize,
) -> Column {
    Column { title, latex, value, scale, decimals, gaussian_only: false }
}

impl Column {
    pub(super) const fn gaussian_only(self) -> Column {
        Column { gaussian_only: true, ..self }
    }
}

/// One table cell: a statistic over the seeds' results, `missing` when no result has it, or `n/a`
/// when the quantity does not exist for the condition's head.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Cell {
    Value(Option<Stat>),
    NotApplicable,
}

impl Cell {
    pub(super) fn of(head: Option<ppo::head::HeadKind>, column: &Column, xs: &[f64]) -> Cell {
        if column.gaussian_only && head.is_some_and(|h| !h.has_latent_gaussian()) {
            Cell::NotApplicable
        } else {
            Cell::Value(stat(xs))
        }
    }

    pub(super) fn md(self, decimals: usize) -> String {
        match self {
            Cell::Value(s) => fmt_stat(s, decimals),
            Cell::NotApplicable => "n/a".into(),
        }
    }

    /// [`Cell::md`] without the seed count of a single-seed value (the caption gives it).
    pub(super) fn md_bare(self, decimals: usize) -> String {
        match self {
            Cell::Value(Some(Stat { mean, sd: None, .. })) => fixed(mean, decimals),
            other => other.md(decimals),
        }
    }

    fn tex(self, decimals: usize, bare: bool) -> String {
        match self {
            Cell::Value(Some(Stat { mean, sd: None, .. })) if bare => format!("${}$", fixed(mean, decimals)),
            Cell::Value(s) => fmt_stat_tex(s, decimals),
            Cell::NotApplicable => "n/a".into(),
        }
    }

    /// The number of seeds behind a value.
    fn count(self) -> Option<usize> {
        match self {
            Cell::Value(Some(s)) => Some(s.n),
            _ => None,
        }
    }

    pub(super) fn is_missing(self) -> bool {
        self == Cell::Value(None)
    }
}

/// The columns every table draws from.
pub(super) mod read {
    use eval::results::EvalResult;

    pub fn r_stoch(r: &EvalResult) -> Option<f64> {
        Some(r.stochastic.returns.return_mean)
    }
    pub fn r_det(r: &EvalResult) -> Option<f64> {
        Some(r.deterministic.returns.return_mean)
    }
    pub fn p11(r: &EvalResult) -> Option<f64> {
        r.cells().map(|c| c.p11)
    }
    pub fn p10(r: &EvalResult) -> Option<f64> {
        r.cells().map(|c| c.p10)
    }
    pub fn p01(r: &EvalResult) -> Option<f64> {
        r.cells().map(|c| c.p01)
    }
    /// P11 for Gaussian heads, the realized occupancy for Beta (which has no four cells).
    pub fn near_bound(r: &EvalResult) -> Option<f64> {
        p11(r).or(Some(r.stochastic.near_boundary_realized))
    }
    pub fn mean_log_std(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.mean_log_std)
    }
    pub fn log_dispersion(r: &EvalResult) -> Option<f64> {
        r.beta_log_dispersion.or_else(|| mean_log_std(r))
    }
    pub fn mean_abs_mu(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.mean_abs_mu)
    }
    pub fn action_dim(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.action_dim as f64)
    }
    pub fn det_near_bound(r: &EvalResult) -> Option<f64> {
        Some(r.deterministic.near_boundary)
    }
    pub fn realized(r: &EvalResult) -> Option<f64> {
        Some(r.stochastic.near_boundary_realized)
    }
    pub fn realized_minus_p11(r: &EvalResult) -> Option<f64> {
        r.stochastic.realized_minus_p11
    }
    pub fn abs_mu_p90(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.abs_mu_quantiles.p90)
    }
    pub fn abs_mu_p95(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.abs_mu_quantiles.p95)
    }
    pub fn abs_mu_p99(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.abs_mu_quantiles.p99)
    }
    pub fn mu_outside(r: &EvalResult) -> Option<f64> {
        r.geometry.as_ref().map(|g| g.frac_mu_outside)
    }
    /// Latent components outside SB3's latent interface box (runs that have one).
    pub fn latent_clip_rate(r: &EvalResult) -> Option<f64> {
        r.stochastic.latent_clip.map(|c| c.component_rate)
    }
    pub fn latent_clip_analytic(r: &EvalResult) -> Option<f64> {
        r.stochastic.latent_clip.and_then(|c| c.analytic_component_rate)
    }
    /// Clip heads: realized occupancy at the margin read as a fraction of the range.
    pub fn realized_range(r: &EvalResult) -> Option<f64> {
        r.stochastic.near_boundary_realized_range.or(Some(r.stochastic.near_boundary_realized))
    }
}

pub(super) struct Table {
    pub(super) key: &'static str,
    pub(super) caption: &'static str,
    /// (run label, row name).
    pub(super) rows: Vec<(String, String)>,
    pub(super) columns: Vec<Column>,
}

/// How the paper names its MyoLeg isolation configurations, by run label.
const ISOLATION_NAMES: &[(&str, &str)] = &[
    ("motor", "Motor, 14D"),
    ("override", "Override, 80D"),
    ("filter", "Filter, 80D"),
    ("symmetric-tau", "Symmetric tau, 80D"),
    ("beta", "Beta, 80D"),
];

/// The paper's name of a run label, if it is one of the paper's: a condition's own name
/// ([`ppo::objective::Condition::display_name`]) or an isolation configuration's.
pub(super) fn paper_name(label: &str) -> Option<&'static str> {
    label
        .parse::<ppo::objective::Condition>()
        .ok()
        .map(|c| c.display_name())
        .or_else(|| ISOLATION_NAMES.iter().find(|(l, _)| *l == label).map(|(_, n)| *n))
}

/// The name every table and figure gives a run label: the paper's name, or the label itself.
pub(super) fn display_name(label: &str) -> String {
    paper_name(label).map_or_else(|| label.to_string(), str::to_string)
}

/// Table rows for the paper's labels, in the order given, each with its paper name.
pub(super) fn rows(labels: &[&str]) -> Vec<(String, String)> {
    labels.iter().map(|l| (l.to_string(), paper_name(l).expect("a paper label").to_string())).collect()
}

/// A display name in LaTeX.
pub(super) fn tex_name(name: &str) -> String {
    name.replace("H(u)", "$H(u)$").replace("H(a)", "$H(a)$").replace('²', "$^2$")
}

/// `x` with `decimals` decimals, and no sign on a value that rounds to zero (`0.000`, not `-0.000`).
pub(super) fn fixed(x: f64, decimals: usize) -> String {
    let t = format!("{x:.decimals$}");
    match t.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => t,
    }
}

pub(super) fn fmt_stat(s: Option<Stat>, decimals: usize) -> String {
    match s {
        None => "missing".into(),
        Some(Stat { mean, sd: Some(sd), .. }) => format!("{} ± {}", fixed(mean, decimals), fixed(sd, decimals)),
        Some(Stat { mean, sd: None, n }) => format!("{} (n={n})", fixed(mean, decimals)),
    }
}

pub(super) fn fmt_stat_tex(s: Option<Stat>, decimals: usize) -> String {
    match s {
        None => "missing".into(),
        Some(Stat { mean, sd: Some(sd), .. }) => format!("${}\\pm{}$", fixed(mean, decimals), fixed(sd, decimals)),
        Some(Stat { mean, sd: None, n }) => format!("${}$ ($n={n}$)", fixed(mean, decimals)),
    }
}

pub(super) fn render_table(dir: &StudyDir, inputs: &Inputs, t: &Table) -> (String, String, String, Vec<String>) {
    let mut sources = Vec::new();
    // Rows of conditions the study does not have are left out, not printed as missing.
    let mut rows: Vec<(&str, Vec<Cell>)> = Vec::new();
    for (label, name) in t.rows.iter().filter(|(l, _)| dir.plan.condition(l).is_some()) {
        let results = final_results(dir, inputs, JobKind::Eval, label);
        sources.extend(results.iter().map(|r| r.rel.clone()));
        let head = dir.plan.condition(label).map(|c| c.head);
        let cells = t
            .columns
            .iter()
            .map(|c| {
                let xs: Vec<f64> =
                    results.iter().filter_map(|r| r.eval().and_then(c.value).map(|x| x * c.scale)).collect();
                Cell::of(head, c, &xs)
            })
            .collect();
        rows.push((name, cells));
    }
    // A table of single-seed values says so once, in its caption, not in every cell.
    let counts = || rows.iter().flat_map(|(_, cells)| cells).filter_map(|c| c.count());
    let one_seed = counts().next().is_some() && counts().all(|n| n == 1);
    let caption = if one_seed { format!("{} (one seed, n = 1)", t.caption) } else { t.caption.to_string() };
    let mut md = String::new();
    let mut tex = String::new();
    let mut html = String::new();
    let _ = writeln!(md, "## {caption}\n");
    // A `|` inside a Markdown cell would end it.
    let _ = writeln!(
        md,
        "| Condition | {} |",
        t.columns.iter().map(|c| c.title.replace('|', "\\|")).collect::<Vec<_>>().join(" | ")
    );
    let _ = writeln!(md, "|---|{}", "---:|".repeat(t.columns.len()));
    let _ = writeln!(tex, "% {caption}\n\\begin{{tabular}}{{l{}}}\n\\toprule", "r".repeat(t.columns.len()));
    let _ = writeln!(
        tex,
        "Condition & {} \\\\\n\\midrule",
        t.columns.iter().map(|c| c.latex).collect::<Vec<_>>().join(" & ")
    );
    let _ = writeln!(
        html,
        "<h2>{}</h2><table><tr><th>Condition</th>{}</tr>",
        html_escape(&caption),
        t.columns.iter().map(|c| format!("<th>{}</th>", html_escape(c.title))).collect::<String>()
    );
    for (name, cells) in &rows {
        let md_cell = |s: &Cell, c: &Column| if one_seed { s.md_bare(c.decimals) } else { s.md(c.decimals) };
        let _ = writeln!(
            md,
            "| {name} | {} |",
            cells.iter().zip(&t.columns).map(|(s, c)| md_cell(s, c)).collect::<Vec<_>>().join(" | ")
        );
        let _ = writeln!(
            tex,
            "{} & {} \\\\",
            tex_name(name),
            cells.iter().zip(&t.columns).map(|(s, c)| s.tex(c.decimals, one_seed)).collect::<Vec<_>>().join(" & ")
        );
        let _ = write!(html, "<tr><td>{}</td>", html_escape(name));
        for (s, c) in cells.iter().zip(&t.columns) {
            let class = if s.is_missing() { " class=\"missing\"" } else { "" };
            let _ = write!(html, "<td{class}>{}</td>", html_escape(&md_cell(s, c)));
        }
        html.push_str("</tr>\n");
    }
    let _ = writeln!(tex, "\\bottomrule\n\\end{{tabular}}");
    html.push_str("</table>\n");
    md.push('\n');
    (md, tex, html, sources)
}

pub(super) const MARGIN_ROWS: &[(f64, &str)] = &[(0.01, "1%"), (0.025, "2.5%"), (0.05, "5%"), (0.10, "10%")];
/// The paper's three tanh conditions, the columns of tab:margins.
pub(super) const PRIMARY: &[&str] = &["latent", "none", "executed"];

/// P01 (variance only) of every seed at every margin, for the paper's three tanh conditions: P01
/// depends on the policy's log sigma alone, so it is a per-seed property worth reading seed by seed.
pub(super) fn margins_p01_table(dir: &StudyDir, inputs: &Inputs) -> (String, String, String, Vec<String>) {
    let heads: Vec<&str> = MARGIN_ROWS.iter().map(|m| m.1).collect();
    let caption = "P01 at every margin, per training seed, percent";
    let mut md = format!(
        "## {caption}\n\n| Condition | Seed | {} |\n|---|---|{}\n",
        heads.join(" | "),
        "---:|".repeat(heads.len())
    );
    let mut tex = format!(
        "% {caption}\n\\begin{{tabular}}{{ll{}}}\n\\toprule\nCondition & Seed & {} \\\\\n\\midrule\n",
        "r".repeat(heads.len()),
        heads.iter().map(|h| h.replace('%', "\\%")).collect::<Vec<_>>().join(" & ")
    );
    let mut html = format!(
        "<h2>{caption}</h2><table><tr><th>Condition</th><th>Seed</th>{}</tr>",
        heads.iter().map(|h| format!("<th>{h}</th>")).collect::<String>()
    );
    let mut sources = Vec::new();
    for (label, name) in rows(PRIMARY).iter().filter(|(l, _)| dir.plan.condition(l).is_some()) {
        let mut results = final_results(dir, inputs, JobKind::Margins, label);
        results.sort_by_key(|r| r.seed);
        for r in &results {
            let Some(mr) = r.margins() else { continue };
            sources.push(r.rel.clone());
            let rows = mr.rows();
            let cells: Vec<String> = MARGIN_ROWS
                .iter()
                .map(|(m, _)| {
                    rows.iter()
                        .find(|(margin, _)| (margin - m).abs() < 1e-12)
                        .and_then(|(_, c)| c.map(|c| format!("{:.2}", 100.0 * c.p01)))
                        .unwrap_or_else(|| "missing".into())
                })
                .collect();
            let seed = r.seed.map(|s| s.to_string()).unwrap_or_default();
            let _ = writeln!(md, "| {name} | {seed} | {} |", cells.join(" | "));
            let _ = writeln!(tex, "{} & {seed} & {} \\\\", tex_name(name), cells.join(" & "));
            let _ = writeln!(
                html,
                "<tr><td>{}</td><td>{seed}</td>{}</tr>",
                html_escape(name),
                cells.iter().map(|c| format!("<td>{c}</td>")).collect::<String>()
            );
        }
    }
    md.push('\n');
    tex.push_str("\\bottomrule\n\\end{tabular}\n");
    html.push_str("</table>\n");
    (md, tex, html, sources)
}

/// One study's part of a combined tab:margins: its directory, its loaded results, its task's name
/// in the table, and how its result paths are named in the sources (empty for the study whose
/// report this is; the other study's directory otherwise).
pub(super) struct MarginsPart<'a> {
    pub(super) dir: &'a StudyDir,
    pub(super) inputs: &'a Inputs,
    pub(super) task: String,
    pub(super) prefix: String,
}

/// tab:margins: one block of margin rows per study (per task).
pub(super) fn margins_table(parts: &[MarginsPart<'_>]) -> (String, String, String, Vec<String>) {
    let mut md = format!(
        "## Boundary-margin sensitivity, P11 / P10 in percent, seed mean (tab:margins)\n\n| Task | Margin | {} |\n|---|---|---:|---:|---:|\n",
        rows(PRIMARY).iter().map(|p| p.1.as_str()).collect::<Vec<_>>().join(" | ")
    );
    let mut tex = String::from(
        "% Boundary-margin sensitivity (tab:margins)\n\\begin{tabular}{llccc}\n\\toprule\nTask & Margin & $H(u)$ & No entropy & $H(a)$ \\\\\n\\midrule\n",
    );
    let mut html = format!(
        "<h2>Boundary-margin sensitivity, P11 / P10 (%), seed mean</h2><table><tr><th>Task</th><th>Margin</th>{}</tr>",
        rows(PRIMARY).iter().map(|p| format!("<th>{}</th>", p.1)).collect::<String>()
    );
    let mut sources = Vec::new();
    let mut regression_failures = Vec::new();
    for (part, (m, mname)) in parts.iter().flat_map(|p| MARGIN_ROWS.iter().map(move |r| (p, r))) {
        let (dir, inputs, task) = (part.dir, part.inputs, part.task.as_str());
        let mut cells = Vec::new();
        for label in PRIMARY {
            let results = final_results(dir, inputs, JobKind::Margins, label);
            let mut p11 = Vec::new();
            let mut p10 = Vec::new();
            for r in &results {
                let name = format!("{}{}", part.prefix, r.rel);
                if !sources.contains(&name) {
                    sources.push(name.clone());
                }
                let Some(mr) = r.margins() else { continue };
                if mr.regression.as_ref().is_some_and(|g| !g.ok) && !regression_failures.contains(&name) {
                    regression_failures.push(name);
                }
                for (margin, cells) in mr.rows() {
                    if (margin - m).abs() < 1e-12
                        && let Some(c) = cells
                    {
                        p11.push(100.0 * c.p11);
                        p10.push(100.0 * c.p10);
                    }
                }
            }
            cells.push(match (stat(&p11), stat(&p10)) {
                (Some(a), Some(b)) => format!("{:.2} / {:.2}", a.mean, b.mean),
                _ => "missing".into(),
            });
        }
        let _ = writeln!(md, "| {task} | {mname} | {} |", cells.join(" | "));
        let _ = writeln!(tex, "{task} & {}\\% & {} \\\\", mname.trim_end_matches('%'), cells.join(" & "));
        let _ = writeln!(
            html,
            "<tr><td>{task}</td><td>{mname}</td>{}</tr>",
            cells
                .iter()
                .map(|c| format!("<td{}>{c}</td>", if c == "missing" { " class=\"missing\"" } else { "" }))
                .collect::<String>()
        );
    }
    tex.push_str("\\bottomrule\n\\end{tabular}\n");
    html.push_str("</table>\n");
    if regression_failures.is_empty() {
        md.push_str("\nThe 5% row of every margins audit reproduced its canonical evaluation within 0.05 pp.\n\n");
    } else {
        let _ = writeln!(
            md,
            "\n**Regression check FAILED** (5% row differs from eval by more than 0.05 pp): {}\n",
            regression_failures.join(", ")
        );
        let _ = writeln!(
            html,
            "<p><strong>Regression check FAILED</strong>: {}</p>",
            html_escape(&regression_failures.join(", "))
        );
    }
    (md, tex, html, sources)
}

pub(super) fn common_states_table(dir: &StudyDir, inputs: &Inputs) -> (String, String, String, Vec<String>) {
    // Seed mean of P10 per (donor, policy) at the latest common step.
    let results = inputs.results.get(&JobKind::CommonStates).cloned().unwrap_or_default();
    let last = results.iter().filter_map(|r| r.step).max();
    let mut acc: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    let mut donors_order: Vec<String> = Vec::new();
    let mut policies_order: Vec<String> = Vec::new();
    let mut sources = Vec::new();
    for r in results.iter().filter(|r| r.step == last) {
        sources.push(r.rel.clone());
        let Some(c) = r.common_states() else { continue };
        let (donors, policies) = (&c.donors, &c.policies);
        for d in donors {
            if !donors_order.contains(d) {
                donors_order.push(d.clone());
            }
        }
        for p in policies {
            if !policies_order.contains(p) {
                policies_order.push(p.clone());
            }
        }
        for (i, row) in c.p10.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                if let (Some(d), Some(p)) = (donors.get(i), policies.get(j)) {
                    acc.entry((d.clone(), p.clone())).or_default().push(100.0 * v);
                }
            }
        }
    }
    if policies_order.is_empty() {
        policies_order = dir.plan.conditions.iter().map(|c| c.label.clone()).collect();
        donors_order = policies_order.clone();
        donors_order.push("pool".into());
    }
    let mut md = format!(
        "## Common-state P10 (%), donor rows x evaluated policy columns, seed mean (tab:common)\n\n| Donor | {} |\n|---|{}\n",
        policies_order.join(" | "),
        "---:|".repeat(policies_order.len())
    );
    let mut tex = format!(
        "% Common-state P10 (tab:common)\n\\begin{{tabular}}{{l{}}}\n\\toprule\nDonor & {} \\\\\n\\midrule\n",
        "r".repeat(policies_order.len()),
        policies_order.join(" & ")
    );
    let mut html = format!(
        "<h2>Common-state P10 (%), seed mean</h2><table><tr><th>Donor</th>{}</tr>",
        policies_order.iter().map(|p| format!("<th>{p}</th>")).collect::<String>()
    );
    for d in &donors_order {
        let cells: Vec<String> = policies_order
            .iter()
            .map(|p| {
                acc.get(&(d.clone(), p.clone()))
                    .and_then(|v| stat(v))
                    .map(|s| format!("{:.2}", s.mean))
                    .unwrap_or_else(|| "missing".into())
            })
            .collect();
        let name = if d == "pool" { "Equal-mixture pool" } else { d.as_str() };
        let _ = writeln!(md, "| {name} | {} |", cells.join(" | "));
        let _ = writeln!(tex, "{name} & {} \\\\", cells.join(" & "));
        let _ = writeln!(
            html,
            "<tr><td>{name}</td>{}</tr>",
            cells.iter().map(|c| format!("<td>{c}</td>")).collect::<String>()
        );
    }
    tex.push_str("\\bottomrule\n\\end{tabular}\n");
    html.push_str("</table>\n");
    md.push('\n');
    (md, tex, html, sources)
}

/// A mean with its 95% interval; `undefined` where the statistic does not exist (a zero gradient's
/// cosine), `missing` where the result does not have it.
pub(super) fn fmt_ci(v: Option<Option<&MeanCi>>) -> String {
    match v {
        None => "missing".into(),
        Some(None) => "undefined".into(),
        Some(Some(c)) => format!("{:+.3e} [{:+.3e}, {:+.3e}]", c.mean, c.ci95[0], c.ci95[1]),
    }
}

pub(super) fn gradients_table(dir: &StudyDir, inputs: &Inputs) -> (String, String, String, Vec<String>) {
    type Read = fn(&GradientsResult) -> Option<&MeanCi>;
    let cols: [(&str, Read); 6] = [
        ("⟨g_μ,ent, μ⟩", |g| Some(&g.mu.entropy.dot_mu)),
        ("cos(g_μ,ent, μ)", |g| g.mu.entropy.cosine.as_ref()),
        ("⟨g_μ,surr, μ⟩", |g| Some(&g.mu.surrogate.dot_mu)),
        ("log σ: entropy", |g| Some(&g.log_std.entropy)),
        ("log σ: surrogate", |g| Some(&g.log_std.surrogate)),
        ("log σ: net", |g| Some(&g.log_std.net)),
    ];
    let mut md = format!(
        "## Frozen-buffer gradient decomposition, per seed (95% t-intervals over buffers; positive log σ loss gradient lowers σ) (tab:grad-detail)\n\n| Condition | Seed | {} |\n|---|---|{}\n",
        cols.iter().map(|c| c.0).collect::<Vec<_>>().join(" | "),
        "---:|".repeat(cols.len())
    );
    let mut tex = String::from(
        "% Frozen-buffer gradient decomposition (tab:grad-detail)\n\\begin{tabular}{llllllll}\n\\toprule\nCondition & Seed & $\\langle g_{\\mu,\\mathrm{ent}},\\mu\\rangle$ & cosine & $\\langle g_{\\mu,\\mathrm{surr}},\\mu\\rangle$ & ent. & surr. & net \\\\\n\\midrule\n",
    );
    let mut html = format!(
        "<h2>Frozen-buffer gradient decomposition</h2><table><tr><th>Condition</th><th>Seed</th>{}</tr>",
        cols.iter().map(|c| format!("<th>{}</th>", c.0)).collect::<String>()
    );
    let mut sources = Vec::new();
    // Only the conditions the plan audits: the others have no row to be missing from.
    let audited =
        |label: &str| dir.plan.jobs.iter().any(|j| j.kind == JobKind::Gradients && j.label.as_deref() == Some(label));
    for c in dir.plan.conditions.iter().filter(|c| audited(&c.label)) {
        let rs = final_results(dir, inputs, JobKind::Gradients, &c.label);
        if rs.is_empty() {
            let _ = writeln!(md, "| {} | – | {} |", display_name(&c.label), vec!["missing"; cols.len()].join(" | "));
            continue;
        }
        for r in rs {
            sources.push(r.rel.clone());
            let cells: Vec<String> = cols.iter().map(|(_, read)| fmt_ci(r.gradients().map(read))).collect();
            let seed = r.seed.map(|s| s.to_string()).unwrap_or_default();
            let name = display_name(&c.label);
            let _ = writeln!(md, "| {name} | {seed} | {} |", cells.join(" | "));
            let _ = writeln!(tex, "{} & {seed} & {} \\\\", tex_name(&name), cells.join(" & "));
            let _ = writeln!(
                html,
                "<tr><td>{}</td><td>{seed}</td>{}</tr>",
                html_escape(&name),
                cells.iter().map(|x| format!("<td>{x}</td>")).collect::<String>()
            );
        }
    }
    tex.push_str("\\bottomrule\n\\end{tabular}\n");
    html.push_str("</table>\n");
    md.push('\n');
    (md, tex, html, sources)
}
