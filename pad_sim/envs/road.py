"""highway-env's roads, with the same traffic for less work: the neighbour search of one ``act``
computed once per lane, and the collision checks of ``step`` only where they can fire.

``Road.act`` asks every vehicle for its decision; each IDM / MOBIL decision asks
``Road.neighbour_vehicles`` for the vehicles ahead and behind on one or more lanes, and each such
query projects *every* vehicle onto the lane (``lane.local_coordinates`` and ``lane.on_lane``,
in Python). At 50 cars that was 78% of a traffic ``act`` (about 76 queries x 51 vehicles per
call; docs/speed.md). No position changes while ``act`` runs (only ``step`` moves vehicles), so
:class:`PadRoad` and :class:`PadRegulatedRoad` project each vehicle onto each queried lane once
per ``act``, with highway-env's own functions, and answer every query of that ``act`` from the
table. The answer is highway-env's, object for object: the same comparisons on the same numbers
in the same order (``tests/envs/test_road.py`` checks every query of whole episodes against
``Road.neighbour_vehicles``, and whole episodes against plain roads, bit for bit). Outside
``act``, and with highway-env's ``neighbour_vehicles_connected_lanes`` option, the queries are
highway-env's own.

In ``step`` the same roads skip the collision checks of pairs too far apart for highway-env's own
pre-check to let them through (:meth:`_ExactShortcuts.step`); every other pair is checked by
highway-env's ``handle_collisions``, in its order. Tied to highway-env 1.12.1's
``neighbour_vehicles`` and ``Road.step`` (pinned in ``pyproject.toml``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road
from highway_env.vehicle.objects import Landmark

__all__ = ["MIN_USERS", "PadRegulatedRoad", "PadRoad"]

MIN_USERS = 10
"""Below this many road users (vehicles and objects) the shortcuts cost more than they save
(an intersection's 6 cars: ``act`` 0.68 against 0.52 ms; a roundabout's 11: 1.69 against 1.97
ms; docs/speed.md), so ``act`` and ``step`` run highway-env's loops as they are. Either way the
traffic is the same."""


class _ExactShortcuts:
    """The mixin: while ``act`` runs, ``neighbour_vehicles`` reads a per-lane table of every
    road user's longitudinal coordinate and whether it is on the lane; ``step`` checks only the
    pairs that can collide."""

    _lane_tables: dict[int, tuple[Any, ...]] | None = None

    def act(self) -> None:
        few = len(self.vehicles) + len(self.objects) < MIN_USERS  # type: ignore[attr-defined]
        self._lane_tables = None if few else {}
        try:
            super().act()  # type: ignore[misc]
        finally:
            self._lane_tables = None

    def _lane_table(self, lane: Any) -> tuple[list, dict[int, int], np.ndarray, np.ndarray]:
        """``(road users, their index by id, s (n,), on the lane (n,))`` of one lane, made on
        the lane's first query of this ``act`` (the lane object is kept, so its id stays its
        own)."""
        entry = self._lane_tables.get(id(lane))  # type: ignore[union-attr]
        if entry is None:
            users = [v for v in self.vehicles + self.objects  # type: ignore[attr-defined]
                     if not isinstance(v, Landmark)]
            s = np.empty(len(users))
            on = np.empty(len(users), dtype=bool)
            for i, v in enumerate(users):
                s_v, lat_v = lane.local_coordinates(v.position)
                s[i] = s_v
                on[i] = lane.on_lane(v.position, s_v, lat_v, margin=1)
            entry = (users, {id(v): i for i, v in enumerate(users)}, s, on, lane)
            self._lane_tables[id(lane)] = entry  # type: ignore[index]
        return entry[:4]

    def neighbour_vehicles(self, vehicle: Any, lane_index: LaneIndex = None
                           ) -> tuple[Any | None, Any | None]:
        """highway-env's ``Road.neighbour_vehicles`` (the preceding and following road user on
        ``lane_index``, default the vehicle's lane), from the ``act``'s lane table."""
        if self._lane_tables is None or self.neighbour_vehicles_connected_lanes:  # type: ignore[attr-defined]
            return super().neighbour_vehicles(vehicle, lane_index)  # type: ignore[misc]
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)  # type: ignore[attr-defined]
        users, index, s_all, on = self._lane_table(lane)
        own = index.get(id(vehicle))
        s = lane.local_coordinates(vehicle.position)[0] if own is None else s_all[own]
        keep = on.copy()
        if own is not None:
            keep[own] = False
        # highway-env's loop keeps the last user at the smallest s_v >= s (it replaces on ties)
        # and the first at the largest s_v < s (strictly greater replaces)
        front = np.nonzero(keep & (s <= s_all))[0]
        rear = np.nonzero(keep & (s_all < s))[0]
        v_front = v_rear = None
        if len(front):
            v_front = users[front[s_all[front] == s_all[front].min()][-1]]
        if len(rear):
            v_rear = users[rear[s_all[rear] == s_all[rear].max()][0]]
        return v_front, v_rear

    def step(self, dt: float) -> None:
        """highway-env's ``Road.step``: every vehicle's dynamics, then the collision check of
        every pair (``handle_collisions``, in the same order). A pair is checked only if its
        centres are close enough for the check's own first test (highway-env's "spherical
        pre-check": centre distance within the half diagonals plus the first vehicle's travel
        in ``dt``) to let it through; all distances in one array, with a margin, so every pair
        the pre-check would pass is checked. The pairs left out are those the check would have
        left untouched."""
        vehicles = self.vehicles  # type: ignore[attr-defined]
        for vehicle in vehicles:
            vehicle.step(dt)
        n = len(vehicles)
        near = np.ones((n, n), dtype=bool)  # few users: every pair, as highway-env does
        if n + len(self.objects) >= MIN_USERS:  # type: ignore[attr-defined]
            pos = np.array([v.position for v in vehicles], dtype=np.float64)
            diag = np.array([v.diagonal for v in vehicles], dtype=np.float64)
            speed = np.array([v.speed for v in vehicles], dtype=np.float64)
            dist = np.sqrt(((pos[None, :] - pos[:, None]) ** 2).sum(-1))  # [i, j]: |p_j - p_i|
            reach = (diag[:, None] + diag[None, :]) / 2 + speed[:, None] * dt
            near = dist <= reach * (1.0 + 1e-9) + 1e-9
        for i, vehicle in enumerate(vehicles):
            for j in np.nonzero(near[i, i + 1:])[0]:
                vehicle.handle_collisions(vehicles[i + 1 + j], dt)
            for other in self.objects:  # type: ignore[attr-defined]
                vehicle.handle_collisions(other, dt)


class PadRoad(_ExactShortcuts, Road):
    """highway-env's ``Road`` with one projection per lane and ``act``, and the pairwise
    collision check only on pairs close enough for it."""


class PadRegulatedRoad(RegulatedRoad, PadRoad):
    """highway-env's ``RegulatedRoad`` (the intersection's priorities) on :class:`PadRoad`: its
    ``step`` enforces the priorities, then runs :class:`PadRoad`'s."""
