"""scripts/retest.py: committed policies flown on a variant's test episodes."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import run_script

from gnc_meta import evaluation, experiments
from gnc_meta.common import layout
from gnc_meta.controllers import load_controller
from gnc_meta.guidance.catalog import parse_policy

RESULTS = Path(__file__).resolve().parents[1] / "results"
EPISODES = 12


def committed_row():
    """A base experiment with an option and a committed trained MLP, from the registry."""
    for name, spec in experiments.REGISTRY.items():
        if spec.options and (layout.seed_dir(RESULTS, name, "mlp") / layout.POLICY_FILE).exists():
            return spec
    pytest.skip("no committed MLP row of an experiment with options")


def run(capsys, monkeypatch, *args):
    return run_script("retest.py", capsys, monkeypatch, *args)


def own_value(spec, key):
    """The option at the experiment's own value, as a variant name (the physics unchanged)."""
    from gnc_meta.experiments.variants import SIM_OPTIONS

    values = {"thrust_min": spec.sim.vehicle.thrust_min_n, "lateral_factor": spec.sim.engine_failure.lateral_factor,
              "isp": spec.sim.vehicle.isp_s, "physics": "paper"}
    return f"{spec.name}@{key}={SIM_OPTIONS[key].text(values[key])}"


def test_retest_flies_the_committed_policy_on_the_same_starts(tmp_path, capsys, monkeypatch):
    spec = committed_row()
    key = next(k for k in spec.options if k in ("physics", "thrust_min", "lateral_factor", "isp"))
    name = own_value(spec, key)
    code, out, err = run(capsys, monkeypatch, name, "mlp", "--episodes", EPISODES, "--results-dir", RESULTS,
                         "--out-dir", tmp_path / "retest")
    assert code == 0, err
    row = layout.seed_dir(tmp_path / "retest", name, "mlp")
    assert (row / layout.POLICY_FILE).read_bytes() == (layout.seed_dir(RESULTS, spec.name, "mlp") / layout.POLICY_FILE).read_bytes()
    manifest = json.loads((row / layout.MANIFEST_FILE).read_text())
    assert manifest["trained_on"] == spec.name
    # the same physics and the same test seed as the base's own evaluation: the same episodes
    base = evaluation.evaluate(spec.sim, load_controller(spec, parse_policy("mlp"), RESULTS), EPISODES, 0)
    flown = pd.read_csv(row / layout.EPISODES_FILE)
    assert flown["r_f_norm_m"].to_numpy() == pytest.approx(base.episodes["r_f_norm_m"].to_numpy(), abs=1e-5)
    assert f"{name} mlp seed 0" in out


def test_retest_changes_the_test_physics(tmp_path, capsys, monkeypatch):
    spec = next(s for s in experiments.REGISTRY.values() if "thrust_min" in s.options)
    if not (layout.seed_dir(RESULTS, spec.name, "mlp") / layout.POLICY_FILE).exists():
        pytest.skip(f"no committed {spec.name} MLP")
    name = f"{spec.name}@thrust_min=4000"
    code, _, err = run(capsys, monkeypatch, name, "mlp", "--episodes", EPISODES, "--results-dir", RESULTS,
                       "--out-dir", tmp_path)
    assert code == 0, err
    manifest = json.loads((layout.seed_dir(tmp_path, name, "mlp") / layout.MANIFEST_FILE).read_text())
    assert manifest["sim"]["vehicle"]["thrust_min_n"] == 4000.0
    assert manifest["sim"]["vehicle"]["thrust_max_n"] == spec.sim.vehicle.thrust_max_n


WITH_THRUST_MIN = next(name for name, s in experiments.REGISTRY.items() if "thrust_min" in s.options)


@pytest.mark.parametrize("args, needle", [
    (("", "mlp"), "changes nothing"),
    (("@thrust_min=4000", "drdv"), "not a trained policy"),
    (("@thrust_min=4000", "mlp", "--seeds", "0,x"), "--seeds"),
    (("@thrust_min=4000", "mlp", "--seeds", "97"), "seed"),
    (("@thrust_min=1e9", "mlp"), "below the maximum thrust"),
    (("@thrust_min=4000", "mlp", "--episodes", "0"), "--episodes"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, args, needle):
    variant, *rest = args
    episodes = () if "--episodes" in rest else ("--episodes", 2)
    code, _, err = run(capsys, monkeypatch, WITH_THRUST_MIN + variant, *rest, *episodes,
                       "--results-dir", RESULTS, "--out-dir", tmp_path)
    assert code == 2 and len(err.strip().splitlines()) == 1 and needle in err, err
    assert not any(tmp_path.iterdir())
