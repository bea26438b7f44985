"""The critic's input: the policy's observation (the default) or privileged ground-truth
features with their own scaler, a GRU or not; what exp6 trains with (REFERENCE: a GRU on
[v - v_targ, t_go] in every row), and what the training identity and the Gymnasium env record."""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium
import numpy as np
import pytest
import torch

from gnc_meta import experiments
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.learning.ppo import PPO, TrainConfig, collect, lander_factory
from gnc_meta.learning.train import config_for, run_differences, run_identity, same_run
from gnc_meta.sim.lander import LanderSim
from gnc_meta.sim.observation import shaping_features
from gnc_meta.sim.sensors import PRIVILEGED_FEATURES

EXP6_FAMILY = [name for name in experiments.REGISTRY if name.startswith("exp6")]


def _rollout(spec, cfg, episodes=3, seed=0):
    torch.manual_seed(seed)
    agent = PPO(spec.training_sim.obs_dim, 3, cfg)
    T = cfg.unroll_steps if cfg.recurrent else 1
    rollout, raw = collect(lander_factory(spec.training_sim, privileged=cfg.privileged), agent.policy, agent.scaler,
                           episodes, torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed + 1), T)
    return agent, rollout, raw


def test_privileged_features_are_the_true_shaping_features():
    """exp4 observes a biased estimate; the privileged set is computed from the true state."""
    spec = experiments.get("exp4").sim
    sim = LanderSim(spec, 50, torch.Generator().manual_seed(0), privileged="shaping_altitude")
    seen = sim.observe()
    st, params = sim.rows.state, sim.rows.params
    truth = shaping_features(PRIVILEGED_FEATURES["shaping_altitude"], spec.shaping, st.r, st.v, params.shaping_speed)
    assert torch.equal(seen.privileged, truth)
    assert not torch.allclose(seen.vector, seen.privileged)  # the bias moves the observation only
    assert LanderSim(spec, 5, torch.Generator().manual_seed(0)).observe().privileged is None  # not asked for


def test_exp6_privileged_features_are_exp5s_observation_of_the_true_state():
    exp6 = experiments.get("exp6").training_sim
    sim = LanderSim(exp6, 8, torch.Generator().manual_seed(3), privileged="shaping")
    as_exp5 = replace(exp6, observation=experiments.get("exp5").sim.observation)
    seen = sim.observe()
    assert seen.vector.shape == (8, 10) and seen.privileged.shape == (8, 4)
    assert torch.equal(seen.privileged, LanderSim(as_exp5, 8, torch.Generator().manual_seed(3)).observe().vector)


@pytest.mark.parametrize("name", EXP6_FAMILY)
@pytest.mark.parametrize("policy", ["mlp", "gru20"])
def test_exp6_critic_is_a_privileged_gru_of_the_authors_sizes(name, policy):
    """REFERENCE: 10*4 = 40 -> int(sqrt(40*5)) = 14 (GRU) -> 5 -> 1, lr 9e-3 / sqrt(14), MLP too."""
    spec = experiments.get(name)
    cfg = config_for(parse_policy(policy), None, spec)
    assert (cfg.critic_input, cfg.critic_recurrent, cfg.value_recurrent) == ("shaping", True, True)
    agent = PPO(spec.training_sim.obs_dim, 3, cfg)
    trunk = agent.value.trunk
    assert (trunk.l1.in_features, trunk.l1.out_features, trunk.hidden_size, trunk.l3.out_features,
            trunk.out.out_features) == (4, 40, 14, 5, 1)
    assert trunk.recurrent and agent.policy.trunk.recurrent == (policy != "mlp")
    assert agent.value_opt.param_groups[0]["lr"] == pytest.approx(9e-3 / math.sqrt(14))
    assert agent.critic_scaler is not None and agent.critic_scaler.mean.shape == (4,)


@pytest.mark.parametrize("name", [n for n in experiments.REGISTRY if not n.startswith("exp6")])
def test_other_experiments_keep_the_policys_observation_as_critic_input(name):
    cfg = config_for(parse_policy("mlp"), None, experiments.get(name))
    assert (cfg.privileged, cfg.value_recurrent) == (None, False)
    assert PPO(experiments.get(name).training_sim.obs_dim, 3, cfg).critic_scaler is None


def test_unknown_critic_input_is_refused():
    with pytest.raises(ValueError, match="critic_input"):
        TrainConfig(critic_input="lidar_truth")


def test_privileged_critic_sees_only_its_features_scaled_by_its_own_scaler():
    """The value targets come from the rollout, the value net's input from the privileged
    features scaled with the critic's scaler as it was during the rollout; the policy's
    observations do not reach it. An MLP policy's GRU critic runs 1-step chunks from the
    hidden states of one pass over whole episodes."""
    spec = replace(experiments.get("mars"), critic_input="shaping_altitude", critic_recurrent=True)
    cfg = config_for(parse_policy("mlp"), 60, spec, policy_epochs=1, value_epochs=1)
    agent, rollout, raw = _rollout(spec, cfg)
    agent.critic_scaler.update(torch.randn(50, 5, dtype=torch.float64) * 7)  # a scaler visibly not the identity
    before = agent.critic_scaler(rollout.raw_privileged) * rollout.mask.unsqueeze(-1)
    agent.update_scalers(rollout, raw)
    assert torch.equal(rollout.critic_obs, before)
    assert int(agent.critic_scaler.count) == 50 + rollout.steps  # then merged the rollout's running steps
    data = agent._chunks(rollout)
    assert data.critic_obs.shape[1:] == (1, 5) and data.h_v.shape == (1, data.obs.shape[0], int(math.sqrt(5 * 50)))
    with torch.no_grad():
        v, _ = agent.value(data.critic_obs, data.h_v)
        scrambled = replace(rollout, obs=torch.randn_like(rollout.obs))
        v_scrambled, _ = agent.value(agent._chunks(scrambled).critic_obs, agent._chunks(scrambled).h_v)
    assert torch.equal(v, v_scrambled)
    stats = agent.update(rollout)
    assert math.isfinite(stats.explained_variance) and stats.value_loss > 0


def test_observation_critic_is_unchanged_by_the_option():
    """critic_input="observation": the value net sees the policy's scaled observations, bit for bit."""
    spec = experiments.get("mars")
    cfg = config_for(parse_policy("gru20"), 60, spec, policy_epochs=2, value_epochs=2)
    agent, rollout, raw = _rollout(spec, cfg)
    agent.update_scalers(rollout, raw)
    assert rollout.critic_obs is None and rollout.raw_privileged is None
    assert torch.equal(agent._chunks(rollout).critic_obs, agent._chunks(rollout).obs)


def test_the_critic_is_part_of_the_training_identity():
    exp6, exp1 = experiments.get("exp6"), experiments.get("exp1")
    for name in ("mlp", "gru20"):
        pid = parse_policy(name)
        now = run_identity(exp6, pid, config_for(pid, 300, exp6), 0)
        before = run_identity(exp6, pid, config_for(pid, 300, replace(exp6, critic_input="observation",
                                                                      critic_recurrent=None)), 0)
        assert not same_run(before, now, ignore_budget=False)
        assert run_differences(before, now) == ["critic_input: observation -> shaping",
                                                "critic_recurrent: None -> True"]
        # Written before the fields existed: trained with the policy's observation.
        legacy = run_identity(exp1, pid, config_for(pid, 300, exp1), 0)
        for key in ("critic_input", "critic_recurrent"):
            del legacy["train"][key]
        assert same_run(legacy, run_identity(exp1, pid, config_for(pid, 300, exp1), 0), ignore_budget=False)
    # The GRU init counts for an MLP policy whose critic is a GRU.
    mlp = parse_policy("mlp")
    per_gate = run_identity(exp6, mlp, config_for(mlp, 300, exp6, gru_init="per_gate"), 0)
    assert not same_run(per_gate, run_identity(exp6, mlp, config_for(mlp, 300, exp6), 0), ignore_budget=False)


def test_checkpoint_keeps_the_critics_scaler_and_resumes_exactly(tmp_path):
    """A tiny training with a privileged GRU critic, interrupted and resumed, ends as an
    uninterrupted one; its policy.pt is the policy alone and evaluates without the critic."""
    from gnc_meta.evaluation import run_episodes
    from gnc_meta.guidance.networks import load_policy, load_tensors
    from gnc_meta.learning.train import train

    base = experiments.get("mars")
    short = replace(base.sim, initial=replace(base.sim.initial, position_m=replace(
        base.sim.initial.position_m, low=(0, -100, 400), high=(200, 100, 500))))
    spec = replace(base, sim=short, critic_input="shaping_altitude", critic_recurrent=True)
    pid = parse_policy("mlp")
    cfg = config_for(pid, 8, spec, episodes_per_update=2, checkpoint_every=2, policy_epochs=2, value_epochs=2)
    whole = train(spec, pid, cfg, 0, tmp_path / "whole")
    train(spec, pid, replace(cfg, episodes=4), 0, tmp_path / "parts")
    parts = train(spec, pid, cfg, 0, tmp_path / "parts", resume=True)
    a, b = (load_tensors(r.out_dir / "checkpoint.pt") for r in (whole, parts))
    assert int(a["ppo"]["critic_scaler"]["count"]) > 0
    for key in ("critic_scaler", "value", "policy"):
        assert all(torch.equal(a["ppo"][key][k], b["ppo"][key][k]) for k in a["ppo"][key])
    assert a["identity"]["train"]["critic_input"] == "shaping_altitude"
    payload = load_tensors(whole.out_dir / "policy.pt")
    assert payload["training"]["train"]["critic_input"] == "shaping_altitude"  # in the policy's contract
    assert not any(k.startswith("value") for k in payload["policy"])
    frame, _ = run_episodes(spec.sim, load_policy(whole.out_dir / "policy.pt"), 5, 0)
    assert len(frame) == 5


@pytest.mark.parametrize("vector", [False, True], ids=["env", "vector"])
def test_gymnasium_env_exposes_the_privileged_features(vector):
    n = 3
    if vector:
        env = gymnasium.make_vec("gnc_meta/Exp6-v0", num_envs=n, vectorization_mode="vector_entry_point")
    else:
        env = gymnasium.make("gnc_meta/Exp6-v0")
    obs, info = env.reset(seed=4)
    sim = env.unwrapped.sim if not vector else env.sim
    st, params = sim.rows.state, sim.rows.params
    truth = shaping_features(PRIVILEGED_FEATURES["shaping"], sim.spec.shaping, st.r, st.v, params.shaping_speed)
    expected = truth.float().numpy() if vector else truth[0].float().numpy()
    np.testing.assert_array_equal(info["privileged"], expected)
    action = np.zeros((n, 3) if vector else 3, dtype=np.float32)
    obs, _, _, _, info = env.step(action)
    assert info["privileged"].shape == ((n, 4) if vector else (4,)) and obs.shape == ((n, 10) if vector else (10,))
    env.close()


def test_env_privileged_features_default_to_the_experiments_critic_and_can_be_chosen():
    _, info = gymnasium.make("gnc_meta/Exp1-v0").reset(seed=0)
    assert "privileged" not in info
    _, info = gymnasium.make("gnc_meta/Exp4-v0", privileged="shaping_altitude").reset(seed=0)
    assert info["privileged"].shape == (5,)
    with pytest.raises(ValueError, match="privileged"):
        gymnasium.make("gnc_meta/Exp1-v0", privileged="velocity")
