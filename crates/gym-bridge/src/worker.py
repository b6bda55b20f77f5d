# bppo's Gymnasium worker: one environment per process, driven by the Rust side over stdin/stdout.
#
# argv: ENV_ID KWARGS_JSON. Startup: one JSON line, {"ok": true, spec...} or {"ok": false, "error"}.
# Then binary little-endian commands: b"R" + u64 seed -> status; b"S" + f64[action_dim] -> status;
# b"Q" quits. Status 0 is followed by f64[obs_dim] (reset) or f64[obs_dim] f64 reward u8 terminated
# u8 truncated (step); status 1 by u32 length + UTF-8 "ExceptionType: message".
# Anything the environment prints goes to stderr: file descriptor 1 is moved to 2 at startup.
import json
import os
import struct
import sys


def main():
    out = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    inp = sys.stdin.buffer
    env_id, kwargs = sys.argv[1], json.loads(sys.argv[2])

    def fail(e):
        msg = f"{type(e).__name__}: {e}".replace("\n", " ").encode()
        out.write(b"\x01" + struct.pack("<I", len(msg)) + msg)

    try:
        os.environ.setdefault("MUJOCO_GL", "disable")
        import gymnasium as gym
        import numpy as np

        try:
            import shimmy

            gym.register_envs(shimmy)
        except ImportError:
            pass
        env = gym.make(env_id, **kwargs)
        if isinstance(env.observation_space, gym.spaces.Dict):
            env = gym.wrappers.FlattenObservation(env)
        if not isinstance(env.action_space, gym.spaces.Box) or len(env.action_space.shape) != 1:
            raise TypeError(f"action space {env.action_space}: expected a 1-D Box")
        if not isinstance(env.observation_space, gym.spaces.Box) or len(env.observation_space.shape) != 1:
            raise TypeError(f"observation space {env.observation_space}: expected a flat Box (or a Dict of Boxes)")
        dt = getattr(env.unwrapped, "dt", None)
        if dt is None:
            fps = env.metadata.get("render_fps")
            dt = 1.0 / fps if fps else 1.0
        spec = {
            "ok": True,
            "obs_dim": int(env.observation_space.shape[0]),
            "action_dim": int(env.action_space.shape[0]),
            # As text: JSON has no infinities, and infinite bounds must reach the head's check.
            "low": [repr(float(x)) for x in env.action_space.low],
            "high": [repr(float(x)) for x in env.action_space.high],
            "dt": float(dt),
            "max_episode_steps": env.spec.max_episode_steps if env.spec is not None else None,
            "action_dtype": str(env.action_space.dtype),
        }
    except Exception as e:  # noqa: BLE001  (reported to the Rust side, which ends the run)
        out.write((json.dumps({"ok": False, "error": f"{type(e).__name__}: {e}".replace(chr(10), " ")}) + "\n").encode())
        return
    out.write((json.dumps(spec) + "\n").encode())
    obs_dim, action_dim = spec["obs_dim"], spec["action_dim"]
    dtype = env.action_space.dtype

    def read(n):
        b = inp.read(n)
        if len(b) != n:
            raise EOFError
        return b

    while True:
        try:
            op = read(1)
        except EOFError:
            return
        try:
            if op == b"R":
                (seed,) = struct.unpack("<Q", read(8))
                obs, _ = env.reset(seed=seed)
                out.write(b"\x00" + np.asarray(obs, dtype="<f8").reshape(obs_dim).tobytes())
            elif op == b"S":
                action = np.frombuffer(read(8 * action_dim), dtype="<f8").astype(dtype)
                obs, reward, terminated, truncated, _ = env.step(action)
                out.write(
                    b"\x00"
                    + np.asarray(obs, dtype="<f8").reshape(obs_dim).tobytes()
                    + struct.pack("<dBB", float(reward), bool(terminated), bool(truncated))
                )
            elif op == b"Q":
                return
            else:
                raise ValueError(f"unknown command {op!r}")
        except EOFError:
            return
        except Exception as e:  # noqa: BLE001
            fail(e)


if __name__ == "__main__":
    main()
