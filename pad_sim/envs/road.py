"""highway-env's roads with the neighbour search of one ``act`` computed once per lane.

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
highway-env's own. Tied to highway-env 1.12.1's ``neighbour_vehicles`` (pinned in
``pyproject.toml``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road
from highway_env.vehicle.objects import Landmark

__all__ = ["PadRegulatedRoad", "PadRoad"]


class _OneProjectionPerAct:
    """The mixin: while ``act`` runs, ``neighbour_vehicles`` reads a per-lane table of every
    road user's longitudinal coordinate and whether it is on the lane."""

    _lane_tables: dict[int, tuple[Any, ...]] | None = None

    def act(self) -> None:
        self._lane_tables = {}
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


class PadRoad(_OneProjectionPerAct, Road):
    """highway-env's ``Road`` with one projection per lane and ``act``."""


class PadRegulatedRoad(_OneProjectionPerAct, RegulatedRoad):
    """highway-env's ``RegulatedRoad`` (the intersection's priorities) with one projection per
    lane and ``act``."""
