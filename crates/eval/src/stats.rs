//! Summaries over statistical units (training seeds, frozen buffers).

use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Mean with a two-sided 95% Student-t interval over independent units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanCi {
    pub mean: f64,
    pub sd: f64,
    pub n: usize,
    /// `[lo, hi]`; equal to `[mean, mean]` when n = 1 or the values are identical.
    pub ci95: [f64; 2],
}

pub fn mean_sd(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let sd = if xs.len() > 1 { (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { 0.0 };
    (mean, sd)
}

/// `xs` must be non-empty.
pub fn t_interval(xs: &[f64]) -> MeanCi {
    assert!(!xs.is_empty(), "t_interval of no values");
    let (mean, sd) = mean_sd(xs);
    let n = xs.len();
    let half = if n > 1 && sd > 0.0 {
        let t = StudentsT::new(0.0, 1.0, (n - 1) as f64).expect("dof >= 1").inverse_cdf(0.975);
        t * sd / (n as f64).sqrt()
    } else {
        0.0
    };
    MeanCi { mean, sd, n, ci95: [mean - half, mean + half] }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_interval_matches_tables() {
        // t_{0.975, 9} = 2.262157; values 1..=10 have mean 5.5 and sd 3.02765.
        let xs: Vec<f64> = (1..=10).map(f64::from).collect();
        let ci = t_interval(&xs);
        assert!((ci.mean - 5.5).abs() < 1e-12);
        let half = 2.262157 * 3.0276503540974917 / 10f64.sqrt();
        assert!((ci.ci95[1] - (5.5 + half)).abs() < 1e-5, "{ci:?}");
        assert!((ci.ci95[0] - (5.5 - half)).abs() < 1e-5, "{ci:?}");
    }
}
