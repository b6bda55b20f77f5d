"""One minibatch of Stable-Baselines3's PPO (``bppo.sb3.PPO``, SB3's own ``train``) in float64, for
``crates/ppo/tests/sb3_reference.rs``.

    python tools/sb3_reference.py IN.json OUT.json [IN.json OUT.json ...]

Each input holds a policy's weights (bppo's layout: per layer the ``[out, in]`` weight matrix, then
the bias), a rollout of ``n`` states and the condition. The rollout is written into SB3's
``RolloutBuffer`` as one environment's ``n`` steps and trained for one epoch in one minibatch of
``n``: SB3 permutes the buffer (numpy's global generator, seeded here) and the policy draws the
estimator's normals from its own generator. The output gives that permutation and those normals,
so that bppo's step can be fed the same minibatch, with SB3's loss terms (its logger's values),
the gradient of every parameter before the norm clip, the norm, and the parameters after Adam.

The only departure from a plain ``bppo.sb3.PPO("MlpPolicy", ...)`` is float64: the networks are
converted with ``.double()``, the buffer holds float64 arrays, and the features extractor (SB3's
``features_extractor_class`` option) flattens and casts the observations SB3 hands it as float32
to float64 (exact: the test's observations are float32 values).
"""

import json
import sys

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.logger import configure
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

import bppo.sb3

torch.set_num_threads(1)


class Float64Flatten(BaseFeaturesExtractor):
    def __init__(self, observation_space):
        super().__init__(observation_space, int(np.prod(observation_space.shape)))

    def forward(self, obs):
        return torch.flatten(obs, 1).to(torch.float64)


class Spaces(gym.Env):
    """The task's spaces only: the buffer is filled by hand, nothing is stepped."""

    def __init__(self, obs_dim, action_dim, low, high):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(np.float32(low), np.float32(high), (action_dim,), np.float32)

    def reset(self, *, seed=None, options=None):
        raise RuntimeError("not stepped")

    def step(self, action):
        raise RuntimeError("not stepped")


def linear_layers(module):
    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def flat(layers, attr="data"):
    parts = []
    for layer in layers:
        for p in (layer.weight, layer.bias):
            parts.append(getattr(p, attr).reshape(-1))
    return torch.cat(parts)


def assign(layers, values):
    values = torch.as_tensor(values, dtype=torch.float64)
    at = 0
    for layer in layers:
        for p in (layer.weight, layer.bias):
            n = p.numel()
            p.data.copy_(values[at : at + n].reshape(p.shape))
            at += n
    assert at == values.numel(), f"{values.numel()} values for {at} parameters"


def run(spec):
    s = spec["settings"]
    # bppo's SB3 preset: SB3's unclipped F.mse_loss value loss, per-minibatch advantage normalisation.
    assert not s["clip_vloss"] and s["value_loss_scale"] == 1.0 and s["norm_adv"], s
    n, d = spec["n"], spec["action_dim"]
    act = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[spec["activation"]]
    env = bppo.sb3.TanhLatentAction(Spaces(spec["obs_dim"], d, spec["low"], spec["high"]), latent_bound=s["latent_box"])
    hidden = spec["actor_sizes"][1:-1]
    model = bppo.sb3.PPO(
        "MlpPolicy",
        env,
        entropy=spec["entropy"],
        ent_coef=s["ent_coef"],
        ent_samples=s["ent_samples"],
        mean_penalty=spec["mean_penalty"],
        penalty_coef=spec["penalty_coef"],
        n_steps=n,
        batch_size=n,
        n_epochs=1,
        learning_rate=s["lr"],
        clip_range=s["clip_coef"],
        vf_coef=s["vf_coef"],
        max_grad_norm=s["max_grad_norm"],
        seed=spec["noise_seed"],
        device="cpu",
        policy_kwargs={
            "net_arch": {"pi": hidden, "vf": spec["critic_sizes"][1:-1]},
            "activation_fn": act,
            "features_extractor_class": Float64Flatten,
            "optimizer_kwargs": {"eps": s["adam_eps"]},
        },
    )
    policy = model.policy.double()
    actor = linear_layers(policy.mlp_extractor.policy_net) + [policy.action_net]
    critic = linear_layers(policy.mlp_extractor.value_net) + [policy.value_net]
    assign(actor, spec["actor"])
    assign(critic, spec["critic"])
    policy.log_std.data.copy_(torch.tensor(spec["log_std"], dtype=torch.float64))

    buf = model.rollout_buffer
    rollout = spec["rollout"]
    column = lambda key, width: np.asarray(rollout[key], dtype=np.float64).reshape(n, 1, width)
    buf.observations = column("obs", spec["obs_dim"])
    buf.actions = column("samples", d)
    buf.log_probs = column("old_logp", 1)[..., 0]
    buf.advantages = column("advantages", 1)[..., 0]
    buf.returns = column("returns", 1)[..., 0]
    buf.values = column("old_values", 1)[..., 0]
    buf.full, buf.generator_ready = True, False

    grads = {}
    clip = torch.nn.utils.clip_grad_norm_

    def recording_clip(parameters, max_norm, *args, **kwargs):
        parameters = list(parameters)
        grads["actor"] = flat(actor, "grad").tolist()
        grads["critic"] = flat(critic, "grad").tolist()
        grads["log_std"] = policy.log_std.grad.tolist()
        norm = clip(parameters, max_norm, *args, **kwargs)
        grads["norm"] = float(norm)
        return norm

    model.set_logger(configure(None, []))
    np.random.seed(spec["permutation_seed"])
    permutation = np.random.permutation(n)
    # The policy's first draw from its generator is the minibatch's estimator noise.
    noise = torch.randn(n, s["ent_samples"] // 2, d, generator=torch.Generator().manual_seed(spec["noise_seed"]), dtype=torch.float64)
    np.random.seed(spec["permutation_seed"])
    torch.nn.utils.clip_grad_norm_ = recording_clip
    try:
        model.train()
    finally:
        torch.nn.utils.clip_grad_norm_ = clip
    logged = model.logger.name_to_value
    return {
        "permutation": permutation.tolist(),
        "entropy_eps": noise.reshape(-1).tolist() if spec["entropy"] == "executed" else [],
        "pg_loss": logged["train/policy_gradient_loss"],
        "v_loss": logged["train/value_loss"],
        "regulariser": logged["train/entropy_loss"],
        "loss": logged["train/loss"],
        "grad_actor": grads["actor"],
        "grad_critic": grads["critic"],
        "grad_log_std": grads["log_std"],
        "grad_norm": grads["norm"],
        "actor": flat(actor).tolist(),
        "critic": flat(critic).tolist(),
        "log_std": policy.log_std.data.tolist(),
    }


def main(argv):
    if len(argv) < 2 or len(argv) % 2:
        raise SystemExit("usage: sb3_reference.py IN.json OUT.json [IN.json OUT.json ...]")
    for i, o in zip(argv[::2], argv[1::2]):
        with open(i) as f:
            spec = json.load(f)
        with open(o, "w") as f:
            json.dump(run(spec), f)


if __name__ == "__main__":
    main(sys.argv[1:])
