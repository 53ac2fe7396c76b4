"""Agents: the planner interface, rule-based references and the learned planners."""

from pad_sim.agents.base import Agent, agent_names, make_agent, register_agent

__all__ = ["Agent", "agent_names", "make_agent", "register_agent"]
