"""bppo.diagnose: the canonical evaluator of `bppo eval`, driven from Python with the user's policy and
Gymnasium environment."""

import json
import math
import subprocess

import gymnasium as gym
import numpy as np
import pytest

import bppo


def _policy(d, obs_dim, seed=0, scale=0.5):
    w = np.random.default_rng(seed).normal(scale=scale / np.sqrt(obs_dim), size=(obs_dim, d))
    log_std = np.full(d, -0.5)

    def policy(obs):
        return obs @ w * 3.0, log_std

    return policy


def test_diagnose_is_repeatable_and_reports_the_cells_of_its_states():
    env = gym.make("bppo/BoundedReach-v0", action_dim=6, max_steps=30)
    pol = _policy(6, env.observation_space.shape[0])
    a = bppo.diagnose(pol, env, episodes=4, seed=2, head="tanh")
    b = bppo.diagnose(pol, env, episodes=4, seed=2, head="tanh")
    assert a.raw == b.raw
    assert a.states == 4 * 30 and len(a.deterministic_returns) == 4 and a.stochastic.lengths == [30] * 4
    assert [r.margin for r in a.geometry.margins] == [0.05]
    assert [r.margin for r in a.sweep.margins] == [0.01, 0.025, 0.05, 0.1]
    assert a.sweep.at(0.05) == a.geometry.cells
    assert a.raw["schema"] == "bppo.eval/2" and a.raw["protocol"] == "canonical-v1" and a.checkpoint is None
    text = str(a)
    assert "P10" in text and "P01" in text and a.reading() in text
    c = bppo.diagnose(pol, env, episodes=4, seed=3, head="tanh")
    assert c.geometry.raw != a.geometry.raw


def test_an_env_id_or_factory_runs_the_same_episodes_as_one_environment():
    """Given an id or a factory, the evaluator runs the episodes of both modes side by side on its
    own instances and calls the policy on a batch per step: the same numbers as one environment
    stepped episode after episode, one observation per call."""
    env = gym.make("bppo/BoundedReach-v0", max_steps=60)
    pol = _policy(16, env.observation_space.shape[0], seed=5)
    batches = []

    def row_by_row(obs):
        batches.append(len(obs))
        # Each row's own products, so a row's outputs do not depend on the batch it came in.
        mu, ls = zip(*(pol(o[None, :]) for o in obs))
        return np.concatenate(mu), ls[0]

    one = bppo.diagnose(row_by_row, env, episodes=5, seed=1, head="clip")
    assert set(batches) == {1}
    batches.clear()
    by_id = bppo.diagnose(row_by_row, "bppo/BoundedReach-v0", episodes=5, seed=1, head="clip")
    # Both modes' 5 episodes at every step (bounded-reach episodes all run their 200 steps).
    assert batches == [10] * 200
    by_factory = bppo.diagnose(row_by_row, lambda: gym.make("bppo/BoundedReach-v0"), episodes=5, seed=1, head="clip")
    assert by_id.raw == by_factory.raw
    one_full = bppo.diagnose(row_by_row, gym.make("bppo/BoundedReach-v0"), episodes=5, seed=1, head="clip")
    assert one_full.raw == by_id.raw


def test_diagnose_clip_head_on_dog_stand_has_atoms():
    env = gym.make("bppo/DogStand-v0")
    d = bppo.diagnose(_policy(38, 223, scale=2.0), env, episodes=1, seed=0, head="clip", max_steps=50)
    assert d.geometry.atoms is not None and d.states == 50
    assert d.geometry.map == "clip11"
    # The evaluator's clip margin is an absolute distance: |a| >= 0.95 on [-1, 1].
    assert d.geometry.margins[0].absolute_margin == 0.05 and d.geometry.margins[0].thresholds == [-0.95, 0.95]
    assert d.near_boundary_realized_range is not None


def test_diagnose_refuses_bad_arguments():
    env = gym.make("bppo/BoundedReach-v0")
    pol = _policy(16, env.observation_space.shape[0])
    with pytest.raises(ValueError, match="head: a policy callable must name the head"):
        bppo.diagnose(pol, env)
    with pytest.raises(ValueError, match="head: got 'beta'"):
        bppo.diagnose(pol, env, head="beta")
    with pytest.raises(ValueError, match="episodes: got 0"):
        bppo.diagnose(pol, env, episodes=0, head="clip")
    with pytest.raises(ValueError, match="policy: mu of shape"):
        bppo.diagnose(lambda obs: (obs[:, :3], np.zeros(3)), env, episodes=1, head="clip")
    with pytest.raises(TypeError):
        bppo.diagnose(pol, env, 1, 0, "clip")  # head is keyword-only


def test_an_exception_of_the_policy_or_the_environment_is_raised_as_it_is():
    env = gym.make("bppo/BoundedReach-v0")
    calls = []

    def failing(obs):
        calls.append(1)
        if len(calls) == 7:
            raise KeyError("the policy's own error")
        return np.zeros((len(obs), 16)), np.zeros(16)

    with pytest.raises(KeyError, match="the policy's own error"):
        bppo.diagnose(failing, env, episodes=2, head="tanh")

    class Broken(gym.Wrapper):
        def step(self, action):
            raise OSError("the environment's own error")

    with pytest.raises(OSError, match="the environment's own error"):
        bppo.diagnose(_policy(16, env.observation_space.shape[0]), Broken(env), episodes=1, head="tanh")


class _RescaledBox(gym.ActionWrapper):
    """The same task behind a per-dimension box [lo_i, hi_i]: the agent's action is mapped back
    affinely onto the inner [-1, 1] box."""

    def __init__(self, env, lo, hi):
        super().__init__(env)
        self.lo, self.hi = lo, hi
        self.action_space = gym.spaces.Box(lo, hi, dtype=np.float64)

    def action(self, a):
        return 2.0 * (np.asarray(a, np.float64) - self.lo) / (self.hi - self.lo) - 1.0


@pytest.mark.parametrize("head", ["clip", "tanh"])
def test_any_finite_box_gives_the_geometry_of_the_unit_box(head):
    """A policy on a random per-dimension box and the same policy mapped onto [-1, 1] (clip: the
    latent mapped affinely; tanh: the same latent) have the same cells. The clip head's absolute
    margin is read on each dimension's unit coordinate, so 0.05 there is 0.1 on [-1, 1]."""
    d = 5
    rng = np.random.default_rng(11)
    lo = rng.uniform(-3.0, 1.0, d)
    hi = lo + rng.uniform(0.2, 4.0, d)
    inner = gym.make("bppo/BoundedReach-v0", action_dim=d, max_steps=25)
    pol = _policy(d, inner.observation_space.shape[0], seed=4, scale=1.5)
    reference = bppo.diagnose(pol, inner, episodes=3, seed=1, head=head, margin=0.1 if head == "clip" else 0.05)

    def on_box(obs):
        mu, ls = pol(obs)
        if head == "tanh":
            return mu, ls
        half = (hi - lo) / 2.0
        return lo + (mu + 1.0) * half, ls + np.log(half)

    boxed = bppo.diagnose(on_box, _RescaledBox(gym.make("bppo/BoundedReach-v0", action_dim=d, max_steps=25), lo, hi),
                          episodes=3, seed=1, head=head)
    assert boxed.geometry.map == head and boxed.states == reference.states
    for cell in ("p11", "p10", "p01", "p00"):
        a, b = getattr(reference.geometry.cells, cell), getattr(boxed.geometry.cells, cell)
        assert a == pytest.approx(b, abs=1e-9), cell
    np.testing.assert_allclose(boxed.stochastic_returns, reference.stochastic_returns, rtol=1e-9)
    assert boxed.near_boundary_realized == pytest.approx(reference.near_boundary_realized, abs=1e-12)


def test_the_result_is_kept_as_json_and_shown_in_notebooks():
    env = gym.make("bppo/BoundedReach-v0", action_dim=4, max_steps=20)
    d = bppo.diagnose(_policy(4, env.observation_space.shape[0]), env, episodes=2, head="clip")
    data = json.loads(d.to_json())
    assert data == d.to_dict() and data["schema"] == "bppo.eval/2" and data["reading"] == d.reading()
    assert data["stochastic"]["returns"] == d.stochastic_returns.tolist()
    assert data["geometry"]["atoms"]["p11"] == d.geometry.atoms.p11
    assert repr(d).startswith("Diagnosis(head='clip', episodes=2, states=40")
    page = d._repr_html_()
    assert page.startswith("<div>") and "<table>" in page and "atoms" in page


@pytest.mark.parametrize("head", ["clip", "tanh"])
def test_per_dimension_cells_average_to_the_cells_and_plot(head):
    from matplotlib.figure import Figure

    env = gym.make("bppo/BoundedReach-v0", action_dim=5, max_steps=40)
    d = bppo.diagnose(_policy(5, env.observation_space.shape[0], scale=2.0), env, episodes=3, head=head)
    per = d.per_dimension
    assert len(per.cells) == 5 and int(per.abs_mu_counts.sum()) == d.states * 5
    for cell in ("p11", "p10", "p01"):
        assert np.mean([getattr(c, cell) for c in per.cells]) == pytest.approx(getattr(d.geometry.cells, cell), abs=1e-12)
    assert 0.0 < d.geometry.cells.p10 < 1.0
    fig = d.plot()
    assert isinstance(fig, Figure) and len(fig.axes) == 2
    assert len(fig.axes[0].patches) == 3 * 5 and len(fig.axes[1].lines) == 1


def _train(bppo_bin, out, head):
    train = ["train", "--task", "dog-stand", "--head", head, "--steps", "2048", "--set", "num_steps=256",
             "--out", str(out), "--quiet"]
    subprocess.run([str(bppo_bin), *train], check=True, capture_output=True)


@pytest.mark.parametrize("head", ["tanh", "clip"])
def test_a_loaded_run_diagnosed_in_gymnasium_is_bppo_eval_exactly(tmp_path, bppo_bin, head):
    """No head argument: the checkpoint's own head, margins and protocol; every field of
    `bppo eval RUN --episodes N` comes back, bit for bit."""
    run = tmp_path / "run"
    _train(bppo_bin, run, head)
    subprocess.run([str(bppo_bin), "eval", str(run), "--episodes", "2", "--json", str(tmp_path / "e.json")],
                   check=True, capture_output=True)
    evaluated = json.loads((tmp_path / "e.json").read_text())
    policy = bppo.load_policy(run)
    assert policy.head == head
    d = bppo.diagnose(policy, gym.make("bppo/DogStand-v0"), episodes=2)
    assert d.head == head
    for key, value in evaluated.items():
        assert d.raw[key] == value, key
    # Side by side on instances of its own (the checkpoint's actor on batches of states): the same.
    by_id = bppo.diagnose(policy, "bppo/DogStand-v0", episodes=2)
    for key, value in evaluated.items():
        assert by_id.raw[key] == value, key
    assert d.stochastic.returns.tolist() == evaluated["stochastic"]["returns"]
    assert d.geometry.raw["atoms" if head == "clip" else "margins"] == evaluated["geometry"]["atoms" if head == "clip" else "margins"]
    # A head that contradicts the checkpoint's is refused.
    other = "clip" if head == "tanh" else "tanh"
    with pytest.raises(ValueError, match="the checkpoint's head"):
        bppo.diagnose(policy, gym.make("bppo/DogStand-v0"), episodes=1, head=other)


def _phi(x):
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


def test_sb3_ppo_on_pendulum_gives_the_cells_of_an_independent_computation():
    """SB3's PPO on Pendulum-v1 ([-2, 2], clip head): the four cells at the evaluator's absolute
    margin 0.05 and the atoms, recomputed here from SB3's own mu and log sigma on the states the
    stochastic episodes visited (the adapter's log sigma is log(exp(log_std)) in float32, hence
    the relative 1e-6)."""
    import torch
    from stable_baselines3 import PPO

    from bppo.adapters import sb3_policy

    env = gym.make("Pendulum-v1")
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=0, device="cpu")
    with torch.no_grad():
        model.policy.log_std.fill_(0.3)
        model.policy.action_net.bias.fill_(1.95)  # means on either side of the 1.95 threshold
    adapted = sb3_policy(model)
    seen = []

    def recording(obs):
        seen.append(np.array(obs))
        return adapted.policy(obs)

    d = bppo.diagnose(bppo.adapters.AdaptedPolicy(recording, adapted.head), env, episodes=3, seed=4)
    assert d.head == "clip" and d.stochastic.lengths == [200, 200, 200] and d.states == 600
    # The stochastic episodes run first, one state per call.
    obs = np.concatenate(seen[: d.states])
    with torch.no_grad():
        dist = model.policy.get_distribution(torch.as_tensor(obs, dtype=torch.float32)).distribution
        mu = dist.mean.double().numpy().ravel()
        sigma = np.exp(np.broadcast_to(model.policy.log_std.double().numpy(), dist.mean.shape).ravel())

    def cells(lo_t, hi_t):
        tail = [_phi((lo_t - m) / s) + _phi((m - hi_t) / s) for m, s in zip(mu, sigma)]
        p11 = float(np.mean(tail))
        p10 = float(np.mean((mu <= lo_t) | (mu >= hi_t)))
        p01 = float(np.mean([_phi(lo_t / s) + _phi(-hi_t / s) for s in sigma]))
        return p11, p10, p01

    for (p11, p10, p01), got in ((cells(-1.95, 1.95), d.geometry.cells), (cells(-2.0, 2.0), d.geometry.atoms)):
        assert got.p11 == pytest.approx(p11, rel=1e-6, abs=1e-12)
        assert got.p10 == pytest.approx(p10, abs=1e-12)
        assert got.p01 == pytest.approx(p01, rel=1e-6, abs=1e-12)
        assert got.p00 == 0.0
    assert 0.0 < d.geometry.cells.p10 < 1.0


@pytest.mark.parametrize("batched", [False, True])
def test_ctrl_c_stops_a_running_evaluation(batched):
    # The episodes run on the evaluator's threads, where Python runs no signal handler; the
    # interrupt must still stop the evaluation at its next step, not after its last episode.
    import _thread
    import signal
    import threading

    steps = []

    class Counting(gym.Wrapper):
        def step(self, action):
            steps.append(1)
            return self.env.step(action)

    def make():
        return Counting(gym.make("bppo/BoundedReach-v0", max_steps=100_000))

    env = make if batched else make()
    episodes = 2
    full = 2 * episodes * 100_000  # both modes, every episode to its time limit
    # Python's own SIGINT handler, as in a fresh interpreter (a library imported by an earlier
    # test may have replaced it, and `interrupt_main` does nothing without it).
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.5, _thread.interrupt_main)
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            bppo.diagnose(_policy(16, 33), env, episodes=episodes, head="tanh")
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert 0 < len(steps) < full / 10, f"{len(steps)} of the evaluation's {full} steps ran before it stopped"
