"""The non-privileged rule-based reference planner ``pdm-closed``: PDM-Closed's recipe on PAD.

PDM-Closed (Dauner et al., "Parting with Misconceptions about Learning-based Vehicle Motion
Planning", CoRL 2023) is the rule-based planner nuPlan showed learned planners must beat: it
forecasts the other cars at constant velocity, scores a set of candidate trajectories in closed
loop against those forecasts and the map, and drives the best one. On PAD that is the
privileged planner's machinery (:mod:`pad_sim.agents.oracle`: the shared
:class:`~pad_sim.sampler.TrajectorySampler`, :func:`~pad_sim.agents.oracle.score_candidates` and
the argmin) fed only what a non-privileged env gives (``gym.make("PAD-v0", privileged=False)``):

- the actors' current boxes and ids (``info["labels"]["actor_boxes"]``, ``["actor_ids"]``),
  their current speeds (``info["scene"]``), the map with the route (``info["map"]``), the ego's
  own motion and the scenario's target speed;
- never the logged futures (``labels["actor_future_boxes"]`` / ``["actor_future_valid"]``, which
  a non-privileged env still carries in non-reactive replay), never ``info["actor_crashed"]``
  and never ``info["expert_plan"]``: :func:`observed_info` keeps a fixed list of keys
  (:data:`OBSERVED_INFO_KEYS`, :data:`OBSERVED_LABEL_KEYS`) and drops everything else.

So every actor's future is unknown to the scoring, in both traffic modes, and
:func:`~pad_sim.agents.oracle.actor_boxes_at` forecasts it at constant speed along its lane
(every branch at a fork, the lanes it may be changing into, back to the lane centre as
highway-env's drivers steer; straight on along its heading off the lanes).

The privileged planner adds a second future for actors whose observed speed fell by more than
``OracleConfig.braking_mps2`` per second since the previous plan (``braking_actors``: tracking
of observed speeds, no privilege). ``pdm-closed`` leaves it off (``braking=False``): PDM-Closed's
constant velocity, because dev did not show otherwise: on the dev merges 500-509 (reactive
traffic, where the branch was introduced for pile-ups) and highways 500-504 (reactive) braking
on and off give the same collisions (one, not at fault, in both), none at fault, no off-road
and progress within 0.001 in each episode (docs/planning-layer.md, "pdm-closed: the
non-privileged reference").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pad_sim.agents.base import Plan
from pad_sim.agents.oracle import OracleConfig, PrivilegedCostAgent
from pad_sim.sampler import SamplerConfig

__all__ = ["OBSERVED_INFO_KEYS", "OBSERVED_LABEL_KEYS", "PdmClosedAgent", "observed_info"]

OBSERVED_INFO_KEYS = ("scene", "map", "scenario", "target_speed_mps", "time_s", "ego_speed_mps",
                      "ego_curvature_1pm", "ego_accel_mps2")
"""The ``info`` keys ``pdm-closed`` reads (each present in a non-privileged PAD-v0 info)."""
OBSERVED_LABEL_KEYS = ("actor_boxes", "actor_ids")
"""The ``info["labels"]`` keys it reads: the actors now, never their futures."""


def observed_info(info: dict[str, Any]) -> dict[str, Any]:
    """The part of a PAD-v0 ``info`` a non-privileged planner may read: the keys in
    :data:`OBSERVED_INFO_KEYS` that are present, and ``labels`` cut to
    :data:`OBSERVED_LABEL_KEYS`. ``ValueError`` when ``labels`` or its ``actor_boxes`` is
    missing (every PAD-v0 info has them)."""
    labels = info.get("labels")
    if labels is None or "actor_boxes" not in labels:
        raise ValueError("agent 'pdm-closed' needs info['labels']['actor_boxes'] (the actors' "
                         "current boxes, in every PAD-v0 info)")
    out = {k: info[k] for k in OBSERVED_INFO_KEYS if k in info}
    out["labels"] = {k: labels[k] for k in OBSERVED_LABEL_KEYS if k in labels}
    return out


class PdmClosedAgent(PrivilegedCostAgent):
    """PDM-Closed on PAD (module docstring): the privileged planner's sampler, scoring and
    argmin on :func:`observed_info`, every actor forecast at constant speed along its lane.

    Args:
        sampler, cost, seed: as :class:`~pad_sim.agents.oracle.PrivilegedCostAgent`.
        braking: also forecast actors whose observed speed falls fast as braking on until they
            stop (the privileged planner's ``braking_actors``); off by default.
    """

    name = "pdm-closed"
    privileged = False

    def __init__(self, *, sampler: SamplerConfig | None = None, cost: OracleConfig | None = None,
                 seed: int = 0, braking: bool = False) -> None:
        super().__init__(sampler=sampler, cost=cost, seed=seed)
        self.braking = bool(braking)

    def braking_actors(self, info: dict[str, Any]) -> dict[int, float]:
        """The privileged planner's hard-braking actors with ``braking``, else none."""
        return super().braking_actors(info) if self.braking else {}

    def plan(self, obs: np.ndarray, info: dict[str, Any]) -> Plan:
        return super().plan(obs, observed_info(info))
