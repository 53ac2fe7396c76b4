"""The seed protocol: which seeds train, which tune, which report (one place; tested disjoint).

- ``TRAIN``: expert logs for training (``1000`` and up; the shipped data are 1000-1039).
- ``DEV``: every checkpoint choice, sweep, ablation and diagnosis (``500 - 999``; the ``dev``
  suite is 500-509 of each family).
- ``TEST``: reported numbers only (``100 - 399``: the ``main`` suite is 100-109 of each family,
  the ``test`` suite 200-224, which no tuning ever looks at).
- ``FINAL``: the release's endpoints (``400 - 499``: the ``final`` suite is 400-424 of each
  family; ``final-study``, all 100 per family, is the attention study's pre-registered final).
  Run it ONCE per release, after every choice of that release is fixed; never use it for a
  choice (no tuning, selection, diagnosis or rerun because of what it showed).
- ``DEMO``: ``0 - 99``, the quick ``default``, ``smoke`` and ``highway`` suites (examples, CI
  and the expert-vs-constant-velocity sanity check; never tuned on).

A seed is a scenario seed: the same number in two families is two different scenes, and each
range holds for every family.
"""

from __future__ import annotations

DEMO = range(0, 100)
TEST = range(100, 400)
FINAL = range(400, 500)
DEV = range(500, 1000)
TRAIN = range(1000, 100_000)

SPLITS: dict[str, range] = {"demo": DEMO, "test": TEST, "final": FINAL, "dev": DEV,
                            "train": TRAIN}
SUITE_SPLIT: dict[str, str] = {"smoke": "demo", "default": "demo", "highway": "demo",
                               "main": "test", "test": "test", "final": "final",
                               "final-study": "final", "dev": "dev"}
"""The split each shipped suite (benchmarks/<name>.toml) draws its seeds from."""


def split_of(seed: int) -> str:
    """The name of the split a seed belongs to (``ValueError`` outside every split)."""
    for name, seeds in SPLITS.items():
        if seed in seeds:
            return name
    ranges = {k: (r.start, r.stop) for k, r in SPLITS.items()}
    raise ValueError(f"seed {seed} is in no split {ranges}")
