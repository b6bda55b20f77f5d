//! dm_control's `rewards.tolerance` (dm_control 1.0.50 `utils/rewards.py`), the sigmoids the
//! DeepMind Control rewards are built from. Only the shapes bppo's tasks use are provided; the
//! arithmetic follows the Python expression by expression so results agree to the last bit.

/// Sigmoid shape of the out-of-bounds fall-off.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sigmoid {
    /// `exp(-0.5 (d s)^2)` with `s = sqrt(-2 ln v)`.
    Gaussian,
    /// `1 - d s` while `|d s| < 1`, else 0, with `s = 1 - v`.
    Linear,
}

/// 1 when `x` lies in `[lower, upper]`; otherwise the sigmoid of the distance to the nearest bound in
/// units of `margin`, equal to `value_at_margin` at distance `margin`. `margin` must be positive.
pub fn tolerance(x: f64, lower: f64, upper: f64, margin: f64, sigmoid: Sigmoid, value_at_margin: f64) -> f64 {
    debug_assert!(lower <= upper && margin > 0.0);
    if lower <= x && x <= upper {
        return 1.0;
    }
    let d = if x < lower { lower - x } else { x - upper } / margin;
    match sigmoid {
        Sigmoid::Gaussian => {
            let scale = (-2.0 * value_at_margin.ln()).sqrt();
            (-0.5 * (d * scale).powi(2)).exp()
        }
        Sigmoid::Linear => {
            let scaled = d * (1.0 - value_at_margin);
            if scaled.abs() < 1.0 { 1.0 - scaled } else { 0.0 }
        }
    }
}

/// dm_control's default `value_at_margin`.
pub const DEFAULT_VALUE_AT_MARGIN: f64 = 0.1;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inside_bounds_is_one_and_margin_gives_value_at_margin() {
        assert_eq!(tolerance(0.5, 0.3, f64::INFINITY, 0.3, Sigmoid::Gaussian, 0.1), 1.0);
        let at_margin = tolerance(0.0, 0.3, f64::INFINITY, 0.3, Sigmoid::Gaussian, 0.1);
        assert!((at_margin - 0.1).abs() < 1e-15, "{at_margin}");
        let lin = tolerance(0.0, 100.0, f64::INFINITY, 100.0, Sigmoid::Linear, 0.9);
        assert!((lin - 0.9).abs() < 1e-15, "{lin}");
        // Linear with value 0 at the margin reaches 0 there and stays 0 beyond.
        assert_eq!(tolerance(-2.0, 0.5, f64::INFINITY, 1.5, Sigmoid::Linear, 0.0), 0.0);
        let half = tolerance(-0.25, 0.5, f64::INFINITY, 1.5, Sigmoid::Linear, 0.0);
        assert!((half - 0.5).abs() < 1e-15, "{half}");
    }
}
