"""Does the mask learn from planning? Each loss term's push on SA-NMP's mask logits.

    python -m pad_sim.diagnostics.mask_gradients --logs TRAIN_LOGS [--agent sa-nmp] [--card CARD]
        [--frames 48] [--batch-size 4] [--lambda-a 4 1 0.3] [--gamma1 0.9 0.5] [--keep Q]
        [--switch-tiles] [--out FILE]

Loads the agent's network and card (:func:`pad_sim.agents.make_agent`; the shipped ``sa-nmp``
unless ``--card``), takes ``--frames`` planning frames spread evenly over the expert logs under
``--logs`` (:class:`pad_sim.train.dataset.FrameDataset`, the training's samples: negatives and
detection targets as the training draws them, seed 0), and for each batch of ``--batch-size``
frames (the training's batch size, 4) measures, with :func:`torch.autograd.grad` on the mask
logits (:func:`pad_sim.train.tasks.mask_logit_gradients`: the model in eval mode, the
straight-through estimator at noise 0), each term's gradient norm and mean sign
(:func:`pad_sim.train.losses.mask_loss_terms`): planning, detection cls and reg through the
features, the reweighting's direct path through A (the gradient through A on,
``detach_reweight=false``) and the sparsity loss.

The loss weights are the card's own (its ``[training] loss_overrides`` over
:class:`pad_sim.train.losses.LossConfig`'s defaults), with ``lambda_attention`` and ``gamma1``
(``gamma0 = 1 - gamma1``, as in the paper's Table III) set per row: the defaults (lambda_A as
``LossConfig`` has it, gamma1 = 0.9 as the paper fixes it) and every pair of ``--lambda-a`` and
``--gamma1``. A term's gradient is linear in its weight: the terms are measured once per gamma1
with lambda_A = 1 and the sparsity row scaled by each lambda_A (exact, not an approximation).

Per row it prints the median over batches (and the range) of each term's norm, the mean over
batches of its mean sign (+1: every cell pushed off; -1: on; 0: no consistent direction), and
the per-batch ratios reweighting / sparsity and planning / (cls + reg); then, per gamma1, where
each term moves the mask: a descent step's mean on the expert's 3 s path corridor minus its mean
on the rest of the grid, in standard deviations of the gradient (> 0: onto the corridor;
:func:`pad_sim.train.tasks.corridor_push`), of the gradient on the logits and on the mask's
values A (whether switching the corridor on would lower the term, the estimator's slope left
out). ``--keep Q`` probes a top-k mask at kept share Q instead of its own (1.0: every tile on,
the blocks seeing every cell's content). ``--switch-tiles`` adds the finite differences the
estimator approximates: for each frame and each tile a top-k tile mask leaves off, the planning
term with that tile switched on minus with the mask as it is
(:func:`pad_sim.train.tasks.tile_switch_effects`, summarised by
:func:`~pad_sim.train.tasks.summarise_switch_effects`). ``--out`` writes the
rows, the frames used and the provenance as JSON. No training: a ratio says which way the first
steps of a fine-tune with these weights would push, not where it would end.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pad_sim.agents import agent_provenance, make_agent
from pad_sim.diagnostics.common import add_threads_argument, set_threads
from pad_sim.train import losses, tasks

TERMS = losses.MASK_TERMS


def loss_config_of_card(card: str | Path) -> losses.LossConfig:
    """The :class:`~pad_sim.train.losses.LossConfig` a card's network was trained with (its
    ``[training] loss_overrides`` over the defaults), with the gradient through A on."""
    data = tomllib.loads(Path(card).read_text())
    overrides = tasks.parse_overrides(tuple(data.get("training", {}).get("loss_overrides", ())))
    overrides["detach_reweight"] = False
    from pad_sim.config import from_mapping

    return from_mapping(losses.LossConfig, overrides, "LossConfig")


def measure(model: torch.nn.Module, batches: list[dict[str, torch.Tensor]],
            config: losses.LossConfig, gamma1: float, keep: float | None = None
            ) -> list[dict[str, float]]:
    """Per batch, :func:`pad_sim.train.tasks.mask_logit_gradients` with ``gamma1``, ``gamma0 =
    1 - gamma1`` and ``lambda_attention = 1`` (the other weights ``config``'s), at a top-k
    mask's kept share ``keep`` (None: the model's)."""
    cfg = dataclasses.replace(config, gamma1=gamma1, gamma0=1.0 - gamma1, lambda_attention=1.0,
                              detach_reweight=False)
    return [tasks.mask_logit_gradients(model, b, cfg, keep=keep) for b in batches]


def summarise(per_batch: list[dict[str, float]], lambda_a: float, gamma1: float
              ) -> dict[str, Any]:
    """One row of the table: the per-batch measurements of :func:`measure` (lambda_A = 1) with
    the sparsity term scaled to ``lambda_a``: for each term ``<t>_norm`` (median over batches),
    ``<t>_norm_range`` ([min, max]), ``<t>_sign`` (mean over batches of the mean sign); and
    ``reweight_over_sparsity`` / ``plan_over_detection`` (median and [min, max] over batches of
    the per-batch ratios; detection = cls + reg norms)."""
    row: dict[str, Any] = {"lambda_a": lambda_a, "gamma1": gamma1, "gamma0": 1.0 - gamma1,
                           "batches": len(per_batch)}
    norms = {t: np.array([b[f"mask_grad_{t}"] for b in per_batch]) for t in TERMS}
    norms["sparsity"] = norms["sparsity"] * lambda_a
    for t in TERMS:
        row[f"{t}_norm"] = float(np.median(norms[t]))
        row[f"{t}_norm_range"] = [float(norms[t].min()), float(norms[t].max())]
        row[f"{t}_sign"] = float(np.mean([b[f"mask_grad_sign_{t}"] for b in per_batch]))
        for key, name in ((f"{t}_corridor", f"mask_grad_corridor_{t}"),
                          (f"{t}_value_corridor", f"mask_value_corridor_{t}")):
            row[key] = float(np.mean([b.get(name, 0.0) for b in per_batch]))
    ratios = {"reweight_over_sparsity": norms["reweight"] / np.maximum(norms["sparsity"], 1e-300),
              "plan_over_detection": norms["plan"] / np.maximum(norms["cls"] + norms["reg"],
                                                                1e-300)}
    for name, r in ratios.items():
        row[name] = float(np.median(r))
        row[f"{name}_range"] = [float(r.min()), float(r.max())]
    return row


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a Markdown table (norms to 3 significant digits)."""
    head = ("| lambda_A | gamma1 | " + " | ".join(f"{t} norm (sign)" for t in TERMS)
            + " | reweight / sparsity | plan / (cls + reg) |")
    lines = [head, "|" + "---|" * (4 + len(TERMS))]
    for r in rows:
        cells = [f"{r[f'{t}_norm']:.3g} ({r[f'{t}_sign']:+.2f})" for t in TERMS]
        ratio = [f"{r[k]:.3g} [{r[k + '_range'][0]:.3g}, {r[k + '_range'][1]:.3g}]"
                 for k in ("reweight_over_sparsity", "plan_over_detection")]
        lines.append(f"| {r['lambda_a']:g} | {r['gamma1']:g} | " + " | ".join(cells + ratio)
                     + " |")
    return "\n".join(lines)


def corridor_table(rows: list[dict[str, Any]]) -> str:
    """Where each term moves the mask, per gamma1 (lambda_A scales only the sparsity term,
    which is the same everywhere): :func:`pad_sim.train.tasks.corridor_push` of its gradient on
    the logits and on the mask's values A (the estimator's slope left out), the mean over
    batches; > 0 raises the expert's corridor above the rest, < 0 lowers it."""
    lines = ["| gamma1 | " + " | ".join(f"{t}: logits / A" for t in TERMS) + " |",
             "|" + "---|" * (1 + len(TERMS))]
    for g in dict.fromkeys(r["gamma1"] for r in rows):
        r = next(x for x in rows if x["gamma1"] == g)
        lines.append(f"| {g:g} | " + " | ".join(
            f"{r[f'{t}_corridor']:+.3f} / {r[f'{t}_value_corridor']:+.3f}" for t in TERMS) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pad_sim.diagnostics.mask_gradients",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--logs", required=True, help="folder of expert logs (training seeds)")
    ap.add_argument("--agent", default="sa-nmp", help="a learned-mask agent (default sa-nmp)")
    ap.add_argument("--card", default=None, help="an agent card outside agents/ (optional)")
    ap.add_argument("--frames", type=int, default=48, help="frames, spread over the logs")
    ap.add_argument("--batch-size", type=int, default=4, help="frames per batch (training's 4)")
    ap.add_argument("--lambda-a", type=float, nargs="+", default=[4.0, 1.0, 0.3])
    ap.add_argument("--gamma1", type=float, nargs="+", default=[0.9, 0.5])
    ap.add_argument("--keep", type=float, default=None, help="a top-k mask's kept share for "
                    "the probe (e.g. 1.0: every tile on); default: the card's")
    ap.add_argument("--switch-tiles", action="store_true", help="also measure, by finite "
                    "differences, what switching each tile the mask leaves off on does to the "
                    "planning term (a top-k tile mask only)")
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    add_threads_argument(ap)
    args = ap.parse_args(argv)
    set_threads(args)
    from pad_sim.agents.cards import card_path
    from pad_sim.train.dataset import FrameDataset, RasterSpec, collate, load_log, split_logs

    agent = make_agent(args.agent, **({"card": args.card} if args.card else {}))
    model, mcfg = getattr(agent, "model", None), getattr(agent, "config", None)
    if model is None or mcfg is None or mcfg.mask != "learned":
        print(f"mask_gradients: {args.agent} has no learned mask", file=sys.stderr)
        return 2
    if args.switch_tiles and not (mcfg.attention_keep and mcfg.attention_tile > 1):
        print(f"mask_gradients: --switch-tiles needs a top-k tile mask; {args.agent} has "
              f"attention_keep={mcfg.attention_keep}, attention_tile={mcfg.attention_tile}",
              file=sys.stderr)
        return 2
    if args.keep is not None and not (mcfg.attention_keep and 0 < args.keep <= 1):
        print(f"mask_gradients: --keep needs a top-k mask and a share in (0, 1]; {args.agent} "
              f"has attention_keep={mcfg.attention_keep}, --keep {args.keep}", file=sys.stderr)
        return 2
    card = Path(args.card) if args.card else card_path(args.agent)
    config = loss_config_of_card(card)
    train, val = split_logs(args.logs, 10**9)  # every log: no validation split here
    paths = train + val
    spec = RasterSpec.of_log(load_log(paths[0]))
    if tuple(spec.channel_names) != tuple(mcfg.channel_names) or spec.grid != mcfg.grid:
        print(f"mask_gradients: the logs' raster differs from {card}'s", file=sys.stderr)
        return 2
    ds = FrameDataset(paths, num_negatives=config.num_negatives, seed=0,
                      targets=tasks._DetTargets(mcfg), max_frames=args.frames,
                      loss_config=config)
    order = list(range(len(ds)))
    batches = [collate([ds[i] for i in order[k:k + args.batch_size]])
               for k in range(0, len(order), args.batch_size)]
    model.eval()
    default = losses.LossConfig()
    pairs = [(default.lambda_attention, default.gamma1)]
    pairs += [(a, g) for g in args.gamma1 for a in args.lambda_a]
    measured = {g: measure(model, batches, config, g, args.keep)
                for g in dict.fromkeys(p[1] for p in pairs)}
    rows = [summarise(measured[g], a, g) for a, g in pairs]
    print(f"{args.agent}: {len(ds)} frames of {len(paths)} logs in {len(batches)} batches; "
          f"weights lambda_plan={config.lambda_plan:g} lambda_cls={config.lambda_cls:g} "
          f"lambda_reg={config.lambda_reg:g} (card {card}), the gradient through A on"
          + (f", kept share {args.keep:g}" if args.keep is not None else ""))
    print(table(rows))
    print("\nWhere each term moves the mask (a descent step on the expert's 3 s path corridor "
          "minus the rest of the grid, in standard deviations of the gradient; > 0: onto it):")
    print(corridor_table(rows))
    switch = None
    if args.switch_tiles:
        effects = [f for b in batches for f in tasks.tile_switch_effects(model, b, config)]
        switch = tasks.summarise_switch_effects(effects)
        print("\nSwitching one more tile on, by finite differences on the planning term "
              f"(lambda_plan * L_plan), {switch['frames']} frames: onto the corridor "
              f"{switch['corridor_push']:+.3f} sd; best tile in the corridor in "
              f"{switch['best_in_corridor']:.1%} of frames "
              f"(chance {switch['corridor_share']:.1%}); "
              f"mean change {switch['mean_corridor']:+.4g} on the corridor, "
              f"{switch['mean_rest']:+.4g} elsewhere; {switch['helps_share']:.1%} of the tiles "
              "lower it")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({
            "agent": args.agent, "card": str(card), "loss_config": dataclasses.asdict(config),
            "frames": [[str(p), int(s)] for p, s in (ds.frame(i) for i in range(len(ds)))],
            "batch_size": args.batch_size, "keep": args.keep, "rows": rows,
            "switch_tiles": switch,
            "provenance": agent_provenance(args.agent, args.card)}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
