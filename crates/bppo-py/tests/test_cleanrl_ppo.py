"""``python -m bppo.cleanrl_ppo``: the CleanRL-style script with the paper's options, run for real.

Its loss against bppo's Rust minibatch step in float64 is checked by
``crates/ppo/tests/torch_reference.rs`` (the ``--cleanrl-script`` reference)."""

import subprocess
import sys

import pytest
import torch

from bppo import cleanrl_ppo


def _scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.mark.parametrize("entropy", ["executed", "latent"])
def test_two_rollouts_on_dog_stand_log_tensorboard_events_and_save_the_model(tmp_path, entropy):
    run_dir = cleanrl_ppo.main(
        [
            "--env-id", "bppo/DogStand-v0", "--total-timesteps", "256", "--num-steps", "128",
            "--num-minibatches", "4", "--update-epochs", "2", "--entropy", entropy, "--ent-coef", "1e-3",
            "--log-dir", str(tmp_path), "--save-model", "true",
        ]
    )
    scalars = _scalars(run_dir)
    for tag in ("losses/policy_loss", "losses/value_loss", "losses/entropy", "losses/regulariser", "charts/SPS"):
        assert len(scalars[tag]) == 2, (tag, scalars.get(tag))
    # H(a) of a tanh policy is below its H(u); for "latent" the entropy logged is H(u) itself.
    h, h_u = scalars["losses/entropy"], scalars["losses/latent_entropy"]
    if entropy == "executed":
        assert all(a < u for a, u in zip(h, h_u)), (h, h_u)
    else:
        assert h == h_u
    # The trainer's per-iteration geometry, under the names bppo.sb3.GeometryCallback uses.
    import math

    import bppo

    for name in bppo.GEOMETRY_SCALARS:
        values = scalars[f"policy/{name}"]
        assert len(values) == 2 and all(math.isfinite(v) for v in values), (name, values)
    assert all(r == pytest.approx(-1e-3 * e) for r, e in zip(scalars["losses/regulariser"], h))
    state = torch.load(run_dir / "cleanrl_ppo.cleanrl_model")
    assert state["actor_logstd"].shape == (1, 38) and state["actor_mean.4.weight"].shape == (38, 64)


def test_the_clip_map_logs_its_geometry_on_the_envs_box(tmp_path):
    import bppo

    run_dir = cleanrl_ppo.main(
        [
            "--env-id", "Pendulum-v1", "--total-timesteps", "128", "--num-steps", "128", "--num-minibatches", "2",
            "--update-epochs", "1", "--action-map", "clip", "--log-dir", str(tmp_path),
        ]
    )
    scalars = _scalars(run_dir)
    assert all(len(scalars[f"policy/{name}"]) == 1 for name in bppo.GEOMETRY_SCALARS)
    # CleanRL's initial policy: means near 0 on [-2, 2], sigma 1; nothing sits beyond |mu| >= 1.95.
    assert scalars["policy/p10"] == [0.0] and 0.0 < scalars["policy/realized_near_boundary"][0] < 0.5


def test_a_mean_penalty_run_logs_its_penalty(tmp_path):
    run_dir = cleanrl_ppo.main(
        [
            "--env-id", "bppo/DogStand-v0", "--total-timesteps", "128", "--num-steps", "128",
            "--num-minibatches", "2", "--update-epochs", "1", "--entropy", "none", "--mean-penalty", "tanh2",
            "--ent-coef", "1e-3", "--log-dir", str(tmp_path),
        ]
    )
    reg = _scalars(run_dir)["losses/regulariser"]
    assert len(reg) == 1 and reg[0] > 0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--entropy", "entropic"], "entropy: got 'entropic'"),
        (["--mean-penalty", "l1", "--entropy", "none"], "mean_penalty: got 'l1'"),
        (["--mean-penalty", "tanh2"], "no bppo condition has both"),
        (["--mean-penalty", "tanh2", "--entropy", "none", "--ent-coef", "0"], "ent_coef = 0 has no matched lambda"),
        (["--action-map", "clip", "--entropy", "executed"], "not invertible"),
        (["--ent-samples", "3"], "ent_samples: got 3"),
        (["--num-minibatches", "3"], "divisor of num_envs x num_steps = 2048"),
    ],
)
def test_bad_arguments_are_one_line_errors_with_exit_2(argv, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(")):
        cleanrl_ppo.parse_args(argv)
    run = subprocess.run([sys.executable, "-m", "bppo.cleanrl_ppo", *argv], capture_output=True, text=True)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().count("\n") == 0 and needle in run.stderr, run.stderr


def test_flags_are_cleanrls():
    a = cleanrl_ppo.parse_args([])
    assert (a.cuda, a.save_model, a.track, a.torch_deterministic) == (True, False, False, True)
    a = cleanrl_ppo.parse_args(["--no-cuda", "--save-model", "--no-anneal-lr"])
    assert (a.cuda, a.save_model, a.anneal_lr) == (False, True, False)
    assert cleanrl_ppo.parse_args(["--save-model", "true", "--cuda", "false"]).save_model is True


def test_track_without_wandb_is_refused_in_one_line(tmp_path):
    import importlib.util

    assert importlib.util.find_spec("wandb") is None, "this test checks the message of an environment without wandb"
    argv = ["--env-id", "bppo/BoundedReach-v0", "--total-timesteps", "64", "--num-steps", "64", "--num-minibatches",
            "2", "--track", "--log-dir", str(tmp_path)]
    run = subprocess.run([sys.executable, "-m", "bppo.cleanrl_ppo", *argv], capture_output=True, text=True)
    assert run.returncode == 2 and run.stderr.strip() == (
        "error: --track: wandb is not installed (pip install wandb), or leave --track out"), run.stderr


def test_bppo_diagnose_reads_a_saved_cleanrl_model_with_its_sidecar(tmp_path, bppo_bin):
    run_dir = cleanrl_ppo.main(
        [
            "--env-id", "bppo/DogStand-v0", "--total-timesteps", "128", "--num-steps", "128",
            "--num-minibatches", "2", "--update-epochs", "1", "--log-dir", str(tmp_path), "--save-model", "true",
        ]
    )
    model = run_dir / "cleanrl_ppo.cleanrl_model"
    out = tmp_path / "diag.json"
    run = subprocess.run(
        [bppo_bin, "diagnose", str(model), "--env", "bppo/DogStand-v0", "--episodes", "1", "--max-steps", "20",
         "--json", str(out)],
        capture_output=True, text=True,
    )
    assert run.returncode == 0, run.stderr
    import json

    result = json.loads(out.read_text())
    assert result["head"] == "tanh" and result["n_states"] == 20 and result["schema"] == "bppo.diagnose/2"
    # A file that is no state dict is refused in one line.
    bad = tmp_path / "bad.cleanrl_model"
    bad.write_bytes(b"not a model")
    run = subprocess.run([bppo_bin, "diagnose", str(bad), "--env", "bppo/DogStand-v0"], capture_output=True, text=True)
    assert run.returncode == 2 and "not a readable torch state dict" in run.stderr, run.stderr
