"""The package's diagnostics equal the CLI's JSON for the same input, bit for bit."""

import numpy as np
import pytest

import bppo
from conftest import run_json


def _batch(seed, n=200, d=5, state_dependent=False):
    rng = np.random.default_rng(seed)
    mu = rng.normal(scale=2.0, size=(n, d))
    ls = rng.normal(loc=-1.0, scale=0.5, size=(n, d) if state_dependent else (d,))
    return mu, ls


@pytest.mark.parametrize(
    "map_, margins, absolute, state_dependent",
    [
        ("tanh11", [0.01, 0.025, 0.05, 0.1], None, False),
        ("tanh01", [0.05], None, True),
        ("clip11", [0.05, 0.1], None, False),
        ("clip01", None, 0.03, True),
    ],
)
def test_four_cells_equal_the_cli(tmp_path, bppo_bin, map_, margins, absolute, state_dependent):
    mu, ls = _batch(1, state_dependent=state_dependent)
    np.save(tmp_path / "mu.npy", mu)
    np.save(tmp_path / "ls.npy", ls)
    args = ["geometry", "--mu", tmp_path / "mu.npy", "--log-std", tmp_path / "ls.npy", "--map", map_, "--json"]
    if absolute is not None:
        args += ["--absolute-margin", absolute]
    else:
        args += ["--margin", ",".join(str(m) for m in margins)]
    cli = run_json(bppo_bin, *args)
    py = bppo.four_cells(mu, ls, map=map_, margins=margins, absolute_margin=absolute)
    assert py.raw == cli
    assert (py.atoms is not None) == map_.startswith("clip")
    assert py.margins[0].cells.p11 == cli["margins"][0]["p11"]


def test_plain_cells_are_the_papers_five_percent_margin():
    rng = np.random.default_rng(2)
    mu, ls = rng.normal(0, 2, (50, 3)), np.full(3, -0.5)
    sweep = bppo.four_cells(mu, ls, map="tanh11", margins=[0.01, 0.025, 0.05, 0.1])
    five = bppo.four_cells(mu, ls, map="tanh11", margins=[0.05])
    assert sweep.cells == five.cells == sweep.at(0.05)
    assert sweep.at(0.01) == sweep.margins[0].cells
    with pytest.raises(ValueError, match="no 5% row"):
        bppo.four_cells(mu, ls, map="tanh11", margins=[0.01, 0.1]).cells
    with pytest.raises(ValueError, match="margin: got 0.2"):
        sweep.at(0.2)


def test_fortran_order_and_float32_give_the_c_order_float64_result():
    mu, ls = _batch(2, state_dependent=True)
    ref = bppo.four_cells(mu, ls, margins=[0.05]).raw
    assert bppo.four_cells(np.asfortranarray(mu), np.asfortranarray(ls), margins=[0.05]).raw == ref
    mu32 = mu.astype(np.float32)
    assert bppo.four_cells(mu32, ls).raw == bppo.four_cells(mu32.astype(np.float64), ls).raw


@pytest.mark.parametrize("samples, state_dependent", [(4, False), (1, True), (8, True)])
def test_entropy_equals_the_cli(tmp_path, bppo_bin, samples, state_dependent):
    mu, ls = _batch(3, n=50, d=3, state_dependent=state_dependent)
    np.save(tmp_path / "mu.npy", mu)
    np.save(tmp_path / "ls.npy", ls)
    cli = run_json(
        bppo_bin, "entropy", "--mu", tmp_path / "mu.npy", "--log-std", tmp_path / "ls.npy", "--map", "tanh11",
        "--samples", samples, "--seed", 7, "--json",
    )
    py = bppo.entropy(mu, ls, map="tanh11", samples=samples, seed=7)
    assert py.raw == cli
    np.testing.assert_array_equal(py.grad_mu_estimate, np.asarray(cli["grad_mu_estimate"]))
    # H(u) is the closed form sum_i log sigma_i + log(2 pi e)/2, averaged over states.
    expect = np.mean(np.sum(np.broadcast_to(ls, mu.shape), axis=1)) + 3 * 0.5 * np.log(2 * np.pi * np.e)
    assert py.latent_entropy == pytest.approx(expect, rel=1e-12)


def test_matched_lambdas_are_the_papers():
    lam = bppo.matched_lambdas(1e-3)
    assert lam["tanh2"] == pytest.approx(0.0105263158, abs=1e-10)
    assert lam["l2"] == pytest.approx(0.0012226438, abs=1e-10)


def test_temporal_metrics_count_flips_and_dwells():
    # One component: near the upper bound for 2 steps, a flip to the lower bound, then inside.
    y = np.array([[0.95], [0.97], [-0.99], [0.0]])
    t = bppo.temporal_metrics(y, control_period_s=0.02)
    assert t.flips == 1 and t.transitions == 3 and t.dwell_runs == 1
    assert t.flip_rate_hz == pytest.approx(1 / (3 * 0.02))
    assert t.mean_dwell_s == pytest.approx(3 * 0.02)
    assert t.mean_abs_first_difference == pytest.approx((0.02 + 1.96 + 0.99) / 3)


@pytest.mark.parametrize(
    "call, named",
    [
        (lambda mu, ls: bppo.four_cells(mu.astype(np.int64), ls), "mu"),
        (lambda mu, ls: bppo.four_cells(mu, ls.astype(np.int32)), "log_std"),
        (lambda mu, ls: bppo.four_cells(mu[0], ls), "mu"),
        (lambda mu, ls: bppo.four_cells(mu, ls[:-1]), "log_std"),
        (lambda mu, ls: bppo.four_cells(np.where(mu > 3, np.nan, mu), ls), "mu"),
        (lambda mu, ls: bppo.four_cells(mu, ls, margins=[0.5]), "margin"),
        (lambda mu, ls: bppo.four_cells(mu, ls, margins=[0.0]), "margin"),
        (lambda mu, ls: bppo.four_cells(mu, ls, map="tanh22"), "map"),
        (lambda mu, ls: bppo.four_cells(mu, ls, map="clip11", margins=[0.05], absolute_margin=0.1), "absolute_margin"),
        (lambda mu, ls: bppo.entropy(mu, ls, samples=3), "samples"),
        (lambda mu, ls: bppo.entropy(mu, ls, map="clip11"), "map"),
        (lambda mu, ls: bppo.matched_lambdas(1e-3, margin=0.7), "margin"),
        (lambda mu, ls: bppo.temporal_metrics(np.zeros((3, 2)), control_period_s=0.0), "control_period_s"),
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(call, named):
    mu, ls = _batch(4)
    with pytest.raises(ValueError, match=named):
        call(mu, ls)


def test_four_cells_on_a_box_that_differs_per_dimension_against_the_normal_cdf():
    import math

    rng = np.random.default_rng(3)
    low, high = np.array([-2.0, 0.0, -0.5]), np.array([2.0, 1.0, 3.5])
    n, d, m = 50, 3, 0.05
    mu = low + (high - low) * rng.uniform(-0.2, 1.2, size=(n, d))
    log_std = np.array([-1.0, -2.0, 0.3])
    cells = bppo.four_cells(mu, log_std, map="clip11", box=(low, high)).cells
    phi = lambda x: 0.5 * math.erfc(-x / math.sqrt(2))  # noqa: E731
    p11 = p10 = p01 = 0.0
    for s in range(n):
        for i in range(d):
            a, b = low[i] + m * (high[i] - low[i]), high[i] - m * (high[i] - low[i])
            sd = math.exp(log_std[i])
            near = lambda c: phi((a - c) / sd) + 1 - phi((b - c) / sd)  # noqa: E731
            p11 += near(mu[s, i])
            p10 += not (a <= mu[s, i] <= b)
            p01 += near(0.5 * (low[i] + high[i]))
    k = n * d
    assert cells.p11 == pytest.approx(p11 / k, abs=1e-10)
    assert cells.p10 == pytest.approx(p10 / k, abs=1e-12)
    assert cells.p01 == pytest.approx(p01 / k, abs=1e-10)
    with pytest.raises(ValueError, match="tanh map"):
        bppo.four_cells(mu, log_std, map="tanh11", box=(low, high))
    with pytest.raises(ValueError, match="absolute_margin"):
        bppo.four_cells(mu, log_std, map="clip11", box=(low, high), absolute_margin=0.1)
    with pytest.raises(ValueError, match="low < high"):
        bppo.four_cells(mu, log_std, map="clip11", box=(high, low))
