//! Two pieces of code timed against each other in one process: rounds that run each `reps` times
//! in turn, so that a change of the machine's speed (other jobs, a busy host) reaches both alike.

use std::time::Instant;

/// Seconds per call of `first` and of `second`, each the fastest of `rounds` alternating rounds of
/// `reps` calls.
pub fn fastest_per_call(rounds: usize, reps: usize, mut first: impl FnMut(), mut second: impl FnMut()) -> (f64, f64) {
    let time = |f: &mut dyn FnMut()| {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        t.elapsed().as_secs_f64() / reps as f64
    };
    let (mut a, mut b) = (f64::MAX, f64::MAX);
    for _ in 0..rounds {
        a = a.min(time(&mut first));
        b = b.min(time(&mut second));
    }
    (a, b)
}
