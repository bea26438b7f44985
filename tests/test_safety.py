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
