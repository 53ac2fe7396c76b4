"""Non-reactive traffic: every other vehicle replays a recorded EpisodeLog exactly.

highway-env has no log replay; :class:`ReplayTraffic` adds it. Each logged vehicle becomes a
:class:`ReplayVehicle` (a highway-env ``Vehicle`` whose ``act`` and ``step`` do nothing) and,
after every simulation step, :meth:`ReplayTraffic.sync` puts each at its logged state of that
step, adds the vehicles that appear and removes those that leave, as in the log. Whatever the
ego does, the logged vehicles follow their logged paths bit for bit (states are converted with
the exact involution :func:`pad_sim.conventions.to_highway`).
"""

from __future__ import annotations

import numpy as np
from highway_env.road.lane import AbstractLane
from highway_env.road.road import Road
from highway_env.vehicle.kinematics import Vehicle

from pad_sim.conventions import State
from pad_sim.envs.bridge import set_vehicle_state
from pad_sim.episode_log import EpisodeLog


class ReplayVehicle(Vehicle):
    """A logged vehicle (id ``log_id``): state set from the log; takes no part in physics."""

    def __init__(self, road: Road, state: np.ndarray, log_id: int) -> None:
        self._lane_cache: tuple[tuple[float, float, float], AbstractLane | None] | None = None
        super().__init__(None, np.zeros(2), 0.0, 0.0)  # no lane search here: see `lane`
        self.road = road
        self.log_id = log_id
        self.LENGTH = float(state[State.LENGTH])
        self.WIDTH = float(state[State.WIDTH])
        self.diagonal = float(np.hypot(self.LENGTH, self.WIDTH))
        self.collidable = False
        self.check_collisions = False
        self.solid = False
        set_vehicle_state(self, state)

    @property
    def lane(self) -> AbstractLane | None:
        """The lane nearest the logged pose, looked up only when read (highway-env's
        intersection regulation reads the lane priority of two vehicles that may conflict)."""
        if self.road is None:
            return None
        key = (float(self.position[0]), float(self.position[1]), float(self.heading))
        if self._lane_cache is None or self._lane_cache[0] != key:
            network = self.road.network
            index = network.get_closest_lane_index(self.position, self.heading)
            self._lane_cache = (key, network.get_lane(index))
        return self._lane_cache[1]

    @lane.setter
    def lane(self, value: AbstractLane | None) -> None:  # Vehicle.__init__ assigns None
        pass

    def act(self, action: dict | str | None = None) -> None:
        pass

    def step(self, dt: float) -> None:
        pass


class ReplayTraffic:
    """Keeps ``road.vehicles`` (besides the ego) equal to the log's vehicles at each step."""

    def __init__(self, log: EpisodeLog, road: Road, ego: Vehicle) -> None:
        self.log = log
        self.road = road
        self.ego = ego
        self.vehicles: dict[int, ReplayVehicle] = {}

    def sync(self, step: int) -> None:
        """Put the road's other vehicles at their logged states of ``step``."""
        step = min(step, self.log.num_steps - 1)
        present = np.flatnonzero(self.log.valid[step])
        present = present[present != 0]
        states = self.log.states[step]
        keep = set(int(i) for i in present)
        for i in list(self.vehicles):
            if i not in keep:
                del self.vehicles[i]
        for i in present:
            i = int(i)
            v = self.vehicles.get(i)
            if v is None:
                self.vehicles[i] = ReplayVehicle(self.road, states[i], i)
            else:
                set_vehicle_state(v, states[i])
        self.road.vehicles = [self.ego] + [self.vehicles[i] for i in sorted(self.vehicles)]

    def vehicle_id(self, v: Vehicle) -> int:
        return v.log_id if isinstance(v, ReplayVehicle) else 0
