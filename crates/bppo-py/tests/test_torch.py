"""bppo.torch against bppo's Rust estimator, the quadrature H(a), autograd's gradcheck and the
closed forms of the penalties."""

import math

import numpy as np
import pytest
import torch

import bppo
import bppo.torch as bt


def _inputs(rng, n, d, shared):
    mu = rng.normal(0.0, 2.5, (n, d))
    mu[0, 0] = 30.0  # far in the saturated tail: the stable log sech^2 must stay finite
    log_std = rng.normal(-0.3, 0.6, (d,) if shared else (n, d))
    noise = rng.standard_normal((n, 3, d))
    return mu, log_std, noise


@pytest.mark.parametrize("map", ["tanh11", "tanh01"])
@pytest.mark.parametrize("shared", [True, False])
def test_values_and_gradients_equal_the_rust_estimator_on_the_same_noise(map, shared):
    rng = np.random.default_rng(1)
    mu, log_std, noise = _inputs(rng, 7, 5, shared)
    values, grad_mu, grad_ls = bppo.executed_entropy_estimate(mu, log_std, noise, map)
    mu_t = torch.tensor(mu, requires_grad=True)
    ls_t = torch.tensor(log_std, requires_grad=True)
    h = bt.executed_entropy(mu_t, ls_t, map=map, noise=torch.tensor(noise))
    np.testing.assert_allclose(h.detach().numpy(), values, rtol=0, atol=1e-12)
    h.sum().backward()
    np.testing.assert_allclose(mu_t.grad.numpy(), grad_mu, rtol=0, atol=1e-12)
    # A shared log sigma collects every state's gradient.
    expected_ls = grad_ls.sum(0) if shared else grad_ls
    np.testing.assert_allclose(ls_t.grad.numpy(), expected_ls, rtol=0, atol=1e-11)


def test_the_estimator_is_unbiased_for_the_quadrature_executed_entropy():
    mu = np.array([[0.8, -1.7, 2.6]])
    log_std = np.array([-0.4, 0.3, 0.1])
    reference = bppo.entropy(mu, log_std, map="tanh11").executed_entropy_quadrature
    g = torch.Generator().manual_seed(5)
    draws = bt.executed_entropy(
        torch.tensor(mu).expand(40000, 3), torch.tensor(log_std), samples=4, generator=g
    ).numpy()
    se = draws.std(ddof=1) / math.sqrt(draws.size)
    assert abs(draws.mean() - reference) < 4 * se, (draws.mean(), reference, se)
    # And the latent entropy is the closed form.
    assert bt.latent_entropy(torch.tensor(log_std)).item() == pytest.approx(
        bppo.entropy(mu, log_std, map="tanh11").latent_entropy, abs=1e-12
    )


def test_gradcheck_passes_for_both_maps_and_any_batch_shape():
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(2, 3, 4, dtype=torch.float64, generator=g, requires_grad=True)
    log_std = (0.3 * torch.randn(4, dtype=torch.float64, generator=g)).requires_grad_()
    noise = torch.randn(2, 3, 2, 4, dtype=torch.float64, generator=g)
    for map in ("tanh11", "tanh01"):
        assert torch.autograd.gradcheck(lambda m, s: bt.executed_entropy(m, s, map=map, noise=noise), (mu, log_std))
    assert bt.executed_entropy(mu, log_std, noise=noise).shape == (2, 3)


def test_float32_gives_the_float64_values_to_single_precision():
    g = torch.Generator().manual_seed(3)
    mu = torch.randn(64, 6, generator=g, dtype=torch.float64) * 2
    log_std = torch.randn(6, generator=g, dtype=torch.float64) * 0.3
    noise = torch.randn(64, 2, 6, generator=g, dtype=torch.float64)
    h64 = bt.executed_entropy(mu, log_std, noise=noise)
    h32 = bt.executed_entropy(mu.float(), log_std.float(), noise=noise.float())
    assert h32.dtype == torch.float32
    np.testing.assert_allclose(h32.numpy(), h64.numpy(), rtol=0, atol=1e-4)


def test_penalties_and_their_gradients_are_the_closed_forms_and_lambdas_are_bppos():
    mu = torch.tensor([[0.3, -2.0, 4.0], [1.0, 0.0, -0.5]], dtype=torch.float64, requires_grad=True)
    lam = 0.02
    for kind, f, df in [
        ("tanh2", lambda m: np.tanh(m) ** 2, lambda m: 2 * np.tanh(m) * (1 - np.tanh(m) ** 2)),
        ("l2", lambda m: m**2, lambda m: 2 * m),
    ]:
        mu.grad = None
        p = bt.mean_penalty(mu, kind, lam)
        m = mu.detach().numpy()
        np.testing.assert_allclose(p.detach().numpy(), 0.5 * lam * f(m).sum(-1), rtol=1e-14)
        p.sum().backward()
        np.testing.assert_allclose(mu.grad.numpy(), 0.5 * lam * df(m), rtol=1e-12, atol=1e-18)
    assert bt.matched_lambda("tanh2", 1e-3) == pytest.approx(0.0105263158, rel=1e-8)
    assert bt.matched_lambda("l2", 1e-3) == pytest.approx(0.0012226438, rel=1e-7)


def test_bad_input_raises_value_error_naming_it():
    with pytest.raises(ValueError, match="map: got 'tanh'"):
        bt.executed_entropy(torch.zeros(2, 3), torch.zeros(3), map="tanh")
    with pytest.raises(ValueError, match="samples: got 3"):
        bt.executed_entropy(torch.zeros(2, 3), torch.zeros(3), samples=3)
    with pytest.raises(ValueError, match="noise: shape"):
        bt.executed_entropy(torch.zeros(2, 3), torch.zeros(3), noise=torch.zeros(2, 3))
    with pytest.raises(ValueError, match="kind: got 'l1'"):
        bt.mean_penalty(torch.zeros(3), "l1", 0.1)
    with pytest.raises(ValueError, match="noise: shape"):
        bppo.executed_entropy_estimate(np.zeros((2, 3)), np.zeros(3), np.zeros((2, 3)), "tanh11")
