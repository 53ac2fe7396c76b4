"""Reference agents on hand-built info dicts (ego at the world origin, so world = ego frame)."""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim.agents import make_agent
from pad_sim.agents.reference import (
    ConstantVelocityAgent,
    ExpertAgent,
    PrivilegedCostAgent,
    PrivilegedCostConfig,
    build_cost_volume,
    extrapolate_actor_boxes,
)
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S, STATE_DIM
from pad_sim.geometry import box_corners, boxes_overlap
from pad_sim.sampler import SamplerConfig
from pad_sim.scene import MapGeometry, Scene

EGO_L, EGO_W = 5.0, 2.0


def _rect(x0, x1, y0, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _info(speed, actors=(), *, lanes=((-2.0, 2.0),), solid=(2.0, -2.0), future="gt"):
    """A straight road along +x. ``actors``: (x, y, heading, speed) rows; lanes: (y0, y1)."""
    actors = np.asarray(actors, dtype=float).reshape(-1, 4)
    n = len(actors)
    ego = np.zeros(STATE_DIM)
    ego[3], ego[4], ego[5], ego[6] = speed, EGO_L, EGO_W, 1.5
    states = np.zeros((n, STATE_DIM))
    states[:, :4] = actors
    states[:, 4:7] = (EGO_L, EGO_W, 1.5)
    ids = np.arange(1, n + 1)
    boxes = np.concatenate([actors[:, :3], np.tile([EGO_L, EGO_W], (n, 1))], 1)
    t = PLAN_TIMES_S[None, :]
    fut = np.repeat(boxes[:, None], PLAN_STEPS, 1)
    fut[..., 0] += actors[:, 3:4] * t * np.cos(actors[:, 2:3])
    fut[..., 1] += actors[:, 3:4] * t * np.sin(actors[:, 2:3])
    valid = np.ones((n, PLAN_STEPS), bool)
    if future == "unknown":
        fut[:] = np.nan
        valid[:] = False
    solid_lines = tuple(np.array([[-50.0, y], [300.0, y]]) for y in solid)
    polygons = tuple(_rect(-50, 300, y0, y1) for y0, y1 in lanes)
    centres = tuple(np.array([[-50.0, 0.5 * (y0 + y1)], [300.0, 0.5 * (y0 + y1)]])
                    for y0, y1 in lanes)
    return {
        "scene": Scene(time_s=0.0, ego=ego, actors=states, actor_ids=ids),
        "map": MapGeometry(centerlines=centres, solid_lines=solid_lines, dashed_lines=(),
                           lane_polygons=polygons),
        "labels": {"actor_ids": ids, "actor_boxes": boxes, "actor_future_boxes": fut,
                   "actor_future_valid": valid, "solid_lines": solid_lines,
                   "lane_polygons": polygons},
        "ego_speed_mps": float(speed), "ego_curvature_1pm": 0.0, "ego_accel_mps2": 0.0,
    }


def _collides(plan, info):
    fut = extrapolate_actor_boxes(info)
    if len(fut) == 0:
        return False
    ego = box_corners(plan[:, 0], plan[:, 1], plan[:, 2], EGO_L, EGO_W)  # (T, 4, 2)
    act = box_corners(fut[..., 0], fut[..., 1], fut[..., 2], fut[..., 3], fut[..., 4])
    return bool(boxes_overlap(ego[None], act).any())


SMALL = SamplerConfig(num_samples=600)


def test_constant_velocity_is_x_equals_vt():
    agent = ConstantVelocityAgent()
    plan = agent.act(None, {"ego_speed_mps": 12.5})
    np.testing.assert_allclose(plan[:, 0], 12.5 * PLAN_TIMES_S)
    np.testing.assert_allclose(plan[:, 1:], 0.0)
    np.testing.assert_allclose(agent.act(None, {"ego_speed_mps": -1.0}), 0.0)
    assert not agent.privileged


def test_expert_returns_plan_and_explains_missing_privilege():
    plan = np.cumsum(np.ones((PLAN_STEPS, 3)), 0)
    agent = ExpertAgent()
    np.testing.assert_array_equal(agent.act(None, {"expert_plan": plan}), plan)
    assert agent.privileged
    with pytest.raises(ValueError, match="privileged=True"):
        agent.act(None, {"ego_speed_mps": 3.0})


def test_registry_builds_reference_agents():
    assert isinstance(make_agent("expert"), ExpertAgent)
    assert isinstance(make_agent("constant-velocity"), ConstantVelocityAgent)
    agent = make_agent("privileged-cost", sampler=SMALL)
    assert isinstance(agent, PrivilegedCostAgent) and agent.privileged


def test_privileged_cost_drives_on_in_a_free_lane():
    info = _info(15.0)
    agent = PrivilegedCostAgent(sampler=SMALL)
    plan = agent.act(None, info)
    assert plan[-1, 0] >= 15.0 * 3.0 - 1.0  # keeps (or gains) speed
    assert np.abs(plan[:, 1]).max() < 0.5  # stays in its lane
    assert agent.last_cost_volume.shape == (PLAN_STEPS, *agent.grid.shape)


def test_privileged_cost_brakes_for_a_stopped_car_in_a_single_lane():
    info = _info(15.0, [(30.0, 0.0, 0.0, 0.0)])
    plan = PrivilegedCostAgent(sampler=SMALL).act(None, info)
    assert not _collides(plan, info)
    assert plan[-1, 0] < 30.0 - EGO_L  # stopped behind it
    assert np.abs(plan[:, 1]).max() < 1.0
    assert _collides(ConstantVelocityAgent().act(None, info), info)  # the baseline would hit it


def test_privileged_cost_swerves_into_a_free_lane():
    info = _info(15.0, [(30.0, 0.0, 0.0, 0.0)], lanes=((-2.0, 2.0), (-6.0, -2.0)),
                 solid=(2.0, -6.0))
    plan = PrivilegedCostAgent(sampler=SMALL).act(None, info)
    assert not _collides(plan, info)
    assert plan[-1, 0] > 30.0  # passes it ...
    assert -5.0 < plan[-1, 1] < -2.5  # ... in the right lane


def test_privileged_cost_follows_a_moving_car_using_known_or_extrapolated_futures():
    for future in ("gt", "unknown"):  # unknown futures: constant velocity from scene speeds
        info = _info(15.0, [(20.0, 0.0, 0.0, 15.0)], future=future)
        plan = PrivilegedCostAgent(sampler=SMALL).act(None, info)
        assert not _collides(plan, info)
        assert plan[-1, 0] > 35.0, future  # no emergency stop behind a car moving at our speed


def test_unknown_futures_extrapolate_at_scene_speed():
    info = _info(10.0, [(20.0, 4.0, np.pi / 2, 3.0)], future="unknown")
    fut = extrapolate_actor_boxes(info)
    np.testing.assert_allclose(fut[0, :, 0], 20.0, atol=1e-12)
    np.testing.assert_allclose(fut[0, :, 1], 4.0 + 3.0 * PLAN_TIMES_S)


def test_cost_volume_layers():
    info = _info(10.0, [(30.0, 0.0, 0.0, 0.0)])
    agent = PrivilegedCostAgent(sampler=SMALL)
    cfg = PrivilegedCostConfig(progress_reward_per_m=0.0, centerline_cost_per_m=0.0)
    vol = build_cost_volume(info, agent.grid, cfg)
    g = agent.grid

    def at(x, y, t=0):
        r, c = np.floor(g.to_pixel(np.array([x, y]))).astype(int)
        return vol[t, r, c]

    assert at(10.0, 0.0) == 0.0  # free lane
    assert at(30.0, 0.0) == cfg.collision_cost + 0.0  # inside the stopped car
    assert at(10.0, 1.7) >= cfg.solid_line_cost  # body over the solid line
    assert at(10.0, 6.0) >= cfg.offroad_cost  # off the road
    assert 0 < at(30.0 - 2.5 - 2.5 - 1.0 - 1.0, 0.0) < cfg.collision_cost  # proximity ramp


def test_privileged_needs_labels():
    with pytest.raises(ValueError, match="privileged=True"):
        PrivilegedCostAgent(sampler=SMALL).act(None, {"ego_speed_mps": 3.0})


def test_cost_config_validation():
    with pytest.raises(ValueError, match="collision_cost"):
        PrivilegedCostConfig(collision_cost=-1.0)
