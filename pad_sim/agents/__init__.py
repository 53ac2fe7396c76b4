"""Agents: the planner interface, the registry, planner specs and the factory that builds them."""

from pad_sim.agents.base import Agent, Plan, agent_view
from pad_sim.agents.factory import (
    UnknownAgentError,
    agent_label,
    agent_provenance,
    agent_weights,
    make_agent,
    resolve_planner,
)
from pad_sim.agents.registry import agent_description, agent_names, register_agent
from pad_sim.agents.spec import (
    PlannerSpec,
    load_planner_spec,
    named_planner_spec,
    planner_spec_names,
    spec_from_mapping,
)

__all__ = ["Agent", "Plan", "PlannerSpec", "UnknownAgentError", "agent_description",
           "agent_label", "agent_names", "agent_provenance", "agent_weights",
           "load_planner_spec", "make_agent", "named_planner_spec", "planner_spec_names",
           "register_agent", "resolve_planner", "spec_from_mapping", "agent_view"]
