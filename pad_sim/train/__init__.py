"""Training: expert logs -> on-the-fly raster dataset -> training loop -> checkpoint -> agent.

``python -m pad_sim.train --help``; modules: :mod:`~pad_sim.train.dataset`,
:mod:`~pad_sim.train.loop`, :mod:`~pad_sim.train.tasks`, :mod:`~pad_sim.train.checkpoint`,
:mod:`~pad_sim.train.export`, :mod:`~pad_sim.train.losses` (the objective).
"""
