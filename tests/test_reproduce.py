"""gnc-meta reproduce: the plan knows what is done, Ray runs the rest, a killed worker's
training resumes from its checkpoint and ends as an uninterrupted one, bad input exits 2."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from gnc_meta import experiments
from gnc_meta.cli.main import app
from gnc_meta.common import io, layout
from gnc_meta.common.errors import UserError
from gnc_meta.pipeline import cluster, plan

# The smallest experiment with a DR/DV row and learned rows, and the cheapest learned row.
SMALL = min((s for s in experiments.REGISTRY.values() if s.drdv is not None and len(s.policies) > 1
             and s.sim.asteroid is None and s.sim.observation.dim < 10), key=lambda s: len(s.policies))
CHEAP = next(p for p in SMALL.policies if p == "mlp")
EPISODES = 60  # two updates
TEST_EPISODES = 100


def _only(planned, kind, policy=CHEAP, seed=0):
    rows = kind in ("train", "evaluate", "verify")
    return next(p for p in planned if p.step.kind == kind and p.step.policy == (policy if rows else "")
                and p.step.seed == seed)


def test_seeds_parse_and_reject():
    assert plan.parse_seeds("0,1,2") == [0, 1, 2] == plan.parse_seeds("0-2") == plan.parse_seeds("2, 0,1,1")
    # too large for a torch seed, or more seeds than a plan takes (a huge range must not hang)
    for bad in ("a", "1-", "-1", "3-1", "", "99999999999999999999", "0-99999999999999999999", "0-1000000"):
        with pytest.raises(UserError):
            plan.parse_seeds(bad)


def test_plan_lists_every_step_of_every_registered_table():
    names = [s.name for s in experiments.REGISTRY.values() if s.paper]
    steps = plan.steps_for(names, [0, 1])
    ids = [s.id for s in steps]
    assert len(ids) == len(set(ids))
    for spec in map(experiments.get, names):
        learned = [p for p in spec.policies if p != "drdv"]
        trains = [s for s in steps if s.kind == "train" and s.experiment == spec.name]
        assert sorted((s.policy, s.seed) for s in trains) == sorted((p, k) for p in learned for k in (0, 1))
        assert sum(s.kind == "table" and s.experiment == spec.name for s in steps) == 1
    position = {sid: i for i, sid in enumerate(ids)}
    assert all(position[need] < position[s.id] for s in steps for need in s.needs)  # dependencies first


def test_plan_sees_what_is_done_and_what_changed(tmp_path):
    names = [SMALL.name]
    fresh = plan.plan(names, [0], tmp_path, EPISODES, TEST_EPISODES)
    assert all(p.state == "run" for p in fresh) and all(p.estimate_s > 0 for p in fresh)
    for kind in ("train", "evaluate"):
        cluster.execute_step(_only(fresh, kind).step, tmp_path)
    after = plan.plan(names, [0], tmp_path, EPISODES, TEST_EPISODES)
    assert _only(after, "train").state == _only(after, "evaluate").state == "done"
    assert _only(after, "table").state == "run"  # the other rows are not evaluated yet
    # Another budget is another training; more test episodes another evaluation.
    assert _only(plan.plan(names, [0], tmp_path, 2 * EPISODES, TEST_EPISODES), "train").state == "redo"
    assert _only(plan.plan(names, [0], tmp_path, EPISODES, 2 * TEST_EPISODES), "evaluate").state == "redo"
    # A damaged summary (truncated, say) is not a done evaluation: it differs from its manifest.
    summary = layout.seed_dir(tmp_path, SMALL.name, CHEAP) / layout.SUMMARY_FILE
    good = summary.read_bytes()
    summary.write_bytes(good[: len(good) // 2])
    evaluation = _only(plan.plan(names, [0], tmp_path, EPISODES, TEST_EPISODES), "evaluate")
    assert (evaluation.state, evaluation.reason) == ("redo", "summary.json differs from manifest.json")
    summary.write_bytes(good)
    # A policy file that is not the one trained and tested makes both stale.
    policy = layout.seed_dir(tmp_path, SMALL.name, CHEAP) / layout.POLICY_FILE
    policy.write_bytes(policy.read_bytes() + b"\0")
    after = plan.plan(names, [0], tmp_path, EPISODES, TEST_EPISODES)
    assert (_only(after, "train").state, _only(after, "train").reason) == ("redo", "policy.pt differs from "
                                                                            "train_manifest.json")
    assert _only(after, "evaluate").state == "run"  # after the training it needs
    # A train manifest from before it listed its files: the policy file is loaded instead.
    manifest = layout.seed_dir(tmp_path, SMALL.name, CHEAP) / layout.TRAIN_MANIFEST_FILE
    manifest.write_text(json.dumps({k: v for k, v in json.loads(manifest.read_text()).items() if k != "files"}))
    policy.write_bytes(b"truncated")
    assert _only(plan.plan(names, [0], tmp_path, EPISODES, TEST_EPISODES), "train").reason == "unreadable policy.pt"


def test_an_interrupted_training_is_planned_as_resume_and_resumes(tmp_path):
    from gnc_meta.guidance.catalog import parse_policy
    from gnc_meta.pipeline import stages

    def stop(row):
        raise KeyboardInterrupt  # as a Ctrl-C after the first update: a checkpoint at update 1

    with pytest.raises(KeyboardInterrupt):
        stages.train_row(SMALL, parse_policy(CHEAP), 0, tmp_path, EPISODES, on_update=stop)
    step = _only(plan.plan([SMALL.name], [0], tmp_path, EPISODES, TEST_EPISODES), "train")
    assert (step.state, step.reason) == ("resume", "checkpoint at update 1")
    fresh = _only(plan.plan([SMALL.name], [0], tmp_path / "fresh", EPISODES, TEST_EPISODES), "train")
    updates = plan.train_config(step.step).updates
    assert step.estimate_s == pytest.approx(fresh.estimate_s * (updates - 1) / updates)  # what is left
    assert cluster.execute_step(step.step, tmp_path)["note"] == "resumed from update 1"
    assert _only(plan.plan([SMALL.name], [0], tmp_path, EPISODES, TEST_EPISODES), "train").state == "done"


def test_table_step_is_done_until_a_summary_changes(tmp_path):
    def planned():
        return plan.plan([SMALL.name], [0], tmp_path, EPISODES, TEST_EPISODES, ["drdv"])

    def table_step():
        return _only(planned(), "table")

    cluster.execute_step(_only(planned(), "evaluate", "drdv").step, tmp_path)
    assert table_step().state == "run"
    cluster.execute_step(table_step().step, tmp_path)
    assert table_step().state == "done"
    summary = layout.row_dir(tmp_path, SMALL.name, "drdv") / layout.SUMMARY_FILE
    summary.write_text(summary.read_text() + " ")
    # the summary no longer matches its manifest: the evaluation is redone, then the table
    assert _only(planned(), "evaluate", "drdv").state == "redo"
    assert (table_step().state, table_step().reason) == ("run", "after evaluate")


def test_verify_reruns_an_evaluation_and_catches_a_changed_summary(tmp_path):
    planned = plan.plan([SMALL.name], [0], tmp_path, EPISODES, TEST_EPISODES, ["drdv"], verify=True)
    cluster.execute_step(_only(planned, "evaluate", "drdv").step, tmp_path)
    verify = _only(plan.plan([SMALL.name], [0], tmp_path, EPISODES, TEST_EPISODES, ["drdv"], verify=True),
                   "verify", "drdv")
    assert verify.state == "run"
    assert cluster.execute_step(verify.step, tmp_path)["note"] == "summary identical"
    summary = layout.row_dir(tmp_path, SMALL.name, "drdv") / layout.SUMMARY_FILE
    identical = summary.read_text()
    # A summary written before an outcome existed does not count it.
    values = json.loads(identical)
    del values["outcomes"]["glideslope"]
    summary.write_text(json.dumps(values, indent=2))
    assert cluster.execute_step(verify.step, tmp_path)["note"].endswith("in an older format)")
    # Another CPU's summation order moves a mean in its last bits: the same result.
    values = json.loads(identical)
    values["position_m"]["mean"] *= 1 + 1e-15
    summary.write_text(json.dumps(values, indent=2))
    note = cluster.execute_step(verify.step, tmp_path)["note"]
    assert note.startswith("summary equal to rounding") and note.endswith("in position_m.mean)"), note
    # A moved number is named, with how far it moved and the CPUs of both evaluations.
    values = json.loads(identical)
    values["velocity_mps"]["sigma"] *= 1.002
    summary.write_text(json.dumps(values, indent=2))
    with pytest.raises(RuntimeError, match=r"difference 2\.0e-03, in velocity_mps\.sigma; in the tables' cells "
                                           r"2\.0e-03, in velocity_mps\.sigma\); evaluated on "
                                           rf"{re.escape(io.cpu_model())}, re-run on {re.escape(io.cpu_model())}: "
                                           "on the same kind of CPU"):
        cluster.execute_step(verify.step, tmp_path)
    # Evaluated on another kind of CPU: within the stated tolerance it is the same result, beyond it not.
    manifest_path = layout.row_dir(tmp_path, SMALL.name, "drdv") / layout.MANIFEST_FILE
    manifest = json.loads(manifest_path.read_text())
    manifest["environment"]["cpu"] = "Another CPU Model"
    manifest_path.write_text(json.dumps(manifest))
    note = cluster.execute_step(verify.step, tmp_path)["note"]
    assert note.startswith("summary within the cross-CPU tolerance (0.05 relative") and "Another CPU Model" in note
    values["velocity_mps"]["sigma"] *= 1.2
    summary.write_text(json.dumps(values, indent=2))
    with pytest.raises(RuntimeError, match=r"evaluated on Another CPU Model, .*beyond the cross-CPU tolerance"):
        cluster.execute_step(verify.step, tmp_path)


# Issue 33 changed exp3's simulator (the authors' path glideslope constraint in place of our
# position cone; the terrain regenerated with 323.3 m under the target, so a new sha256 and the
# southern site's target height): every row over a terrain map awaits that retraining. These
# are the only simulator fields its rows may differ in.
ISSUE_33_SIM_FIELDS = ("glideslope_constraint", "observation.surface.sha256", "observation.surface.target_m")


def sim_differences(a, b, prefix="") -> list[str]:
    """The dotted paths where two simulator specs as JSON differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b))
                for d in sim_differences(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [prefix.rstrip(".")]


def awaits_issue_33(spec, policy: str, results: Path) -> bool:
    """Whether a row of `spec` differs from what it was trained on only in issue 33's fields."""
    from gnc_meta.sim.spec import upgrade_spec_json
    from gnc_meta.sim.surfaces import HeightField

    if not isinstance(getattr(spec.sim.observation, "surface", None), HeightField):
        return False
    manifest = json.loads((layout.seed_dir(results, spec.name, policy, 0) / layout.TRAIN_MANIFEST_FILE).read_text())
    changed = sim_differences(upgrade_spec_json(manifest["sim"]), upgrade_spec_json(io.to_jsonable(spec.training_sim)))
    return bool(changed) and all(d.startswith(ISSUE_33_SIM_FIELDS) for d in changed)


def with_trim(reason: str) -> str:
    """A difference list with trim_chunks switched on as well: the training fields sorted by
    name (as train.run_differences lists them), the other keys (sim) after them."""
    parts = reason.split("; ")
    fields = sorted([x for x in parts if ":" in x] + ["trim_chunks: False -> True"])
    return "; ".join(fields + [x for x in parts if ":" not in x])


def test_committed_results_are_up_to_date():
    """A fresh clone's results: the steps of every committed table row are done (nothing
    would retrain or re-evaluate), so the code still accepts what produced them. The exceptions
    are named, and their only difference must be the one named: GRU rows still trained with the
    per-gate weight init, before the authors' stacked draw became the default; the exp3 rows
    awaiting the issue-33 retraining (`awaits_issue_33`: the constraint, terrain and target
    height); and the exp6 rows trained before their critic became the authors' privileged GRU
    (issue 34); both also before their experiments' trimmed update (issue 32). Reproduce
    retrains them all."""
    from gnc_meta.reporting import tables

    another = "trained with another configuration ({})"
    per_gate, critic = "gru_init: per_gate -> stacked", "critic_input: observation -> shaping; critic_recurrent: None -> True"
    results = Path(__file__).resolve().parent.parent / "results"
    stale, checked = [], 0
    for spec in experiments.REGISTRY.values():
        rows = [p for p in tables.evaluated_policies(results, spec.name) if p in spec.policies]
        if not rows or not (results / spec.name / layout.TABLE_MANIFEST_FILE).exists():
            continue
        planned = plan.plan([spec.name], [0], results, policies=rows)
        allowed = set()
        for p in planned:
            if p.step.kind != "train":
                continue
            reasons = {per_gate}
            if awaits_issue_33(spec, p.step.policy, results):
                reasons |= {"sim", f"{per_gate}; sim"}
            if spec.name in ("exp6", "exp6-radar"):
                reasons |= {critic, f"{critic}; {per_gate}"}
            if spec.trim_chunks:  # the sensor experiments' faster update (issue 32), set since
                reasons = {with_trim(r) for r in reasons}
            if p.reason in {another.format(r) for r in reasons}:
                allowed.add(p.step.policy)
        stale += [f"{p.step.id}: {p.reason}" for p in planned if p.todo and p.step.kind != "table"
                  and not (p.step.policy in allowed and (p.step.kind == "train" or p.reason == "after train"))]
        checked += len(planned)
    assert checked and not stale, stale


runner = CliRunner()


@pytest.mark.parametrize("args, says", [
    (["reproduce", "no-such-experiment", "--dry-run"], "unknown experiment"),
    (["reproduce", "--seeds", "x", "--dry-run"], "--seeds"),
    (["reproduce", "--episodes", "0", "--dry-run"], "--episodes"),
    (["reproduce", "--workers", "0", "--dry-run"], "--workers"),
])
def test_bad_input_is_one_line_and_exit_2(args, says, tmp_path):
    result = runner.invoke(app, args + ["--results-dir", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert says in result.output and "Traceback" not in result.output
    assert not any(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize("dry_run", [[], ["--dry-run"]])
def test_too_many_eval_episodes_are_refused_before_ray_starts(tmp_path, monkeypatch, dry_run):
    """Issue 37: --eval-episodes 100000000 started Ray and failed in the worker (and a dry run
    planned it as 443.5 h); now the memory check refuses it in one line, Ray never started."""
    from gnc_meta.common import io

    monkeypatch.setattr(io, "available_memory_bytes", lambda: 16 * 2**30)

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started")

    monkeypatch.setattr(cluster, "start", no_ray)
    result = runner.invoke(app, ["reproduce", SMALL.name, "--eval-episodes", str(10**8), *dry_run,
                                 "--results-dir", str(tmp_path)])
    assert result.exit_code == 2, (result.output, result.exception)
    assert "100,000,000 test episodes" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert not any(tmp_path.iterdir())


def test_dry_run_lists_the_trainings_of_new_seeds(tmp_path):
    result = runner.invoke(app, ["reproduce", SMALL.name, "--seeds", "1,2", "--dry-run", "--results-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    for policy in SMALL.policies:
        if policy != "drdv":
            assert f"train {SMALL.name} {policy} seed1" in result.output
            assert f"train {SMALL.name} {policy} seed2" in result.output
    assert not any(tmp_path.iterdir())


def test_ray_missing_is_one_clear_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: import ray raises ImportError
    with pytest.raises(UserError, match=r"pip install -e \".\[cluster\]\""):
        cluster.start(None, 1)


ray = pytest.importorskip("ray", reason="gnc-meta reproduce's Ray tests need pip install -e '.[cluster]'")


def test_unreachable_address_is_one_line_and_exit_2(tmp_path):
    result = subprocess.run([sys.executable, "-m", "gnc_meta", "reproduce", SMALL.name, "--episodes", "30",
                             "--address", "127.0.0.1:9", "--results-dir", str(tmp_path)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stdout + result.stderr
    assert "127.0.0.1:9" in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not any(tmp_path.iterdir())


KILL_EPISODES = 1200  # 40 updates: a checkpoint at update 20, then time to kill the worker


def _worker_pids() -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(b"ray::_remote_step"):
                    pids.append(int(entry.name))
            except OSError:
                pass
    return pids


def _curve(path: Path) -> pd.DataFrame:
    timing = ["update_s"]
    return pd.read_csv(path).drop(columns=timing)


def test_killed_worker_is_retried_and_resumes_exactly(tmp_path):
    """Kill the Ray worker mid-training: Ray reruns the task, which resumes the checkpoint;
    the result equals an uninterrupted training of the same row."""
    killed_dir, reference_dir = tmp_path / "killed", tmp_path / "reference"
    step = plan.Step("train", SMALL.name, CHEAP, 0, train_episodes=KILL_EPISODES)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    driver = subprocess.Popen([sys.executable, "-m", "gnc_meta", "reproduce", SMALL.name, "-p", CHEAP, "--workers", "1",
                               "--episodes", str(KILL_EPISODES), "--eval-episodes", str(TEST_EPISODES),
                               "--results-dir", str(killed_dir)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    checkpoint = layout.seed_dir(killed_dir, SMALL.name, CHEAP) / layout.CHECKPOINT_FILE
    killed = []

    def kill_when_checkpointed():
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and driver.poll() is None:
            if checkpoint.exists() and (pids := _worker_pids()):
                for pid in pids:
                    os.kill(pid, signal.SIGKILL)
                killed.extend(pids)
                return
            time.sleep(0.05)

    watcher = threading.Thread(target=kill_when_checkpointed)
    watcher.start()
    cluster.execute_step(step, reference_dir)  # meanwhile, on the other core
    watcher.join()
    output, _ = driver.communicate(timeout=900)
    assert killed, output
    assert driver.returncode == 0, output
    assert "resumed from update" in output, output
    a = layout.seed_dir(killed_dir, SMALL.name, CHEAP)
    b = layout.seed_dir(reference_dir, SMALL.name, CHEAP)
    pd.testing.assert_frame_equal(_curve(a / layout.CURVE_FILE), _curve(b / layout.CURVE_FILE))
    weights_a = torch.load(a / layout.POLICY_FILE, weights_only=False)["policy"]
    weights_b = torch.load(b / layout.POLICY_FILE, weights_only=False)["policy"]
    assert weights_a.keys() == weights_b.keys()
    assert all(torch.equal(weights_a[k], weights_b[k]) for k in weights_a)
    assert (layout.table_path(killed_dir, SMALL.name, layout.TABLE_CSV_FILE)).exists()


def test_a_failed_step_skips_its_dependents_and_the_rest_go_on(tmp_path):
    """An evaluation with no policy to load fails; the table that needs it is skipped, the
    other evaluation runs."""
    broken = plan.Step("evaluate", SMALL.name, CHEAP, 0, test_episodes=TEST_EPISODES)  # never trained
    fine = plan.Step("evaluate", SMALL.name, "drdv", 0, test_episodes=TEST_EPISODES)
    table = plan.Step("table", SMALL.name, needs=(broken.id, fine.id))
    planned = [plan.Planned(s, "run", "test", 1.0) for s in (broken, fine, table)]
    events = []
    outcome = cluster.run(planned, tmp_path, cluster.start(None, 1), on_event=events.append)
    assert outcome[fine.id] == "done"
    assert outcome[broken.id].startswith("failed") and "train" in outcome[broken.id]
    assert outcome[table.id] == f"skipped: {broken.id} did not finish"
    assert (layout.row_dir(tmp_path, SMALL.name, "drdv") / layout.SUMMARY_FILE).exists()
    assert {e.kind for e in events if e.step == fine.id} >= {"queued", "start", "done"}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc (Linux)")
def test_ray_processes_of_a_killed_reproduce_are_stopped_on_the_next_start(tmp_path, monkeypatch):
    """A driver killed with SIGKILL leaves Ray's agents running: the next start stops the
    processes its record names (pid and start time, so a reused pid is never touched), and
    leaves alone those of a reproduce still running."""
    import subprocess

    monkeypatch.setattr(cluster, "_ray_records", lambda: tmp_path)
    dead_driver = subprocess.Popen(["sleep", "0"])
    dead_driver.wait()
    orphan = subprocess.Popen(["sleep", "60"])
    bystander = subprocess.Popen(["sleep", "60"])
    try:
        started = cluster._start_time(orphan.pid)
        (tmp_path / "1.json").write_text(json.dumps({"driver": [dead_driver.pid, "0"],
                                                     "processes": [[orphan.pid, started], [bystander.pid, "1"]]}))
        me = os.getpid()
        (tmp_path / f"{me}.json").write_text(json.dumps({"driver": [me, cluster._start_time(me)],
                                                         "processes": [[bystander.pid, cluster._start_time(bystander.pid)]]}))
        assert cluster.stop_leftovers() == 1
        assert orphan.wait(timeout=10) == -signal.SIGKILL
        assert bystander.poll() is None  # another start time (a reused pid), and a live driver's process
        assert sorted(p.name for p in tmp_path.iterdir()) == [f"{me}.json"]
    finally:
        for p in (orphan, bystander):
            p.kill()
            p.wait()
