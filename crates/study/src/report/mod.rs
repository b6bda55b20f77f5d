//! `bppo study report`: the paper's tables and figures, filled only from results whose done
//! records verify (damaged or unrecorded files are named and left out, never used), with missing
//! cells marked missing.
//!
//! Outputs under `<study>/report/`: `index.html` (self-contained: inline SVG figures), `report.md`,
//! `tables/*.tex` (booktabs), `figures/*.png` and `figures/*.svg`.

mod load;
mod tables;

pub mod figures;

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Result;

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
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 0),
                col("Near bound (%)", "Near bound (\\%)", read::near_bound, 100.0, 2),
                col("log disp.", "log disp.", read::log_dispersion, 1.0, 3),
            ],
        });
        tables.push(Table {
            key: "myoleg-tanh",
            caption: "MyoLeg tanh policies (tab:myo3)",
            rows: &[("latent", "H(u)"), ("none", "No entropy"), ("executed", "H(a)")],
            columns: vec![
                col("mean log σ", "$\\overline{\\log\\sigma}$", read::mean_log_std, 1.0, 4),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 0),
                col("P11", "$P_{11}$", read::p11, 100.0, 2),
                col("P10", "$P_{10}$", read::p10, 100.0, 2),
                col("P01", "$P_{01}$", read::p01, 100.0, 2),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", read::mean_abs_mu, 1.0, 3),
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
            rows: &[
                ("latent", "H(u)"),
                ("none", "No entropy"),
                ("tanh2-penalty", "Tanh² mean penalty"),
                ("l2-penalty", "Pre-tanh L2"),
                ("executed", "H(a)"),
            ],
            columns: vec![
                col("mean log σ", "$\\overline{\\log\\sigma}$", read::mean_log_std, 1.0, 3),
                col("R_stoch", "$R_{\\mathrm{stoch}}$", read::r_stoch, 1.0, 1),
                col("R_det", "$R_{\\mathrm{det}}$", read::r_det, 1.0, 1),
                col("P11", "$P_{11}$", read::p11, 100.0, 2),
                col("P10", "$P_{10}$", read::p10, 100.0, 2),
                col("P01", "$P_{01}$", read::p01, 100.0, 2),
                col("E|μ|", "$\\mathbb{E}|\\mu|$", read::mean_abs_mu, 1.0, 3),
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
        preset = html_escape(dir.spec.preset.name()),
        body = html_body
    );
    atomic_write(&out.join("index.html"), html.as_bytes())?;
    atomic_write(&out.join("report.md"), md.as_bytes())?;
    Ok(Report { dir: out, markdown: md, artifacts, problems: inputs.problems })
}

pub(super) fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}
