//! The line figures: mean log sigma during training, action traces, values across checkpoints or
//! coefficients, the operating-regime scatter.

use std::collections::BTreeMap;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::*;
use crate::error::Result;
use crate::report::stat;
use crate::report::tables::display_name;
/// What [`draw_log_std`] draws: the conditions shown, the steps from which on, and the terminal
/// canonical values `(label, step, mean log sigma)` drawn as open circles.
pub(super) struct LogStdView<'a> {
    pub(super) shown: &'a [String],
    pub(super) from_step: f64,
    pub(super) terminal: &'a [(String, f64, f64)],
}

pub(super) fn draw_log_std<DB: DrawingBackend>(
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
    let drawn = labels.iter().filter(|l| curves.keys().any(|(cl, _)| cl == *l));
    let plot = with_legend(root, &condition_entries(labels, drawn, |c| Mark::Line(c, 3)))?;
    let mut chart = ChartBuilder::on(&plot)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x0.max(0.0)..x1, y0..y1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .x_label_formatter(&steps_label)
        .y_label_formatter(&ticks(y0, y1))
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
        chart.draw_series(LineSeries::new(mean, c.stroke_width(3))).map_err(pe)?;
        chart
            .draw_series(terminal.iter().filter(|t| &t.0 == l).map(|t| Circle::new((t.1, t.2), 6, c.stroke_width(2))))
            .map_err(pe)?;
    }
    Ok(())
}

pub(super) fn draw_traces<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: &[String],
    traces: &[(String, eval::results::ActionTrace)],
) -> Result<()> {
    let shown = &traces[..traces.len().min(6)];
    let panels = root.split_evenly((shown.len(), 1));
    for (panel, (l, t)) in panels.iter().zip(shown) {
        let mut chart = ChartBuilder::on(panel)
            .margin(6)
            .caption(format!("{}: {:.1}% near a bound", display_name(l), 100.0 * t.near_boundary), ("sans-serif", 13))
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

pub(super) fn draw_lines<DB: DrawingBackend>(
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
    let mut drawn: Vec<&String> = Vec::new();
    for (l, _) in series.keys() {
        if !drawn.contains(&l) {
            drawn.push(l);
        }
    }
    let plot = with_legend(root, &condition_entries(labels, drawn, |c| Mark::Line(c, 2)))?;
    let mut chart = ChartBuilder::on(&plot)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x0..x1, y_lo..y1)
        .map_err(pe)?;
    let mut mesh = chart.configure_mesh();
    let (x_ticks, y_ticks) = (ticks(x0, x1), ticks(y_lo, y1));
    mesh.x_desc(xdesc).y_desc(ydesc).label_style(("sans-serif", 14)).y_label_formatter(&y_ticks);
    if xdesc == "environment steps" {
        mesh.x_label_formatter(&steps_label);
    } else {
        mesh.x_label_formatter(&x_ticks);
    }
    mesh.draw().map_err(pe)?;
    for ((l, _), pts) in series {
        let c = color_of(labels, l);
        chart.draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)).point_size(4)).map_err(pe)?;
    }
    Ok(())
}

pub(super) fn draw_regime<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    labels: &[String],
    pts: &[(String, f64, f64, Option<f64>)],
) -> Result<()> {
    if pts.is_empty() {
        return empty(root, "the operating regimes");
    }
    let (x0, x1) = bounds(pts.iter().map(|p| p.1));
    let (y0, y1) = bounds(pts.iter().map(|p| p.2));
    let drawn = labels.iter().filter(|l| pts.iter().any(|p| &p.0 == *l));
    let plot = with_legend(root, &condition_entries(labels, drawn, Mark::Dot))?;
    let mut chart = ChartBuilder::on(&plot)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(x0.min(0.0)..x1 * 1.1, y0..y1)
        .map_err(pe)?;
    chart
        .configure_mesh()
        .x_desc("P10 (%)")
        .y_desc("mean log σ")
        .x_label_formatter(&ticks(x0.min(0.0), x1 * 1.1))
        .y_label_formatter(&ticks(y0, y1))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(pe)?;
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
        chart.draw_series(std::iter::once(Circle::new((mx, my), 10, c.stroke_width(3)))).map_err(pe)?;
        // The label sits beside the seed-mean circle (offset in pixels), not on it.
        let label = format!("{}{ret}", display_name(l));
        chart
            .draw_series(std::iter::once(
                EmptyElement::at((mx, my)) + Text::new(label, (14, -22), ("sans-serif", 14).into_font()),
            ))
            .map_err(pe)?;
    }
    Ok(())
}
