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
    assert all(r == pytest.approx(-1e-3 * e) for r, e in zip(scalars["losses/regulariser"], h))
    state = torch.load(run_dir / "cleanrl_ppo.cleanrl_model")
    assert state["actor_logstd"].shape == (1, 38) and state["actor_mean.4.weight"].shape == (38, 64)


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
        (["--mean-penalty", "tanh2"], "have no entropy term"),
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
    assert result["head"] == "tanh" and result["states"] == 20
    # A file that is no state dict is refused in one line.
    bad = tmp_path / "bad.cleanrl_model"
    bad.write_bytes(b"not a model")
    run = subprocess.run([bppo_bin, "diagnose", str(bad), "--env", "bppo/DogStand-v0"], capture_output=True, text=True)
    assert run.returncode == 2 and "not a readable torch state dict" in run.stderr, run.stderr
