"""The installed bppo, used the way a cluster user uses it: the wheel in a fresh venv, nothing else.

    python3 tools/installed_check.py --wheel dist/bppo-*.whl --constraint python/requirements.lock \
        --constraint python/requirements-ml.lock --checkout .

First checks that the wheel (and the sdist, and the wheel pip builds from it) carries
``LICENSE-MIT`` and ``LICENSE-APACHE`` byte for byte as the checkout has them, named in its metadata
with the licence expression. Then creates a venv in a new temporary directory outside the checkout with the interpreter running this
script, installs ``WHEEL[all]`` under the project's locks (constraints) from PyPI, then runs every
command below with the checkout, its ``.venv`` and ``target/`` out of reach: the working directory
is a new empty one, ``PATH`` holds the venv and the system directories (no cargo), ``HOME`` and
``BPPO_MODEL_CACHE`` are new empty directories, no ``BPPO_*``/``CARGO*``/``VIRTUAL_ENV`` variable
is passed. The commands include every script of ``examples/`` (copied out of the checkout) with a
budget of seconds, and its notebook executed by nbclient. Every command runs under ``strace -f`` (file opens and execs); any path inside the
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
import tarfile
import tempfile
import time
import zipfile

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

# The licence the package declares and the texts it must carry, at the checkout's top level.
LICENSE_EXPRESSION = "MIT OR Apache-2.0"
LICENSE_FILES = ("LICENSE-MIT", "LICENSE-APACHE")

INSTALLED_LICENSES = """
import importlib.metadata as m
d = m.distribution("bppo")
print(d.metadata["License-Expression"])
for f in d.files:
    if f.parts[-2:-1] == ("licenses",):
        print(f.name, len(f.read_text()))
"""

# Every script of examples/, copied out of the checkout and run against the installed wheel with a
# budget of seconds: each exits non-zero when its own check or anything it calls fails.
EXAMPLES = [
    ("diagnose_sb3_ppo.py", ["--steps", "64", "--episodes", "2", "--json", "example-ppo.json"]),
    ("diagnose_sb3_sac.py", ["--steps", "300", "--learning-starts", "100", "--episodes", "2"]),
    ("sb3_executed_entropy.py", ["--env", "bppo/BoundedReach-v0", "--steps", "128", "--n-steps", "64",
                                 "--episodes", "2", "--log-dir", "example-tb"]),
    ("cleanrl_dog_stand.py", ["--steps", "4096", "--episodes", "2", "--out", "example-cleanrl"]),
    ("load_bppo_run.py", ["--train-reach", "example-reach", "--train-steps", "4096", "--episodes", "2",
                           "--plot", "example-diagnosis.png"]),
]
# The notebook version of diagnose_sb3_ppo.py, executed cell by cell in a Jupyter kernel of the
# installed venv; its budget comes from these variables. The two tools are pinned here and installed
# under the same constraints as the wheel.
NOTEBOOK = "diagnose_sb3_ppo.ipynb"
NOTEBOOK_ENV = {"BPPO_EXAMPLE_STEPS": "64", "BPPO_EXAMPLE_EPISODES": "2"}
NOTEBOOK_TOOLS = ["nbclient==0.11.0", "ipykernel==7.4.0"]
EXECUTE_NOTEBOOK = """
import sys, nbformat, nbclient
nb = nbformat.read(sys.argv[1], as_version=4)
nbclient.NotebookClient(nb, timeout=900, kernel_name="python3").execute()
print(sum(1 for c in nb.cells if c.cell_type == "code"), "code cells executed")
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


def license_texts(checkout: str) -> dict[str, bytes]:
    texts = {}
    for name in LICENSE_FILES:
        with open(os.path.join(checkout, name), "rb") as f:
            texts[name] = f.read()
    return texts


def metadata_licenses(metadata: str) -> tuple[str | None, list[str]]:
    """The License-Expression and the License-File entries of a METADATA / PKG-INFO text."""
    expression, files = None, []
    for line in metadata.split("\n\n", 1)[0].splitlines():
        key, _, value = line.partition(": ")
        if key == "License-Expression":
            expression = value.strip()
        elif key == "License-File":
            files.append(value.strip())
    return expression, files


def check_wheel_licenses(c: "Check", wheel: str, texts: dict[str, bytes], what: str) -> None:
    """The wheel's .dist-info/licenses/ holds each licence text byte for byte, and METADATA names them."""
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        dist_info = sorted({n.split("/", 1)[0] for n in names if n.split("/", 1)[0].endswith(".dist-info")})
        if len(dist_info) != 1:
            c.expect(f"{what}: one .dist-info", False, str(dist_info))
            return
        for name, text in texts.items():
            member = f"{dist_info[0]}/licenses/{name}"
            ok = member in names and z.read(member) == text
            c.expect(f"{what}: {member} is the checkout's {name}", ok, "missing" if member not in names else "differs")
        expression, files = metadata_licenses(z.read(f"{dist_info[0]}/METADATA").decode())
    c.expect(f"{what}: METADATA License-Expression", expression == LICENSE_EXPRESSION, repr(expression))
    c.expect(f"{what}: METADATA License-File entries", sorted(files) == sorted(texts), repr(files))


def check_sdist_licenses(c: "Check", sdist: str, texts: dict[str, bytes]) -> None:
    """The sdist has each licence text as a regular file at its top level, and PKG-INFO names them."""
    with tarfile.open(sdist) as t:
        top = {m.name.split("/", 1)[0] for m in t.getmembers()}
        if len(top) != 1:
            c.expect("sdist: one top-level directory", False, str(sorted(top)))
            return
        root = top.pop()
        for name, text in texts.items():
            try:
                member = t.getmember(f"{root}/{name}")
            except KeyError:
                c.expect(f"sdist: {root}/{name}", False, "missing")
                continue
            ok = member.isfile() and t.extractfile(member).read() == text
            c.expect(f"sdist: {root}/{name} is the checkout's {name}", ok, "not a regular file" if not member.isfile() else "differs")
        expression, files = metadata_licenses(t.extractfile(f"{root}/PKG-INFO").read().decode())
    c.expect("sdist: PKG-INFO License-Expression", expression == LICENSE_EXPRESSION, repr(expression))
    c.expect("sdist: PKG-INFO License-File entries", sorted(files) == sorted(texts), repr(files))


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
    texts = license_texts(args.checkout)
    check_wheel_licenses(c, wheel, texts, "wheel")
    if args.sdist:
        check_sdist_licenses(c, args.sdist, texts)
    installed = c.run("python: the installed distribution's licence files", ["python", "-c", INSTALLED_LICENSES])
    if installed:
        expected = [LICENSE_EXPRESSION] + sorted(f"{n} {len(t.decode())}" for n, t in texts.items())
        lines = installed.stdout.splitlines()
        c.expect("installed licence files", lines[:1] + sorted(lines[1:]) == expected, installed.stdout)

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
                c.expect("diagnosis JSON", json.load(f).get("schema") == "bppo.diagnose/2", "schema")
    cleanrl = ["python", "-m", "bppo.cleanrl_ppo", "--env-id", "bppo/BoundedReach-v0", "--total-timesteps", "128",
               "--num-steps", "64", "--num-minibatches", "2", "--update-epochs", "1", "--entropy", "executed",
               "--ent-coef", "1e-3", "--log-dir", "cleanrl", "--exp-name", "reach", "--save-model", "true"]
    if c.run("python -m bppo.cleanrl_ppo, two rollouts", cleanrl):
        import glob

        models = glob.glob(os.path.join(c.work, "cleanrl", "*", "reach.cleanrl_model"))
        c.expect("a .cleanrl_model and TensorBoard events", len(models) == 1 and glob.glob(os.path.join(c.work, "cleanrl", "*", "events.out.tfevents.*")), str(models))
        if models:
            c.run("bppo diagnose of the .cleanrl_model", ["bppo", "diagnose", models[0], "--env", "bppo/BoundedReach-v0", "--episodes", "2"])
    examples = os.path.join(root, "examples")
    shutil.copytree(os.path.join(args.checkout, "examples"), examples)
    scripts = sorted(n for n in os.listdir(examples) if n.endswith(".py"))
    c.expect("every example script is run", scripts == sorted(s for s, _ in EXAMPLES), str(scripts))
    for script, argv in EXAMPLES:
        c.run(f"examples/{script}", ["python", os.path.join(examples, script), *argv])
    subprocess.run([*pip, "--disable-pip-version-check", *NOTEBOOK_TOOLS, *constraints], check=True, cwd=root)
    c.env.update(NOTEBOOK_ENV)
    c.run(f"examples/{NOTEBOOK} (nbclient)", ["python", "-c", EXECUTE_NOTEBOOK, os.path.join(examples, NOTEBOOK)])
    for key in NOTEBOOK_ENV:
        del c.env[key]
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
    check_wheel_licenses(c, built[0], license_texts(c.checkout), "wheel built from the sdist")
    venv = os.path.join(root, "sdist-venv")
    subprocess.run([sys.executable, "-m", "venv", venv], check=True)
    pip = [os.path.join(venv, "bin/python"), "-m", "pip", "install", "--quiet", "--no-cache-dir", "--disable-pip-version-check"]
    subprocess.run([*pip, f"{built[0]}[dog]", *constraints], check=True, cwd=root)
    c.env["PATH"] = c.env["PATH"].replace(c.venv, venv)
    args = ["--task", "dog-stand", "--preset", "cleanrl-dog", "--steps", "2048", "--out", "runs/from-sdist", "--quiet"]
    c.run("bppo train (the wheel built from the sdist)", ["bppo", "train", *args])


if __name__ == "__main__":
    sys.exit(main())
