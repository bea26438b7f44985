"""Faults: interruptions, bad input, corrupt files, full disks, concurrent writers.

What is promised: an interrupted training resumes to the uninterrupted run bit for bit;
bad input and I/O failures get one line and exit code 2, never a traceback; a result set
is never seen half-written or mixed. Trainings here are tiny (60 updates of 2 episodes)."""

from __future__ import annotations

import errno
import gzip
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from cli_helpers import assert_ok, assert_user_error, invoke, run_script

from gnc_meta import evaluation, experiments
from gnc_meta.cli.rows import run_app
from gnc_meta.common import io, layout
from gnc_meta.envs import register_envs
from gnc_meta.experiments.variants import SIM_OPTIONS
from gnc_meta.guidance.catalog import PolicyId
from gnc_meta.guidance.networks import ObsScaler, PolicyNet, save_policy
from gnc_meta.learning import train as train_mod
from gnc_meta.learning.ppo import PPO, TrainConfig

REPO = Path(__file__).resolve().parent.parent
SPEC = next(s for s in experiments.REGISTRY.values() if s.sim.asteroid is None)  # a Mars experiment
# SPEC with a 20 s time limit, so that a training of 60 updates takes seconds.
FAST = replace(SPEC, sim=replace(SPEC.sim, termination=replace(SPEC.sim.termination, time_limit_s=20.0)),
               train_sim=None)
DRDV_SPEC = next(s for s in experiments.REGISTRY.values() if s.drdv is not None)
TUNED_SPEC = next(s for s in experiments.REGISTRY.values() if s.drdv is not None and s.sim.asteroid is not None)
MLP = PolicyId("mlp")
TINY = TrainConfig(episodes=120, episodes_per_update=2, recurrent=False, policy_epochs=1, value_epochs=1)
TIMING = ("update_s",)  # learning-curve columns that depend on the machine, not the run


def train_tiny(results: Path, **kwargs):
    return train_mod.train(FAST, MLP, kwargs.pop("cfg", TINY), 0, results, **kwargs)


def weights(results: Path) -> dict:
    return torch.load(results / FAST.name / "mlp" / "policy.pt", map_location="cpu", weights_only=False)["policy"]


def curve(results: Path) -> pd.DataFrame:
    return pd.read_csv(results / FAST.name / "mlp" / "learning_curve.csv").drop(columns=list(TIMING))


def checkpoint(results: Path) -> dict:
    return torch.load(results / FAST.name / "mlp" / "checkpoint.pt", map_location="cpu", weights_only=False)


def assert_same_training(results: Path, reference: Path):
    ours, ref = weights(results), weights(reference)
    assert ours.keys() == ref.keys()
    for key in ref:
        assert torch.equal(ours[key], ref[key]), key
    pd.testing.assert_frame_equal(curve(results), curve(reference))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted tiny training."""
    results = tmp_path_factory.mktemp("reference")
    assert train_tiny(results).updates == TINY.updates == 60
    return results


# ----- 1, 2: interrupted trainings resume bit for bit ----------------------------

SCRIPT = f"""
import sys
from dataclasses import replace
from pathlib import Path
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_faults import FAST, MLP, TINY
from gnc_meta.learning import train as train_mod
train_mod.train(FAST, MLP, replace(TINY, checkpoint_every=3), 0, Path(sys.argv[1]), resume=True,
                on_update=lambda row: print(row["update"], flush=True))
"""


def signal_at(script: Path, results: Path, target: int, sig: int, rng: random.Random) -> int:
    """Resume the tiny training in a child and send it `sig` at a random moment of the
    update after `target`; the last update the child reported."""
    child = subprocess.Popen([sys.executable, str(script), str(results)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    last = 0
    for line in child.stdout:
        last = int(line)
        if last >= target:
            time.sleep(rng.uniform(0, 0.3))
            child.send_signal(sig)
            break
    rest = child.stdout.read()
    child.wait(timeout=60)
    assert child.returncode != 0, "the training ended before the signal"
    return max([last] + [int(line) for line in rest.split()])


def test_interruptions_at_any_point_resume_bit_for_bit(tmp_path, monkeypatch, reference):
    """One 60-update training, interrupted four times and resumed each time:
    1. Ctrl-C while update 7 is being applied: the update is finished, saved, and training stops.
    2. A crash in update 12, with time-based checkpoints after every update (the interval
       shrunk to 0, `checkpoint_every` out of the way): only the update in progress is lost.
    3. SIGINT at a random moment (a child process): nothing is lost.
    4. kill -9 at a random moment: what is lost is since the last checkpoint.
    The last resume gives the uninterrupted run's weights and learning curve bit for bit."""
    real_update = PPO.update
    calls = []

    def update_with_ctrl_c(self, rollout, **options):
        calls.append(1)
        if len(calls) == 7:
            os.kill(os.getpid(), signal.SIGINT)
        return real_update(self, rollout, **options)

    monkeypatch.setattr(PPO, "update", update_with_ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        train_tiny(tmp_path)
    saved = checkpoint(tmp_path)
    assert saved["update"] == 7 and not saved["finished"] and len(saved["curve"]) == 7
    monkeypatch.setattr(PPO, "update", real_update)

    with monkeypatch.context() as patch:
        patch.setattr(train_mod, "CHECKPOINT_INTERVAL_S", 0.0)

        def crash(row):
            if row["update"] == 12:
                raise RuntimeError("power cut")

        with pytest.raises(RuntimeError, match="power cut"):
            train_tiny(tmp_path, cfg=replace(TINY, checkpoint_every=10**6), resume=True, on_update=crash)
        assert checkpoint(tmp_path)["update"] == 11

    rng = random.Random()
    seed = rng.randrange(10**6)
    rng.seed(seed)  # in the messages below, to replay a failure
    script = tmp_path / "train_tiny.py"
    script.write_text(SCRIPT)
    reported = signal_at(script, tmp_path, rng.randint(12, 30), signal.SIGINT, rng)
    stopped = checkpoint(tmp_path)["update"]
    assert stopped in (reported, reported + 1), seed
    killed_at = signal_at(script, tmp_path, rng.randint(stopped + 1, 55), signal.SIGKILL, rng)
    assert stopped <= checkpoint(tmp_path)["update"] <= killed_at, seed
    train_tiny(tmp_path, resume=True)
    assert_same_training(tmp_path, reference)


def test_a_resume_runs_with_the_trainings_own_thread_count(tmp_path):
    """Started with one torch thread, crashed, resumed from a process using two: the resume
    says it runs with one (on some CPUs the matrix products' last bits depend on the count)
    and gives the one-thread uninterrupted run bit for bit; the caller's count is restored."""
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        reference = tmp_path / "reference"
        train_tiny(reference)

        def crash(row):
            if row["update"] == 20:
                raise RuntimeError("power cut")

        interrupted = tmp_path / "interrupted"
        with pytest.raises(RuntimeError, match="power cut"):
            train_tiny(interrupted, cfg=replace(TINY, checkpoint_every=5), on_update=crash)
        torch.set_num_threads(2)
        with pytest.warns(UserWarning, match="resuming with 1 torch thread"):
            train_tiny(interrupted, cfg=replace(TINY, checkpoint_every=5), resume=True)
        assert torch.get_num_threads() == 2
        assert_same_training(interrupted, reference)
    finally:
        torch.set_num_threads(before)


class Killed(Exception):
    """A kill -9 between two of a finishing training's writes."""


@pytest.mark.parametrize("window", ["before policy.pt", "before train_manifest.json", "before the finished mark"])
def test_a_kill_while_a_training_finishes_leaves_it_unfinished(tmp_path, monkeypatch, window, reference):
    """The last writes of a training are the state, policy.pt, train_manifest.json and then the
    checkpoint marked finished. Killed between any two, the row is unfinished: evaluate and a
    plain train refuse it (one line), and --resume completes it as the uninterrupted run."""
    from gnc_meta.controllers import PolicyNotAvailable, load_controller

    real_policy, real_json, real_tensors = train_mod.save_policy, train_mod.io.write_json, train_mod.save_tensors
    with monkeypatch.context() as patch:
        if window == "before policy.pt":
            patch.setattr(train_mod, "save_policy", lambda *a, **k: (_ for _ in ()).throw(Killed()))
        elif window == "before train_manifest.json":
            patch.setattr(train_mod.io, "write_json", lambda path, data: (_ for _ in ()).throw(Killed())
                          if path.name == layout.TRAIN_MANIFEST_FILE else real_json(path, data))
        else:
            patch.setattr(train_mod, "save_tensors", lambda path, state: (_ for _ in ()).throw(Killed())
                          if state.get("finished") else real_tensors(path, state))
        with pytest.raises(Killed):
            train_tiny(tmp_path)
    saved = checkpoint(tmp_path)
    assert saved["update"] == TINY.updates and not saved["finished"]
    if (tmp_path / FAST.name / "mlp" / layout.POLICY_FILE).exists():  # the killed run wrote it
        with pytest.raises(PolicyNotAvailable, match="unfinished.*--resume"):
            load_controller(FAST, MLP, tmp_path)
    with pytest.raises(train_mod.CheckpointError, match="unfinished"):
        train_tiny(tmp_path)
    assert not train_tiny(tmp_path, resume=True).skipped
    assert_same_training(tmp_path, reference)
    assert checkpoint(tmp_path)["finished"]
    load_controller(FAST, MLP, tmp_path)  # now the row's result
    assert (real_policy, real_json, real_tensors) == (train_mod.save_policy, train_mod.io.write_json,
                                                      train_mod.save_tensors)


def test_identical_trainings_write_identical_files(tmp_path, reference):
    """policy.pt bytes (and so their recorded sha256) depend only on what they hold."""
    train_tiny(tmp_path)
    for name in (layout.POLICY_FILE,):
        assert (tmp_path / FAST.name / "mlp" / name).read_bytes() == (reference / FAST.name / "mlp" / name).read_bytes()


def test_a_short_training_killed_before_its_first_checkpoint(tmp_path):
    """Killed before its first checkpoint (a minute, or checkpoint_every updates): --resume
    says there is nothing to resume."""
    def crash(row):
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        train_tiny(tmp_path, on_update=crash)
    assert not (tmp_path / FAST.name / "mlp" / "checkpoint.pt").exists()
    assert_user_error(invoke("train", FAST.name, "--policy", "mlp", "--resume", "--results-dir", tmp_path),
                      "nothing to resume")


# ----- 6: --resume / --restart ---------------------------------------------------

def test_resume_and_restart_together_are_refused(tmp_path):
    assert_ok(invoke("train", SPEC.name, "--policy", "mlp", "--episodes", 30, "--results-dir", tmp_path))
    before = (tmp_path / SPEC.name / "mlp" / "checkpoint.pt").read_bytes()
    for command in (("train", SPEC.name, "--policy", "mlp"), ("run", SPEC.name, "--policy", "mlp")):
        assert_user_error(invoke(*command, "--episodes", 30, "--resume", "--restart", "--results-dir", tmp_path),
                          "--resume", "--restart")
    assert (tmp_path / SPEC.name / "mlp" / "checkpoint.pt").read_bytes() == before


def test_resume_with_no_checkpoint_leaves_no_directory(tmp_path):
    results = tmp_path / "results"
    assert_user_error(invoke("train", SPEC.name, "--policy", "mlp", "--resume", "--results-dir", results),
                      "nothing to resume")
    assert not results.exists()


def test_a_resume_never_undoes_updates_and_keeps_its_own_budget(tmp_path):
    """--resume with an --episodes below what the checkpoint has trained is refused (it
    would end a training with a manifest that misstates its budget); --resume without
    --episodes continues to the budget the training started with, not the experiment's."""
    with pytest.raises(KeyboardInterrupt):  # interrupted after 30 of 60 updates, checkpointed
        train_tiny(tmp_path, cfg=replace(TINY, checkpoint_every=10),
                   on_update=lambda row: (_ for _ in ()).throw(KeyboardInterrupt) if row["update"] == 30 else None)
    assert checkpoint(tmp_path)["update"] == 30
    with pytest.raises(train_mod.CheckpointError, match="more than --episodes"):
        train_tiny(tmp_path, cfg=replace(TINY, episodes=20), resume=True)
    assert checkpoint(tmp_path)["update"] == 30  # untouched
    assert train_mod.started_budget(tmp_path, FAST, MLP, 0) == TINY.episodes
    assert train_mod.started_budget(tmp_path, FAST, MLP, 1) is None  # no checkpoint of seed 1


def test_bracketed_text_in_an_error_is_printed_as_written(tmp_path):
    """Error lines are printed through rich: text in [brackets] (a library's message, a path)
    must come out as written, not be taken for markup and dropped."""
    weird = tmp_path / "[bold]x"
    weird.write_text("")  # a file where a results directory should be
    message = assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 5, "--results-dir", weird))
    assert "[bold]x" in message


def test_too_many_threads_are_refused_up_front(tmp_path):
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    for command in (("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 5), ("train", SPEC.name, "--policy", "mlp")):
        assert_user_error(invoke(*command, "--threads", cores + 1, "--results-dir", tmp_path), "--threads")
        assert_user_error(invoke(*command, "--threads", 100_000, "--results-dir", tmp_path), "--threads")


def test_results_that_cannot_be_written_are_refused_before_the_work(tmp_path, monkeypatch):
    """A row directory that is a file, a --results-dir that is a file: refused before any
    episode runs or any grid is tuned, not after."""
    def no_work(*args, **kwargs):
        raise AssertionError("the work ran before the results directory was checked")

    monkeypatch.setattr(evaluation, "run_episodes", no_work)
    (tmp_path / DRDV_SPEC.name).write_text("")  # where the experiment's directory should be
    assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 5, "--results-dir", tmp_path),
                      DRDV_SPEC.name)
    assert_user_error(invoke("run", DRDV_SPEC.name, "--policy", "drdv", "--eval-episodes", 5,
                             "--results-dir", tmp_path), DRDV_SPEC.name)
    from gnc_meta import tuning

    monkeypatch.setattr(tuning, "tune", no_work)
    afile = tmp_path / "afile"
    afile.write_text("")
    assert_user_error(invoke("tune-drdv", TUNED_SPEC.name, "-n", 2, "--results-dir", afile), "afile")
    for command in (("table", DRDV_SPEC.name), ("report", DRDV_SPEC.name)):
        assert_user_error(invoke(*command, "--results-dir", afile), "is a file")


def test_a_run_checks_its_test_size_before_training(tmp_path, monkeypatch):
    monkeypatch.setattr(train_mod, "train", lambda *a, **k: pytest.fail("trained before checking --eval-episodes"))
    assert_user_error(invoke("run", SPEC.name, "--policy", "mlp", "--episodes", 10, "--eval-episodes", 10**12,
                             "--results-dir", tmp_path), "memory")


@pytest.mark.parametrize("high", ["inf", "nan"])
def test_tuning_bounds_must_be_finite(tmp_path, high):
    assert_user_error(invoke("tune-drdv", TUNED_SPEC.name, "-n", 2, "--high", high, "--results-dir", tmp_path),
                      "--high")


def test_hints_keep_the_results_directory(tmp_path):
    """A suggested command acts on the same results: it carries a non-default --results-dir."""
    message = assert_user_error(invoke("evaluate", SPEC.name, "-p", "mlp", "-n", 5, "--results-dir", tmp_path))
    assert f"gnc-meta train {SPEC.name} --policy mlp --results-dir {tmp_path}" in message


# ----- 3: non-finite and out-of-range values ------------------------------------

def save_policy_file(results: Path, spec, obs_dim: int | None = None, nan: bool = False, pid: PolicyId = MLP):
    obs_dim = obs_dim or spec.sim.obs_dim
    net, scaler = PolicyNet(obs_dim, 3, recurrent=pid.kind == "gru"), ObsScaler(obs_dim)
    if nan:
        with torch.no_grad():
            next(p for p in net.parameters() if p.dim() == 2)[0, 0] = float("nan")
    path = results / spec.name / pid.name / "policy.pt"
    save_policy(path, net, scaler, pid, obs_dim, 3)
    return path


def test_policy_with_nan_weights_is_refused(tmp_path):
    save_policy_file(tmp_path, SPEC, nan=True)
    assert_user_error(invoke("evaluate", SPEC.name, "-p", "mlp", "-n", 5, "--results-dir", tmp_path),
                      "non-finite", "retrain")
    assert not (tmp_path / SPEC.name / "mlp" / "summary.json").exists()


@pytest.mark.parametrize("mismatch", ["observations", "policy", "weights"])
def test_mismatched_policy_file_is_refused(tmp_path, mismatch):
    """A policy file for other observations, another policy's file, weights of another network."""
    if mismatch == "observations":
        save_policy_file(tmp_path, SPEC, obs_dim=SPEC.sim.obs_dim + 2)
    else:
        path = save_policy_file(tmp_path, SPEC, pid=PolicyId("gru", 20))
        (tmp_path / SPEC.name / "mlp").mkdir()
        path = path.rename(tmp_path / SPEC.name / "mlp" / "policy.pt")
        if mismatch == "weights":  # an MLP file holding GRU weights: torch's error runs over lines
            payload = torch.load(path, weights_only=False)
            payload["kind"], payload["steps"] = "mlp", None
            torch.save(payload, path)
    assert_user_error(invoke("evaluate", SPEC.name, "-p", "mlp", "-n", 5, "--results-dir", tmp_path),
                      "policy.pt", "retrain")


def test_summary_json_is_strict():
    text = io.json_text({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf")}, "e": 0.5})

    def reject(constant):
        raise ValueError(constant)

    assert json.loads(text, parse_constant=reject) == {"a": None, "b": [1.0, None], "c": {"d": None}, "e": 0.5}


def run_options():
    """(run subcommand, option) for every physics option a `run` subcommand has."""
    for command in run_app.registered_commands:
        for key in command.callback.__signature__.parameters:
            if key in SIM_OPTIONS:
                yield command.name, key


# Every value must be refused: a valid one would start a whole `run`.
def bad_values(key: str) -> list[str]:
    """Values outside the option's own range (SimOption low/high); for a range option each end
    alone, a reversed range and a single number; for a choice, words it does not know."""
    option = SIM_OPTIONS[key]
    if option.kind == "choice":
        return ["nan", "1", "", "x" + option.choices[0]]
    below = [f"{option.low - 0.5:g}"] + ([] if option.low_inclusive else [f"{option.low:g}"])
    above = [f"{option.high + 0.5:g}"] if option.high != float("inf") else []
    negative = ["-1"] if -1 < option.low or (-1 == option.low and not option.low_inclusive) else []
    numbers = ["nan", "inf", "-inf"] + negative + below + above + ([f"{max(option.low, 0) + 0.5:g}"] if option.whole else [])
    if option.kind == "range":
        good = f"{option.low + 1:g}"
        return [f"{v}..{good}" for v in numbers] + [f"{good}..{v}" for v in numbers] + [good, f"{good}..{option.low + 0.5:g}"]
    return numbers


def good_value(key: str):
    """A valid value of an option that is none of the experiments' own."""
    option = SIM_OPTIONS[key]
    if option.kind == "choice":
        return option.choices[-1]
    if option.kind == "range":
        return (2.0, 3.0)
    return {"failure_prob": 0.25, "dtm_seam_x_m": 5250.0}.get(key, 3.0)


NOT_A_VALUE = {"number": "number", "range": "LOW..HIGH", "choice": "one of"}  # what `@key=abc` is told


BAD_VALUES = {key: bad_values(key) for key in SIM_OPTIONS}


@pytest.mark.parametrize("command, key", list(run_options()))
def test_run_physics_options_are_range_checked(tmp_path, command, key):
    option = "--" + key.replace("_", "-")
    for value in BAD_VALUES[key]:
        assert_user_error(invoke("run", command, f"{option}={value}", "--results-dir", tmp_path), option)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("key", list(SIM_OPTIONS))
def test_variants_are_range_checked(tmp_path, key):
    spec = next(s for s in experiments.REGISTRY.values() if key in s.options)
    for value in BAD_VALUES[key]:
        name = f"{spec.name}@{key}={value}"
        assert_user_error(invoke("evaluate", name, "-p", "mlp", "-n", 5, "--results-dir", tmp_path), key)
    assert_user_error(invoke("evaluate", f"{spec.name}@{key}=abc", "--results-dir", tmp_path),
                      NOT_A_VALUE[SIM_OPTIONS[key].kind])
    assert not any(tmp_path.iterdir())


def test_a_variant_gives_each_option_once(tmp_path):
    """NAME@k=a,k=b is refused rather than quietly taken as k=b."""
    from gnc_meta.experiments.variants import variant

    spec = next(s for s in experiments.REGISTRY.values() if s.options)
    key = next(iter(spec.options))
    once = variant(spec, **{key: good_value(key)}).name  # a valid value, as in the round trip
    experiments.get_variant(once)
    assert_user_error(invoke("table", f"{once},{once.partition('@')[2]}", "--results-dir", tmp_path), "twice")


def test_a_variant_needs_an_option_of_its_experiment(tmp_path):
    without = next(s for s in experiments.REGISTRY.values() if not s.options and s.drdv is not None)
    key = next(iter(SIM_OPTIONS))
    assert_user_error(invoke("evaluate", f"{without.name}@{key}=2", "-p", "drdv", "-n", 5, "--results-dir", tmp_path),
                      "bad variant", without.name)


@pytest.mark.parametrize("key", list(SIM_OPTIONS))
def test_variant_names_round_trip(key):
    """The name `run --OPTION V` gives its results is accepted back, as the same physics."""
    from gnc_meta.experiments.variants import variant

    spec = next(s for s in experiments.REGISTRY.values() if key in s.options)
    value = good_value(key)  # none is an experiment's own value
    changed = variant(spec, **{key: value})
    assert changed.name == f"{spec.name}@{key}={SIM_OPTIONS[key].text(value)}"
    back = experiments.get_variant(changed.name)
    assert back.sim == changed.sim and back.training_sim == changed.training_sim and back.sim != spec.sim


@pytest.mark.parametrize("key", [key for key, option in SIM_OPTIONS.items() if option.kind == "number"])
def test_variant_names_keep_every_digit(key):
    """A value that %g would round (seed 1234563 to 1.23456e+06, 3.000003 to 3) keeps its digits
    in the name, so the name reads back as the same physics and not a neighbour's."""
    from gnc_meta.experiments.variants import variant

    spec = next(s for s in experiments.REGISTRY.values() if key in s.options)
    option, value = SIM_OPTIONS[key], good_value(key)
    value = value + 1234560 if option.whole else value * (1 + 1e-6)
    changed = variant(spec, **{key: value})
    assert changed.name == f"{spec.name}@{key}={SIM_OPTIONS[key].text(value)}"
    assert float(changed.name.rsplit("=", 1)[1]) == value
    assert experiments.get_variant(changed.name).sim == changed.sim


@pytest.mark.parametrize("seed", [-1, 2**63, 2**64, 10**30])
@pytest.mark.parametrize("command", [("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 5),
                                     ("train", SPEC.name, "--policy", "mlp", "--episodes", 30),
                                     ("run", SPEC.name, "--policy", "mlp", "--episodes", 30)])
def test_seed_limits(tmp_path, command, seed):
    assert_user_error(invoke(*command, "--seed", seed, "--results-dir", tmp_path), "--seed")
    assert not (tmp_path / SPEC.name).exists()


def test_largest_seed_works(tmp_path):
    assert_ok(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 3, "--seed", 2**63 - 1, "--results-dir", tmp_path))


# ----- 4: memory, disk full, corrupt files ---------------------------------------

@pytest.mark.parametrize("episodes", [10**9, 10**12])
def test_huge_episode_counts_are_refused_up_front(tmp_path, episodes):
    started = time.perf_counter()
    assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", episodes, "--results-dir", tmp_path),
                      "memory", "at most")
    # plot draws its episodes from a test set of that size, so the same limit holds
    assert_user_error(invoke("plot", DRDV_SPEC.name, "--policy", "drdv", "--test-episodes", episodes,
                             "--results-dir", tmp_path), "memory", "at most")
    # a training budget that large is a typo (decades of CPU), refused before anything starts
    assert_user_error(invoke("train", SPEC.name, "--policy", "mlp", "--episodes", episodes * 1000,
                             "--results-dir", tmp_path), "--episodes")
    assert not (tmp_path / SPEC.name).exists()
    assert time.perf_counter() - started < 10


@pytest.mark.parametrize("name", list(experiments.REGISTRY))
def test_memory_estimate_covers_the_simulators_buffers(name):
    """The estimate holds the path the simulator stores per episode (most of a Mars episode's
    memory) plus the ~2.2 kB measured for the rest (peak RSS over 20,000 to 200,000 episodes)."""
    from gnc_meta.sim.lander import LanderSim

    spec = experiments.REGISTRY[name].sim
    sim = LanderSim(spec, 4, torch.Generator().manual_seed(0))
    path_bytes = sim.path.nbytes / 4 if sim.path is not None else 0
    assert evaluation.bytes_per_episode(spec) >= path_bytes + 2_200


def no_temporaries(root: Path) -> bool:
    return not list(root.rglob(f"*{io.TMP_SUFFIX}"))


def test_disk_full_during_evaluate(tmp_path, monkeypatch):
    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)
    message = assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 5, "--results-dir", tmp_path),
                                "No space left on device")
    assert layout.EPISODES_FILE in message or layout.SUMMARY_FILE in message
    assert not (tmp_path / DRDV_SPEC.name / "drdv" / "summary.json").exists()
    assert no_temporaries(tmp_path)


def test_disk_full_during_train(tmp_path, monkeypatch):
    def full(obj, path, *args, **kwargs):
        raise RuntimeError("[enforce fail at inline_container.cc:626] . PytorchStreamWriter failed writing file")

    monkeypatch.setattr(torch, "save", full)
    assert_user_error(invoke("train", SPEC.name, "--policy", "mlp", "--episodes", 30, "--results-dir", tmp_path),
                      "checkpoint.pt", "disk space")
    assert no_temporaries(tmp_path)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    results = tmp_path_factory.mktemp("evaluated")
    assert_ok(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--results-dir", results))
    return results


CORRUPT = [b"{\"episodes\": 20, \"position_m\": {\"mean\": 1", b"\x00\xff garbage", b"[]",
           b"{\"episodes\": 20, \"position_m\": {\"mean\": 1, \"sigma\": 0, \"max\": 2}}", b"NaN"]


@pytest.mark.parametrize("content", CORRUPT)
def test_corrupt_summary(tmp_path, evaluated, content):
    import shutil

    shutil.copytree(evaluated, tmp_path / "r")
    (tmp_path / "r" / DRDV_SPEC.name / "drdv" / "summary.json").write_bytes(content)
    assert_user_error(invoke("table", DRDV_SPEC.name, "--results-dir", tmp_path / "r"), "summary.json", "evaluate")


def test_corrupt_train_manifest(tmp_path, evaluated):
    """The tables read each row's train manifest (for a note): a truncated one is one line."""
    import shutil

    shutil.copytree(evaluated, tmp_path / "r")
    (tmp_path / "r" / DRDV_SPEC.name / "drdv" / "train_manifest.json").write_bytes(b"{\"train\": {\"recu")
    for args in ((), ("--csv",), ("--seeds",)):
        assert_user_error(invoke("table", DRDV_SPEC.name, *args, "--results-dir", tmp_path / "r"),
                          "train_manifest.json")


@pytest.mark.parametrize("content", [b"{not json", b"{}", b"{\"best_gravity_mps2\": \"x\"}",
                                     b"{\"best_gravity_mps2\": -1}"])
def test_corrupt_tuning(tmp_path, content):
    path = tmp_path / TUNED_SPEC.name / "drdv" / "tuning.json"
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    assert_user_error(invoke("evaluate", TUNED_SPEC.name, "-p", "drdv", "-n", 5, "--results-dir", tmp_path),
                      "tuning.json", "tune-drdv")


@pytest.mark.parametrize("content", [b"", b"update,episodes\n1,2\n", b"\x00\x01\x02", b"a,b\n\"unclosed\n",
                                     b"update,episodes,r_mean,r_sigma,r_max,v_mean,v_sigma,v_max\n1,x,1,1,1,1,1,1\n"])
def test_corrupt_learning_curve(tmp_path, content):
    save_policy_file(tmp_path, SPEC)
    (tmp_path / SPEC.name / "mlp" / "learning_curve.csv").write_bytes(content)
    assert_user_error(invoke("plot", SPEC.name, "--policy", "mlp", "--results-dir", tmp_path), "learning_curve.csv")


# ----- 5, 9: result sets, temporaries, concurrent writers ------------------------

def test_a_kill_between_files_never_leaves_a_mixed_set(tmp_path, evaluated, monkeypatch):
    """The issue's case: a kill after the seed-7 episodes are in place, before the rest. The
    summary that says "evaluated" is gone until a whole set is written: no seed-0 summary
    beside seed-7 episodes. A complete set's manifest records the hashes of the others."""
    import shutil

    results = tmp_path / "r"
    shutil.copytree(evaluated, results)
    out = results / DRDV_SPEC.name / "drdv"
    manifest = json.loads((out / layout.MANIFEST_FILE).read_text())
    for name in (layout.EPISODES_FILE, layout.SUMMARY_FILE):
        assert manifest["files"][name] == io.sha256((out / name).read_bytes())

    real_rename, renamed = io._rename, []

    def killed_after_first(tmp, path):
        if renamed:
            raise KeyboardInterrupt  # what a kill does to the rest of the writes
        renamed.append(path.name)
        real_rename(tmp, path)

    monkeypatch.setattr(io, "_rename", killed_after_first)
    invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--seed", 7, "--results-dir", results)
    monkeypatch.setattr(io, "_rename", real_rename)
    assert renamed == [layout.EPISODES_FILE]
    assert not (out / layout.SUMMARY_FILE).exists()
    assert_user_error(invoke("table", DRDV_SPEC.name, "--results-dir", results), "nothing evaluated")

    (out / ".summary.json.left-by-a-kill.tmp").write_text("{")  # what kill -9 leaves
    assert_ok(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--seed", 7, "--results-dir", results))
    assert no_temporaries(results)
    manifest = json.loads((out / layout.MANIFEST_FILE).read_text())
    assert manifest["seed"] == 7
    assert manifest["files"][layout.SUMMARY_FILE] == io.sha256((out / layout.SUMMARY_FILE).read_bytes())
    assert manifest["files"][layout.EPISODES_FILE] == io.sha256((out / layout.EPISODES_FILE).read_bytes())


def test_concurrent_writers_are_refused(tmp_path, evaluated):
    import shutil

    results = tmp_path / "r"
    shutil.copytree(evaluated, results)
    out = results / DRDV_SPEC.name / "drdv"
    before = (out / layout.SUMMARY_FILE).read_bytes()
    with io.dir_lock(out):  # another command is writing here
        assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--seed", 3,
                                 "--results-dir", results), "in use")
        mlp_dir = results / SPEC.name / "mlp"
        mlp_dir.mkdir(parents=True)
        with io.dir_lock(mlp_dir):
            assert_user_error(invoke("train", SPEC.name, "--policy", "mlp", "--episodes", 30,
                                     "--results-dir", results), "in use")
    assert (out / layout.SUMMARY_FILE).read_bytes() == before
    # Released when its holder ends, even by kill -9: no stale lock.
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pathlib import Path; "
                               "from gnc_meta.common import io; l = io.dir_lock(Path(sys.argv[1])); l.__enter__(); "
                               "print('locked', flush=True); time.sleep(60)", str(out)],
                              stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert holder.stdout.readline().strip() == "locked"
    assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--results-dir", results), "in use")
    holder.kill()
    holder.wait()
    assert_ok(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--results-dir", results))


# ----- 7: action fuzzing of every registered Gymnasium env ------------------------

def extreme_actions(rng: np.random.Generator) -> list[np.ndarray]:
    big = np.finfo(np.float64).max
    fixed = [np.zeros(3), np.full(3, big), np.full(3, -big), np.array([big, -big, 1e-308]),
             np.array([1e308, 0.0, 0.0]), np.array([5e-324, -5e-324, 0.0]), np.array([1e155, 1e155, -1e155])]
    return fixed + [rng.standard_normal(3) * 10.0 ** rng.uniform(-300, 307) for _ in range(20)]


@pytest.mark.parametrize("env_id", register_envs())
def test_action_fuzzing_keeps_every_env_finite(env_id):
    import gymnasium

    rng = np.random.default_rng(0)
    env = gymnasium.make(env_id)
    obs, _ = env.reset(seed=0)
    for action in extreme_actions(rng):
        obs, reward, terminated, truncated, _ = env.step(action)
        assert np.isfinite(obs).all() and math.isfinite(reward), (env_id, action)
        if terminated or truncated:
            env.reset()
    for bad in (np.array([np.nan, 0, 0]), np.array([np.inf, 0, 0])):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
    vec = gymnasium.make_vec(env_id, num_envs=4)
    vec.reset(seed=0)
    for _ in range(5):
        actions = np.stack([extreme_actions(rng)[i] for i in rng.integers(0, 27, 4)])
        obs, reward, *_ = vec.step(actions)
        assert np.isfinite(obs).all() and np.isfinite(reward).all(), env_id


def test_small_actions_are_passed_unchanged():
    """The huge-action bound never touches an ordinary command (bit for bit)."""
    from gnc_meta.envs import ACTION_LIMIT, _bounded_action

    a = np.array([[0.3, -1.7, 2.5], [ACTION_LIMIT, -ACTION_LIMIT, 0.0], [1e300, 1.0, 0.0]])
    out = _bounded_action(a, SPEC.sim)
    assert np.array_equal(out[:2], a[:2])
    assert np.abs(out[2]).max() == pytest.approx(ACTION_LIMIT) and out[2, 1] > 0


# ----- 8: scripts/breakdown.py -----------------------------------------------------

def breakdown(capsys, monkeypatch, *args):
    return run_script("breakdown.py", capsys, monkeypatch, *args)


def test_breakdown_bad_bins_and_truncated_file(tmp_path, evaluated, capsys, monkeypatch):
    import shutil

    results = tmp_path / "r"
    shutil.copytree(evaluated, results)
    code, out, err = breakdown(capsys, monkeypatch, DRDV_SPEC.name, "mass0_kg", "--bins", 0, 1e4, "--results-dir", results)
    assert code == 0 and "DR/DV" in out, err
    for bins in ((3, 1), (1,), (0, "nan", 1), (1, 1)):
        code, _, err = breakdown(capsys, monkeypatch, DRDV_SPEC.name, "mass0_kg", "--bins", *bins, "--results-dir", results)
        assert code == 2 and "--bins" in err and len(err.strip().splitlines()) == 1, err
    path = results / DRDV_SPEC.name / "drdv" / layout.EPISODES_FILE
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    code, _, err = breakdown(capsys, monkeypatch, DRDV_SPEC.name, "mass0_kg", "--bins", 0, 1e4, "--results-dir", results)
    assert code == 2 and str(path) in err and len(err.strip().splitlines()) == 1, err
    path.write_bytes(gzip.compress(b"episode,outcome\n0,landed\n"))
    code, _, err = breakdown(capsys, monkeypatch, DRDV_SPEC.name, "mass0_kg", "--bins", 0, 1e4, "--results-dir", results)
    assert code == 2 and "lacks" in err, err


def test_descent_profile_takes_each_episode_at_its_first_step_below_each_altitude():
    import runpy

    profile = runpy.run_path(str(REPO / "scripts" / "descent_profile.py"))["profile"]
    z = np.arange(20.0, -1.0, -1.0)  # 20 m down to 0: the first step below 15 m is at 14 m
    frames = []
    for episode, (sx, sy) in enumerate(((0.1, 0.0), (0.3, -0.2))):
        frame = pd.DataFrame({"episode": episode, "t_s": 20.0 - z, "r_z": z, "r_x": sx * (20 - z),
                              "r_y": sy * (20 - z), "v_x": -sx, "v_y": -sy, "v_z": -1.0})
        frames.append(frame.sample(frac=1.0, random_state=episode))  # the order must not matter
    table = profile(pd.concat(frames), [15.0]).set_index("altitude")
    assert table.loc["15 m", "x_mean_m"] == pytest.approx((0.6 + 1.8) / 2)
    assert table.loc["15 m", "y_mean_m"] == pytest.approx(-0.6)
    assert table.loc["touchdown", "x_mean_m"] == pytest.approx((2.0 + 6.0) / 2)
    assert table.loc["touchdown", "horizontal_m"] == pytest.approx((2.0 + np.hypot(6.0, 4.0)) / 2)
    assert table.loc["touchdown", "vx_mps"] == pytest.approx(-0.2)
    assert list(table["episodes"]) == [2, 2]


def test_descent_profile_tracking_error_is_the_shaping_fields():
    """A lander falling straight down at 2 m/s: above 15 m the field asks for exactly that (error 0);
    below, v_hat = v - (0, 0, -1) gives t_go = z and a target speed 2 (1 - exp(-z / tau2))."""
    import runpy

    script = runpy.run_path(str(REPO / "scripts" / "descent_profile.py"))
    z = np.array([20.0, 10.0, 5.0])
    paths = pd.DataFrame({"episode": 0, "t_s": [0.0, 1.0, 2.0], "r_x": 0.0, "r_y": 0.0, "r_z": z,
                          "v_x": 0.0, "v_y": 0.0, "v_z": -2.0})
    field = experiments.get("exp1").sim.shaping
    expected = [0.0, *(2.0 * np.exp(-z[1:] / field.tau2_s))]
    assert script["tracking_error"](paths, field) == pytest.approx(expected, abs=1e-9)
    table = script["profile"](paths, [15.0], field).set_index("altitude")
    assert table.loc["15 m", "tracking_mps"] == pytest.approx(expected[1])
    assert table.loc["touchdown", "vz_mps"] == -2.0


def test_run_has_one_subcommand_per_experiment_with_its_options():
    from gnc_meta.experiments.variants import SIM_OPTIONS

    commands = {c.name: c for c in run_app.registered_commands}
    assert set(commands) == set(experiments.REGISTRY)
    for name, spec in experiments.REGISTRY.items():
        physics = {k for k in commands[name].callback.__signature__.parameters if k in SIM_OPTIONS}
        assert physics == set(spec.options), name


def test_csv_text_is_pandas_text():
    """episodes.csv.gz is written by io.csv_text: the same bytes pandas writes, for every
    column type an evaluation has and for the values that format specially."""
    frame = pd.DataFrame({
        "episode": np.arange(7), "big": np.array([0, -1, 2**62, 5, 6, 7, 8], dtype=np.int64),
        "x": [0.1, -0.0, float("nan"), float("inf"), -float("inf"), 1e-17, 123456789.0],
        "outcome": ["landed", "timeout", "diverged", "landed", "glideslope", "landed", "landed"],
        "success": [True, False, True, False, True, True, False],
    })
    assert io.csv_text(frame) == frame.to_csv(index=False, float_format="%.6g")
    quoted = frame.assign(outcome=['a,b', 'say "x"', "c", "d", "e", "f", "g"])
    assert io.csv_text(quoted) == quoted.to_csv(index=False, float_format="%.6g")
    assert io.csv_text(frame.iloc[:0]) == frame.iloc[:0].to_csv(index=False, float_format="%.6g")


def test_ctrl_c_says_what_was_saved(tmp_path, monkeypatch):
    """Interrupted before its first checkpoint, a training says nothing was saved; after one,
    it names the update and the --resume command."""
    from gnc_meta.pipeline import stages

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stages, "train_row", interrupted)
    result = invoke("train", SPEC.name, "--policy", "mlp", "--results-dir", tmp_path)
    assert result.exit_code == 130 and "nothing saved" in result.stderr and "Traceback" not in result.output
    row = layout.seed_dir(tmp_path, SPEC.name, "mlp", 0)
    row.mkdir(parents=True)
    train_mod.save_tensors(row / layout.CHECKPOINT_FILE, {"format": "gnc-meta-checkpoint-1", "update": 7,
                                                          "finished": False})
    result = invoke("train", SPEC.name, "--policy", "mlp", "--results-dir", tmp_path)
    assert result.exit_code == 130 and "checkpoint saved at update 7" in result.stderr
    assert f"gnc-meta train {SPEC.name} --policy mlp --resume --results-dir {tmp_path}" in " ".join(result.stderr.split())


def test_an_evaluation_holds_its_rows_lock_from_the_start(tmp_path, evaluated, monkeypatch):
    """A second command on a row is refused at once, not after its episodes have run; the
    command that holds the lock writes its own result set under it."""
    import shutil

    results = tmp_path / "r"
    shutil.copytree(evaluated, results)
    out = results / DRDV_SPEC.name / "drdv"

    def never(*args, **kwargs):
        raise AssertionError("the episodes ran although the row was in use")

    with monkeypatch.context() as patch, io.dir_lock(out):
        patch.setattr(evaluation, "evaluate", never)
        assert_user_error(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--results-dir", results),
                          "in use")
    assert_ok(invoke("evaluate", DRDV_SPEC.name, "-p", "drdv", "-n", 20, "--results-dir", results))
