//! The networks under bppo's PPO and their arithmetic.
//!
//! * [`mlp`]: the multilayer perceptron with hand-written backpropagation ([`mlp::Mlp`]), its
//!   packed snapshot for the rollout's few-row forward passes ([`mlp::PackedMlp`]), orthogonal
//!   initialisation as torch computes it.
//! * [`gemm`]: the layer products, rounded as matrixmultiply rounds them; [`operand`] their shapes
//!   and views; [`kernels`] the f32 AVX-512F kernels behind both.
//! * [`real`]: the precision (`f32` for training, `f64` for every gradient test).
//! * [`fastmath`]: the f32 path's tanh, and the fast `exp` / `ln` of the entropy estimator.
//! * [`adam`]: Adam as `torch.optim.Adam` computes it.
//! * [`threads`]: the second thread of the update.
//! * [`simd`]: which instruction sets the kernels use, and the switch that lowers it.
//!
//! Module order, each using only those before it: `error`, `simd`, `operand`, `fastmath`,
//! `kernels`, `real`, `gemm`, `mlp`, `threads`, `adam`.

pub mod adam;
pub mod error;
pub mod fastmath;
pub mod gemm;
pub mod kernels;
pub mod mlp;
pub mod operand;
pub mod real;
pub mod simd;
mod sync;
pub mod threads;

pub use error::NnError;
