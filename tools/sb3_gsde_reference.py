"""Stable-Baselines3's gSDE distribution on given numbers, for `crates/ppo/tests/sb3_gsde.rs`.

Usage: python tools/sb3_gsde_reference.py IN.json OUT.json

IN holds cases, each: `features` (L), `action_dim` (d), `full_std`, `use_expln`, the parameter
matrix `log_std` (SB3's `log_std` parameter, L x d or L x 1, row-major), per-state features `phi`
(n x L), means `mu` (n x d) and an exploration matrix `exploration` (L x d). For each case this
builds `stable_baselines3.common.distributions.StateDependentNoiseDistribution` (float64,
`learn_features=False`, no squashing), sets its exploration matrix, and writes per state: the
standard deviations, the sampled actions `mu + phi E` (SB3's `sample()` with one matrix), their
`log_prob`, the `entropy()`, and the gradients of `sum log_prob(actions)` and of `sum entropy()`
with respect to the parameter matrix (autograd, actions held fixed).
"""

import json
import sys

import torch as th
from stable_baselines3.common.distributions import StateDependentNoiseDistribution


def run(case):
    L, d = case["features"], case["action_dim"]
    dist = StateDependentNoiseDistribution(d, full_std=case["full_std"], use_expln=case["use_expln"])
    _, log_std = dist.proba_distribution_net(latent_dim=L)
    cols = d if case["full_std"] else 1
    log_std = th.tensor(case["log_std"], dtype=th.float64).reshape(L, cols).requires_grad_(True)
    phi = th.tensor(case["phi"], dtype=th.float64).reshape(-1, L)
    mu = th.tensor(case["mu"], dtype=th.float64).reshape(-1, d)
    dist.proba_distribution(mu, log_std, phi)
    dist.exploration_mat = th.tensor(case["exploration"], dtype=th.float64).reshape(L, d)
    # One matrix for every state: SB3's sample() uses exploration_mat when the batch size differs
    # from the number of pre-drawn matrices.
    dist.exploration_matrices = th.zeros((0, L, d), dtype=th.float64)
    actions = dist.sample().detach()
    log_prob = dist.log_prob(actions)
    entropy = dist.entropy()
    (g_logp,) = th.autograd.grad(log_prob.sum(), log_std, retain_graph=True)
    (g_ent,) = th.autograd.grad(entropy.sum(), log_std)
    return {
        "std": dist.distribution.stddev.detach().flatten().tolist(),
        "actions": actions.flatten().tolist(),
        "log_prob": log_prob.detach().tolist(),
        "entropy": entropy.detach().tolist(),
        "grad_log_prob": g_logp.flatten().tolist(),
        "grad_entropy": g_ent.flatten().tolist(),
    }


def main():
    th.set_num_threads(1)
    with open(sys.argv[1]) as f:
        cases = json.load(f)
    with open(sys.argv[2], "w") as f:
        json.dump([run(c) for c in cases], f)


if __name__ == "__main__":
    main()
