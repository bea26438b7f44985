"""Gymnasium environments (gnc_meta.envs): API conformance, seeding, replay, DR/DV, vector env
(replaying the test episodes of every experiment: tests/test_replay.py)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from gnc_meta import experiments
from gnc_meta.envs import (TERMINAL_KEYS, LanderEnv, LanderVectorEnv, env_id, initial_state_ranges, make_env,
                           make_vector_env, register_envs)
from gnc_meta.sim import state as sim_state
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.sim.shaping import target_velocity

NOMINAL_STATE = {"r": [1000.0, 0.0, 2350.0], "v": [-40.0, 0.0, -80.0], "m": 2000.0,
                 "env_accel": [0.0, 0.0, -3.7114], "thrust_scale": [1.0, 1.0, 1.0],
                 "bias_r": [0.0, 0.0, 0.0], "bias_v": [0.0, 0.0, 0.0]}


def drive_drdv(env: gym.Env, experiment: str, **reset_kwargs):
    """Run one episode with DR/DV; returns (steps, last info)."""
    controller = DrdvController(experiments.get(experiment).drdv)
    env.reset(**reset_kwargs)
    steps = 0
    while True:
        action, _ = controller.act(env.unwrapped.sim.observe(), None)
        _, _, terminated, truncated, info = env.step(action[0].numpy())
        steps += 1
        if terminated or truncated:
            return steps, terminated, truncated, info


@pytest.mark.parametrize("experiment", ["exp1", "mars", "exp5"])
def test_check_env(experiment):
    """check_env passes; its only warnings are the observation's infinite bounds (velocity
    and altitude have no physical limit) and human rendering without a display."""
    env = gym.make(env_id(experiment))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
        check_env(LanderEnv(experiments.get(experiment).sim))  # without gymnasium.make (no EnvSpec)
    messages = [str(w.message) for w in caught]
    assert not [m for m in messages if "action space" in m], messages
    expected = ("Box observation space m", "needs a display", "not having a spec")
    assert all(any(e in m for e in expected) for m in messages), messages


def test_registration():
    ids = register_envs()  # idempotent: a second call must not raise or re-register
    assert ids == [env_id(name) for name in experiments.REGISTRY]
    assert env_id("mars") == "gnc_meta/Mars-v0" and env_id("exp1") == "gnc_meta/Exp1-v0"
    for eid in ids:
        assert eid in gym.registry
    env = gym.make("gnc_meta/Exp2-v0")
    assert isinstance(env.unwrapped, LanderEnv)
    assert env.unwrapped.lander_spec == experiments.get("exp2").sim
    obs, info = env.reset(seed=0)
    assert obs.shape == (5,) and obs.dtype == np.float32
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.0, 0.5], dtype=np.float32))
    assert isinstance(reward, float) and not terminated and not truncated
    assert set(info) == {"reward_shaping", "reward_terminal"}
    assert reward == pytest.approx(info["reward_shaping"] + info["reward_terminal"])
    train = gym.make("gnc_meta/Exp1-v0", train=True).unwrapped
    assert train.lander_spec == experiments.get("exp1").training_sim != experiments.get("exp1").sim
    vec = gym.make_vec("gnc_meta/Exp1-v0", num_envs=3)
    assert isinstance(vec.unwrapped, LanderVectorEnv) and vec.num_envs == 3


def test_same_seed_same_observation():
    a, b = make_env("exp4"), make_env("exp4")
    obs_a, _ = a.reset(seed=7)
    obs_b, _ = b.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    for part in ("state", "params"):
        for name, value in vars(getattr(a.sim.rows, part)).items():
            assert torch.equal(value, getattr(getattr(b.sim.rows, part), name))
    # unseeded resets continue the seeded stream, identically
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    assert not np.array_equal(a.reset(seed=8)[0], obs_a)


def test_initial_state_replays_r_v_m():
    env = make_env("mars")
    r, v, m = [500.0, -200.0, 2380.0], [-30.0, 10.0, -75.0], 1900.0
    obs, _ = env.reset(seed=3, options={"initial_state": {"r": r, "v": v, "m": m}})
    rows = env.sim.rows
    r_t, v_t = torch.tensor([r], dtype=torch.float64), torch.tensor([v], dtype=torch.float64)
    assert torch.equal(rows.state.r, r_t) and torch.equal(rows.state.v, v_t)
    assert float(rows.state.m) == m and float(rows.params.mass0) == m and float(rows.state.t) == 0.0
    assert float(rows.params.shaping_speed) == pytest.approx(float(v_t.norm()), rel=1e-15)
    assert float(rows.state.range_min) == pytest.approx(float(r_t.norm()), rel=1e-15)
    # mars has no estimate bias: the observation is computed from exactly r, v
    v_targ, t_go = target_velocity(r_t, v_t, v_t.norm(dim=-1), env.lander_spec.shaping)
    expected = torch.cat([v_t - v_targ, r_t[:, 2:3], t_go[:, None]], dim=-1)[0].float().numpy()
    np.testing.assert_array_equal(obs, expected)
    assert float(env.sim.observe().initial_mass) == m
    # keys not given keep the draw of an un-overridden reset with the same seed
    plain = make_env("mars")
    plain.reset(seed=3)
    assert torch.equal(rows.params.env_accel, plain.sim.rows.params.env_accel)


def test_full_initial_state_gives_identical_trajectories():
    state = {**NOMINAL_STATE, "env_accel": [0.1, -0.05, -3.6], "thrust_scale": [0.4, 1.0, 2 / 3],
             "bias_r": [0.05, -0.02, 0.01], "bias_v": [-0.03, 0.0, 0.08]}
    a, b = make_env("exp1"), make_env("exp1")
    obs_a, _ = a.reset(seed=1, options={"initial_state": state})
    obs_b, _ = b.reset(seed=2, options={"initial_state": state})  # seeds differ: nothing random is left
    np.testing.assert_array_equal(obs_a, obs_b)
    actions = np.random.default_rng(0).normal(0.0, 0.5, size=(60, 3)).astype(np.float32)
    actions[:, 2] += 0.6
    for action in actions:
        out_a, out_b = a.step(action), b.step(action)
        np.testing.assert_array_equal(out_a[0], out_b[0])
        assert out_a[1:4] == out_b[1:4]
        assert out_a[4].keys() == out_b[4].keys()
        if out_a[2] or out_a[3]:
            break
    assert torch.equal(a.sim.rows.state.r, b.sim.rows.state.r) and torch.equal(a.sim.rows.state.m, b.sim.rows.state.m)


def test_bad_reset_options():
    env = make_env("mars")
    with pytest.raises(ValueError, match="unknown initial_state key"):
        env.reset(options={"initial_state": {"position": [0, 0, 1]}})
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"initial_state": {"r": [0.0, 1.0]}})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"initial": {}})
    with pytest.raises(ValueError, match=r"initial_state\['m'\].*from 200 to 20000 kg"):
        env.reset(options={"initial_state": {"m": 0.0}})
    with pytest.raises(RuntimeError):
        make_env("mars").step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize("name, key, value, says", [
    ("mars", "m", 1e-30, "from 200 to 20000 kg"),  # issue 37: accepted, observations near 1e32
    ("mars", "m", 1e9, "from 200 to 20000 kg"), ("mars", "m", 150.0, "from 200"),  # below the dry mass
    ("mars", "r", [0.0, 0.0, 1e9], "from -1e+07 to 1e+07 m per component"),
    ("mars", "v", [0.0, 0.0, -1e5], "from -10000 to 10000 m/s"),
    ("mars", "env_accel", [0.0, 0.0, -1e3], "env_accel"), ("exp1", "thrust_scale", [1.0, -1.0, 1.0], "from 0 to 10"),
    ("exp4", "bias_r", [100.0, 0.0, 0.0], "bias_r"), ("asteroid", "omega", [0.0, 0.0, 5.0], "rad/s"),
    ("asteroid", "asteroid_mass_kg", -1.0, "asteroid_mass_kg"), ("asteroid", "asteroid_mass_kg", 1e30, "1e+21 kg"), ("asteroid", "m", 100.0, "from 400 to 5000 kg"),
])
def test_reset_options_out_of_range_are_refused_naming_the_option_and_range(name, key, value, says):
    env = make_env(name)
    with pytest.raises(ValueError, match=rf"initial_state\['{key}'\]") as refused:
        env.reset(seed=0, options={"initial_state": {key: value}})
    assert says in str(refused.value)
    assert env.sim is None  # nothing started


def test_drawn_episodes_are_inside_the_reset_ranges():
    """The experiments' own draws are valid resets (initial_state_of replays them): the ranges refuse none."""
    for name in ("mars", "exp1", "exp2", "exp4", "mars-gravity", "asteroid", "exp5"):
        env = make_vector_env(name, 512)
        env.reset(seed=0)
        ranges = initial_state_ranges(env.lander_spec)
        for key, f in {f.metadata["key"]: f for f in sim_state.draws(env.lander_spec)}.items():
            drawn = getattr(env.sim.rows.params, f.name)
            assert bool(((drawn >= ranges[key][0]) & (drawn <= ranges[key][1])).all()), (name, key)


def test_drdv_lands_nominal_mars():
    env = gym.make("gnc_meta/Mars-v0")
    steps, terminated, truncated, info = drive_drdv(env, "mars", seed=0,
                                                    options={"initial_state": NOMINAL_STATE})
    assert terminated and not truncated
    assert set(TERMINAL_KEYS) <= set(info)
    assert info["r_f_norm_m"] < 5.0
    assert info["r_f"].shape == (3,) and info["v_f"].shape == (3,)
    assert info["r_f_norm_m"] == pytest.approx(float(np.linalg.norm(info["r_f"])))
    assert info["outcome"] == "landed" and isinstance(info["success"], bool)
    assert info["time_s"] == pytest.approx(float(env.unwrapped.sim.rows.state.t))
    assert info["fuel_kg"] > 0
    with pytest.raises(RuntimeError):  # the episode is over
        env.step(np.zeros(3, dtype=np.float32))


def test_vector_env_same_step_autoreset():
    n, steps = 16, 300
    env = make_vector_env("mars", n, autoreset_mode="same_step")
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    assert env.observation_space.shape == (n, 5) and env.action_space.shape == (n, 3)
    assert env.single_observation_space.shape == (5,) and env.single_action_space.shape == (3,)
    obs, _ = env.reset(seed=0)
    obs2, _ = make_vector_env("mars", n, autoreset_mode="same_step").reset(seed=0)
    np.testing.assert_array_equal(obs, obs2)
    assert obs.shape == (n, 5) and obs.dtype == np.float32
    env.action_space.seed(0)
    finished, landed = 0, 0
    for _ in range(steps):
        obs, reward, terminated, truncated, infos = env.step(env.action_space.sample())
        assert obs.shape == (n, 5) and reward.shape == (n,) and terminated.shape == (n,)
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        done = terminated | truncated
        if "final_info" in infos:
            mask = infos["_final_obs"]
            np.testing.assert_array_equal(mask, done)
            final = infos["final_info"]
            assert set(TERMINAL_KEYS) <= set(final)
            np.testing.assert_array_equal(final["_r_f"], done)
            assert final["r_f"].shape == (n, 3)
            assert (final["outcome"][done] != None).all()  # noqa: E711
            for i in np.flatnonzero(done):
                assert infos["final_obs"][i].shape == (5,)
                assert final["time_s"][i] > 0.0
            # the finished rows now hold fresh episodes, whose first observation was returned
            assert (env.sim.rows.state.t[torch.from_numpy(done)] == 0).all()
            np.testing.assert_array_equal(obs[done], env.sim.observe().vector[torch.from_numpy(done)].float().numpy())
            assert (obs[done, 3] > 2000.0).all()  # initial altitude: 2300 to 2400 m
            finished += int(done.sum())
            landed += int((final["outcome"][done] == "landed").sum())
        else:
            assert not done.any()
    assert finished > n  # every row restarted at least once on average
    assert landed > 0
    assert (env.sim.rows.state.t <= env.lander_spec.termination.time_limit_s).all()


def test_vector_env_next_step_autoreset():
    """Gymnasium's default: the finishing step returns the last observation and the terminal
    statistics; the next step restarts the row (its action ignored), reward 0, not done."""
    n = 8
    env = make_vector_env("mars", n)
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    env.reset(seed=0)
    action = np.tile(np.array([0.0, 0.0, 0.2], dtype=np.float32), (n, 1))  # falls: touchdown early
    for _ in range(400):
        obs, reward, terminated, truncated, infos = env.step(action)
        done = terminated | truncated
        if done.any():
            break
    assert done.any()
    np.testing.assert_array_equal(infos["_r_f"], done)
    assert (obs[done, 3] < 0.5).all()  # the last observation, at the ground
    assert (infos["outcome"][done] != None).all()  # noqa: E711
    obs, reward, terminated, truncated, infos = env.step(action * 1e3)
    assert (reward[done] == 0).all() and not (terminated[done] | truncated[done]).any()
    assert (obs[done, 3] > 2000.0).all()  # new episodes, at their initial altitude
    assert (env.sim.rows.state.t[torch.from_numpy(done)] == 0).all()
    with pytest.raises(ValueError, match="autoreset_mode"):
        make_vector_env("mars", 2, autoreset_mode="disabled")
