"""PAD-v0's action contract, on the real env: a plan is the path of the ego's centre with body
headings, and it starts along the ego's direction of travel (``info["ego_travel_heading_rad"]``,
the bicycle's slip angle), not along the body heading; the action space's bounds are what
``validate_action`` enforces."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import pad_sim  # noqa: F401
from pad_sim import bicycle
from pad_sim.conventions import (
    ACTION_HIGH,
    ACTION_LOW,
    PLAN_STEPS,
    PLAN_TIMES_S,
    State,
    from_highway,
)
from pad_sim.envs.pad_env import validate_action
from pad_sim.sampler import SamplerConfig, TrajectorySampler, circle_plan

SPEED = 10.0


def _env(small):
    # no traffic and no off-road end: a 20 m circle leaves the highway within 3 s
    return gym.make("PAD-v0", scenario="highway", **small(vehicles_count=0, ego_speed_mps=SPEED,
                                                          terminate_on_off_road=False))


def _realised_turn(small, kappa: float, along_travel: bool) -> float:
    """Realised / planned heading change of a circle re-planned every 0.5 s for 3 s."""
    env = _env(small)
    _, info = env.reset(seed=0)
    pad = env.unwrapped
    h0 = pad._ego_state()[State.HEADING]
    for _ in range(6):
        travel = info["ego_travel_heading_rad"] if along_travel else 0.0
        _, _, term, trunc, info = env.step(circle_plan(SPEED, kappa, travel).astype(np.float32))
        assert not (term or trunc)
    assert info["sim_step"] == 30
    return float((pad._ego_state()[State.HEADING] - h0) / (kappa * SPEED * 3.0))


@pytest.mark.parametrize("kappa", [0.02, 0.035, 0.05, -0.05])
def test_a_circle_along_the_direction_of_travel_realises_its_turn(small, kappa):
    along = _realised_turn(small, kappa, along_travel=True)
    body = _realised_turn(small, kappa, along_travel=False)
    assert abs(along - 1.0) < 0.05, along
    # the known-answer contrast: started along the body heading at every re-plan, the tracker
    # realises about 63% of the turn (the slip angle lost at each of the six plans)
    assert 0.58 < body < 0.68, body


def test_info_travel_heading_is_the_slip_angle(small):
    env = _env(small)
    _, info = env.reset(seed=0)
    assert info["ego_travel_heading_rad"] == 0.0  # placed, not yet moved: along the body
    _, _, _, _, info = env.step(circle_plan(SPEED, 0.0).astype(np.float32))
    assert abs(info["ego_travel_heading_rad"]) < 1e-9  # straight
    kappa = 0.04
    for _ in range(2):
        _, _, _, _, info = env.step(circle_plan(SPEED, kappa, info["ego_travel_heading_rad"])
                                    .astype(np.float32))
    travel = info["ego_travel_heading_rad"]
    # on the circle the slip is the steady one, asin(kappa L / 2) = 0.1 rad, turning left
    assert abs(travel - bicycle.slip_from_curvature(kappa)) < 0.01
    # the atan2 of the ego's velocity in the ego frame: highway-env moves the centre along
    # heading + beta, beta from the steering in effect (its steering and y are clockwise)
    ego = env.unwrapped._scenario.ego
    beta_hw = np.arctan(0.5 * np.tan(ego.action["steering"]))
    velocity_hw = ego.speed * np.array([np.cos(ego.heading + beta_hw),
                                        np.sin(ego.heading + beta_hw)])
    velocity, heading = from_highway(velocity_hw, ego.heading)
    c, s = np.cos(heading), np.sin(heading)
    ego_frame = np.array([c * velocity[0] + s * velocity[1], -s * velocity[0] + c * velocity[1]])
    assert abs(travel - np.arctan2(ego_frame[1], ego_frame[0])) < 1e-9
    # ... which is the last step's displacement in the ego frame that step started from
    log = env.unwrapped.episode_log()
    prev, now = log.states[-2, 0], log.states[-1, 0]
    d = now[:2] - prev[:2]
    c, s = np.cos(prev[State.HEADING]), np.sin(prev[State.HEADING])
    assert abs(travel - np.arctan2(-s * d[0] + c * d[1], c * d[0] + s * d[1])) < 1e-9


@pytest.mark.parametrize("speed,kappa", [(10.0, 0.05), (10.0, -0.02), (25.0, 0.003), (5.0, 0.2)])
def test_circle_plan_started_along_the_travel_slip_is_the_samplers_circle(speed, kappa):
    anchor = TrajectorySampler(SamplerConfig(num_samples=4), 0).sample(speed, kappa)[2]
    plan = circle_plan(speed, kappa, bicycle.travel_slip(kappa, speed, 0.1))
    np.testing.assert_allclose(plan, anchor, atol=1e-12)
    # the path: on the circle through the origin tangent to the start direction, at v t
    straight = circle_plan(speed, 0.0)
    np.testing.assert_allclose(straight[:, 0], speed * PLAN_TIMES_S)
    assert not straight[:, 1:].any()
    turned = circle_plan(speed, kappa, 0.3)
    centre = np.array([-np.sin(0.3), np.cos(0.3)]) / kappa
    np.testing.assert_allclose(np.linalg.norm(turned[:, :2] - centre, axis=1), 1 / abs(kappa))
    with pytest.raises(ValueError, match="speed_mps must be finite and >= 0"):
        circle_plan(-1.0, 0.0)


def test_validate_action_refuses_what_the_action_space_bounds(small):
    env = _env(small)
    env.reset(seed=0)
    space = env.action_space
    np.testing.assert_array_equal(space.low[0], ACTION_LOW)
    np.testing.assert_array_equal(space.high[0], ACTION_HIGH)
    space.seed(0)
    for _ in range(50):  # everything in the space is a valid plan
        validate_action(space.sample())
    far = circle_plan(SPEED, 0.0)
    far[3, 0] = 1e6
    assert not space.contains(far.astype(np.float32))
    with pytest.raises(ValueError, match=r"waypoint 3 x = 1e\+06 m is outside the action space "
                                         r"\[-20, 150\] m"):
        env.step(far)
    wide = circle_plan(SPEED, 0.0)
    wide[0, 1] = -60.5
    with pytest.raises(ValueError, match=r"waypoint 0 y = -60.5 m is outside the action space "
                                         r"\[-60, 60\] m"):
        validate_action(wide)
    edge = np.zeros((PLAN_STEPS, 3))
    edge[:, 0], edge[:, 1] = ACTION_HIGH[0], ACTION_LOW[1]
    validate_action(edge)  # on the bounds: inside
    # headings are unwrapped angles: the sampler's own circle at 5.5 m/s on its tightest curve
    # turns past pi in 3 s, inside the space (+-2 pi), and is accepted; a full turn is not
    turning = TrajectorySampler(SamplerConfig(num_samples=4), 0).sample(5.5, 0.2)[2]
    assert np.pi < turning[-1, 2] < ACTION_HIGH[2]
    assert space.contains(turning.astype(np.float32))
    validate_action(turning)
    spun = turning.copy()
    spun[-1, 2] = 7.0
    with pytest.raises(ValueError, match=r"waypoint 5 heading = 7 rad is outside the action "
                                         r"space \[-6.28319, 6.28319\] rad"):
        validate_action(spun)
