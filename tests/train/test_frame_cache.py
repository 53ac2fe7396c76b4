"""The training-sample cache (pad_sim.train.frame_cache): lossless, keyed on what makes a
sample, and read back by a later dataset without rasterising again."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pad_sim.diagnostics import golden_frame
from pad_sim.train import losses
from pad_sim.train.dataset import FrameDataset, log_paths
from pad_sim.train.frame_cache import SampleCache, pack_raster, unpack_raster
from pad_sim.train.tasks import _DetTargets
from tests.agents.conftest import tiny_config


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        np.testing.assert_array_equal(x, y, err_msg=k)


def test_the_raster_packs_losslessly():
    obs, _ = golden_frame.frame()  # 35 binary channels and ego_history's 11 levels
    packed = pack_raster(np.asarray(obs, np.float32))
    assert int(packed["binary"].sum()) == obs.shape[0] - 1
    back = unpack_raster(packed)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, obs)
    # a channel of more than 256 values goes through uint16 indices, still exact
    rng = np.random.default_rng(0)
    odd = np.concatenate([obs[:2], rng.random((1, *obs.shape[1:]), dtype=np.float32)])
    assert pack_raster(odd)["index2"].dtype == np.uint16
    np.testing.assert_array_equal(unpack_raster(pack_raster(odd)), odd)
    with pytest.raises(ValueError, match="float32"):
        pack_raster(obs.astype(np.float64))


def test_a_cached_sample_is_the_sample(tiny_logs, tmp_path, monkeypatch):
    logs = log_paths(tiny_logs)
    cfg = losses.LossConfig(num_negatives=16)
    targets = _DetTargets(tiny_config(), True)
    kw = dict(num_negatives=16, seed=3, targets=targets, loss_config=cfg)
    plain = FrameDataset(logs, **kw)
    first = FrameDataset(logs, cache=tmp_path / "cache", **kw)
    picks = [0, len(plain) // 2, len(plain) - 1]
    made = [first[i] for i in picks]  # misses: made and written
    for i, sample in zip(picks, made, strict=True):
        _same(sample, plain[i])
    assert len(list((tmp_path / "cache").rglob("*.npz"))) == len(picks)
    # a later run reads them without rasterising (observe would raise)
    from pad_sim.envs import frames

    monkeypatch.setattr(frames, "observe", lambda *a, **k: pytest.fail("rasterised a hit"))
    again = FrameDataset(logs, cache=tmp_path / "cache", **kw)
    for i, sample in zip(picks, made, strict=True):
        _same(again[i], sample)


def test_the_key_follows_what_makes_the_sample(tiny_logs, tmp_path):
    cache = SampleCache(tmp_path)
    log = log_paths(tiny_logs)[0]
    cfg = losses.LossConfig()
    base = cache.key(log, 5, seed=0, index=2, num_negatives=16, loss_config=cfg)
    assert cache.key(log, 5, seed=0, index=2, num_negatives=16, loss_config=cfg) == base
    # a loss weight that does not choose negatives shares the sample; one that does, not
    other = dataclasses.replace(cfg, lambda_attention=cfg.lambda_attention + 1)
    assert cache.key(log, 5, seed=0, index=2, num_negatives=16, loss_config=other) == base
    harder = dataclasses.replace(cfg, violation_collision=cfg.violation_collision + 1)
    changed = [cache.key(log, 5, seed=0, index=2, num_negatives=16, loss_config=harder),
               cache.key(log, 6, seed=0, index=2, num_negatives=16, loss_config=cfg),
               cache.key(log, 5, seed=1, index=2, num_negatives=16, loss_config=cfg),
               cache.key(log, 5, seed=0, index=3, num_negatives=16, loss_config=cfg),
               cache.key(log, 5, seed=0, index=2, num_negatives=32, loss_config=cfg),
               cache.key(log_paths(tiny_logs)[1], 5, seed=0, index=2, num_negatives=16,
                         loss_config=cfg)]
    assert len({base, *changed}) == 1 + len(changed)


def test_a_corrupt_cache_file_is_made_again(tiny_logs, tmp_path):
    logs = log_paths(tiny_logs)
    kw = dict(num_negatives=8, seed=0, loss_config=losses.LossConfig(num_negatives=8))
    ds = FrameDataset(logs, cache=tmp_path, **kw)
    sample = ds[1]
    (path,) = tmp_path.rglob("*.npz")
    path.write_bytes(b"not a zip file")
    _same(FrameDataset(logs, cache=tmp_path, **kw)[1], sample)
    assert path.stat().st_size > 1000  # rewritten


def test_training_with_the_cache_is_training_without_it(tiny_logs, tmp_path):
    """Three 2-step runs, one without a cache, one that fills it, one that reads it: the same
    losses to the last bit, so the cache changes a run's time and nothing else."""
    from train_fixtures import TINY_LOSS, TINY_MODEL

    from pad_sim.train.loop import TrainArgs, train

    def run(name: str, cache: str | None) -> list[dict]:
        out = tmp_path / name
        train(TrainArgs(agent="dense", logs=str(tiny_logs), out=str(out), steps=2,
                        batch_size=2, workers=0, val_batches=1, log_every=1, progress=False,
                        model=TINY_MODEL, loss=TINY_LOSS, checkpoint_every=1, bf16="off",
                        frame_cache=cache))
        rows = [json.loads(line) for line in (out / "train.jsonl").read_text().splitlines()]
        return [{k: v for k, v in r.items() if "sec" not in k and "time" not in k}
                for r in rows]

    plain = run("plain", None)
    assert run("fill", str(tmp_path / "c")) == plain
    assert list((tmp_path / "c").rglob("*.npz"))
    assert run("read", str(tmp_path / "c")) == plain


def test_fill_makes_every_sample_a_run_reads(tiny_logs, tmp_path):
    """python -m pad_sim.train.frame_cache makes every training and validation sample of the
    run its flags describe (two loader processes); that run then makes none of its own."""
    import subprocess
    import sys

    from train_fixtures import TINY_LOSS, TINY_MODEL

    from pad_sim.train.loop import TrainArgs, train

    cache, summary = tmp_path / "cache", tmp_path / "fill.json"
    flags = ["--agent", "dense", "--logs", str(tiny_logs), "--out", str(tmp_path / "fill"),
             "--steps", "2", "--batch-size", "2", "--val-batches", "1", "--seed", "4",
             "--frame-cache", str(cache), *sum((["--model", m] for m in TINY_MODEL), []),
             *sum((["--loss", m] for m in TINY_LOSS), [])]
    p = subprocess.run([sys.executable, "-m", "pad_sim.train.frame_cache", "--summary",
                        str(summary), "--fill-workers", "2", *flags],
                       capture_output=True, text=True, timeout=300, check=False)
    assert p.returncode == 0, p.stderr[-2000:]
    filled = json.loads(summary.read_text())
    files = sorted(cache.rglob("*.npz"))
    assert filled["made"] == filled["frames"] == len(files) > 0
    train(TrainArgs(agent="dense", logs=str(tiny_logs), out=str(tmp_path / "run"), steps=2,
                    batch_size=2, val_batches=1, seed=4, progress=False, model=TINY_MODEL,
                    loss=TINY_LOSS, frame_cache=str(cache)))
    assert sorted(cache.rglob("*.npz")) == files  # every sample it drew was there
    bad = subprocess.run([sys.executable, "-m", "pad_sim.train.frame_cache", "--summary",
                          str(summary), "--agent", "dense", "--logs", str(tiny_logs), "--out",
                          str(tmp_path / "x")], capture_output=True, text=True, timeout=300,
                         check=False)
    assert bad.returncode == 2 and "no --frame-cache" in bad.stderr
