"""Record expert logs for training: the privileged expert drives PAD-v0, the episode log is saved.

``python -m pad_sim.train.expert_logs --scenario highway --seeds 0:12 --out data/logs
--duration-s 15`` writes ``<out>/<scenario>_<seed:03d>.npz``. It is the training pipeline's own
minimal recorder (the ENV's ``python -m pad_sim.envs.record`` is the full one; both drive the
same env with the same :class:`~pad_sim.agents.reference.ExpertAgent`). Logs where the expert
collided are written too and counted; :func:`pad_sim.train.dataset.split_logs` skips them.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RecordArgs:
    """Record privileged-expert episodes of PAD-v0 as EpisodeLog files."""

    scenario: str
    """Scenario family: highway, merge, roundabout or intersection."""
    seeds: str
    """Seed range START:STOP (STOP excluded), e.g. 0:12."""
    out: str = "data/logs"
    """Output folder."""
    duration_s: float = 15.0
    """Episode length [s] (the last 3 s of each log only serve as expert future)."""

    def __post_init__(self) -> None:
        parts = self.seeds.split(":")
        if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
            raise ValueError(f"RecordArgs.seeds must be START:STOP, got {self.seeds!r}")
        if not self.duration_s > 0:
            raise ValueError(f"RecordArgs.duration_s must be > 0, got {self.duration_s}")

    @property
    def seed_range(self) -> range:
        a, b = (int(p) for p in self.seeds.split(":"))
        return range(a, b)


def record(args: RecordArgs) -> dict[str, int]:
    """Record every seed of ``args``; returns ``{"written": n, "expert_collisions": k}``."""
    import gymnasium as gym

    import pad_sim  # noqa: F401  (registers PAD-v0)
    from pad_sim.agents.reference import ExpertAgent

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agent = ExpertAgent()
    counts = {"written": 0, "expert_collisions": 0}
    for seed in args.seed_range:
        t0 = time.perf_counter()
        env = gym.make("PAD-v0", scenario=args.scenario, privileged=True,
                       duration_s=args.duration_s)
        try:
            obs, info = env.reset(seed=seed)
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(agent.act(obs, info).astype("float32"))
                done = term or trunc
            log = env.unwrapped.episode_log()
        finally:
            env.close()
        collided = bool(log.event("collision").any())
        log.save(out / f"{args.scenario}_{seed:03d}.npz")
        counts["written"] += 1
        counts["expert_collisions"] += int(collided)
        print(f"{args.scenario} seed {seed}: {log.num_steps} steps"
              f"{' EXPERT COLLISION' if collided else ''} ({time.perf_counter() - t0:.1f} s)",
              file=sys.stderr, flush=True)
    return counts


def main(argv: list[str] | None = None) -> None:
    from pad_sim.cli_args import parse

    counts = record(parse(RecordArgs, argv, prog="python -m pad_sim.train.expert_logs"))
    print(f"wrote {counts['written']} logs, {counts['expert_collisions']} with an expert "
          "collision (excluded from training)")


if __name__ == "__main__":
    main()
