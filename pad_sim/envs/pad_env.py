"""PAD-v0: the Gymnasium environment over highway-env (contract: this docstring and
:mod:`pad_sim.envs.frames`, which makes ``obs`` and ``info``).

A thin stateful shell around pure parts: :mod:`~pad_sim.envs.scenarios` builds the highway-env
road, :mod:`~pad_sim.envs.tracker` turns the action (a plan) into bicycle commands,
every simulation step is appended to a vector log (:class:`~pad_sim.episode_log.EpisodeLog`)
with its :mod:`~pad_sim.envs.events`, and the observation and info come from
:func:`pad_sim.envs.frames.observe` applied to that running log.

- ``action``: ``(T, 3)`` float32 ego-frame waypoints ``(x, y, heading)`` at PLAN_TIMES_S: the
  path of the ego's centre (the bicycle's reference point), starting along its direction of
  travel ``info["ego_travel_heading_rad"]``, with body headings (docs/environment.md). NaN,
  inf, a wrong shape or an x / y outside the action space's bounds raise ``ValueError``
  (:func:`validate_action`).
- ``env.step`` runs ``sim_hz / plan_hz`` simulation steps (fewer if the episode ends).
- ``terminated``: collision, off-road (``terminate_on_off_road``) or route complete.
  ``truncated``: time limit (or the end of the replayed log).
- ``reward``: route progress during the step [m] (PAD scores episodes with metrics over logs;
  the reward exists for Gymnasium's API).
- ``privileged=True`` adds ``info["expert_plan"]`` (T, 3): the expert driver (highway-env IDM /
  MOBIL with yielding, :mod:`pad_sim.envs.expert_driver`) rolled out for 3 s in the ego's place
  on a copy of the road; with non-reactive traffic, the logged ego's future. It also adds
  ``info["actor_crashed"]`` (int64 ids, sorted): the other vehicles that have crashed into one
  another (highway-env's ``crashed``; they no longer steer and brake to a halt).
- ``ego_perturbation`` (off by default, :class:`~pad_sim.envs.config.EgoPerturbation`): with
  reactive traffic, reset moves the ego off its lane centre, turns it and rescales its speed,
  drawn from the seed on a stream of its own (:func:`perturb_ego`); the log's
  ``meta["perturbation"]`` holds the applied offsets (absent when off).
"""

from __future__ import annotations

import copy
import zlib
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from pad_sim.conventions import (
    ACTION_HIGH,
    ACTION_LOW,
    PLAN_DT_S,
    PLAN_STEPS,
    STATE_DIM,
    State,
    outside_action_space,
)
from pad_sim.envs import bridge, scenarios
from pad_sim.envs.config import EgoPerturbation, config_from_dict, make_config
from pad_sim.envs.events import EV, EventChecker
from pad_sim.envs.frames import FrameCache, channel_names, observe
from pad_sim.envs.labels import Labels
from pad_sim.envs.replay import ReplayTraffic
from pad_sim.envs.tracker import TrackedPlan, control, make_plan
from pad_sim.episode_log import EVENT_NAMES, EpisodeLog, load
from pad_sim.geometry import poses_to_ego
from pad_sim.viz import render_rgb

EXPERT_RADIUS_M = 100.0
"""The expert rollout simulates the vehicles within this distance of the ego."""
ROAD_BUILDING_KEYS = ("scenario", "vehicles_count", "density", "spawn_probability", "lanes_count",
                      "road_length_m", "ego_speed_mps", "destination", "drivers", "route_end_m")
"""Keys that a non-reactive env takes from the replayed log's config (the road must match)."""
PERTURBATION_STREAM = 0x5EED_E60
"""Second entropy word of the perturbation's RNG, ``default_rng([seed, PERTURBATION_STREAM,
crc32(family)])``: a stream apart from the scene's ``default_rng(seed)``, one per family."""
PERTURBATION_HALVINGS = 3
"""Times :func:`perturb_ego` halves an offset that puts the ego box over a solid line, off the
drivable area or onto a vehicle, before it drops the offsets."""


def validate_action(action: Any) -> np.ndarray:
    """The action as a ``(T, 3)`` float64 array, or ``ValueError`` saying what is wrong: a
    wrong shape, a NaN or infinite value, or a waypoint outside the action space's bounds
    (:data:`pad_sim.conventions.ACTION_LOW` / ``ACTION_HIGH``, the Box's), named by its index.
    The same rule as :func:`pad_sim.agents.base.check_trajectory` for agents' plans."""
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"PAD-v0 action must be a numeric (T, 3) array: {e}") from None
    if a.shape != (PLAN_STEPS, 3):
        raise ValueError(f"PAD-v0 action must have shape ({PLAN_STEPS}, 3), got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        rows = sorted(set(np.argwhere(bad)[:, 0].tolist()))
        kind = "NaN" if np.isnan(a).any() else "infinite"
        raise ValueError(f"PAD-v0 action has {kind} values in waypoint(s) {rows}")
    if (why := outside_action_space(a)) is not None:
        raise ValueError(f"PAD-v0 action: {why}")
    return a


class _RunningLog:
    """Preallocated per-step arrays of the episode being simulated."""

    def __init__(self, steps: int, vehicles: int) -> None:
        self.states = np.full((steps, vehicles, STATE_DIM), np.nan)
        self.valid = np.zeros((steps, vehicles), dtype=bool)
        self.events = np.zeros((steps, len(EVENT_NAMES)))
        self.collided_with = np.full(steps, -1, dtype=np.int64)
        self.plans: list[np.ndarray] = []
        self.plan_steps: list[int] = []

    def ensure_vehicles(self, n: int) -> None:
        v = self.valid.shape[1]
        if n <= v:
            return
        new = max(n, 2 * v)
        s = self.valid.shape[0]
        states = np.full((s, new, STATE_DIM), np.nan)
        states[:, :v] = self.states
        valid = np.zeros((s, new), dtype=bool)
        valid[:, :v] = self.valid
        self.states, self.valid = states, valid

    def view(self, steps: int, vehicles: int, map, meta, copy_arrays: bool = False) -> EpisodeLog:
        f = np.array if copy_arrays else np.asarray
        plans = (np.array(self.plans, dtype=np.float64) if self.plans
                 else np.zeros((0, PLAN_STEPS, 3)))
        return EpisodeLog(
            states=f(self.states[:steps, :vehicles]), valid=f(self.valid[:steps, :vehicles]),
            plans=plans, plan_steps=np.array(self.plan_steps, dtype=np.int64).reshape(-1),
            events=f(self.events[:steps]), collided_with=f(self.collided_with[:steps]),
            map=map, meta=dict(meta))


class PadEnv(gym.Env):
    """PAD-v0 (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, scenario: str = "highway", traffic: str = "reactive",
                 log: str | Path | EpisodeLog | None = None, privileged: bool = False,
                 render_mode: str | None = None, **overrides: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; PAD-v0 renders 'rgb_array'")
        self.render_mode = render_mode
        self._replay_log: EpisodeLog | None = None
        if traffic == "nonreactive":
            if log is None:
                raise ValueError("traffic='nonreactive' needs log=<path or EpisodeLog> to replay")
            self._replay_log = log if isinstance(log, EpisodeLog) else load(log)
            logged = self._replay_log.meta.get("config", {})
            if logged.get("scenario") != scenario:
                raise ValueError(f"log is a {logged.get('scenario')!r} episode, not {scenario!r}")
            fixed = {k: logged[k] for k in ROAD_BUILDING_KEYS if k in logged}
            clash = sorted(k for k in overrides if k in fixed and k != "scenario")
            if clash:
                raise ValueError(f"non-reactive replay takes {clash} from the log; drop them")
            make_config(scenario, **overrides)  # unknown keys are named before merging
            self.cfg = config_from_dict({**make_config(scenario, **overrides).to_dict(), **fixed,
                                         "traffic": traffic, "privileged": privileged})
        elif log is not None:
            raise ValueError("log= is only used with traffic='nonreactive'")
        else:
            self.cfg = make_config(scenario, traffic=traffic, privileged=privileged, **overrides)
        cfg = self.cfg
        self.channel_names = channel_names(cfg)
        h, w = cfg.grid.shape
        self.observation_space = gym.spaces.Box(0.0, 1.0, (len(self.channel_names), h, w),
                                                np.float32)
        self.action_space = gym.spaces.Box(np.tile(ACTION_LOW, (PLAN_STEPS, 1)),
                                           np.tile(ACTION_HIGH, (PLAN_STEPS, 1)),
                                           (PLAN_STEPS, 3), np.float32)
        self._scenario: scenarios.Scenario | None = None
        self._last_obs: np.ndarray | None = None
        self._last_plan: np.ndarray | None = None
        self._last_info: dict[str, Any] | None = None

    # --- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        cfg = self.cfg
        if self._replay_log is not None:
            self._seed = int(self._replay_log.meta.get("seed", 0))
        else:
            self._seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        rng = np.random.default_rng(self._seed)
        if self._replay_log is None:
            sc = scenarios.build(cfg, rng)
            self._max_steps = cfg.max_sim_steps
            self._traffic = None
        else:
            log = self._replay_log
            sc = scenarios.build(cfg, rng, with_traffic=False)
            bridge.set_vehicle_state(sc.ego, log.states[0, 0])
            sc.ego.on_state_update()
            if "route" in log.meta:
                sc.route = [tuple(r) for r in log.meta["route"]]
                sc.ego.route = list(sc.route)
            self._traffic = ReplayTraffic(log, sc.road, sc.ego)
            self._traffic.sync(0)
            self._max_steps = min(cfg.max_sim_steps, log.num_steps - 1)
        self._scenario = sc
        self._map = self._replay_log.map if self._replay_log is not None else \
            bridge.map_geometry(sc.road, sc.route)
        self._checker = EventChecker(self._map)
        self._perturbation: dict[str, float] | None = None
        if self._replay_log is None and cfg.ego_perturbation.enabled:
            self._perturbation = perturb_ego(sc, cfg.ego_perturbation, self._seed,
                                             self._checker)
        self._cache = FrameCache()
        self._ids: dict[int, int] = {id(sc.ego): 0}
        self._keep: list[Any] = [sc.ego]
        self._types: list[str] = ["EgoVehicle"]
        if self._replay_log is not None:
            s, v = self._replay_log.num_steps, self._replay_log.valid.shape[1]
            self._log = _RunningLog(s, v)
            self._log.states[:] = self._replay_log.states
            self._log.valid[:] = self._replay_log.valid
            self._log.states[:, 0] = np.nan
            self._log.valid[:, 0] = False
            self._types = list(self._replay_log.meta.get("vehicle_types", ["EgoVehicle"] * v))
        else:
            self._log = _RunningLog(self._max_steps + 1, max(32, 2 * len(sc.road.vehicles)))
        self._n_vehicles = 1 if self._replay_log is None else self._replay_log.valid.shape[1]
        self._step = 0
        self._progress: float | None = None
        self._plan: TrackedPlan | None = None
        self._last_plan = None
        self._overlays: dict[str, np.ndarray | None] = {}
        self._record(0)
        obs, info = self._observe()
        return obs, info

    def step(self, action):
        if self._scenario is None:
            raise RuntimeError("PAD-v0: call reset() before step()")
        plan = validate_action(action)
        sc, cfg = self._scenario, self.cfg
        ego = sc.ego
        origin = np.array([*self._ego_state()[[State.X, State.Y, State.HEADING]]])
        self._plan = make_plan(plan, origin)
        self._last_plan = plan.copy()
        self._log.plans.append(plan.copy())
        self._log.plan_steps.append(self._step)
        start_progress = self._progress or 0.0
        terminated = truncated = False
        dt = cfg.sim_dt_s
        for k in range(cfg.plan_every):
            state = self._ego_state()
            # highway-env's steering angle is clockwise-positive (its y points right): negate.
            accel, steer = control(self._plan, state[[State.X, State.Y, State.HEADING]],
                                   float(state[State.SPEED]), k * dt, dt, float(ego.LENGTH))
            ego.act({"acceleration": accel, "steering": -steer})
            sc.road.act()
            sc.road.step(dt)
            self._step += 1
            if self._traffic is not None:
                self._traffic.sync(self._step)
            self._record(self._step)
            terminated = self._terminated()
            truncated = not terminated and self._step >= self._max_steps
            if terminated or truncated:
                break
        if self._traffic is None and not (terminated or truncated):
            sc.on_plan_step()
        obs, info = self._observe()
        reward = float((self._progress or 0.0) - start_progress)
        return obs, reward, terminated, truncated, info

    def set_overlays(self, *, attention: np.ndarray | None = None,
                     cost_volume: np.ndarray | None = None) -> None:
        """What ``render`` draws over the scene until the next call or reset: a learned agent's
        attention mask (any resolution, values in [0, 1]) and cost volume ``(T, H, W)`` on the
        observation grid (e.g. an agent plan's ``attention`` and ``cost_volume``)."""
        if cost_volume is not None and np.shape(cost_volume)[-2:] != self.cfg.grid.shape:
            raise ValueError(f"PAD-v0: cost_volume must be on the {self.cfg.grid.shape} grid, "
                             f"got {np.shape(cost_volume)}")
        self._overlays = {"attention": attention, "cost_volume": cost_volume}

    def render(self):
        if self.render_mode != "rgb_array" or self._last_obs is None:
            return None
        labels = self._last_info["labels"]
        return render_rgb(self._last_obs, self.channel_names, self.cfg.grid,
                          plan=self._last_plan, actor_boxes=labels["actor_boxes"],
                          **self._overlays)

    def episode_log(self) -> EpisodeLog:
        """The EpisodeLog of the episode so far (a copy)."""
        return self._log.view(self._step + 1, self._n_vehicles, self._map, self._meta(),
                              copy_arrays=True)

    # --- internals -----------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        ev = self._log.events[: self._step + 1]
        return {
            "scenario": self.cfg.scenario, "seed": self._seed, "sim_dt_s": self.cfg.sim_dt_s,
            "plan_every": self.cfg.plan_every, "config": self.cfg.to_dict(),
            "route": [list(r) for r in self._scenario.route],
            "route_end_m": self._scenario.route_end_m,
            "vehicle_types": list(self._types[: self._n_vehicles]),
            "traffic": self.cfg.traffic,
            "summary": {"steps": int(self._step), "collision": bool(ev[:, EV["collision"]].any()),
                        "off_road": bool(ev[:, EV["off_road"]].any()),
                        "route_complete": bool(self._route_complete()),
                        "route_progress_m": float(self._progress or 0.0)},
            **({"perturbation": dict(self._perturbation)} if self._perturbation else {}),
        }

    def _ego_state(self) -> np.ndarray:
        return bridge.vehicle_state(self._scenario.ego)

    def _vid(self, v) -> int:
        if self._traffic is not None:
            return self._traffic.vehicle_id(v)
        i = self._ids.get(id(v))
        if i is None:
            i = len(self._keep)
            self._ids[id(v)] = i
            self._keep.append(v)
            self._types.append(type(v).__name__)
        return i

    def _record(self, s: int) -> None:
        vehicles = self._scenario.road.vehicles
        ids = np.array([self._vid(v) for v in vehicles], dtype=np.int64)
        states = bridge.vehicle_states(vehicles)
        log = self._log
        if self._traffic is None:
            self._n_vehicles = max(self._n_vehicles, int(ids.max()) + 1)
            log.ensure_vehicles(self._n_vehicles)
        log.states[s, ids] = states
        log.valid[s, ids] = True
        ego = states[ids == 0][0]
        others = ids != 0
        row, other = self._checker.step(ego, states[others], ids[others], self._progress)
        self._progress = float(row[EV["route_progress_m"]])
        log.events[s] = row
        log.collided_with[s] = other

    def _route_complete(self) -> bool:
        return (self._progress or 0.0) >= self._scenario.route_end_m

    def _terminated(self) -> bool:
        row = self._log.events[self._step]
        return bool(row[EV["collision"]]
                    or (self.cfg.terminate_on_off_road and row[EV["off_road"]])
                    or self._route_complete())

    def _observe(self) -> tuple[np.ndarray, dict[str, Any]]:
        s = self._step
        steps = self._log.valid.shape[0] if self._traffic is not None else s + 1
        view = self._log.view(steps, self._n_vehicles, self._map, self._meta_light())
        obs, info = observe(view, s, self.cfg, self._cache)
        if self._traffic is not None:  # the ego's logged future, in the current ego frame
            info["labels"] = _with_expert_future(info["labels"], self._logged_future())
        if self.cfg.privileged:
            info["expert_plan"] = (self._logged_future() if self._traffic is not None
                                   else self._expert_rollout())
            info["actor_crashed"] = self._crashed_ids()
        self._last_obs, self._last_info = obs, info
        return obs, info

    def _crashed_ids(self) -> np.ndarray:
        """Sorted ids of the other vehicles that have crashed into one another (highway-env's
        ``crashed``: they stop steering and brake to a halt). Replayed vehicles never crash, and
        the ego is not collidable (PAD's events detect its collisions)."""
        ego = self._scenario.ego
        return np.array(sorted(self._vid(v) for v in self._scenario.road.vehicles
                               if v is not ego and getattr(v, "crashed", False)), dtype=np.int64)

    def _meta_light(self) -> dict[str, Any]:
        return {"scenario": self.cfg.scenario, "seed": self._seed, "sim_dt_s": self.cfg.sim_dt_s,
                "plan_every": self.cfg.plan_every}

    def _logged_future(self) -> np.ndarray:
        """The replayed log's ego poses at the T future plan times, in the current ego frame
        (constant-velocity extrapolation past the log's end)."""
        log = self._replay_log
        stride = int(round(PLAN_DT_S / self.cfg.sim_dt_s))
        ego = self._ego_state()
        out = np.empty((PLAN_STEPS, 3))
        last = log.num_steps - 1
        for j in range(PLAN_STEPS):
            k = self._step + stride * (j + 1)
            st = log.states[min(k, last), 0]
            pose = st[[State.X, State.Y, State.HEADING]].copy()
            if k > last:
                extra = (k - last) * self.cfg.sim_dt_s * st[State.SPEED]
                pose[:2] += extra * np.array([np.cos(pose[2]), np.sin(pose[2])])
            out[j] = pose
        return poses_to_ego(out, ego[[State.X, State.Y]], float(ego[State.HEADING]))

    def _expert_rollout(self) -> np.ndarray:
        """The expert's plan: its 3 s rollout on a copy of the nearby road, ego frame."""
        ego = self._scenario.ego
        near = [v for v in self._scenario.road.vehicles
                if np.linalg.norm(v.position - ego.position) < EXPERT_RADIUS_M]
        sim = self._road_copy(near)
        i = near.index(ego)
        expert = self._make_expert(sim, sim.vehicles[i])
        sim.vehicles[i] = expert
        return self._roll_out(sim, expert)

    def replayed_expert_rollout(self) -> np.ndarray:
        """The expert's 3 s plan from the ego's current state in a non-reactive env, ``(T, 3)``
        ego frame: :meth:`_expert_rollout` with the other vehicles on their logged paths (a
        :class:`~pad_sim.envs.replay.ReplayTraffic` on the copy, synced at every simulation
        step as the env syncs its own) instead of highway-env drivers. ``info["expert_plan"]``
        of a non-reactive env is the logged ego's future instead, which is the wrong label once
        a planner has left the log (``python -m pad_sim.train.dagger``)."""
        if self._scenario is None or self._replay_log is None:
            raise ValueError("replayed_expert_rollout: needs a reset PAD-v0 env with "
                             "traffic='nonreactive'")
        sim = self._road_copy([self._scenario.ego])  # the others come from the log
        expert = self._make_expert(sim, sim.vehicles[0])
        traffic = ReplayTraffic(self._replay_log, sim, expert)
        step = int(self._step)
        traffic.sync(step)
        return self._roll_out(sim, expert, lambda k: traffic.sync(step + k))

    def _road_copy(self, vehicles: list) -> Any:
        """A deep copy of the road holding only ``vehicles`` (the network and its lanes shared,
        no objects), for a rollout that must not touch the env's own road."""
        road = self._scenario.road
        memo: dict[int, Any] = {id(road.network): road.network}
        for lane in road.network.lanes_list():
            memo[id(lane)] = lane
        memo[id(road.objects)] = []
        all_vehicles = road.vehicles
        try:
            road.vehicles = vehicles
            return copy.deepcopy(road, memo)
        finally:
            road.vehicles = all_vehicles

    def _roll_out(self, sim, expert, after_step=None) -> np.ndarray:
        """Drive ``expert`` on the road copy ``sim`` for the plan's 3 s and return its poses at
        the plan times in the ego frame (``after_step(k)`` runs after simulation step k, e.g.
        to replay the logged traffic). The expert's decision state at the next planning
        instant is kept in ``ego.expert_memory``, so consecutive plans are one expert's
        consecutive decisions."""
        ego, cfg = self._scenario.ego, self.cfg
        dt = cfg.sim_dt_s
        stride = int(round(PLAN_DT_S / dt))
        poses = np.empty((PLAN_STEPS, 3))
        for k in range(1, PLAN_STEPS * stride + 1):
            sim.act()
            sim.step(dt)
            if after_step is not None:
                after_step(k)
            if k == cfg.plan_every:  # decision state at the next planning instant
                ego.expert_memory = copy.copy(expert)
                ego.expert_memory.__dict__ = copy.deepcopy(
                    {a: b for a, b in expert.__dict__.items()
                     if a not in ("road", "lane", "position")})
            if k % stride == 0:
                xy, h = bridge.from_highway(expert.position, expert.heading)
                poses[k // stride - 1] = (xy[0], xy[1], h)
        st = self._ego_state()
        return poses_to_ego(poses, st[[State.X, State.Y]], float(st[State.HEADING]))

    def _make_expert(self, sim, ego_c):
        sc, cfg = self._scenario, self.cfg
        cls = sc.drivers["expert"]
        mem = sc.ego.expert_memory
        if mem is None:
            route = list(sc.route)
            for j, r in enumerate(route):
                if r[:2] == ego_c.lane_index[:2]:
                    route = route[j:]
                    break
            expert = cls(sim, ego_c.position.copy(), heading=ego_c.heading, speed=ego_c.speed,
                         target_lane_index=ego_c.lane_index, target_speed=cfg.expert_speed_mps,
                         route=route)
            return expert
        expert = copy.copy(mem)
        expert.__dict__ = copy.deepcopy(mem.__dict__)
        expert.road = sim
        expert.position = ego_c.position.copy()
        expert.heading = ego_c.heading
        expert.speed = ego_c.speed
        expert.action = dict(ego_c.action)
        expert.lane_index = ego_c.lane_index
        expert.lane = ego_c.lane
        return expert


def perturb_ego(sc: scenarios.Scenario, p: EgoPerturbation, seed: int,
                checker: EventChecker) -> dict[str, float]:
    """Move the ego of a freshly built scenario off its start (see
    :class:`~pad_sim.envs.config.EgoPerturbation`); return the applied offsets, PAD frame:
    ``lateral_m`` (> 0: left of the lane centre), ``heading_rad`` (> 0: counter-clockwise, relative
    to the lane), ``speed_scale``, ``speed_mps`` (the new speed) and ``halvings``."""
    rng = np.random.default_rng([int(seed), PERTURBATION_STREAM, zlib.crc32(sc.family.encode())])
    u_lat, u_head = rng.uniform(-1.0, 1.0, 2)
    scale = float(rng.uniform(p.speed_scale_min, p.speed_scale_max))
    ego, lane = sc.ego, sc.ego.lane
    s, lat0 = lane.local_coordinates(ego.position)
    lane_heading = float(lane.heading_at(s))
    others = [v for v in sc.road.vehicles if v is not ego]
    actors = bridge.vehicle_states(others)
    actor_ids = np.arange(1, len(others) + 1)
    lat, head = float(p.lateral_m * u_lat), float(p.heading_rad * u_head)
    halvings = 0
    while True:
        # highway-env's lateral axis and heading are PAD's negated (its y points right)
        position = np.asarray(lane.position(s, lat0 - lat), dtype=np.float64)
        xy, heading = bridge.from_highway(position, lane_heading - head)
        state = bridge.vehicle_state(ego)
        state[[State.X, State.Y, State.HEADING]] = (xy[0], xy[1], heading)
        bad = (checker.off_road(state) or checker.lane_violation(state)
               or checker.collision(state, actors, actor_ids)[0])
        if not bad:
            break
        if halvings == PERTURBATION_HALVINGS:
            lat = head = 0.0
            break
        lat, head, halvings = lat / 2, head / 2, halvings + 1
    if lat or head:
        ego.position = position
        ego.heading = lane_heading - head
    ego.speed = float(ego.speed * scale)
    ego.on_state_update()
    return {"lateral_m": lat, "heading_rad": head, "speed_scale": scale,
            "speed_mps": float(ego.speed), "halvings": halvings}


def _with_expert_future(labels, future: np.ndarray):
    data = dict(labels)
    data["expert_future"] = future
    return Labels(data)
