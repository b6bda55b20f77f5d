//! A multilayer perceptron with hand-written backpropagation on [`crate::gemm::product`]
//! (matrixmultiply, or for f32 on AVX-512F a kernel of its own with the same rounding).
//!
//! Chosen over burn and candle because it measured faster at both network sizes (BENCHMARKS.md), takes
//! about ten crates to build, and `d loss / d output` is an ordinary buffer rather than a freed
//! intermediate). Layout follows PyTorch's `nn.Linear`: layer `l` has a weight matrix of shape
//! `[out, in]` (row-major) followed by a bias `[out]`, all layers concatenated into one flat
//! parameter vector, which keeps Adam, gradient clipping and safetensors trivial.

use crate::error::NnError;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::gemm;
use crate::operand::{COLUMN_BLOCK, DEPTH_BLOCK, Operand, Shape};
use crate::real::Real;
use crate::simd::{self, Isa};

/// Hidden-layer nonlinearity (the output layer is linear).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Tanh,
    Relu,
}

impl std::str::FromStr for Activation {
    type Err = NnError;
    fn from_str(s: &str) -> Result<Self, NnError> {
        match s {
            "tanh" => Ok(Activation::Tanh),
            "relu" => Ok(Activation::Relu),
            other => Err(NnError::Activation(other.to_string())),
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Mlp<T: Real> {
    sizes: Vec<usize>,
    activation: Activation,
    /// All weights and biases, layer by layer: `W_0 [out, in]`, `b_0 [out]`, `W_1`, ...
    pub params: Vec<T>,
    /// `(weight offset, bias offset)` of every layer in `params`.
    offsets: Vec<(usize, usize)>,
}

/// Activations saved by [`Mlp::forward`] for [`Mlp::backward`].
#[derive(Clone, Debug, Default)]
pub struct MlpTape<T: Real> {
    batch: usize,
    /// `outs[l]`: output of layer `l` (`batch x sizes[l+1]`), after the nonlinearity for hidden layers.
    outs: Vec<Vec<T>>,
    delta: Vec<T>,
    delta_prev: Vec<T>,
    /// Scratch of [`gemm::product`].
    panel: Vec<T>,
}

impl<T: Real> MlpTape<T> {
    /// The network output of the last forward pass (`batch x out`).
    pub fn output(&self) -> &[T] {
        self.outs.last().map(|v| v.as_slice()).unwrap_or(&[])
    }

    /// The last hidden layer's activations of the last forward pass (`batch x width`); empty for a
    /// network without hidden layers.
    pub fn last_hidden(&self) -> &[T] {
        if self.outs.len() < 2 { &[] } else { &self.outs[self.outs.len() - 2] }
    }
}

impl<T: Real> Mlp<T> {
    /// A network with layer widths `sizes = [in, hidden..., out]`, all parameters zero.
    pub fn new(sizes: &[usize], activation: Activation) -> Self {
        assert!(sizes.len() >= 2 && sizes.iter().all(|&s| s > 0), "an MLP needs at least input and output widths > 0");
        let mut offsets = Vec::new();
        let mut n = 0;
        for w in sizes.windows(2) {
            offsets.push((n, n + w[0] * w[1]));
            n += w[0] * w[1] + w[1];
        }
        Self { sizes: sizes.to_vec(), activation, params: vec![T::ZERO; n], offsets }
    }

    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    pub fn activation(&self) -> Activation {
        self.activation
    }

    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    pub fn output_dim(&self) -> usize {
        *self.sizes.last().unwrap()
    }

    /// Floating-point operations (two per multiply-add) of one [`Mlp::forward`] and
    /// [`Mlp::backward`] on `rows` rows: per layer the forward product and the weight gradient,
    /// and the input gradient of every layer but the first (nothing asks for the gradient of the
    /// network's input). Biases and activations are left out (a few percent at these sizes).
    pub fn training_flops(&self, rows: usize) -> f64 {
        let products: Vec<f64> = self.sizes.windows(2).map(|w| (w[0] * w[1]) as f64).collect();
        let all: f64 = products.iter().sum();
        2.0 * rows as f64 * (3.0 * all - products.first().copied().unwrap_or(0.0))
    }

    pub fn num_layers(&self) -> usize {
        self.offsets.len()
    }

    /// `(weights [out, in], bias [out])` of layer `l`.
    pub fn layer(&self, l: usize) -> (&[T], &[T]) {
        let (wo, bo) = self.offsets[l];
        let out = self.sizes[l + 1];
        (&self.params[wo..bo], &self.params[bo..bo + out])
    }

    /// Orthogonal weights (Saxe et al. 2014, as `torch.nn.init.orthogonal_`) scaled by `hidden_gain`
    /// for hidden layers and `output_gain` for the last layer; zero biases. This is the
    /// initialisation of CleanRL's `layer_init` and of SB3's `ActorCriticPolicy.init_weights`.
    pub fn init_orthogonal<R: Rng + ?Sized>(&mut self, rng: &mut R, hidden_gain: f64, output_gain: f64) {
        let layers = self.num_layers();
        for l in 0..layers {
            let (rows, cols) = (self.sizes[l + 1], self.sizes[l]);
            let gain = if l + 1 == layers { output_gain } else { hidden_gain };
            let w = orthogonal(rng, rows, cols);
            let (wo, bo) = self.offsets[l];
            for (p, x) in self.params[wo..bo].iter_mut().zip(&w) {
                *p = T::from_f64(gain * x);
            }
            for p in &mut self.params[bo..bo + rows] {
                *p = T::ZERO;
            }
        }
    }

    /// Sets the biases of the output units `units` of the last layer to `value`.
    pub fn set_output_bias(&mut self, units: std::ops::Range<usize>, value: f64) {
        let l = self.num_layers() - 1;
        let bo = self.offsets[l].1;
        for p in &mut self.params[bo + units.start..bo + units.end] {
            *p = T::from_f64(value);
        }
    }

    /// Forward pass over `batch` rows of `x` (`batch x in`, row-major); the output is
    /// `tape.output()` (`batch x out`).
    pub fn forward(&self, x: &[T], batch: usize, tape: &mut MlpTape<T>) {
        assert_eq!(x.len(), batch * self.sizes[0], "MLP input must be batch x {}", self.sizes[0]);
        tape.batch = batch;
        tape.outs.resize_with(self.num_layers(), Vec::new);
        let MlpTape { outs, panel, .. } = tape;
        let layers = self.num_layers();
        for l in 0..layers {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.offsets[l];
            let (before, rest) = outs.split_at_mut(l);
            let input: &[T] = if l == 0 { x } else { &before[l - 1] };
            let out = &mut rest[0];
            out.clear();
            // Start from the broadcast bias, then add X W^T.
            let bias = &self.params[bo..bo + n_out];
            for _ in 0..batch {
                out.extend_from_slice(bias);
            }
            let w = &self.params[wo..wo + n_out * n_in];
            gemm::product(
                Shape::add(batch, n_in, n_out),
                Operand::rows(input, n_in),
                Operand::transposed(w, n_in),
                out,
                panel,
            );
            if l + 1 < layers {
                activate(self.activation, out);
            }
        }
    }

    /// Backward pass for the last [`Mlp::forward`] on the same `x`: given `d_out = d loss / d output`
    /// (`batch x out`), writes `d loss / d params` into `grad` (overwritten, same layout as `params`).
    pub fn backward(&self, x: &[T], tape: &mut MlpTape<T>, d_out: &[T], grad: &mut [T]) {
        let batch = tape.batch;
        assert_eq!(grad.len(), self.params.len());
        assert_eq!(d_out.len(), batch * self.output_dim());
        let MlpTape { outs, delta, delta_prev, panel, .. } = tape;
        delta.clear();
        delta.extend_from_slice(d_out);
        for l in (0..self.num_layers()).rev() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.offsets[l];
            let input: &[T] = if l == 0 { x } else { &outs[l - 1] };
            // dW = delta^T X  (n_out x n_in)
            let w_grad = &mut grad[wo..wo + n_out * n_in];
            let shape = Shape::overwrite(n_out, batch, n_in);
            gemm::product(shape, Operand::transposed(delta, n_out), Operand::rows(input, n_in), w_grad, panel);
            let db = &mut grad[bo..bo + n_out];
            db.iter_mut().for_each(|g| *g = T::ZERO);
            for row in delta.chunks_exact(n_out) {
                for (g, d) in db.iter_mut().zip(row) {
                    *g += *d;
                }
            }
            if l > 0 {
                // d input = delta W  (batch x n_in), then through the nonlinearity of layer l-1.
                delta_prev.clear();
                delta_prev.resize(batch * n_in, T::ZERO);
                let w = &self.params[wo..wo + n_out * n_in];
                let shape = Shape::overwrite(batch, n_out, n_in);
                gemm::product(shape, Operand::rows(delta, n_out), Operand::rows(w, n_in), delta_prev, panel);
                activation_backward(self.activation, delta_prev, &outs[l - 1]);
                std::mem::swap(delta, delta_prev);
            }
        }
    }
}

/// Forward passes on fewer rows than this (the rollout's one state per environment) are faster
/// through a [`PackedMlp`] than through [`gemm::product`], which packs the weights again on every
/// call (`cargo bench -p bench --bench rollout_forward`: one Dog state 1.4 vs 5.3 us, 12 MyoLeg
/// states 87 vs 146 us with the AVX-512 kernel, which stays ahead to 48 rows; the AVX2 loops
/// and `gemm::product` were even at 12-16 rows, so the bound stays where both paths agree).
pub const FEW_ROWS: usize = 16;

/// A snapshot of an [`Mlp`] with every weight matrix packed once into panels of
/// [`COLUMN_BLOCK`] output columns (`[in, COLUMN_BLOCK]` each, contiguous, the last one padded with
/// zero columns), for forward passes on a few rows without packing the weights on every call. It does not follow later changes of the network's parameters.
///
/// The result has the bits of [`Mlp::forward`] on the same rows (a test compares them), so a state
/// gets the same outputs in the rollout as later in a minibatch: each element is a chain of
/// multiply-adds in input order starting from zero, fused where the CPU has FMA (as matrixmultiply's
/// kernel then is), one chain per depth block of 256 terms, each block's sum then added
/// to the output, which starts as the bias.
#[derive(Clone, Debug)]
pub struct PackedMlp<T: Real> {
    sizes: Vec<usize>,
    activation: Activation,
    /// Per layer: the weight panels and the bias.
    layers: Vec<(Vec<T>, Vec<T>)>,
}

/// Rows taken together: each loaded piece of a panel serves this many rows.
const ROW_BLOCK: usize = 4;

impl<T: Real> PackedMlp<T> {
    pub fn snapshot(net: &Mlp<T>) -> Self {
        let layers = (0..net.num_layers())
            .map(|l| {
                let (w, b) = net.layer(l);
                let (n_in, n_out) = (net.sizes[l], net.sizes[l + 1]);
                let mut panels = vec![T::ZERO; n_out.div_ceil(COLUMN_BLOCK) * n_in * COLUMN_BLOCK];
                for j in 0..n_out {
                    let panel = &mut panels[(j / COLUMN_BLOCK) * n_in * COLUMN_BLOCK..];
                    for k in 0..n_in {
                        panel[k * COLUMN_BLOCK + j % COLUMN_BLOCK] = w[j * n_in + k];
                    }
                }
                (panels, b.to_vec())
            })
            .collect();
        Self { sizes: net.sizes.clone(), activation: net.activation, layers }
    }

    /// [`Mlp::forward`] on the snapshot's parameters; the tape holds the same layer outputs.
    pub fn forward(&self, x: &[T], batch: usize, tape: &mut MlpTape<T>) {
        assert_eq!(x.len(), batch * self.sizes[0], "MLP input must be batch x {}", self.sizes[0]);
        tape.batch = batch;
        tape.outs.resize_with(self.layers.len(), Vec::new);
        for (l, (panels, bias)) in self.layers.iter().enumerate() {
            let n_in = self.sizes[l];
            let (before, rest) = tape.outs.split_at_mut(l);
            let input: &[T] = if l == 0 { x } else { &before[l - 1] };
            let out = &mut rest[0];
            out.clear();
            for _ in 0..batch {
                out.extend_from_slice(bias);
            }
            add_rows_times(input, n_in, panels, out);
            if l + 1 < self.layers.len() {
                activate(self.activation, out);
            }
        }
    }
}

/// `out += x W` for the rows of `x` (`rows x n_in`), `W` packed as in [`PackedMlp`], `out`
/// (`rows x n_out`) rounded as described there.
fn add_rows_times<T: Real>(x: &[T], n_in: usize, panels: &[T], out: &mut [T]) {
    if (T::PACKED_ROWS)(x, n_in, panels, out) {
        return;
    }
    add_rows_times_at(simd::ceiling(), x, n_in, panels, out)
}

/// The loops of [`add_rows_times`] at the level `isa`: fused multiply-adds where `isa` allows
/// AVX2 + FMA, separate multiplies and adds otherwise.
fn add_rows_times_at<T: Real>(isa: Isa, x: &[T], n_in: usize, panels: &[T], out: &mut [T]) {
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx2Fma) {
            // SAFETY: `allows` found AVX2 and FMA on this CPU.
            return unsafe { add_rows_times_fma(x, n_in, panels, out) };
        }
    }
    let _ = isa;
    add_rows_times_with(x, n_in, panels, out, |a, b, c| a.mul(b).add(c))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn add_rows_times_fma<T: Real>(x: &[T], n_in: usize, panels: &[T], out: &mut [T]) {
    add_rows_times_with(x, n_in, panels, out, |a, b, c| a.mul_add(b, c))
}

/// Blocking rows and columns only decides which chains run side by side; every output element is
/// still its own chain over each depth block.
#[inline(always)]
fn add_rows_times_with<T: Real>(
    x: &[T],
    n_in: usize,
    panels: &[T],
    out: &mut [T],
    multiply_add: impl Fn(T, T, T) -> T + Copy,
) {
    let rows = x.len() / n_in;
    if rows == 0 {
        return;
    }
    let n_out = out.len() / rows;
    for r0 in (0..rows).step_by(ROW_BLOCK) {
        let r1 = (r0 + ROW_BLOCK).min(rows);
        let (x, out) = (&x[r0 * n_in..r1 * n_in], &mut out[r0 * n_out..r1 * n_out]);
        for (p, panel) in panels.chunks_exact(n_in * COLUMN_BLOCK).enumerate() {
            for k0 in (0..n_in).step_by(DEPTH_BLOCK) {
                let at = Block { x, n_in, panel, depth: k0..(k0 + DEPTH_BLOCK).min(n_in) };
                let columns = p * COLUMN_BLOCK..((p + 1) * COLUMN_BLOCK).min(n_out);
                match r1 - r0 {
                    4 => add_sums(at.sums::<4>(multiply_add), out, n_out, columns),
                    3 => add_sums(at.sums::<3>(multiply_add), out, n_out, columns),
                    2 => add_sums(at.sums::<2>(multiply_add), out, n_out, columns),
                    _ => add_sums(at.sums::<1>(multiply_add), out, n_out, columns),
                }
            }
        }
    }
}

/// One depth block of `R` rows times one panel.
struct Block<'a, T> {
    x: &'a [T],
    n_in: usize,
    panel: &'a [T],
    depth: std::ops::Range<usize>,
}

impl<T: Real> Block<'_, T> {
    /// The block's sums, row by row, column by column.
    #[inline(always)]
    fn sums<const R: usize>(&self, multiply_add: impl Fn(T, T, T) -> T) -> [[T; COLUMN_BLOCK]; R] {
        let mut acc = [[T::ZERO; COLUMN_BLOCK]; R];
        for k in self.depth.clone() {
            let w: &[T; COLUMN_BLOCK] = self.panel[k * COLUMN_BLOCK..][..COLUMN_BLOCK].try_into().unwrap();
            for (r, acc) in acc.iter_mut().enumerate() {
                let xk = self.x[r * self.n_in + k];
                for (a, &w) in acc.iter_mut().zip(w) {
                    *a = multiply_add(xk, w, *a);
                }
            }
        }
        acc
    }
}

/// Adds a block's sums to `columns` of the first `R` rows of `out` (`n_out` wide).
#[inline(always)]
fn add_sums<T: Real, const R: usize>(
    sums: [[T; COLUMN_BLOCK]; R],
    out: &mut [T],
    n_out: usize,
    columns: std::ops::Range<usize>,
) {
    for (r, sums) in sums.iter().enumerate() {
        let o = &mut out[r * n_out..(r + 1) * n_out][columns.clone()];
        for (o, &s) in o.iter_mut().zip(sums) {
            *o = s.add(*o);
        }
    }
}

// The elementwise loops below are compiled a second time for AVX2 and picked at run time; no FMA is
// enabled, so both versions give identical bits.
macro_rules! avx2_dispatch {
    ($portable:ident, $avx2:ident, ($($arg:ident: $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn $avx2<T: Real>($($arg: $ty),*) {
            $portable($($arg),*)
        }
    };
}

#[inline(always)]
fn activate_portable<T: Real>(act: Activation, out: &mut [T]) {
    match act {
        Activation::Tanh => out.iter_mut().for_each(|v| *v = v.tanh()),
        Activation::Relu => out.iter_mut().for_each(|v| {
            if *v < T::ZERO {
                *v = T::ZERO
            }
        }),
    }
}

#[inline(always)]
fn activation_backward_portable<T: Real>(act: Activation, delta: &mut [T], h: &[T]) {
    match act {
        Activation::Tanh => {
            delta.iter_mut().zip(h).for_each(|(d, &y)| *d = d.mul(T::ONE.add(T::from_f64(-1.0).mul(y.mul(y)))))
        }
        // A NaN activation passes no gradient, like a non-positive one.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        Activation::Relu => delta.iter_mut().zip(h).for_each(|(d, &y)| {
            if !(y > T::ZERO) {
                *d = T::ZERO
            }
        }),
    }
}

avx2_dispatch!(activate_portable, activate_avx2, (act: Activation, out: &mut [T]));
avx2_dispatch!(activation_backward_portable, activation_backward_avx2, (act: Activation, delta: &mut [T], h: &[T]));

fn activate<T: Real>(act: Activation, out: &mut [T]) {
    activate_at(simd::ceiling(), act, out)
}

fn activate_at<T: Real>(isa: Isa, act: Activation, out: &mut [T]) {
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx2) {
            // SAFETY: `allows` found AVX2 on this CPU.
            return unsafe { activate_avx2(act, out) };
        }
    }
    let _ = isa;
    activate_portable(act, out)
}

fn activation_backward<T: Real>(act: Activation, delta: &mut [T], h: &[T]) {
    activation_backward_at(simd::ceiling(), act, delta, h)
}

fn activation_backward_at<T: Real>(isa: Isa, act: Activation, delta: &mut [T], h: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx2) {
            // SAFETY: `allows` found AVX2 on this CPU.
            return unsafe { activation_backward_avx2(act, delta, h) };
        }
    }
    let _ = isa;
    activation_backward_portable(act, delta, h)
}

/// A `rows x cols` matrix (row-major) with orthonormal rows (`rows <= cols`) or columns
/// (`rows >= cols`): QR of a standard normal matrix with the sign of R's diagonal folded in, which is
/// what `torch.nn.init.orthogonal_` computes. Modified Gram-Schmidt in f64 gives that same Q.
pub fn orthogonal<R: Rng + ?Sized>(rng: &mut R, rows: usize, cols: usize) -> Vec<f64> {
    let (tall, short) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    // q: `short` vectors of length `tall`.
    let mut q: Vec<Vec<f64>> = (0..short).map(|_| (0..tall).map(|_| StandardNormal.sample(rng)).collect()).collect();
    for j in 0..short {
        for i in 0..j {
            let dot: f64 = q[j].iter().zip(&q[i]).map(|(a, b)| a * b).sum();
            let qi = q[i].clone();
            q[j].iter_mut().zip(&qi).for_each(|(a, b)| *a -= dot * b);
        }
        let norm = q[j].iter().map(|a| a * a).sum::<f64>().sqrt();
        q[j].iter_mut().for_each(|a| *a /= norm);
    }
    let mut w = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            w[r * cols + c] = if rows >= cols { q[c][r] } else { q[r][c] };
        }
    }
    w
}

#[cfg(test)]
mod tests;
