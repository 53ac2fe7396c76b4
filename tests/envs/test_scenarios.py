"""Scenario families: highway-env networks, seeded traffic, driver-class isolation."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from highway_env.vehicle.behavior import AggressiveVehicle, DefensiveVehicle, IDMVehicle

from pad_sim.config import REPO_ROOT
from pad_sim.envs import scenarios
from pad_sim.envs.bridge import map_geometry, vehicle_states
from pad_sim.envs.config import SCENARIOS, make_config

HIGHWAY_CODE = """
import numpy as np
from pad_sim.envs import scenarios
from pad_sim.envs.bridge import vehicle_states
from pad_sim.envs.config import make_config

def highway_rollout():
    cfg = make_config("highway", vehicles_count=12)
    sc = scenarios.build(cfg, np.random.default_rng(11))
    for _ in range(30):
        sc.road.act()
        sc.road.step(cfg.sim_dt_s)
    return vehicle_states(sc.road.vehicles)
"""


def highway_rollout():
    ns: dict = {}
    exec(HIGHWAY_CODE, ns)
    return ns["highway_rollout"]()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_build_is_deterministic_per_seed(scenario):
    cfg = make_config(scenario)
    a = scenarios.build(cfg, np.random.default_rng(5))
    b = scenarios.build(cfg, np.random.default_rng(5))
    c = scenarios.build(cfg, np.random.default_rng(6))
    sa, sb = vehicle_states(a.road.vehicles), vehicle_states(b.road.vehicles)
    assert np.array_equal(sa, sb)
    sc_ = vehicle_states(c.road.vehicles)
    assert sa.shape != sc_.shape or not np.array_equal(sa, sc_)
    assert a.road.vehicles[0] is a.ego or a.ego in a.road.vehicles
    assert a.route and a.route_end_m > 0
    geo = map_geometry(a.road, a.route)
    assert len(geo.lane_polygons) > 0 and len(geo.route) >= 2


def test_driver_mix_and_isolation_from_global_class_state():
    cfg = make_config("highway", vehicles_count=40,
                      drivers={"idm": 1.0, "aggressive": 1.0, "defensive": 1.0})
    sc = scenarios.build(cfg, np.random.default_rng(0))
    bases = {IDMVehicle: 0, AggressiveVehicle: 0, DefensiveVehicle: 0}
    for v in sc.road.vehicles[1:]:
        for base in bases:
            if type(v).__mro__[1] is base:
                bases[base] += 1
    assert all(n >= 5 for n in bases.values())
    # the intersection family's IDM parameters live on its own subclass only
    inter = scenarios.family_drivers("intersection")["idm"]
    assert inter.DISTANCE_WANTED == 7.0 and IDMVehicle.DISTANCE_WANTED == 10.0
    assert scenarios.family_drivers("highway")["idm"].DISTANCE_WANTED == 10.0


def test_intersection_then_highway_equals_fresh_process_highway():
    # Make and run an intersection episode first (highway-env's own intersection env would
    # have changed IDMVehicle's class attributes for everything after it).
    cfg = make_config("intersection")
    sc = scenarios.build(cfg, np.random.default_rng(0))
    for _ in range(20):
        sc.road.act()
        sc.road.step(cfg.sim_dt_s)
        sc.on_plan_step()
    here = highway_rollout()
    code = HIGHWAY_CODE + "\nimport sys\nnp.save(sys.stdout.buffer, highway_rollout())\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, check=True,
                         cwd=REPO_ROOT)
    import io

    fresh = np.load(io.BytesIO(out.stdout))
    assert np.array_equal(here, fresh)


def test_roundabout_entry_join_is_drivable():
    """A car turning from the entry lane onto the ring (a pose the expert drives) is on the road:
    highway-env's entry lane ends ~0.6 m short of the ring at its outer edge; the junction
    filler closes that gap (pad_sim.envs.bridge._junction_fillers)."""
    from pad_sim.envs.events import EventChecker

    sc = scenarios.build(make_config("roundabout"), np.random.default_rng(0), with_traffic=False)
    checker = EventChecker(map_geometry(sc.road, sc.route))
    pose = np.array([6.96, -25.36, 1.01, 4.0, 5.0, 2.0, 1.5])  # the expert, seed 0, in the gap
    assert not checker.off_road(pose)
    outside = pose.copy()
    outside[0] += 4.0  # 4 m further out: beyond the ring's outer edge
    assert checker.off_road(outside)
