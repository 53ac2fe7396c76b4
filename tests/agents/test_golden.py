"""Golden regression: every shipped learned agent still produces the plan and cost volume it
produced on the golden frame (tests/agents/golden.py; regenerate with
``python -m tests.agents.golden --regenerate`` when a change is meant to alter them)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pad_sim.agents import make_agent
from pad_sim.agents.registry import SHIPPED_LEARNED
from tests.agents import golden


def test_the_golden_frame_is_observed_as_stored():
    """The raster path (LiDAR, map, ego history) still turns the golden log frame into the
    stored observation; if this fails, the agents' tests below test a frame the env no longer
    makes."""
    obs, info = golden.frame()
    stored, stored_info = golden.stored_frame()
    np.testing.assert_allclose(obs, stored, rtol=0, atol=1e-6)
    assert info["ego_speed_mps"] == pytest.approx(stored_info["ego_speed_mps"], abs=1e-9)


@pytest.mark.parametrize("name", SHIPPED_LEARNED)
def test_shipped_agent_matches_its_golden_outputs(name):
    golden.check(name, make_agent(name))


@pytest.mark.parametrize("name", ["dense", "sa-nmp"])
def test_the_golden_test_fails_when_a_weight_is_perturbed(name):
    agent = make_agent(name)
    with torch.no_grad():
        w = agent.model.planning.net[0].conv.weight  # the planning header's first conv
        w.view(-1)[0] += 0.05 * float(w.abs().max())  # one weight, 5% of the layer's largest
    with pytest.raises(AssertionError, match="changed"):
        golden.check(name, agent)
