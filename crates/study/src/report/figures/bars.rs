//! The bar figures: grouped bars (the four cells, gradient parts), the entropy cosine, the
//! temporal metrics.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::style::*;
use crate::error::Result;
use crate::report::tables::display_name;
/// One group of bars: a condition's values, one per series, and an optional marker per series
/// (drawn as a diamond on the bar).
pub(super) struct Bars {
    pub(super) label: String,
    pub(super) values: Vec<f64>,
    pub(super) markers: Vec<Option<f64>>,
}

pub(super) fn draw_grouped_bars<DB: DrawingBackend>(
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
    let names: Vec<String> = groups.iter().map(|g| display_name(&g.label)).collect();
    let entries: Vec<(String, Mark)> =
        series.iter().enumerate().map(|(si, s)| (s.to_string(), Mark::Square(PALETTE[si % PALETTE.len()]))).collect();
    let plot = with_legend(root, &entries)?;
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
        .x_label_formatter(&category_labels(&names))
        .y_desc(ydesc)
        .y_label_formatter(&ticks(ymin, ymax))
        .label_style(("sans-serif", if n > 6 { 11 } else { 14 }))
        .draw()
        .map_err(pe)?;
    let k = series.len() as f64;
    let w = 0.8 / k;
    for si in 0..series.len() {
        let c = PALETTE[si % PALETTE.len()];
        chart
            .draw_series(groups.iter().enumerate().map(|(gi, g)| {
                let x0 = gi as f64 - 0.4 + si as f64 * w;
                Rectangle::new([(x0, 0.0), (x0 + w * 0.9, g.values[si])], c.filled())
            }))
            .map_err(pe)?;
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

pub(super) fn draw_cosine<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    cos: &[(String, Option<f64>)],
) -> Result<()> {
    let n = cos.len();
    let labels: Vec<String> = cos.iter().map(|c| c.0.clone()).collect();
    let names: Vec<String> = labels.iter().map(|l| display_name(l)).collect();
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
        .x_label_formatter(&category_labels(&names))
        .y_desc("cos(g_μ,ent, μ)")
        .y_label_formatter(&ticks(-1.05, 1.05))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(pe)?;
    for (i, (_, v)) in cos.iter().enumerate() {
        let x = i as f64;
        match v {
            Some(v) => {
                let c = color_of(&labels, &labels[i]);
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

pub(super) fn draw_temporal<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    rows: &[(String, [f64; 4])],
) -> Result<()> {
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
        let labels: Vec<String> = vals.iter().map(|v| v.0.clone()).collect();
        let names: Vec<String> = labels.iter().map(|l| display_name(l)).collect();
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
            .x_label_formatter(&category_labels(&names))
            .label_style(("sans-serif", 12))
            .y_label_formatter(&ticks(0.0, ymax))
            .x_label_style(("sans-serif", 9))
            .draw()
            .map_err(pe)?;
        for (gi, (l, v)) in vals.iter().enumerate() {
            let k = v.len() as f64;
            let w = 0.7 / k;
            // The condition's colour; the deterministic bar of the flip-rate panel in a lighter shade.
            let c = color_of(&labels, l);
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
