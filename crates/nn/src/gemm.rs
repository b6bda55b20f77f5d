//! The matrix products of the networks' layers, `C = A B` or `C += A B`.
//!
//! Every product is rounded exactly as matrixmultiply rounds it: each element of `C` is one chain
//! of fused multiply-adds in depth order, starting from zero, one chain per depth block of
//! [`DEPTH_BLOCK`] terms, each block's sum then added to `C` (or, for the first block of an
//! overwriting product, stored). So the kernel here and matrixmultiply give the same bits, and a
//! state's network outputs are the same whichever of them (or [`crate::mlp::PackedMlp`]) computed
//! them.
//!
//! Why a kernel of our own for f32 on AVX-512F: the update's products are small (a minibatch of
//! 64 or 128 rows against 64- or 512-wide layers), and matrixmultiply packs both operands on every
//! call, the weights of a forward pass through a transposing gather. Here `A` is read in place
//! (one broadcast per element) and only `B` is copied, one block of [`PANEL`] columns at a time,
//! into a buffer the caller keeps; the register tile is [`TILE_ROWS`] rows by [`PANEL`] columns.
//! Measured on the update's shapes (`cargo bench -p bench --bench products`, BENCHMARKS.md):
//! forward products 1.2-1.8x as fast, weight and input gradients 1.0-1.3x (the large weight
//! gradients run at the FMA peak either way). Elsewhere (f64, CPUs without AVX-512F, operands
//! whose `B` has no unit stride) the product is matrixmultiply's.
//!
//! [`DEPTH_BLOCK`]: crate::operand::DEPTH_BLOCK
//! [`PANEL`]: crate::operand::PANEL
//! [`TILE_ROWS`]: crate::operand::TILE_ROWS

use crate::operand::{Operand, Shape, Write, check};
use crate::real::Real;

/// `C = A B` (`Write::Overwrite`) or `C += A B` (`Write::Add`) for `A` `m x k`, `B` `k x n` and `C`
/// row-major `m x n` (the first `m * n` values of `c`). `panel` is scratch for the kernel, kept
/// by the caller from call to call.
///
/// # Panics
/// When an operand's strides reach outside its data or `c` has fewer than `m * n` values.
pub fn product<T: Real>(shape: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &mut [T], panel: &mut Vec<T>) {
    check(shape, a, b, c);
    let Shape { m, k, n, .. } = shape;
    if m == 0 || n == 0 {
        return;
    }
    let c = &mut c[..m * n];
    if k == 0 || !(T::PANEL_PRODUCT)(shape, a, b, c, panel) {
        unchecked_matrixmultiply(shape, a, b, c);
    }
}

/// [`product`] always by matrixmultiply: the reference the kernel is tested and measured against.
///
/// # Panics
/// As [`product`].
pub fn product_by_matrixmultiply<T: Real>(shape: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &mut [T]) {
    check(shape, a, b, c);
    if shape.m > 0 && shape.n > 0 {
        unchecked_matrixmultiply(shape, a, b, c);
    }
}

/// matrixmultiply's product on operands [`check`]ed by the caller.
fn unchecked_matrixmultiply<T: Real>(shape: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &mut [T]) {
    let Shape { m, k, n, write } = shape;
    let beta = match write {
        Write::Overwrite => T::ZERO,
        Write::Add => T::ONE,
    };
    // SAFETY: `check` found every element the strides reach inside its slice.
    unsafe {
        T::gemm(
            m,
            k,
            n,
            T::ONE,
            a.data.as_ptr(),
            a.row_stride as isize,
            a.col_stride as isize,
            b.data.as_ptr(),
            b.row_stride as isize,
            b.col_stride as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::panel_product_f32_at;
    use crate::simd::Isa;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Uses the kernel where this machine has it (and asserts that it did), compares bits with
    /// matrixmultiply over the layouts the networks use and shapes around every block edge.
    #[test]
    fn products_have_the_bits_of_matrixmultiply() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut panel = Vec::new();
        let mut kernel_calls = 0;
        let shapes = [
            (1, 1, 1),
            (1, 7, 33),
            (3, 300, 17),
            (8, 256, 32),
            (9, 257, 31),
            (17, 513, 47),
            (20, 31, 15),
            (33, 1, 70),
            (64, 223, 64),
            (128, 512, 80),
            (13, 101, 16),
        ];
        for (m, k, n) in shapes {
            for (a_t, b_t, write) in [
                (false, true, Write::Add),        // forward: X W^T added to the bias
                (true, false, Write::Overwrite),  // weight gradient: delta^T X
                (false, false, Write::Overwrite), // input gradient: delta W
                (true, true, Write::Add),
            ] {
                let a_data: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                let b_data: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let a = if a_t { Operand::transposed(&a_data, m) } else { Operand::rows(&a_data, k) };
                let b = if b_t { Operand::transposed(&b_data, k) } else { Operand::rows(&b_data, n) };
                let shape = Shape { m, k, n, write };
                let mut expected = c0.clone();
                product_by_matrixmultiply(shape, a, b, &mut expected);
                let mut got = c0.clone();
                assert!(
                    !panel_product_f32_at(Isa::Avx2Fma, shape, a, b, &mut got, &mut panel),
                    "below AVX-512 no kernel"
                );
                if panel_product_f32_at(Isa::Avx512, shape, a, b, &mut got, &mut panel) {
                    kernel_calls += 1;
                } else {
                    product(shape, a, b, &mut got, &mut panel);
                }
                for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
                    assert_eq!(
                        g.to_bits(),
                        e.to_bits(),
                        "{m} x {k} x {n} (A transposed {a_t}, B transposed {b_t}, {write:?}): element {i} {g} vs {e}"
                    );
                }
            }
        }
        if Isa::Avx512.supported() {
            assert_eq!(kernel_calls, shapes.len() * 4, "the AVX-512 kernel must have run every product");
        }
    }

    /// `m * n` wraps to 0 here: unchecked, the empty `C` passed and both products wrote past it.
    #[test]
    fn a_product_whose_size_wraps_is_refused() {
        let (a, b) = ([1.0f32; 1], [1.0f32; 2]);
        let m = usize::MAX / 2 + 1;
        // A row stride of 0 makes every row of A the same value, so A "covers" m rows.
        let a = Operand { data: &a, row_stride: 0, col_stride: 1 };
        let b = Operand::rows(&b, 2);
        for by_matrixmultiply in [false, true] {
            let r = std::panic::catch_unwind(|| {
                let mut c: [f32; 0] = [];
                if by_matrixmultiply {
                    product_by_matrixmultiply(Shape::overwrite(m, 1, 2), a, b, &mut c);
                } else {
                    product(Shape::overwrite(m, 1, 2), a, b, &mut c, &mut Vec::new());
                }
            });
            assert!(r.is_err(), "a {m} x 2 C in 0 values must be refused (by matrixmultiply: {by_matrixmultiply})");
        }
    }

    #[test]
    fn operands_outside_their_data_are_refused() {
        let data = [0.0f32; 6];
        let mut c = [0.0f32; 4];
        let r = std::panic::catch_unwind(|| {
            let mut c = [0.0f32; 4];
            product(
                Shape::overwrite(2, 4, 2),
                Operand::rows(&data, 4),
                Operand::rows(&data, 2),
                &mut c,
                &mut Vec::new(),
            )
        });
        assert!(r.is_err(), "a 2 x 4 A in 6 values must be refused");
        product(Shape::overwrite(2, 3, 2), Operand::rows(&data, 3), Operand::rows(&data, 2), &mut c, &mut Vec::new());
        assert_eq!(c, [0.0; 4]);
    }
}
