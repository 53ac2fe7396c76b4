"""EnvConfig: every knob of PAD-v0, one frozen dataclass, loaded from ``envs/<scenario>.toml``.

``make_config(scenario, **overrides)`` reads the scenario's preset and applies the overrides;
unknown scenarios and unknown keys raise ``ValueError`` naming them (highway-env would silently
ignore a typo). Nested tables (``grid``, ``lidar``, ``drivers``, ``ego_perturbation``) take
nested mappings.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pad_sim.config import data_dir, from_mapping, load_toml, merge, to_dict
from pad_sim.grid import GridSpec
from pad_sim.lidar import LidarConfig

SCENARIOS = ("highway", "merge", "roundabout", "intersection")
"""Scenario families; each has a preset ``envs/<name>.toml``."""
TRAFFIC_MODES = ("reactive", "nonreactive")
PRESET_DIR = data_dir("envs")


@dataclass(frozen=True)
class DriverMix:
    """Relative weights of the other vehicles' driver models (normalised; need not sum to 1).

    ``idm``: highway-env ``IDMVehicle`` (IDM + MOBIL); ``aggressive`` / ``defensive``:
    highway-env ``AggressiveVehicle`` / ``DefensiveVehicle`` (linear controllers).
    """

    idm: float = 1.0
    aggressive: float = 0.0
    defensive: float = 0.0

    def __post_init__(self) -> None:
        w = (self.idm, self.aggressive, self.defensive)
        if any(not (isinstance(v, int | float) and v >= 0) for v in w) or sum(w) <= 0:
            raise ValueError(f"DriverMix weights must be >= 0 with a positive sum, got {w}")

    @property
    def weights(self) -> tuple[float, float, float]:
        """Normalised (idm, aggressive, defensive)."""
        total = self.idm + self.aggressive + self.defensive
        return (self.idm / total, self.aggressive / total, self.defensive / total)


@dataclass(frozen=True)
class EgoPerturbation:
    """Reset-time perturbation of the ego's start (recovery demonstrations), off by default.

    At reset (reactive traffic only) the ego is moved off its lane centre by ``lateral_m * u1``,
    turned by ``heading_rad * u2`` relative to its lane and its speed is multiplied by a factor
    drawn in ``[speed_scale_min, speed_scale_max]``, with ``u1, u2`` uniform in ``[-1, 1]``
    drawn from the episode seed on a stream of their own (the scene, the traffic and an
    unperturbed episode are unchanged). Where the perturbed box would cross a solid line, leave
    the drivable area or overlap a vehicle, the lateral and heading offsets are halved (up to
    three times, then dropped). The applied values are in the log's ``meta["perturbation"]``.
    """

    lateral_m: float = 0.0
    """Largest lateral offset from the lane centre [m]."""
    heading_rad: float = 0.0
    """Largest heading offset relative to the lane [rad]."""
    speed_scale_min: float = 1.0
    """Smallest factor on the initial speed."""
    speed_scale_max: float = 1.0
    """Largest factor on the initial speed."""

    def __post_init__(self) -> None:
        for name in ("lateral_m", "heading_rad", "speed_scale_min", "speed_scale_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise ValueError(f"EgoPerturbation.{name} must be a finite number, got {v!r}")
        if not 0 <= self.lateral_m <= 2.0:
            raise ValueError(
                f"EgoPerturbation.lateral_m must be in [0, 2] m (half a lane), "
                f"got {self.lateral_m}")
        if not 0 <= self.heading_rad <= 0.5:
            raise ValueError(
                f"EgoPerturbation.heading_rad must be in [0, 0.5] rad, got {self.heading_rad}")
        if not 0 < self.speed_scale_min <= self.speed_scale_max <= 2.0:
            raise ValueError(
                "EgoPerturbation speed scales must satisfy 0 < speed_scale_min <= "
                f"speed_scale_max <= 2, got speed_scale_min={self.speed_scale_min}, "
                f"speed_scale_max={self.speed_scale_max}")

    @property
    def enabled(self) -> bool:
        return (self.lateral_m > 0 or self.heading_rad > 0
                or self.speed_scale_min != 1.0 or self.speed_scale_max != 1.0)


@dataclass(frozen=True)
class EnvConfig:
    """Configuration of one PAD-v0 environment. Units in the names; frames per conventions."""

    scenario: str = "highway"
    """Family: one of :data:`SCENARIOS`."""
    traffic: str = "reactive"
    """``reactive`` (highway-env drivers react to the ego) or ``nonreactive`` (every other
    vehicle replays a recorded log exactly; needs ``log=``)."""
    privileged: bool = False
    """Add ``info["expert_plan"]``: the expert's 3 s plan (a rollout on a copy of the road)."""
    duration_s: float = 40.0
    """Time limit [s]; reaching it truncates the episode."""
    sim_hz: int = 10
    """Simulation rate [Hz] (sim_dt_s = 1 / sim_hz); LiDAR sweeps at this rate."""
    plan_hz: int = 2
    """Re-planning rate [Hz]: one ``env.step`` = ``sim_hz / plan_hz`` simulation steps."""
    vehicles_count: int = 20
    """Other vehicles at reset (highway: total; intersection: initial; merge/roundabout:
    highway-env's own vehicles plus extras up to this count)."""
    density: float = 1.0
    """Traffic density factor: highway-env ``vehicles_density`` (1 / spacing ratio)."""
    spawn_probability: float = 0.3
    """Intersection: probability of spawning a new vehicle at each planning step."""
    lanes_count: int = 4
    """Highway: number of lanes (2-5)."""
    road_length_m: float = 2500.0
    """Highway: length of the straight road [m]."""
    ego_speed_mps: float = 25.0
    """Initial ego speed [m/s]."""
    expert_speed_mps: float = 25.0
    """Target speed of the expert driver [m/s]."""
    destination: str = "random"
    """Intersection: exit node ``o1`` (left), ``o2`` (straight), ``o3`` (right) or ``random``."""
    drivers: DriverMix = field(default_factory=DriverMix)
    """Driver-model mix of the other vehicles."""
    grid: GridSpec = field(default_factory=GridSpec)
    """Extent and resolution of the BEV raster."""
    lidar: LidarConfig = field(default_factory=LidarConfig)
    """Synthetic LiDAR beams and height bins."""
    route_end_m: float = 0.0
    """Route length [m] past which the route is complete; 0 = the family's default."""
    terminate_on_off_road: bool = True
    """Terminate when an ego box corner leaves the drivable area."""
    ego_perturbation: EgoPerturbation = field(default_factory=EgoPerturbation)
    """Perturbed ego start (off the lane centre, wrong heading / speed); off by default."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; scenarios are {SCENARIOS}")
        if self.traffic not in TRAFFIC_MODES:
            raise ValueError(f"unknown traffic {self.traffic!r}; choose from {TRAFFIC_MODES}")
        for name in ("sim_hz", "plan_hz", "vehicles_count", "lanes_count"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"EnvConfig.{name} must be a non-negative int, got {v!r}")
        if self.sim_hz < 1 or self.plan_hz < 1 or self.sim_hz % self.plan_hz:
            raise ValueError(
                f"EnvConfig.sim_hz ({self.sim_hz}) must be a positive multiple of plan_hz "
                f"({self.plan_hz})"
            )
        if not 1 <= self.lanes_count <= 8:
            raise ValueError(f"EnvConfig.lanes_count must be in [1, 8], got {self.lanes_count}")
        for name in ("duration_s", "density", "road_length_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"EnvConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.spawn_probability <= 1:
            raise ValueError(
                f"EnvConfig.spawn_probability must be in [0, 1], got {self.spawn_probability}"
            )
        if self.ego_speed_mps < 0 or self.expert_speed_mps < 0 or self.route_end_m < 0:
            raise ValueError("EnvConfig speeds and route_end_m must be >= 0")
        if self.destination not in ("random", "o1", "o2", "o3"):
            raise ValueError(
                f"EnvConfig.destination must be o1, o2, o3 or random, got {self.destination!r}"
            )

    @property
    def sim_dt_s(self) -> float:
        """Simulation step [s]."""
        return 1.0 / self.sim_hz

    @property
    def plan_every(self) -> int:
        """Simulation steps per planning step."""
        return self.sim_hz // self.plan_hz

    @property
    def max_sim_steps(self) -> int:
        """Simulation steps until truncation."""
        return int(round(self.duration_s * self.sim_hz))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON/TOML-able) that :func:`config_from_dict` turns back into this."""
        return to_dict(self)


def preset(scenario: str) -> dict[str, Any]:
    """The preset table of ``scenario`` (``envs/<scenario>.toml``)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; scenarios are {SCENARIOS}")
    data = load_toml(PRESET_DIR / f"{scenario}.toml")
    if data.get("scenario", scenario) != scenario:
        raise ValueError(f"preset {scenario}.toml names scenario {data['scenario']!r}")
    return dict(data, scenario=scenario)


def make_config(scenario: str = "highway", **overrides: Any) -> EnvConfig:
    """Preset of ``scenario`` with ``overrides`` applied (nested mappings merge)."""
    return from_mapping(EnvConfig, merge(preset(scenario), overrides), "EnvConfig")


def config_from_dict(data: Mapping[str, Any]) -> EnvConfig:
    """Inverse of :meth:`EnvConfig.to_dict` (e.g. from a log's meta)."""
    return from_mapping(EnvConfig, data, "EnvConfig")
