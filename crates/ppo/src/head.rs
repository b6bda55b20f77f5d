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
//! The SB3 preset's latent interface box (`latent_box = 10`): the environment receives
//! `f(clip(u, -10, 10))`, the buffer keeps the unclipped `u`; clipped components are counted.

use geometry::GeometryError;
use geometry::beta::BetaDist;
use geometry::entropy::{antithetic_executed_entropy_into, latent_entropy};
use geometry::maps::{ActionBox, SquashMap};
use geometry::margin::{AbsoluteMargin, RangeMargin};
use geometry::report::{Boundary, Margin};
use geometry::special::softplus;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::objective::{EntropyKind, EntropyTerm, ObjectiveError};

/// A Beta sample is kept at least this far from 0 and 1 (see the module docs).
pub const BETA_EDGE: f64 = 1e-12;

const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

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

    /// The entropy this head measures when a condition asks for `kind`, and whether it enters the
    /// loss. A Beta head measures the Beta entropy for every kind (latent and executed coincide up
    /// to a constant on the box); the Gaussian heads measure H(u) when no entropy is asked for, so
    /// that the metrics always report it; a clip head has no executed entropy.
    pub fn entropy_term(self, kind: EntropyKind, samples: usize) -> Result<(EntropyTerm, bool), ObjectiveError> {
        Ok(match (self, kind) {
            (HeadKind::Beta, k) => (EntropyTerm::Beta, k != EntropyKind::None),
            (HeadKind::Clip, EntropyKind::Executed) => return Err(ObjectiveError::ExecutedEntropyOfClip),
            (_, EntropyKind::Executed) => (EntropyTerm::Executed { samples }, true),
            (_, EntropyKind::Latent) => (EntropyTerm::Latent, true),
            (_, EntropyKind::None) => (EntropyTerm::Latent, false),
        })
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
    ) -> anyhow::Result<Self> {
        if low.len() != high.len() || low.is_empty() {
            anyhow::bail!("action box bounds have lengths {} and {}", low.len(), high.len());
        }
        for i in 0..low.len() {
            if !(low[i].is_finite() && high[i].is_finite() && low[i] < high[i]) {
                anyhow::bail!(
                    "action box dimension {i} is [{}, {}]; a {kind:?} head needs finite bounds with low < high",
                    low[i],
                    high[i]
                );
            }
        }
        if let Some(b) = latent_box
            && (b.is_nan() || b <= 0.0)
        {
            anyhow::bail!("latent_box = {b}: expected a positive half-width");
        }
        Ok(Self { kind, squash, low, high, latent_box })
    }

    pub fn action_dim(&self) -> usize {
        self.low.len()
    }

    /// Width of the actor output: `d` for the Gaussian heads, `2 d` for Beta.
    pub fn actor_outputs(&self) -> usize {
        self.kind.actor_outputs(self.action_dim())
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
    /// latent Gaussian). A clip head needs one box for all dimensions; a tanh head's cells live in
    /// the normalized coordinate, and its box (when all dimensions share one) only serves to convert
    /// an absolute margin.
    pub fn boundary(&self) -> anyhow::Result<Option<Boundary>> {
        Ok(match self.kind {
            HeadKind::Beta => None,
            HeadKind::Clip => Some(Boundary::Clip {
                executed: self.uniform_box().ok_or_else(|| {
                    anyhow::anyhow!(
                        "the action box differs across dimensions; the four-cell geometry needs one box for all dimensions"
                    )
                })?,
            }),
            HeadKind::Tanh => Some(Boundary::Tanh { executed: self.uniform_box().unwrap_or(ActionBox::SYMMETRIC) }),
        })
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
    ) -> anyhow::Result<f64> {
        let d = self.action_dim();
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
                if fast {
                    crate::fastmath::antithetic_executed_entropy_fast(self.squash, mu, log_std, eps, d_out, d_log_std)
                } else {
                    antithetic_executed_entropy_into(self.squash, mu, log_std, eps, d_out, d_log_std)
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
    pub fn beta_params(&self, out: &[f64], i: usize) -> anyhow::Result<BetaDist> {
        let d = self.action_dim();
        let (za, zb) = (out[i], out[d + i]);
        let dist = BetaDist::new(softplus(za) + 1.0, softplus(zb) + 1.0)
            .map_err(|e| anyhow::anyhow!("Beta head, dimension {i}: {e} (actor outputs {za}, {zb})"))?;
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
    pub fn deterministic_action(&self, out: &[f64], action: &mut [f64]) -> anyhow::Result<()> {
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
    ) -> anyhow::Result<f64> {
        let d = self.action_dim();
        match self.kind {
            HeadKind::Beta => {
                let mut logp = 0.0;
                for i in 0..d {
                    let dist = self.beta_params(out, i)?;
                    let sampler = rand_distr::Beta::new(dist.alpha, dist.beta)
                        .map_err(|e| anyhow::anyhow!("Beta({}, {}): {e}", dist.alpha, dist.beta))?;
                    let mut x: f64 = sampler.sample(rng);
                    if !(BETA_EDGE..=1.0 - BETA_EDGE).contains(&x) {
                        if !x.is_finite() {
                            anyhow::bail!("Beta({}, {}) produced the non-finite sample {x}", dist.alpha, dist.beta);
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
                let mut logp = 0.0;
                for i in 0..d {
                    let e: f64 = StandardNormal.sample(rng);
                    sample[i] = out[i] + log_std[i].exp() * e;
                    logp += -0.5 * e * e - log_std[i] - HALF_LN_2PI;
                }
                Ok(logp)
            }
        }
    }

    /// Log-density of a stored sample, with its gradient with respect to the actor output row
    /// (`d_out`, overwritten) and the log-std vector (`d_log_std`, overwritten; zeros for Beta).
    pub fn log_prob_grad(
        &self,
        out: &[f64],
        log_std: &[f64],
        sample: &[f64],
        d_out: &mut [f64],
        d_log_std: &mut [f64],
    ) -> anyhow::Result<f64> {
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
                let mut logp = 0.0;
                for i in 0..d {
                    let inv_sigma = (-log_std[i]).exp();
                    let z = (sample[i] - out[i]) * inv_sigma;
                    logp += -0.5 * z * z - log_std[i] - HALF_LN_2PI;
                    d_out[i] = z * inv_sigma;
                    d_log_std[i] = z * z - 1.0;
                }
                Ok(logp)
            }
        }
    }

    /// Log-density only.
    pub fn log_prob(&self, out: &[f64], log_std: &[f64], sample: &[f64]) -> anyhow::Result<f64> {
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
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn fd_check(head: &ActionHead, out: &[f64], ls: &[f64], x: &[f64]) {
        let mut d_out = vec![0.0; out.len()];
        let mut d_ls = vec![0.0; ls.len()];
        head.log_prob_grad(out, ls, x, &mut d_out, &mut d_ls).unwrap();
        let h = 1e-6;
        for k in 0..out.len() {
            let (mut p, mut m) = (out.to_vec(), out.to_vec());
            p[k] += h;
            m[k] -= h;
            let fd = (head.log_prob(&p, ls, x).unwrap() - head.log_prob(&m, ls, x).unwrap()) / (2.0 * h);
            assert!((fd - d_out[k]).abs() < 1e-6 * (1.0 + fd.abs()), "{:?} out {k}: {fd} vs {}", head.kind, d_out[k]);
        }
        if head.has_latent_gaussian() {
            for k in 0..ls.len() {
                let (mut p, mut m) = (ls.to_vec(), ls.to_vec());
                p[k] += h;
                m[k] -= h;
                let fd = (head.log_prob(out, &p, x).unwrap() - head.log_prob(out, &m, x).unwrap()) / (2.0 * h);
                assert!((fd - d_ls[k]).abs() < 1e-6 * (1.0 + fd.abs()));
            }
        }
    }

    #[test]
    fn log_prob_gradients_match_finite_differences() {
        let g = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh11, vec![-1.0; 3], vec![1.0; 3], None).unwrap();
        fd_check(&g, &[0.3, -1.2, 2.0], &[0.1, -0.5, 0.0], &[0.5, -2.0, 1.0]);
        let b = ActionHead::new(HeadKind::Beta, SquashMap::Tanh01, vec![0.0; 2], vec![1.0; 2], None).unwrap();
        fd_check(&b, &[0.3, -1.2, 2.0, 0.1], &[0.0, 0.0], &[0.2, 0.9]);
    }

    #[test]
    fn gaussian_log_prob_matches_formula_and_sampling_is_reproducible() {
        let g = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh01, vec![0.0; 2], vec![1.0; 2], Some(10.0)).unwrap();
        let (mu, ls) = ([0.5, -0.25], [0.2, -0.3]);
        let mut c = ClipCounts::default();
        let mut u1 = [0.0; 2];
        let mut u2 = [0.0; 2];
        let lp1 = g.sample(&mu, &ls, &mut ChaCha8Rng::seed_from_u64(4), &mut u1, &mut c).unwrap();
        let lp2 = g.sample(&mu, &ls, &mut ChaCha8Rng::seed_from_u64(4), &mut u2, &mut c).unwrap();
        assert_eq!((u1, lp1), (u2, lp2));
        let want: f64 = (0..2)
            .map(|i| {
                let s = f64::exp(ls[i]);
                -((u1[i] - mu[i]) / s).powi(2) / 2.0 - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln()
            })
            .sum();
        assert!((lp1 - want).abs() < 1e-12);
        assert!((g.log_prob(&mu, &ls, &u1).unwrap() - want).abs() < 1e-12);
    }

    #[test]
    fn latent_box_clips_only_the_executed_copy_and_counts() {
        let g = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh01, vec![0.0; 3], vec![1.0; 3], Some(10.0)).unwrap();
        let mut c = ClipCounts::default();
        let mut a = [0.0; 3];
        let u = [12.0, -0.5, -30.0];
        g.execute(&u, &mut a, &mut c);
        assert_eq!(c.latent_components, 2);
        assert_eq!(c.latent_steps, 1);
        assert_eq!(a[0], 0.5 * (10f64.tanh() + 1.0));
        assert_eq!(a[1], 0.5 * ((-0.5f64).tanh() + 1.0));
        g.execute(&[0.0, 0.0, 0.0], &mut a, &mut c);
        assert_eq!(c.latent_steps, 1);
        // Clip head and affine tanh boxes.
        let clip = ActionHead::new(HeadKind::Clip, SquashMap::Tanh11, vec![-1.0; 1], vec![1.0; 1], None).unwrap();
        clip.execute(&[1.7], &mut a[..1], &mut c);
        assert_eq!(a[0], 1.0);
        let wide = ActionHead::new(HeadKind::Tanh, SquashMap::Tanh11, vec![-2.0; 1], vec![4.0; 1], None).unwrap();
        wide.execute(&[0.0], &mut a[..1], &mut c);
        assert_eq!(a[0], 1.0);
    }

    #[test]
    fn beta_concentrations_are_at_least_one_and_bad_outputs_error() {
        let b = ActionHead::new(HeadKind::Beta, SquashMap::Tanh01, vec![0.0; 1], vec![1.0; 1], None).unwrap();
        let d = b.beta_params(&[-50.0, 3.0], 0).unwrap();
        assert!(d.alpha >= 1.0 && d.beta > 4.0);
        assert!(b.beta_params(&[f64::NAN, 0.0], 0).is_err());
        let mut c = ClipCounts::default();
        let mut x = [0.0];
        assert!(b.sample(&[f64::INFINITY, 0.0], &[0.0], &mut ChaCha8Rng::seed_from_u64(0), &mut x, &mut c).is_err());
    }
}
