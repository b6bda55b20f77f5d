"""The ``bppo`` command a wheel installs: the Rust command line of the native executable, run in
this interpreter through the extension, so that one wheel holds one copy of the code and finds
libmujoco, dm_control and MyoSuite in the environment it is installed into."""

from __future__ import annotations

import signal
import sys


def main(argv: list[str] | None = None) -> None:
    """Runs ``bppo ARGS`` and exits with its status."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["diagnose"]:
        from ._diagnose_cli import main as diagnose

        sys.exit(diagnose(args))
    from . import _native  # the package's import registers this interpreter's environment

    # Ctrl-C ends the process as it ends the native executable (Python's handler would only set
    # a flag that the Rust code never reads); SIGTERM and SIGUSR1 keep the handlers `bppo train`
    # installs to stop after its iteration with the resume state written.
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    # A study's jobs and batch scripts run this same interpreter and package.
    launcher = [sys.executable, "-m", "bppo"]
    sys.exit(_native.cli_main(["bppo", *args], launcher))
