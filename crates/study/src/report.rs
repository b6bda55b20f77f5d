//! `bppo study report`: the paper's tables and figures, filled only from results whose done
//! records verify (damaged or unrecorded files are named and left out, never used), with missing
//! cells marked missing.
//!
//! Outputs under `<study>/report/`: `index.html` (self-contained: inline SVG figures), `report.md`,
//! `tables/*.tex` (booktabs), `figures/*.png` and `figures/*.svg`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde_json::Value;

use crate::exec::{JobState, StudyDir};
use crate::fsutil::atomic_write;
use crate::plan::{JobKind, run_dir_name};

/// One verified result file, parsed.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub rel: String,
    pub label: Option<String>,
    pub seed: Option<u64>,
    pub step: Option<u64>,
    pub json: Value,
}

/// What the report was built from: verified results by kind, plus problems found on the way.
#[derive(Default)]
pub struct Inputs {
    pub results: BTreeMap<JobKind, Vec<Loaded>>,
    pub problems: Vec<String>,
    /// Training curves: (label, seed) -> [(step, mean log sigma)].
    pub curves: BTreeMap<(String, u64), Vec<(f64, f64)>>,
}

pub fn load_inputs(dir: &StudyDir) -> Result<Inputs> {
    let states = dir.states()?;
    let mut inputs = Inputs::default();
    for job in &dir.plan.jobs {
        let state = &states[&job.id];
        if let JobState::Corrupt(bad) = state {
            for b in bad {
                inputs.problems.push(format!("job {}: {b}; not used", job.id));
            }
            continue;
        }
        if job.kind == JobKind::Train {
            if *state == JobState::Done {
                let csv = dir.root.join(&job.output).join("metrics.csv");
                match read_curve(&csv) {
                    Ok(c) => {
                        inputs.curves.insert((job.label.clone().unwrap(), job.seed.unwrap()), c);
                    }
                    Err(e) => inputs.problems.push(format!("{}: {e:#}", csv.display())),
                }
            }
            continue;
        }
        let path = dir.root.join(&job.output);
        if *state != JobState::Done {
            if path.exists() {
                inputs.problems.push(format!(
                    "{}: present but job {} is not recorded done (incomplete attempt); not used",
                    job.output, job.id
                ));
            }
            continue;
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        match serde_json::from_str::<Value>(&text) {
            Ok(json) => inputs.results.entry(job.kind).or_default().push(Loaded {
                rel: job.output.clone(),
                label: job.label.clone(),
                seed: job.seed,
                step: job.step,
                json,
            }),
            Err(e) => inputs.problems.push(format!("{}: not valid JSON ({e}); not used", job.output)),
        }
    }
    Ok(inputs)
}

/// Reads `(global step, mean log sigma)` from a trainer's metrics CSV.
fn read_curve(path: &Path) -> Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or_else(|| anyhow!("empty metrics file"))?.split(',').collect();
    let col = |names: &[&str]| header.iter().position(|h| names.contains(&h.trim()));
    let xs = col(&["global_step", "step", "env_steps"]).ok_or_else(|| anyhow!("no step column in {header:?}"))?;
    let ys = col(&["mean_log_std", "mean_log_sigma", "log_std_mean"])
        .ok_or_else(|| anyhow!("no mean_log_std column in {header:?}"))?;
    let mut out = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if let (Some(x), Some(y)) = (f.get(xs), f.get(ys))
            && let (Ok(x), Ok(y)) = (x.trim().parse::<f64>(), y.trim().parse::<f64>())
        {
            out.push((x, y));
        }
    }
    Ok(out)
}

fn get(v: &Value, path: &str) -> Option<f64> {
    let mut cur = v;
    for key in path.split('.') {
        cur = cur.get(key)?;
    }
    cur.as_f64()
}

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

/// How a column's value is read from a result and printed.
struct Column {
    title: &'static str,
    latex: &'static str,
    /// Dotted JSON path(s), first present wins.
    paths: &'static [&'static str],
    scale: f64,
    decimals: usize,
}

const fn col(
    title: &'static str,
    latex: &'static str,
    paths: &'static [&'static str],
    scale: f64,
    decimals: usize,
) -> Column {
    Column { title, latex, paths, scale, decimals }
}

struct Table {
    key: &'static str,
    caption: &'static str,
    rows: &'static [(&'static str, &'static str)],
    columns: Vec<Column>,
}

fn fmt_stat(s: Option<Stat>, decimals: usize) -> String {
    match s {
        None => "missing".into(),
        Some(Stat { mean, sd: Some(sd), .. }) => format!("{mean:.decimals$} ± {sd:.decimals$}"),
        Some(Stat { mean, sd: None, n }) => format!("{mean:.decimals$} (n={n})"),
    }
}

fn fmt_stat_tex(s: Option<Stat>, decimals: usize) -> String {
    match s {
        None => "missing".into(),
        Some(Stat { mean, sd: Some(sd), .. }) => format!("${mean:.decimals$}\\pm{sd:.decimals$}$"),
        Some(Stat { mean, sd: None, n }) => format!("${mean:.decimals$}$ ($n={n}$)"),
    }
}

/// The rendered report.
pub struct Report {
    pub dir: PathBuf,
    pub markdown: String,
    /// Every table and figure with the result files it used (for the manifest).
    pub artifacts: Vec<Artifact>,
    pub problems: Vec<String>,
}

#[derive(Clone, Debug, serde::Serialize)]
pub struct Artifact {
    pub name: String,
    pub files: Vec<String>,
    /// Result files (relative to the study dir) that fed it.
    pub sources: Vec<String>,
}

fn final_step(dir: &StudyDir, label: &str) -> Option<u64> {
    dir.plan.condition(label).and_then(|c| c.evaluate_at.iter().copied().max())
}

/// Results of `kind` for `label` at its final evaluated step, one per seed.
fn final_results<'a>(dir: &StudyDir, inputs: &'a Inputs, kind: JobKind, label: &str) -> Vec<&'a Loaded> {
    let step = final_step(dir, label);
    inputs
        .results
        .get(&kind)
        .map(|v| v.iter().filter(|l| l.label.as_deref() == Some(label) && l.step == step).collect())
        .unwrap_or_default()
}

pub fn build_report(dir: &StudyDir) -> Result<Report> {
    let inputs = load_inputs(dir)?;
    let out = dir.root.join("report");
    std::fs::create_dir_all(out.join("tables"))?;
    std::fs::create_dir_all(out.join("figures"))?;
    let task = dir.spec.task.name.as_str();
    let mut md = String::new();
    let mut html_body = String::new();
    let mut artifacts = Vec::new();
    writeln!(md, "# Study `{}`: {} ({} preset)\n", dir.spec.name, task, dir.spec.preset)?;
    writeln!(
        md,
        "Values are mean ± sample SD over training seeds ({} seeds planned) at each condition's final evaluated \
         checkpoint; probabilities in percent. Cells without a verified result read `missing`.\n",
        dir.spec.seeds.len()
    )?;

    let dog = task == "dog-stand";
    let mut tables = Vec::new();
    if task == "myoleg-walk" {
        tables.push(Table {
            key: "isolation",
            caption: "MyoLeg mechanism-isolation configurations (tab:isolation)",
            rows: &[
                ("motor", "Motor, 14D"),
                ("override", "Override, 80D"),
                ("filter", "Filter, 80D"),
                ("symmetric-tau", "Symmetric tau, 80D"),
                ("beta", "Beta, 80D"),
            ],
            columns: vec![
                col("R_stoch", "$R_{\\mathrm{stoch}}$", &["stochastic.return_mean"], 1.0, 0),
                col(
                    "Near bound (%)",
                    "Near bound (\\%)",
                    &["geometry.p11", "stochastic.near_boundary_realized"],
                    100.0,
                    2,
                ),
                col("log disp.", "log disp.", &["beta_log_dispersion", "geometry.mean_log_std"], 1.0, 3),
            ],
        });
        tables.push(Table {
            key: "myoleg-tanh",
            caption: "MyoLeg tanh policies (tab:myo3)",
            rows: &[("latent", "H(u)"), ("none", "No entropy"), ("executed", "H(a)")],
            columns: vec![
                col("mean log σ", "$\\overline{\\log\\sigma}$", &["geometry.mean_log_std"], 1.0, 4),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", &["stochastic.return_mean"], 1.0, 0),
                col("P11", "$P_{11}$", &["geometry.p11"], 100.0, 2),
                col("P10", "$P_{10}$", &["geometry.p10"], 100.0, 2),
                col("P01", "$P_{01}$", &["geometry.p01"], 100.0, 2),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", &["geometry.mean_abs_mu"], 1.0, 3),
                col("R_det", "$R_{\\mathrm{det}}$", &["deterministic.return_mean"], 1.0, 0),
                col("Det. near bound", "Det. near bound", &["deterministic.near_boundary"], 100.0, 2),
            ],
        });
    } else {
        tables.push(Table {
            key: "dog-five-condition",
            caption: if dog {
                "Dog-Stand canonical comparison (tab:dog5)"
            } else {
                "Five-condition comparison (layout of tab:dog5)"
            },
            rows: &[
                ("latent", "H(u)"),
                ("none", "No entropy"),
                ("tanh2-penalty", "Tanh² mean penalty"),
                ("l2-penalty", "Pre-tanh L2"),
                ("executed", "H(a)"),
            ],
            columns: vec![
                col("mean log σ", "$\\overline{\\log\\sigma}$", &["geometry.mean_log_std"], 1.0, 3),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", &["stochastic.return_mean"], 1.0, 1),
                col("R_det", "$R_{\\mathrm{det}}$", &["deterministic.return_mean"], 1.0, 1),
                col("P11", "$P_{11}$", &["geometry.p11"], 100.0, 2),
                col("P10", "$P_{10}$", &["geometry.p10"], 100.0, 2),
                col("P01", "$P_{01}$", &["geometry.p01"], 100.0, 2),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", &["geometry.mean_abs_mu"], 1.0, 3),
            ],
        });
    }

    for t in &tables {
        let (tmd, tex, html, sources) = render_table(dir, &inputs, t);
        md.push_str(&tmd);
        html_body.push_str(&html);
        let tex_path = format!("report/tables/{}.tex", t.key);
        atomic_write(&dir.root.join(&tex_path), tex.as_bytes())?;
        artifacts.push(Artifact { name: format!("table:{}", t.key), files: vec![tex_path], sources });
    }

    // Margin sensitivity (tab:margins).
    {
        let task_label = match task {
            "dog-stand" => "Dog",
            "myoleg-walk" => "MyoLeg",
            other => other,
        };
        let (tmd, tex, html, sources) = margins_table(dir, &inputs, task_label);
        md.push_str(&tmd);
        html_body.push_str(&html);
        let tex_path = "report/tables/margins.tex".to_string();
        atomic_write(&dir.root.join(&tex_path), tex.as_bytes())?;
        artifacts.push(Artifact { name: "table:margins".into(), files: vec![tex_path], sources });
    }
    if dir.spec.analyses.common_states {
        let (tmd, tex, html, sources) = common_states_table(dir, &inputs);
        md.push_str(&tmd);
        html_body.push_str(&html);
        let tex_path = "report/tables/common-states.tex".to_string();
        atomic_write(&dir.root.join(&tex_path), tex.as_bytes())?;
        artifacts.push(Artifact { name: "table:common-states".into(), files: vec![tex_path], sources });
    }
    if dir.spec.analyses.gradient_buffers > 0 {
        let (tmd, tex, html, sources) = gradients_table(dir, &inputs);
        md.push_str(&tmd);
        html_body.push_str(&html);
        let tex_path = "report/tables/gradients.tex".to_string();
        atomic_write(&dir.root.join(&tex_path), tex.as_bytes())?;
        artifacts.push(Artifact { name: "table:gradients".into(), files: vec![tex_path], sources });
    }

    // Figures.
    let figures = crate::report::figures::all(dir, &inputs)?;
    writeln!(md, "## Figures\n")?;
    writeln!(html_body, "<h2>Figures</h2>")?;
    for fig in figures {
        let svg_rel = format!("report/figures/{}.svg", fig.key);
        let png_rel = format!("report/figures/{}.png", fig.key);
        atomic_write(&dir.root.join(&svg_rel), fig.svg.as_bytes())?;
        atomic_write(&dir.root.join(&png_rel), &fig.png)?;
        writeln!(md, "### {}\n\n![{}](figures/{}.png)\n", fig.caption, fig.key, fig.key)?;
        writeln!(html_body, "<figure>{}<figcaption>{}</figcaption></figure>", fig.svg, html_escape(&fig.caption))?;
        artifacts.push(Artifact {
            name: format!("figure:{}", fig.key),
            files: vec![svg_rel, png_rel],
            sources: fig.sources,
        });
    }

    if !inputs.problems.is_empty() {
        writeln!(md, "## Problems (inputs left out)\n")?;
        writeln!(html_body, "<h2>Problems (inputs left out)</h2><ul>")?;
        for p in &inputs.problems {
            writeln!(md, "- {p}")?;
            writeln!(html_body, "<li>{}</li>", html_escape(p))?;
        }
        writeln!(html_body, "</ul>")?;
        md.push('\n');
    }

    let html = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>bppo study {name}</title>\n<style>\n\
         body{{font-family:DejaVu Sans,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;color:#222}}\n\
         table{{border-collapse:collapse;margin:1em 0}}th,td{{border-bottom:1px solid #ccc;padding:4px 10px;text-align:right}}\n\
         th:first-child,td:first-child{{text-align:left}}td.missing{{color:#b00;font-style:italic}}\n\
         figure{{margin:1.5em 0}}figcaption{{font-size:90%;color:#444}}svg{{max-width:100%;height:auto}}\n\
         </style></head><body>\n<h1>Study <code>{name}</code>: {task} ({preset} preset)</h1>\n\
         <p>Mean ± sample SD over training seeds at each condition's final evaluated checkpoint; probabilities in percent. \
         Cells without a verified result read <em>missing</em>. Provenance of every table and figure: <code>manifest.json</code>.</p>\n{body}</body></html>\n",
        name = html_escape(&dir.spec.name),
        task = html_escape(task),
        preset = html_escape(&dir.spec.preset),
        body = html_body
    );
    atomic_write(&out.join("index.html"), html.as_bytes())?;
    atomic_write(&out.join("report.md"), md.as_bytes())?;
    Ok(Report { dir: out, markdown: md, artifacts, problems: inputs.problems })
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

fn render_table(dir: &StudyDir, inputs: &Inputs, t: &Table) -> (String, String, String, Vec<String>) {
    let mut md = String::new();
    let mut tex = String::new();
    let mut html = String::new();
    let mut sources = Vec::new();
    let _ = writeln!(md, "## {}\n", t.caption);
    let _ = writeln!(md, "| Condition | {} |", t.columns.iter().map(|c| c.title).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(md, "|---|{}", "---:|".repeat(t.columns.len()));
    let _ = writeln!(tex, "% {}\n\\begin{{tabular}}{{l{}}}\n\\toprule", t.caption, "r".repeat(t.columns.len()));
    let _ = writeln!(
        tex,
        "Condition & {} \\\\\n\\midrule",
        t.columns.iter().map(|c| c.latex).collect::<Vec<_>>().join(" & ")
    );
    let _ = writeln!(
        html,
        "<h2>{}</h2><table><tr><th>Condition</th>{}</tr>",
        html_escape(t.caption),
        t.columns.iter().map(|c| format!("<th>{}</th>", html_escape(c.title))).collect::<String>()
    );
    for (label, name) in t.rows {
        let results = final_results(dir, inputs, JobKind::Eval, label);
        sources.extend(results.iter().map(|r| r.rel.clone()));
        let cells: Vec<Option<Stat>> = t
            .columns
            .iter()
            .map(|c| {
                let xs: Vec<f64> = results
                    .iter()
                    .filter_map(|r| c.paths.iter().find_map(|p| get(&r.json, p)).map(|x| x * c.scale))
                    .collect();
                stat(&xs)
            })
            .collect();
        let _ = writeln!(
            md,
            "| {name} | {} |",
            cells.iter().zip(&t.columns).map(|(s, c)| fmt_stat(*s, c.decimals)).collect::<Vec<_>>().join(" | ")
        );
        let _ = writeln!(
            tex,
            "{} & {} \\\\",
            name.replace("H(u)", "$H(u)$").replace("H(a)", "$H(a)$").replace('²', "$^2$"),
            cells.iter().zip(&t.columns).map(|(s, c)| fmt_stat_tex(*s, c.decimals)).collect::<Vec<_>>().join(" & ")
        );
        let _ = write!(html, "<tr><td>{}</td>", html_escape(name));
        for (s, c) in cells.iter().zip(&t.columns) {
            let class = if s.is_none() { " class=\"missing\"" } else { "" };
            let _ = write!(html, "<td{class}>{}</td>", html_escape(&fmt_stat(*s, c.decimals)));
        }
        html.push_str("</tr>\n");
    }
    let _ = writeln!(tex, "\\bottomrule\n\\end{{tabular}}");
    html.push_str("</table>\n");
    md.push('\n');
    (md, tex, html, sources)
}

const MARGIN_ROWS: &[(f64, &str)] = &[(0.01, "1%"), (0.025, "2.5%"), (0.05, "5%"), (0.10, "10%")];
const PRIMARY: &[(&str, &str)] = &[("latent", "H(u)"), ("none", "No entropy"), ("executed", "H(a)")];

fn margins_table(dir: &StudyDir, inputs: &Inputs, task: &str) -> (String, String, String, Vec<String>) {
    let mut md = format!(
        "## Boundary-margin sensitivity, P11 / P10 in percent, seed mean (tab:margins)\n\n| Task | Margin | {} |\n|---|---|---:|---:|---:|\n",
        PRIMARY.iter().map(|p| p.1).collect::<Vec<_>>().join(" | ")
    );
    let mut tex = String::from(
        "% Boundary-margin sensitivity (tab:margins)\n\\begin{tabular}{llccc}\n\\toprule\nTask & Margin & $H(u)$ & No entropy & $H(a)$ \\\\\n\\midrule\n",
    );
    let mut html = format!(
        "<h2>Boundary-margin sensitivity, P11 / P10 (%), seed mean</h2><table><tr><th>Task</th><th>Margin</th>{}</tr>",
        PRIMARY.iter().map(|p| format!("<th>{}</th>", p.1)).collect::<String>()
    );
    let mut sources = Vec::new();
    let mut regression_failures = Vec::new();
    for (m, mname) in MARGIN_ROWS {
        let mut cells = Vec::new();
        for (label, _) in PRIMARY {
            let results = final_results(dir, inputs, JobKind::Margins, label);
            let mut p11 = Vec::new();
            let mut p10 = Vec::new();
            for r in &results {
                if !sources.contains(&r.rel) {
                    sources.push(r.rel.clone());
                }
                if r.json.pointer("/regression/ok").and_then(Value::as_bool) == Some(false)
                    && !regression_failures.contains(&r.rel)
                {
                    regression_failures.push(r.rel.clone());
                }
                if let Some(rows) = r.json.get("rows").and_then(Value::as_array) {
                    for row in rows {
                        if get(row, "margin").is_some_and(|x| (x - m).abs() < 1e-12) {
                            if let Some(v) = get(row, "p11") {
                                p11.push(100.0 * v);
                            }
                            if let Some(v) = get(row, "p10") {
                                p10.push(100.0 * v);
                            }
                        }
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

fn common_states_table(dir: &StudyDir, inputs: &Inputs) -> (String, String, String, Vec<String>) {
    // Seed mean of P10 per (donor, policy) at the latest common step.
    let results = inputs.results.get(&JobKind::CommonStates).cloned().unwrap_or_default();
    let last = results.iter().filter_map(|r| r.step).max();
    let mut acc: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    let mut donors_order: Vec<String> = Vec::new();
    let mut policies_order: Vec<String> = Vec::new();
    let mut sources = Vec::new();
    for r in results.iter().filter(|r| r.step == last) {
        sources.push(r.rel.clone());
        let strs = |k: &str| -> Vec<String> {
            r.json
                .get(k)
                .and_then(Value::as_array)
                .map(|a| a.iter().filter_map(|x| x.as_str().map(String::from)).collect())
                .unwrap_or_default()
        };
        let (donors, policies) = (strs("donors"), strs("policies"));
        for d in &donors {
            if !donors_order.contains(d) {
                donors_order.push(d.clone());
            }
        }
        for p in &policies {
            if !policies_order.contains(p) {
                policies_order.push(p.clone());
            }
        }
        if let Some(m) = r.json.get("p10").and_then(Value::as_array) {
            for (i, row) in m.iter().enumerate() {
                for (j, v) in row.as_array().into_iter().flatten().enumerate() {
                    if let (Some(d), Some(p), Some(v)) = (donors.get(i), policies.get(j), v.as_f64()) {
                        acc.entry((d.clone(), p.clone())).or_default().push(100.0 * v);
                    }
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

fn fmt_ci(v: Option<&Value>) -> String {
    let Some(v) = v else { return "missing".into() };
    if v.is_null() {
        return "undefined".into();
    }
    match (get(v, "mean"), v.get("ci95").and_then(Value::as_array)) {
        (Some(m), Some(ci)) if ci.len() == 2 => format!(
            "{m:+.3e} [{:+.3e}, {:+.3e}]",
            ci[0].as_f64().unwrap_or(f64::NAN),
            ci[1].as_f64().unwrap_or(f64::NAN)
        ),
        (Some(m), _) => format!("{m:+.3e}"),
        _ => "missing".into(),
    }
}

fn gradients_table(dir: &StudyDir, inputs: &Inputs) -> (String, String, String, Vec<String>) {
    let cols = [
        ("⟨g_μ,ent, μ⟩", "/mu/entropy/dot_mu"),
        ("cos(g_μ,ent, μ)", "/mu/entropy/cosine"),
        ("⟨g_μ,surr, μ⟩", "/mu/surrogate/dot_mu"),
        ("log σ: entropy", "/log_std/entropy"),
        ("log σ: surrogate", "/log_std/surrogate"),
        ("log σ: net", "/log_std/net"),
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
    for c in &dir.plan.conditions {
        let rs = final_results(dir, inputs, JobKind::Gradients, &c.label);
        if rs.is_empty() {
            let _ = writeln!(md, "| {} | – | {} |", c.label, vec!["missing"; cols.len()].join(" | "));
            continue;
        }
        for r in rs {
            sources.push(r.rel.clone());
            let cells: Vec<String> = cols.iter().map(|(_, p)| fmt_ci(r.json.pointer(p))).collect();
            let seed = r.seed.map(|s| s.to_string()).unwrap_or_default();
            let _ = writeln!(md, "| {} | {seed} | {} |", c.label, cells.join(" | "));
            let _ = writeln!(tex, "{} & {seed} & {} \\\\", c.label, cells.join(" & "));
            let _ = writeln!(
                html,
                "<tr><td>{}</td><td>{seed}</td>{}</tr>",
                c.label,
                cells.iter().map(|x| format!("<td>{x}</td>")).collect::<String>()
            );
        }
    }
    tex.push_str("\\bottomrule\n\\end{tabular}\n");
    html.push_str("</table>\n");
    md.push('\n');
    (md, tex, html, sources)
}

pub mod figures {
    //! The paper's figures, drawn with plotters into SVG (inlined in the HTML) and PNG.
    use super::*;

    pub struct Figure {
        pub key: String,
        pub caption: String,
        pub svg: String,
        pub png: Vec<u8>,
        pub sources: Vec<String>,
    }

    const W: u32 = 900;
    const H: u32 = 520;
    const PALETTE: [RGBColor; 8] = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];

    fn pe<E: std::fmt::Debug>(e: E) -> anyhow::Error {
        anyhow!("drawing failed: {e:?}")
    }

    /// The bitmap backend rasterises text itself and needs a TrueType font; SVG leaves text to
    /// the viewer.
    fn ensure_font() -> Result<()> {
        static FONT: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
        FONT.get_or_init(|| {
            let candidates = [
                "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/TTF/DejaVuSans.ttf",
                "/usr/share/fonts/dejavu/DejaVuSans.ttf",
                "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
            ];
            for c in candidates {
                if let Ok(bytes) = std::fs::read(c) {
                    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                    for style in [FontStyle::Normal, FontStyle::Bold] {
                        plotters::style::register_font("sans-serif", style, bytes)
                            .map_err(|_| format!("{c} is not a usable TrueType font"))?;
                    }
                    return Ok(());
                }
            }
            Err(format!(
                "no TrueType font for PNG figures (looked for {}); install Debian's fonts-dejavu-core",
                candidates.join(", ")
            ))
        })
        .clone()
        .map_err(|e| anyhow!(e))
    }

    /// Draws `draw` into an SVG string and a PNG byte buffer.
    fn render(
        key: &str,
        caption: &str,
        sources: Vec<String>,
        draw: impl Fn(&DrawingArea<SVGBackend, Shift>) -> Result<()>,
        draw_png: impl Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
    ) -> Result<Figure> {
        ensure_font()?;
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (W, H)).into_drawing_area();
            root.fill(&WHITE).map_err(pe)?;
            draw(&root)?;
            root.present().map_err(pe)?;
        }
        // plotters encodes PNG only to a path: draw to a private temporary file, read it back, and
        // let the caller write it atomically.
        let tmp = std::env::temp_dir().join(format!("bppo-fig-{}-{key}.png", std::process::id()));
        {
            let root = BitMapBackend::new(&tmp, (W, H)).into_drawing_area();
            root.fill(&WHITE).map_err(pe)?;
            draw_png(&root)?;
            root.present().map_err(pe)?;
        }
        let png = std::fs::read(&tmp).with_context(|| format!("reading {}", tmp.display()))?;
        let _ = std::fs::remove_file(&tmp);
        Ok(Figure { key: key.into(), caption: caption.into(), svg, png, sources })
    }

    macro_rules! both {
        ($key:expr, $caption:expr, $sources:expr, $f:expr) => {
            render($key, $caption, $sources, |r| $f(r), |r| $f(r))
        };
    }

    pub fn all(dir: &StudyDir, inputs: &Inputs) -> Result<Vec<Figure>> {
        let labels: Vec<String> = dir.plan.conditions.iter().map(|c| c.label.clone()).collect();
        let mut figs = Vec::new();

        // A: mean log sigma over training, seed mean and min-max envelope.
        let curves = &inputs.curves;
        let train_sources: Vec<String> =
            curves.keys().map(|(l, s)| format!("{}/metrics.csv", run_dir_name(l, *s))).collect();
        figs.push(both!(
            "log-std-training",
            "Mean log σ during training: seed mean (thick), min–max envelope (shaded), individual seeds (thin).",
            train_sources,
            |root: &DrawingArea<_, Shift>| draw_log_std(root, &labels, curves)
        )?);

        // B: four-cell bars at the final checkpoint.
        let mut cells: Vec<(String, [f64; 4])> = Vec::new();
        let mut src = Vec::new();
        for l in &labels {
            let rs = final_results(dir, inputs, JobKind::Eval, l);
            src.extend(rs.iter().map(|r| r.rel.clone()));
            let m = |k: &str| {
                stat(&rs.iter().filter_map(|r| get(&r.json, &format!("geometry.{k}"))).collect::<Vec<_>>())
                    .map(|s| 100.0 * s.mean)
            };
            if let (Some(a), Some(b), Some(c), Some(d)) = (m("p11"), m("p10"), m("p01"), m("p00")) {
                cells.push((l.clone(), [a, b, c, d]));
            }
        }
        figs.push(both!("four-cells", "Same-state decomposition at the final checkpoint: P11 (actual), P10 (mean only), P01 (variance only), P00 (centred), seed means, percent.", src, |root: &DrawingArea<_, Shift>| draw_grouped_bars(root, "Near-boundary occupancy (%)", &["P11", "P10", "P01", "P00"], &cells))?);

        // C: P11 across evaluated checkpoints, per seed.
        let mut series: BTreeMap<(String, u64), Vec<(f64, f64)>> = BTreeMap::new();
        let mut src = Vec::new();
        for r in inputs.results.get(&JobKind::Eval).into_iter().flatten() {
            if let (Some(l), Some(s), Some(step), Some(p)) = (&r.label, r.seed, r.step, get(&r.json, "geometry.p11")) {
                series.entry((l.clone(), s)).or_default().push((step as f64, 100.0 * p));
                src.push(r.rel.clone());
            }
        }
        for v in series.values_mut() {
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        figs.push(both!(
            "p11-checkpoints",
            "P11 at every evaluated checkpoint, one line per training seed.",
            src,
            |root: &DrawingArea<_, Shift>| draw_lines(root, "environment steps", "P11 (%)", &labels, &series)
        )?);

        // D: entropy mean-force cosine.
        let mut cos: Vec<(String, Option<f64>)> = Vec::new();
        let mut src = Vec::new();
        for l in &labels {
            let rs = final_results(dir, inputs, JobKind::Gradients, l);
            if rs.is_empty() {
                continue;
            }
            src.extend(rs.iter().map(|r| r.rel.clone()));
            let vals: Vec<f64> =
                rs.iter().filter_map(|r| r.json.pointer("/mu/entropy/cosine/mean").and_then(Value::as_f64)).collect();
            cos.push((l.clone(), stat(&vals).map(|s| s.mean)));
        }
        if !cos.is_empty() {
            figs.push(both!("entropy-cosine", "Entropy mean-force cosine with μ (frozen buffers); × marks conditions whose entropy mean gradient is exactly zero (cosine undefined).", src, |root: &DrawingArea<_, Shift>| draw_cosine(root, &cos))?);
        }

        // E: operating regime scatter.
        let mut pts: Vec<(String, f64, f64, Option<f64>)> = Vec::new();
        let mut src = Vec::new();
        for l in &labels {
            for r in final_results(dir, inputs, JobKind::Eval, l) {
                if let (Some(p10), Some(ls)) = (get(&r.json, "geometry.p10"), get(&r.json, "geometry.mean_log_std")) {
                    pts.push((l.clone(), 100.0 * p10, ls, get(&r.json, "stochastic.return_mean")));
                    src.push(r.rel.clone());
                }
            }
        }
        figs.push(both!("operating-regime", "Operating regimes: P10 (5% margin) against mean log σ per seed (small) and seed mean (large), labelled with mean stochastic return.", src, |root: &DrawingArea<_, Shift>| draw_regime(root, &labels, &pts))?);

        // F: temporal metrics.
        let mut temporal: Vec<(String, [f64; 4])> = Vec::new();
        let mut src = Vec::new();
        for l in &labels {
            let rs = final_results(dir, inputs, JobKind::Eval, l);
            src.extend(rs.iter().map(|r| r.rel.clone()));
            let m = |p: &str| stat(&rs.iter().filter_map(|r| get(&r.json, p)).collect::<Vec<_>>()).map(|s| s.mean);
            if let (Some(a), Some(b), Some(c), Some(d)) = (
                m("stochastic.temporal.flip_rate_hz"),
                m("deterministic.temporal.flip_rate_hz"),
                m("stochastic.temporal.mean_dwell_s"),
                m("deterministic.temporal.mean_abs_diff"),
            ) {
                temporal.push((l.clone(), [a, b, c, d]));
            }
        }
        figs.push(both!("temporal", "Temporal execution structure: opposite-boundary flip rate (Hz, stochastic and deterministic), mean near-boundary dwell (s, stochastic), deterministic mean |y_{t+1} − y_t|.", src, |root: &DrawingArea<_, Shift>| draw_temporal(root, &temporal))?);
        Ok(figs)
    }

    fn color_of(labels: &[String], l: &str) -> RGBColor {
        PALETTE[labels.iter().position(|x| x == l).unwrap_or(0) % PALETTE.len()]
    }

    fn empty<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, what: &str) -> Result<()> {
        root.draw(&Text::new(
            format!("no verified results yet for {what}"),
            (40, (H / 2) as i32),
            ("sans-serif", 20).into_font().color(&RED),
        ))
        .map_err(pe)?;
        Ok(())
    }

    fn bounds(vals: impl Iterator<Item = f64>) -> (f64, f64) {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in vals.filter(|v| v.is_finite()) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let pad = ((hi - lo) * 0.08).max(1e-3);
        (lo - pad, hi + pad)
    }

    fn draw_log_std<DB: DrawingBackend>(
        root: &DrawingArea<DB, Shift>,
        labels: &[String],
        curves: &BTreeMap<(String, u64), Vec<(f64, f64)>>,
    ) -> Result<()> {
        if curves.is_empty() {
            return empty(root, "training curves");
        }
        let (x0, x1) = bounds(curves.values().flatten().map(|p| p.0));
        let (y0, y1) = bounds(curves.values().flatten().map(|p| p.1));
        let mut chart = ChartBuilder::on(root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x0.max(0.0)..x1, y0..y1)
            .map_err(pe)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("mean log σ")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        for l in labels {
            let seeds: Vec<&Vec<(f64, f64)>> = curves.iter().filter(|((cl, _), _)| cl == l).map(|(_, v)| v).collect();
            if seeds.is_empty() {
                continue;
            }
            let c = color_of(labels, l);
            for s in &seeds {
                chart.draw_series(LineSeries::new(s.iter().copied(), c.mix(0.35).stroke_width(1))).map_err(pe)?;
            }
            // Envelope on the first seed's step grid (runs are step-matched by construction).
            let grid: Vec<f64> = seeds[0].iter().map(|p| p.0).collect();
            let mut mean = Vec::new();
            let mut lo = Vec::new();
            let mut hi = Vec::new();
            for (i, &x) in grid.iter().enumerate() {
                let ys: Vec<f64> = seeds.iter().filter_map(|s| s.get(i).map(|p| p.1)).collect();
                mean.push((x, ys.iter().sum::<f64>() / ys.len() as f64));
                lo.push((x, ys.iter().copied().fold(f64::INFINITY, f64::min)));
                hi.push((x, ys.iter().copied().fold(f64::NEG_INFINITY, f64::max)));
            }
            let mut poly = hi.clone();
            poly.extend(lo.iter().rev());
            chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.15).filled()))).map_err(pe)?;
            chart
                .draw_series(LineSeries::new(mean, c.stroke_width(3)))
                .map_err(pe)?
                .label(l.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        Ok(())
    }

    fn draw_grouped_bars<DB: DrawingBackend>(
        root: &DrawingArea<DB, Shift>,
        ydesc: &str,
        series: &[&str],
        groups: &[(String, [f64; 4])],
    ) -> Result<()> {
        if groups.is_empty() {
            return empty(root, "the four cells");
        }
        let ymax = groups.iter().flat_map(|g| g.1).fold(1.0f64, f64::max) * 1.12;
        let n = groups.len();
        let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
        let mut chart = ChartBuilder::on(root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0f64..ymax)
            .map_err(pe)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                names.get(x.round() as usize).filter(|_| (x - x.round()).abs() < 1e-6).cloned().unwrap_or_default()
            })
            .y_desc(ydesc)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        let k = series.len() as f64;
        let w = 0.8 / k;
        for (si, sname) in series.iter().enumerate() {
            let c = PALETTE[si % PALETTE.len()];
            chart
                .draw_series(groups.iter().enumerate().map(|(gi, g)| {
                    let x0 = gi as f64 - 0.4 + si as f64 * w;
                    Rectangle::new([(x0, 0.0), (x0 + w * 0.9, g.1[si])], c.filled())
                }))
                .map_err(pe)?
                .label(*sname)
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        Ok(())
    }

    fn draw_lines<DB: DrawingBackend>(
        root: &DrawingArea<DB, Shift>,
        xdesc: &str,
        ydesc: &str,
        labels: &[String],
        series: &BTreeMap<(String, u64), Vec<(f64, f64)>>,
    ) -> Result<()> {
        if series.is_empty() {
            return empty(root, "checkpoint evaluations");
        }
        let (x0, x1) = bounds(series.values().flatten().map(|p| p.0));
        let (y0, y1) = bounds(series.values().flatten().map(|p| p.1));
        let mut chart = ChartBuilder::on(root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0.max(0.0)..y1)
            .map_err(pe)?;
        chart.configure_mesh().x_desc(xdesc).y_desc(ydesc).label_style(("sans-serif", 14)).draw().map_err(pe)?;
        let mut labelled = std::collections::BTreeSet::new();
        for ((l, _), pts) in series {
            let c = color_of(labels, l);
            let s =
                chart.draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)).point_size(4)).map_err(pe)?;
            if labelled.insert(l.clone()) {
                s.label(l.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        Ok(())
    }

    fn draw_cosine<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, cos: &[(String, Option<f64>)]) -> Result<()> {
        let n = cos.len();
        let names: Vec<String> = cos.iter().map(|c| c.0.clone()).collect();
        let mut chart = ChartBuilder::on(root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), -1.05f64..1.05)
            .map_err(pe)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                names.get(x.round() as usize).filter(|_| (x - x.round()).abs() < 1e-6).cloned().unwrap_or_default()
            })
            .y_desc("cos(g_μ,ent, μ)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        for (i, (_, v)) in cos.iter().enumerate() {
            let x = i as f64;
            match v {
                Some(v) => {
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(x - 0.3, 0.0), (x + 0.3, *v)],
                            PALETTE[1].filled(),
                        )))
                        .map_err(pe)?;
                }
                None => {
                    chart.draw_series(std::iter::once(Cross::new((x, 0.0), 10, BLACK.stroke_width(3)))).map_err(pe)?;
                }
            }
        }
        Ok(())
    }

    fn draw_regime<DB: DrawingBackend>(
        root: &DrawingArea<DB, Shift>,
        labels: &[String],
        pts: &[(String, f64, f64, Option<f64>)],
    ) -> Result<()> {
        if pts.is_empty() {
            return empty(root, "the operating regimes");
        }
        let (x0, x1) = bounds(pts.iter().map(|p| p.1));
        let (y0, y1) = bounds(pts.iter().map(|p| p.2));
        let mut chart = ChartBuilder::on(root)
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(x0.min(0.0)..x1 * 1.1, y0..y1)
            .map_err(pe)?;
        chart
            .configure_mesh()
            .x_desc("P10 (%)")
            .y_desc("mean log σ")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        for l in labels {
            let mine: Vec<_> = pts.iter().filter(|p| &p.0 == l).collect();
            if mine.is_empty() {
                continue;
            }
            let c = color_of(labels, l);
            chart.draw_series(mine.iter().map(|p| Circle::new((p.1, p.2), 4, c.filled()))).map_err(pe)?;
            let mx = mine.iter().map(|p| p.1).sum::<f64>() / mine.len() as f64;
            let my = mine.iter().map(|p| p.2).sum::<f64>() / mine.len() as f64;
            let rets: Vec<f64> = mine.iter().filter_map(|p| p.3).collect();
            let ret = stat(&rets).map(|s| format!(" (R={:.0})", s.mean)).unwrap_or_default();
            chart
                .draw_series(std::iter::once(Circle::new((mx, my), 10, c.stroke_width(3))))
                .map_err(pe)?
                .label(l.as_str())
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, c.filled()));
            chart
                .draw_series(std::iter::once(Text::new(format!("{l}{ret}"), (mx, my), ("sans-serif", 14).into_font())))
                .map_err(pe)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(pe)?;
        Ok(())
    }

    fn draw_temporal<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, rows: &[(String, [f64; 4])]) -> Result<()> {
        if rows.is_empty() {
            return empty(root, "temporal metrics");
        }
        let panels = root.split_evenly((1, 3));
        let titles = ["flip rate (Hz): stoch / det", "mean dwell (s), stochastic", "det. mean |Δy|"];
        for (pi, panel) in panels.iter().enumerate() {
            let vals: Vec<(String, Vec<f64>)> = rows
                .iter()
                .map(|(l, v)| {
                    (
                        l.clone(),
                        if pi == 0 {
                            vec![v[0], v[1]]
                        } else if pi == 1 {
                            vec![v[2]]
                        } else {
                            vec![v[3]]
                        },
                    )
                })
                .collect();
            let ymax = vals.iter().flat_map(|v| v.1.clone()).fold(1e-6f64, f64::max) * 1.15;
            let n = vals.len();
            let names: Vec<String> = vals.iter().map(|v| v.0.clone()).collect();
            let mut chart = ChartBuilder::on(panel)
                .margin(10)
                .caption(titles[pi], ("sans-serif", 15))
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0f64..ymax)
                .map_err(pe)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(n)
                .x_label_formatter(&|x| {
                    names.get(x.round() as usize).filter(|_| (x - x.round()).abs() < 1e-6).cloned().unwrap_or_default()
                })
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(pe)?;
            for (gi, (_, v)) in vals.iter().enumerate() {
                let k = v.len() as f64;
                let w = 0.7 / k;
                for (si, y) in v.iter().enumerate() {
                    let x0 = gi as f64 - 0.35 + si as f64 * w;
                    chart
                        .draw_series(std::iter::once(Rectangle::new(
                            [(x0, 0.0), (x0 + w * 0.9, *y)],
                            PALETTE[si + 1].filled(),
                        )))
                        .map_err(pe)?;
                }
            }
        }
        Ok(())
    }
}
