"""The non-privileged reference planner (pad_sim.agents.pdm_closed) on hand-built scenes and in
PAD-v0 without privilege, with known answers."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import pad_sim  # noqa: F401  (registers PAD-v0)
from pad_sim.agents import make_agent
from pad_sim.agents.oracle import PrivilegedCostAgent
from pad_sim.agents.pdm_closed import OBSERVED_INFO_KEYS, PdmClosedAgent, observed_info
from pad_sim.agents.reference import ConstantVelocityAgent
from pad_sim.conventions import PLAN_STEPS, PLAN_TIMES_S
from pad_sim.sampler import SamplerConfig
from tests.agents.test_reference import EGO_L, _collides, _info

SMALL = SamplerConfig(num_samples=600)


def _plan(agent_cls, info, **kw):
    """A fresh agent's plan (same sampler seed every time, so plans compare exactly)."""
    return agent_cls(sampler=SMALL, **kw).act(None, info)


def _braking_ahead(gap_m=20.0, speed=15.0, decel=8.0):
    """Ego and a car ``gap_m`` ahead in its lane, both at ``speed``; the car's logged future
    (what non-reactive replay labels carry) brakes at ``decel`` until it stops."""
    info = _info(speed, [(gap_m, 0.0, 0.0, speed)])
    t = np.minimum(PLAN_TIMES_S, speed / decel)
    fut = info["labels"]["actor_future_boxes"].copy()
    fut[0, :, 0] = gap_m + speed * t - 0.5 * decel * t * t
    info["labels"] = {**info["labels"], "actor_future_boxes": fut}
    return dict(info, target_speed_mps=speed)


def test_is_registered_and_not_privileged():
    agent = make_agent("pdm-closed")
    assert isinstance(agent, PdmClosedAgent) and agent.name == "pdm-closed"
    assert not agent.privileged and agent.braking is False


def test_drives_on_at_the_target_speed_on_a_free_road():
    result = _plan(PdmClosedAgent, dict(_info(15.0), target_speed_mps=15.0))
    plan = result.trajectory
    assert 15.0 * 3.0 - 3.0 <= plan[-1, 0] <= 15.0 * 3.0 + 3.0
    assert np.abs(plan[:, 1]).max() < 0.5
    best = int(np.argmin(result.candidate_costs))
    np.testing.assert_array_equal(plan, result.candidates[best])
    assert all(result.cost_terms[k][best] == 0 for k in ("collision", "off_road", "stopping"))


def test_stays_behind_a_stopped_car_in_its_lane():
    info = _info(15.0, [(30.0, 0.0, 0.0, 0.0)])
    plan = _plan(PdmClosedAgent, info).trajectory
    assert not _collides(plan, info)
    assert plan[-1, 0] < 30.0 - EGO_L and np.abs(plan[:, 1]).max() < 1.0
    assert _collides(ConstantVelocityAgent().act(None, info).trajectory, info)


def test_reads_only_the_current_boxes_not_futures_crashes_or_the_expert():
    info = dict(_info(15.0, [(20.0, 0.0, 0.0, 15.0), (45.0, -4.0, 0.0, 12.0)],
                      lanes=((-2.0, 2.0), (-6.0, -2.0)), solid=(2.0, -6.0)),
                target_speed_mps=15.0)
    base = _plan(PdmClosedAgent, info)
    garbage = np.random.default_rng(0).uniform(-5.0, 5.0, (2, PLAN_STEPS, 5))  # on the ego
    no_future = {k: v for k, v in info["labels"].items()
                 if k not in ("actor_future_boxes", "actor_future_valid")}
    variants = [
        dict(info, labels={**info["labels"], "actor_future_boxes": garbage}),
        dict(info, labels=no_future),
        dict(info, actor_crashed=np.array([1, 2]), expert_plan=garbage[0, :, :3]),
    ]
    for other in variants:
        result = _plan(PdmClosedAgent, other)
        np.testing.assert_array_equal(result.trajectory, base.trajectory)
        np.testing.assert_array_equal(result.candidate_costs, base.candidate_costs)
    # the privileged planner does read them: the garbage futures change its costs
    priv = _plan(PrivilegedCostAgent, info).candidate_costs
    assert not np.array_equal(_plan(PrivilegedCostAgent, variants[0]).candidate_costs, priv)
    # what it keeps: the listed keys, and the labels cut to the boxes and ids now
    kept = observed_info(variants[2])
    assert set(kept) <= {*OBSERVED_INFO_KEYS, "labels"}
    assert set(kept["labels"]) == {"actor_boxes", "actor_ids"}
    with pytest.raises(ValueError, match="pdm-closed.*actor_boxes"):
        PdmClosedAgent().act(None, {"ego_speed_mps": 10.0})


def test_differs_from_the_privileged_planner_where_the_log_brakes():
    # the logged car ahead brakes to a stop (8 m/s^2: at 34 m after 1.9 s); pdm-closed forecasts
    # it at constant speed and drives on, the privileged planner reads the log and slows down
    info = _braking_ahead()
    ours = _plan(PdmClosedAgent, info).trajectory
    theirs = _plan(PrivilegedCostAgent, info).trajectory
    unknown = _plan(PrivilegedCostAgent, dict(info, labels={
        **info["labels"], "actor_future_boxes": np.full((1, PLAN_STEPS, 5), np.nan),
        "actor_future_valid": np.zeros((1, PLAN_STEPS), bool)})).trajectory
    np.testing.assert_array_equal(ours, unknown)  # = the oracle with the future unknown
    assert ours[-1, 0] > 40.0  # on at about 15 m/s behind a car it thinks keeps 15 m/s
    assert theirs[-1, 0] < ours[-1, 0] - 5.0  # the oracle, knowing the stop, falls back
    assert not _collides(theirs, info)


def test_the_braking_branch_is_off_unless_asked():
    info = _info(15.0, [(30.0, 0.0, 0.0, 15.0)])
    later = dict(info, time_s=0.5, scene=dataclasses.replace(
        info["scene"], time_s=0.5, actors=info["scene"].actors.copy()))
    later["scene"].actors[0, 3] = 10.0  # 15 -> 10 m/s in 0.5 s: 10 m/s^2
    for braking, expected in ((False, {}), (True, {1: 10.0})):
        agent = PdmClosedAgent(sampler=SMALL, braking=braking)
        agent.braking_actors(dict(info, time_s=0.0))
        assert agent.braking_actors(later) == pytest.approx(expected)


def test_drives_a_smoke_episode_in_a_non_privileged_env():
    env = gym.make("PAD-v0", scenario="highway", traffic="reactive", privileged=False,
                   duration_s=4.0, vehicles_count=8, lidar={"azimuth_beams": 128})
    try:
        obs, info = env.reset(seed=0)
        assert "expert_plan" not in info and "actor_crashed" not in info
        # the privileged planner does not refuse here (only a missing info["labels"] stops
        # it): the bench gives it a privileged env because its class says privileged = True
        PrivilegedCostAgent(sampler=SMALL).act(obs, info)
        agent = PdmClosedAgent(sampler=SMALL)
        agent.reset(info)
        done, steps = False, 0
        while not done:
            plan = agent.act(obs, info)
            obs, _r, term, trunc, info = env.step(plan.trajectory.astype(np.float32))
            done, steps = term or trunc, steps + 1
        events = info["events"]
        assert trunc and not term and steps == 8  # 4 s at a plan every 0.5 s, to the end
        assert events["collision"] == 0 and events["off_road"] == 0
        assert events["route_progress_m"] > 0.5 * 4.0 * float(info["target_speed_mps"])
    finally:
        env.close()
