"""Reference agents on hand-built info dicts (ego at the world origin, so world = ego frame)."""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim.agents import make_agent
from pad_sim.agents.oracle import PrivilegedCostAgent, actor_boxes_at
from pad_sim.agents.reference import ConstantVelocityAgent, ExpertAgent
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
    fut, _ = actor_boxes_at(info, PLAN_TIMES_S)
    if len(fut) == 0:
        return False
    ego = box_corners(plan[:, 0], plan[:, 1], plan[:, 2], EGO_L, EGO_W)  # (T, 4, 2)
    act = box_corners(fut[..., 0], fut[..., 1], fut[..., 2], fut[..., 3], fut[..., 4])
    return bool(boxes_overlap(ego[None], act).any())


SMALL = SamplerConfig(num_samples=600)


def test_constant_velocity_is_x_equals_vt():
    agent = ConstantVelocityAgent()
    result = agent.act(None, {"ego_speed_mps": 12.5})
    plan = result.trajectory
    np.testing.assert_allclose(plan[:, 0], 12.5 * PLAN_TIMES_S)
    np.testing.assert_allclose(plan[:, 1:], 0.0)
    assert result.candidates is None and result.cost_volume is None and dict(result.stats) == {}
    np.testing.assert_allclose(agent.act(None, {"ego_speed_mps": -1.0}).trajectory, 0.0)
    assert not agent.privileged


def test_expert_returns_plan_and_explains_missing_privilege():
    plan = np.cumsum(np.ones((PLAN_STEPS, 3)), 0)
    agent = ExpertAgent()
    np.testing.assert_array_equal(agent.act(None, {"expert_plan": plan}).trajectory, plan)
    assert agent.privileged
    with pytest.raises(ValueError, match="privileged=True"):
        agent.act(None, {"ego_speed_mps": 3.0})


def test_registry_builds_reference_agents():
    assert isinstance(make_agent("expert"), ExpertAgent)
    assert isinstance(make_agent("constant-velocity"), ConstantVelocityAgent)
    agent = make_agent("privileged-cost", sampler=SMALL)
    assert isinstance(agent, PrivilegedCostAgent) and agent.privileged
    assert make_agent("privileged-cost").sampler.cfg == SamplerConfig()  # the shared sampler
    for name in ("expert", "constant-velocity", "privileged-cost"):
        assert make_agent(name).name == name
        with pytest.raises(ValueError, match=f"agent '{name}' has no weights, so no version 2"):
            make_agent(f"{name}@v2")
