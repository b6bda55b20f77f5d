use std::collections::BTreeMap;
use envs::Env;
use mujoco_tasks::myoleg::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
#[test]
fn explore() {
    for (act, dynm) in [("muscle","filter"),("motor","filter"),("muscle","override")] {
        let mut o = BTreeMap::new();
        o.insert("actuation".to_string(), act.to_string());
        o.insert("muscle-dynamics".to_string(), dynm.to_string());
        let mut e = MyoLegWalk::from_options(&o).unwrap();
        let mut obs = vec![0.0; 101];
        e.reset(0, &mut obs);
        println!("{act}/{dynm} reset e {:?}\n e* {:?}\n q {:?}\n q* {:?}", &obs[73..79], &obs[79..85], e.tracked_q(), &obs[85..99]);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (mut eps, mut unst, mut steps, mut ret, mut maxr) = (0, 0, 0, 0.0, 0.0f64);
        let s = e.spec().clone();
        let t = std::time::Instant::now();
        for _ in 0..5000 {
            let a: Vec<f64> = (0..s.action_dim).map(|i| rng.random_range(s.action_low[i]..s.action_high[i])).collect();
            let out = e.step(&a, &mut obs);
            steps += 1; ret += out.reward; maxr = maxr.max(out.reward);
            if out.unstable { unst += 1; }
            if out.done() { eps += 1; e.reset(eps, &mut obs); }
        }
        println!("{act}/{dynm}: 5000 steps {eps} episodes ({} steps/ep) {unst} unstable, mean r {:.3} max r {:.3}, {:.0} steps/s", steps / eps.max(1) as usize, ret / steps as f64, maxr, 5000.0 / t.elapsed().as_secs_f64());
    }
}
