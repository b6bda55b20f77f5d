//! The paper's two near-boundary margin conventions (Section `sec:geometry`), as distinct types.
//!
//! * [`RangeMargin`]: a fraction m of the action range. Near-bound iff |y| >= 1 - 2m in the
//!   normalized coordinate y = tanh u, i.e. |u| >= u*(m) = atanh(1 - 2m) (`eq:ustar`). Used by every
//!   tanh and Dog-Stand quantity.
//! * [`AbsoluteMargin`]: a distance d from either bound of a specific box [lo, hi]; near-bound iff
//!   a <= lo + d or a >= hi - d. Used by the clipped-Gaussian battery.
//!
//! On [0, 1] the two coincide (d = m); on [-1, 1] an absolute 0.05 is a 2.5% range margin. The only
//! conversions are [`RangeMargin::to_absolute`] and [`AbsoluteMargin::to_range`], which take the
//! box explicitly, so the conventions are never mixed silently.

use crate::GeometryError;
use crate::maps::ActionBox;

/// The paper's default margin, 5% of the range.
pub const DEFAULT_MARGIN_FRACTION: f64 = 0.05;

/// A fraction m in (0, 0.5) of the action range.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RangeMargin(f64);

impl RangeMargin {
    /// m must lie in the open interval (0, 0.5).
    pub fn new(m: f64) -> Result<Self, GeometryError> {
        if !(m.is_finite() && m > 0.0 && m < 0.5) {
            return Err(GeometryError::value("margin", m, "a fraction of the action range in (0, 0.5)"));
        }
        Ok(RangeMargin(m))
    }

    /// The paper's 5% margin.
    pub fn paper_default() -> Self {
        RangeMargin(DEFAULT_MARGIN_FRACTION)
    }

    pub fn fraction(&self) -> f64 {
        self.0
    }

    /// Threshold on |y| for y = tanh u in [-1, 1]: 1 - 2m.
    pub fn normalized_threshold(&self) -> f64 {
        1.0 - 2.0 * self.0
    }

    /// Latent threshold u*(m) = atanh(1 - 2m); u*(0.05) = 1.4722194896 (`eq:ustar`).
    pub fn latent_threshold(&self) -> f64 {
        u_star(self.0)
    }

    /// The same margin as a distance on `bx`: d = m (hi - lo).
    pub fn to_absolute(&self, bx: &ActionBox) -> AbsoluteMargin {
        AbsoluteMargin(self.0 * bx.width())
    }
}

/// u*(m) = atanh(1 - 2m), the latent threshold of a range-fraction margin m (`eq:ustar`).
pub fn u_star(m: f64) -> f64 {
    // atanh(1 - 2m) = 0.5 log((1 - m)/m): no cancellation for small m.
    0.5 * ((1.0 - m) / m).ln()
}

/// A distance d > 0 from either bound of a box.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AbsoluteMargin(f64);

impl AbsoluteMargin {
    /// d must be finite and positive; whether it fits a given box is checked where it is used
    /// ([`AbsoluteMargin::check_fits`]).
    pub fn new(d: f64) -> Result<Self, GeometryError> {
        if !(d.is_finite() && d > 0.0) {
            return Err(GeometryError::value("absolute margin", d, "a positive distance from the bound"));
        }
        Ok(AbsoluteMargin(d))
    }

    pub fn distance(&self) -> f64 {
        self.0
    }

    /// d must be below half the box width, or every action would be near a bound.
    pub fn check_fits(&self, bx: &ActionBox) -> Result<(), GeometryError> {
        if self.0 >= 0.5 * bx.width() {
            return Err(GeometryError::value(
                "absolute margin",
                self.0,
                format!("a distance in (0, {}) for the box [{}, {}]", 0.5 * bx.width(), bx.lo, bx.hi),
            ));
        }
        Ok(())
    }

    /// The lower and upper near-boundary thresholds on `bx`: (lo + d, hi - d).
    pub fn thresholds(&self, bx: &ActionBox) -> (f64, f64) {
        (bx.lo + self.0, bx.hi - self.0)
    }

    /// The same margin as a fraction of `bx`'s range: m = d / (hi - lo).
    pub fn to_range(&self, bx: &ActionBox) -> Result<RangeMargin, GeometryError> {
        self.check_fits(bx)?;
        RangeMargin::new(self.0 / bx.width())
    }
}
