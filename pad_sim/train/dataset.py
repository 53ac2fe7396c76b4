"""Expert and DAgger logs -> training samples, rasterised on the fly (the logs are the dataset).

A *frame* is a planning step of an expert :class:`~pad_sim.episode_log.EpisodeLog` (every
``plan_every``-th simulation step) whose full 3 s expert future is in the log. A DAgger log
(``python -m pad_sim.train.dagger``: a learned planner drove, ``meta["dagger"]``) is read the
same way but for its planning label: its frames are the planning steps its sidecar
``<stem>.dagger.npz`` labels (:func:`dagger_labels`: ``keep`` and a finite plan), and a frame's
``expert`` (and ``labels["expert_future"]``, which the targets and diagnostics see) is the
privileged expert's plan from that state, not the log's own ego future; frames without a label
are not used. ``FrameDataset`` turns frame ``i`` into a sample in the DataLoader worker that asks
for it:

- ``raster``      ``(C, H, W)`` float32, ``pad_sim.envs.frames.observe`` (LiDAR sweeps + map);
- ``expert``      ``(T, 3)`` float32, the expert's future (x, y, heading), ego frame at the frame
  (of a DAgger log: the sidecar's expert plan);
- ``ego_state``   ``(2,)`` float32, the ego's speed [m/s] and curvature [1/m] at the frame (the
  planning header's ``ego_state`` input; the same ``info`` values the benchmark plans with);
- ``ego_motion``  ``(2,)`` float64, the same values unrounded (:func:`pad_sim.sampler.ego_motion`):
  what the validation planner samples its candidates from, as inference does;
- ``negatives``   ``(N, T, 3)`` float32, trajectories of the planner's sampler at the ego's speed
  and curvature, drawn with ``np.random.default_rng((seed, i))`` so sample ``i`` always gets
  the same negatives (whatever worker, epoch or resume), chosen from a larger pool so that
  hard ones (colliding with an actor, leaving the road, passing near an actor) are among them
  (:func:`frame_negatives`, ``pad_sim.train.losses.choose_negatives``);
- ``violations``  ``(N, T)`` float32, traffic-rule violations of the negatives
  (``pad_sim.train.losses.violations``);
- ``negative_kind`` ``(N,)`` int8, why each negative was chosen
  (``pad_sim.train.losses.NegativeKind``);
- detection / forecasting targets from the frame labels (the task's ``targets`` function,
  ``pad_sim.train.losses.detection_targets`` for the planners).

Logs are split by seed (:func:`split_logs`; one folder or several, e.g. the expert logs and DAgger
rounds), so no episode contributes to both sides. Expert logs in which the expert collided or
went off road (any ``collision`` / ``off_road`` event) are excluded; DAgger logs are kept whatever
the planner did (their frames before the event are labelled).
Every log of a dataset must have the same raster contract (:func:`raster_spec`: channel names and
grid), which the trained model records in its config and agent card.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from pad_sim.conventions import PLAN_DT_S, PLAN_STEPS
from pad_sim.episode_log import EpisodeLog, LogError, load

SIDECAR_SUFFIX = ".dagger.npz"
"""A DAgger log ``<stem>.npz``'s labels are in ``<stem>.dagger.npz`` beside it (not a log: the
folder search skips it)."""

TargetFn = Callable[[dict[str, Any], np.ndarray, dict[str, Any]], dict[str, np.ndarray]]
"""``targets(labels, obs, info) -> {name: array}`` for one frame (numpy, fixed shapes)."""


_LOADED: dict[tuple[str, int, int], EpisodeLog] = {}


def load_log(path: str | Path) -> EpisodeLog:
    """:func:`pad_sim.episode_log.load`, kept per process by (resolved path, size, mtime): the
    split, the raster check, the frame index and the samples read each log once, not four
    times. A rewritten file is read again; a corrupt one raises
    :class:`~pad_sim.episode_log.LogError` each time and is not kept. The logs are shared, so
    their arrays are read-only."""
    p = Path(path)
    st = p.stat() if p.exists() else None
    if st is None:
        return load(p)  # the LogError that names the missing file
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    log = _LOADED.get(key)
    if log is None:
        log = load(p)
        for a in (log.states, log.valid, log.plans, log.plan_steps, log.events, log.collided_with,
                  log.map.route, *log.map.centerlines, *log.map.solid_lines,
                  *log.map.dashed_lines, *log.map.lane_polygons):
            a.flags.writeable = False  # shared: a write would change every later reader
        _LOADED[key] = log
    return log


def log_seed(log: EpisodeLog) -> int:
    return int(log.meta["seed"])


def is_dagger(log: EpisodeLog) -> bool:
    """True for a DAgger log (``meta["dagger"]``: a learned planner drove; labels in a sidecar)."""
    return isinstance(log.meta.get("dagger"), dict)


def is_sidecar(path: str | Path) -> bool:
    return str(path).endswith(SIDECAR_SUFFIX)


def sidecar_path(log_path: str | Path) -> Path:
    """``<stem>.dagger.npz`` beside the log ``<stem>.npz``."""
    p = Path(log_path)
    if p.suffix != ".npz" or is_sidecar(p):
        raise ValueError(f"{p} is not a log path (<stem>.npz)")
    return p.with_name(p.name[: -len(".npz")] + SIDECAR_SUFFIX)


def read_sidecar(path: str | Path) -> dict[str, Any]:
    """A DAgger sidecar's arrays (``steps`` ``(F,)`` int64, ``expert_plan`` ``(F, T, 3)``,
    ``keep`` ``(F,)`` bool, ``info_expert_plan`` ``(F, T, 3)``) and its ``meta`` (a dict);
    :class:`~pad_sim.episode_log.LogError` naming the file if it is missing, unreadable or its
    arrays disagree."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        need = ("steps", "expert_plan", "keep", "meta")
        if any(k not in data for k in need):
            raise LogError(f"{p}: DAgger sidecar lacks {[k for k in need if k not in data]}")
        data["meta"] = json.loads(data["meta"].tobytes().decode())
    except FileNotFoundError:
        raise LogError(f"{p}: DAgger sidecar missing (re-run the DAgger command: it records "
                       "the episode again)") from None
    except LogError:
        raise
    except Exception as e:  # noqa: BLE001 - any unreadable file is a bad sidecar
        raise LogError(f"{p}: unreadable DAgger sidecar ({type(e).__name__}: {e})") from None
    n = len(data["steps"])
    if data["expert_plan"].shape != (n, PLAN_STEPS, 3) or data["keep"].shape != (n,):
        raise LogError(f"{p}: DAgger sidecar arrays disagree: steps {data['steps'].shape}, "
                       f"expert_plan {data['expert_plan'].shape}, keep {data['keep'].shape}")
    return data


def with_dagger_label(path: str | Path, log: EpisodeLog, step: int, labels: Any) -> Any:
    """A frame's ``labels`` with ``expert_future`` the privileged expert's plan from that state
    when ``log`` is a DAgger log (its sidecar, :func:`dagger_labels`; ``KeyError`` for a step
    the sidecar does not label), the labels as they are for an expert log."""
    if not is_dagger(log):
        return labels
    from pad_sim.envs.labels import Labels

    return Labels(dict(labels, expert_future=dagger_labels(path, log)[step]))


def dagger_labels(path: str | Path, log: EpisodeLog | None = None) -> dict[int, np.ndarray]:
    """``{simulation step: expert plan (T, 3) float64}`` of the DAgger log at ``path``: the
    sidecar's planning steps with ``keep`` and a finite plan, the frames the dataset uses.
    ``LogError`` if the sidecar is missing or does not fit the log (a step past its end)."""
    log = load_log(path) if log is None else log
    side = read_sidecar(sidecar_path(path))
    steps = side["steps"].astype(np.int64)
    if len(steps) and (steps.min() < 0 or steps.max() >= log.num_steps):
        raise LogError(f"{sidecar_path(path)}: steps outside its log's {log.num_steps} steps")
    ok = side["keep"].astype(bool) & np.isfinite(side["expert_plan"]).all(axis=(1, 2))
    return {int(s): np.asarray(side["expert_plan"][k], np.float64)
            for k, s in enumerate(steps) if ok[k]}


def episode_key(log: EpisodeLog) -> tuple[Any, ...]:
    """What makes a log one episode: scenario and seed for an expert log; for a DAgger log also
    its traffic mode, round and agent (the same seed driven again is another episode)."""
    key: tuple[Any, ...] = (str(log.meta.get("scenario")), log_seed(log))
    if is_dagger(log):
        d = log.meta["dagger"]
        key += ("dagger", d.get("traffic"), d.get("round"), d.get("agent"))
    return key


def expert_collided(log: EpisodeLog) -> bool:
    """True if the ego (the expert) overlapped another vehicle, or left the road, at any step of
    the log: such a log is not a demonstration to imitate."""
    summary = log.meta.get("summary") or {}
    if isinstance(summary, dict) and (summary.get("collision") or summary.get("off_road")):
        return True
    return bool(np.nan_to_num(log.event("collision")).any() or (log.collided_with >= 0).any()
                or np.nan_to_num(log.event("off_road")).any())


def log_paths(folder: str | Path | Sequence[str | Path]) -> list[Path]:
    """The log files ``folder`` names, sorted: a folder's ``*.npz`` (searched recursively, DAgger
    sidecars left out), a file itself, or a list of folders and files (e.g. the expert logs and
    DAgger rounds). ``ValueError`` naming a folder or file that does not exist."""
    items = [folder] if isinstance(folder, str | Path) else list(folder)
    if not items:
        raise ValueError("no log folder given")
    paths: set[Path] = set()
    for item in items:
        root = Path(item)
        if root.is_dir():
            paths.update(p for p in root.rglob("*.npz") if not is_sidecar(p))
        elif root.is_file() and not is_sidecar(root):
            paths.add(root)
        elif isinstance(folder, str | Path) or not root.exists():
            raise ValueError(f"log folder {root} does not exist (record expert logs with "
                             "python -m pad_sim.envs.record --scenario NAME --seeds 0:20 --out "
                             f"{root}, DAgger logs with python -m pad_sim.train.dagger)")
    return sorted(paths)


def split_logs(
    folder: str | Path | Sequence[str | Path], val_every_nth_seed: int
) -> tuple[list[Path], list[Path]]:
    """Sorted ``(train, val)`` log paths: a log whose ``seed % n == n - 1`` is validation.

    ``folder`` is a folder of ``*.npz`` logs (searched recursively), or a list of folders and
    files (:func:`log_paths`): expert logs and DAgger rounds train together. Expert logs where
    the expert collided are dropped; DAgger logs are kept (:func:`is_dagger`), and one whose
    sidecar is missing is an error. Raises ``ValueError`` if no usable log is found, or if two
    logs are the same episode (:func:`episode_key`): a copy would be trained (or validated) on
    twice.
    """
    paths = log_paths(folder)
    train: list[Path] = []
    val: list[Path] = []
    seen: dict[tuple[Any, ...], Path] = {}
    for p in paths:
        log = load_log(p)
        episode = episode_key(log)
        if episode in seen:
            raise ValueError(f"{seen[episode]} and {p} are the same episode ({episode[0]} seed "
                             f"{episode[1]}): remove one")
        seen[episode] = p
        if is_dagger(log):
            if not sidecar_path(p).is_file():
                raise ValueError(f"{p} is a DAgger log without its labels {sidecar_path(p)} "
                                 "(re-run the DAgger command to record the episode again)")
        elif expert_collided(log):
            continue
        (val if log_seed(log) % val_every_nth_seed == val_every_nth_seed - 1 else train).append(p)
    if not train and not val:
        raise ValueError(f"{folder}: no usable logs (.npz expert logs without an expert "
                         "collision, or DAgger logs)")
    return train, val


def horizon_steps(log: EpisodeLog) -> int:
    """Simulation steps spanned by the 3 s plan horizon."""
    return int(round(PLAN_STEPS * PLAN_DT_S / log.sim_dt_s))


def frame_steps(log: EpisodeLog) -> np.ndarray:
    """Planning steps of an expert ``log`` whose whole expert future (3 s) is logged, ``(F,)``
    int64 (a DAgger log's frames are its labelled steps instead, :func:`dagger_labels`)."""
    every = int(log.meta.get("plan_every", 5))
    h = horizon_steps(log)
    steps = np.arange(0, log.num_steps - h, every)
    ok = log.valid[steps, 0] & log.valid[steps + h, 0]
    return steps[ok]


def env_config_of(log: EpisodeLog) -> Any:
    """The ``EnvConfig`` that recorded ``log`` (from ``meta["config"]``), for ``observe``."""
    from pad_sim.envs.config import config_from_dict

    return config_from_dict(dict(log.meta.get("config") or {}))


@dataclass(frozen=True)
class RasterSpec:
    """The raster contract of a dataset: channel names in order and the grid (a ``GridSpec``)."""

    channel_names: tuple[str, ...]
    grid: Any

    @classmethod
    def of_log(cls, log: EpisodeLog) -> RasterSpec:
        from pad_sim.envs.frames import channel_names

        cfg = env_config_of(log)
        return cls(channel_names=tuple(channel_names(cfg)), grid=cfg.grid)


def raster_spec(logs: Sequence[str | Path]) -> RasterSpec:
    """The :class:`RasterSpec` shared by every log in ``logs``; ``ValueError`` naming the first
    log whose channels or grid differ from the first log's."""
    if not logs:
        raise ValueError("raster_spec: no logs")
    first = RasterSpec.of_log(load_log(logs[0]))
    for p in logs[1:]:
        other = RasterSpec.of_log(load_log(p))
        if other != first:
            raise ValueError(
                f"{p}: its raster (grid {other.grid}, {len(other.channel_names)} channels) differs "
                f"from {logs[0]}'s (grid {first.grid}, {len(first.channel_names)} channels); "
                "one dataset has one raster contract")
    return first


class FrameDataset(Dataset):
    """Planning frames of expert logs, rasterised when indexed (see the module docstring).

    Logs are read lazily and kept per worker process (they are small vector files).
    """

    def __init__(
        self,
        logs: Sequence[str | Path],
        *,
        num_negatives: int,
        seed: int,
        targets: TargetFn | None = None,
        max_frames: int = 0,
        with_negatives: bool = True,
        loss_config: Any = None,
        cache: str | Path | None = None,
    ) -> None:
        self.paths = [Path(p) for p in logs]
        self.cache = None
        """The :class:`~pad_sim.train.frame_cache.SampleCache` samples are read from and
        written to (``cache``, a folder; None: every sample is made)."""
        if cache is not None:
            from pad_sim.train.frame_cache import SampleCache

            self.cache = SampleCache(cache)
        self.num_negatives = int(num_negatives)
        self.seed = int(seed)
        self.targets = targets
        self.with_negatives = with_negatives
        self.loss_config = loss_config
        index: list[tuple[int, int]] = []
        self.labels: dict[int, dict[int, np.ndarray]] = {}
        """Per DAgger log (its index in ``paths``): ``{step: expert plan}``
        (:func:`dagger_labels`)."""
        for li, p in enumerate(self.paths):
            log = load_log(p)
            if is_dagger(log):
                self.labels[li] = dagger_labels(p, log)
                index.extend((li, s) for s in sorted(self.labels[li]))
            else:
                index.extend((li, int(s)) for s in frame_steps(log))
        if max_frames and len(index) > max_frames:
            # an even spread over the logs, not the first few
            keep = np.linspace(0, len(index) - 1, max_frames).round().astype(int)
            index = [index[k] for k in keep]
        self.index = index
        self._logs: dict[int, EpisodeLog] = {}
        self._caches: dict[int, Any] = {}
        self._cfgs: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.index)

    def frame(self, i: int) -> tuple[Path, int]:
        """(log path, simulation step) of sample ``i``."""
        li, step = self.index[i]
        return self.paths[li], step

    def _log(self, li: int) -> tuple[EpisodeLog, Any, Any]:
        if li not in self._logs:
            from pad_sim.envs import frames

            self._logs[li] = load_log(self.paths[li])
            self._cfgs[li] = env_config_of(self._logs[li])
            self._caches[li] = frames.FrameCache()
        return self._logs[li], self._cfgs[li], self._caches[li]

    def __getitem__(self, i: int) -> dict[str, Any]:
        from pad_sim.envs import frames
        from pad_sim.sampler import ego_motion

        li, step = self.index[i]
        key = self._cache_key(li, step, i)
        if key is not None and (hit := self.cache.load(key)) is not None:
            obs, labels, names, arrays = hit
            sample = {"raster": obs, **arrays, "index": np.int64(i)}
            if self.targets is not None:  # the targets read the labels and channel names only
                sample.update(self.targets(labels, obs, {"labels": labels,
                                                         "channel_names": names}))
            return sample
        log, cfg, cache = self._log(li)
        obs, info = frames.observe(log, step, cfg, cache)
        labels = info["labels"]
        if li in self.labels:  # DAgger: the privileged expert's plan from this state
            from pad_sim.envs.labels import Labels

            labels = Labels(dict(labels, expert_future=self.labels[li][step]))
            info = dict(info, labels=labels)
        expert = np.asarray(labels["expert_future"], dtype=np.float32)
        if expert.shape != (PLAN_STEPS, 3) or not np.isfinite(expert).all():
            raise ValueError(f"{self.paths[li]} step {step}: expert future unknown or mis-shaped")
        sample: dict[str, Any] = {
            "raster": np.ascontiguousarray(obs, dtype=np.float32),
            "expert": expert,
            "ego_state": np.array(ego_motion(info), dtype=np.float32),
            "ego_motion": np.array(ego_motion(info), dtype=np.float64),
            "index": np.int64(i),
        }
        if self.with_negatives:
            neg = frame_negatives(info, labels, self.num_negatives, (self.seed, i),
                                  self.loss_config)
            sample["negatives"] = neg["negatives"].astype(np.float32)
            sample["violations"] = neg["violations"].astype(np.float32)
            sample["negative_kind"] = neg["kind"]
        if key is not None:
            self.cache.save(key, sample["raster"], labels, tuple(info["channel_names"]),
                            {k: v for k, v in sample.items() if k not in ("raster", "index")})
        if self.targets is not None:
            sample.update(self.targets(labels, obs, info))
        return sample

    def _cache_key(self, li: int, step: int, i: int) -> str | None:
        if self.cache is None:
            return None
        from pad_sim.train import losses

        return self.cache.key(
            self.paths[li], step, seed=self.seed, index=i,
            num_negatives=self.num_negatives if self.with_negatives else 0,
            loss_config=self.loss_config or losses.LossConfig(),
            label_file=sidecar_path(self.paths[li]) if li in self.labels else None)


def sample_negatives(info: dict[str, Any], n: int, seed: tuple[int, int]) -> np.ndarray:
    """``n`` sampled trajectories ``(n, T, 3)`` at the frame's ego speed and curvature (the
    planner's own sampler families, drawn with a generator seeded by ``seed``)."""
    from pad_sim import sampler

    rng = np.random.default_rng(seed)
    cfg = sampler.SamplerConfig(num_samples=max(int(n), sampler.NUM_ANCHORS + 1))
    trajs = sampler.TrajectorySampler(cfg, rng).sample(*sampler.ego_motion(info))
    return np.asarray(trajs[:n])


def frame_negatives(info: dict[str, Any], labels: dict[str, Any], n: int, seed: tuple[int, int],
                    loss_config: Any = None) -> dict[str, np.ndarray]:
    """A frame's ``n`` negatives with hard negatives (``pad_sim.train.losses.choose_negatives``):
    ``{"negatives": (n, T, 3), "violations": (n, T) float64, "kind": (n,) int8 NegativeKind}``.

    The pool is ``negative_pool_factor * n`` candidates of :func:`sample_negatives` (same
    ``seed``); its violation flags are computed once and the chosen rows kept. Deterministic
    for a seed. With ``negative_pool_factor=1`` and both shares 0 the result is
    :func:`sample_negatives` and :func:`negative_violations` of the frame (no selection).
    """
    from pad_sim.train import losses

    cfg = loss_config or losses.LossConfig()
    pool_n = cfg.negative_pool_factor * int(n)
    pool = sample_negatives(info, pool_n, seed)
    flags, near = losses.flags_and_distances(pool, labels, cfg)
    # a stream of its own, (seed, i, 3), so the pool is exactly sample_negatives(seed)'s
    rng = np.random.default_rng((*seed, 3))
    idx, kind = losses.choose_negatives(flags, near, int(n), cfg, rng)
    v = losses.weighted_violations(flags, cfg)
    return {"negatives": pool[idx], "violations": v[idx], "kind": kind}


def negative_violations(negatives: np.ndarray, labels: dict[str, Any], loss_config: Any = None
                        ) -> np.ndarray:
    """Per-step traffic-rule violation ``v`` of each negative, ``(N, T)``
    (``pad_sim.train.losses.violations`` with the loss config's weights)."""
    from pad_sim.train import losses

    return np.asarray(losses.violations(negatives, labels, loss_config), dtype=np.float64)


def without_actors(log: EpisodeLog) -> EpisodeLog:
    """``log`` with every other vehicle deleted (only the ego valid): what
    ``python -m pad_sim.diagnostics.cost`` observes for the with-vs-without-actors rise (LiDAR,
    history and labels all lose them)."""
    import dataclasses

    valid = log.valid.copy()
    valid[:, 1:] = False
    return dataclasses.replace(log, valid=valid)


@dataclass(frozen=True)
class DiagnosticFrames:
    """A fixed set of K validation frames for the cost-volume diagnostics
    (:mod:`pad_sim.cost_diagnostics`; :func:`diagnostic_frames`)."""

    frames: tuple[tuple[str, int], ...]
    """(log path, simulation step) of each frame."""
    raster: np.ndarray
    """``(K, C, H, W)`` float32, the observation as the dataset makes it."""
    raster_without_actors: np.ndarray
    """``(K, C, H, W)`` float32, the same frame observed with every other vehicle deleted
    (:func:`without_actors`)."""
    ego_state: np.ndarray
    """``(K, 2)`` float32 (speed [m/s], curvature [1/m]), the planning header's input."""
    actors: np.ndarray
    """``(K, T, H, W)`` bool, pixels inside the actors' future boxes (where known) at each step
    (:func:`pad_sim.cost_diagnostics.box_cells`)."""
    seen: np.ndarray
    """``(K, T, H, W)`` bool, as ``actors`` for the actors with a LiDAR return in the input
    (``labels["actor_lidar_points"] > 0``)."""
    unseen: np.ndarray
    """``(K, T, H, W)`` bool, as ``actors`` for the others."""
    road: np.ndarray
    """``(K, H, W)`` bool, the raster's ``drivable`` channel > 0.5."""

    def __len__(self) -> int:
        return len(self.frames)


def diagnostic_frames(ds: FrameDataset, k: int) -> DiagnosticFrames | None:
    """``k`` frames of ``ds`` spread evenly over it (the first, the last and between; all of
    them when it has fewer), observed with and without the other vehicles. None when ``k`` is 0
    or ``ds`` is empty."""
    from pad_sim import cost_diagnostics as cd
    from pad_sim.envs import frames
    from pad_sim.sampler import ego_motion

    if k <= 0 or len(ds) == 0:
        return None
    picks = np.unique(np.linspace(0, len(ds) - 1, min(k, len(ds))).round().astype(int))
    rows: dict[str, list[Any]] = {"raster": [], "empty": [], "ego": [], "actors": [], "seen": [],
                                  "unseen": [], "road": []}
    where = []
    for i in picks:
        path, step = ds.frame(int(i))
        log = load_log(path)
        cfg = env_config_of(log)
        obs, info = frames.observe(log, step, cfg, frames.FrameCache())
        obs0, _ = frames.observe(without_actors(log), step, cfg, frames.FrameCache())
        labels = info["labels"]
        boxes = np.asarray(labels["actor_future_boxes"], np.float64).reshape(-1, PLAN_STEPS, 5)
        ok = np.asarray(labels["actor_future_valid"], bool).reshape(boxes.shape[:2])
        boxes = np.where(ok[..., None], boxes, np.nan)
        names = list(info.get("channel_names") or frames.channel_names(cfg))
        rows["raster"].append(np.asarray(obs, np.float32))
        rows["empty"].append(np.asarray(obs0, np.float32))
        rows["ego"].append(np.array(ego_motion(info), np.float32))
        seen = np.asarray(labels["actor_lidar_points"]) > 0
        rows["seen"].append(cd.box_cells(boxes[seen], cfg.grid))
        rows["unseen"].append(cd.box_cells(boxes[~seen], cfg.grid))
        rows["actors"].append(rows["seen"][-1] | rows["unseen"][-1])  # box_cells is a union
        rows["road"].append(np.asarray(obs[names.index("drivable")]) > 0.5)
        where.append((str(path), int(step)))
    return DiagnosticFrames(
        frames=tuple(where), raster=np.stack(rows["raster"]),
        raster_without_actors=np.stack(rows["empty"]), ego_state=np.stack(rows["ego"]),
        actors=np.stack(rows["actors"]), seen=np.stack(rows["seen"]),
        unseen=np.stack(rows["unseen"]), road=np.stack(rows["road"]))


def collate(samples: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
    """Stack samples into a batch: every key becomes a tensor with a leading batch axis."""
    if not samples:
        raise ValueError("collate: empty batch")
    keys = samples[0].keys()
    batch: dict[str, torch.Tensor] = {}
    for k in keys:
        vals = [s[k] for s in samples]
        if isinstance(vals[0], torch.Tensor):
            batch[k] = torch.stack(vals)
        else:
            batch[k] = torch.from_numpy(np.stack([np.asarray(v) for v in vals]))
    return batch
