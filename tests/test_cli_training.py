"""The training side of the command line (run / train / plot / tune-drdv), through typer's
CliRunner. Every call passes --results-dir under a pytest temporary directory; budgets
are a single PPO update (30 episodes) so the file stays fast."""

from __future__ import annotations

import json

import pandas as pd
import pytest
import torch

from cli_helpers import assert_ok, assert_user_error, invoke, runner  # noqa: F401
from gnc_meta import experiments
from gnc_meta.experiments import MARS
from gnc_meta.guidance.catalog import PolicyId
from gnc_meta.learning import train as train_mod



# ----- run: train + evaluate + table -------------------------------------------

@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    results = tmp_path_factory.mktemp("results")
    args = ("run", "mars", "--policy", "mlp", "--episodes", 30, "--eval-episodes", 20, "--results-dir", results)
    first = invoke(*args)
    policy_mtime = (results / "mars" / "mlp" / "policy.pt").stat().st_mtime_ns if first.exit_code == 0 else None
    second = invoke(*args)
    return dict(results=results, first=first, second=second, policy_mtime=policy_mtime)


def test_run_writes_everything(ran):
    assert_ok(ran["first"])
    results = ran["results"]
    out = results / "mars" / "mlp"
    for name in ("policy.pt", "checkpoint.pt", "learning_curve.csv", "train_manifest.json",
                 "summary.json", "manifest.json", "episodes.csv.gz"):
        assert (out / name).is_file(), name
    for name in ("table.csv", "table.tex"):
        assert (results / "mars" / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 20
    manifest = json.loads((out / "train_manifest.json").read_text())
    assert manifest["experiment"] == "mars" and manifest["policy"] == "mlp"
    assert manifest["updates"] == 1 and manifest["episodes"] == 30
    assert manifest["train"]["recurrent"] is False
    # Issue 37: the training's and the evaluation's manifests both record the CPU model and the
    # instruction set torch's kernels use (another kind of CPU changes the last bits).
    from gnc_meta.common import io

    for name in ("train_manifest.json", "manifest.json"):
        environment = json.loads((out / name).read_text())["environment"]
        assert environment["cpu"] == io.cpu_model() and environment["torch_cpu_capability"], (name, environment)
    curve = pd.read_csv(out / "learning_curve.csv")
    assert len(curve) == 1 and curve["update"].tolist() == [1]
    table = pd.read_csv(results / "mars" / "table.csv")
    assert set(table["quantity"]) == {"position", "velocity"}
    assert (table["policy"] == "mlp").sum() == 2
    assert "RL" in (results / "mars" / "table.tex").read_text()
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert ckpt["finished"] is True and ckpt["update"] == 1


def test_run_again_does_not_retrain(ran):
    result = assert_ok(ran["second"])
    assert "not retraining" in result.output
    policy = ran["results"] / "mars" / "mlp" / "policy.pt"
    assert policy.stat().st_mtime_ns == ran["policy_mtime"]


def test_train_gru_then_plot(tmp_path):
    assert_ok(invoke("train", "mars", "--steps", 2, "--episodes", 30, "--results-dir", tmp_path))
    out = tmp_path / "mars" / "gru2"
    assert (out / "policy.pt").is_file() and (out / "learning_curve.csv").is_file()
    manifest = json.loads((out / "train_manifest.json").read_text())
    assert manifest["train"]["recurrent"] is True and manifest["train"]["unroll_steps"] == 2
    assert not (out / "summary.json").exists()  # train does not evaluate
    result = assert_ok(invoke("plot", "mars", "--steps", 2, "--trajectories", 3, "--results-dir", tmp_path))
    for name in ("learning_curve.png", "trajectories.png"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 1000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert name in result.output.replace("\n", "")  # rich wraps long paths at the console width


# ----- bad input: exit code 2, one line ---------------------------------------

@pytest.mark.parametrize("args,needles", [
    (("train", "mars", "--steps", 0), ("--steps", "positive")),
    (("train", "mars", "--steps", -3), ("--steps", "-3")),
    (("run", "exp1", "--steps", 0), ("--steps",)),
    (("train", "exp99", "--policy", "mlp"), ("exp99", *experiments.REGISTRY)),
    (("train", "mars", "--policy", "gru"), ("--steps",)),
    (("train", "mars", "--policy", "mlp", "--steps", 5), ("--steps", "GRU")),
    (("train", "mars"), ("choose a policy",)),
    (("train", "mars", "--policy", "ppo"), ("unknown policy", "ppo")),
    (("train", "mars", "--policy", "drdv"), ("DR/DV",)),
    (("train", "mars", "--policy", "mlp", "--episodes", 0), ("--episodes",)),
    (("run", "mars", "--policy", "mlp", "--episodes", 30, "--eval-episodes", 0), ("--eval-episodes",)),
    (("plot", "mars", "--policy", "mlp"), ("learning curve",)),
    (("plot", "mars"), ("choose a policy",)),
    (("tune-drdv", "exp1"), ("exp1", "Mars")),
    (("tune-drdv", "exp99"), ("exp99",)),
    (("tune-drdv", "asteroid", "--episodes", 0), ("--episodes",)),
    (("tune-drdv", "asteroid", "--low", 0.1, "--high", 0.01), ("--low", "--high")),
    (("evaluate", "mars", "--policy", "mlp", "--episodes", 5), ("no trained mlp",)),
])
def test_bad_input(tmp_path, args, needles):
    assert_user_error(invoke(*args, "--results-dir", tmp_path), *needles)
    assert not (tmp_path / "mars" / "mlp" / "checkpoint.pt").exists()


@pytest.mark.parametrize("command, experiment, longest", [
    ("train", "exp1", 501), ("run", "exp1", 501), ("plot", "exp1", 501), ("train", "exp6", 835)])
@pytest.mark.parametrize("how", ["--steps", "--policy"])
def test_an_unroll_beyond_the_longest_episode_is_refused_before_any_work(tmp_path, command, experiment, longest, how):
    """Issue 37: --steps 100000000 allocated 56 GB, tracebacked and left an empty gru100000000/;
    now one line naming the experiment's longest episode, and no directory written."""
    results = tmp_path / "results"
    option = ["--steps", 10 ** 8] if how == "--steps" else ["--policy", f"gru{10 ** 8}"]
    assert_user_error(invoke(command, experiment, *option, "--results-dir", results),
                      f"{10 ** 8:,}", f"{longest:,} navigation steps")
    assert not results.exists()
    # The longest unroll itself is accepted (plot then asks for the missing learning curve).
    assert_user_error(invoke("plot", experiment, "--steps", longest, "--results-dir", results), "learning curve")


def test_resume_with_nothing_to_resume(tmp_path):
    assert_user_error(invoke("train", "mars", "--policy", "mlp", "--resume", "--results-dir", tmp_path),
                      "nothing to resume")


def test_run_unknown_experiment_is_a_usage_error(tmp_path):
    result = invoke("run", "exp99", "--results-dir", tmp_path)
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert "Traceback" not in result.output
    assert "exp99" in result.output


def test_corrupt_policy_file(tmp_path):
    path = tmp_path / "mars" / "mlp" / "policy.pt"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"this is not a torch file \x00\x01\x02 garbage")
    result = invoke("evaluate", "mars", "--policy", "mlp", "--episodes", 5, "--results-dir", tmp_path)
    assert_user_error(result, "cannot load policy")
    # the fix is a command that retrains this row (a plain train would say "finished")
    assert f"gnc-meta train mars --policy mlp --restart --results-dir {tmp_path}" in " ".join(result.output.split())
    assert not (tmp_path / "mars" / "mlp" / "summary.json").exists()


def test_corrupt_checkpoint(tmp_path):
    path = tmp_path / "mars" / "mlp" / "checkpoint.pt"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"garbage")
    assert_user_error(invoke("train", "mars", "--policy", "mlp", "--episodes", 30, "--results-dir", tmp_path),
                      "cannot read checkpoint", "--restart")


# ----- an interrupted training ----------------------------------------------

def test_unfinished_checkpoint_needs_resume(tmp_path):
    """Interrupt training (as Ctrl-C would) right after update 1, with exactly the config the
    CLI builds for `train mars --policy mlp --episodes 60`; the CLI then refuses to start
    over silently and continues with --resume."""
    pid = PolicyId("mlp")
    cfg = train_mod.config_for(pid, 60, MARS)
    assert cfg.updates == 2

    def interrupt(row):
        if row["update"] == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_mod.train(MARS, pid, cfg, 0, tmp_path, on_update=interrupt)
    out = tmp_path / "mars" / "mlp"
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert ckpt["finished"] is False and ckpt["update"] == 1
    assert not (out / "policy.pt").exists()

    args = ("train", "mars", "--policy", "mlp", "--episodes", 60, "--results-dir", tmp_path)
    assert_user_error(invoke(*args), "unfinished", "--resume")
    assert not (out / "policy.pt").exists()

    result = assert_ok(invoke(*args, "--resume"))
    assert "2 updates" in result.output
    ckpt = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=False)
    assert ckpt["finished"] is True and ckpt["update"] == 2
    assert (out / "policy.pt").is_file()
    assert pd.read_csv(out / "learning_curve.csv")["update"].tolist() == [1, 2]


def test_checkpoint_of_another_configuration(tmp_path):
    assert_ok(invoke("train", "mars", "--policy", "mlp", "--episodes", 30, "--results-dir", tmp_path))
    # Another budget in the same directory is another run: refused, with the way out named.
    # (Another seed is not: it has a directory of its own.)
    assert_user_error(invoke("train", "mars", "--policy", "mlp", "--episodes", 60,
                             "--results-dir", tmp_path), "another configuration", "--restart")


def test_ctrl_c_in_the_cli_exits_130(tmp_path, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_mod, "train", interrupted)
    result = invoke("train", "mars", "--policy", "mlp", "--episodes", 30, "--results-dir", tmp_path)
    assert result.exit_code == 130, (result.exit_code, result.output)
    assert "nothing saved" in result.output  # interrupted before its first checkpoint
    assert "Traceback" not in result.output


# ----- training seeds ------------------------------------------------------------

def test_training_seeds_have_their_own_directories_and_a_spread_table(tmp_path):
    """Seed 0 is the row at <experiment>/<policy>/, seed N at .../seedN/; training seed 1 leaves
    seed 0's files alone; evaluate tests every seed on the same episodes; table --seeds shows the
    mean and max over seeds, and a row with a single seed gets a hint instead."""
    results = tmp_path / "results"
    name = MARS.name
    assert_ok(invoke("run", name, "--policy", "mlp", "--episodes", 30, "--eval-episodes", 20, "--results-dir", results))
    row = results / name / "mlp"
    seed0_policy = (row / "policy.pt").read_bytes()
    one = assert_ok(invoke("table", name, "--seeds", "--results-dir", results)).output
    assert "over training seeds" in one
    assert_ok(invoke("run", name, "--policy", "mlp", "--seed", 1, "--episodes", 30, "--eval-episodes", 20,
                     "--results-dir", results))
    assert (row / "policy.pt").read_bytes() == seed0_policy
    assert json.loads((row / "seed1" / "train_manifest.json").read_text())["seed"] == 1
    s0, s1 = (json.loads((d / "summary.json").read_text()) for d in (row, row / "seed1"))
    m0, m1 = (json.loads((d / "manifest.json").read_text()) for d in (row, row / "seed1"))
    assert m0["seed"] == m1["seed"] == 0  # the same test episodes
    assert m1["train_seed"] == 1 and s0 != s1
    out = assert_ok(invoke("table", name, "--seeds", "--csv", "--results-dir", results)).output
    assert "over training seeds" in out
    spread = pd.read_csv(results / name / "table_seeds.csv").set_index("cell")
    assert set(spread["seeds"]) == {"0,1"}
    worst = max(s0["position_m"]["max"], s1["position_m"]["max"])
    assert spread.loc["|r_f| max", "max"] == pytest.approx(worst, rel=1e-5)
    assert spread.loc["|r_f| max", "seed0"] == pytest.approx(s0["position_m"]["max"], rel=1e-5)
    # --train-seed evaluates only that training seed's policies (seed 0's files untouched), and
    # one that was never trained is refused in one line
    before = {f: (row / f).read_bytes() for f in ("summary.json", "manifest.json")}
    (row / "seed1" / "manifest.json").unlink()
    assert_ok(invoke("evaluate", name, "--train-seed", 1, "--episodes", 20, "--results-dir", results))
    assert (row / "seed1" / "manifest.json").exists()
    assert {f: (row / f).read_bytes() for f in before} == before
    assert_user_error(invoke("evaluate", name, "--train-seed", 7, "--episodes", 20, "--results-dir", results),
                      "no trained policy of training seed 7")
