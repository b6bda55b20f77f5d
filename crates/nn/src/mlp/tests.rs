//! Tests of the MLP: backpropagation against finite differences, the torch layout, the packed snapshot's bits, every SIMD path against the portable one.

use super::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn loss(net: &Mlp<f64>, x: &[f64], batch: usize, weights: &[f64]) -> f64 {
    let mut tape = MlpTape::default();
    net.forward(x, batch, &mut tape);
    tape.output().iter().zip(weights).map(|(o, w)| o * w + 0.5 * o * o).sum()
}

#[test]
fn backward_matches_finite_differences() {
    for act in [Activation::Tanh, Activation::Relu] {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut net = Mlp::<f64>::new(&[5, 7, 6, 3], act);
        net.init_orthogonal(&mut rng, 2f64.sqrt(), 1.0);
        for p in &mut net.params {
            {
                let e: f64 = StandardNormal.sample(&mut rng);
                *p += 0.1 * e;
            }
        }
        let batch = 4;
        let x: Vec<f64> = (0..batch * 5).map(|_| StandardNormal.sample(&mut rng)).collect();
        let wts: Vec<f64> = (0..batch * 3).map(|_| StandardNormal.sample(&mut rng)).collect();
        let mut tape = MlpTape::default();
        net.forward(&x, batch, &mut tape);
        let d_out: Vec<f64> = tape.output().iter().zip(&wts).map(|(o, w)| w + o).collect();
        let mut grad = vec![0.0; net.num_params()];
        net.backward(&x, &mut tape, &d_out, &mut grad);
        let h = 1e-6;
        for k in 0..net.num_params() {
            let mut plus = net.clone();
            plus.params[k] += h;
            let mut minus = net.clone();
            minus.params[k] -= h;
            let fd = (loss(&plus, &x, batch, &wts) - loss(&minus, &x, batch, &wts)) / (2.0 * h);
            assert!((fd - grad[k]).abs() < 1e-6 * (1.0 + fd.abs()), "{act:?} param {k}: fd {fd} vs {}", grad[k]);
        }
    }
}

#[test]
fn orthogonal_is_orthonormal_and_layout_matches_torch_linear() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (r, c) in [(4, 7), (7, 4), (5, 5)] {
        let w = orthogonal(&mut rng, r, c);
        let (n, m, rowwise) = if r <= c { (r, c, true) } else { (c, r, false) };
        for i in 0..n {
            for j in 0..n {
                let dot: f64 = (0..m)
                    .map(|k| if rowwise { w[i * c + k] * w[j * c + k] } else { w[k * c + i] * w[k * c + j] })
                    .sum();
                assert!((dot - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }
    // Parameter count of the paper's Dog actor (223-64-64-38) and critic.
    let actor = Mlp::<f32>::new(&[223, 64, 64, 38], Activation::Tanh);
    let critic = Mlp::<f32>::new(&[223, 64, 64, 1], Activation::Tanh);
    assert_eq!(actor.num_params() + critic.num_params() + 38, 39_565);
    let actor = Mlp::<f32>::new(&[101, 512, 512, 80], Activation::Relu);
    let critic = Mlp::<f32>::new(&[101, 512, 512, 1], Activation::Relu);
    assert_eq!(actor.num_params() + critic.num_params() + 80, 671_393);
}

/// A packed snapshot's forward pass on a few rows gives the bits of the same rows inside a
/// minibatch, in both precisions, for layers shallower and deeper than matrixmultiply's depth
/// block and narrower and wider than a panel.
/// Every path of the packed product and of the activations that this CPU runs, forced one at a
/// time, against the portable loops on the same inputs: the fused paths give the bits of a
/// fused chain computed without SIMD (`mul_add` outside any `target_feature`, libm's exact
/// `fma`), the unfused portable loops agree with it to rounding, the elementwise paths give
/// the portable bits.
#[test]
fn every_simd_path_matches_the_portable_one() {
    // Deeper than one depth block, a partial panel, more rows than a register block.
    let (rows, n_in, n_out): (usize, usize, usize) = (13, 300, 37);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x: Vec<f32> = (0..rows * n_in).map(|_| StandardNormal.sample(&mut rng)).collect();
    let mut panels = vec![0f32; n_out.div_ceil(COLUMN_BLOCK) * n_in * COLUMN_BLOCK];
    for j in 0..n_out {
        for k in 0..n_in {
            panels[(j / COLUMN_BLOCK) * n_in * COLUMN_BLOCK + k * COLUMN_BLOCK + j % COLUMN_BLOCK] =
                StandardNormal.sample(&mut rng);
        }
    }
    let bias: Vec<f32> = (0..rows * n_out).map(|i| (i as f32 * 0.37).sin()).collect();
    let mut fused = bias.clone();
    add_rows_times_with(&x, n_in, &panels, &mut fused, |a: f32, b, c| a.mul_add(b, c));
    let mut portable = bias.clone();
    add_rows_times_at(Isa::Portable, &x, n_in, &panels, &mut portable);
    for (p, f) in portable.iter().zip(&fused) {
        assert!((p - f).abs() <= 1e-4 * (1.0 + f.abs()), "portable {p} against fused {f}");
    }
    let mut ran = Vec::new();
    for isa in simd::available() {
        let mut out = bias.clone();
        add_rows_times_at(isa, &x, n_in, &panels, &mut out);
        let expected = if isa >= Isa::Avx2Fma { &fused } else { &portable };
        assert_eq!(bits(&out), bits(expected), "packed loops at {isa:?}");
        let mut out = bias.clone();
        if crate::kernels::packed_rows_f32_at(isa, &x, n_in, &panels, &mut out) {
            assert_eq!(bits(&out), bits(&fused), "packed kernel at {isa:?}");
            ran.push(isa);
        }
        for act in [Activation::Tanh, Activation::Relu] {
            let h: Vec<f32> = fused.iter().map(|v| v * 0.1).collect();
            let (mut a, mut b) = (h.clone(), h.clone());
            activate_at(isa, act, &mut a);
            activate_at(Isa::Portable, act, &mut b);
            assert_eq!(bits(&a), bits(&b), "{act:?} at {isa:?}");
            let (mut da, mut db) = (x[..h.len()].to_vec(), x[..h.len()].to_vec());
            activation_backward_at(isa, act, &mut da, &a);
            activation_backward_at(Isa::Portable, act, &mut db, &b);
            assert_eq!(bits(&da), bits(&db), "{act:?} backward at {isa:?}");
        }
    }
    // The kernel runs exactly where the level allows it.
    assert_eq!(ran.is_empty(), !Isa::Avx512.supported());
}

fn bits(xs: &[f32]) -> Vec<u32> {
    xs.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_packed_snapshot_gives_the_bits_of_a_minibatch() {
    fn check<T: Real>(sizes: &[usize]) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut net = Mlp::<T>::new(sizes, Activation::Tanh);
        net.init_orthogonal(&mut rng, 1.3, 0.7);
        let snapshot = PackedMlp::snapshot(&net);
        let n = FEW_ROWS + 5;
        let x: Vec<T> = (0..n * sizes[0]).map(|i| T::from_f64(((i as f64) * 0.731).sin() * 2.0)).collect();
        let mut whole = MlpTape::default();
        net.forward(&x, n, &mut whole);
        let d_out = *sizes.last().unwrap();
        for rows in 1..=FEW_ROWS {
            for start in [0, 5] {
                let mut few = MlpTape::default();
                snapshot.forward(&x[start * sizes[0]..(start + rows) * sizes[0]], rows, &mut few);
                assert_eq!(
                    few.output(),
                    &whole.output()[start * d_out..(start + rows) * d_out],
                    "{} {sizes:?}, {rows} rows from {start}",
                    T::NAME
                );
            }
        }
    }
    for sizes in [&[223, 64, 64, 38][..], &[101, 512, 512, 80], &[3, 4, 2], &[600, 9, 1]] {
        check::<f32>(sizes);
        check::<f64>(sizes);
    }
    // On a CPU with AVX-512F the f32 rows above went through its kernel, not the loops.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        let (x, panels, mut out) = (vec![1.0f32; 3], vec![0.5f32; 3 * COLUMN_BLOCK], vec![0.0f32; 2]);
        assert!(crate::kernels::packed_rows_f32(&x, 3, &panels, &mut out), "the AVX-512 kernel must take f32 rows");
        assert_eq!(out, [1.5, 1.5]);
    }
    assert!(
        !crate::kernels::packed_rows_f32(&[1.0; 4], 3, &[0.0; 3 * COLUMN_BLOCK], &mut [0.0; 1]),
        "rows must be whole"
    );
}

#[test]
fn forward_matches_naive_loops() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut net = Mlp::<f64>::new(&[3, 4, 2], Activation::Tanh);
    net.init_orthogonal(&mut rng, 1.3, 0.7);
    for p in &mut net.params {
        *p += 0.05;
    }
    let x = [0.1, -0.2, 0.3, 1.0, 0.5, -0.5];
    let mut tape = MlpTape::default();
    net.forward(&x, 2, &mut tape);
    let (w0, b0) = net.layer(0);
    let (w1, b1) = net.layer(1);
    for b in 0..2 {
        let h: Vec<f64> =
            (0..4).map(|o| (b0[o] + (0..3).map(|i| w0[o * 3 + i] * x[b * 3 + i]).sum::<f64>()).tanh()).collect();
        for o in 0..2 {
            let y = b1[o] + (0..4).map(|i| w1[o * 4 + i] * h[i]).sum::<f64>();
            assert!((y - tape.output()[b * 2 + o]).abs() < 1e-14);
        }
    }
}
