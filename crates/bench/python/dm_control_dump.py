#!/usr/bin/env python3
"""Reference trajectories and reset samples from DeepMind Control dog-stand, for bppo's parity tests.

Runs the task the way the paper's external replication does: `gymnasium.make("dm_control/dog-stand-v0")`
(Shimmy's DmControlCompatibilityV0 over `dm_control.suite.load("dog", "stand")`) wrapped in
Gymnasium's `FlattenObservation`. Writes plain .npy files (float64) so the Rust side reads them with
ndarray-npy. Run with the project's venv: `.venv/bin/python crates/bench/python/dm_control_dump.py ...` (`bppo env bench` runs the copy embedded in the binary).

  trajectory --seed S --steps T --action-seed A --out DIR
      reset(seed=S), then T uniform(-1, 1) actions from numpy's default_rng(A). Writes
      init_qpos/init_qvel/init_act (state right after reset; also init_state.npz), actions [T,38], obs [T+1,223],
      reward [T], qpos [T+1,nq], qvel [T+1,nv], act [T+1,na], truncated [T], terminated [T],
      stand_height [2], body_weight [1], and meta.json (stand heights, body weight, sizes, versions).
  reset-samples --episodes N --out DIR
      reset(seed=s) for s in 0..N; writes reset_qpos [N,nq], reset_qvel [N,nv], reset_act [N,na].
  bench --steps T
      control steps per second of the Gymnasium env on random actions (prints JSON).
"""

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")

import numpy as np  # noqa: E402


def make_env():
    import gymnasium
    import shimmy
    from gymnasium.wrappers import FlattenObservation

    gymnasium.register_envs(shimmy)
    return FlattenObservation(gymnasium.make("dm_control/dog-stand-v0"))


def physics_of(env):
    return env.unwrapped._env.physics


def save(out, name, array):
    tmp = os.path.join(out, name + ".tmp.npy")
    np.save(tmp, np.ascontiguousarray(array))
    os.replace(tmp, os.path.join(out, name + ".npy"))


def state(physics):
    return (physics.data.qpos.copy(), physics.data.qvel.copy(), physics.data.act.copy())


def trajectory(args):
    import mujoco
    import importlib.metadata

    env = make_env()
    obs0, _ = env.reset(seed=args.seed)
    physics = physics_of(env)
    task = env.unwrapped._env.task
    rng = np.random.default_rng(args.action_seed)
    actions = rng.uniform(-1.0, 1.0, size=(args.steps, physics.model.nu))
    qpos0, qvel0, act0 = state(physics)
    obs, rew, qpos, qvel, act, trunc, term = [obs0], [], [qpos0], [qvel0], [act0], [], []
    for t in range(args.steps):
        o, r, te, tr, _ = env.step(actions[t])
        obs.append(o)
        rew.append(r)
        term.append(te)
        trunc.append(tr)
        q, v, a = state(physics)
        qpos.append(q)
        qvel.append(v)
        act.append(a)
        if te or tr:
            break
    os.makedirs(args.out, exist_ok=True)
    save(args.out, "init_qpos", qpos0)
    save(args.out, "init_qvel", qvel0)
    save(args.out, "init_act", act0)
    # The same state as one archive, the format of `bppo env replay --init`.
    np.savez(os.path.join(args.out, "init_state.tmp.npz"), qpos=qpos0, qvel=qvel0, act=act0)
    os.replace(os.path.join(args.out, "init_state.tmp.npz"), os.path.join(args.out, "init_state.npz"))
    save(args.out, "actions", actions[: len(rew)])
    save(args.out, "obs", np.asarray(obs, dtype=np.float64))
    save(args.out, "reward", np.asarray(rew, dtype=np.float64))
    save(args.out, "qpos", np.asarray(qpos))
    save(args.out, "qvel", np.asarray(qvel))
    save(args.out, "act", np.asarray(act))
    save(args.out, "terminated", np.asarray(term, dtype=np.float64))
    save(args.out, "truncated", np.asarray(trunc, dtype=np.float64))
    # Exact values as .npy (JSON float parsing is not guaranteed to round-trip).
    save(args.out, "stand_height", np.asarray(task._stand_height, dtype=np.float64))
    save(args.out, "body_weight", np.asarray([task._body_weight], dtype=np.float64))
    meta = {
        "seed": args.seed,
        "action_seed": args.action_seed,
        "steps": len(rew),
        "stand_height": [float(x) for x in task._stand_height],
        "body_weight": float(task._body_weight),
        "nq": int(physics.model.nq),
        "nv": int(physics.model.nv),
        "nu": int(physics.model.nu),
        "na": int(physics.model.na),
        "nbody": int(physics.model.nbody),
        "ngeom": int(physics.model.ngeom),
        "njnt": int(physics.model.njnt),
        "timestep": float(physics.model.opt.timestep),
        "control_timestep": float(env.unwrapped._env.control_timestep()),
        "obs_keys": list(env.unwrapped.observation_space.spaces.keys()),
        "obs_dtype": str(env.observation_space.dtype),
        "mujoco": mujoco.__version__,
        "dm_control": importlib.metadata.version("dm_control"),
    }
    with open(os.path.join(args.out, "meta.json.tmp"), "w") as f:
        json.dump(meta, f, indent=1)
    os.replace(os.path.join(args.out, "meta.json.tmp"), os.path.join(args.out, "meta.json"))


def reset_samples(args):
    env = make_env()
    physics = physics_of(env)
    qpos, qvel, act = [], [], []
    for s in range(args.episodes):
        env.reset(seed=s)
        q, v, a = state(physics)
        qpos.append(q)
        qvel.append(v)
        act.append(a)
    os.makedirs(args.out, exist_ok=True)
    save(args.out, "reset_qpos", np.asarray(qpos))
    save(args.out, "reset_qvel", np.asarray(qvel))
    save(args.out, "reset_act", np.asarray(act))


def bench(args):
    env = make_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, size=(args.steps, 38))
    done_resets = 0
    start, cpu_start = time.perf_counter(), time.process_time()
    for t in range(args.steps):
        _, _, te, tr, _ = env.step(actions[t])
        if te or tr:
            env.reset(seed=t)
            done_resets += 1
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    print(json.dumps({"steps": args.steps, "seconds": elapsed, "cpu_seconds": cpu,
                      "steps_per_s": args.steps / elapsed, "resets": done_resets}))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("trajectory")
    t.add_argument("--seed", type=int, required=True)
    t.add_argument("--steps", type=int, required=True)
    t.add_argument("--action-seed", type=int, required=True)
    t.add_argument("--out", required=True)
    r = sub.add_parser("reset-samples")
    r.add_argument("--episodes", type=int, required=True)
    r.add_argument("--out", required=True)
    b = sub.add_parser("bench")
    b.add_argument("--steps", type=int, default=3000)
    args = p.parse_args()
    {"trajectory": trajectory, "reset-samples": reset_samples, "bench": bench}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
