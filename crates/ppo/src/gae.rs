//! Generalised advantage estimation (Schulman et al. 2016) over a `T x N` rollout, row `t` holding
//! the `N` environments at step `t`.
//!
//! `done[t*N + i]` says that the transition taken at step `t` ended an episode, so nothing is
//! bootstrapped across it. What counts as `done` is the caller's convention:
//! CleanRL passes `terminated || truncated`; SB3 passes the same flag but has first added
//! `gamma * V(terminal observation)` to the reward of every timeout (truncated, not terminated) step.

/// Writes advantages and returns (`advantages + values`).
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f64],
    values: &[f64],
    done: &[bool],
    last_values: &[f64],
    num_envs: usize,
    gamma: f64,
    lambda: f64,
    advantages: &mut [f64],
    returns: &mut [f64],
) {
    let n = num_envs;
    let steps = rewards.len() / n;
    assert!(values.len() == rewards.len() && done.len() == rewards.len() && last_values.len() == n);
    for i in 0..n {
        let mut last = 0.0;
        for t in (0..steps).rev() {
            let k = t * n + i;
            let next_value = if t + 1 == steps { last_values[i] } else { values[k + n] };
            let nonterminal = if done[k] { 0.0 } else { 1.0 };
            let delta = rewards[k] + gamma * next_value * nonterminal - values[k];
            last = delta + gamma * lambda * nonterminal * last;
            advantages[k] = last;
            returns[k] = last + values[k];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_by_hand() {
        // One environment, three steps, the episode ends after step 1.
        let (g, l) = (0.9, 0.5);
        let r = [1.0, 2.0, 3.0];
        let v = [0.5, 1.0, 1.5];
        let done = [false, true, false];
        let last = [2.0];
        let mut a = [0.0; 3];
        let mut ret = [0.0; 3];
        gae(&r, &v, &done, &last, 1, g, l, &mut a, &mut ret);
        let d2 = 3.0 + g * 2.0 - 1.5;
        let d1 = 2.0 - 1.0; // no bootstrap across the episode end
        let d0 = 1.0 + g * 1.0 - 0.5;
        let a2 = d2;
        let a1 = d1;
        let a0 = d0 + g * l * a1;
        assert_eq!(a, [a0, a1, a2]);
        assert_eq!(ret, [a0 + 0.5, a1 + 1.0, a2 + 1.5]);
    }

    #[test]
    fn environments_are_independent_columns() {
        let r = [1.0, 10.0, 2.0, 20.0];
        let v = [0.0, 0.0, 0.0, 0.0];
        let done = [false, false, false, true];
        let mut a = [0.0; 4];
        let mut ret = [0.0; 4];
        gae(&r, &v, &done, &[1.0, 100.0], 2, 1.0, 1.0, &mut a, &mut ret);
        assert_eq!(a, [1.0 + 2.0 + 1.0, 10.0 + 20.0, 2.0 + 1.0, 20.0]);
    }
}
