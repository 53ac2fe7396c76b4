"""Checkpoints: atomic round trip, weights_only loading, clear errors for bad files."""

from __future__ import annotations

import argparse

import pytest
import torch

from pad_sim.train.checkpoint import (
    CheckpointError,
    load_checkpoint,
    restore_model,
    save_checkpoint,
)


def _save(path, model, **kw):
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.ones(2, 3)).sum().backward()
    opt.step()
    args = dict(agent="dense", step=7, model_state=model.state_dict(),
                model_config={"width": 3}, train_config={"lr": 1e-3},
                optimizer_state=opt.state_dict(),
                rng={"data": torch.Generator().manual_seed(3).get_state()},
                metrics={"val_loss": 0.5})
    args.update(kw)
    return save_checkpoint(path, **args)


def test_round_trip_is_exact_and_atomic(tmp_path):
    model = torch.nn.Linear(3, 2)
    path = _save(tmp_path / "run" / "last.pt", model)
    assert path.exists() and not (path.parent / "last.pt.tmp").exists()
    ckpt = load_checkpoint(path, agent="dense", model_config={"width": 3})
    assert ckpt["step"] == 7 and ckpt["metrics"] == {"val_loss": 0.5}
    other = torch.nn.Linear(3, 2)
    restore_model(other, ckpt["model"], path)
    for a, b in zip(model.parameters(), other.parameters(), strict=True):
        assert torch.equal(a, b)
    gen = torch.Generator()
    gen.set_state(ckpt["rng"]["data"])
    assert torch.equal(torch.rand(4, generator=gen),
                       torch.rand(4, generator=torch.Generator().manual_seed(3)))
    # the optimizer state restores too
    opt = torch.optim.Adam(other.parameters(), lr=1e-3)
    opt.load_state_dict(ckpt["optimizer"])
    assert opt.state_dict()["state"][0]["step"] == 1


def test_truncated_checkpoint_fails_clearly(tmp_path):
    path = _save(tmp_path / "last.pt", torch.nn.Linear(3, 2))
    raw = path.read_bytes()
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match=r"truncated\.pt: corrupt or truncated"):
        load_checkpoint(bad)


@pytest.mark.parametrize("content, message", [
    (b"", "empty checkpoint"),
    (b"not a zip at all", "corrupt or truncated"),
])
def test_garbage_files_fail_clearly(tmp_path, content, message):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(content)
    with pytest.raises(CheckpointError, match=message) as e:
        load_checkpoint(bad)
    assert "bad.pt" in str(e.value)


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "nope.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a pad-sim training checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_objects_refused_by_weights_only(tmp_path):
    torch.save({"format": "pad-sim-checkpoint", "obj": argparse.Namespace(x=1)},
               tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="weights_only"):
        load_checkpoint(tmp_path / "evil.pt")


def test_mismatches_are_named(tmp_path):
    path = _save(tmp_path / "last.pt", torch.nn.Linear(3, 2))
    with pytest.raises(CheckpointError, match="for agent 'dense', not 'sa-nmp'"):
        load_checkpoint(path, agent="sa-nmp")
    with pytest.raises(CheckpointError, match=r"model config mismatch.*width.*\(3, 4\)"):
        load_checkpoint(path, model_config={"width": 4})
    ckpt = load_checkpoint(path)
    with pytest.raises(CheckpointError, match=r"last\.pt: parameter shapes"):
        restore_model(torch.nn.Linear(3, 5), ckpt["model"], path)
    with pytest.raises(CheckpointError, match="missing"):
        restore_model(torch.nn.Sequential(torch.nn.Linear(3, 2)), ckpt["model"], path)
    # non-strict (fine-tuning) loads what matches and reports the rest
    bigger = torch.nn.Module()
    bigger.weight = torch.nn.Parameter(torch.zeros(2, 3))
    bigger.bias = torch.nn.Parameter(torch.zeros(2))
    bigger.extra = torch.nn.Parameter(torch.zeros(1))
    assert restore_model(bigger, ckpt["model"], path, strict=False) == ["extra"]
    assert torch.equal(bigger.weight, ckpt["model"]["weight"])
