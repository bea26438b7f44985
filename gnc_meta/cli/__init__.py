"""The gnc-meta command line: main.py builds the app from the command modules. `run` is the
console script: Ctrl-C at any moment, while the commands' modules import included, ends with
one line and exit code 130, never a traceback; a mistyped command, option or value ends with
one line and exit code 2 (click's usage errors, which typer would print as a framed panel)."""

import sys


def _click_errors():
    try:
        from typer._click import exceptions  # newer typer carries its own copy of click
    except ImportError:
        from click import exceptions
    return exceptions


def run() -> None:
    try:
        from gnc_meta.cli.main import app

        errors = _click_errors()
        try:
            code = app(prog_name="gnc-meta", standalone_mode=False)
        except errors.UsageError as err:
            if type(err).__name__ == "NoArgsIsHelpError":  # `gnc-meta` alone, or a group without its command
                print(err.ctx.get_help())
                sys.exit(2)
            # a mistyped command, option or value: one line, not typer's framed panel
            command = err.ctx.command_path if err.ctx is not None else "gnc-meta"
            message = " ".join(err.format_message().split())
            print(f"{command}: {message} (see {command} --help)", file=sys.stderr)
            sys.exit(2)
        except errors.ClickException as err:
            print(f"gnc-meta: {' '.join(err.format_message().split())}", file=sys.stderr)
            sys.exit(err.exit_code)
        sys.exit(code if isinstance(code, int) else 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
