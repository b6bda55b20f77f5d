//! The paper's figures, drawn with plotters into SVG (inlined in the HTML) and PNG.
use std::collections::BTreeMap;

use crate::error::{Result, StudyError};
use eval::results::EvalResult;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::*;
use crate::plan::run_dir_name;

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

fn pe<E: std::fmt::Debug>(e: E) -> StudyError {
    StudyError::Report(format!("drawing failed: {e:?}"))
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

/// One colour per condition in every figure of every study: the paper's conditions and isolation
/// configurations by name; any other label by its place in the study's list.
fn color_of(labels: &[String], l: &str) -> RGBColor {
    match l {
        "latent" => RGBColor(214, 39, 40),
        "none" => RGBColor(127, 127, 127),
        "executed" => RGBColor(31, 119, 180),
        "tanh2-penalty" => RGBColor(255, 127, 14),
        "l2-penalty" => RGBColor(44, 160, 44),
        "motor" => RGBColor(140, 86, 75),
        "override" => RGBColor(227, 119, 194),
        "filter" => RGBColor(23, 190, 207),
        "symmetric-tau" => RGBColor(188, 189, 34),
        "beta" => RGBColor(148, 103, 189),
        _ => PALETTE[labels.iter().position(|x| x == l).unwrap_or(0) % PALETTE.len()],
    }
}

/// A bar's value with three significant digits (0.0173, 14.2, 0), so that small values still read.
fn three_significant(y: f64) -> String {
    if y == 0.0 || !y.is_finite() {
        return format!("{y}");
    }
    if y.abs() < 1e-3 {
        return format!("{y:.2e}");
    }
    let decimals = (2 - y.abs().log10().floor() as i32).max(0) as usize;
    format!("{y:.decimals$}")
}

/// Environment steps as a reader of the paper writes them: 500k, 1M, 2.5M.
fn steps_label(x: &f64) -> String {
    let a = x.abs();
    let (v, unit) = if a >= 1e6 {
        (x / 1e6, "M")
    } else if a >= 1e3 {
        (x / 1e3, "k")
    } else {
        (*x, "")
    };
    let mut t = format!("{v:.2}");
    while t.contains('.') && (t.ends_with('0') || t.ends_with('.')) {
        t.pop();
    }
    format!("{t}{unit}")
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
    // A single value (one evaluated checkpoint, say) gets a range around it that reads as whole
    // numbers, not a sliver of 1e-3 around 3,000,320.
    let pad = if hi - lo <= 1e-9 * hi.abs().max(1.0) { 0.1 * hi.abs().max(1.0) } else { (hi - lo) * 0.08 };
    (lo - pad, hi + pad)
}

/// What [`draw_log_std`] draws: the conditions shown, the steps from which on, and the terminal
/// canonical values `(label, step, mean log sigma)` drawn as open circles.
struct LogStdView<'a> {
    shown: &'a [String],
    from_step: f64,
    terminal: &'a [(String, f64, f64)],
}

fn draw_log_std<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: &[String],
    curves: &BTreeMap<(String, u64), Vec<(f64, f64)>>,
    view: &LogStdView<'_>,
) -> Result<()> {
    let curves: BTreeMap<(String, u64), Vec<(f64, f64)>> = curves
        .iter()
        .filter(|((l, _), _)| view.shown.contains(l))
        .map(|(k, v)| (k.clone(), v.iter().copied().filter(|p| p.0 >= view.from_step).collect::<Vec<_>>()))
        .filter(|(_, v)| !v.is_empty())
        .collect();
    let curves = &curves;
    if curves.is_empty() {
        return empty(root, "training curves");
    }
    let terminal: Vec<&(String, f64, f64)> = view.terminal.iter().filter(|t| view.shown.contains(&t.0)).collect();
    let (x0, x1) = bounds(curves.values().flatten().map(|p| p.0).chain(terminal.iter().map(|t| t.1)));
    let (y0, y1) = bounds(curves.values().flatten().map(|p| p.1).chain(terminal.iter().map(|t| t.2)));
    let mut chart = ChartBuilder::on(root)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x0.max(0.0)..x1, y0..y1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .x_label_formatter(&steps_label)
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
        chart
            .draw_series(terminal.iter().filter(|t| &t.0 == l).map(|t| Circle::new((t.1, t.2), 6, c.stroke_width(2))))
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

/// One group of bars: a condition's values, one per series, and an optional marker per series
/// (drawn as a diamond on the bar).
struct Bars {
    label: String,
    values: Vec<f64>,
    markers: Vec<Option<f64>>,
}

fn draw_grouped_bars<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    ydesc: &str,
    series: &[&str],
    groups: &[Bars],
) -> Result<()> {
    if groups.is_empty() {
        return empty(root, "the bars");
    }
    // At least [0, 1] for percentages; small quantities (gradients) get their own range.
    let top = groups.iter().flat_map(|g| g.values.iter().copied()).fold(0.0f64, f64::max);
    let bottom = groups.iter().flat_map(|g| g.values.iter().copied()).fold(0.0f64, f64::min);
    let magnitude = top.max(-bottom);
    let floor = if magnitude >= 1.0 || magnitude == 0.0 { 1.0 } else { magnitude };
    let ymax = top.max(if bottom < 0.0 { 0.1 * floor } else { floor }) * 1.12;
    let ymin = bottom * 1.12;
    let n = groups.len();
    let names: Vec<String> = groups.iter().map(|g| g.label.clone()).collect();
    // The legend gets a column of its own to the right, as wide as its longest name, so that it
    // never covers a bar.
    let legend_font: TextStyle = ("sans-serif", 14).into_font().into();
    let name_width = series.iter().filter_map(|s| root.estimate_text_size(s, &legend_font).ok()).map(|(w, _)| w);
    let legend_width = 30 + name_width.max().unwrap_or(0).min(root.dim_in_pixel().0 / 3);
    let (plot, legend) = root.split_horizontally(root.dim_in_pixel().0.saturating_sub(legend_width));
    let mut chart = ChartBuilder::on(&plot)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), ymin..ymax)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&|x| {
            names.get(x.round() as usize).filter(|_| (x - x.round()).abs() < 1e-6).cloned().unwrap_or_default()
        })
        .y_desc(ydesc)
        .label_style(("sans-serif", if n > 6 { 11 } else { 14 }))
        .draw()
        .map_err(pe)?;
    let k = series.len() as f64;
    let w = 0.8 / k;
    for (si, sname) in series.iter().enumerate() {
        let c = PALETTE[si % PALETTE.len()];
        chart
            .draw_series(groups.iter().enumerate().map(|(gi, g)| {
                let x0 = gi as f64 - 0.4 + si as f64 * w;
                Rectangle::new([(x0, 0.0), (x0 + w * 0.9, g.values[si])], c.filled())
            }))
            .map_err(pe)?;
        let y = 30 + 24 * si as i32;
        legend.draw(&Rectangle::new([(4, y - 6), (16, y + 6)], c.filled())).map_err(pe)?;
        legend.draw(&Text::new(sname.to_string(), (22, y - 8), legend_font.clone())).map_err(pe)?;
        // Every bar carries its value, so that a P10 of 0.4% is still read (and told from zero).
        chart
            .draw_series(groups.iter().enumerate().map(|(gi, g)| {
                let x0 = gi as f64 - 0.4 + si as f64 * w;
                let v = g.values[si];
                let y = if v >= 0.0 { v + 0.015 * ymax } else { v - 0.02 * (ymax - ymin) };
                Text::new(three_significant(v), (x0, y), ("sans-serif", 11).into_font())
            }))
            .map_err(pe)?;
        let diamonds: Vec<(f64, f64)> = groups
            .iter()
            .enumerate()
            .filter_map(|(gi, g)| Some((gi as f64 - 0.4 + (si as f64 + 0.45) * w, (*g.markers.get(si)?)?)))
            .collect();
        let dx = 0.12 * w;
        let dy = 0.015 * (ymax - ymin);
        chart
            .draw_series(
                diamonds.iter().map(|&(x, y)| {
                    Polygon::new(vec![(x - dx, y), (x, y + dy), (x + dx, y), (x, y - dy)], BLACK.filled())
                }),
            )
            .map_err(pe)?;
    }
    Ok(())
}

fn draw_traces<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: &[String],
    traces: &[(String, eval::results::ActionTrace)],
) -> Result<()> {
    let shown = &traces[..traces.len().min(6)];
    let panels = root.split_evenly((shown.len(), 1));
    for (panel, (l, t)) in panels.iter().zip(shown) {
        let mut chart = ChartBuilder::on(panel)
            .margin(6)
            .caption(format!("{l}: {:.1}% near a bound", 100.0 * t.near_boundary), ("sans-serif", 13))
            .x_label_area_size(22)
            .y_label_area_size(45)
            .build_cartesian_2d(0f64..t.steps.max(1) as f64, -1.05f64..1.05)
            .map_err(pe)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .y_labels(3)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(pe)?;
        for edge in [-0.9, 0.9] {
            chart
                .draw_series(std::iter::once(plotters::element::DashedPathElement::new(
                    vec![(0.0, edge), (t.steps as f64, edge)],
                    5,
                    4,
                    BLACK.mix(0.5).stroke_width(1),
                )))
                .map_err(pe)?;
        }
        let base = color_of(labels, l);
        for j in 0..t.action_dim.min(3) {
            let c = base.mix(1.0 - 0.3 * j as f64);
            let pts = (0..t.steps).map(|k| (k as f64, t.y[k * t.action_dim + j]));
            chart.draw_series(LineSeries::new(pts, c.stroke_width(1))).map_err(pe)?;
        }
    }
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
    // Probabilities stay above 0; a quantity that is negative somewhere (log sigma) keeps its range.
    let y_lo = if series.values().flatten().all(|p| p.1 >= 0.0) { y0.max(0.0) } else { y0 };
    let mut chart = ChartBuilder::on(root)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y_lo..y1)
        .map_err(pe)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(xdesc).y_desc(ydesc).label_style(("sans-serif", 14));
    if xdesc == "environment steps" {
        mesh.x_label_formatter(&steps_label);
    }
    mesh.draw().map_err(pe)?;
    let mut labelled = std::collections::BTreeSet::new();
    for ((l, _), pts) in series {
        let c = color_of(labels, l);
        let s = chart.draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)).point_size(4)).map_err(pe)?;
        if labelled.insert(l.clone()) {
            s.label(l.as_str()).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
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
                let c = color_of(&names, &names[i]);
                chart
                    .draw_series(std::iter::once(Rectangle::new([(x - 0.3, 0.0), (x + 0.3, *v)], c.filled())))
                    .map_err(pe)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("{v:+.3}"),
                        (x - 0.1, if *v >= 0.0 { v + 0.04 } else { v - 0.04 }),
                        ("sans-serif", 12).into_font(),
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
    chart.configure_mesh().x_desc("P10 (%)").y_desc("mean log σ").label_style(("sans-serif", 14)).draw().map_err(pe)?;
    // The paper's dashed link between pre-tanh L2 and H(a): nearly matched mean geometry, different
    // dispersion (a comparison, not a causal path).
    let centre = |l: &str| -> Option<(f64, f64)> {
        let mine: Vec<_> = pts.iter().filter(|p| p.0 == l).collect();
        let n = mine.len() as f64;
        (n > 0.0).then(|| (mine.iter().map(|p| p.1).sum::<f64>() / n, mine.iter().map(|p| p.2).sum::<f64>() / n))
    };
    if let (Some(a), Some(b)) = (centre("l2-penalty"), centre("executed")) {
        chart
            .draw_series(std::iter::once(plotters::element::DashedPathElement::new(
                vec![a, b],
                8,
                6,
                BLACK.stroke_width(2),
            )))
            .map_err(pe)?;
    }
    for l in labels {
        let mine: Vec<_> = pts.iter().filter(|p| &p.0 == l).collect();
        if mine.is_empty() {
            continue;
        }
        let c = color_of(labels, l);
        chart.draw_series(mine.iter().map(|p| Circle::new((p.1, p.2), 4, c.filled()))).map_err(pe)?;
        let sx = stat(&mine.iter().map(|p| p.1).collect::<Vec<_>>()).expect("at least one seed");
        let sy = stat(&mine.iter().map(|p| p.2).collect::<Vec<_>>()).expect("at least one seed");
        let (mx, my) = (sx.mean, sy.mean);
        // Sample-SD bars in both coordinates (none for a single seed).
        if let (Some(dx), Some(dy)) = (sx.sd, sy.sd) {
            chart
                .draw_series([
                    PathElement::new(vec![(mx - dx, my), (mx + dx, my)], c.stroke_width(2)),
                    PathElement::new(vec![(mx, my - dy), (mx, my + dy)], c.stroke_width(2)),
                ])
                .map_err(pe)?;
        }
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
    let titles = ["flip rate (Hz): stochastic | deterministic (light)", "mean dwell (s), stochastic", "det. mean |Δy|"];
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
            .x_label_style(("sans-serif", 9))
            .draw()
            .map_err(pe)?;
        for (gi, (l, v)) in vals.iter().enumerate() {
            let k = v.len() as f64;
            let w = 0.7 / k;
            // The condition's colour; the deterministic bar of the flip-rate panel in a lighter shade.
            let c = color_of(&names, l);
            for (si, y) in v.iter().enumerate() {
                let x0 = gi as f64 - 0.35 + si as f64 * w;
                let fill = if si == 0 { c.filled() } else { c.mix(0.4).filled() };
                chart
                    .draw_series(std::iter::once(Rectangle::new([(x0, 0.0), (x0 + w * 0.9, *y)], fill)))
                    .map_err(pe)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        three_significant(*y),
                        (x0, y + 0.02 * ymax),
                        ("sans-serif", 10).into_font(),
                    )))
                    .map_err(pe)?;
            }
        }
    }
    Ok(())
}
