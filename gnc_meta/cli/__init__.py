"""The gnc-meta command line: main.py builds the app from the command modules. `run` is the
console script: Ctrl-C at any moment, while the commands' modules import included, ends with
one line and exit code 130, never a traceback."""

import sys


def run() -> None:
    try:
        from gnc_meta.cli.main import app

        app(prog_name="gnc-meta")
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
