//! The appendix self-check (behind `bppo entropy check`) passes for both maps and covers the grid.

use geometry::check::*;
use geometry::maps::SquashMap;

#[test]
fn entropy_self_check_passes_and_covers_the_grid() {
    for map in [SquashMap::Tanh01, SquashMap::Tanh11] {
        let r = run_entropy_check(map, 20_000, 0);
        assert!(r.passed, "{:?}", r.failures);
        assert_eq!(r.rows.len(), CHECK_MUS.len() * CHECK_SIGMAS.len() * CHECK_SAMPLE_COUNTS.len());
        assert_eq!(r.jacobian.len(), CHECK_JACOBIAN_US.len());
        assert!(r.jacobian.iter().filter(|j| j.u.abs() >= 20.0).all(|j| j.naive_11 == f64::NEG_INFINITY));
        // The standard deviation at K = 32 is about 1/4 of K = 2 (1/sqrt(16)).
        let mut tols = Vec::new();
        for row in r.rows.iter().filter(|x| x.k == 32) {
            let ratio = row.std_ratio_to_k2.unwrap();
            assert!((0.8..=1.2).contains(&ratio), "{row:?}");
            tols.push(row.std_ratio_tolerance.unwrap());
        }
        // The band is narrow enough to detect a wrong rate: sqrt(2) (no averaging over pairs)
        // would fall outside it at most grid points.
        tols.sort_by(f64::total_cmp);
        assert!(tols[tols.len() / 2] < 0.1, "median tolerance {tols:?}");
    }
}

#[test]
fn entropy_self_check_is_deterministic_per_seed() {
    let a = run_entropy_check(SquashMap::Tanh01, 500, 7);
    let b = run_entropy_check(SquashMap::Tanh01, 500, 7);
    assert_eq!(a.rows, b.rows);
    let c = run_entropy_check(SquashMap::Tanh01, 500, 8);
    assert_ne!(a.rows, c.rows);
}
