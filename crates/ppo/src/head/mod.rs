//! Policy heads: how the actor output becomes a distribution, a stored sample and an executed action.
//!
//! * [`HeadKind::Tanh`]: latent Gaussian `u = mu + sigma * eps` (`eq:latent`), executed action
//!   `f(u)` with `f` = `Tanh01` (`a = (tanh u + 1)/2`) or `Tanh11` (`y = tanh u`), then the affine map
//!   onto the task's box when that box is not the map's own.
//! * [`HeadKind::Clip`]: the same latent Gaussian, executed action `clip(u, low, high)`.
//! * [`HeadKind::Beta`]: Beta(alpha, beta) per dimension on [0, 1] (Chou et al. 2017), scaled onto the
//!   box; the actor outputs `2 d` values `z` and `alpha = softplus(z_alpha) + 1`,
//!   `beta = softplus(z_beta) + 1` (concentrations >= 1, so the density is unimodal and finite). There
//!   is no silent fallback: a non-finite concentration is an error, and a sample that rounds onto an
//!   edge of [0, 1] is moved inside by [`BETA_EDGE`] and *counted* (`beta_edge_clamps` in the metrics).
//!
//! For the Gaussian heads the stored sample is the latent `u` and the PPO ratio is the latent Gaussian
//! density ratio (`eq:ratio`: the Jacobian cancels). For Beta the stored sample is `x` in (0, 1).
//!
//! The Gaussian heads' log sigma is either one learned vector shared by every state (the paper's,
//! CleanRL's and SB3's PPO) or, with a [`StateLogStd`], `d` further actor outputs `z` per state
//! mapped into a range: clamped (SB3's SAC actor, [-20, 2]) or tanh-rescaled (CleanRL's SAC actor,
//! [-5, 2]). Every method that takes `log_std` takes the shared vector (empty for a per-state head)
//! and resolves the state's own log sigma from the row.
//!
//! The SB3 preset's latent interface box (`latent_box = 10`): the environment receives
//! `f(clip(u, -10, 10))`, the buffer keeps the unclipped `u`; clipped components are counted.

use crate::error::{PpoError, Result};
use geometry::beta::BetaDist;
use geometry::entropy::{antithetic_executed_entropy_into, latent_entropy};
use geometry::maps::{ActionBox, PerDimensionBox, SquashMap};

use geometry::report::Boundary;
use geometry::special::{HALF_LOG_2PI, softplus};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::gsde::Gsde;
pub use crate::head_kind::{HeadKind, LogStdKind, StateLogStd};
use crate::objective::EntropyTerm;

/// A Beta sample is kept at least this far from 0 and 1 (see the module docs).
pub const BETA_EDGE: f64 = 1e-12;

/// A head bound to a task's action box.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionHead {
    pub kind: HeadKind,
    /// The tanh map whose Jacobian defines H(a) (and which `Tanh` heads apply before the affine map).
    pub squash: SquashMap,
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    /// SB3's latent interface box: the environment gets `f(clip(u, -b, b))`.
    pub latent_box: Option<f64>,
    /// Per-state log sigma from the actor (Gaussian heads); `None`: the shared vector.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_log_std: Option<StateLogStd>,
    /// gSDE (Gaussian heads): log sigma per state from the policy's features and its `P` matrix,
    /// carried in the actor output row like a per-state log sigma ([`crate::gsde`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gsde: Option<Gsde>,
}

/// Per-step bookkeeping of what the head had to clip or clamp.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClipCounts {
    /// Latent components outside the latent interface box.
    pub latent_components: u64,
    /// Steps (state x environment) with at least one such component.
    pub latent_steps: u64,
    /// Beta samples moved off an edge of [0, 1].
    pub beta_edge_clamps: u64,
}

impl ActionHead {
    pub fn new(
        kind: HeadKind,
        squash: SquashMap,
        low: Vec<f64>,
        high: Vec<f64>,
        latent_box: Option<f64>,
    ) -> Result<Self> {
        if low.len() != high.len() || low.is_empty() {
            return Err(PpoError::Head(format!("action box bounds have lengths {} and {}", low.len(), high.len())));
        }
        for i in 0..low.len() {
            if !(low[i].is_finite() && high[i].is_finite() && low[i] < high[i]) {
                return Err(PpoError::Head(format!(
                    "action box dimension {i} is [{}, {}]; a {kind:?} head needs finite bounds with low < high",
                    low[i], high[i]
                )));
            }
        }
        if let Some(b) = latent_box
            && (b.is_nan() || b <= 0.0)
        {
            return Err(PpoError::Head(format!("latent_box = {b}: expected a positive half-width")));
        }
        Ok(Self { kind, squash, low, high, latent_box, state_log_std: None, gsde: None })
    }

    /// This head with a per-state log sigma (`None` keeps the shared vector); a Beta head has none.
    pub fn with_state_log_std(mut self, state: Option<StateLogStd>) -> Result<Self> {
        if state.is_some() && !self.has_latent_gaussian() {
            return Err(PpoError::Head(format!(
                "a per-state log_std needs a Gaussian head (tanh or clip), not {}",
                self.kind
            )));
        }
        self.state_log_std = state;
        Ok(self)
    }

    /// This head exploring by gSDE (`None` keeps independent Gaussian noise); Gaussian heads with
    /// the shared log sigma only.
    pub fn with_gsde(mut self, gsde: Option<Gsde>) -> Result<Self> {
        if gsde.is_some() && !self.has_log_std_parameter() {
            return Err(PpoError::Head(format!(
                "exploration = gsde needs a Gaussian head (tanh or clip) with network.log_std = parameter, not a {} head{}",
                self.kind,
                if self.state_log_std.is_some() { " with a per-state log_std" } else { "" }
            )));
        }
        self.gsde = gsde;
        Ok(self)
    }

    /// Whether log sigma is one learned vector (the Gaussian heads without [`StateLogStd`] or gSDE).
    pub fn has_log_std_parameter(&self) -> bool {
        self.has_latent_gaussian() && !self.has_state_log_std()
    }

    /// Whether each state has its own log sigma, carried in the actor output row after the means
    /// (a [`StateLogStd`] head or gSDE).
    pub fn has_state_log_std(&self) -> bool {
        self.state_log_std.is_some() || self.gsde.is_some()
    }

    /// A state's log sigma from its row entry `z`, and `d log sigma / d z`.
    fn state_map(&self, z: f64) -> (f64, f64) {
        match &self.state_log_std {
            Some(s) => (s.log_std(z), s.derivative(z)),
            // gSDE rows carry log sigma itself.
            None => (z, 1.0),
        }
    }

    /// The log sigma of the state whose actor output is `out`: the shared `log_std`, or the state's
    /// own, written into `buf`.
    pub fn row_log_std<'a>(&self, out: &[f64], log_std: &'a [f64], buf: &'a mut Vec<f64>) -> &'a [f64] {
        if !self.has_state_log_std() {
            return log_std;
        }
        let d = self.action_dim();
        buf.clear();
        buf.extend(out[d..2 * d].iter().map(|&z| self.state_map(z).0));
        buf
    }

    /// The means `[n, d]` and log sigma (`[d]` shared or `[n, d]` per state) of `n` actor output
    /// rows, in the shapes [`geometry::cells::PolicyBatch`] takes.
    pub fn gaussian_rows<'a>(
        &self,
        actor_out: &'a [f64],
        log_std: &'a [f64],
        n: usize,
    ) -> (std::borrow::Cow<'a, [f64]>, std::borrow::Cow<'a, [f64]>) {
        use std::borrow::Cow;
        if !self.has_state_log_std() {
            return (Cow::Borrowed(actor_out), Cow::Borrowed(log_std));
        }
        let (d, w) = (self.action_dim(), self.actor_outputs());
        let rows = actor_out.chunks_exact(w).take(n);
        let mu = rows.clone().flat_map(|r| r[..d].iter().copied()).collect();
        let ls = rows.flat_map(|r| r[d..].iter().map(|&z| self.state_map(z).0)).collect();
        (Cow::Owned(mu), Cow::Owned(ls))
    }

    /// The mean columns of `n` rows of a per-output quantity (actor outputs, or a gradient with
    /// respect to them) of a Gaussian head, `[n, d]`.
    pub fn mean_columns<'a>(&self, rows: &'a [f64], n: usize) -> std::borrow::Cow<'a, [f64]> {
        if !self.has_state_log_std() {
            return std::borrow::Cow::Borrowed(rows);
        }
        let (d, w) = (self.action_dim(), self.actor_outputs());
        rows.chunks_exact(w).take(n).flat_map(|r| r[..d].iter().copied()).collect()
    }

    /// Adds `coef * d_log_std` (a gradient with respect to the state's log sigma) where it belongs:
    /// to the shared vector's gradient `shared`, or through the state's map to its outputs `z` in
    /// the row's gradient `row`.
    pub fn add_log_std_grad(&self, out: &[f64], coef: f64, d_log_std: &[f64], row: &mut [f64], shared: &mut [f64]) {
        if !self.has_state_log_std() {
            for (g, &x) in shared.iter_mut().zip(d_log_std) {
                *g += coef * x;
            }
            return;
        }
        let d = self.action_dim();
        for i in 0..d {
            row[d + i] += coef * d_log_std[i] * self.state_map(out[d + i]).1;
        }
    }

    pub fn action_dim(&self) -> usize {
        self.low.len()
    }

    /// Width of the actor output: `d` for the Gaussian heads (`2 d` with a per-state log sigma),
    /// `2 d` for Beta.
    pub fn actor_outputs(&self) -> usize {
        let d = self.action_dim();
        self.kind.actor_outputs(d) + if self.has_state_log_std() { d } else { 0 }
    }

    /// Width of the actor network's output: [`Self::actor_outputs`] less the log sigmas that gSDE
    /// computes outside the network.
    pub fn network_outputs(&self) -> usize {
        self.actor_outputs() - if self.gsde.is_some() { self.action_dim() } else { 0 }
    }

    /// See [`HeadKind::has_latent_gaussian`].
    pub fn has_latent_gaussian(&self) -> bool {
        self.kind.has_latent_gaussian()
    }

    /// The one box shared by every action dimension, if there is one.
    pub fn uniform_box(&self) -> Option<ActionBox> {
        let (lo, hi) = (self.low[0], self.high[0]);
        let uniform = self.low.iter().all(|&l| l == lo) && self.high.iter().all(|&h| h == hi);
        if uniform { ActionBox::new(lo, hi).ok() } else { None }
    }

    /// How this head's executed action meets the box, for the four cells: `None` for Beta (no
    /// latent Gaussian). A tanh head's cells live in the normalized coordinate, and its box (when
    /// all dimensions share one) only serves to convert an absolute margin. A clip head's cells are
    /// against its box; on a box that differs per dimension they are against the unit box, on the
    /// rows of [`ActionHead::geometry_rows`], so that a margin is a fraction of each dimension's
    /// range (clipping commutes with the affine map of each dimension onto [0, 1]).
    pub fn boundary(&self) -> Result<Option<Boundary>> {
        Ok(match self.kind {
            HeadKind::Beta => None,
            HeadKind::Clip => Some(Boundary::Clip { executed: self.uniform_box().unwrap_or(ActionBox::UNIT) }),
            HeadKind::Tanh => Some(Boundary::Tanh { executed: self.uniform_box().unwrap_or(ActionBox::SYMMETRIC) }),
        })
    }

    /// The means and log sigmas of [`ActionHead::gaussian_rows`] in the coordinates of
    /// [`ActionHead::boundary`]: unchanged, except for a clip head on a box that differs per
    /// dimension, whose dimension `i` is mapped onto [0, 1] (`(mu - low_i) / (high_i - low_i)`,
    /// log sigma less `ln(high_i - low_i)`).
    pub fn geometry_rows<'a>(
        &self,
        actor_out: &'a [f64],
        log_std: &'a [f64],
        n: usize,
    ) -> (std::borrow::Cow<'a, [f64]>, std::borrow::Cow<'a, [f64]>) {
        let (mu, ls) = self.gaussian_rows(actor_out, log_std, n);
        if self.kind != HeadKind::Clip || self.uniform_box().is_some() {
            return (mu, ls);
        }
        let (mu, ls) = PerDimensionBox::new(self.low.clone(), self.high.clone())
            .and_then(|b| b.onto_unit(&mu, &ls, self.action_dim()))
            .expect("a head's bounds are finite with low < high (ActionHead::new) and its rows whole");
        (std::borrow::Cow::Owned(mu), std::borrow::Cow::Owned(ls))
    }

    /// The entropy `term` of the state with actor output `out`, and its gradient with respect to
    /// the actor output (`d_out`, overwritten) and log sigma (`d_log_std`, overwritten; zeros for
    /// Beta). `eps` holds the state's `term.noise_per_state(d)` standard normals; `fast` selects the
    /// f32 training path's fast transcendentals for the executed estimator.
    #[allow(clippy::too_many_arguments)]
    pub fn entropy_grad(
        &self,
        term: EntropyTerm,
        out: &[f64],
        log_std: &[f64],
        eps: &[f64],
        fast: bool,
        d_out: &mut [f64],
        d_log_std: &mut [f64],
    ) -> Result<f64> {
        let d = self.action_dim();
        let mut buf = Vec::new();
        let log_std = self.row_log_std(out, log_std, &mut buf);
        d_out[d..].iter_mut().for_each(|g| *g = 0.0);
        Ok(match term {
            EntropyTerm::Beta => {
                let mut h = 0.0;
                for i in 0..d {
                    let dist = self.beta_params(out, i)?;
                    h += dist.entropy();
                    let (ga, gb) = dist.entropy_grad();
                    d_out[i] = ga * sigmoid(out[i]);
                    d_out[d + i] = gb * sigmoid(out[d + i]);
                }
                d_log_std.iter_mut().for_each(|g| *g = 0.0);
                h
            }
            // eq:ha by the appendix's antithetic estimator (expectations: eq:hamean, eq:havar).
            EntropyTerm::Executed { .. } => {
                let mu = &out[..d];
                let d_mu = &mut d_out[..d];
                if fast {
                    crate::fast_entropy::antithetic_executed_entropy_fast(
                        self.squash,
                        mu,
                        log_std,
                        eps,
                        d_mu,
                        d_log_std,
                    )
                } else {
                    antithetic_executed_entropy_into(self.squash, mu, log_std, eps, d_mu, d_log_std)
                }
            }
            // eq:latentgrad: d H(u) / d log sigma_i = 1, nothing on mu.
            EntropyTerm::Latent => {
                d_out.iter_mut().for_each(|g| *g = 0.0);
                d_log_std.iter_mut().for_each(|g| *g = 1.0);
                latent_entropy(log_std)
            }
        })
    }

    fn squash_to_box(&self, i: usize, u: f64) -> f64 {
        let (lo, hi) = (self.low[i], self.high[i]);
        match self.squash {
            SquashMap::Tanh11 => {
                let y = u.tanh();
                if lo == -1.0 && hi == 1.0 { y } else { lo + (hi - lo) * 0.5 * (y + 1.0) }
            }
            SquashMap::Tanh01 => {
                let a = 0.5 * (u.tanh() + 1.0);
                if lo == 0.0 && hi == 1.0 { a } else { lo + (hi - lo) * a }
            }
        }
    }

    /// The concentrations of dimension `i` from the actor output row (Beta heads).
    pub fn beta_params(&self, out: &[f64], i: usize) -> Result<BetaDist> {
        let d = self.action_dim();
        let (za, zb) = (out[i], out[d + i]);
        let dist = BetaDist::new(softplus(za) + 1.0, softplus(zb) + 1.0)
            .map_err(|e| PpoError::Head(format!("Beta head, dimension {i}: {e} (actor outputs {za}, {zb})")))?;
        Ok(dist)
    }

    /// Executed action for a stored sample (latent `u` or Beta `x`); counts latent-box clips.
    pub fn execute(&self, sample: &[f64], action: &mut [f64], counts: &mut ClipCounts) {
        let mut clipped = 0;
        for i in 0..self.action_dim() {
            action[i] = match self.kind {
                HeadKind::Beta => self.low[i] + (self.high[i] - self.low[i]) * sample[i],
                HeadKind::Clip | HeadKind::Tanh => {
                    let mut u = sample[i];
                    if let Some(b) = self.latent_box
                        && u.abs() > b
                    {
                        clipped += 1;
                        u = u.clamp(-b, b);
                    }
                    if self.kind == HeadKind::Clip {
                        u.clamp(self.low[i], self.high[i])
                    } else {
                        self.squash_to_box(i, u)
                    }
                }
            };
        }
        counts.latent_components += clipped;
        counts.latent_steps += (clipped > 0) as u64;
    }

    /// The deterministic action: `f(mu)` for the Gaussian heads, the Beta mean for Beta.
    pub fn deterministic_action(&self, out: &[f64], action: &mut [f64]) -> Result<()> {
        let mut counts = ClipCounts::default();
        match self.kind {
            HeadKind::Beta => {
                let mut x = vec![0.0; self.action_dim()];
                for (i, xi) in x.iter_mut().enumerate() {
                    *xi = self.beta_params(out, i)?.mean();
                }
                self.execute(&x, action, &mut counts);
            }
            _ => self.execute(&out[..self.action_dim()], action, &mut counts),
        }
        Ok(())
    }

    /// Draws a sample for one state from `rng` and returns its log-density. Gaussian heads draw `d`
    /// standard normals in dimension order; Beta draws from `rand_distr::Beta` per dimension.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        out: &[f64],
        log_std: &[f64],
        rng: &mut R,
        sample: &mut [f64],
        counts: &mut ClipCounts,
    ) -> Result<f64> {
        let d = self.action_dim();
        match self.kind {
            HeadKind::Beta => {
                let mut logp = 0.0;
                for i in 0..d {
                    let dist = self.beta_params(out, i)?;
                    let sampler = rand_distr::Beta::new(dist.alpha, dist.beta)
                        .map_err(|e| PpoError::Head(format!("Beta({}, {}): {e}", dist.alpha, dist.beta)))?;
                    let mut x: f64 = sampler.sample(rng);
                    if !(BETA_EDGE..=1.0 - BETA_EDGE).contains(&x) {
                        if !x.is_finite() {
                            return Err(PpoError::Head(format!(
                                "Beta({}, {}) produced the non-finite sample {x}",
                                dist.alpha, dist.beta
                            )));
                        }
                        x = x.clamp(BETA_EDGE, 1.0 - BETA_EDGE);
                        counts.beta_edge_clamps += 1;
                    }
                    sample[i] = x;
                    logp += dist.log_density(x);
                }
                Ok(logp)
            }
            _ => {
                let e: Vec<f64> = (0..d).map(|_| StandardNormal.sample(rng)).collect();
                Ok(self.sample_from_normals(out, log_std, &e, sample))
            }
        }
    }

    /// Standard normals one sample takes from the action-noise stream: `d` for the Gaussian
    /// heads, `None` for Beta (its rejection samplers take a varying number of draws). A rollout
    /// can draw a fixed count for all its steps at once and get the numbers [`Self::sample`] would
    /// have drawn one state at a time.
    pub fn normals_per_sample(&self) -> Option<usize> {
        (self.kind != HeadKind::Beta).then(|| self.action_dim())
    }

    /// A Gaussian head's sample `u = mu + sigma e` from the standard normals `e` (`d` of them, in
    /// dimension order), and its log-density; the arithmetic of [`Self::sample`].
    pub fn sample_from_normals(&self, out: &[f64], log_std: &[f64], e: &[f64], sample: &mut [f64]) -> f64 {
        debug_assert!(self.kind != HeadKind::Beta, "Beta samples are not drawn from normals");
        let mut buf = Vec::new();
        let log_std = self.row_log_std(out, log_std, &mut buf);
        let mut logp = 0.0;
        for i in 0..self.action_dim() {
            sample[i] = out[i] + log_std[i].exp() * e[i];
            logp += -0.5 * e[i] * e[i] - log_std[i] - HALF_LOG_2PI;
        }
        logp
    }

    /// Log-density of a stored sample, with its gradient with respect to the actor output row
    /// (`d_out`, overwritten; zeros at a per-state head's log sigma outputs) and the state's log
    /// sigma (`d_log_std`, overwritten; zeros for Beta): [`Self::add_log_std_grad`] carries the
    /// latter to where it belongs.
    pub fn log_prob_grad(
        &self,
        out: &[f64],
        log_std: &[f64],
        sample: &[f64],
        d_out: &mut [f64],
        d_log_std: &mut [f64],
    ) -> Result<f64> {
        let d = self.action_dim();
        match self.kind {
            HeadKind::Beta => {
                let mut logp = 0.0;
                for i in 0..d {
                    let dist = self.beta_params(out, i)?;
                    logp += dist.log_density(sample[i]);
                    let (ga, gb) = dist.log_density_grad(sample[i]);
                    d_out[i] = ga * sigmoid(out[i]);
                    d_out[d + i] = gb * sigmoid(out[d + i]);
                }
                d_log_std.iter_mut().for_each(|g| *g = 0.0);
                Ok(logp)
            }
            _ => {
                let mut buf = Vec::new();
                let log_std = self.row_log_std(out, log_std, &mut buf);
                d_out[d..].iter_mut().for_each(|g| *g = 0.0);
                let mut logp = 0.0;
                for i in 0..d {
                    let inv_sigma = (-log_std[i]).exp();
                    let z = (sample[i] - out[i]) * inv_sigma;
                    logp += -0.5 * z * z - log_std[i] - HALF_LOG_2PI;
                    d_out[i] = z * inv_sigma;
                    d_log_std[i] = z * z - 1.0;
                }
                Ok(logp)
            }
        }
    }

    /// Log-density only.
    pub fn log_prob(&self, out: &[f64], log_std: &[f64], sample: &[f64]) -> Result<f64> {
        let mut d_out = vec![0.0; self.actor_outputs()];
        let mut d_ls = vec![0.0; self.action_dim()];
        self.log_prob_grad(out, log_std, sample, &mut d_out, &mut d_ls)
    }
}

#[inline]
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

#[cfg(test)]
mod tests;
