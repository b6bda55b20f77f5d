//! The paper's figures, drawn with plotters into SVG (inlined in the HTML) and PNG.
use std::collections::BTreeMap;

use crate::error::{Result, StudyError};
use eval::results::EvalResult;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::*;
use crate::plan::run_dir_name;

mod bars;
mod lines;
mod style;

use bars::{Bars, draw_cosine, draw_grouped_bars, draw_temporal};
use lines::{LogStdView, draw_lines, draw_log_std, draw_regime, draw_traces};
use style::{H, W, pe};

pub struct Figure {
    pub key: String,
    pub caption: String,
    pub svg: String,
    pub png: Vec<u8>,
    pub sources: Vec<String>,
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
    .map_err(|e| StudyError::Report(e.to_string()))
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
    let png = std::fs::read(&tmp).map_err(StudyError::io(format!("reading {}", tmp.display())))?;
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
    // Open circles: each seed's canonical mean log σ at the last evaluated checkpoint.
    let mut terminal: Vec<(String, f64, f64)> = Vec::new();
    for l in &labels {
        for r in final_results(dir, inputs, JobKind::Eval, l) {
            if let (Some(step), Some(v)) = (r.step, r.eval().and_then(super::read::mean_log_std)) {
                terminal.push((l.clone(), step as f64, v));
            }
        }
    }
    let all_view = LogStdView { shown: &labels, from_step: 0.0, terminal: &terminal };
    figs.push(both!(
        "log-std-training",
        "Mean log σ during training: seed mean (thick), min–max envelope (shaded), individual seeds (thin); open circles: each seed's canonical value at the last evaluated checkpoint.",
        train_sources.clone(),
        |root: &DrawingArea<_, Shift>| draw_log_std(root, &labels, curves, &all_view)
    )?);
    // fig:myomech A2: the late half of training for no entropy and H(a), whose curves the H(u) one
    // dwarfs on a common axis.
    let late: Vec<String> = ["none", "executed"].iter().map(|s| s.to_string()).filter(|l| labels.contains(l)).collect();
    if late.len() == 2 {
        let last = curves.values().flatten().map(|p| p.0).fold(0.0f64, f64::max);
        let late_view = LogStdView { shown: &late, from_step: 0.5 * last, terminal: &terminal };
        figs.push(both!(
            "log-std-late",
            "Late training (second half of the steps), no entropy and H(a) only: mean log σ as in the training figure.",
            train_sources,
            |root: &DrawingArea<_, Shift>| draw_log_std(root, &labels, curves, &late_view)
        )?);
    }

    // fig:phenomenon A: the first stochastic evaluation episode's executed actions (fixed reset
    // seed, first 300 steps), first seed of each condition, its first three action dimensions.
    let mut traces: Vec<(String, eval::results::ActionTrace)> = Vec::new();
    let mut src = Vec::new();
    for l in &labels {
        let rs = final_results(dir, inputs, JobKind::Eval, l);
        if let Some(r) = rs.iter().filter(|r| r.eval().and_then(|e| e.trace.as_ref()).is_some()).min_by_key(|r| r.seed)
        {
            src.push(r.rel.clone());
            traces.push((l.clone(), r.eval().and_then(|e| e.trace.clone()).expect("filtered")));
        }
    }
    if !traces.is_empty() {
        figs.push(both!(
            "action-traces",
            "Executed actions y in [-1, 1] of the first stochastic evaluation episode (fixed reset seed, not selected), first 300 control steps, first three action dimensions, first seed of each condition; dashed: the 5% margin (|y| = 0.9). The percentage is this trace's near-boundary share, not the canonical aggregate.",
            src,
            |root: &DrawingArea<_, Shift>| draw_traces(root, &labels, &traces)
        )?);
    }

    // B: four-cell bars at the final checkpoint, the interaction term, and for clip heads the
    // exact clipping-atom mass of P11 / P10 / P01 as diamonds (fig:phenomenon B).
    let mut cells: Vec<Bars> = Vec::new();
    let mut src = Vec::new();
    for l in &labels {
        let rs = final_results(dir, inputs, JobKind::Eval, l);
        src.extend(rs.iter().map(|r| r.rel.clone()));
        let m = |k: fn(&geometry::cells::FourCells) -> f64| {
            stat(&rs.iter().filter_map(|r| r.eval()?.cells().map(k)).collect::<Vec<_>>()).map(|s| 100.0 * s.mean)
        };
        let atom = |k: fn(&geometry::cells::FourCells) -> f64| {
            let xs: Vec<f64> = rs.iter().filter_map(|r| r.eval()?.geometry.as_ref()?.atoms.as_ref().map(k)).collect();
            stat(&xs).map(|s| 100.0 * s.mean)
        };
        if let (Some(a), Some(b), Some(c), Some(d), Some(i)) =
            (m(|c| c.p11), m(|c| c.p10), m(|c| c.p01), m(|c| c.p00), m(|c| c.interaction))
        {
            let atoms = [atom(|c| c.p11), atom(|c| c.p10), atom(|c| c.p01), None, None];
            cells.push(Bars { label: l.clone(), values: vec![a, b, c, d, i], markers: atoms.to_vec() });
        }
    }
    let with_atoms = cells.iter().any(|b| b.markers.iter().any(Option::is_some));
    let caption = if with_atoms {
        "Same-state decomposition at the final checkpoint: P11 (actual), P10 (mean only), P01 (variance only), P00 (centred) and the interaction P11 − P10 − P01 + P00, seed means, percent; diamonds: exact clipping-atom mass."
    } else {
        "Same-state decomposition at the final checkpoint: P11 (actual), P10 (mean only), P01 (variance only), P00 (centred) and the interaction P11 − P10 − P01 + P00, seed means, percent."
    };
    figs.push(both!("four-cells", caption, src, |root: &DrawingArea<_, Shift>| draw_grouped_bars(
        root,
        "Near-boundary occupancy (%)",
        &["P11", "P10", "P01", "P00", "interaction"],
        &cells
    ))?);

    // fig:phenomenon C: the share of state-conditioned means outside the box (executed as a
    // bound exactly by a clip head) next to the mean-only cell P10.
    let mut outside: Vec<Bars> = Vec::new();
    let mut src = Vec::new();
    for l in &labels {
        let rs = final_results(dir, inputs, JobKind::Eval, l);
        let m = |f: fn(&EvalResult) -> Option<f64>| {
            stat(&rs.iter().filter_map(|r| r.eval().and_then(f)).collect::<Vec<_>>()).map(|s| 100.0 * s.mean)
        };
        let frac = |e: &EvalResult| e.geometry.as_ref().map(|g| g.frac_mu_outside);
        if let (Some(o), Some(p10)) = (m(frac), m(super::read::p10)) {
            src.extend(rs.iter().map(|r| r.rel.clone()));
            outside.push(Bars { label: l.clone(), values: vec![o, p10], markers: vec![] });
        }
    }
    figs.push(both!("means-outside", "Share of state-conditioned means outside the box they are judged against (percent of state-action components): the executable box for clip heads, where such a mean is executed exactly at a bound, and the latent interval [-1, 1] for tanh heads; next to the mean-only cell P10, seed means.", src, |root: &DrawingArea<_, Shift>| draw_grouped_bars(root, "percent", &["means outside the box", "P10"], &outside))?);

    // C: P11 across evaluated checkpoints, per seed.
    let mut series: BTreeMap<(String, u64), Vec<(f64, f64)>> = BTreeMap::new();
    let mut src = Vec::new();
    for r in inputs.results.get(&JobKind::Eval).into_iter().flatten() {
        let p11 = r.eval().and_then(super::read::p11);
        if let (Some(l), Some(s), Some(step), Some(p)) = (&r.label, r.seed, r.step, p11) {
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
        let vals: Vec<f64> = rs.iter().filter_map(|r| r.gradients()?.mu.entropy.cosine.map(|c| c.mean)).collect();
        cos.push((l.clone(), stat(&vals).map(|s| s.mean)));
    }
    // fig:myomech C: the frozen-buffer decomposition of the first audited seed, surrogate against
    // entropy, for the means (<g_mu, mu>, per component) and for log sigma.
    let mut mu_parts: Vec<Bars> = Vec::new();
    let mut ls_parts: Vec<Bars> = Vec::new();
    let mut gsrc = Vec::new();
    for l in &labels {
        let rs = final_results(dir, inputs, JobKind::Gradients, l);
        let Some(first) = rs.iter().filter(|r| r.gradients().is_some()).min_by_key(|r| r.seed) else { continue };
        let g = first.gradients().expect("filtered");
        gsrc.push(first.rel.clone());
        mu_parts.push(Bars {
            label: l.clone(),
            values: vec![g.mu.surrogate.dot_mu.mean, g.mu.entropy.dot_mu.mean],
            markers: vec![],
        });
        ls_parts.push(Bars {
            label: l.clone(),
            values: vec![g.log_std.surrogate.mean, g.log_std.entropy.mean],
            markers: vec![],
        });
    }
    if !mu_parts.is_empty() {
        figs.push(both!(
            "gradient-decomposition",
            "Frozen-buffer gradient decomposition of each condition's first audited seed, mean over buffers: top, ⟨g_μ, μ⟩ per component for the surrogate and the entropy term; bottom, the log σ loss gradient (positive lowers σ).",
            gsrc,
            |root: &DrawingArea<_, Shift>| -> Result<()> {
                let (left, right) = root.split_vertically(H / 2);
                draw_grouped_bars(&left, "⟨g_μ, μ⟩", &["surrogate", "entropy"], &mu_parts)?;
                draw_grouped_bars(&right, "log σ gradient", &["surrogate", "entropy"], &ls_parts)
            }
        )?);
    }

    if !cos.is_empty() {
        figs.push(both!("entropy-cosine", "Entropy mean-force cosine with μ (frozen buffers); × marks conditions whose entropy mean gradient is exactly zero (cosine undefined).", src, |root: &DrawingArea<_, Shift>| draw_cosine(root, &cos))?);
    }

    // E: operating regime scatter.
    let mut pts: Vec<(String, f64, f64, Option<f64>)> = Vec::new();
    let mut src = Vec::new();
    for l in &labels {
        for r in final_results(dir, inputs, JobKind::Eval, l) {
            let Some(e) = r.eval() else { continue };
            if let (Some(p10), Some(ls)) = (super::read::p10(e), super::read::mean_log_std(e)) {
                pts.push((l.clone(), 100.0 * p10, ls, super::read::r_stoch(e)));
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
        let m = |f: fn(&EvalResult) -> Option<f64>| {
            stat(&rs.iter().filter_map(|r| r.eval().and_then(f)).collect::<Vec<_>>()).map(|s| s.mean)
        };
        if let (Some(a), Some(b), Some(c), Some(d)) = (
            m(|e| Some(e.stochastic.temporal.flip_rate_hz)),
            m(|e| Some(e.deterministic.temporal.flip_rate_hz)),
            m(|e| e.stochastic.temporal.mean_dwell_s),
            m(|e| Some(e.deterministic.temporal.mean_abs_diff)),
        ) {
            temporal.push((l.clone(), [a, b, c, d]));
        }
    }
    // The entropy-coefficient sweep: P10 and mean log σ against log10 c_ent, one line per condition.
    let sweep = super::entropy_sweep(dir);
    if !sweep.is_empty() {
        let mut p10: BTreeMap<(String, u64), Vec<(f64, f64)>> = BTreeMap::new();
        let mut log_std: BTreeMap<(String, u64), Vec<(f64, f64)>> = BTreeMap::new();
        let mut src = Vec::new();
        for (label, _, c) in sweep.iter().filter(|s| s.2 > 0.0) {
            let Some(kind) = dir.plan.condition(label).map(|rc| rc.condition.to_string()) else { continue };
            let rs = final_results(dir, inputs, JobKind::Eval, label);
            src.extend(rs.iter().map(|r| r.rel.clone()));
            let evals: Vec<&EvalResult> = rs.iter().filter_map(|r| r.eval()).collect();
            let mean = |f: fn(&EvalResult) -> Option<f64>| stat(&evals.iter().filter_map(|e| f(e)).collect::<Vec<_>>());
            if let Some(s) = mean(super::read::p10) {
                p10.entry((kind.clone(), 0)).or_default().push((c.log10(), 100.0 * s.mean));
            }
            if let Some(s) = mean(super::read::mean_log_std) {
                log_std.entry((kind, 0)).or_default().push((c.log10(), s.mean));
            }
        }
        for v in p10.values_mut().chain(log_std.values_mut()) {
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        let kinds: Vec<String> = vec!["latent".into(), "executed".into()];
        figs.push(both!(
            "ent-sweep-p10",
            "P10 at the final checkpoint against log10 of the entropy coefficient, seed means, percent (c_ent = 0 is in the table).",
            src.clone(),
            |root: &DrawingArea<_, Shift>| draw_lines(root, "log10 c_ent", "P10 (%)", &kinds, &p10)
        )?);
        figs.push(both!(
            "ent-sweep-log-std",
            "Mean log σ at the final checkpoint against log10 of the entropy coefficient, seed means.",
            src,
            |root: &DrawingArea<_, Shift>| draw_lines(root, "log10 c_ent", "mean log σ", &kinds, &log_std)
        )?);
    }

    figs.push(both!("temporal", "Temporal execution structure: opposite-boundary flip rate (Hz, stochastic and deterministic), mean near-boundary dwell (s, stochastic), deterministic mean |y_{t+1} − y_t|.", src, |root: &DrawingArea<_, Shift>| draw_temporal(root, &temporal))?);
    Ok(figs)
}

/// The task-axis figures: P10 and mean log σ at the final checkpoint against log2 of the action
/// dimension, one line per condition (seed means).
pub fn dims(dir: &StudyDir, inputs: &Inputs) -> Result<Vec<Figure>> {
    let labels: Vec<String> = dir.spec.conditions.iter().map(|c| c.label.clone()).collect();
    let mut p10: BTreeMap<(String, u64), Vec<(f64, f64)>> = BTreeMap::new();
    let mut log_std: BTreeMap<(String, u64), Vec<(f64, f64)>> = BTreeMap::new();
    let mut src = Vec::new();
    for t in &dir.spec.tasks {
        for c in &dir.spec.conditions {
            let rs = final_results(dir, inputs, JobKind::Eval, &format!("{}-{}", t.label, c.label));
            src.extend(rs.iter().map(|r| r.rel.clone()));
            let evals: Vec<&EvalResult> = rs.iter().filter_map(|r| r.eval()).collect();
            let Some(d) = evals.iter().find_map(|e| super::read::action_dim(e)) else { continue };
            let mean = |f: fn(&EvalResult) -> Option<f64>| stat(&evals.iter().filter_map(|e| f(e)).collect::<Vec<_>>());
            if let Some(s) = mean(super::read::p10) {
                p10.entry((c.label.clone(), 0)).or_default().push((d.log2(), 100.0 * s.mean));
            }
            if let Some(s) = mean(super::read::mean_log_std) {
                log_std.entry((c.label.clone(), 0)).or_default().push((d.log2(), s.mean));
            }
        }
    }
    for v in p10.values_mut().chain(log_std.values_mut()) {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(vec![
        both!(
            "dims-p10",
            "P10 (mean beyond the 5% threshold, action inside) at the final checkpoint against log2 of the action dimension, seed means, percent.",
            src.clone(),
            |root: &DrawingArea<_, Shift>| draw_lines(root, "log2 action dimension", "P10 (%)", &labels, &p10)
        )?,
        both!(
            "dims-log-std",
            "Mean log σ at the final checkpoint against log2 of the action dimension, seed means.",
            src,
            |root: &DrawingArea<_, Shift>| draw_lines(root, "log2 action dimension", "mean log σ", &labels, &log_std)
        )?,
    ])
}
