//! The rules of a policy head that depend on its kind alone ([`HeadKind`]), and where a Gaussian
//! head's log sigma comes from ([`LogStdKind`], [`StateLogStd`]). Every other module and crate asks
//! these; [`crate::head::ActionHead`] binds a kind to a task's box.

use crate::error::{PpoError, Result};
use geometry::GeometryError;
use geometry::margin::{AbsoluteMargin, RangeMargin};
use geometry::report::Margin;
use serde::{Deserialize, Serialize};

geometry::named_enum! {
    /// The policy distribution over the task's action box.
    pub enum HeadKind: "head" {
        /// Latent Gaussian, executed through a tanh map.
        Tanh = "tanh",
        /// Latent Gaussian, executed through a clip to the box.
        Clip = "clip",
        /// Beta distribution on the box.
        Beta = "beta",
    }
}

/// The rules that depend on the head and nothing else; every other crate asks these.
impl HeadKind {
    /// Whether the policy is a latent Gaussian with a mean and a state-independent log sigma
    /// (tanh and clip heads). Only these have the four cells, mean statistics, mean penalties, a
    /// latent interface box and the gradient audit's mean / log sigma decomposition.
    pub fn has_latent_gaussian(self) -> bool {
        self != HeadKind::Beta
    }

    /// How a margin value `m` is read for this head: a distance from either bound of the box for
    /// clip heads (the isolation battery's convention), a fraction of the range otherwise.
    pub fn margin(self, m: f64) -> Result<Margin, GeometryError> {
        Ok(match self {
            HeadKind::Clip => Margin::Absolute(AbsoluteMargin::new(m)?),
            HeadKind::Tanh | HeadKind::Beta => Margin::Range(RangeMargin::new(m)?),
        })
    }

    /// Width of the actor output for `d` action dimensions: `d` means, or `2 d` Beta concentrations.
    pub fn actor_outputs(self, d: usize) -> usize {
        match self {
            HeadKind::Beta => 2 * d,
            HeadKind::Tanh | HeadKind::Clip => d,
        }
    }
}

geometry::named_enum! {
    /// Where a Gaussian head's log sigma comes from.
    pub enum LogStdKind: "log_std" {
        /// One learned vector shared by every state (the paper's setting).
        Parameter = "parameter",
        /// Per state, `d` more actor outputs clamped to the range (SB3's SAC actor; default [-20, 2]).
        StateClamp = "state-clamp",
        /// Per state, `d` more actor outputs `z` mapped to `min + (max - min) (tanh z + 1) / 2`
        /// (CleanRL's SAC actor; default [-5, 2]).
        StateTanh = "state-tanh",
    }
}

impl LogStdKind {
    /// The range of a per-state log sigma when the configuration names none.
    pub fn default_range(self) -> Option<[f64; 2]> {
        match self {
            LogStdKind::Parameter => None,
            LogStdKind::StateClamp => Some([-20.0, 2.0]),
            LogStdKind::StateTanh => Some([-5.0, 2.0]),
        }
    }
}

/// A per-state log sigma: the map from the actor's extra outputs `z` to log sigma.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateLogStd {
    pub kind: LogStdKind,
    pub min: f64,
    pub max: f64,
}

impl StateLogStd {
    /// `kind` (a per-state kind) with `range` or its default range; `min < max`, both finite.
    pub fn new(kind: LogStdKind, range: Option<[f64; 2]>) -> Result<Option<Self>> {
        let Some([min, max]) = range.or(kind.default_range()) else { return Ok(None) };
        if kind == LogStdKind::Parameter {
            return Err(PpoError::Head(format!(
                "network.log_std_range = [{min}, {max}]: a range needs a per-state log_std (state-clamp or state-tanh)"
            )));
        }
        if !(min.is_finite() && max.is_finite() && min < max) {
            return Err(PpoError::Head(format!(
                "network.log_std_range = [{min}, {max}]: expected finite bounds with min < max"
            )));
        }
        Ok(Some(Self { kind, min, max }))
    }

    /// log sigma of an output `z`.
    pub fn log_std(&self, z: f64) -> f64 {
        match self.kind {
            LogStdKind::StateTanh => self.min + 0.5 * (self.max - self.min) * (z.tanh() + 1.0),
            _ => z.clamp(self.min, self.max),
        }
    }

    /// d log sigma / d z; a clamp passes the gradient on its closed range, as `torch.clamp` does.
    pub fn derivative(&self, z: f64) -> f64 {
        match self.kind {
            LogStdKind::StateTanh => {
                let t = z.tanh();
                0.5 * (self.max - self.min) * (1.0 - t * t)
            }
            _ => ((self.min..=self.max).contains(&z)) as u8 as f64,
        }
    }

    /// The output `z` whose log sigma is `v` (the bias that starts a zero-weight head at `v`).
    pub fn output_for(&self, v: f64) -> Result<f64> {
        if !(self.min < v && v < self.max) {
            return Err(PpoError::Head(format!(
                "network.log_std_init = {v}: expected a value inside the per-state range ({}, {})",
                self.min, self.max
            )));
        }
        Ok(match self.kind {
            LogStdKind::StateTanh => (2.0 * (v - self.min) / (self.max - self.min) - 1.0).atanh(),
            _ => v,
        })
    }
}
