"""Gymnasium environments on top of the batched `LanderSim`.

* `LanderEnv(spec)`: one episode at a time (a `LanderSim` with one row).
* `LanderVectorEnv(spec, num_envs)`: `num_envs` episodes as the rows of ONE
  batched `LanderSim`, with Gymnasium 1.x's next-step (default) or same-step autoreset.

Both speak the paper's interface. The action is the commanded thrust divided by
T_max, declared as Box(-1, 1, (3,)): on Mars the thrust a * T_max is norm-clipped to
[T_min, T_max], so the unit box (which holds the unit ball) reaches every feasible
thrust; the asteroid's pulsed thrusters fire per axis at |a_i| > 1/3. Any finite
action is still accepted and means what it always did (a larger command is
norm-clipped by the simulator, DR/DV's often are), so nothing is clipped here;
Stable-Baselines3 clips its own policies' actions to the box. The observation is the
spec's feature vector (`LanderSim.observe().vector`), as float32: the paper's
`[v - v_targ (3), z, t_go]`, with t_go >= 0 and the rest unbounded (velocity and
altitude have no physical limit before an episode ends; see `observation_space`).
The simulator itself runs in float64. The reward is the sum of the two streams of
`StepOutput` (dense shaping + landing bonus); both are also in `info`.

Every experiment of `gnc_meta.experiments.REGISTRY` is registered as
`gnc_meta/<Name>-v0` (mars -> gnc_meta/Mars-v0, exp1 -> gnc_meta/Exp1-v0) on
`import gnc_meta` (gnc_meta.registration, which imports neither torch nor this module;
`gymnasium.register_envs(gnc_meta)` keeps that import from looking unused);
`gymnasium.make("gnc_meta/Exp1-v0")` gives the test environment of the experiment and
`gymnasium.make("gnc_meta/Exp1-v0", train=True)` its training environment. `gymnasium.make_vec("gnc_meta/Exp1-v0", num_envs=n,
vectorization_mode="vector_entry_point")` builds a `LanderVectorEnv` (the registered
vector entry point, also the default mode; pass `autoreset_mode="same_step"` for
same-step autoreset). `render_mode="rgb_array"` (and "human", in a matplotlib window,
when there is a display) draws the trajectory so far (gnc_meta.rendering).

Privileged features: `privileged="shaping"` (a name of gnc_meta.sim.sensors.PRIVILEGED_FEATURES;
the experiment's `critic_input` by default, so "shaping" in exp6) puts the ground-truth features
that our critic trains on in `info["privileged"]` at every reset and step, float32, for the state
of the observation returned with them: for an outside agent's critic (asymmetric actor-critic).
The policy must not use them: deployed, it sees only the observation.

Terminal statistics (the `info` of the last step of an episode) use the column
names of `gnc_meta.evaluation.run_episodes`: r_f, v_f (3-vectors), r_f_norm_m,
v_f_norm_mps, fuel_kg, glideslope_deg, time_s, success, outcome.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from gnc_meta import experiments
from gnc_meta.registration import env_id, register_envs
from gnc_meta.sim import state as sim_state
from gnc_meta.sim.lander import OUTCOME_NAMES, LanderSim, Observation, Rows, StepOutput
from gnc_meta.sim.sensors import POLICY_OBSERVATION, PRIVILEGED_FEATURES, AltimeterSpec, StateFeatures
from gnc_meta.sim.spec import LanderSpec

# initial_state keys -> shape of one episode's value ((): scalar): the per-episode draws
# of gnc_meta.sim.state (omega and asteroid_mass_kg with asteroid dynamics only).
INITIAL_STATE_KEYS: dict[str, tuple[int, ...]] = {
    key: f.metadata["shape"] for key, f in sim_state.ALL_DRAWS.items()}
RESET_OPTION_KEYS = ("initial_state",)
TERMINAL_KEYS = ("r_f", "v_f", "r_f_norm_m", "v_f_norm_mps", "fuel_kg", "glideslope_deg",
                 "time_s", "success", "outcome")


def _observation_space(spec: LanderSpec) -> spaces.Box:
    """Bounds that physics gives, infinite where it gives none: t_go = |r| / |v| >= 0 and an
    altimeter's slant ranges lie in [0, max_range_m]; velocities (v - v_targ, Doppler) and
    the altitude z have no limit before an episode ends (a diverging lander keeps
    accelerating until the divergence test stops it). A sensor this does not know gets
    infinite bounds."""
    low = np.full(spec.obs_dim, -np.inf, dtype=np.float32)
    high = np.full(spec.obs_dim, np.inf, dtype=np.float32)
    sensor = spec.observation
    if isinstance(sensor, StateFeatures):
        low[-1] = 0.0  # t_go, the last feature
    elif isinstance(sensor, AltimeterSpec):
        k = sensor.beams.beams  # [ranges (K), Doppler (K)]
        low[:k], high[:k] = 0.0, sensor.max_range_m
    return spaces.Box(low, high, (spec.obs_dim,), np.float32)


def _action_space() -> spaces.Box:
    # The unit box reaches every feasible thrust (see the module docstring); larger finite
    # commands are still accepted, with the simulator's norm clip, as DR/DV needs.
    return spaces.Box(-1.0, 1.0, (LanderSim.act_dim,), np.float32)


ACTION_LIMIT = 1e6  # |a| = 1 is T_max: far beyond it the thrust is norm-clipped anyway


def _bounded_action(a: np.ndarray, spec: LanderSpec) -> np.ndarray:
    """`a` (..., 3) with any row whose largest |component| exceeds ACTION_LIMIT scaled down
    to it. Near 1e308, a * T_max overflows to inf and the norm clip then makes the state NaN;
    the simulator clips the thrust to T_max anyway, so the shrunk command (same direction)
    gives the same thrust. Pulsed thrusters (asteroid) compare each component with a
    threshold, which scaling would change: their actions are left as they are."""
    if spec.pulsed is not None:
        return a
    peak = np.abs(a).max(axis=-1, keepdims=True)
    return a * (ACTION_LIMIT / np.maximum(peak, ACTION_LIMIT))  # a factor of exactly 1 below the limit


def _torch_generator(np_random: np.random.Generator) -> torch.Generator:
    """A torch.Generator seeded from the env's `np_random` (gymnasium's seeding convention)."""
    seed = int(np_random.integers(0, 2**63 - 1, dtype=np.int64))
    return torch.Generator().manual_seed(seed)


def _check_options(options: dict[str, Any] | None) -> dict[str, Any] | None:
    """The `initial_state` dict of reset options (None if not given); rejects unknown keys."""
    if not options:
        return None
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict, got {type(options).__name__}")
    unknown = sorted(set(options) - set(RESET_OPTION_KEYS))
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; valid options: {list(RESET_OPTION_KEYS)}")
    state = options.get("initial_state")
    if state is None:
        return None
    if not isinstance(state, dict):
        raise ValueError(f"options['initial_state'] must be a dict, got {type(state).__name__}")
    unknown = sorted(set(state) - set(INITIAL_STATE_KEYS))
    if unknown:
        meaning = "; ".join(f"{key}: {f.metadata['doc']} [{f.metadata['unit']}]"
                            for key, f in sim_state.ALL_DRAWS.items())
        raise ValueError(f"unknown initial_state key(s) {unknown}; valid keys: {list(INITIAL_STATE_KEYS)} "
                         f"({meaning})")
    return state


def initial_state_ranges(spec: LanderSpec) -> dict[str, tuple[float, float]]:
    """The [low, high] each value (each component) of an initial_state key may take: the mass
    from the dry mass to 10 nominal wet masses; the others wide enough for any experiment's
    draws and any what-if, narrow enough that nothing absurd reaches the policy (a 1e-30 kg
    lander gave observations near 1e32)."""
    vehicle = spec.vehicle
    return {"r": (-1e7, 1e7), "v": (-1e4, 1e4), "env_accel": (-100.0, 100.0), "thrust_scale": (0.0, 10.0),
            "bias_r": (-10.0, 10.0), "bias_v": (-10.0, 10.0), "omega": (-1.0, 1.0),
            "m": (vehicle.dry_mass_kg, 10.0 * vehicle.nominal_wet_mass_kg),
            "asteroid_mass_kg": (0.0, 1e21)}  # 0: no asteroid gravity (exp6-authors)


def apply_initial_state(rows: Rows, state: dict[str, Any], spec: LanderSpec) -> None:
    """Overwrite the draws of freshly sampled `rows` (N rows) with the values in `state`,
    in place, and restart their state from the draws.

    Each value is one episode's value (shape (3,) or scalar), used for every
    row, or one value per row (shape (N, 3) or (N,)). What follows from the
    draws follows (the state from r, v, m; the shaping speed |v| unless
    spec.shaping.v0_mps fixes it). Keys not given keep their random draw, so a partial
    override leaves the other draws exactly as an un-overridden reset with the
    same seed would have them."""
    n = len(rows)
    fields = {f.metadata["key"]: f for f in sim_state.draws(spec)}
    ranges = initial_state_ranges(spec)
    values = {}
    for key, value in state.items():
        if key not in fields:
            raise ValueError(f"initial_state[{key!r}] is not drawn in this experiment "
                             f"(only with asteroid dynamics); its keys: {list(fields)}")
        shape = INITIAL_STATE_KEYS[key]
        try:
            arr = torch.as_tensor(np.asarray(value, dtype=np.float64))
        except (TypeError, ValueError) as e:
            raise ValueError(f"initial_state[{key!r}] must be numeric, got {value!r}") from e
        if tuple(arr.shape) == shape:
            arr = arr.expand(n, *shape)
        elif tuple(arr.shape) != (n, *shape):
            want = f"{shape or 'a scalar'}" + (f" or {(n, *shape)}" if n > 1 else "")
            raise ValueError(f"initial_state[{key!r}] must have shape {want}, got {tuple(arr.shape)}")
        if not bool(torch.isfinite(arr).all()):
            raise ValueError(f"initial_state[{key!r}] must be finite, got {value!r}")
        low, high = ranges[key]
        if not bool(((arr >= low) & (arr <= high)).all()):
            unit = fields[key].metadata["unit"]
            raise ValueError(f"initial_state[{key!r}] ({fields[key].metadata['doc']}) must be from {low:g} to "
                             f"{high:g} {unit}{' per component' if shape else ''}, got {value!r}")
        values[key] = arr.to(dtype=rows.state.r.dtype, device=rows.state.r.device).clone()
    for key, arr in values.items():
        setattr(rows.params, fields[key].name, arr)
    sim_state.derive(rows.params, spec)
    rows.state = sim_state.LanderState.initial(rows.params)


def check_privileged(name: str | None) -> None:
    if name is not None and name not in PRIVILEGED_FEATURES:
        raise ValueError(f"privileged must be None or one of {sorted(PRIVILEGED_FEATURES)}, got {name!r}")


def _observed(sim: LanderSim, info: dict[str, Any]) -> np.ndarray:
    """The observation of every row (float32); the privileged features go to info["privileged"]
    when the simulator computes them."""
    seen = sim.observe()
    if seen.privileged is not None:
        info["privileged"] = seen.privileged.to(torch.float32).numpy()
    return seen.vector.to(torch.float32).numpy()


def _terminal_info(sim: LanderSim, out: StepOutput, mask: torch.Tensor) -> dict[str, Any]:
    """Terminal statistics of the rows in `mask`, batched (numpy, first axis = rows)."""
    stats = sim.terminal_stats(mask)
    r, v = stats.r, stats.v
    return {
        "r_f": r.numpy().copy(), "v_f": v.numpy().copy(),
        "r_f_norm_m": r.norm(dim=-1).numpy().copy(),
        "v_f_norm_mps": v.norm(dim=-1).numpy().copy(),
        "fuel_kg": stats.fuel_kg.numpy().copy(),
        "glideslope_deg": stats.glideslope_deg.numpy().copy(),
        "time_s": stats.time_s.numpy().copy(),
        "success": out.success[mask].numpy().copy(),
        "outcome": np.array([OUTCOME_NAMES[int(o)] for o in out.outcome[mask]], dtype=object),
    }


class LanderEnv(gymnasium.Env):
    """One landing episode of `spec` (a `LanderSpec`) per reset.

    Observation: float32 (5,) `[v - v_targ, z, t_go]` (asteroid: (4,), without z).
    Action: (3,) thrust / T_max in Box(-1, 1); any finite action is accepted, with the
    simulator's norm clip (module docstring). Reward: reward_shaping + reward_terminal.
    terminated: touchdown (z < 0); truncated: time limit or divergence.

    `render_mode="rgb_array"`: `render()` returns a (320, 640, 3) uint8 frame of the
    trajectory so far (side and top views, target, thrust vector); "human" shows the
    same frames in a matplotlib window after every reset and step (with no display it
    warns and shows nothing). One frame per navigation step, at `render_fps`.

    `reset(seed, options={"initial_state": {...}})` replays a chosen initial
    condition; keys r (3), v (3), m (scalar), env_accel (3; a_env + gravity),
    thrust_scale (3), bias_r (3), bias_v (3), and with asteroid dynamics omega (3)
    and asteroid_mass_kg (scalar) (`INITIAL_STATE_KEYS`, from gnc_meta.sim.state);
    missing keys are drawn at random.

    The full `Observation` (navigation estimate and initial mass that DR/DV
    needs) is `env.unwrapped.sim.observe()`; the true state is `env.unwrapped.sim.rows.state`
    and the episode's draws `env.unwrapped.sim.rows.params`.
    """

    # 5 frames per second: real time on Mars (0.2 s navigation period), sped up on the asteroid.
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 5}

    def __init__(self, spec: LanderSpec, render_mode: str | None = None, privileged: str | None = None):
        check_privileged(privileged)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        super().__init__()
        # `self.spec` is gymnasium's EnvSpec (set by gymnasium.make); keep ours apart.
        self.lander_spec = spec
        self.privileged = privileged
        self.observation_space = _observation_space(spec)
        self.action_space = _action_space()
        self.render_mode = render_mode
        self.sim: LanderSim | None = None
        self._done = True
        # What render() draws: positions so far [m] and the last thrust [N] (rendering only).
        self._path: list[np.ndarray] = []
        self._thrust: np.ndarray | None = None
        if render_mode:  # matplotlib only when rendering: importing it costs about 0.6 s
            from gnc_meta.rendering import FrameDrawer, HumanWindow

            self._drawer = FrameDrawer()
            self._window = HumanWindow(self.metadata["render_fps"]) if render_mode == "human" else None
        else:
            self._drawer = self._window = None

    def _obs(self, info: dict[str, Any]) -> np.ndarray:
        obs = _observed(self.sim, info)
        if "privileged" in info:
            info["privileged"] = info["privileged"][0]
        return obs[0]

    def observation(self) -> Observation:
        """The full observation of the current state (what batched controllers take)."""
        if self.sim is None:
            raise RuntimeError("call reset() before observation()")
        return self.sim.observe()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = _check_options(options)
        sim = LanderSim(self.lander_spec, 1, _torch_generator(self.np_random), privileged=self.privileged)
        if state:
            apply_initial_state(sim.rows, state, self.lander_spec)
        self.sim = sim
        self._done = False
        if self.render_mode:
            self._path, self._thrust = [self._position()], None
            self._show()
        info: dict[str, Any] = {}
        return self._obs(info), info

    def _position(self) -> np.ndarray:
        return self.sim.rows.state.r[0].numpy().copy()

    def _frame(self) -> np.ndarray:
        st = self.sim.rows.state
        title = (f"{self.spec.id if self.spec else 'gnc-meta lander'}   t = {float(st.t[0]):.1f} s   "
                 f"|r| = {float(st.r[0].norm()):.1f} m   |v| = {float(st.v[0].norm()):.2f} m/s   "
                 f"m = {float(st.m[0]):.1f} kg")
        thrust_max = self.lander_spec.action_scale_n * (3 ** 0.5 if self.lander_spec.pulsed else 1.0)
        return self._drawer.draw(np.stack(self._path), self._thrust, thrust_max, title)

    def _show(self) -> None:
        if self._window is not None:
            self._window.show(self._frame())

    def render(self):
        """rgb_array: the current frame, (H, W, 3) uint8; human: None (frames are shown by
        reset and step); no render_mode: None with a warning, as gymnasium's envs do."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; "
                                  "create the env with render_mode='rgb_array' or 'human'")
            return None
        if self.sim is None:
            raise RuntimeError("call reset() before render()")
        if self.render_mode == "rgb_array":
            return self._frame()
        return None

    def close(self):
        if self._window is not None:
            self._window.close()

    def step(self, action):
        if self.sim is None or self._done:
            raise RuntimeError("the episode is over (or never started): call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (LanderSim.act_dim,):
            raise ValueError(f"action must have shape ({LanderSim.act_dim},), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a}")
        a = _bounded_action(a, self.lander_spec)
        out = self.sim.step(torch.from_numpy(a).unsqueeze(0))
        if self.render_mode:
            self._path.append(self._position())
            self._thrust = out.thrust[0].numpy().copy()
            self._show()
        shaping, terminal = float(out.reward_shaping[0]), float(out.reward_terminal[0])
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        info: dict[str, Any] = {"reward_shaping": shaping, "reward_terminal": terminal}
        if terminated or truncated:
            self._done = True
            stats = _terminal_info(self.sim, out, out.done)
            info.update({
                "r_f": stats["r_f"][0], "v_f": stats["v_f"][0],
                "r_f_norm_m": float(stats["r_f_norm_m"][0]),
                "v_f_norm_mps": float(stats["v_f_norm_mps"][0]),
                "fuel_kg": float(stats["fuel_kg"][0]),
                "glideslope_deg": float(stats["glideslope_deg"][0]),
                "time_s": float(stats["time_s"][0]),
                "success": bool(stats["success"][0]),
                "outcome": str(stats["outcome"][0]),
            })
        return self._obs(info), shaping + terminal, terminated, truncated, info


class LanderVectorEnv(VectorEnv):
    """`num_envs` episodes of `spec` as the rows of one batched `LanderSim`.

    Spaces: `single_action_space` Box(-1, 1, (3,)) and `single_observation_space` as
    `LanderEnv`'s, batched. Every step `infos` has reward_shaping and reward_terminal,
    (num_envs,) float64 arrays. Autoreset follows Gymnasium 1.x's `autoreset_mode`
    (`metadata["autoreset_mode"]`, https://farama.org/Vector-Autoreset-Mode):

    * "next_step" (Gymnasium's default, which its vector wrappers such as
      NormalizeObservation require): the step that ends a row's episode returns its
      last observation, reward, terminated / truncated and, in `infos`, its terminal
      statistics (keys as `LanderEnv`'s last info, batched, with `infos["_<key>"]`
      masks; zeros / None elsewhere). The next `step` starts a new episode in that row,
      ignores its action and returns the first observation, reward 0, not done.
    * "same_step": when rows finish, `step` returns the new episodes' first
      observations in their place, and the reward, terminated and truncated of the
      episode that just finished; for the finished rows only, `infos["final_obs"]`
      (object array (num_envs,) of last observations, None elsewhere, mask
      `infos["_final_obs"]`) and `infos["final_info"]` (the terminal statistics as
      above, with `final_info["_<key>"]` masks). The convention of CleanRL's GAE loop.

    `reset(options={"initial_state": {...}})` takes the same keys as
    `LanderEnv`, with one value for every row or one per row ((num_envs, 3) /
    (num_envs,)); autoreset rows are always drawn at random.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, spec: LanderSpec, num_envs: int, render_mode: str | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, privileged: str | None = None):
        check_privileged(privileged)
        if render_mode is not None:
            raise ValueError(f"LanderVectorEnv has no render modes, got render_mode={render_mode!r}; render one "
                             "episode with gymnasium.make(..., render_mode='rgb_array')")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        # An AutoresetMode, its value ("SameStep") or its name in any case ("same_step").
        modes = {key: m for m in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP) for key in (m, m.value, m.name)}
        upper = autoreset_mode.upper() if isinstance(autoreset_mode, str) else autoreset_mode
        mode = modes.get(upper, modes.get(autoreset_mode))
        if mode is None:
            raise ValueError(f"autoreset_mode must be 'next_step' or 'same_step' (gymnasium.vector.AutoresetMode), "
                             f"got {autoreset_mode!r}")
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.lander_spec = spec
        self.privileged = privileged
        self.num_envs = int(num_envs)
        self.single_observation_space = _observation_space(spec)
        self.single_action_space = _action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self.sim: LanderSim | None = None
        self._restart = torch.zeros(self.num_envs, dtype=torch.bool)  # next_step: rows to start anew

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = _check_options(options)
        sim = LanderSim(self.lander_spec, self.num_envs, _torch_generator(self.np_random), privileged=self.privileged)
        if state:
            apply_initial_state(sim.rows, state, self.lander_spec)
        self.sim = sim
        self._restart = torch.zeros(self.num_envs, dtype=torch.bool)
        info: dict[str, Any] = {}
        return _observed(sim, info), info

    def _batched_terminal_info(self, out: StepOutput, done: torch.Tensor) -> dict[str, Any]:
        """Terminal statistics of the rows in `done`, as (num_envs, ...) arrays with `_<key>` masks."""
        mask = done.numpy().copy()
        idx = np.flatnonzero(mask)
        info: dict[str, Any] = {}
        for key, value in _terminal_info(self.sim, out, done).items():
            if value.dtype == object:
                full = np.full(self.num_envs, None, dtype=object)
            else:
                full = np.zeros((self.num_envs, *value.shape[1:]), dtype=value.dtype)
            full[idx] = value
            info[key], info[f"_{key}"] = full, mask.copy()
        return info

    def step(self, actions):
        if self.sim is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, LanderSim.act_dim):
            raise ValueError(f"actions must have shape ({self.num_envs}, {LanderSim.act_dim}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("actions must be finite")
        a = _bounded_action(a, self.lander_spec)
        # next_step: rows that finished on the last step are stepped with the rest (one batch)
        # and then started anew; what that step gave them is dropped.
        restart = self._restart
        out = self.sim.step(torch.from_numpy(a))
        done = out.done & ~restart
        shaping = torch.where(restart, 0.0, out.reward_shaping)
        terminal = torch.where(restart, 0.0, out.reward_terminal)
        terminated, truncated = out.terminated & ~restart, out.truncated & ~restart
        everyone = np.ones(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {
            "reward_shaping": shaping.numpy().copy(), "_reward_shaping": everyone,
            "reward_terminal": terminal.numpy().copy(), "_reward_terminal": everyone.copy(),
        }
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            if bool(done.any()):
                mask = done.numpy().copy()
                last_obs = self.sim.observe().vector.to(torch.float32).numpy()
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(mask):
                    final_obs[i] = last_obs[i].copy()
                infos.update({"final_obs": final_obs, "_final_obs": mask.copy(),
                              "final_info": self._batched_terminal_info(out, done), "_final_info": mask.copy()})
                self.sim.reset_rows(done)
        else:
            if bool(done.any()):
                infos.update(self._batched_terminal_info(out, done))
            self.sim.reset_rows(restart)
            self._restart = done.clone()
        reward = (shaping + terminal).numpy().copy()
        obs = _observed(self.sim, infos)
        if "privileged" in infos:
            infos["_privileged"] = everyone.copy()
        return obs, reward, terminated.numpy().copy(), truncated.numpy().copy(), infos


# ----- registration --------------------------------------------------------
_EXPERIMENTS_CRITIC = object()  # default of `privileged`: what the experiment's critic sees


def _lander_spec(experiment: str, train: bool, privileged) -> tuple[LanderSpec, str | None]:
    """The experiment's test (or training) simulator and its privileged feature set: the
    experiment's critic's unless `privileged` names one (or is None: none)."""
    exp = experiments.get(experiment)
    if privileged is _EXPERIMENTS_CRITIC:
        privileged = None if exp.critic_input == POLICY_OBSERVATION else exp.critic_input
    return exp.training_sim if train else exp.sim, privileged


def make_env(experiment: str, train: bool = False, render_mode: str | None = None,
             privileged: str | None = _EXPERIMENTS_CRITIC) -> LanderEnv:
    """LanderEnv of an experiment: its test environment, or its training one if `train`."""
    spec, privileged = _lander_spec(experiment, train, privileged)
    return LanderEnv(spec, render_mode=render_mode, privileged=privileged)


def make_vector_env(experiment: str, num_envs: int, train: bool = False, render_mode: str | None = None,
                    autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                    privileged: str | None = _EXPERIMENTS_CRITIC) -> LanderVectorEnv:
    """LanderVectorEnv of an experiment (test environment, or training one if `train`)."""
    spec, privileged = _lander_spec(experiment, train, privileged)
    return LanderVectorEnv(spec, num_envs, render_mode=render_mode, autoreset_mode=autoreset_mode,
                           privileged=privileged)


__all__ = ["LanderEnv", "LanderVectorEnv", "apply_initial_state", "env_id", "make_env",
           "make_vector_env", "register_envs", "INITIAL_STATE_KEYS", "TERMINAL_KEYS"]
