"""PyTorch reference of bppo's PPO minibatch step: CleanRL's loss and the paper's H(a) estimator.

Usage: python tools/torch_reference.py [--cleanrl-script] IN.json OUT.json [IN2.json OUT2.json ...]

Reads networks, log sigma, settings and a list of minibatches written by
`crates/ppo/tests/torch_reference.rs`, and runs, in float64 with autograd, the update of CleanRL's
`ppo_continuous_action.py` for each minibatch in turn:

    logratio = log N(u; mu, sigma) - old_logp;  ratio = exp(logratio)
    A = (A - mean A) / (std A + 1e-8)                      (unbiased std, per minibatch)
    pg_loss = mean max(-A ratio, -A clamp(ratio, 1 - c, 1 + c))
    v_loss = scale * mean max((V - R)^2, (V_old + clamp(V - V_old, -c, c) - R)^2)   (or unclipped)
    loss = pg_loss - c_ent * mean H + vf_coef * v_loss
    loss.backward(); clip_grad_norm_(every parameter, max_grad_norm); Adam(lr, eps).step()

H is the latent Gaussian entropy (H(u)), nothing (no entropy), or the appendix's four-sample
antithetic estimator of H(a), written as in the paper:

    H_u = sum_i [log sigma_i + 0.5 log(2 pi e)]
    u_k = mu + sigma eps_k,  eps in {e_1, -e_1, e_2, -e_2}
    l(u) = log 4 - 2u - 2 softplus(-2u)   (y = tanh u on [-1, 1]),   log 2 - ... on [0, 1]
    H(a) = H_u + (1/K) sum_k sum_i l(u_k,i)

With `--cleanrl-script` the same steps run through bppo's own CleanRL-style script instead
(`bppo.cleanrl_ppo`: its `Agent`, its `ppo_loss`, its optimiser), the weights assigned to the
agent's layers.

Networks follow torch.nn.Linear's layout (weight [out, in], then bias), tanh or ReLU between
hidden layers and a linear output. Writes, per step, the loss terms, the pre-clip gradient of every
parameter and the global norm, and at the end the parameters after all steps.
"""

import json
import math
import sys

import torch

torch.set_default_dtype(torch.float64)


def layers(sizes, flat):
    out, k = [], 0
    for i, o in zip(sizes[:-1], sizes[1:]):
        w = torch.tensor(flat[k:k + o * i]).reshape(o, i).requires_grad_()
        k += o * i
        b = torch.tensor(flat[k:k + o]).requires_grad_()
        k += o
        out.append((w, b))
    assert k == len(flat), (k, len(flat))
    return out


def forward(net, x, act):
    for j, (w, b) in enumerate(net):
        x = x @ w.T + b
        if j + 1 < len(net):
            x = torch.tanh(x) if act == "tanh" else torch.relu(x)
    return x


def flat(net, attr):
    return [v for w, b in net for t in (w, b) for v in getattr(t, attr).reshape(-1).tolist()]


def main():
    args = sys.argv[1:]
    script = bool(args) and args[0] == "--cleanrl-script"
    if script:
        args = args[1:]
    if not args or len(args) % 2:
        sys.exit("usage: torch_reference.py [--cleanrl-script] IN.json OUT.json [IN2.json OUT2.json ...]")
    for i in range(0, len(args), 2):
        (run_script if script else run)(args[i], args[i + 1])


def run_script(in_path, out_path):
    from bppo import cleanrl_ppo

    inp = json.load(open(in_path))
    s = inp["settings"]
    # The script's value clip is CleanRL's: the policy clip coefficient, and half the squared error.
    assert s["vf_clip_coef"] == s["clip_coef"] and s["value_loss_scale"] == 0.5, s
    assert inp["activation"] == "tanh" and inp["actor_sizes"][1:-1] == [64, 64] == inp["critic_sizes"][1:-1]
    obs_dim, d = inp["actor_sizes"][0], inp["actor_sizes"][-1]
    agent = cleanrl_ppo.Agent(obs_dim, d).double()
    for net, key in ((agent.actor_mean, "actor"), (agent.critic, "critic")):
        lin = [m for m in net if isinstance(m, torch.nn.Linear)]
        values, k = inp[key], 0
        for layer in lin:
            for p in (layer.weight, layer.bias):
                p.data.copy_(torch.tensor(values[k:k + p.numel()]).reshape(p.shape))
                k += p.numel()
        assert k == len(values)
    agent.actor_logstd.data.copy_(torch.tensor(inp["log_std"]).reshape(1, d))
    args = cleanrl_ppo.Args(
        entropy=inp["entropy"], ent_coef=s["ent_coef"], clip_coef=s["clip_coef"], clip_vloss=s["clip_vloss"],
        norm_adv=s["norm_adv"], vf_coef=s["vf_coef"], max_grad_norm=s["max_grad_norm"],
    ).check()
    optimizer = torch.optim.Adam(agent.parameters(), lr=s["lr"], eps=s["adam_eps"])
    steps = []
    flat_of = lambda net, attr: [v for m in net if isinstance(m, torch.nn.Linear) for t in (m.weight, m.bias) for v in getattr(t, attr).reshape(-1).tolist()]
    for mb in inp["minibatches"]:
        n = mb["n"]
        batch = {
            "obs": torch.tensor(mb["obs"]).reshape(n, -1),
            "actions": torch.tensor(mb["samples"]).reshape(n, d),
            "logprobs": torch.tensor(mb["old_logp"]),
            "advantages": torch.tensor(mb["advantages"]),
            "returns": torch.tensor(mb["returns"]),
            "values": torch.tensor(mb["old_values"]),
        }
        noise = torch.tensor(mb["entropy_eps"]).reshape(n, -1, d) if inp["entropy"] == "executed" else None
        loss, parts = cleanrl_ppo.ppo_loss(agent, batch, args, inp["squash"], noise=noise)
        optimizer.zero_grad()
        loss.backward()
        grads = (flat_of(agent.actor_mean, "grad"), flat_of(agent.critic, "grad"), agent.actor_logstd.grad.reshape(-1).tolist())
        grad_norm = torch.nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm).item()
        steps.append({
            "loss": loss.item(),
            "pg_loss": parts["pg_loss"],
            "v_loss": parts["v_loss"],
            "entropy": parts["entropy"],
            "grad_norm": grad_norm,
            "grad_actor": grads[0],
            "grad_critic": grads[1],
            "grad_log_std": grads[2],
        })
        optimizer.step()
    json.dump({
        "steps": steps,
        "actor": flat_of(agent.actor_mean, "data"),
        "critic": flat_of(agent.critic, "data"),
        "log_std": agent.actor_logstd.data.reshape(-1).tolist(),
    }, open(out_path, "w"))


def run(in_path, out_path):
    inp = json.load(open(in_path))
    s = inp["settings"]
    actor = layers(inp["actor_sizes"], inp["actor"])
    critic = layers(inp["critic_sizes"], inp["critic"])
    log_std = torch.tensor(inp["log_std"]).requires_grad_()
    params = [t for net in (actor, critic) for pair in net for t in pair] + [log_std]
    opt = torch.optim.Adam(params, lr=s["lr"], eps=s["adam_eps"])
    offset = {"tanh11": math.log(4.0), "tanh01": math.log(2.0)}[inp["squash"]]
    d = len(inp["log_std"])
    steps = []
    for mb in inp["minibatches"]:
        n = mb["n"]
        obs = torch.tensor(mb["obs"]).reshape(n, -1)
        u = torch.tensor(mb["samples"]).reshape(n, d)
        mu = forward(actor, obs, inp["activation"])
        std = log_std.exp().expand_as(mu)
        logp = torch.distributions.Normal(mu, std).log_prob(u).sum(1)
        logratio = logp - torch.tensor(mb["old_logp"])
        ratio = logratio.exp()
        adv = torch.tensor(mb["advantages"])
        if s["norm_adv"]:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - s["clip_coef"], 1 + s["clip_coef"])).mean()
        v = forward(critic, obs, inp["activation"]).view(-1)
        ret = torch.tensor(mb["returns"])
        if s["clip_vloss"]:
            old_v = torch.tensor(mb["old_values"])
            v_clipped = old_v + torch.clamp(v - old_v, -s["vf_clip_coef"], s["vf_clip_coef"])
            v_loss = s["value_loss_scale"] * torch.max((v - ret) ** 2, (v_clipped - ret) ** 2).mean()
        else:
            v_loss = s["value_loss_scale"] * ((v - ret) ** 2).mean()
        h_u = (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum().expand(n)
        if inp["entropy"] == "executed":
            e = torch.tensor(mb["entropy_eps"]).reshape(n, -1, d)
            eps = torch.cat([e, -e], dim=1)  # the antithetic set; the order does not matter in the mean
            uk = mu.unsqueeze(1) + log_std.exp() * eps
            ell = offset - 2 * uk - 2 * torch.nn.functional.softplus(-2 * uk)
            entropy = h_u + ell.sum(2).mean(1)
        else:
            entropy = h_u
        loss = pg_loss + s["vf_coef"] * v_loss
        if inp["entropy"] != "none":
            loss = loss - s["ent_coef"] * entropy.mean()
        opt.zero_grad()
        loss.backward()
        grads = (flat(actor, "grad"), flat(critic, "grad"), log_std.grad.tolist())
        grad_norm = torch.nn.utils.clip_grad_norm_(params, s["max_grad_norm"]).item()
        steps.append({
            "loss": loss.item(),
            "pg_loss": pg_loss.item(),
            "v_loss": v_loss.item(),
            "entropy": entropy.mean().item(),
            "grad_norm": grad_norm,
            "grad_actor": grads[0],
            "grad_critic": grads[1],
            "grad_log_std": grads[2],
        })
        opt.step()
    json.dump({
        "steps": steps,
        "actor": flat(actor, "data"),
        "critic": flat(critic, "data"),
        "log_std": log_std.data.tolist(),
    }, open(out_path, "w"))


if __name__ == "__main__":
    main()
