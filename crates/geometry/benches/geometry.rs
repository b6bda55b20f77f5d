//! Benchmark: the geometry of 10^6 state-dimension cells (N = 26,316 states, d = 38, the
//! Dog-Stand shape): four cells at three margins plus mean statistics, for a tanh map with a
//! state-independent log sigma, a tanh map with state-dependent log sigma [N, d], and a clip map
//! (cells + atoms). Also times the K = 4 antithetic executed-entropy estimator over all N states.
//!
//! Run: `cargo bench -p geometry --bench geometry` (results recorded in BENCHMARKS.md).
//! Inputs are deterministic (ChaCha8, seed 0); each case is timed over several repetitions and the
//! median wall time is reported.

use std::hint::black_box;
use std::time::Instant;

use geometry::cells::{FourCells, MeanStatistics, PolicyBatch};
use geometry::entropy::antithetic_executed_entropy_into;
use geometry::maps::{ActionBox, SquashMap};
use geometry::margin::{AbsoluteMargin, RangeMargin};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const N: usize = 26_316;
const D: usize = 38;
const REPS: usize = 15;

fn median_ms(mut f: impl FnMut()) -> (f64, f64, f64) {
    f(); // warm-up
    let mut t: Vec<f64> = (0..REPS)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[REPS / 2], t[0], t[REPS - 1])
}

fn main() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mu: Vec<f64> = (0..N * D).map(|_| 1.2 * rng.sample::<f64, _>(StandardNormal)).collect();
    let ls_d: Vec<f64> = (0..D).map(|_| -1.0 + 0.3 * rng.sample::<f64, _>(StandardNormal)).collect();
    let ls_nd: Vec<f64> = (0..N * D).map(|_| -1.0 + 0.3 * rng.sample::<f64, _>(StandardNormal)).collect();
    let margins: Vec<RangeMargin> = [0.05, 0.01, 0.10].iter().map(|&m| RangeMargin::new(m).unwrap()).collect();
    println!("geometry bench: N = {N}, d = {D}, {} cells, {REPS} reps (median / min / max ms)", N * D);

    // Baselines measured in the same run: a bare pass over the means (memory floor) and a pass
    // doing only the two normal-CDF calls per cell that eq:p11 needs (arithmetic floor).
    let (floor_pass, lo, hi) = median_ms(|| {
        black_box(mu.iter().map(|m| m.abs()).sum::<f64>());
    });
    println!("baseline: one pass sum |mu|:                  {floor_pass:8.2} / {lo:8.2} / {hi:8.2}");
    let (floor_cdf, lo, hi) = median_ms(|| {
        let u = 0.9f64.atanh();
        black_box(
            mu.iter()
                .map(|m| geometry::special::normal_cdf(-u - m) + geometry::special::normal_cdf(m - u))
                .sum::<f64>(),
        );
    });
    println!("baseline: 2 normal_cdf per cell:              {floor_cdf:8.2} / {lo:8.2} / {hi:8.2}");

    let b = PolicyBatch::new(&mu, &ls_d, N, D).unwrap();
    let (med, lo, hi) = median_ms(|| {
        for m in &margins {
            black_box(FourCells::tanh(&b, *m));
        }
        black_box(MeanStatistics::compute(&b, ActionBox::SYMMETRIC));
    });
    println!("tanh, log_std [d], 3 margins + mean stats:     {med:8.2} / {lo:8.2} / {hi:8.2}");

    let (med, lo, hi) = median_ms(|| {
        black_box(FourCells::tanh(&b, margins[0]));
    });
    println!(
        "tanh, log_std [d], cells at one margin:        {med:8.2} / {lo:8.2} / {hi:8.2}   ({:.2}x the 2-CDF baseline)",
        med / floor_cdf
    );

    let (med, lo, hi) = median_ms(|| {
        black_box(MeanStatistics::compute(&b, ActionBox::SYMMETRIC));
    });
    println!("mean statistics only (sort for percentiles):  {med:8.2} / {lo:8.2} / {hi:8.2}");

    let b2 = PolicyBatch::new(&mu, &ls_nd, N, D).unwrap();
    let (med, lo, hi) = median_ms(|| {
        for m in &margins {
            black_box(FourCells::tanh(&b2, *m));
        }
        black_box(MeanStatistics::compute(&b2, ActionBox::SYMMETRIC));
    });
    println!("tanh, log_std [N,d], 3 margins + mean stats:   {med:8.2} / {lo:8.2} / {hi:8.2}");

    let bx = ActionBox::UNIT;
    let (med, lo, hi) = median_ms(|| {
        for m in &margins {
            black_box(FourCells::clip(&b, bx, m.to_absolute(&bx)).unwrap());
        }
        black_box(FourCells::clip(&b, bx, AbsoluteMargin::new(0.05).unwrap()).unwrap());
        black_box(FourCells::clip_atoms(&b, bx));
        black_box(MeanStatistics::compute(&b, bx));
    });
    println!("clip01, 3+1 margins + atoms + mean stats:      {med:8.2} / {lo:8.2} / {hi:8.2}");

    let eps: Vec<f64> = (0..N * 2 * D).map(|_| rng.sample::<f64, _>(StandardNormal)).collect();
    let mut gm = vec![0.0; D];
    let mut gs = vec![0.0; D];
    let (med, lo, hi) = median_ms(|| {
        let mut acc = 0.0;
        for s in 0..N {
            acc += antithetic_executed_entropy_into(
                SquashMap::Tanh01,
                &mu[s * D..(s + 1) * D],
                &ls_d,
                &eps[s * 2 * D..(s + 1) * 2 * D],
                &mut gm,
                &mut gs,
            );
        }
        black_box(acc);
    });
    println!("antithetic H(a), K = 4, all N states + grads:  {med:8.2} / {lo:8.2} / {hi:8.2}");
}
