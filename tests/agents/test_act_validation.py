"""The action contract of ``Agent.act``: a plan is a :class:`Plan` whose trajectory is a finite
``(T, 3)`` array with x and y inside the action space; anything else is an error that names the
problem (the waypoint and the coordinate, or the shape, or the type)."""

from __future__ import annotations

import numpy as np
import pytest

from pad_sim.agents import Agent, Plan
from pad_sim.conventions import ACTION_HIGH, ACTION_LOW, PLAN_STEPS, PLAN_TIMES_S


class Fixed(Agent):
    """Returns what it is given, as a Plan (or, with ``raw``, as it is)."""

    name = "fixed"

    def __init__(self, trajectory, raw: bool = False) -> None:
        self.trajectory, self.raw = trajectory, raw

    def plan(self, obs, info):
        return self.trajectory if self.raw else Plan(trajectory=self.trajectory,
                                                     stats={"k": 1.0})


def _straight(speed: float = 10.0) -> np.ndarray:
    traj = np.zeros((PLAN_STEPS, 3), np.float32)
    traj[:, 0] = speed * PLAN_TIMES_S
    return traj


def test_a_valid_plan_comes_back_as_float64_with_its_latency():
    plan = Fixed(_straight()).act(None, {})
    assert isinstance(plan, Plan) and plan.trajectory.dtype == np.float64
    np.testing.assert_array_equal(plan.trajectory[:, 0], 10.0 * PLAN_TIMES_S)
    assert plan.latency_s >= 0 and dict(plan.stats) == {"k": 1.0}
    # the bounds themselves are inside (headings included: +-2 pi); a full turn is not
    edge = _straight()
    edge[-1] = ACTION_HIGH
    edge[0] = ACTION_LOW
    np.testing.assert_array_equal(Fixed(edge).act(None, {}).trajectory, edge)
    edge[2, 2] = 7.0
    with pytest.raises(ValueError, match=r"waypoint 2 heading = 7 rad is outside"):
        Fixed(edge).act(None, {})


def test_a_nan_plan_names_the_waypoint_and_the_coordinate():
    traj = _straight()
    traj[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"agent 'fixed' returned an invalid plan: waypoint 3 has "
                                         r"a non-finite y \(nan\)"):
        Fixed(traj).act(None, {})
    traj = _straight()
    traj[5, 2] = np.inf
    with pytest.raises(ValueError, match=r"waypoint 5 has a non-finite h \(inf\)"):
        Fixed(traj).act(None, {})


def test_a_mis_shaped_plan_names_both_shapes():
    with pytest.raises(ValueError, match=rf"invalid plan: shape \(5, 3\), expected "
                                         rf"\({PLAN_STEPS}, 3\)"):
        Fixed(_straight()[:5]).act(None, {})
    with pytest.raises(ValueError, match=r"shape \(6, 2\), expected \(6, 3\)"):
        Fixed(_straight()[:, :2]).act(None, {})
    with pytest.raises(ValueError, match=r"shape \(18,\), expected \(6, 3\)"):
        Fixed(_straight().ravel()).act(None, {})


def test_a_plan_a_million_metres_ahead_is_outside_the_action_space():
    traj = _straight()
    traj[2, 0] = 1e6
    with pytest.raises(ValueError, match=r"waypoint 2 x = 1e\+06 m is outside the action space "
                                         r"\[-20, 150\] m"):
        Fixed(traj).act(None, {})
    traj = _straight()
    traj[4, 1] = -60.5
    with pytest.raises(ValueError, match=r"waypoint 4 y = -60.5 m is outside the action space "
                                         r"\[-60, 60\] m"):
        Fixed(traj).act(None, {})


def test_plan_must_return_a_plan_not_an_array():
    with pytest.raises(TypeError, match="agent 'fixed': plan\\(\\) must return a Plan, got "
                                        "ndarray"):
        Fixed(_straight(), raw=True).act(None, {})
