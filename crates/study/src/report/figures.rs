//! The paper's figures, drawn with plotters into SVG (inlined in the HTML) and PNG.
use std::collections::BTreeMap;

use anyhow::{Context, Result, anyhow};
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
        let m = |k: fn(&geometry::cells::FourCells) -> f64| {
            stat(&rs.iter().filter_map(|r| r.eval()?.cells().map(k)).collect::<Vec<_>>()).map(|s| 100.0 * s.mean)
        };
        if let (Some(a), Some(b), Some(c), Some(d)) = (m(|c| c.p11), m(|c| c.p10), m(|c| c.p01), m(|c| c.p00)) {
            cells.push((l.clone(), [a, b, c, d]));
        }
    }
    figs.push(both!("four-cells", "Same-state decomposition at the final checkpoint: P11 (actual), P10 (mean only), P01 (variance only), P00 (centred), seed means, percent.", src, |root: &DrawingArea<_, Shift>| draw_grouped_bars(root, "Near-boundary occupancy (%)", &["P11", "P10", "P01", "P00"], &cells))?);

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
                chart
                    .draw_series(std::iter::once(Rectangle::new([(x - 0.3, 0.0), (x + 0.3, *v)], PALETTE[1].filled())))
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
