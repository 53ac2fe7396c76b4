"""The benchmark: metrics registry, runner, backends, report (``python -m pad_sim.bench``)."""
