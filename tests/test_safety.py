"""Opening results is safe (issue 37): a policy.pt or checkpoint.pt crafted to run code when
unpickled runs under no command, and an outside agent's file (code by nature) is opened only
when the user says it is trusted."""

from __future__ import annotations

import os

import pytest
import torch
from cli_helpers import assert_user_error, invoke

from gnc_meta import experiments
from gnc_meta.common import layout

SPEC = next(iter(experiments.REGISTRY.values()))


class Payload:
    """Unpickling this runs `touch MARKER`, as a malicious results file would."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture
def crafted(tmp_path):
    """A results directory whose MLP row holds a crafted policy.pt and checkpoint.pt."""
    results, marker = tmp_path / "results", tmp_path / "ran"
    row = layout.seed_dir(results, SPEC.name, "mlp", 0)
    row.mkdir(parents=True)
    for name in (layout.POLICY_FILE, "checkpoint.pt"):
        torch.save({"format": "gnc-meta-policy-1", "x": Payload(marker)}, row / name)
    return results, marker


@pytest.mark.parametrize("args", [
    ["evaluate", SPEC.name, "-p", "mlp", "--episodes", "5"],
    ["evaluate", SPEC.name, "--episodes", "5"],
    ["plot", SPEC.name, "--policy", "mlp"],
    ["train", SPEC.name, "--policy", "mlp", "--episodes", "30"],
    ["train", SPEC.name, "--policy", "mlp", "--episodes", "30", "--resume"],
    ["reproduce", SPEC.name, "-p", "mlp", "--dry-run"],
])
def test_a_crafted_results_file_runs_no_code(crafted, args):
    results, marker = crafted
    result = invoke(*args, "--results-dir", results)
    assert not marker.exists(), f"gnc-meta {' '.join(args)} ran the file's code"
    assert "Traceback" not in result.output
    if args[0] != "reproduce":  # the plan lists the row as unreadable, to redo
        assert_user_error(result)


@pytest.mark.parametrize("name", ["agent.zip", "agent.pt2"])
def test_an_outside_agent_is_opened_only_when_trusted(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"PK\x03\x04 whatever it holds")
    results = tmp_path / "results"
    assert_user_error(invoke("evaluate", SPEC.name, "--policy-file", path, "--results-dir", results),
                      "--trust-policy-file", "runs the Python code")
    assert not results.exists()  # refused before anything was written
    # Trusted, the same file is opened (and here refused for what it is, not for trust).
    message = assert_user_error(invoke("evaluate", SPEC.name, "--policy-file", path, "--trust-policy-file",
                                       "--results-dir", results))
    assert "--trust-policy-file" not in message


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """A results directory with one evaluated DR/DV row of an experiment that has one."""
    spec = next(s for s in experiments.REGISTRY.values() if s.drdv is not None and s.sim.asteroid is None)
    results = tmp_path_factory.mktemp("results")
    result = invoke("evaluate", spec.name, "-p", "drdv", "-n", 20, "--results-dir", results)
    assert result.exit_code == 0, result.output
    return spec, results


def _damaged_copy(evaluated, tmp_path, change):
    import shutil

    spec, results = evaluated
    shutil.copytree(results, tmp_path / "r")
    change(tmp_path / "r" / spec.name)
    return spec, tmp_path / "r"


@pytest.mark.parametrize("change, needle", [
    (lambda d: __import__("shutil").copytree(d / "drdv", d / "mlp"), "not the summary of"),  # a row copied over another
    (lambda d: (d / "drdv" / "summary.json").write_text(
        (d / "drdv" / "summary.json").read_text().replace('"episodes": 20', '"episodes": -5')), "impossible numbers"),
    (lambda d: (d / "drdv" / "summary.json").write_text(
        (d / "drdv" / "summary.json").read_text().replace('"mean": ', '"mean": 1', 1)), "sha256 differs"),
    (lambda d: (d / "drdv" / "manifest.json").unlink(), "no manifest.json"),
])
def test_table_and_report_refuse_a_summary_they_cannot_vouch_for(evaluated, tmp_path, change, needle):
    spec, results = _damaged_copy(evaluated, tmp_path, change)
    for command in (["table", spec.name], ["table", spec.name, "--seeds"], ["report", spec.name]):
        result = invoke(*command, "--results-dir", results)
        assert_user_error(result, needle)
        assert result.stdout == ""  # refused before anything was printed
