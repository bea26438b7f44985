"""Shared helpers for the CLI tests: invoke the app and check the user-error contract."""

from __future__ import annotations

from typer.testing import CliRunner

from gnc_meta.cli.main import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_ok(result):
    assert result.exit_code == 0, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    return result


def assert_user_error(result, *needles):
    """Exit code 2, one line on stderr, no traceback, containing every needle."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert isinstance(result.exception, SystemExit), result.exception
    message = result.stderr.strip()
    assert message, "the error message goes to stderr"
    assert "\n" not in message, f"expected a single line, got {message!r}"
    assert "Traceback" not in result.output
    assert message.startswith("error:"), message
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    return message


def rewrite_summary(path, summary: dict) -> None:
    """Write an edited summary.json and record its sha256 in the manifest beside it, as an
    evaluation that gave these numbers would (`gnc-meta table` refuses a summary its manifest
    does not vouch for)."""
    import hashlib
    import json

    data = json.dumps(summary).encode()
    path.write_bytes(data)
    manifest_path = path.parent / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["files"][path.name] = hashlib.sha256(data).hexdigest()
    manifest_path.write_text(json.dumps(manifest))


def run_script(name: str, capsys, monkeypatch, *args):
    """Run scripts/NAME in this process as its command line would: (exit code, stdout, stderr)."""
    import runpy
    import sys
    from pathlib import Path

    monkeypatch.setattr(sys, "argv", [name, *map(str, args)])
    code = 0
    try:
        runpy.run_path(str(Path(__file__).resolve().parents[1] / "scripts" / name), run_name="__main__")
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err
