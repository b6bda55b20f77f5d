//! `bppo study report`: the paper's tables and figures, filled only from results whose done
//! records verify (damaged or unrecorded files are named and left out, never used), with missing
//! cells marked missing.
//!
//! Outputs under `<study>/report/`: `index.html` (self-contained: inline SVG figures), `report.md`,
//! `tables/*.tex` (booktabs), `figures/*.png` and `figures/*.svg`.

mod config_tables;
mod load;
mod tables;

pub mod figures;

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::error::{Result, StudyError};

pub use load::{Inputs, Loaded, load_inputs};
use tables::*;
pub use tables::{Stat, stat};

use crate::exec::StudyDir;
use crate::fsutil::atomic_write;
use crate::plan::JobKind;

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

pub(super) fn final_step(dir: &StudyDir, label: &str) -> Option<u64> {
    dir.plan.condition(label).and_then(|c| c.evaluate_at.iter().copied().max())
}

/// Results of `kind` for `label` at its final evaluated step, one per seed.
pub(super) fn final_results<'a>(dir: &StudyDir, inputs: &'a Inputs, kind: JobKind, label: &str) -> Vec<&'a Loaded> {
    let step = final_step(dir, label);
    inputs
        .results
        .get(&kind)
        .map(|v| v.iter().filter(|l| l.label.as_deref() == Some(label) && l.step == step).collect())
        .unwrap_or_default()
}

pub fn build_report(dir: &StudyDir) -> Result<Report> {
    build_report_with(dir, &[])
}

/// The task a study's margin rows are named by in tab:margins.
fn margins_task(dir: &StudyDir) -> String {
    match dir.spec.task.name.as_str() {
        "dog-stand" => "Dog".into(),
        "myoleg-walk" => "MyoLeg".into(),
        other => other.into(),
    }
}

/// The report of `dir`, with the margin rows of the `others` studies (each with its margins audit)
/// in one combined tab:margins, as the paper's table has Dog and MyoLeg together.
pub fn build_report_with(dir: &StudyDir, others: &[StudyDir]) -> Result<Report> {
    let inputs = load_inputs(dir)?;
    let other_inputs: Vec<Inputs> = others.iter().map(load_inputs).collect::<Result<_>>()?;
    let out = dir.root.join("report");
    std::fs::create_dir_all(out.join("tables"))
        .map_err(StudyError::io(format!("creating {}", out.join("tables").display())))?;
    std::fs::create_dir_all(out.join("figures"))
        .map_err(StudyError::io(format!("creating {}", out.join("figures").display())))?;
    let mut axis_names: Vec<&str> = Vec::new();
    for t in &dir.spec.tasks {
        if !axis_names.contains(&t.task.name.as_str()) {
            axis_names.push(&t.task.name);
        }
    }
    let axis_tasks = axis_names.join(", ");
    let task = if dir.spec.tasks.is_empty() { dir.spec.task.name.as_str() } else { axis_tasks.as_str() };
    let mut md = String::new();
    let mut html_body = String::new();
    let mut artifacts = Vec::new();
    writeln!(md, "# Study `{}`: {} ({} preset)\n", dir.spec.name, task, dir.spec.preset)?;
    writeln!(
        md,
        "Values are mean ± sample SD over training seeds ({} seeds planned) at each condition's final evaluated \
         checkpoint; probabilities in percent. Cells without a verified result read `missing`; \
         `n/a` marks a quantity that the condition's head does not have (the Gaussian geometry of a Beta policy).\n",
        dir.spec.seeds.len()
    )?;
    if let Some(note) = &dir.spec.note {
        writeln!(md, "{note}\n")?;
    }

    let dog = task == "dog-stand";
    let axis = !dir.spec.tasks.is_empty();
    let sweep = entropy_sweep(dir);
    let dispersion = dispersion_rows(dir);
    let mut tables = Vec::new();
    if !dispersion.is_empty() && !axis {
        tables.push(Table {
            key: "dispersion",
            caption: "Geometry and return by policy dispersion (shared log σ, per-state log σ, gSDE), 5% margin",
            rows: dispersion.clone(),
            columns: geometry_and_return(),
        });
    } else if !sweep.is_empty() && !axis {
        tables.push(Table {
            key: "ent-sweep",
            caption: "Geometry and return against the entropy coefficient c_ent, 5% margin",
            rows: sweep
                .iter()
                .map(|(label, kind, c)| (label.clone(), format!("{kind}, c_ent = {}", coefficient(*c))))
                .collect(),
            columns: geometry_and_return(),
        });
    } else if axis {
        let mut dims_rows = Vec::new();
        for t in &dir.spec.tasks {
            for c in &dir.spec.conditions {
                dims_rows.push((
                    format!("{}-{}", t.label, c.label),
                    format!("{} / {}", t.task, condition_name(c.condition)),
                ));
            }
        }
        tables.push(Table {
            key: "dims",
            caption: "Geometry against action dimension d: every task under every condition, 5% margin",
            rows: dims_rows,
            columns: vec![
                col("d", "$d$", read::action_dim, 1.0, 0),
                col("P11", "$P_{11}$", read::p11, 100.0, 2).gaussian_only(),
                col("P10", "$P_{10}$", read::p10, 100.0, 2).gaussian_only(),
                col("P01", "$P_{01}$", read::p01, 100.0, 2).gaussian_only(),
                col("mean log σ", "$\\overline{\\log\\sigma}$", read::mean_log_std, 1.0, 3).gaussian_only(),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", read::mean_abs_mu, 1.0, 3).gaussian_only(),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 1),
            ],
        });
    } else if task == "myoleg-walk" {
        tables.push(Table {
            key: "isolation",
            caption: "MyoLeg mechanism-isolation configurations (tab:isolation)",
            rows: rows(&["motor", "override", "filter", "symmetric-tau", "beta"]),
            columns: vec![
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 0),
                col("Near bound (%)", "Near bound (\\%)", read::near_bound, 100.0, 2),
                col("log disp.", "log disp.", read::log_dispersion, 1.0, 3),
            ],
        });
        tables.push(Table {
            key: "myoleg-tanh",
            caption: "MyoLeg tanh policies (tab:myo3)",
            rows: rows(&["latent", "none", "executed"]),
            columns: vec![
                col("mean log σ", "$\\overline{\\log\\sigma}$", read::mean_log_std, 1.0, 4).gaussian_only(),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 0),
                col("P11", "$P_{11}$", read::p11, 100.0, 2).gaussian_only(),
                col("P10", "$P_{10}$", read::p10, 100.0, 2).gaussian_only(),
                col("P01", "$P_{01}$", read::p01, 100.0, 2).gaussian_only(),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", read::mean_abs_mu, 1.0, 3).gaussian_only(),
                col("R_det", "$R_{\\mathrm{det}}$", read::r_det, 1.0, 0),
                col("Det. near bound", "Det. near bound", read::det_near_bound, 100.0, 2),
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
            rows: rows(&["latent", "none", "tanh2-penalty", "l2-penalty", "executed"]),
            columns: vec![
                col("mean log σ", "$\\overline{\\log\\sigma}$", read::mean_log_std, 1.0, 3).gaussian_only(),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 1),
                col("R_det", "$R_{\\mathrm{det}}$", read::r_det, 1.0, 1),
                col("P11", "$P_{11}$", read::p11, 100.0, 2).gaussian_only(),
                col("P10", "$P_{10}$", read::p10, 100.0, 2).gaussian_only(),
                col("P01", "$P_{01}$", read::p01, 100.0, 2).gaussian_only(),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", read::mean_abs_mu, 1.0, 3).gaussian_only(),
            ],
        });
    }

    // The paper's consistency checks and mean-distribution details, for every condition: realized
    // closed-loop occupancy against the analytic P11, the |mu| percentiles, the means outside the
    // box and (SB3's latent box) the latent-clip incidence.
    if !axis {
        let mut columns = vec![
            col("realized (%)", "realized (\\%)", read::realized, 100.0, 2),
            col("P11 (%)", "$P_{11}$ (\\%)", read::p11, 100.0, 2).gaussian_only(),
            col("realized − P11 (pp)", "realized $-\\,P_{11}$ (pp)", read::realized_minus_p11, 100.0, 3)
                .gaussian_only(),
            col("|μ| p90", "$|\\mu|$ p90", read::abs_mu_p90, 1.0, 3).gaussian_only(),
            col("|μ| p95", "$|\\mu|$ p95", read::abs_mu_p95, 1.0, 3).gaussian_only(),
            col("|μ| p99", "$|\\mu|$ p99", read::abs_mu_p99, 1.0, 3).gaussian_only(),
            col("μ outside (%)", "$\\mu$ outside (\\%)", read::mu_outside, 100.0, 2).gaussian_only(),
        ];
        if dir.plan.conditions.iter().any(|c| c.overrides.contains_key("latent_box"))
            || dir.spec.preset == ppo::config::Preset::Sb3Myoleg
        {
            columns.push(col("latent clip (%)", "latent clip (\\%)", read::latent_clip_rate, 100.0, 4).gaussian_only());
            columns.push(
                col("analytic tail (%)", "analytic tail (\\%)", read::latent_clip_analytic, 100.0, 4).gaussian_only(),
            );
        }
        if dir.plan.conditions.iter().any(|c| c.head == ppo::head::HeadKind::Clip) {
            // The motor condition's like-for-like 5%-of-range threshold (|a| >= 0.90).
            columns.push(col(
                "realized, range margin (%)",
                "realized, range margin (\\%)",
                read::realized_range,
                100.0,
                2,
            ));
        }
        tables.push(Table {
            key: "checks",
            caption: "Checks and mean distribution: realized occupancy against P11, |μ| percentiles, means outside the box, 5% margin",
            rows: condition_rows(dir, &dispersion),
            columns,
        });
    }

    // Each table goes into report.md and index.html, its LaTeX into report/tables/KEY.tex, and its
    // sources into the manifest.
    let mut emit = |key: &str, (tmd, tex, html, sources): (String, String, String, Vec<String>)| -> Result<()> {
        md.push_str(&tmd);
        html_body.push_str(&html);
        let tex_path = format!("report/tables/{key}.tex");
        atomic_write(&dir.root.join(&tex_path), tex.as_bytes())?;
        artifacts.push(Artifact { name: format!("table:{key}"), files: vec![tex_path], sources });
        Ok(())
    };
    for t in &tables {
        emit(t.key, render_table(dir, &inputs, t))?;
    }

    // Margin sensitivity (tab:margins).
    if !axis && dir.spec.analyses.margins {
        let mut parts = vec![MarginsPart { dir, inputs: &inputs, task: margins_task(dir), prefix: String::new() }];
        for (o, oi) in others.iter().zip(&other_inputs) {
            if !o.spec.tasks.is_empty() || !o.spec.analyses.margins {
                return Err(StudyError::Report(format!(
                    "{}: a combined tab:margins needs a study with a margins audit and one task",
                    o.root.display()
                )));
            }
            parts.push(MarginsPart {
                dir: o,
                inputs: oi,
                task: margins_task(o),
                prefix: format!("{}/", o.root.display()),
            });
        }
        emit("margins", margins_table(&parts))?;
        emit("margins-p01", margins_p01_table(dir, &inputs))?;
    }
    if dir.spec.analyses.common_states {
        emit("common-states", common_states_table(dir, &inputs))?;
    }
    if dir.spec.analyses.gradient_buffers > 0 {
        emit("gradients", gradients_table(dir, &inputs))?;
    }

    // The training configuration and networks, read back from the runs (tab:hyperparams, tab:networks).
    if let Some((hyper, networks, sources)) = config_tables::config_tables(dir) {
        for (key, t) in [("hyperparams", hyper), ("networks", networks)] {
            emit(key, (t.md, t.tex, t.html, sources.clone()))?;
        }
    }

    // Figures.
    let figures =
        if axis { crate::report::figures::dims(dir, &inputs)? } else { crate::report::figures::all(dir, &inputs)? };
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
         Cells without a verified result read <em>missing</em>; <em>n/a</em> marks a quantity that the condition's head does not have. Provenance of every table and figure: <code>manifest.json</code>.</p>\n{note}{body}</body></html>\n",
        note = dir.spec.note.as_deref().map(|n| format!("<p>{}</p>\n", html_escape(n))).unwrap_or_default(),
        name = html_escape(&dir.spec.name),
        task = html_escape(task),
        preset = html_escape(dir.spec.preset.name()),
        body = html_body
    );
    atomic_write(&out.join("index.html"), html.as_bytes())?;
    atomic_write(&out.join("report.md"), md.as_bytes())?;
    Ok(Report { dir: out, markdown: md, artifacts, problems: inputs.problems })
}

/// The entropy-coefficient sweep of a study whose conditions set `ent_coef` themselves: (label,
/// condition name, effective c_ent) per condition, sorted by condition and coefficient; empty for
/// other studies. The effective coefficient is 0 for conditions without an entropy term.
pub(crate) fn entropy_sweep(dir: &StudyDir) -> Vec<(String, &'static str, f64)> {
    if !dir.plan.conditions.iter().any(|c| c.overrides.contains_key("ent_coef")) {
        return Vec::new();
    }
    let preset = ppo::config::TrainConfig::preset(dir.spec.preset).ent_coef;
    let mut out: Vec<(String, &'static str, f64)> = dir
        .plan
        .conditions
        .iter()
        .map(|c| {
            let given = c.overrides.get("ent_coef").and_then(|v| v.as_float().or(v.as_integer().map(|i| i as f64)));
            let effective = match c.condition {
                ppo::objective::Condition::Latent | ppo::objective::Condition::Executed => given.unwrap_or(preset),
                _ => 0.0,
            };
            (c.label.clone(), condition_name(c.condition), effective)
        })
        .collect();
    // No entropy first, then H(u), then H(a), as the paper's tables order them.
    let rank = |name: &str| ["No entropy", "H(u)", "H(a)"].iter().position(|n| *n == name).unwrap_or(3);
    out.sort_by(|a, b| rank(a.1).cmp(&rank(b.1)).then(a.2.total_cmp(&b.2)));
    out
}

/// The columns of the studies that compare variants of one task (the entropy-coefficient sweep, the
/// dispersion study): dispersion, return and the geometry at the 5% margin.
fn geometry_and_return() -> Vec<Column> {
    vec![
        col("mean log σ", "$\\overline{\\log\\sigma}$", read::mean_log_std, 1.0, 3).gaussian_only(),
        col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 1),
        col("P11", "$P_{11}$", read::p11, 100.0, 2).gaussian_only(),
        col("P10", "$P_{10}$", read::p10, 100.0, 2).gaussian_only(),
        col("P01", "$P_{01}$", read::p01, 100.0, 2).gaussian_only(),
        col("E|μ|", "$\\mathbb{E}|\\mu|$", read::mean_abs_mu, 1.0, 3).gaussian_only(),
    ]
}

/// Every condition of a study with the name its tables give it: the paper's names for the paper's
/// labels, a dispersion study's own, else the label.
fn condition_rows(dir: &StudyDir, dispersion: &[(String, String)]) -> Vec<(String, String)> {
    if !dispersion.is_empty() {
        return dispersion.to_vec();
    }
    dir.plan.conditions.iter().map(|c| (c.label.clone(), display_name(&c.label))).collect()
}

/// The rows of a dispersion study, `(label, "dispersion / condition")` in spec order: empty unless
/// some condition sets how the policy disperses (`network.log_std` or `exploration`).
pub(crate) fn dispersion_rows(dir: &StudyDir) -> Vec<(String, String)> {
    let keys = ["network.log_std", "exploration"];
    if !dir.plan.conditions.iter().any(|c| keys.iter().any(|k| c.overrides.contains_key(*k))) {
        return Vec::new();
    }
    let text =
        |c: &crate::spec::ResolvedCondition, k: &str| c.overrides.get(k).and_then(|v| v.as_str().map(String::from));
    dir.plan
        .conditions
        .iter()
        .map(|c| {
            let dispersion = match (text(c, "exploration").as_deref(), text(c, "network.log_std").as_deref()) {
                (Some("gsde"), _) => "gSDE".to_string(),
                (_, Some(kind)) if kind != "parameter" => format!("per-state log σ ({kind})"),
                _ => "shared log σ".to_string(),
            };
            (c.label.clone(), format!("{dispersion} / {}", condition_name(c.condition)))
        })
        .collect()
}

/// A coefficient as the paper writes it (1e-3, 3e-4, 0).
pub(crate) fn coefficient(c: f64) -> String {
    if c == 0.0 { "0".into() } else { format!("{c:e}") }
}

/// How a condition is named in the task-axis table.
fn condition_name(c: ppo::objective::Condition) -> &'static str {
    c.display_name()
}

pub(super) fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Plan;
    use crate::spec::StudySpec;

    #[test]
    fn the_entropy_sweep_reads_every_coefficient_of_the_built_in_study() {
        let spec = StudySpec::load("ent-sweep").unwrap();
        let dir = StudyDir { root: PathBuf::from("/nonexistent"), plan: Plan::new(&spec), spec };
        let sweep = entropy_sweep(&dir);
        let got: Vec<(&str, &str, String)> = sweep.iter().map(|(l, k, c)| (l.as_str(), *k, coefficient(*c))).collect();
        let mut want = vec![("none", "No entropy", "0".to_string())];
        for (label, kind) in [("latent", "H(u)"), ("executed", "H(a)")] {
            for c in ["1e-4", "3e-4", "1e-3", "3e-3", "1e-2"] {
                want.push((Box::leak(format!("{label}-c{c}").into_boxed_str()), kind, c.to_string()));
            }
        }
        assert_eq!(got, want, "none, then H(u) and H(a) by coefficient");
        // Studies without their own coefficients have no sweep.
        let quick = StudySpec::load("quick").unwrap();
        let dir = StudyDir { root: PathBuf::from("/nonexistent"), plan: Plan::new(&quick), spec: quick };
        assert!(entropy_sweep(&dir).is_empty());
    }

    #[test]
    fn a_geometry_column_reads_n_a_for_a_head_without_a_latent_gaussian() {
        let spec = StudySpec::load("paper-myoleg").unwrap();
        let plan = Plan::new(&spec);
        let p11 = col("P11", "P11", read::p11, 100.0, 2).gaussian_only();
        let realized = col("realized", "realized", read::realized, 100.0, 2);
        let beta = plan.condition("beta").unwrap().head;
        let tanh = plan.condition("executed").unwrap().head;
        assert_eq!(Cell::of(Some(beta), &p11, &[1.0]), Cell::NotApplicable);
        assert_eq!(Cell::of(Some(beta), &p11, &[1.0]).md(2), "n/a");
        assert!(!Cell::of(Some(beta), &p11, &[]).is_missing(), "a quantity the head lacks is not missing");
        assert_eq!(Cell::of(Some(beta), &realized, &[2.0]).md(2), "2.00 (n=1)");
        assert_eq!(Cell::of(Some(tanh), &p11, &[3.0, 5.0]).md(2), "4.00 ± 1.41");
        // A value that rounds to zero has no sign.
        assert_eq!(Cell::of(Some(tanh), &p11, &[-0.0004]).md_bare(3), "0.000");
        assert_eq!(fixed(-0.25, 2), "-0.25");
        assert!(Cell::of(Some(tanh), &p11, &[]).is_missing(), "a Gaussian head without the value is missing");
        assert_eq!(Cell::of(Some(tanh), &p11, &[]).md(2), "missing");
    }

    #[test]
    fn the_dispersion_study_names_each_dispersion_and_condition() {
        let spec = StudySpec::load("dispersion").unwrap();
        let dir = StudyDir { root: PathBuf::from("/nonexistent"), plan: Plan::new(&spec), spec };
        let rows = dispersion_rows(&dir);
        let names: Vec<&str> = rows.iter().map(|(_, n)| n.as_str()).collect();
        assert_eq!(
            names,
            [
                "shared log σ / H(u)",
                "shared log σ / No entropy",
                "shared log σ / H(a)",
                "per-state log σ (state-tanh) / H(u)",
                "per-state log σ (state-tanh) / No entropy",
                "per-state log σ (state-tanh) / H(a)",
                "gSDE / H(u)",
                "gSDE / No entropy",
                "gSDE / H(a)",
            ]
        );
        // The overrides resolve into valid training configurations.
        for c in &dir.plan.conditions {
            let sets: Vec<String> = c.overrides.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let cfg = ppo::config::resolve(dir.spec.preset, None, &sets, &ppo::config::Flags::default()).unwrap();
            assert_eq!(cfg.exploration == ppo::gsde::Exploration::Gsde, c.label.starts_with("gsde"), "{}", c.label);
        }
        let quick = StudySpec::load("quick").unwrap();
        let dir = StudyDir { root: PathBuf::from("/nonexistent"), plan: Plan::new(&quick), spec: quick };
        assert!(dispersion_rows(&dir).is_empty());
    }
}
