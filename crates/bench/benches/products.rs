//! The networks' layer products at the update's shapes, `nn::gemm::product` (on a CPU with
//! AVX-512F its own f32 kernel) against matrixmultiply's sgemm on the same operands
//! (`nn::gemm::product_by_matrixmultiply`), timed in alternation in one process (the fastest of
//! 15 rounds each): `cargo bench -p bench --bench products`.
//!
//! Per network size (a Dog minibatch: 64 rows of 223-64-64-38; a MyoLeg one: 128 rows of
//! 101-512-512-80, and each critic's last layer to one value), every layer's forward product
//! (`X W^T` added to the bias), weight gradient (`delta^T X`) and input gradient (`delta W`).
use bench::alternation::fastest_per_call;
use nn::gemm::{product, product_by_matrixmultiply};
use nn::operand::{Operand, Shape};

#[derive(Clone, Copy)]
enum Kind {
    Forward,
    WeightGradient,
    InputGradient,
}

fn values(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|i| ((i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) >> 8) as f32 / (1u32 << 24) as f32 - 0.5)
        .collect()
}

fn case(kind: Kind, rows: usize, n_in: usize, n_out: usize) {
    let (x, w, delta) = (values(rows * n_in, 1), values(n_out * n_in, 2), values(rows * n_out, 3));
    let (shape, a, b) = match kind {
        Kind::Forward => (Shape::add(rows, n_in, n_out), Operand::rows(&x, n_in), Operand::transposed(&w, n_in)),
        Kind::WeightGradient => {
            (Shape::overwrite(n_out, rows, n_in), Operand::transposed(&delta, n_out), Operand::rows(&x, n_in))
        }
        Kind::InputGradient => {
            (Shape::overwrite(rows, n_out, n_in), Operand::rows(&delta, n_out), Operand::rows(&w, n_in))
        }
    };
    let (m, k, n) = (shape.m, shape.k, shape.n);
    let (mut c_ours, mut c_mm, mut panel) = (vec![0.0f32; m * n], vec![0.0f32; m * n], Vec::new());
    let reps = (50_000_000 / (m * k * n)).max(1);
    let (ours, mm) = fastest_per_call(
        15,
        reps,
        || product(shape, a, b, &mut c_ours, &mut panel),
        || product_by_matrixmultiply(shape, a, b, &mut c_mm),
    );
    let name = match kind {
        Kind::Forward => "forward",
        Kind::WeightGradient => "weight gradient",
        Kind::InputGradient => "input gradient",
    };
    println!(
        "{rows:4} rows {n_in:3} -> {n_out:3}  {name:<16} {m:3} x {k:3} x {n:3}   matrixmultiply {:8.1} us   gemm::product {:8.1} us   {:.2}x",
        mm * 1e6,
        ours * 1e6,
        mm / ours
    );
}

fn main() {
    for (rows, sizes) in [(64, [223, 64, 64, 38]), (128, [101, 512, 512, 80])] {
        let layers = sizes.windows(2).map(|w| (w[0], w[1])).chain([(sizes[2], 1)]);
        for (l, (n_in, n_out)) in layers.enumerate() {
            for kind in [Kind::Forward, Kind::WeightGradient, Kind::InputGradient] {
                // The first layer's input gradient is never needed.
                if !(l == 0 && matches!(kind, Kind::InputGradient)) {
                    case(kind, rows, n_in, n_out);
                }
            }
        }
    }
}
