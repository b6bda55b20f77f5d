//! The four counterfactual cells of Section "Same-state mean-variance decomposition" and the
//! mean statistics reported beside them.
//!
//! P11: (mu, sigma) actual; P10: (mu, 0) mean only; P01: (mu_c, sigma) variance only;
//! P00: (mu_c, 0) centred baseline; I = P11 - P10 - P01 + P00. Each is a near-boundary
//! probability computed componentwise in closed form and averaged over states and dimensions.
//! mu_c = 0 for the tanh latent coordinate and the box centre for clipping.

use crate::GeometryError;
use crate::maps::ActionBox;
use crate::margin::{AbsoluteMargin, RangeMargin};
use crate::special::normal_cdf;

/// A batch of Gaussian policy parameters on N visited states: `mu` row-major [N, d] and
/// `log_std` either state-independent `[d]` or state-dependent `[N, d]`.
#[derive(Debug, Clone, Copy)]
pub struct PolicyBatch<'a> {
    mu: &'a [f64],
    log_std: &'a [f64],
    n_states: usize,
    action_dim: usize,
}

impl<'a> PolicyBatch<'a> {
    /// Checks N, d > 0, the lengths, and that every entry is finite.
    pub fn new(mu: &'a [f64], log_std: &'a [f64], n_states: usize, action_dim: usize) -> Result<Self, GeometryError> {
        if n_states == 0 {
            return Err(GeometryError::value("number of states N", 0, "N >= 1"));
        }
        if action_dim == 0 {
            return Err(GeometryError::value("action dimension d", 0, "d >= 1"));
        }
        if mu.len() != n_states * action_dim {
            return Err(GeometryError::BadShape {
                what: "mu".into(),
                got: mu.len(),
                expected: format!("N*d = {n_states}*{action_dim}"),
            });
        }
        if log_std.len() != action_dim && log_std.len() != n_states * action_dim {
            return Err(GeometryError::BadShape {
                what: "log_std".into(),
                got: log_std.len(),
                expected: format!("d = {action_dim} or N*d = {}", n_states * action_dim),
            });
        }
        for (name, xs) in [("mu", mu), ("log_std", log_std)] {
            if let Some((i, v)) = xs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(GeometryError::value(format!("{name}[flat index {i}]"), v, "a finite number"));
            }
        }
        Ok(PolicyBatch { mu, log_std, n_states, action_dim })
    }

    pub fn n_states(&self) -> usize {
        self.n_states
    }
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }
    pub fn mu(&self) -> &'a [f64] {
        self.mu
    }
    pub fn log_std(&self) -> &'a [f64] {
        self.log_std
    }
    /// Whether log sigma was given per state ([N, d]); with N = 1 the two shapes coincide and the
    /// batch reports a shared `[d]` vector.
    pub fn state_dependent_std(&self) -> bool {
        self.log_std.len() != self.action_dim
    }
    /// log sigma of cell (state s, dimension i).
    #[inline]
    pub fn log_std_at(&self, s: usize, i: usize) -> f64 {
        if self.log_std.len() == self.action_dim { self.log_std[i] } else { self.log_std[s * self.action_dim + i] }
    }

    /// Mean of f(log sigma) over all N*d cells; computed on the [d] vector when it is shared.
    fn mean_over_log_std(&self, mut f: impl FnMut(f64) -> f64) -> f64 {
        let s: f64 = self.log_std.iter().map(|&l| f(l)).sum();
        s / self.log_std.len() as f64
    }
}

/// The four cells and their interaction, as fractions in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FourCells {
    pub p11: f64,
    pub p10: f64,
    pub p01: f64,
    pub p00: f64,
    /// I = P11 - P10 - P01 + P00: large and negative when mean and variance are redundant under the
    /// 100% ceiling.
    pub interaction: f64,
}

impl FourCells {
    fn from_cells(p11: f64, p10: f64, p01: f64, p00: f64) -> Self {
        FourCells { p11, p10, p01, p00, interaction: p11 - p10 - p01 + p00 }
    }

    /// Tanh maps (`tanh01` and `tanh11` alike), range-fraction margin m: near-bound iff
    /// |u| >= u* = atanh(1 - 2m). P11 by `eq:p11`,
    /// Phi((-u* - mu)/sigma) + 1 - Phi((u* - mu)/sigma); P10 = 1(|mu| >= u*); P01 = `eq:p11` at
    /// mu = 0; P00 = 1(0 >= u*) = 0.
    pub fn tanh(batch: &PolicyBatch<'_>, margin: RangeMargin) -> FourCells {
        let u = margin.latent_threshold();
        Self::interval(batch, -u, u, 0.0)
    }

    /// Clipping to `bx` with an absolute margin d: near-bound iff a <= lo + d or a >= hi - d,
    /// i.e. u <= lo + d or u >= hi - d; mu_c is the box centre. Errors if d does not fit the box.
    pub fn clip(batch: &PolicyBatch<'_>, bx: ActionBox, margin: AbsoluteMargin) -> Result<FourCells, GeometryError> {
        margin.check_fits(&bx)?;
        let (lo, hi) = margin.thresholds(&bx);
        Ok(Self::interval(batch, lo, hi, bx.centre()))
    }

    /// Exact clipping-atom masses on `bx`: thresholds exactly at the bounds, P(u <= lo) + P(u >= hi).
    /// The mean-only atom is 1(mu <= lo or mu >= hi), i.e. the mean lies on or outside the box.
    pub fn clip_atoms(batch: &PolicyBatch<'_>, bx: ActionBox) -> FourCells {
        Self::interval(batch, bx.lo, bx.hi, bx.centre())
    }

    /// Near-boundary set {u <= lo_t} U {u >= hi_t} with lo_t < centre < hi_t.
    fn interval(batch: &PolicyBatch<'_>, lo_t: f64, hi_t: f64, centre: f64) -> FourCells {
        let mut sums = IntervalSums::new(lo_t, hi_t, centre, batch.action_dim);
        sums.add(batch).expect("one batch has one dimension and one log sigma");
        sums.finish().expect("a policy batch has at least one state")
    }
}

/// The sums behind [`FourCells`] for a near-boundary set {u <= lo_t} U {u >= hi_t}, fed with
/// consecutive chunks of states. The sums run over the components in state order exactly as one
/// pass over the concatenated batch would, so the cells of the chunks equal the cells of the whole
/// batch bit for bit; callers that cannot hold every state at once (the common-state audit) score
/// in chunks.
#[derive(Debug, Clone)]
pub struct IntervalSums {
    lo_t: f64,
    hi_t: f64,
    centre: f64,
    action_dim: usize,
    /// A state-independent log sigma seen so far ([d]); every chunk must carry the same one.
    shared_log_std: Option<Vec<f64>>,
    s11: f64,
    s10: f64,
    /// Per-state log sigma: the running P01 sum over every (state, dimension) entry.
    s01: f64,
    entries01: usize,
    components: usize,
}

impl IntervalSums {
    pub fn new(lo_t: f64, hi_t: f64, centre: f64, action_dim: usize) -> Self {
        IntervalSums {
            lo_t,
            hi_t,
            centre,
            action_dim,
            shared_log_std: None,
            s11: 0.0,
            s10: 0.0,
            s01: 0.0,
            entries01: 0,
            components: 0,
        }
    }

    fn tail(&self, m: f64, inv_sigma: f64) -> f64 {
        normal_cdf((self.lo_t - m) * inv_sigma) + normal_cdf((m - self.hi_t) * inv_sigma)
    }

    /// Adds the next chunk of states. Chunks must share the action dimension and, when log sigma
    /// is state-independent, the log sigma vector. With per-state log sigma the first chunk must
    /// hold at least two states (one state's row reads as a shared vector).
    pub fn add(&mut self, batch: &PolicyBatch<'_>) -> Result<(), GeometryError> {
        let d = self.action_dim;
        if batch.action_dim != d {
            return Err(GeometryError::value("action dimension of a chunk", batch.action_dim, format!("d = {d}")));
        }
        // 1/sigma once per entry of log_std (d of them when it is shared across states).
        let inv_sigma: Vec<f64> = batch.log_std.iter().map(|l| (-l).exp()).collect();
        // A one-state chunk cannot tell a shared [d] vector from its own row; once the chunks have
        // been per state, it is read as a row.
        let shared = !batch.state_dependent_std() && self.entries01 == 0;
        if shared {
            match &self.shared_log_std {
                None => self.shared_log_std = Some(batch.log_std.to_vec()),
                Some(prev) if prev.iter().zip(batch.log_std).all(|(a, b)| a.to_bits() == b.to_bits()) => {}
                Some(_) => {
                    return Err(GeometryError::value(
                        "log_std of a chunk",
                        "a different state-independent vector",
                        "the same log sigma in every chunk",
                    ));
                }
            }
        }
        for (k, &m) in batch.mu.iter().enumerate() {
            let is = if shared { inv_sigma[k % d] } else { inv_sigma[k] };
            self.s11 += self.tail(m, is);
            if m <= self.lo_t || m >= self.hi_t {
                self.s10 += 1.0;
            }
        }
        if !shared {
            for &is in &inv_sigma {
                self.s01 += self.tail(self.centre, is);
            }
            self.entries01 += inv_sigma.len();
        }
        self.components += batch.mu.len();
        Ok(())
    }

    /// The cells of every state added so far.
    pub fn finish(&self) -> Result<FourCells, GeometryError> {
        if self.components == 0 {
            return Err(GeometryError::value("number of states N", 0, "N >= 1"));
        }
        let n = self.components as f64;
        let p01 = match &self.shared_log_std {
            Some(ls) if self.entries01 == 0 => {
                ls.iter().map(|l| self.tail(self.centre, (-l).exp())).sum::<f64>() / ls.len() as f64
            }
            Some(_) => {
                return Err(GeometryError::value(
                    "log_std of the chunks",
                    "a mix of shared and per-state vectors",
                    "one kind for every chunk",
                ));
            }
            None => self.s01 / self.entries01 as f64,
        };
        let p00 = if self.centre <= self.lo_t || self.centre >= self.hi_t { 1.0 } else { 0.0 };
        Ok(FourCells::from_cells(self.s11 / n, self.s10 / n, p01, p00))
    }
}

/// Mean statistics of a policy batch.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MeanStatistics {
    /// E|mu| over states and dimensions (latent coordinate).
    pub mean_abs_mu: f64,
    /// 90th, 95th, 99th percentiles of |mu|, NumPy's default linear interpolation.
    pub abs_mu_p90: f64,
    pub abs_mu_p95: f64,
    pub abs_mu_p99: f64,
    /// Fraction of mean components outside `outside_box` (strictly below lo or above hi).
    pub frac_mu_outside: f64,
    pub outside_box: ActionBox,
    /// Mean log sigma over all N*d cells (equal to the mean of the `[d]` vector when shared).
    pub mean_log_std: f64,
}

impl MeanStatistics {
    /// Computes the statistics; `outside_box` is the interval against which "mean outside the box"
    /// is judged (the clip box for clipping maps; see the CLI for the tanh convention).
    pub fn compute(batch: &PolicyBatch<'_>, outside_box: ActionBox) -> MeanStatistics {
        let mut abs: Vec<f64> = batch.mu.iter().map(|m| m.abs()).collect();
        let n = abs.len() as f64;
        let mean_abs_mu = abs.iter().sum::<f64>() / n;
        let outside = batch.mu.iter().filter(|&&m| m < outside_box.lo || m > outside_box.hi).count();
        abs.sort_unstable_by(f64::total_cmp);
        MeanStatistics {
            mean_abs_mu,
            abs_mu_p90: quantile_sorted(&abs, 0.90),
            abs_mu_p95: quantile_sorted(&abs, 0.95),
            abs_mu_p99: quantile_sorted(&abs, 0.99),
            frac_mu_outside: outside as f64 / n,
            outside_box,
            mean_log_std: batch.mean_over_log_std(|l| l),
        }
    }
}

/// Quantile q in [0, 1] of an ascending slice with linear interpolation between order statistics
/// (NumPy's default `method="linear"`): position h = q (n - 1), x[floor h] + (h - floor h)(x[floor h + 1] - x[floor h]).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    assert!(!sorted.is_empty(), "quantile of an empty slice");
    assert!((0.0..=1.0).contains(&q), "quantile level {q} outside [0, 1]");
    let h = q * (sorted.len() - 1) as f64;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let frac = h - lo as f64;
    sorted[lo] + frac * (sorted[hi] - sorted[lo])
}
