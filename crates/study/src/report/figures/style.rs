//! What every figure shares: one colour per condition, the display names, one legend mechanism
//! (a column of its own to the right of the plot, so it never covers data), tick and value
//! labels, axis ranges.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::super::tables::display_name;
use crate::error::{Result, StudyError};

pub(super) const W: u32 = 900;
pub(super) const H: u32 = 520;
pub(super) const PALETTE: [RGBColor; 8] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

pub(super) fn pe<E: std::fmt::Debug>(e: E) -> StudyError {
    StudyError::Report(format!("drawing failed: {e:?}"))
}

/// One colour per condition in every figure of every study: the paper's conditions and isolation
/// configurations by name; any other label by its place in the study's list.
pub(super) fn color_of(labels: &[String], l: &str) -> RGBColor {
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
pub(super) fn three_significant(y: f64) -> String {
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
pub(super) fn steps_label(x: &f64) -> String {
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

pub(super) fn empty<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, what: &str) -> Result<()> {
    root.draw(&Text::new(
        format!("no verified results yet for {what}"),
        (40, (H / 2) as i32),
        ("sans-serif", 20).into_font().color(&RED),
    ))
    .map_err(pe)?;
    Ok(())
}

pub(super) fn bounds(vals: impl Iterator<Item = f64>) -> (f64, f64) {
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

/// How a legend entry is marked.
#[derive(Clone, Copy)]
pub(super) enum Mark {
    /// A line of the given width (line figures).
    Line(RGBColor, u32),
    /// A filled square (bar series).
    Square(RGBColor),
    /// A filled dot (scatter points).
    Dot(RGBColor),
}

/// The one legend of every figure: a column to the right of the plot, as wide as its longest
/// entry, so that it never covers data. Draws `entries` into it and returns the plot's area (all
/// of `root` when there is nothing to list).
pub(super) fn with_legend<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    entries: &[(String, Mark)],
) -> Result<DrawingArea<DB, Shift>> {
    if entries.is_empty() {
        return Ok(root.clone());
    }
    let font: TextStyle = ("sans-serif", 14).into_font().into();
    let widest = entries.iter().filter_map(|(s, _)| root.estimate_text_size(s, &font).ok()).map(|(w, _)| w).max();
    let width = 36 + widest.unwrap_or(0).min(root.dim_in_pixel().0 / 3);
    let (plot, legend) = root.split_horizontally(root.dim_in_pixel().0.saturating_sub(width));
    for (i, (name, mark)) in entries.iter().enumerate() {
        let y = 30 + 24 * i as i32;
        match *mark {
            Mark::Line(c, w) => legend.draw(&PathElement::new(vec![(2, y), (20, y)], c.stroke_width(w))),
            Mark::Square(c) => legend.draw(&Rectangle::new([(5, y - 6), (17, y + 6)], c.filled())),
            Mark::Dot(c) => legend.draw(&Circle::new((11, y), 5, c.filled())),
        }
        .map_err(pe)?;
        legend.draw(&Text::new(name.clone(), (26, y - 8), font.clone())).map_err(pe)?;
    }
    Ok(plot)
}

/// The legend entries of conditions, by display name, in the order given.
pub(super) fn condition_entries<'a>(
    labels: &[String],
    shown: impl IntoIterator<Item = &'a String>,
    mark: impl Fn(RGBColor) -> Mark,
) -> Vec<(String, Mark)> {
    shown.into_iter().map(|l| (display_name(l), mark(color_of(labels, l)))).collect()
}

/// Tick labels for an axis from `lo` to `hi`: as many decimals as the tick spacing needs, and a
/// plain `0` where rounding leaves a signed zero (`-0.0`).
pub(super) fn ticks(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let step = ((hi - lo).abs() / 10.0).max(f64::MIN_POSITIVE);
    let decimals = (-step.log10().floor()).clamp(0.0, 6.0) as usize;
    move |v: &f64| {
        let t = format!("{v:.decimals$}");
        if t.parse::<f64>() == Ok(0.0) { "0".to_string() } else { t }
    }
}

/// The x tick labels of a category axis (one category at each integer): its name there, nothing
/// between.
pub(super) fn category_labels(names: &[String]) -> impl Fn(&f64) -> String + '_ {
    move |x: &f64| names.get(x.round() as usize).filter(|_| (x - x.round()).abs() < 1e-6).cloned().unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_never_print_a_signed_zero_and_follow_the_spacing() {
        let t = ticks(-1.05, 1.05);
        assert_eq!(t(&-0.0), "0");
        assert_eq!(t(&-0.04), "0");
        assert_eq!(t(&-0.5), "-0.5");
        let t = ticks(-0.002, 0.012);
        assert_eq!(t(&-0.0001), "0");
        assert_eq!(t(&0.004), "0.004");
        assert_eq!(ticks(0.0, 3000.0)(&1500.0), "1500");
    }

    #[test]
    fn run_labels_are_shown_by_their_paper_names() {
        assert_eq!(display_name("latent"), "H(u)");
        assert_eq!(display_name("executed"), "H(a)");
        assert_eq!(display_name("motor"), "Motor, 14D");
        assert_eq!(display_name("ent-3e-4"), "ent-3e-4");
    }
}
