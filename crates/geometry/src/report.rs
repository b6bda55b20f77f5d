//! The geometry report: the four cells (`eq:p11`) at one or more margins, the exact atom masses of
//! clipping, and the statistics of the state-conditioned means, for a batch of Gaussian means and
//! log sigmas under one bounded map. [`GeometryReport::compute`] is the one place where a map, a
//! margin convention and a batch become these numbers; `bppo geometry`, the canonical evaluator and
//! the margins and common-state audits call it, and the trainer's metrics call [`Boundary::cells`],
//! its per-margin part.

use serde::{Deserialize, Serialize};

use crate::GeometryError;
use crate::cells::{FourCells, IntervalSums, MeanStatistics, PolicyBatch};
use crate::maps::{ActionBox, ActionMap};
use crate::margin::{AbsoluteMargin, RangeMargin};

/// How a bounded map meets its box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Boundary {
    /// A tanh map onto `executed` (tanh01, tanh11 or an affine image of tanh). Near-boundary is
    /// judged in the normalized coordinate y = tanh u, and a mean counts as outside when it leaves
    /// [-1, 1], the box an unsquashed mean would be clipped to.
    Tanh { executed: ActionBox },
    /// Clipping onto `executed`: cells against the box itself, atoms at its bounds, and a mean
    /// counts as outside when it leaves the box.
    Clip { executed: ActionBox },
}

impl Boundary {
    /// The four cells of `batch` at `margin`, with the thresholds they were computed at.
    pub fn cells(&self, batch: &PolicyBatch<'_>, margin: &Margin) -> Result<CellsAtMargin, GeometryError> {
        let mut chunked = self.chunked_cells(margin, batch.action_dim())?;
        chunked.add(batch)?;
        chunked.finish()
    }

    /// [`Boundary::cells`] for a batch given in consecutive chunks of states: the same numbers, bit
    /// for bit, without holding every state at once.
    pub fn chunked_cells(&self, margin: &Margin, action_dim: usize) -> Result<ChunkedCells, GeometryError> {
        margin.check_fits(self)?;
        let (range, absolute) = match margin {
            Margin::Range(r) => (Some(r.fraction()), None),
            Margin::Absolute(a) => (None, Some(a.distance())),
        };
        Ok(match *self {
            Boundary::Tanh { executed } => {
                let r = margin.to_range(&executed)?;
                let u = r.latent_threshold();
                ChunkedCells {
                    margin: range,
                    absolute_margin: absolute,
                    range_fraction: absolute.map(|_| r.fraction()),
                    latent_threshold: Some(u),
                    thresholds: None,
                    sums: IntervalSums::new(-u, u, 0.0, action_dim),
                }
            }
            Boundary::Clip { executed } => {
                let a = match margin {
                    Margin::Range(r) => r.to_absolute(&executed),
                    Margin::Absolute(a) => *a,
                };
                a.check_fits(&executed)?;
                let (lo, hi) = a.thresholds(&executed);
                ChunkedCells {
                    margin: range,
                    absolute_margin: absolute,
                    range_fraction: None,
                    latent_threshold: None,
                    thresholds: Some([lo, hi]),
                    sums: IntervalSums::new(lo, hi, executed.centre(), action_dim),
                }
            }
        })
    }

    pub fn executed_box(&self) -> ActionBox {
        match *self {
            Boundary::Tanh { executed } | Boundary::Clip { executed } => executed,
        }
    }

    /// The box a mean is judged outside of.
    pub fn outside_box(&self) -> ActionBox {
        match *self {
            Boundary::Tanh { .. } => ActionBox::SYMMETRIC,
            Boundary::Clip { executed } => executed,
        }
    }
}

impl ActionMap {
    /// How this map meets its box.
    pub fn boundary(self) -> Boundary {
        let executed = self.action_box();
        match self.squash() {
            Some(_) => Boundary::Tanh { executed },
            None => Boundary::Clip { executed },
        }
    }
}

/// A margin in one of the paper's two conventions (`margin` module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Margin {
    /// A fraction of the action range.
    Range(RangeMargin),
    /// A distance from either bound of the executed box.
    Absolute(AbsoluteMargin),
}

impl Margin {
    /// Checks that the margin leaves a non-empty interior of `boundary`'s box.
    pub fn check_fits(&self, boundary: &Boundary) -> Result<(), GeometryError> {
        match self {
            Margin::Range(_) => Ok(()),
            Margin::Absolute(a) => a.check_fits(&boundary.executed_box()),
        }
    }

    /// The same margin as a fraction of the range of `bx`.
    pub fn to_range(&self, bx: &ActionBox) -> Result<RangeMargin, GeometryError> {
        match self {
            Margin::Range(r) => Ok(*r),
            Margin::Absolute(a) => a.to_range(bx),
        }
    }

    /// Threshold on |y| in the normalized coordinate [-1, 1] of `bx`.
    pub fn normalized_threshold(&self, bx: &ActionBox) -> Result<f64, GeometryError> {
        Ok(self.to_range(bx)?.normalized_threshold())
    }
}

/// The four cells at one margin, with the thresholds they were computed at.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellsAtMargin {
    /// The margin as a fraction of the range (range margins).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<f64>,
    /// The margin as a distance from either bound (absolute margins).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub absolute_margin: Option<f64>,
    /// Tanh maps with an absolute margin: the equivalent fraction of the map's range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub range_fraction: Option<f64>,
    /// Tanh maps: the latent threshold u* with |tanh u*| = 1 - 2m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub latent_threshold: Option<f64>,
    /// Clipping: the lower and upper thresholds in the box's coordinate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<[f64; 2]>,
    #[serde(flatten)]
    pub cells: FourCells,
}

/// The cells at one margin under construction from chunks of states ([`Boundary::chunked_cells`]).
#[derive(Debug, Clone)]
pub struct ChunkedCells {
    margin: Option<f64>,
    absolute_margin: Option<f64>,
    range_fraction: Option<f64>,
    latent_threshold: Option<f64>,
    thresholds: Option<[f64; 2]>,
    sums: IntervalSums,
}

impl ChunkedCells {
    /// Adds the next chunk of states (in the order of the whole batch).
    pub fn add(&mut self, batch: &PolicyBatch<'_>) -> Result<(), GeometryError> {
        self.sums.add(batch)
    }

    /// The cells of every state added so far.
    pub fn finish(&self) -> Result<CellsAtMargin, GeometryError> {
        Ok(CellsAtMargin {
            margin: self.margin,
            absolute_margin: self.absolute_margin,
            range_fraction: self.range_fraction,
            latent_threshold: self.latent_threshold,
            thresholds: self.thresholds,
            cells: self.sums.finish()?,
        })
    }
}

/// |mu| quantiles (NumPy's linear interpolation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AbsMuQuantiles {
    pub p90: f64,
    pub p95: f64,
    pub p99: f64,
}

/// Everything the paper reads off one batch of states (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometryReport {
    pub n_states: usize,
    pub action_dim: usize,
    /// One row per requested margin, in request order.
    pub margins: Vec<CellsAtMargin>,
    /// Clipping only: the probability masses exactly at the bounds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub atoms: Option<FourCells>,
    pub mean_abs_mu: f64,
    pub abs_mu_quantiles: AbsMuQuantiles,
    pub mean_log_std: f64,
    pub frac_mu_outside: f64,
    pub outside_box: [f64; 2],
}

impl GeometryReport {
    /// The report of `batch` under `boundary` at each of `margins`.
    pub fn compute(
        boundary: Boundary,
        batch: &PolicyBatch<'_>,
        margins: &[Margin],
    ) -> Result<GeometryReport, GeometryError> {
        let rows = margins.iter().map(|m| boundary.cells(batch, m)).collect::<Result<Vec<_>, _>>()?;
        let atoms = match boundary {
            Boundary::Clip { executed } => Some(FourCells::clip_atoms(batch, executed)),
            Boundary::Tanh { .. } => None,
        };
        let s = MeanStatistics::compute(batch, boundary.outside_box());
        Ok(GeometryReport {
            n_states: batch.n_states(),
            action_dim: batch.action_dim(),
            margins: rows,
            atoms,
            mean_abs_mu: s.mean_abs_mu,
            abs_mu_quantiles: AbsMuQuantiles { p90: s.abs_mu_p90, p95: s.abs_mu_p95, p99: s.abs_mu_p99 },
            mean_log_std: s.mean_log_std,
            frac_mu_outside: s.frac_mu_outside,
            outside_box: [s.outside_box.lo, s.outside_box.hi],
        })
    }

    /// The cells of the first margin (reports computed for one margin).
    pub fn cells(&self) -> &FourCells {
        &self.margins[0].cells
    }

    /// The row at range margin `m` or absolute margin `m`, if the report has it.
    pub fn at(&self, m: f64) -> Option<&CellsAtMargin> {
        self.margins.iter().find(|r| r.margin == Some(m) || r.absolute_margin == Some(m))
    }
}
