"""The RL ecosystem (issue 16, docs/ecosystem.md): the examples under examples/ run one short
update each, a bare `import gnc_meta` registers the environments, make_vec and rendering
work, an external agent gets a row in our tables, and `train --tensorboard` logs.
Stable-Baselines3 / sb3-contrib / tensorboard tests skip when those packages are absent."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from cli_helpers import assert_ok, assert_user_error, invoke
from gnc_meta import experiments
from gnc_meta.envs import LanderVectorEnv, make_env

ROOT = Path(__file__).resolve().parents[1]


def example(name: str):
    """The module examples/<name>.py (its main(argv) runs it)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def sb3_agent(tmp_path_factory) -> Path:
    """examples/sb3_ppo.py run for one update of 64 steps in a fresh interpreter, so that
    nothing but its own bare `import gnc_meta` registers the environment it gives
    straight to PPO (no wrapper)."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path_factory.mktemp("sb3") / "tiny_ppo.zip"
    subprocess.run([sys.executable, str(ROOT / "examples" / "sb3_ppo.py"), "--timesteps", "64", "--n-steps", "64",
                    "--out", str(out)], check=True, capture_output=True, cwd=ROOT, timeout=300)
    return out


def test_sb3_ppo_example_trains_after_a_bare_import(sb3_agent):
    assert sb3_agent.is_file()
    source = (ROOT / "examples" / "sb3_ppo.py").read_text()
    assert 'gym.make(args.env_id, train=True)' in source and "Wrapper" not in source


def test_sb3_recurrent_ppo_example(tmp_path, monkeypatch):
    pytest.importorskip("sb3_contrib")
    monkeypatch.syspath_prepend(str(ROOT / "examples"))  # as `python examples/...` has it
    out = tmp_path / "tiny_rppo.zip"
    example("sb3_recurrent_ppo").main(["--timesteps", "32", "--n-steps", "32", "--lstm-size", "8", "--out", str(out)])
    assert out.is_file()


def test_cleanrl_example_and_its_row(tmp_path):
    out = tmp_path / "tiny_cleanrl.pt2"
    example("cleanrl_ppo").main(["--num-envs", "4", "--num-steps", "8", "--total-timesteps", "32",
                                 "--num-minibatches", "2", "--update-epochs", "1", "--out", str(out)])
    results = tmp_path / "results"
    assert_ok(invoke("evaluate", "mars", "--policy-file", out, "--trust-policy-file", "--episodes", 20, "--results-dir", results))
    summary = json.loads((results / "mars" / "ext-tiny_cleanrl" / "summary.json").read_text())
    assert summary["episodes"] == 20


def test_sb3_agent_gets_a_row_beside_the_papers(sb3_agent, tmp_path):
    results = tmp_path / "results"
    assert_ok(invoke("evaluate", "exp1", "-p", "drdv", "--policy-file", sb3_agent, "--trust-policy-file", "--episodes", 30,
                     "--results-dir", results))
    row = results / "exp1" / "ext-tiny_ppo"
    summary = json.loads((row / "summary.json").read_text())
    assert summary["episodes"] == 30 and summary["outcomes"]
    manifest = json.loads((row / "manifest.json").read_text())
    assert manifest["policy_file"]["format"] == "stable-baselines3"
    assert manifest["policy_file"]["class"] == "stable_baselines3.PPO"
    assert (results / "exp1" / "drdv" / "summary.json").exists()  # the paper's row, untouched
    table = assert_ok(invoke("table", "exp1", "--csv", "--results-dir", results))
    assert "tiny_ppo (external)" in table.output
    # The row is only ever evaluated from its file; train/plot refuse it.
    assert_user_error(invoke("evaluate", "exp1", "-p", "ext-tiny_ppo", "--results-dir", results), "--policy-file")
    assert_user_error(invoke("train", "exp1", "--policy", "ext-tiny_ppo", "--results-dir", results), "evaluates")


def test_sb3_agent_replays_in_the_gym_env(sb3_agent):
    """The batched adapter acts as the agent does in its Gymnasium env (deterministic)."""
    from stable_baselines3 import PPO

    from gnc_meta.guidance.external import load_external

    model = PPO.load(sb3_agent, device="cpu")
    controller = load_external(sb3_agent, experiments.get("exp1").sim, trusted=True)
    env = make_env("exp1")
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        ours, _ = controller.act(env.observation(), None)
        theirs, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(ours[0].numpy(), theirs, rtol=1e-6, atol=1e-7)
        obs, *_ = env.step(theirs)


def _zip_of(entries: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, data in entries.items():
            archive.writestr(name, data)
    return buffer.getvalue()


@pytest.mark.parametrize("name, content, needle", [
    ("agent.zip", b"not a zip", "cannot read"),
    ("agent.zip", _zip_of({"notes.txt": b"hello"}), "not a Stable-Baselines3 model"),
    ("agent.pt2", b"nor a program", "cannot load"),
    ("agent.pt2", _zip_of({"notes.txt": b"hello"}), "cannot load"),
    ("agent.onnx", b"", ".zip"),
])
def test_bad_policy_files(tmp_path, capfd, name, content, needle):
    """One line each, and no traceback from the library either (torch.export logs one)."""
    if name.endswith(".zip"):
        pytest.importorskip("stable_baselines3")
    path = tmp_path / name
    path.write_bytes(content)
    assert_user_error(invoke("evaluate", "exp1", "--policy-file", path, "--trust-policy-file", "--results-dir", tmp_path),
                      needle)
    assert_user_error(invoke("evaluate", "--policy-file", path, "--results-dir", tmp_path), "experiment")
    assert "Traceback" not in capfd.readouterr().err


def test_policy_file_with_wrong_observation(sb3_agent, tmp_path):
    # exp5 (asteroid) observes 4 features; the agent was trained on exp1's 5
    assert_user_error(invoke("evaluate", "exp5", "--policy-file", sb3_agent, "--trust-policy-file", "--results-dir", tmp_path),
                      "observations")


def test_make_vec_gives_the_batched_env():
    vec = gym.make_vec("gnc_meta/Exp1-v0", num_envs=5, vectorization_mode="vector_entry_point")
    assert isinstance(vec, LanderVectorEnv) and vec.num_envs == 5
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert vec.single_action_space == gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    same = gym.make_vec("gnc_meta/Exp1-v0", num_envs=2, autoreset_mode="same_step")
    assert same.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    # Gymnasium's own vector wrappers accept it (they need next-step autoreset)
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(gym.wrappers.vector.NormalizeObservation(vec))
    obs, _ = wrapped.reset(seed=0)
    obs, reward, terminated, truncated, infos = wrapped.step(vec.action_space.sample())
    assert obs.shape == (5, 5) and np.isfinite(obs).all()


def test_actions_outside_the_box_keep_their_meaning():
    """Box(-1, 1) is declared, not imposed: a command beyond it is norm-clipped as before."""
    a, b = make_env("mars"), make_env("mars")
    a.reset(seed=0)
    b.reset(seed=0)
    out_a = a.step(np.array([0.0, 0.0, 3.0], dtype=np.float32))
    out_b = b.step(np.array([0.0, 0.0, 1.0], dtype=np.float32))
    np.testing.assert_array_equal(out_a[0], out_b[0])
    assert out_a[0] in a.observation_space


def test_rgb_array_render():
    env = gym.make("gnc_meta/Exp1-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    for _ in range(3):
        env.step(np.array([0.3, 0.0, 0.8], dtype=np.float32))
    frame = env.render()
    assert frame.shape == first.shape and not np.array_equal(frame, first)
    assert env.metadata["render_fps"] > 0
    env.close()
    with warnings.catch_warnings(record=True) as caught:  # headless here: human warns, shows nothing
        warnings.simplefilter("always")
        human = make_env("mars", render_mode="human")
        human.reset(seed=0)
        assert human.render() is None
    assert any("display" in str(w.message) for w in caught) or human._window.available
    with pytest.raises(ValueError, match="render_mode"):
        make_env("mars", render_mode="ansi")


def test_observation_bounds_hold_over_an_episode():
    for name in ("exp1", "exp5"):
        env = make_env(name)
        obs, _ = env.reset(seed=1)
        assert env.observation_space.low[-1] == 0.0  # t_go
        rng = np.random.default_rng(0)
        for _ in range(100):
            assert obs in env.observation_space
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
            if terminated or truncated:
                break


def test_train_tensorboard(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    board = tmp_path / "tb"
    assert_ok(invoke("train", "mars", "--policy", "mlp", "--episodes", 60, "--tensorboard", board,
                     "--results-dir", tmp_path / "results"))
    events = EventAccumulator(str(board / "mars" / "mlp"))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert {"rollout/r_mean", "rollout/v_max", "train/kl", "time/env_steps"} <= set(tags)
    assert [e.step for e in events.Scalars("rollout/r_mean")] == [1, 2]


def test_train_tensorboard_missing(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails as if absent
    assert_user_error(invoke("train", "mars", "--policy", "mlp", "--episodes", 30, "--tensorboard", tmp_path / "tb",
                             "--results-dir", tmp_path), "pip install tensorboard")
    assert not (tmp_path / "mars").exists()  # refused before any training

