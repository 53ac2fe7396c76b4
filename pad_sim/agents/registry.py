"""Every agent PAD knows, by name. Factories are imported lazily (:mod:`pad_sim.agents.base`)."""

from pad_sim.agents.base import register_agent

register_agent("expert", "pad_sim.agents.reference:ExpertAgent")
register_agent("constant-velocity", "pad_sim.agents.reference:ConstantVelocityAgent")
register_agent("privileged-cost", "pad_sim.agents.reference:PrivilegedCostAgent")
for _name in ("sa-nmp", "dense", "road-mask", "vehicle-mask", "proximity-mask", "nmp"):
    register_agent(_name, f"pad_sim.agents.learned:make_{_name.replace('-', '_')}")
