"""One definition of the per-episode draws (gnc_meta.sim.state): the test episodes of every
registered experiment, replayed through the Gymnasium env from their episodes.csv.gz columns,
end in the same terminal state."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from gnc_meta import experiments
from gnc_meta.envs import INITIAL_STATE_KEYS, LanderEnv
from gnc_meta.evaluation import run_episodes
from gnc_meta.guidance.base import Controller
from gnc_meta.guidance.drdv import DrdvController
from gnc_meta.sim import state as sim_state


class Hover(Controller):
    """A fixed command, for experiments without a DR/DV baseline."""

    name = "hover"

    def act(self, obs, state):
        return torch.tensor([0.0, 0.0, 0.3], dtype=torch.float64).expand(obs.position.shape[0], 3), state


def controller_for(exp):
    return DrdvController(exp.drdv) if exp.drdv is not None else Hover()


@pytest.mark.parametrize("name", list(experiments.REGISTRY))
def test_episodes_replay_through_the_env(name):
    exp = experiments.get(name)
    spec, controller = exp.sim, controller_for(exp)
    df, _ = run_episodes(spec, controller, 3, seed=17)
    # The draw columns of episodes.csv.gz are exactly the reset keys of this experiment.
    keys = [f.metadata["key"] for f in sim_state.draws(spec)]
    assert set(keys) <= set(INITIAL_STATE_KEYS)
    assert [c for f in sim_state.draws(spec) for c in sim_state.columns(f)] == [
        c for c in df.columns if c in {c for f in sim_state.draws(spec) for c in sim_state.columns(f)}]
    env = LanderEnv(spec)
    for _, row in df.iterrows():
        env.reset(seed=999, options={"initial_state": sim_state.initial_state_of(row, spec)})
        while True:
            action, _ = controller.act(env.sim.observe(), None)
            _, _, terminated, truncated, info = env.step(action[0].numpy())
            if terminated or truncated:
                break
        assert info["outcome"] == row["outcome"]
        assert info["time_s"] == pytest.approx(row["time_s"], abs=1e-9)
        np.testing.assert_allclose(info["r_f"], [row[f"r_f_{ax}"] for ax in "xyz"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(info["v_f"], [row[f"v_f_{ax}"] for ax in "xyz"], rtol=1e-9, atol=1e-9)


def test_asteroid_episodes_record_rotation_and_mass():
    spec = experiments.get("exp5").sim
    df, _ = run_episodes(spec, controller_for(experiments.get("exp5")), 4, seed=2)
    assert (df[["omega_x", "omega_y", "omega_z"]].abs().to_numpy() > 0).all()
    mass = df["asteroid_mass_kg"].to_numpy()
    assert (mass >= 2e10).all() and (mass <= 2e11).all()
    mars = run_episodes(experiments.get("mars").sim, controller_for(experiments.get("mars")), 2, seed=2)[0]
    assert "omega_x" not in mars and "asteroid_mass_kg" not in mars  # Mars files are unchanged


def test_asteroid_draws_are_refused_where_there_is_no_asteroid():
    with pytest.raises(ValueError, match="asteroid"):
        LanderEnv(experiments.get("mars").sim).reset(options={"initial_state": {"omega": [0.0, 0.0, 1e-4]}})


def test_trajectories_are_the_test_episodes_they_name():
    """`trajectories` of a few episodes of a test set end where run_episodes of the whole set
    says those episodes end (the draws of a batch depend on its size)."""
    from gnc_meta.evaluation import trajectories

    exp = next(e for e in experiments.REGISTRY.values() if e.drdv is not None and e.sim.asteroid is None)
    df, _ = run_episodes(exp.sim, DrdvController(exp.drdv), 64, seed=5)
    picked = [3, 41, 63]
    traj = trajectories(exp.sim, DrdvController(exp.drdv), picked, seed=5, of=64)
    assert sorted(traj.episode.unique()) == picked
    for i in picked:
        last = traj[traj.episode == i].iloc[-1]
        np.testing.assert_allclose([last.r_x, last.r_y, last.r_z], df.loc[i, ["r_f_x", "r_f_y", "r_f_z"]], rtol=1e-12)
    with pytest.raises(ValueError):
        trajectories(exp.sim, DrdvController(exp.drdv), [64], seed=5, of=64)


class Recording(Controller):
    """Another controller, keeping every observation it is given."""

    def __init__(self, inner: Controller):
        self.inner, self.name, self.seen = inner, inner.name, []

    def initial_state(self, n):
        return self.inner.initial_state(n)

    def keep(self, state, mask):
        return self.inner.keep(state, mask)

    def act(self, obs, state):
        self.seen.append(obs.vector.clone())
        return self.inner.act(obs, state)


def test_trajectories_record_the_observations_the_policy_acted_on():
    """observations=True adds, at every state but an episode's last, the observation the
    controller was given there, and changes nothing else (no second draw of sensor noise)."""
    from gnc_meta.evaluation import trajectories

    exp = next(e for e in experiments.REGISTRY.values() if e.drdv is not None and e.sim.asteroid is None)
    plain = trajectories(exp.sim, DrdvController(exp.drdv), [2, 7], seed=5, of=16)
    recording = Recording(DrdvController(exp.drdv))
    traj = trajectories(exp.sim, recording, [2, 7], seed=5, of=16, observations=True)
    columns = [c for c in traj if c.startswith("obs_")]
    pd.testing.assert_frame_equal(traj.drop(columns=columns), plain)
    last = traj.groupby("episode").tail(1).index
    assert traj.loc[last, columns].isna().all().all() and not traj.drop(index=last)[columns].isna().any().any()
    # At call k the controller saw the episodes still flying, in episode order.
    observed = {e: group[columns].to_numpy()[:-1] for e, group in traj.groupby("episode")}
    for k, seen in enumerate(recording.seen):
        flying = [e for e in sorted(observed) if len(observed[e]) > k]
        np.testing.assert_array_equal(seen.numpy(), np.stack([observed[e][k] for e in flying]))
    assert len(recording.seen) == max(len(o) for o in observed.values())
