//! The floating-point type of the network hot path.
//!
//! Networks ([`crate::mlp::Mlp`]) are generic over [`Real`] so that the same code runs in `f64`
//! (every gradient test, finite differences) and in `f32` (the default training precision, chosen
//! by the update benchmark in BENCHMARKS.md), and so does Adam on the networks' parameters (torch
//! keeps the moments in the parameter dtype). Everything else (losses, distributions, GAE,
//! normalisers, log sigma and its moments) is computed in `f64`.

use std::fmt::Debug;

pub trait Real: Copy + Debug + Default + PartialOrd + Send + Sync + 'static + std::ops::AddAssign {
    /// `"f32"` or `"f64"`, as written in configs and safetensors metadata.
    const NAME: &'static str;
    const ZERO: Self;
    const ONE: Self;
    fn from_f64(x: f64) -> Self;
    fn to_f64(self) -> f64;
    /// The hidden-layer tanh: libm for f64, [`crate::fastmath::tanh_f32`] for f32.
    fn tanh(self) -> Self;
    /// Whether the loss should use the fast transcendentals ([`crate::fastmath`]): true for f32.
    const FAST_MATH: bool;
    fn add(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn div(self, o: Self) -> Self;
    fn sqrt(self) -> Self;
    /// `self * a + b` rounded once (a fused multiply-add; fast only where the CPU has FMA).
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// `C = alpha * A B + beta * C` with arbitrary strides (matrixmultiply's sgemm/dgemm).
    ///
    /// # Safety
    /// The pointers and strides must describe valid `m x k`, `k x n` and `m x n` matrices.
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm(
        m: usize,
        k: usize,
        n: usize,
        alpha: Self,
        a: *const Self,
        rsa: isize,
        csa: isize,
        b: *const Self,
        rsb: isize,
        csb: isize,
        beta: Self,
        c: *mut Self,
        rsc: isize,
        csc: isize,
    );
    /// [`crate::gemm::product`] by this type's own kernel, where it has one and the CPU runs it
    /// (f32 with AVX-512F); false when the product is left to [`Real::gemm`].
    const PANEL_PRODUCT: crate::operand::PanelKernel<Self>;
    /// [`crate::mlp::PackedMlp`]'s layer product by this type's own kernel, where it has one and
    /// the CPU runs it (f32 with AVX-512F); false when the portable loops do it.
    const PACKED_ROWS: crate::operand::PackedRowsKernel<Self>;
    fn safetensors_dtype() -> safetensors::Dtype;
    fn to_le_bytes_vec(xs: &[Self]) -> Vec<u8>;
    fn from_le_bytes_slice(b: &[u8]) -> Vec<Self>;
}

macro_rules! impl_real {
    ($t:ty, $name:literal, $gemm:path, $panel:expr, $packed:expr, $dtype:expr, $n:literal, $tanh:path, $fast:literal) => {
        impl Real for $t {
            const NAME: &'static str = $name;
            const FAST_MATH: bool = $fast;
            const ZERO: Self = 0.0;
            const PANEL_PRODUCT: crate::operand::PanelKernel<Self> = $panel;
            const PACKED_ROWS: crate::operand::PackedRowsKernel<Self> = $packed;
            const ONE: Self = 1.0;
            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn tanh(self) -> Self {
                $tanh(self)
            }
            #[inline]
            fn add(self, o: Self) -> Self {
                self + o
            }
            #[inline]
            fn mul(self, o: Self) -> Self {
                self * o
            }
            #[inline]
            fn sub(self, o: Self) -> Self {
                self - o
            }
            #[inline]
            fn div(self, o: Self) -> Self {
                self / o
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn mul_add(self, a: Self, b: Self) -> Self {
                <$t>::mul_add(self, a, b)
            }
            #[inline]
            unsafe fn gemm(
                m: usize,
                k: usize,
                n: usize,
                alpha: Self,
                a: *const Self,
                rsa: isize,
                csa: isize,
                b: *const Self,
                rsb: isize,
                csb: isize,
                beta: Self,
                c: *mut Self,
                rsc: isize,
                csc: isize,
            ) {
                unsafe { $gemm(m, k, n, alpha, a, rsa, csa, b, rsb, csb, beta, c, rsc, csc) }
            }
            fn safetensors_dtype() -> safetensors::Dtype {
                $dtype
            }
            fn to_le_bytes_vec(xs: &[Self]) -> Vec<u8> {
                xs.iter().flat_map(|x| x.to_le_bytes()).collect()
            }
            fn from_le_bytes_slice(b: &[u8]) -> Vec<Self> {
                b.chunks_exact($n).map(|c| <$t>::from_le_bytes(c.try_into().unwrap())).collect()
            }
        }
    };
}

impl_real!(
    f32,
    "f32",
    matrixmultiply::sgemm,
    crate::kernels::panel_product_f32,
    crate::kernels::packed_rows_f32,
    safetensors::Dtype::F32,
    4,
    crate::fastmath::tanh_f32,
    true
);
impl_real!(
    f64,
    "f64",
    matrixmultiply::dgemm,
    |_, _, _, _, _| false,
    |_, _, _, _| false,
    safetensors::Dtype::F64,
    8,
    f64::tanh,
    false
);
