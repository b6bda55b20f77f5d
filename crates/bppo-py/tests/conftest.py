import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]


@pytest.fixture(scope="session")
def bppo_bin() -> pathlib.Path:
    """The CLI built by the same checkout (``cargo xtask test`` builds it before pytest runs)."""
    path = pathlib.Path(os.environ.get("BPPO_BIN", ROOT / "target" / "debug" / "bppo"))
    if not path.is_file():
        pytest.fail(f"{path} does not exist; build it with `cargo build -p bppo` or set BPPO_BIN")
    return path


def run_json(bppo_bin, *args):
    import json

    out = subprocess.run([str(bppo_bin), *map(str, args)], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)
