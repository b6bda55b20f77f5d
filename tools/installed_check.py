"""The installed bppo, used the way a cluster user uses it: the wheel in a fresh venv, nothing else.

    python3 tools/installed_check.py --wheel dist/bppo-*.whl --constraint python/requirements.lock \
        --constraint python/requirements-ml.lock --checkout .

Creates a venv in a new temporary directory outside the checkout with the interpreter running this
script, installs ``WHEEL[all]`` under the project's locks (constraints) from PyPI, then runs every
command below with the checkout, its ``.venv`` and ``target/`` out of reach: the working directory
is a new empty one, ``PATH`` holds the venv and the system directories (no cargo), ``HOME`` and
``BPPO_MODEL_CACHE`` are new empty directories, no ``BPPO_*``/``CARGO*``/``VIRTUAL_ENV`` variable
is passed. Every command runs under ``strace -f`` (file opens and execs); any path inside the
checkout that one of them opened or executed, or tried to, is a failure. Exit status 0 when every
check passed, 1 otherwise (each failure named), 2 for bad arguments. The temporary directory is
removed at the end, also on failure, unless ``--keep`` is given.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

SB3_MODEL = """
import gymnasium as gym, bppo
from stable_baselines3 import PPO
env = gym.make("bppo/BoundedReach-v0")
PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu").learn(128).save("sb3-reach.zip")
"""

MAKE_ENVS = """
import gymnasium as gym
for name in ("bppo:bppo/DogStand-v0", "bppo:bppo/MyoLegWalk-v0", "bppo:bppo/BoundedReach-v0"):
    env = gym.make(name)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    print(name, env.observation_space.shape, env.action_space.shape, float(reward))
"""


class Check:
    def __init__(self, root: str, checkout: str, strace: str):
        self.root = root
        self.checkout = os.path.realpath(checkout)
        self.strace = strace
        self.venv = os.path.join(root, "venv")
        self.work = os.path.join(root, "work")
        self.failures: list[str] = []
        self.env = {
            "PATH": os.pathsep.join([os.path.join(self.venv, "bin"), "/usr/local/bin", "/usr/bin", "/bin"]),
            "HOME": os.path.join(root, "home"),
            "BPPO_MODEL_CACHE": os.path.join(root, "model-cache"),
            "MUJOCO_GL": "disable",
            "LANG": "C.UTF-8",
            "TMPDIR": os.path.join(root, "tmp"),
        }
        for d in (self.work, self.env["HOME"], self.env["TMPDIR"]):
            os.makedirs(d)

    def run(self, name: str, argv: list[str], timeout: float = 900) -> subprocess.CompletedProcess | None:
        trace = os.path.join(self.root, f"strace-{len(os.listdir(self.root))}.txt")
        cmd = [self.strace, "-f", "-qq", "-e", "trace=open,openat,openat2,execve,access,stat,newfstatat", "-o", trace]
        started = time.monotonic()
        proc = subprocess.run(
            cmd + argv, cwd=self.work, env=self.env, capture_output=True, text=True, timeout=timeout
        )
        wall = time.monotonic() - started
        touched = sorted(self.checkout_paths(trace))
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            self.failures.append(f"{name}: exit {proc.returncode}: {tail}")
            print(f"FAIL {name} ({wall:.1f} s): exit {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
            return None
        if touched:
            self.failures.append(f"{name}: touched the checkout: {', '.join(touched[:5])}")
            print(f"FAIL {name}: touched {len(touched)} paths of the checkout, e.g. {touched[:5]}")
            return None
        print(f"ok   {name} ({wall:.1f} s)")
        return proc

    def checkout_paths(self, trace: str) -> set[str]:
        """Paths inside the checkout that a traced call named (opened, executed or looked up)."""
        found = set()
        quoted = re.compile(r'"((?:[^"\\]|\\.)*)"')
        prefix = self.checkout.rstrip("/") + "/"
        with open(trace, errors="replace") as f:
            for line in f:
                for path in quoted.findall(line):
                    if path == self.checkout or path.startswith(prefix):
                        found.add(path)
        return found

    def expect(self, name: str, ok: bool, detail: str) -> None:
        if ok:
            print(f"ok   {name}")
        else:
            self.failures.append(f"{name}: {detail}")
            print(f"FAIL {name}: {detail}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--wheel", required=True)
    p.add_argument("--constraint", action="append", default=[], help="a lock file the install must follow")
    p.add_argument("--checkout", required=True, help="the checkout none of the commands may read")
    p.add_argument("--sdist", help="also build this sdist into a wheel in a fresh venv (Rust and Python only) and run it")
    p.add_argument("--keep", action="store_true", help="keep the temporary directory")
    args = p.parse_args()
    for path in [args.wheel, *args.constraint, *([args.sdist] if args.sdist else [])]:
        if not os.path.isfile(path):
            print(f"error: {path!r} is not a file", file=sys.stderr)
            return 2
    strace = shutil.which("strace")
    if strace is None:
        print("error: strace not found (apt-get install strace); it checks that nothing reads the checkout", file=sys.stderr)
        return 2
    root = tempfile.mkdtemp(prefix="bppo-installed-")
    if os.path.realpath(root).startswith(os.path.realpath(args.checkout).rstrip("/") + "/"):
        print(f"error: the temporary directory {root} is inside the checkout; set TMPDIR elsewhere", file=sys.stderr)
        return 2
    try:
        return check(root, args, strace)
    finally:
        if args.keep:
            print(f"kept {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)


def check(root: str, args, strace: str) -> int:
    wheel = os.path.join(root, os.path.basename(args.wheel))
    shutil.copy(args.wheel, wheel)
    constraints = []
    for i, c in enumerate(args.constraint):
        # pip reads constraints as plain requirement lines; copies keep the checkout out of the install.
        dst = os.path.join(root, f"constraints-{i}.txt")
        shutil.copy(c, dst)
        constraints += ["-c", dst]
    started = time.monotonic()
    subprocess.run([sys.executable, "-m", "venv", os.path.join(root, "venv")], check=True)
    pip = [os.path.join(root, "venv/bin/python"), "-m", "pip", "install", "--quiet", "--no-cache-dir"]
    subprocess.run([*pip, "--disable-pip-version-check", f"{wheel}[all]", *constraints], check=True, cwd=root)
    print(f"installed {os.path.basename(wheel)}[all] into a fresh venv in {time.monotonic() - started:.0f} s")
    c = Check(root, args.checkout, strace)

    version = c.run("bppo --version", ["bppo", "--version"])
    if version:
        c.expect("version", version.stdout.startswith("bppo "), repr(version.stdout))
    listed = c.run("bppo env list", ["bppo", "env", "list"])
    if listed:
        c.expect("env list names the tasks", "dog-stand" in listed.stdout and "myoleg-walk" in listed.stdout, listed.stdout)
    dog = ["--task", "dog-stand", "--preset", "cleanrl-dog", "--steps", "4096", "--out", "runs/dog", "--quiet"]
    if c.run("bppo train dog-stand 4096 steps", ["bppo", "train", *dog]):
        c.run("bppo eval", ["bppo", "eval", "runs/dog", "--episodes", "2", "--json", "eval.json"])
        if os.path.isfile(os.path.join(c.work, "eval.json")):
            with open(os.path.join(c.work, "eval.json")) as f:
                result = json.load(f)
            c.expect("eval.json is the canonical result", result.get("protocol") == "canonical-v1", str(result)[:200])
    myo = ["--task", "myoleg-walk", "--preset", "sb3-myoleg", "--steps", "24576", "--out", "runs/myo", "--quiet"]
    c.run("bppo train myoleg-walk one rollout", ["bppo", "train", *myo])
    made = c.run("python: gymnasium.make of the three tasks", ["python", "-c", MAKE_ENVS])
    if made:
        c.expect("three environments stepped", made.stdout.count("\n") == 3, made.stdout)
    if c.run("python: a small SB3 PPO model", ["python", "-c", SB3_MODEL]):
        diagnose = ["diagnose", "sb3-reach.zip", "--env", "bppo/BoundedReach-v0", "--episodes", "2", "--json", "d.json"]
        if c.run("bppo diagnose of the SB3 zip", ["bppo", *diagnose]):
            with open(os.path.join(c.work, "d.json")) as f:
                c.expect("diagnosis JSON", json.load(f).get("schema") == "bppo.diagnose/1", "schema")
    cleanrl = ["python", "-m", "bppo.cleanrl_ppo", "--env-id", "bppo/BoundedReach-v0", "--total-timesteps", "128",
               "--num-steps", "64", "--num-minibatches", "2", "--update-epochs", "1", "--entropy", "executed",
               "--ent-coef", "1e-3", "--log-dir", "cleanrl", "--exp-name", "reach", "--save-model", "true"]
    if c.run("python -m bppo.cleanrl_ppo, two rollouts", cleanrl):
        import glob

        models = glob.glob(os.path.join(c.work, "cleanrl", "*", "reach.cleanrl_model"))
        c.expect("a .cleanrl_model and TensorBoard events", len(models) == 1 and glob.glob(os.path.join(c.work, "cleanrl", "*", "events.out.tfevents.*")), str(models))
        if models:
            c.run("bppo diagnose of the .cleanrl_model", ["bppo", "diagnose", models[0], "--env", "bppo/BoundedReach-v0", "--episodes", "2"])
    if c.run("bppo study run quick --scale 0.01", ["bppo", "study", "run", "quick", "--scale", "0.01", "--dir", "study"], 1800):
        report = os.path.join(c.work, "study/report/index.html")
        c.expect("study report", os.path.isfile(report), f"{report} missing")
        jobs = os.path.join(c.work, "study/jobs")
        records = [n for n in os.listdir(jobs) if n.endswith(".done.json")] if os.path.isdir(jobs) else []
        c.expect("study jobs recorded done", len(records) >= 9, f"{len(records)} done records in {jobs}")
    if args.sdist:
        from_sdist(root, args.sdist, constraints, c)
    if c.failures:
        print(f"{len(c.failures)} installed-package checks failed:")
        for f in c.failures:
            print(f"  {f}")
        return 1
    print("every installed-package check passed")
    return 0


def from_sdist(root: str, sdist: str, constraints: list[str], c: Check) -> None:
    """The sdist built by pip in a fresh venv (its build requirements from PyPI, Rust from PATH),
    installed into another fresh venv, and run there as the wheel was."""
    sdist_copy = os.path.join(root, os.path.basename(sdist))
    shutil.copy(sdist, sdist_copy)
    build_venv = os.path.join(root, "sdist-build-venv")
    subprocess.run([sys.executable, "-m", "venv", build_venv], check=True)
    cargo = shutil.which("cargo")
    if cargo is None:
        c.failures.append("sdist: no cargo on PATH to build it with")
        return
    env = {
        "PATH": os.pathsep.join([os.path.join(build_venv, "bin"), os.path.dirname(cargo), "/usr/bin", "/bin"]),
        "HOME": os.environ.get("HOME", root),
        "TMPDIR": os.path.join(root, "tmp"),
    }
    started = time.monotonic()
    out = os.path.join(root, "sdist-wheel")
    build = subprocess.run(
        [os.path.join(build_venv, "bin/python"), "-m", "pip", "wheel", "--quiet", "--no-cache-dir", "--no-deps", "-w", out, sdist_copy],
        cwd=root, env=env, capture_output=True, text=True,
    )
    if build.returncode != 0:
        c.failures.append(f"sdist: pip wheel failed: {(build.stderr.strip().splitlines() or ['?'])[-1]}")
        print(build.stdout[-3000:], build.stderr[-3000:])
        return
    built = [os.path.join(out, n) for n in os.listdir(out) if n.endswith(".whl")]
    print(f"ok   sdist built into {os.path.basename(built[0])} in {time.monotonic() - started:.0f} s")
    venv = os.path.join(root, "sdist-venv")
    subprocess.run([sys.executable, "-m", "venv", venv], check=True)
    pip = [os.path.join(venv, "bin/python"), "-m", "pip", "install", "--quiet", "--no-cache-dir", "--disable-pip-version-check"]
    subprocess.run([*pip, f"{built[0]}[dog]", *constraints], check=True, cwd=root)
    c.env["PATH"] = c.env["PATH"].replace(c.venv, venv)
    args = ["--task", "dog-stand", "--preset", "cleanrl-dog", "--steps", "2048", "--out", "runs/from-sdist", "--quiet"]
    c.run("bppo train (the wheel built from the sdist)", ["bppo", "train", *args])


if __name__ == "__main__":
    sys.exit(main())
