"""Diagnostics: measurements over expert logs and benchmark records that tests and scripts share.

The top layer of the package: a diagnostic may import anything below it (agents, envs, bench,
train). Each is a module with a ``main(argv)`` and runs as ``python -m pad_sim.diagnostics.NAME``;
it prints its tables and writes files only where its ``--out`` points (never into the checkout
unless told to):

- :mod:`~pad_sim.diagnostics.cost`: do the learned cost volumes see the other cars (open loop);
- :mod:`~pad_sim.diagnostics.forecast_errors`: detection and 3 s forecast error of the heads;
- :mod:`~pad_sim.diagnostics.forecast_coverage`: how much of the cars the forecast boxes cover;
- :mod:`~pad_sim.diagnostics.safety_table`: closed-loop safety rates with CIs, or paired;
- :mod:`~pad_sim.diagnostics.before_after`: two runs' records paired by episode;
- :mod:`~pad_sim.diagnostics.expert_safety`: the PAD expert against highway-env's IDM ego;
- :mod:`~pad_sim.diagnostics.oracle_wrong_way`: the oracle's wrong-way term against the events;
- :mod:`~pad_sim.diagnostics.open_loop_checkpoints`: open-loop L2 of training checkpoints;
- :mod:`~pad_sim.diagnostics.forecast_sweep`: one benchmark run over forecast-cost variants;
- :mod:`~pad_sim.diagnostics.failure_taxonomy`: a closed-loop run's failures, classified;
- :mod:`~pad_sim.diagnostics.mask_coverage`: what a masked agent's attention covers on logs;
- :mod:`~pad_sim.diagnostics.mask_gradients`: each loss term's push on the mask logits;
- :mod:`~pad_sim.diagnostics.matched_compute`: the reduced-width and reduced-depth dense
  models at an agent's GFLOPs per plan (the attention study's equal-compute controls);
- :mod:`~pad_sim.diagnostics.lattice`: the fixed pixel lattice in an agent's learned cost;
- :mod:`~pad_sim.diagnostics.detection_ap`: BEV detection AP, full grid and attended region;
- :mod:`~pad_sim.diagnostics.attention_study`: the attention study's pre-registered analysis;
- :mod:`~pad_sim.diagnostics.study_bench`: the study's benchmark runs of a seed's cards;
- :mod:`~pad_sim.diagnostics.lead_response`: does a planner's cost respond to the car ahead.

:mod:`~pad_sim.diagnostics.golden_frame` is the fixed frame that the golden test and the
plan-time benchmark plan on; :mod:`~pad_sim.diagnostics.common` holds what several share.
Importing this package imports none of them.
"""
