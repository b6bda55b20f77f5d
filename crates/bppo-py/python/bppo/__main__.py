"""``python -m bppo ARGS``: the bppo command line, the same as the installed ``bppo`` command.

``python -m bppo diagnose ...`` runs the diagnostic in this interpreter (``bppo diagnose`` calls
exactly that); every other subcommand runs the Rust command line through the extension.
"""

import sys

if __name__ == "__main__":
    if sys.argv[1:2] == ["diagnose"]:
        from bppo._diagnose_cli import main as _diagnose

        sys.exit(_diagnose())
    from bppo._cli import main as _cli

    _cli()
