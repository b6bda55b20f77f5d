"""The native tasks as Gymnasium environments: the checker, the Rust task's numbers, dm_control's."""

import subprocess

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import bppo  # noqa: F401  (registers the ids)


@pytest.mark.parametrize(
    "env_id, kwargs",
    [("bppo/DogStand-v0", {}), ("bppo/BoundedReach-v0", {"action_dim": 4}), ("bppo/MyoLegWalk-v0", {"actuation": "motor"})],
)
def test_env_checker_passes(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)


def test_module_colon_id_form_imports_bppo_itself():
    code = "import gymnasium as g; e = g.make('bppo:bppo/DogStand-v0'); print(e.reset(seed=1)[0].shape)"
    out = subprocess.run([__import__("sys").executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "(223,)"


def test_same_observations_and_rewards_as_the_rust_task(tmp_path, bppo_bin):
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, size=(120, 38))
    np.save(tmp_path / "a.npy", actions)
    subprocess.run(
        [str(bppo_bin), "env", "replay", "--task", "dog-stand", "--seed", "11", "--actions", str(tmp_path / "a.npy"),
         "--out", str(tmp_path / "replay")],
        check=True, capture_output=True,
    )
    obs_rust = np.load(tmp_path / "replay" / "obs.npy")
    rew_rust = np.load(tmp_path / "replay" / "reward.npy")
    env = gym.make("bppo/DogStand-v0")
    obs, _ = env.reset(seed=11)
    got_obs, got_rew = [obs], []
    for a in actions[: len(rew_rust)]:
        obs, r, term, trunc, _ = env.step(a)
        got_obs.append(obs)
        got_rew.append(r)
        if term or trunc:
            break
    np.testing.assert_array_equal(np.stack(got_obs), obs_rust)
    np.testing.assert_array_equal(np.asarray(got_rew), rew_rust)


def test_dog_stand_equals_dm_control_through_shimmy_from_the_same_state():
    import shimmy
    from gymnasium.wrappers import FlattenObservation

    gym.register_envs(shimmy)
    ref = FlattenObservation(gym.make("dm_control/dog-stand-v0"))
    obs_ref, _ = ref.reset(seed=3)
    physics = ref.unwrapped._env.physics
    ours = gym.make("bppo/DogStand-v0").unwrapped
    obs = ours.reset_to_state(physics.data.qpos.copy(), physics.data.qvel.copy(), physics.data.act.copy())
    np.testing.assert_allclose(obs, obs_ref, rtol=0, atol=1e-9)
    rng = np.random.default_rng(9)
    for t in range(200):
        a = rng.uniform(-1, 1, size=38)
        obs_ref, r_ref, term_ref, trunc_ref, _ = ref.step(a)
        obs, r, term, trunc, _ = ours.step(a)
        np.testing.assert_allclose(obs, obs_ref, rtol=0, atol=1e-9, err_msg=f"step {t}")
        assert r == pytest.approx(r_ref, abs=1e-9)
        assert (term, trunc) == (term_ref, trunc_ref)


def test_vector_env_equals_single_envs_with_next_step_autoreset():
    n, steps = 3, 40
    venv = gym.make_vec("bppo/BoundedReach-v0", num_envs=n, vectorization_mode="vector_entry_point", max_steps=15)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    singles = [gym.make("bppo/BoundedReach-v0", max_steps=15) for _ in range(n)]
    obs_v, _ = venv.reset(seed=100)
    obs_s = [e.reset(seed=100 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs_v, np.stack(obs_s))
    next_seed = [101 + i for i in range(n)]
    done = [False] * n
    rng = np.random.default_rng(0)
    for _ in range(steps):
        a = rng.uniform(-1, 1, size=(n, 16)).astype(np.float32)
        obs_v, rew_v, term_v, trunc_v, _ = venv.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                o, r, te, tr = e.reset(seed=next_seed[i])[0], 0.0, False, False
                next_seed[i] += 1
            else:
                o, r, te, tr, _ = e.step(a[i])
            done[i] = te or tr
            np.testing.assert_array_equal(obs_v[i], o)
            assert (rew_v[i], term_v[i], trunc_v[i]) == (r, te, tr)
    assert sum(next_seed) > sum(101 + i for i in range(n)), "no episode ended; the test did not exercise autoreset"


def test_bad_actions_and_options_raise_value_error():
    env = gym.make("bppo/DogStand-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.full(38, 2.0))
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(37))
    with pytest.raises(ValueError, match="rate"):
        gym.make("bppo/BoundedReach-v0", rate=3.0)
