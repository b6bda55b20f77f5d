"""The two tiny Dog-Stand checkpoints that the evaluation tools measure on (`compare_eval.py`,
`eval_memory.py`): 4,096 steps of `cleanrl-dog`, seed 0, with H(u) and with H(a), each with its
checkpoint at step 4,096. Imported by those scripts (they run from this directory).
"""

from pathlib import Path

STEP = 4096


def dog_checkpoints(bppo, directory: Path, run) -> dict:
    """Run directories `dog-latent` and `dog-executed` under `directory`, trained with `bppo`
    through `run(cmd)` unless their checkpoint exists; returns {"latent": Path, "executed": Path}."""
    runs = {}
    for cond in ["latent", "executed"]:
        out = directory / f"dog-{cond}"
        if not (out / "checkpoints" / f"step-{STEP:012d}.safetensors").exists():
            run([str(bppo), "train", "--quiet", "--task", "dog-stand", "--preset", "cleanrl-dog", "--condition", cond,
                 "--seed", "0", "--steps", str(STEP), "--set", f"checkpoint_steps=[{STEP}]", "--out", str(out)])
        runs[cond] = out
    return runs
