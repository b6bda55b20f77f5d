//! Action maps from the latent Gaussian coordinate u to the executed action, and their stable
//! log-Jacobians (appendix "Four-sample antithetic estimator for H(a)").
//!
//! The naive form log(1 - tanh^2 u) underflows to -inf once tanh u rounds to +-1 (|u| >~ 19 in
//! f64); the softplus forms below are finite for every finite u, which is why the appendix uses
//! them. All log-Jacobians here share the derivative d/du = -2 tanh u.

use std::f64::consts::LN_2;

use crate::special::softplus;

/// 2 log sech u = 2 (log 2 - |u| - softplus(-2|u|)), finite for every finite u.
///
/// This equals the appendix's -2u - 2 softplus(-2u) + 2 log 2 (the function is even in u); using
/// |u| keeps both terms small for large negative u instead of cancelling two large numbers.
#[inline]
pub fn log_sech2(u: f64) -> f64 {
    let a = u.abs();
    2.0 * (LN_2 - a - softplus(-2.0 * a))
}

/// Stable log-Jacobian of a = (tanh u + 1) / 2:
/// l01(u) = log 2 - 2u - 2 softplus(-2u) = log(sech^2 u / 2).
#[inline]
pub fn log_jacobian_01(u: f64) -> f64 {
    log_sech2(u) - LN_2
}

/// Stable log-Jacobian of y = tanh u: l11(u) = log 4 - 2u - 2 softplus(-2u) = log sech^2 u.
#[inline]
pub fn log_jacobian_11(u: f64) -> f64 {
    log_sech2(u)
}

/// d/du of every tanh log-Jacobian here (`l01`, `l11`, affine boxes): -2 tanh u.
#[inline]
pub fn d_log_jacobian(u: f64) -> f64 {
    -2.0 * u.tanh()
}

/// The naive log-Jacobian log(1 - tanh^2 u) of y = tanh u; -inf once tanh u rounds to +-1.
/// Kept only so tests and `bppo entropy check` can show why the stable form is needed.
pub fn naive_log_jacobian_11(u: f64) -> f64 {
    let t = u.tanh();
    (1.0 - t * t).ln()
}

crate::named_enum! {
    /// The two smooth squashing maps of the paper.
    pub enum SquashMap: "squashing map" {
        /// Muscle activations: a = (tanh u + 1) / 2 in (0, 1).
        Tanh01 = "tanh01",
        /// Normalized motor coordinate (Dog-Stand): y = tanh u in (-1, 1).
        Tanh11 = "tanh11",
    }
}

impl SquashMap {
    /// Forward map.
    #[inline]
    pub fn apply(self, u: f64) -> f64 {
        match self {
            SquashMap::Tanh01 => 0.5 * (u.tanh() + 1.0),
            SquashMap::Tanh11 => u.tanh(),
        }
    }

    /// Stable componentwise log-Jacobian ([`log_jacobian_01`] or [`log_jacobian_11`]).
    #[inline]
    pub fn log_jacobian(self, u: f64) -> f64 {
        match self {
            SquashMap::Tanh01 => log_jacobian_01(u),
            SquashMap::Tanh11 => log_jacobian_11(u),
        }
    }

    /// d/du of the log-Jacobian, -2 tanh u for both maps.
    #[inline]
    pub fn d_log_jacobian(self, u: f64) -> f64 {
        d_log_jacobian(u)
    }

    /// The executed action box.
    pub fn action_box(self) -> ActionBox {
        match self {
            SquashMap::Tanh01 => ActionBox::UNIT,
            SquashMap::Tanh11 => ActionBox::SYMMETRIC,
        }
    }
}

/// A closed action box [lo, hi] (per component, the same for every dimension).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActionBox {
    pub lo: f64,
    pub hi: f64,
}

impl ActionBox {
    /// The muscle box [0, 1].
    pub const UNIT: ActionBox = ActionBox { lo: 0.0, hi: 1.0 };
    /// The motor box [-1, 1].
    pub const SYMMETRIC: ActionBox = ActionBox { lo: -1.0, hi: 1.0 };

    /// A box with finite lo < hi.
    pub fn new(lo: f64, hi: f64) -> Result<Self, crate::GeometryError> {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(crate::GeometryError::value("action box", format!("[{lo}, {hi}]"), "finite lo < hi"));
        }
        Ok(ActionBox { lo, hi })
    }

    pub fn width(&self) -> f64 {
        self.hi - self.lo
    }

    /// The box centre, mu_c of the clipping cells.
    pub fn centre(&self) -> f64 {
        0.5 * (self.lo + self.hi)
    }

    pub fn contains(&self, x: f64) -> bool {
        x >= self.lo && x <= self.hi
    }
}

/// A box whose bounds differ per dimension, `[low_i, high_i]` (Gymnasium's `Box` with array bounds).
///
/// A clip map onto it is, in dimension `i`, the clip map onto [0, 1] after the increasing affine
/// map `x -> (x - low_i) / (high_i - low_i)`, because clipping commutes with such a map. A clipped
/// Gaussian `N(mu_i, sigma_i^2)` on the box therefore has the geometry of `N(mu'_i, sigma'_i^2)`
/// clipped to [0, 1], with `mu'_i = (mu_i - low_i) / (high_i - low_i)` and
/// `log sigma'_i = log sigma_i - ln(high_i - low_i)`: its cells, atoms and margins (fractions of
/// each dimension's range) are clip01's on those coordinates. (A tanh map needs none of this: its
/// cells are read on the latent, whatever affine map follows the squashing.)
#[derive(Debug, Clone, PartialEq)]
pub struct PerDimensionBox {
    low: Vec<f64>,
    high: Vec<f64>,
}

impl PerDimensionBox {
    /// Bounds of equal length, each dimension finite with `low < high`.
    pub fn new(low: Vec<f64>, high: Vec<f64>) -> Result<Self, crate::GeometryError> {
        if low.len() != high.len() || low.is_empty() {
            return Err(crate::GeometryError::value(
                "box bounds",
                format!("low of length {} and high of length {}", low.len(), high.len()),
                "two non-empty arrays of the same length",
            ));
        }
        if let Some(i) = (0..low.len()).find(|&i| !(low[i].is_finite() && high[i].is_finite() && low[i] < high[i])) {
            return Err(crate::GeometryError::value(
                format!("box dimension {i}"),
                format!("[{}, {}]", low[i], high[i]),
                "finite bounds with low < high",
            ));
        }
        Ok(Self { low, high })
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// The box as one [`ActionBox`] when every dimension has the same bounds.
    pub fn uniform(&self) -> Option<ActionBox> {
        let (lo, hi) = (self.low[0], self.high[0]);
        (self.low.iter().all(|&l| l == lo) && self.high.iter().all(|&h| h == hi)).then_some(ActionBox { lo, hi })
    }

    /// Means (`[n, d]`, row-major) and log sigmas (`[d]` or `[n, d]`) of a policy with
    /// `action_dim` dimensions (this box's) in each dimension's unit coordinates (see the type's
    /// docs).
    pub fn onto_unit(
        &self,
        mu: &[f64],
        log_std: &[f64],
        action_dim: usize,
    ) -> Result<(Vec<f64>, Vec<f64>), crate::GeometryError> {
        let d = self.dim();
        if action_dim != d {
            return Err(crate::GeometryError::value(
                "box bounds",
                format!("{d} dimensions"),
                format!("one bound per action dimension ({action_dim})"),
            ));
        }
        if !mu.len().is_multiple_of(d) || !log_std.len().is_multiple_of(d) {
            return Err(crate::GeometryError::value(
                "means and log sigmas on a per-dimension box",
                format!("{} and {} values", mu.len(), log_std.len()),
                format!("whole rows of the box's {d} dimensions"),
            ));
        }
        let range: Vec<f64> = self.low.iter().zip(&self.high).map(|(l, h)| h - l).collect();
        let mu = mu.iter().enumerate().map(|(k, m)| (m - self.low[k % d]) / range[k % d]).collect();
        let log_std = log_std.iter().enumerate().map(|(k, l)| l - range[k % d].ln()).collect();
        Ok((mu, log_std))
    }

    /// A policy whose clip `map` executes onto this box instead of `map`'s own: its means and log
    /// sigmas in unit coordinates ([`PerDimensionBox::onto_unit`]), reported under
    /// [`ActionMap::Clip01`]. A tanh map is an error (its cells do not depend on the box).
    pub fn clip_rows(
        &self,
        map: ActionMap,
        mu: &[f64],
        log_std: &[f64],
        action_dim: usize,
    ) -> Result<(ActionMap, Vec<f64>, Vec<f64>), crate::GeometryError> {
        if !map.is_clip() {
            return Err(crate::GeometryError::value(
                "map with a per-dimension box",
                map.name(),
                "a clip map (a tanh map's cells live in its latent whatever the box)",
            ));
        }
        let (mu, log_std) = self.onto_unit(mu, log_std, action_dim)?;
        Ok((ActionMap::Clip01, mu, log_std))
    }
}

/// y = tanh u followed by the fixed affine map y -> lo + (hi - lo)(y + 1)/2 onto a box.
///
/// Its log-Jacobian is l11(u) + log((hi - lo)/2): the affine constant shifts H(a) by a term
/// independent of the policy parameters and leaves every entropy gradient unchanged
/// (Section `sec:geometry`, after `eq:ratio`). `TanhAffine::new(0, 1)` is exactly [`SquashMap::Tanh01`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TanhAffine {
    pub target: ActionBox,
}

impl TanhAffine {
    pub fn new(lo: f64, hi: f64) -> Result<Self, crate::GeometryError> {
        Ok(TanhAffine { target: ActionBox::new(lo, hi)? })
    }

    #[inline]
    pub fn apply(&self, u: f64) -> f64 {
        self.target.lo + self.target.width() * 0.5 * (u.tanh() + 1.0)
    }

    /// The constant log((hi - lo)/2) added to l11.
    #[inline]
    pub fn log_jacobian_offset(&self) -> f64 {
        (0.5 * self.target.width()).ln()
    }

    #[inline]
    pub fn log_jacobian(&self, u: f64) -> f64 {
        log_jacobian_11(u) + self.log_jacobian_offset()
    }

    #[inline]
    pub fn d_log_jacobian(&self, u: f64) -> f64 {
        d_log_jacobian(u)
    }
}

/// Hard clipping of the latent sample to [lo, hi]. Not smooth and not invertible: it has no
/// log-Jacobian, and it puts exact probability atoms on the bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clip {
    pub lo: f64,
    pub hi: f64,
}

impl Clip {
    pub fn new(lo: f64, hi: f64) -> Result<Self, crate::GeometryError> {
        let b = ActionBox::new(lo, hi)?;
        Ok(Clip { lo: b.lo, hi: b.hi })
    }

    #[inline]
    pub fn apply(&self, u: f64) -> f64 {
        u.clamp(self.lo, self.hi)
    }

    pub fn action_box(&self) -> ActionBox {
        ActionBox { lo: self.lo, hi: self.hi }
    }
}

crate::named_enum! {
    /// The four maps accepted by `bppo geometry --map`.
    pub enum ActionMap: "map" {
        Tanh01 = "tanh01",
        Tanh11 = "tanh11",
        /// Clip to [0, 1].
        Clip01 = "clip01",
        /// Clip to [-1, 1].
        Clip11 = "clip11",
    }
}

impl ActionMap {
    /// The executed box: [0, 1] for `tanh01`/`clip01`, [-1, 1] for `tanh11`/`clip11`.
    pub fn action_box(self) -> ActionBox {
        match self {
            ActionMap::Tanh01 | ActionMap::Clip01 => ActionBox::UNIT,
            ActionMap::Tanh11 | ActionMap::Clip11 => ActionBox::SYMMETRIC,
        }
    }

    /// The smooth map, if this is one.
    pub fn squash(self) -> Option<SquashMap> {
        match self {
            ActionMap::Tanh01 => Some(SquashMap::Tanh01),
            ActionMap::Tanh11 => Some(SquashMap::Tanh11),
            _ => None,
        }
    }

    pub fn is_clip(self) -> bool {
        self.squash().is_none()
    }
}

/// (2 log sech u, tanh u) from one `expm1` and one `ln_1p`: the hot loop of the antithetic
/// estimator needs both at every sample. Matches [`log_sech2`] and `f64::tanh` to a few ulps.
#[inline]
pub fn log_sech2_and_tanh(u: f64) -> (f64, f64) {
    let a = u.abs();
    let em = (-2.0 * a).exp_m1(); // e^{-2|u|} - 1 in (-1, 0]
    let t = -em / (2.0 + em); // tanh |u| = (1 - e^{-2|u|}) / (1 + e^{-2|u|})
    let ls = 2.0 * (LN_2 - a - (1.0 + em).ln_1p());
    (ls, t.copysign(u))
}
