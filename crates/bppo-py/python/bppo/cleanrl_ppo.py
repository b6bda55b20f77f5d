"""PPO for continuous actions in CleanRL's single-file style, with the paper's Dog-Stand changes
(the project's script; :mod:`bppo.cleanrl` runs CleanRL's own script files instead).

    python -m bppo.cleanrl_ppo --env-id bppo/DogStand-v0 --entropy executed --ent-coef 1e-3

Flags are CleanRL's: booleans are flags with CleanRL's defaults (``--cuda`` / ``--no-cuda``,
default on, used when CUDA is available; ``--save-model`` / ``--no-save-model``, default off; an
explicit ``true`` / ``false`` value is accepted too); ``--track`` logs to Weights & Biases
(``--wandb-project-name``, ``--wandb-entity``) and is refused with a clear message when wandb is
not installed. Each iteration also logs the rollout's geometry under ``policy/`` (the names and
the Rust function of ``bppo train`` and ``bppo.sb3.GeometryCallback``).

The algorithm is CleanRL's ``ppo_continuous_action.py`` (written for this project, read top to
bottom: arguments, ``make_env``, ``Agent``, then the loop: rollout, GAE, epochs of shuffled
minibatches with the clipped surrogate, the clipped value loss and a global gradient-norm clip).
What the paper changed, as options:

* ``--action-map tanh`` (default): the policy's Gaussian lives in an unbounded latent space and
  the environment executes ``a = low + (tanh u + 1) (high - low) / 2``; ``clip`` is CleanRL's
  original ``ClipAction``.
* ``--entropy latent`` (CleanRL's ``c_ent H(u)``), ``executed`` (``c_ent H(a)``, the appendix's
  K-sample antithetic estimator with the stable log-Jacobian, ``bppo.torch.executed_entropy``) or
  ``none``; ``--mean-penalty tanh2|l2`` (with ``--entropy none``, bppo's penalty conditions) adds
  ``(lambda / 2) E_s sum_i f(mu_i)`` with lambda matched to ``--ent-coef`` unless
  ``--penalty-coef`` is given (``--ent-coef 0`` needs it).

Gymnasium 1.x: the vector environment resets an environment in the step that ends its episode
(``AutoresetMode.SAME_STEP``), as CleanRL's Gymnasium 0.29 one did. TensorBoard events go to
``--log-dir/RUN_NAME``; with ``--save-model`` the weights go to ``RUN_NAME/EXP_NAME.cleanrl_model``
(a state dict, as CleanRL saves them) and the observation statistics and action map beside it
(``.cleanrl_model.obs_rms.npz``), so that ``bppo diagnose RUN_NAME/EXP_NAME.cleanrl_model --env ID``
reads the policy as it acted.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn

from . import _native
from . import torch as bt
from ._geometry import rollout_geometry
from .envs import TanhLatentAction

ENTROPIES = ("latent", "executed", "none")
PENALTIES = ("tanh2", "l2")
ACTION_MAPS = ("tanh", "clip")


@dataclass
class Args:
    exp_name: str = "cleanrl_ppo"
    seed: int = 1
    torch_deterministic: bool = True
    cuda: bool = True
    track: bool = False
    wandb_project_name: str = "cleanRL"
    wandb_entity: Optional[str] = None
    env_id: str = "bppo/DogStand-v0"
    total_timesteps: int = 1_000_000
    learning_rate: float = 3e-4
    num_envs: int = 1
    num_steps: int = 2048
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    num_minibatches: int = 32
    update_epochs: int = 10
    norm_adv: bool = True
    clip_coef: float = 0.2
    clip_vloss: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: Optional[float] = None
    # The paper's changes.
    action_map: str = "tanh"
    entropy: str = "latent"
    ent_samples: int = 4
    mean_penalty: Optional[str] = None
    penalty_coef: Optional[float] = None
    log_dir: str = "runs"
    save_model: bool = False
    # Filled in at run time.
    batch_size: int = 0
    minibatch_size: int = 0
    num_iterations: int = 0

    def check(self) -> "Args":
        """Refuses values the algorithm cannot run with (ValueError naming the value)."""
        choices = {"entropy": ENTROPIES, "action_map": ACTION_MAPS}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: got {getattr(self, name)!r}, expected one of {list(allowed)}")
        if self.mean_penalty is not None and self.mean_penalty not in PENALTIES:
            raise ValueError(f"mean_penalty: got {self.mean_penalty!r}, expected None or one of {list(PENALTIES)}")
        if not (self.ent_samples >= 2 and self.ent_samples % 2 == 0):
            raise ValueError(f"ent_samples: got {self.ent_samples}, expected an even number >= 2 (antithetic pairs)")
        # Which entropy and penalty pairs exist, for which head, and lambda: bppo's trainer rule.
        penalty_coef(self)
        for name in ("num_envs", "num_steps", "num_minibatches", "update_epochs", "total_timesteps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: got {getattr(self, name)}, expected a positive integer")
        if not (math.isfinite(self.ent_coef) and self.ent_coef >= 0):
            raise ValueError(f"ent_coef: got {self.ent_coef}, expected a finite value >= 0")
        if (self.num_envs * self.num_steps) % self.num_minibatches:
            raise ValueError(
                f"num_minibatches: got {self.num_minibatches}, expected a divisor of num_envs x num_steps = {self.num_envs * self.num_steps}"
            )
        return self


def parse_args(argv: Optional[Sequence[str]] = None) -> Args:
    """The arguments of ``argv`` (default ``sys.argv[1:]``), checked (:meth:`Args.check`)."""
    parser = argparse.ArgumentParser(prog="python -m bppo.cleanrl_ppo", description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        if f.name in ("batch_size", "minibatch_size", "num_iterations"):
            continue
        flag = "--" + f.name.replace("_", "-")
        kind = {"int": int, "float": float, "str": str}.get(str(f.type).replace("Optional[", "").rstrip("]"), str)
        if f.type in ("bool", bool):
            # CleanRL's (tyro's) boolean flags: --flag / --no-flag; "--flag true|false" also reads.
            parser.add_argument(flag, type=_boolean, nargs="?", const=True, default=f.default, metavar="BOOL")
            parser.add_argument("--no-" + flag[2:], dest=f.name, action="store_false")
        else:
            parser.add_argument(flag, type=kind, default=f.default)
    return Args(**vars(parser.parse_args(argv))).check()


def _boolean(text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r}: expected true or false")


def make_env(env_id: str, action_map: str, gamma: float) -> Callable[[], gym.Env[Any, Any]]:
    """CleanRL's ``make_env`` thunk, with the action map (``tanh`` latent or CleanRL's clip)."""

    def thunk() -> gym.Env[Any, Any]:
        if env_id.startswith("bppo/"):
            import bppo.envs  # noqa: F401  (registers bppo's Gymnasium ids)
        env = gym.make(env_id)
        env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = TanhLatentAction(env) if action_map == "tanh" else gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        env = gym.wrappers.TransformReward(env, lambda reward: float(np.clip(float(reward), -10, 10)))
        return env

    return thunk


def layer_init(layer: nn.Linear, std: float = math.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    """CleanRL's initialisation: orthogonal weights with gain ``std``, constant bias."""
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """CleanRL's continuous-action agent: 64-64 tanh critic and actor mean, a shared log sigma."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int = 64):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_dim, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_dim, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, action_dim), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, action_dim))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        """The critic's value of observations ``x``."""
        value: torch.Tensor = self.critic(x)
        return value

    def get_action_and_value(
        self, x: torch.Tensor, action: Optional[torch.Tensor] = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(latent action, its log-density, mean, log sigma, value); ``action`` given: its density."""
        mean = self.actor_mean(x)
        logstd = self.actor_logstd.expand_as(mean)
        probs: Any = torch.distributions.Normal(mean, logstd.exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), mean, logstd, self.critic(x)


def ppo_loss(
    agent: Agent,
    mb: dict[str, torch.Tensor],
    args: Args,
    squash: str,
    generator: Optional[torch.Generator] = None,
    noise: Optional[torch.Tensor] = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of one minibatch and its parts (floats): the clipped surrogate, the (clipped) value
    loss, the condition's regulariser ``-c_ent H`` or ``lambda P``. ``mb`` holds ``obs``,
    ``actions``, ``logprobs``, ``advantages``, ``returns``, ``values``; the executed entropy's
    normals come from ``noise`` (``[n, K/2, d]``) or are drawn with ``generator``."""
    _, newlogprob, mean, logstd, newvalue = agent.get_action_and_value(mb["obs"], mb["actions"])
    logratio = newlogprob - mb["logprobs"]
    ratio = logratio.exp()
    with torch.no_grad():
        approx_kl = ((ratio - 1) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > args.clip_coef).float().mean()

    mb_advantages = mb["advantages"]
    if args.norm_adv:
        mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)
    pg_loss1 = -mb_advantages * ratio
    pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean()

    newvalue = newvalue.view(-1)
    if args.clip_vloss:
        v_loss_unclipped = (newvalue - mb["returns"]) ** 2
        v_clipped = mb["values"] + torch.clamp(newvalue - mb["values"], -args.clip_coef, args.clip_coef)
        v_loss_clipped = (v_clipped - mb["returns"]) ** 2
        v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
    else:
        v_loss = 0.5 * ((newvalue - mb["returns"]) ** 2).mean()

    # The paper's change: which entropy (if any) enters the loss, and the direct mean penalties.
    latent = bt.latent_entropy(logstd)
    if args.entropy == "executed":
        entropy = bt.executed_entropy(mean, logstd, map=squash, samples=args.ent_samples, generator=generator, noise=noise)
    else:
        entropy = latent
    regulariser = -args.ent_coef * entropy.mean() if args.entropy != "none" else torch.zeros((), dtype=mean.dtype)
    if args.mean_penalty is not None:
        regulariser = regulariser + bt.mean_penalty(mean, args.mean_penalty, penalty_coef(args)).mean()
    loss = pg_loss + regulariser + v_loss * args.vf_coef
    parts = {
        "pg_loss": pg_loss.item(),
        "v_loss": v_loss.item(),
        "entropy": entropy.mean().item(),
        "latent_entropy": latent.mean().item(),
        "regulariser": regulariser.item(),
        "approx_kl": approx_kl.item(),
        "clipfrac": clipfrac.item(),
    }
    return loss, parts


def penalty_coef(args: Args) -> float:
    """Lambda: the one given, or the coefficient matched to ``ent_coef`` (0 without a penalty).
    The condition is resolved by bppo's trainer rule (``bppo._native.resolve_objective``, the
    same call as ``bppo.sb3.PPO``): a mean penalty goes with ``--entropy none``, ``executed``
    needs the tanh map, and ``--ent-coef 0`` with a penalty needs ``--penalty-coef``."""
    from . import _native

    _, lam = _native.resolve_objective(args.entropy, args.mean_penalty, args.action_map, float(args.ent_coef),
                                       int(args.ent_samples), args.penalty_coef)
    return 0.0 if lam is None else lam


def main(argv: Optional[Sequence[str]] = None) -> Path:
    """Trains (module docs); returns the run directory of the TensorBoard events."""
    args = parse_args(argv)
    args.batch_size = int(args.num_envs * args.num_steps)
    args.minibatch_size = int(args.batch_size // args.num_minibatches)
    args.num_iterations = max(1, args.total_timesteps // args.batch_size)
    run_name = f"{args.env_id.replace('/', '_')}__{args.exp_name}__{args.seed}__{int(time.time())}"
    run_dir = Path(args.log_dir) / run_name
    from torch.utils.tensorboard import SummaryWriter

    if args.track:
        try:
            import wandb
        except ImportError:
            raise ValueError("--track: wandb is not installed (pip install wandb), or leave --track out") from None
        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, save_code=True)
    writer = SummaryWriter(str(run_dir))
    writer.add_text(
        "hyperparameters",
        "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{key}|{value}|" for key, value in vars(args).items()])),
    )

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    generator = torch.Generator(device=device).manual_seed(args.seed)

    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.action_map, args.gamma) for _ in range(args.num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    assert isinstance(envs.single_action_space, gym.spaces.Box), "only continuous action space is supported"
    squash = envs.envs[0].get_wrapper_attr("squash") if args.action_map == "tanh" else "tanh11"
    # The box ClipAction clips onto (its own action space is unbounded).
    inner = envs.envs[0].unwrapped.action_space
    assert isinstance(inner, gym.spaces.Box), "only continuous action space is supported"
    executed_box = (np.asarray(inner.low, np.float64), np.asarray(inner.high, np.float64))
    obs_dim = int(np.prod(envs.single_observation_space.shape or ()))
    action_dim = int(np.prod(envs.single_action_space.shape))
    agent = Agent(obs_dim, action_dim).to(device)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)

    obs = torch.zeros((args.num_steps, args.num_envs, obs_dim)).to(device)
    actions = torch.zeros((args.num_steps, args.num_envs, action_dim)).to(device)
    logprobs = torch.zeros((args.num_steps, args.num_envs)).to(device)
    rewards = torch.zeros((args.num_steps, args.num_envs)).to(device)
    dones = torch.zeros((args.num_steps, args.num_envs)).to(device)
    values = torch.zeros((args.num_steps, args.num_envs)).to(device)

    global_step = 0
    start_time = time.time()
    first_obs: Any
    first_obs, _ = envs.reset(seed=args.seed)
    next_obs: Any = torch.Tensor(first_obs).to(device)
    next_done = torch.zeros(args.num_envs).to(device)

    for iteration in range(1, args.num_iterations + 1):
        if args.anneal_lr:
            frac = 1.0 - (iteration - 1.0) / args.num_iterations
            optimizer.param_groups[0]["lr"] = frac * args.learning_rate

        for step in range(0, args.num_steps):
            global_step += args.num_envs
            obs[step] = next_obs
            dones[step] = next_done
            with torch.no_grad():
                action, logprob, _, _, value = agent.get_action_and_value(next_obs)
                values[step] = value.flatten()
            actions[step] = action
            logprobs[step] = logprob

            stepped: Any = envs.step(action.cpu().numpy())
            step_obs, reward, terminations, truncations, infos = stepped
            step_done = np.logical_or(terminations, truncations)
            rewards[step] = torch.tensor(reward).to(device).view(-1)
            next_obs, next_done = torch.Tensor(step_obs).to(device), torch.Tensor(step_done).to(device)
            if "episode" in infos:
                for i in np.flatnonzero(infos.get("_episode", [])):
                    r, length = float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i])
                    print(f"global_step={global_step}, episodic_return={r:.2f}")
                    writer.add_scalar("charts/episodic_return", r, global_step)
                    writer.add_scalar("charts/episodic_length", length, global_step)

        # GAE, bootstrapped from the value of the next observation.
        with torch.no_grad():
            next_value = agent.get_value(next_obs).reshape(1, -1)
            advantages = torch.zeros_like(rewards).to(device)
            lastgaelam: Any = 0
            for t in reversed(range(args.num_steps)):
                if t == args.num_steps - 1:
                    nextnonterminal = 1.0 - next_done
                    nextvalues = next_value
                else:
                    nextnonterminal = 1.0 - dones[t + 1]
                    nextvalues = values[t + 1]
                delta = rewards[t] + args.gamma * nextvalues * nextnonterminal - values[t]
                advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnonterminal * lastgaelam
            returns = advantages + values

        # The rollout's geometry, as bppo train records it each iteration (the trainer's Rust function).
        with torch.no_grad():
            rollout_mu = agent.actor_mean(obs.reshape((-1, obs_dim))).double().cpu().numpy()
            rollout_log_std = agent.actor_logstd.reshape(-1).double().cpu().numpy()
        latent = actions.reshape((-1, action_dim)).double().cpu().numpy()
        if args.action_map == "tanh":
            executed = _native.execute("tanh", np.ascontiguousarray(latent.reshape(-1)), -1.0, 1.0).reshape(latent.shape)
            box = (-np.ones(action_dim), np.ones(action_dim))
        else:
            executed, box = np.clip(latent, executed_box[0], executed_box[1]), executed_box
        geometry = rollout_geometry(args.action_map, rollout_mu, rollout_log_std, box[0], box[1], executed)

        b = {
            "obs": obs.reshape((-1, obs_dim)),
            "actions": actions.reshape((-1, action_dim)),
            "logprobs": logprobs.reshape(-1),
            "advantages": advantages.reshape(-1),
            "returns": returns.reshape(-1),
            "values": values.reshape(-1),
        }

        b_inds = np.arange(args.batch_size)
        clipfracs = []
        for epoch in range(args.update_epochs):
            np.random.shuffle(b_inds)
            for start in range(0, args.batch_size, args.minibatch_size):
                mb_inds = b_inds[start : start + args.minibatch_size]
                loss, parts = ppo_loss(agent, {k: v[mb_inds] for k, v in b.items()}, args, squash, generator)
                clipfracs.append(parts["clipfrac"])
                optimizer.zero_grad()
                # torch leaves Tensor.backward unannotated.
                loss.backward()  # type: ignore[no-untyped-call]
                nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
                optimizer.step()
            if args.target_kl is not None and parts["approx_kl"] > args.target_kl:
                break

        y_pred, y_true = b["values"].cpu().numpy(), b["returns"].cpu().numpy()
        var_y = np.var(y_true)
        explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y

        writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], global_step)
        writer.add_scalar("losses/value_loss", parts["v_loss"], global_step)
        writer.add_scalar("losses/policy_loss", parts["pg_loss"], global_step)
        writer.add_scalar("losses/entropy", parts["entropy"], global_step)
        writer.add_scalar("losses/latent_entropy", parts["latent_entropy"], global_step)
        writer.add_scalar("losses/regulariser", parts["regulariser"], global_step)
        writer.add_scalar("losses/approx_kl", parts["approx_kl"], global_step)
        writer.add_scalar("losses/clipfrac", np.mean(clipfracs), global_step)
        writer.add_scalar("losses/explained_variance", explained_var, global_step)
        for name, scalar in geometry.items():
            writer.add_scalar(f"policy/{name}", scalar, global_step)
        sps = int(global_step / (time.time() - start_time))
        print("SPS:", sps)
        writer.add_scalar("charts/SPS", sps, global_step)

    if args.save_model:
        path = run_dir / f"{args.exp_name}.cleanrl_model"
        torch.save(agent.state_dict(), path)
        # What the state dict does not hold: the first environment's observation statistics and
        # the action map, which `bppo diagnose MODEL.cleanrl_model` reads from this sidecar.
        rms = envs.envs[0].get_wrapper_attr("obs_rms")
        np.savez(f"{path}.obs_rms.npz", mean=rms.mean, var=rms.var, action_map=np.array(args.action_map))
        print(f"model saved to {path}")
    envs.close()
    writer.close()
    return run_dir


if __name__ == "__main__":
    import sys

    try:
        main()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
