//! The rollout's forward passes: a packed snapshot (`nn::mlp::PackedMlp`, what the rollout uses
//! below `nn::mlp::FEW_ROWS` states) against `Mlp::forward` through `nn::gemm::product` on the
//! same rows, timed in alternation in one process (the fastest of 15 rounds each):
//! `cargo bench -p bench --bench rollout_forward`.
//!
//! Sizes: Dog (223-64-64-38 actor, one state per step with one environment) and MyoLeg
//! (101-512-512-80 actor and 101-512-512-1 critic, twelve states per step; the actor also at 16
//! and 48 states), f32. Both paths must give the same bits, which each case checks.
use bench::alternation::fastest_per_call;
use nn::mlp::{Activation, Mlp, MlpTape, PackedMlp};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn case(name: &str, sizes: &[usize], rows: usize, activation: Activation) {
    let mut net = Mlp::<f32>::new(sizes, activation);
    net.init_orthogonal(&mut ChaCha8Rng::seed_from_u64(3), 2f64.sqrt(), 0.01);
    let packed = PackedMlp::snapshot(&net);
    let x: Vec<f32> = (0..rows * sizes[0]).map(|i| ((i as f32) * 0.37).sin()).collect();
    let (mut tape_packed, mut tape_mlp) = (MlpTape::default(), MlpTape::default());
    let madds: usize = sizes.windows(2).map(|w| w[0] * w[1]).sum::<usize>() * rows;
    let reps = (200_000_000 / madds).max(1);
    let (p, m) = fastest_per_call(
        15,
        reps,
        || packed.forward(&x, rows, &mut tape_packed),
        || net.forward(&x, rows, &mut tape_mlp),
    );
    assert_eq!(tape_packed.output(), tape_mlp.output(), "the two paths must give the same bits");
    println!(
        "{name:<14} {rows:3} rows {sizes:?}   Mlp::forward {:8.1} us   PackedMlp {:8.1} us   {:.2}x   ({:.1} GFLOP/s packed)",
        m * 1e6,
        p * 1e6,
        m / p,
        2.0 * madds as f64 / p * 1e-9
    );
}

fn main() {
    case("Dog actor", &[223, 64, 64, 38], 1, Activation::Tanh);
    case("MyoLeg actor", &[101, 512, 512, 80], 12, Activation::Relu);
    case("MyoLeg critic", &[101, 512, 512, 1], 12, Activation::Relu);
    // Around and above `FEW_ROWS`, where the rollout switches to `Mlp::forward`.
    for rows in [16, 48] {
        case("MyoLeg actor", &[101, 512, 512, 80], rows, Activation::Relu);
    }
}
