"""PPO and the recurrent machinery: sequence-vs-step equivalence, returns, the clip
servo, a memory task, a tiny Mars training that improves, checkpoints and resume."""

from __future__ import annotations

import math
from dataclasses import replace

import pandas as pd
import pytest
import torch

from gnc_meta import experiments
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.guidance.networks import ObsScaler, PolicyNet, load_policy
from gnc_meta.learning import ppo
from gnc_meta.learning.ppo import (
    PPO,
    ClipServo,
    TrainConfig,
    chunk,
    chunk_start,
    collect,
    discounted_returns,
)
from gnc_meta.learning.train import CheckpointError, config_for, train
from gnc_meta.sim.lander import LANDED, RUNNING, StepOutput, TerminalStats


def test_gru_over_padded_chunks_equals_stepping_one_step_at_a_time():
    torch.manual_seed(0)
    net = PolicyNet(5, 3, recurrent=True)
    L, E, T = 45, 4, 15
    obs = torch.randn(L, E, 5)
    lengths = torch.tensor([45, 30, 17, 3])
    mask = torch.arange(L).unsqueeze(1) < lengths  # (L, E)
    obs = obs * mask.unsqueeze(-1)
    # Step by step from a zero state, storing the state before each step (as the rollout does).
    h = torch.zeros(1, E, net.trunk.hidden_size)
    step_out, h_before = [], []
    with torch.no_grad():
        for t in range(L):
            h_before.append(h[0])
            y, h = net(obs[t].unsqueeze(1), h)
            step_out.append(y[:, 0])
    step_out = torch.stack(step_out)  # (L, E, 3)
    h_before = torch.stack(h_before)
    # Chunked: (K*E, T) sequences starting from the stored states, in one fused call.
    with torch.no_grad():
        seq_out, _ = net(chunk(obs, T), chunk_start(h_before, T))
    expected = chunk(step_out, T)
    m = chunk(mask, T)
    assert torch.allclose(seq_out[m], expected[m], atol=1e-5)


def test_discounted_returns_match_closed_form():
    gamma, r = 0.9, 2.0
    lengths = [5, 3, 1]
    L = 6
    mask = (torch.arange(L).unsqueeze(1) < torch.tensor(lengths)).float()
    rewards = torch.full((L, 3), r) * mask + (1 - mask) * 99.0  # padding must not leak in
    g = discounted_returns(rewards, mask, gamma)
    for e, n in enumerate(lengths):
        for k in range(n):
            assert g[k, e].item() == pytest.approx(r * (1 - gamma ** (n - k)) / (1 - gamma), rel=1e-6)
        assert torch.all(g[n:, e] == 0)


def test_two_streams_scaled_by_one_minus_gamma():
    cfg = TrainConfig()
    L, E = 4, 1
    mask = torch.ones(L, E, dtype=torch.bool)
    rollout = ppo.Rollout(obs=torch.zeros(L, E, 5), raw_obs=torch.zeros(L, E, 5, dtype=torch.float64),
                          action=torch.zeros(L, E, 3), logp=torch.zeros(L, E),
                          reward_shaping=torch.ones(L, E), reward_terminal=torch.tensor([[0.], [0.], [0.], [10.]]),
                          mask=mask, h_policy=None, stats={})
    target = ppo.value_targets(rollout, cfg)
    g_s = (1 - 0.95 ** 4) / (1 - 0.95)
    g_t = 10 * 0.995 ** 3
    assert target[0, 0].item() == pytest.approx(0.05 * g_s + 0.005 * g_t, rel=1e-6)


def test_clip_servo_rules():
    cfg = TrainConfig()
    servo = ClipServo(cfg)
    servo.update(cfg.kl_target / 4)  # too little change: open the clip
    assert servo.clip == pytest.approx(0.15) and servo.lr_multiplier == 1.0
    servo.update(0.0)
    assert servo.clip == pytest.approx(0.225) and servo.lr_multiplier == 1.0  # lr moves only once clip > 0.25
    servo.update(0.0)
    assert servo.clip == pytest.approx(0.3375) and servo.lr_multiplier == pytest.approx(1.5)
    servo.update(0.0)
    assert servo.clip == cfg.clip_max and servo.lr_multiplier == pytest.approx(2.25)  # capped at 0.5
    mult = servo.lr_multiplier
    servo.update(cfg.kl_target)  # inside the band: nothing moves
    assert servo.clip == cfg.clip_max and servo.lr_multiplier == mult
    for _ in range(20):
        servo.update(cfg.kl_target * 3)  # too much change: close the clip, then the lr
    assert servo.clip == cfg.clip_min
    assert servo.lr_multiplier == pytest.approx(cfg.lr_multiplier_min)


def test_scaler_exact_running_moments():
    torch.manual_seed(1)
    data = torch.randn(1000, 5, dtype=torch.float64) * torch.tensor([1., 2, 3, 4, 5]) + 7
    scaler = ObsScaler(5)
    for part in data.split(137):
        scaler.update(part)
    assert torch.allclose(scaler.mean, data.mean(0), atol=1e-10)
    assert torch.allclose(scaler.std, data.std(0, unbiased=False), atol=1e-10)
    x = torch.ones(2, 5)
    expected = (x.double() - data.mean(0)) / (3 * (data.std(0, unbiased=False) + 0.1))
    assert torch.allclose(scaler(x).double(), expected, atol=1e-6)


class CueRecall:
    """Memory task: a cue +-1 is shown at the first step only; the bonus at the
    last step is -|a - cue|. Only a policy with memory can do better than -1."""

    length = 4

    def __init__(self, n: int, generator: torch.Generator):
        self.cue = torch.where(torch.rand(n, generator=generator) < 0.5, -1.0, 1.0)
        self.t = 0
        self.n = n

    def observe(self):
        shown = self.cue if self.t == 0 else torch.zeros(self.n)
        vector = torch.stack([shown, torch.full((self.n,), self.t / self.length)], -1)
        return type("Obs", (), {"vector": vector.double()})()

    def step(self, action):
        self.t += 1
        last = self.t == self.length
        bonus = -(action[:, 0].double() - self.cue.double()).abs() if last else torch.zeros(self.n, dtype=torch.float64)
        done = torch.full((self.n,), last)
        return StepOutput(torch.zeros(self.n, dtype=torch.float64), bonus, done, torch.zeros(self.n, dtype=torch.bool),
                          torch.full((self.n,), LANDED if last else RUNNING), done, torch.zeros(self.n, 3))

    def terminal_stats(self, mask):
        k = int(mask.sum())
        zeros = torch.zeros(k, dtype=torch.float64)
        return TerminalStats(torch.zeros(k, dtype=torch.long), torch.zeros(k, 3, dtype=torch.float64),
                             torch.zeros(k, 3, dtype=torch.float64), zeros, zeros, zeros)


def _train_cue(recurrent: bool, updates: int = 60) -> float:
    torch.manual_seed(0)
    cfg = TrainConfig(recurrent=recurrent, unroll_steps=CueRecall.length)
    agent = PPO(2, 1, cfg)
    sim_gen, act_gen = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)
    T = cfg.unroll_steps if recurrent else 1
    _, raw = collect(CueRecall, agent.policy, agent.scaler, 30, sim_gen, act_gen, T)
    agent.scaler.update(raw)
    for _ in range(updates):
        rollout, raw = collect(CueRecall, agent.policy, agent.scaler, 30, sim_gen, act_gen, T)
        agent.scaler.update(raw)
        agent.update(rollout)
    # Deterministic test: the mean action at the last step.
    sim = CueRecall(500, torch.Generator().manual_seed(9))
    h = None
    with torch.no_grad():
        for _ in range(CueRecall.length):
            mean, h = agent.policy(agent.scaler(sim.observe().vector).unsqueeze(1), h)
            out = sim.step(mean[:, 0])
    return float(out.reward_terminal.mean())


@pytest.mark.parametrize("recurrent", [False, True], ids=["mlp", "gru"])
def test_rescale_before_update(recurrent):
    """With the scaler the rollout saw, rescaling changes nothing (the recomputed old
    log-probabilities equal the rollout's to float error, so the update matches); with the
    scaler updated by the rollout, the fit sees the rescaled observations."""
    def one_update(rescale: bool, refit_scaler: bool):
        torch.manual_seed(0)
        agent = PPO(2, 1, TrainConfig(recurrent=recurrent, unroll_steps=CueRecall.length,
                                      rescale_before_update=rescale))
        sim_gen, act_gen = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)
        _, raw = collect(CueRecall, agent.policy, agent.scaler, 30, sim_gen, act_gen, CueRecall.length)
        agent.scaler.update(raw)
        rollout, raw = collect(CueRecall, agent.policy, agent.scaler, 30, sim_gen, act_gen, CueRecall.length)
        if refit_scaler:
            agent.scaler.update(raw + 1.0)  # a visibly different scaler
        agent.update(rollout)
        return torch.cat([p.detach().flatten() for p in agent.policy.parameters()])

    plain = one_update(False, False)
    assert torch.allclose(one_update(True, False), plain, atol=1e-5)
    assert not torch.allclose(one_update(True, True), one_update(False, True), atol=1e-4)


def test_memory_task_gru_beats_mlp():
    gru, mlp = _train_cue(True), _train_cue(False)
    assert mlp < -0.8, f"the MLP cannot see the cue at the last step, yet scored {mlp:.3f}"
    assert gru > -0.5, f"the GRU should recall the cue, scored {gru:.3f}"
    assert gru > mlp + 0.4


def _tiny_config(spec, policy, **overrides):
    return config_for(parse_policy(policy), 40, spec, episodes_per_update=8, checkpoint_every=2, **overrides)


def test_tiny_mars_training_improves(tmp_path):
    """A short-episode Mars variant (start 400-500 m up, slow): 26 PPO updates must
    measurably improve the deterministic policy on the same 200 test episodes."""
    from dataclasses import replace

    from gnc_meta.evaluation import run_episodes
    from gnc_meta.guidance.catalog import PolicyId
    from gnc_meta.guidance.networks import LearnedPolicy
    from gnc_meta.sim.spec import InitialConditions, box

    mars = experiments.get("mars")
    low = replace(mars.sim, initial=InitialConditions(
        position_m=box((0, 200), (-100, 100), (400, 500)), velocity_mps=box((-10, 0), (-5, 5), (-20, -10))))
    spec = replace(mars, name="mars-low", sim=low)
    pid = parse_policy("mlp")

    def test_return(agent_dir):
        controller = load_policy(agent_dir / "policy.pt")
        df, _ = run_episodes(spec.sim, controller, 200, seed=123)
        return df["r_f_norm_m"].mean(), df["v_f_norm_mps"].mean()

    before = train(spec, pid, config_for(pid, 30, spec), seed=0, results_dir=tmp_path / "before")
    after = train(spec, pid, config_for(pid, 30 * 26, spec), seed=0, results_dir=tmp_path / "after")
    r0, v0 = test_return(before.out_dir)
    r1, v1 = test_return(after.out_dir)
    # Early PPO (KL target 0.001) first learns to brake: the touchdown speed must fall clearly.
    assert v1 < 0.8 * v0, f"deterministic |v_f| {v0:.1f} -> {v1:.1f} m/s (|r_f| {r0:.1f} -> {r1:.1f} m)"
    curve = after.curve
    assert curve["v_mean"].tail(5).mean() < 0.8 * curve["v_mean"].head(5).mean()


def _weights(path):
    return load_policy(path).policy.state_dict()


@pytest.mark.parametrize("policy", ["gru3"])
def test_resume_after_a_crash_gives_the_same_weights(tmp_path, policy):
    spec = experiments.get("mars")
    pid = parse_policy(policy)
    cfg = _tiny_config(spec, policy)
    full = tmp_path / "full"
    train(spec, pid, cfg, seed=3, results_dir=full)

    crashed = tmp_path / "crashed"

    def crash(row):
        if row["update"] == 3:  # checkpoint written at update 2; like kill -9 here
            raise RuntimeError("simulated crash")

    with pytest.raises(RuntimeError):
        train(spec, pid, cfg, seed=3, results_dir=crashed, on_update=crash)
    with pytest.raises(CheckpointError, match="--resume"):
        train(spec, pid, cfg, seed=3, results_dir=crashed)
    train(spec, pid, cfg, seed=3, results_dir=crashed, resume=True)
    a = _weights(full / "mars" / policy / "seed3" / "policy.pt")
    b = _weights(crashed / "mars" / policy / "seed3" / "policy.pt")
    for key in a:
        assert torch.equal(a[key], b[key]), key
    curve_a = pd.read_csv(full / "mars" / policy / "seed3" / "learning_curve.csv")
    curve_b = pd.read_csv(crashed / "mars" / policy / "seed3" / "learning_curve.csv")
    assert len(curve_a) == len(curve_b) == cfg.updates
    assert curve_a["return_mean"].tolist() == curve_b["return_mean"].tolist()


def test_finished_checkpoint_is_reused_and_corrupt_one_is_reported(tmp_path):
    spec = experiments.get("mars")
    pid = parse_policy("mlp")
    cfg = _tiny_config(spec, "mlp")
    train(spec, pid, cfg, seed=0, results_dir=tmp_path)
    again = train(spec, pid, cfg, seed=0, results_dir=tmp_path)
    assert again.skipped
    other = train(spec, pid, cfg, seed=1, results_dir=tmp_path, restart=True)
    assert not other.skipped
    ckpt = tmp_path / "mars" / "mlp" / "checkpoint.pt"
    ckpt.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read checkpoint"):
        train(spec, pid, cfg, seed=0, results_dir=tmp_path)
    (tmp_path / "mars" / "mlp" / "policy.pt").write_bytes(b"garbage")
    from gnc_meta.common.errors import UserError

    with pytest.raises(UserError, match="cannot load policy"):
        load_policy(tmp_path / "mars" / "mlp" / "policy.pt")


def test_resume_with_nothing_to_resume(tmp_path):
    spec = experiments.get("mars")
    with pytest.raises(CheckpointError, match="nothing to resume"):
        train(spec, parse_policy("mlp"), _tiny_config(spec, "mlp"), seed=0, results_dir=tmp_path, resume=True)


def test_train_config_rejects_bad_unroll():
    with pytest.raises(ValueError):
        TrainConfig(unroll_steps=0)
    assert TrainConfig(episodes=30_000).updates == 1000
    assert math.isclose(TrainConfig().kl_target, 0.001)


def test_config_for_gives_every_policy_the_authors_log_variance_rate():
    """One training configuration for every policy kind: the authors' k-row log-variance
    moves k = floor(10 * h3 / 48) = 6 times the policy rate, MLP and GRU alike
    (REFERENCE); only the network kind and unroll differ; an explicit override still wins."""
    spec = experiments.get("exp1")
    gru, mlp = config_for(parse_policy("gru60"), None, spec), config_for(parse_policy("mlp"), None, spec)
    h3 = PPO(spec.training_sim.obs_dim, 3, mlp).policy.trunk.l3.out_features
    assert (gru.recurrent, gru.unroll_steps, gru.log_var_lr_scale) == (True, 60, math.floor(10 * h3 / 48))
    assert (mlp.recurrent, mlp.log_var_lr_scale) == (False, math.floor(10 * h3 / 48))
    assert replace(gru, recurrent=False, unroll_steps=1) == mlp
    assert config_for(parse_policy("gru20"), None, spec, log_var_lr_scale=2.0).log_var_lr_scale == 2.0


@pytest.mark.parametrize("recurrent", [False, True], ids=["mlp", "gru"])
def test_concurrent_update_is_bit_identical(recurrent):
    """The value epochs in a second thread (train.concurrent_update) change nothing but the time."""
    spec = next(iter(experiments.REGISTRY.values()))
    make_sim = ppo.lander_factory(spec.training_sim)
    cfg = TrainConfig(recurrent=recurrent, unroll_steps=5, policy_epochs=4, value_epochs=4)
    agents = []
    for _ in range(2):
        torch.manual_seed(0)
        agents.append(PPO(spec.training_sim.obs_dim, 3, cfg))
    rollout, raw = collect(make_sim, agents[0].policy, agents[0].scaler, 4,
                           torch.Generator().manual_seed(1), torch.Generator().manual_seed(2), 5)
    for agent in agents:
        agent.scaler.update(raw)
    stats = [agent.update(rollout, concurrent=flag) for agent, flag in zip(agents, (False, True))]
    assert stats[0] == stats[1]
    for net in ("policy", "value"):
        a, b = (agent.state_dict()[net] for agent in agents)
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_concurrent_update_reraises_the_value_threads_error(monkeypatch):
    spec = next(iter(experiments.REGISTRY.values()))
    torch.manual_seed(0)
    agent = PPO(spec.training_sim.obs_dim, 3, TrainConfig(recurrent=False, policy_epochs=1, value_epochs=1))
    rollout, _ = collect(ppo.lander_factory(spec.training_sim), agent.policy, agent.scaler, 2,
                         torch.Generator().manual_seed(1), torch.Generator().manual_seed(2), 1)

    def broken(data, v_old):
        raise FloatingPointError("value epochs failed")

    monkeypatch.setattr(agent, "_value_epochs", broken)
    with pytest.raises(FloatingPointError, match="value epochs failed"):
        agent.update(rollout, concurrent=True)


@pytest.mark.parametrize("gru_init, fan_out", [("stacked", 3), ("per_gate", 1)])
def test_gru_init_draws_xavier_normal_over_the_stack_or_each_gate(gru_init, fan_out):
    torch.manual_seed(0)
    layer = PolicyNet(50, 3, recurrent=True, gru_init=gru_init).trunk.l2  # input 500, hidden 122
    H = layer.hidden_size
    for w in (layer.weight_ih_l0, layer.weight_hh_l0):
        expected = math.sqrt(2.0 / (w.shape[1] + fan_out * H))
        for gate in w.detach().chunk(3, dim=0):
            assert float(gate.std()) == pytest.approx(expected, rel=0.05)
    assert float(layer.bias_ih_l0.detach().abs().max()) == 0.0


def test_unknown_gru_init_is_rejected():
    with pytest.raises(ValueError, match="gru_init"):
        PolicyNet(5, 3, recurrent=True, gru_init="orthogonal")


def test_gru_init_is_part_of_a_gru_runs_identity_only():
    from gnc_meta.learning.train import run_differences, run_identity, same_run

    spec = next(iter(experiments.REGISTRY.values()))
    for name, counts in (("mlp", False), ("gru20", True)):
        pid = parse_policy(name)
        new = run_identity(spec, pid, config_for(pid, 300, spec), 0)
        per_gate = run_identity(spec, pid, config_for(pid, 300, spec, gru_init="per_gate"), 0)
        assert same_run(per_gate, new, ignore_budget=False) is not counts
        assert run_differences(per_gate, new) == (["gru_init: per_gate -> stacked"] if counts else [])
        legacy = run_identity(spec, pid, config_for(pid, 300, spec), 0)
        del legacy["train"]["gru_init"]  # written before the field existed: trained stacked
        assert same_run(legacy, new, ignore_budget=False)


def test_trimmed_chunks_train_as_the_padded_ones(monkeypatch):
    """TrainConfig.trim_chunks: the groups hold every running step once, in fewer padded steps,
    and an update on them gives the padded update's statistics and weights to float tolerance."""
    monkeypatch.setattr(ppo, "TRIM_GROUP_COST_STEPS", 0)  # cut whatever it saves, on this small batch
    spec = next(iter(experiments.REGISTRY.values()))
    make_sim = ppo.lander_factory(spec.training_sim)
    T = 40
    rollout = None
    agents = []
    for trim in (False, True):
        torch.manual_seed(0)
        agent = PPO(spec.training_sim.obs_dim, 3, TrainConfig(unroll_steps=T, policy_epochs=4, value_epochs=4,
                                                             trim_chunks=trim))
        if rollout is None:
            rollout, raw = collect(make_sim, agent.policy, agent.scaler, 8,
                                   torch.Generator().manual_seed(1), torch.Generator().manual_seed(2), T)
        agent.scaler.update(raw)
        agents.append(agent)
    data = agents[1]._chunks(rollout)
    groups = ppo.trimmed(data)
    assert len(groups) == ppo.TRIM_MAX_GROUPS  # eight episodes of different lengths: their last chunks are short
    assert sum(int(g.mask.sum()) for g in groups) == int(data.mask.sum()) == rollout.steps
    assert sum(g.mask.numel() for g in groups) < data.mask.numel()
    for g in groups:  # each group cut to its longest chunk, and every chunk's steps a prefix
        assert bool((g.mask[:, -1] == 1).any()) and bool((g.mask[:, 1:] <= g.mask[:, :-1]).all())
    padded, cut = (agent.update(rollout) for agent in agents)
    assert padded.policy_epochs == cut.policy_epochs
    for field in ("kl", "value_loss", "explained_variance"):
        assert getattr(cut, field) == pytest.approx(getattr(padded, field), rel=1e-4, abs=1e-7)
    for net in ("policy", "value"):
        a, b = (agent.state_dict()[net] for agent in agents)
        assert all(torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-6) for k in a)
