"""The gnc-meta command line, driven through typer's CliRunner.

Every call passes --results-dir under a pytest temporary directory.
"""

from __future__ import annotations

import gzip
import json
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import assert_ok, assert_user_error, invoke, rewrite_summary, runner  # noqa: F401

import gnc_meta
from gnc_meta import experiments


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """`evaluate exp1 --policy drdv --episodes 200 --seed 1`, run twice."""
    results = tmp_path_factory.mktemp("results")
    args = ("evaluate", "exp1", "--policy", "drdv", "--episodes", 200, "--seed", 1, "--results-dir", results)
    first = invoke(*args)
    out_dir = results / "exp1" / "drdv"
    summary_first = (out_dir / "summary.json").read_bytes() if first.exit_code == 0 else None
    manifest_first = (out_dir / "manifest.json").read_bytes() if first.exit_code == 0 else None
    episodes_first = (out_dir / "episodes.csv.gz").read_bytes() if first.exit_code == 0 else None
    second = invoke(*args)
    return dict(results=results, out_dir=out_dir, first=first, second=second,
                summary_first=summary_first, manifest_first=manifest_first, episodes_first=episodes_first)


def test_table_list_and_help_run_without_torch(tmp_path):
    """The registry, the specs it is built from, the tables and the command line import no torch
    (1.5 to 2 s of import): `table`, `list` and `--help` run without it, on the committed
    summaries of every experiment of the registry that has some."""
    committed = Path(__file__).resolve().parent.parent / "results"
    names = [name for name in experiments.REGISTRY if list(committed.glob(f"{name}/*/summary.json"))]
    for name in names:
        for src in committed.glob(f"{name}/*/*.json"):  # summary.json, train_manifest.json, ...
            dst = tmp_path / src.relative_to(committed)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst)
    code = ("import sys\nfrom typer.testing import CliRunner\nimport gnc_meta.cli.main\n"
            f"names = {names!r}\n"
            "for args in (['list'], ['--help'], ['table', *names, '--results-dir', sys.argv[1]]):\n"
            "    r = CliRunner().invoke(gnc_meta.cli.main.app, args)\n"
            "    assert r.exit_code == 0, (args, r.output)\n"
            "    assert args[0] != 'table' or r.output.count('paper max') >= 2 * len(names), r.output\n"
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"torch was imported: {out.stdout[:200]}"


def test_evaluate_and_run_refuse_bad_input_before_importing_torch(tmp_path):
    """An unknown experiment or policy, a bad count or a policy not trained yet is told in one
    line without the 1.5 to 2 s of torch's import."""
    name = next(iter(experiments.REGISTRY))
    cases = [["evaluate", "no-such-experiment"], ["evaluate", name, "-p", "no-such-policy"],
             ["evaluate", name, "--episodes", "0"], ["evaluate", name, "--threads", "0"],
             ["evaluate", name, "--threads", "100000"], ["run", name, "--threads", "100000"],
             ["evaluate", name, "-p", "gru60", "--results-dir", str(tmp_path)],
             ["run", name, "--steps", "0"], ["run", name, "--episodes", "0"], ["run", name, "--policy", "xyz"]]
    code = ("import sys\nfrom typer.testing import CliRunner\nimport gnc_meta.cli.main\n"
            f"for args in {cases!r}:\n"
            "    r = CliRunner().invoke(gnc_meta.cli.main.app, args)\n"
            "    assert r.exit_code == 2 and 'error:' in r.output, (args, r.output)\n"
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"torch was imported: {out.stdout[:200]}"


def test_list():
    result = invoke("list")
    assert result.exit_code == 0, result.output
    for name in experiments.REGISTRY:  # whole, however narrow the terminal
        assert name in result.stdout


def test_evaluate_writes_results(evaluated):
    first = evaluated["first"]
    assert first.exit_code == 0, (first.output, first.exception)
    out_dir = evaluated["out_dir"]
    for name in ("episodes.csv.gz", "summary.json", "manifest.json"):
        assert (out_dir / name).is_file(), name
    with gzip.open(out_dir / "episodes.csv.gz", "rt") as fh:
        df = pd.read_csv(fh)
    assert len(df) == 200
    assert {"r_f_norm_m", "v_f_norm_mps", "fuel_kg", "outcome", "success"} <= set(df.columns)
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["episodes"] == 200
    assert summary["position_m"]["mean"] == pytest.approx(df["r_f_norm_m"].mean(), rel=1e-5)
    # DR/DV under the engine failure: catastrophic as in the paper (144.9 m).
    assert summary["position_m"]["mean"] > 50.0
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["seed"] == 1
    assert manifest["episodes"] == 200
    assert manifest["experiment"] == "exp1" and manifest["policy"] == "drdv"
    assert manifest["code"]["package"] == gnc_meta.__version__
    assert "commit" in manifest["code"]
    timing = manifest["timing"]
    for key in ("wall_s", "episodes_per_s", "env_steps", "env_steps_per_s"):
        assert key in timing, key
    assert timing["wall_s"] > 0 and timing["env_steps"] > 0
    # The CPU and the kernels torch picked for it: another kind of CPU changes the last bits.
    assert manifest["environment"]["cpu"] and manifest["environment"]["torch_cpu_capability"]
    assert manifest["environment"]["torch_threads"] == 1  # evaluate's default --threads


def test_evaluate_is_reproducible(evaluated):
    second = evaluated["second"]
    assert second.exit_code == 0, (second.output, second.exception)
    assert evaluated["summary_first"] is not None
    assert (evaluated["out_dir"] / "summary.json").read_bytes() == evaluated["summary_first"]
    # Byte for byte, so re-evaluating a committed policy leaves git clean.
    assert (evaluated["out_dir"] / "episodes.csv.gz").read_bytes() == evaluated["episodes_first"]


def test_table_shows_paper_value(evaluated):
    assert evaluated["second"].exit_code == 0
    results = evaluated["results"]
    result = invoke("table", "exp1", "--results-dir", results)
    assert result.exit_code == 0, (result.output, result.exception)
    assert "144.9" in result.stdout
    assert "19.51" in result.stdout  # the paper's DR/DV |v_f| mean
    summary = json.loads((evaluated["out_dir"] / "summary.json").read_text())
    assert f"{summary['position_m']['mean']:.1f}" in result.stdout  # ours beside it


def test_table_latex_and_csv(evaluated):
    assert evaluated["second"].exit_code == 0
    results = evaluated["results"]
    result = invoke("table", "exp1", "--latex", "--csv", "--results-dir", results)
    assert result.exit_code == 0, (result.output, result.exception)
    tex = (results / "exp1" / "table.tex").read_text()
    assert "\\toprule" in tex and "\\bottomrule" in tex
    assert "DR/DV" in tex and "144.9" in tex
    csv = pd.read_csv(results / "exp1" / "table.csv")
    assert set(csv["quantity"]) == {"position", "velocity"}
    drdv = csv[(csv["policy"] == "drdv") & (csv["quantity"] == "position")].iloc[0]
    assert drdv["paper_mean"] == pytest.approx(144.9)
    assert drdv["episodes"] == 200


def test_table_flags_episodes_that_did_not_land(evaluated, tmp_path):
    """A policy that hovers until the time limit has a small |r_f|; the table must say so."""
    import shutil

    assert evaluated["second"].exit_code == 0
    results = tmp_path / "results"
    shutil.copytree(evaluated["results"], results)
    summary_path = results / "exp1" / "drdv" / "summary.json"
    summary = json.loads(summary_path.read_text())
    assert "timeout" not in result_text(invoke("table", "exp1", "--results-dir", results))
    summary["outcomes"] = {"landed": 150, "timeout": 37, "diverged": 13}
    rewrite_summary(summary_path, summary)
    result = invoke("table", "exp1", "--latex", "--csv", "--results-dir", results)
    assert result.exit_code == 0, (result.output, result.exception)
    text = result_text(result)
    assert "DR/DV: 75.0 % landed; 37 at the time limit, 13 diverged (of 200 test episodes)" in text
    assert f"{100 * summary['success_rate']:.1f} %" in text  # the within-limits line
    assert "landed (touchdown, within the limits or not): " in text and "DR/DV 75.0 %" in text
    tex = (results / "exp1" / "table.tex").read_text()
    assert "\\footnotesize DR/DV: 75.0 % landed; 37 at the time limit" in tex
    csv = pd.read_csv(results / "exp1" / "table.csv").set_index(["quantity", "policy"])
    assert csv.loc[("position", "drdv"), "timeouts"] == 37
    assert csv.loc[("position", "drdv"), "landed"] == 0.75
    assert csv.loc[("position", "drdv"), "within_limits"] == pytest.approx(summary["success_rate"])


def result_text(result) -> str:
    """stdout with rich's line wrapping undone."""
    return " ".join(result.stdout.split())


# ------------------------------------------------------------------ errors
def test_unknown_experiment(tmp_path):
    result = invoke("evaluate", "exp99", "--policy", "drdv", "--episodes", 5, "--results-dir", tmp_path)
    assert_user_error(result, "exp99", "mars", "exp1", "exp2", "exp4")


def test_unknown_experiment_in_table(tmp_path):
    assert_user_error(invoke("table", "exp99", "--results-dir", tmp_path), "exp99", "exp1")


def test_unknown_policy(tmp_path):
    result = invoke("evaluate", "exp1", "--policy", "ppo", "--episodes", 5, "--results-dir", tmp_path)
    assert_user_error(result, "ppo", "drdv")


@pytest.mark.parametrize("args", [("--episodes", "0"), ("--episodes", "-5"), ("--episodes=-5",), ("-n", "0")])
def test_non_positive_episodes(tmp_path, args):
    result = invoke("evaluate", "exp1", "--policy", "drdv", *args, "--results-dir", tmp_path)
    assert_user_error(result, "--episodes")
    assert not (tmp_path / "exp1").exists()


def test_table_with_nothing_evaluated(tmp_path):
    result = invoke("table", "exp2", "--results-dir", tmp_path)
    assert_user_error(result, "gnc-meta evaluate exp2")


def test_unwritable_results_dir(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a directory")
    result = invoke("evaluate", "exp1", "--policy", "drdv", "--episodes", 5, "--results-dir", blocker / "sub")
    assert_user_error(result, "file.txt")
    assert blocker.read_text() == "not a directory"


def test_untrained_policy(tmp_path):
    result = invoke("evaluate", "exp1", "--policy", "mlp", "--episodes", 5, "--results-dir", tmp_path)
    assert_user_error(result, "mlp", "gnc-meta train exp1 --policy mlp")


def test_untrained_gru_policy_names_steps(tmp_path):
    result = invoke("evaluate", "exp1", "--policy", "gru20", "--episodes", 5, "--results-dir", tmp_path)
    assert_user_error(result, "gnc-meta train exp1 --steps 20")


# ------------------------------------------------------------ version, help
def test_version():
    result = invoke("--version")
    assert result.exit_code == 0
    assert gnc_meta.__version__ in result.stdout
    assert metadata.version("gnc-meta") == gnc_meta.__version__


@pytest.mark.parametrize("command, options", [
    ("evaluate", ("--policy", "--episodes", "--seed", "--results-dir")),
    ("table", ("--latex", "--csv", "--results-dir")),
])
def test_help_mentions_every_option(command, options):
    result = invoke(command, "--help")
    assert result.exit_code == 0, result.output
    for option in options:
        assert option in result.stdout, f"{option} missing from `{command} --help`"


@pytest.mark.parametrize("args", [("table", "exp1"), ("train", "exp1", "--policy", "mlp", "--episodes", 30),
                                  ("evaluate", "exp1", "--policy", "drdv", "--episodes", 5),
                                  ("run", "exp1", "--policy", "drdv", "--eval-episodes", 5), ("reproduce", "--dry-run")])
@pytest.mark.parametrize("results_dir, needles", [
    ("", ("--results-dir", "must name a directory")), ("  ", ("--results-dir", "must name a directory")),
    ("a" * 256, ("--results-dir", "256 bytes")), ("ok/" + "é" * 128 + "/deeper", ("--results-dir", "256 bytes"))])
def test_results_dir_empty_or_with_a_too_long_component_is_refused(tmp_path, monkeypatch, args, results_dir,
                                                                     needles):
    """Issue 37: --results-dir "" wrote into the current directory, and a component over 255 bytes
    tracebacked ("File name too long"); both are one line, before anything is written."""
    monkeypatch.chdir(tmp_path)
    assert_user_error(invoke(*args, "--results-dir", results_dir), *needles)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("args, expected", [
    (["evaluate", "exp1", "--episodes", "abc"], "gnc-meta evaluate: Invalid value for '--episodes'"),
    (["evaluat"], "gnc-meta: No such command 'evaluat'. Did you mean 'evaluate'?"),
    (["table", "exp1", "--bogus"], "gnc-meta table: No such option: --bogus"),
], ids=["bad value", "mistyped command", "unknown option"])
def test_the_console_script_reports_a_usage_error_in_one_line(args, expected):
    """What typer prints as a framed panel of six lines, the gnc-meta command says in one, with
    where to look, and exit code 2."""
    done = subprocess.run([sys.executable, "-m", "gnc_meta", *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(expected) and lines[0].endswith("--help)"), done.stderr
