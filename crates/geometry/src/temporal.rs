//! Temporal structure of an executed action sequence y_t in [-1, 1]^d (Figure `fig:temporal`).
//!
//! Definitions (per component i, consecutive control steps t, t+1 of one episode; period dt):
//! * **flip**: a direct transition between the two near-boundary sides,
//!   (y_t >= c and y_{t+1} <= -c) or (y_t <= -c and y_{t+1} >= c), with c = 1 - 2m (0.9 at m = 5%).
//!   The flip rate in Hz is the flip count divided by the observed component-time,
//!   flips / (d * sum_episodes (T - 1) * dt): a per-component rate.
//! * **dwell**: the near-boundary set is |y| >= c. A dwell is a maximal run of consecutive steps of
//!   one component inside that set (either side; a flip continues the run since both endpoints are
//!   inside); its length in seconds is (run length in steps) * dt. The mean dwell time is the mean
//!   over all such runs of all components and episodes (runs cut by an episode end count as they
//!   are). `None` when no step is near a bound.
//! * **mean absolute first difference**: mean of |y_{t+1, i} - y_{t, i}| over all components and
//!   consecutive step pairs.

use crate::GeometryError;
use crate::margin::RangeMargin;

/// Counts accumulated over episodes; [`TemporalCounts::finish`] turns them into rates.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TemporalCounts {
    action_dim: usize,
    transitions: u64,
    flips: u64,
    dwell_runs: u64,
    dwell_steps: u64,
    abs_diff_sum: f64,
}

/// Flip rate, mean dwell and mean absolute first difference (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TemporalMetrics {
    pub flip_rate_hz: f64,
    pub mean_dwell_s: Option<f64>,
    pub mean_abs_first_difference: f64,
    pub flips: u64,
    pub dwell_runs: u64,
    /// Number of (t, t+1) step pairs per component summed over episodes.
    pub transitions: u64,
}

impl TemporalCounts {
    pub fn new(action_dim: usize) -> Result<Self, GeometryError> {
        if action_dim == 0 {
            return Err(GeometryError::value("action dimension d", 0, "d >= 1"));
        }
        Ok(TemporalCounts { action_dim, ..Default::default() })
    }

    /// Adds one episode, `y` row-major [T, d] with T >= 1 and every entry finite.
    pub fn add_episode(&mut self, y: &[f64], margin: RangeMargin) -> Result<(), GeometryError> {
        let d = self.action_dim;
        if y.is_empty() || !y.len().is_multiple_of(d) {
            return Err(GeometryError::BadShape {
                what: "action sequence".into(),
                got: y.len(),
                expected: format!("T*d with T >= 1, d = {d}"),
            });
        }
        if let Some((i, v)) = y.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(GeometryError::value(format!("action sequence[flat index {i}]"), v, "a finite number"));
        }
        let c = margin.normalized_threshold();
        let t_len = y.len() / d;
        for i in 0..d {
            let mut in_run = false;
            for t in 0..t_len {
                let v = y[t * d + i];
                let near = v.abs() >= c;
                if near {
                    self.dwell_steps += 1;
                    if !in_run {
                        self.dwell_runs += 1;
                    }
                }
                in_run = near;
                if t + 1 < t_len {
                    let w = y[(t + 1) * d + i];
                    if (v >= c && w <= -c) || (v <= -c && w >= c) {
                        self.flips += 1;
                    }
                    self.abs_diff_sum += (w - v).abs();
                }
            }
        }
        self.transitions += (t_len as u64 - 1) * d as u64;
        Ok(())
    }

    /// Rates for control period `dt` seconds (> 0). With no transitions (all episodes of length 1)
    /// the flip rate and mean difference are 0.
    pub fn finish(&self, control_period_s: f64) -> Result<TemporalMetrics, GeometryError> {
        if !(control_period_s.is_finite() && control_period_s > 0.0) {
            return Err(GeometryError::value("control period", control_period_s, "a positive number of seconds"));
        }
        let tr = self.transitions as f64;
        Ok(TemporalMetrics {
            flip_rate_hz: if self.transitions == 0 { 0.0 } else { self.flips as f64 / (tr * control_period_s) },
            mean_dwell_s: (self.dwell_runs > 0)
                .then(|| self.dwell_steps as f64 * control_period_s / self.dwell_runs as f64),
            mean_abs_first_difference: if self.transitions == 0 { 0.0 } else { self.abs_diff_sum / tr },
            flips: self.flips,
            dwell_runs: self.dwell_runs,
            transitions: self.transitions,
        })
    }
}

impl TemporalMetrics {
    /// Metrics of one episode `y` [T, d] at control period `dt` and margin m.
    pub fn compute(
        y: &[f64],
        action_dim: usize,
        control_period_s: f64,
        margin: RangeMargin,
    ) -> Result<TemporalMetrics, GeometryError> {
        let mut c = TemporalCounts::new(action_dim)?;
        c.add_episode(y, margin)?;
        c.finish(control_period_s)
    }
}
