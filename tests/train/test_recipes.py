"""The recipe runner (pad_sim.train.recipes): a failing stage stops the chain by name, done stages
are skipped on resume, parallel lanes stop together, and the shipped recipe is today's chain."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from pad_sim.agents.registry import SHIPPED_LEARNED
from pad_sim.config import REPO_ROOT
from pad_sim.train.recipes import RecipeError, StageFailed, load_recipe, main, run

V3 = REPO_ROOT / "pad_sim" / "train" / "recipes_v3.toml"
"""The frozen chain of the v3 cards, with the ablations measured on them."""
V4 = REPO_ROOT / "pad_sim" / "train" / "recipes_v4.toml"
"""The frozen chain of the v4 cards, with the ablations measured on them."""
V5 = REPO_ROOT / "pad_sim" / "train" / "recipes_v5.toml"
"""The measured v5 chain (the occupancy header), whose cards the dev rule did not keep."""
V6 = REPO_ROOT / "pad_sim" / "train" / "recipes_v6.toml"
"""The frozen chain of the v6 cards (the occupancy header alone over each v4 card)."""

PY = "python"


def _touch(path: str, also: str = "") -> list[str]:
    """A stage command that appends a line to ``also`` (a run counter) and writes ``path``."""
    code = (f"import pathlib; p = pathlib.Path({also!r}); "
            "p.open('a').write('x') if p.name else None; "
            f"pathlib.Path({path!r}).write_text('ok')")
    return [PY, "-c", code]


def _recipe(tmp_path: Path, stages: list[dict]) -> Path:
    lines = ['[vars]\nruns = "runs"\n']
    for st in stages:
        lines.append("[[stage]]")
        for k, v in st.items():
            lines.append(f"{k} = {_toml(v)}")
        lines.append("")
    path = tmp_path / "recipe.toml"
    path.write_text("\n".join(lines))
    return path


def _toml(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def test_a_failing_stage_stops_the_chain_with_its_name_and_status(tmp_path):
    """b fails with status 3: c (after b) never starts, the slow parallel lane is stopped, and
    the error names b and 3."""
    path = _recipe(tmp_path, [
        {"name": "a", "group": "record", "command": _touch(str(tmp_path / "a.txt")),
         "output": str(tmp_path / "a.txt")},
        {"name": "slow", "group": "record", "command": [PY, "-c", "import time; time.sleep(60)"],
         "output": str(tmp_path / "slow.txt")},
        {"name": "b", "group": "record", "command": [PY, "-c", "import sys; sys.exit(3)"],
         "output": str(tmp_path / "b.txt"), "depends_on": ["a"]},
        {"name": "c", "group": "record", "command": _touch(str(tmp_path / "c.txt")),
         "output": str(tmp_path / "c.txt"), "depends_on": ["b"]},
    ])
    recipe = load_recipe(path, root=tmp_path)
    t0 = time.monotonic()
    with pytest.raises(StageFailed, match=r"stage 'b' failed with exit status 3") as err:
        run(recipe, "record", jobs=2, echo=lambda *_: None)
    assert err.value.stage == "b" and err.value.status == 3
    assert time.monotonic() - t0 < 30  # the sleeping lane was stopped, not waited for
    assert (tmp_path / "a.txt").exists() and not (tmp_path / "c.txt").exists()
    timing = (tmp_path / "runs" / "timing.txt").read_text()
    assert "FAILED b status 3" in timing and "END c" not in timing
    # the CLI says the same and exits 1 (not 0, as `cmd &` + `wait` did)
    assert main(["record", "--recipe", str(path)]) == 1


def test_resume_skips_done_stages_and_reruns_what_is_stale(tmp_path):
    flag = tmp_path / "fail-once"
    flag.write_text("")
    count_a, count_b = tmp_path / "count_a", tmp_path / "count_b"
    b_code = (f"import pathlib, sys; c = pathlib.Path({str(count_b)!r}); c.open('a').write('x'); "
              f"f = pathlib.Path({str(flag)!r}); "
              "sys.exit(f.unlink() or 4) if f.exists() else "
              f"pathlib.Path({str(tmp_path / 'b.txt')!r}).write_text('ok')")
    path = _recipe(tmp_path, [
        {"name": "a", "group": "g", "command": _touch(str(tmp_path / "a.txt"), str(count_a)),
         "output": str(tmp_path / "a.txt")},
        {"name": "b", "group": "g", "command": [PY, "-c", b_code],
         "output": str(tmp_path / "b.txt"), "depends_on": ["a"]},
    ])
    recipe = load_recipe(path, root=tmp_path)
    with pytest.raises(StageFailed, match="'b'.*status 4"):
        run(recipe, "g", echo=lambda *_: None)
    assert run(recipe, "g", echo=lambda *_: None) == ["b"]  # resumes: a is done, not rerun
    assert count_a.read_text() == "x" and count_b.read_text() == "xx"
    assert run(recipe, "g", echo=lambda *_: None) == []  # everything done
    time.sleep(0.02)
    (tmp_path / "a.txt").write_text("newer")  # an input newer than b's output: b is stale
    os.utime(tmp_path / "a.txt", (time.time() + 5, time.time() + 5))
    assert run(recipe, "g", echo=lambda *_: None) == ["b"]
    # a is stale (its input changed): it runs again, and so does b after it, though b's output
    # is newer than a's old output when the run starts
    src = tmp_path / "src.txt"
    stages = [{"name": "a", "group": "g", "command": _touch(str(tmp_path / "a.txt"),
                                                            str(count_a)),
               "output": str(tmp_path / "a.txt"), "inputs": [str(src)]},
              {"name": "b", "group": "g", "command": [PY, "-c", b_code],
               "output": str(tmp_path / "b.txt"), "depends_on": ["a"]}]
    recipe = load_recipe(_recipe(tmp_path, stages), root=tmp_path)
    src.write_text("changed")
    os.utime(src, (time.time() + 10, time.time() + 10))
    os.utime(tmp_path / "b.txt", (time.time() + 8, time.time() + 8))
    assert run(recipe, "g", echo=lambda *_: None) == ["a", "b"]


def test_an_interrupted_training_run_is_moved_aside_and_rerun(tmp_path):
    run_dir = tmp_path / "runs" / "x"
    run_dir.mkdir(parents=True)
    (run_dir / "last.pt").write_text("partial")  # what an interruption leaves: no summary
    code = f"import pathlib; pathlib.Path({str(run_dir / 'summary.json')!r}).write_text('{{}}')"
    path = _recipe(tmp_path, [{"name": "x", "group": "train",
                               "command": [PY, "-m", "pad_sim.train", "-c", code],
                               "output": str(run_dir / "summary.json")}])
    recipe = load_recipe(path, root=tmp_path)
    st = recipe.stages["x"]
    assert st.is_training and st.log == str(run_dir / "train.log")
    moved = []
    # run the stage's own command (not the trainer): swap the argv for the test
    recipe.stages["x"] = type(st)(**{**st.__dict__, "command": (PY, "-c", code)})
    from pad_sim.train import recipes

    recipes._move_aside_interrupted(recipe, st, moved.append)
    assert (tmp_path / "runs" / "x.interrupted-1" / "last.pt").read_text() == "partial"
    assert run(recipe, "train", echo=lambda *_: None) == ["x"] and recipe.is_done(st)


def test_an_interrupted_training_run_with_a_checkpoint_resumes_from_it(tmp_path, tiny_logs):
    """A run killed after a checkpoint continues from it (``--resume``) instead of starting over:
    the folder stays, the log and train.jsonl go on, the steps before the checkpoint are not
    trained again, and timing.txt says so."""
    import json

    from train_fixtures import TINY_LOSS, TINY_MODEL

    run_dir = tmp_path / "runs" / "x"
    flags = [f for kv in TINY_MODEL for f in ("--model", kv)] + [
        f for kv in TINY_LOSS for f in ("--loss", kv)]
    cmd = [PY, "-m", "pad_sim.train", "--agent", "dense", "--logs", str(tiny_logs),
           "--out", str(run_dir), "--batch-size", "2", "--workers", "0", "--val-batches", "1",
           "--log-every", "1", "--checkpoint-every", "1", "--diag-frames", "0", "--no-progress",
           *flags]
    first = subprocess.run([sys.executable, *cmd[1:], "--steps", "2"], capture_output=True,
                           text=True, cwd=REPO_ROOT, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    (run_dir / "summary.json").unlink()  # killed after its step-2 checkpoint
    path = _recipe(tmp_path, [{"name": "x", "group": "train", "command": [*cmd, "--steps", "3"],
                               "output": str(run_dir / "summary.json")}])
    recipe = load_recipe(path, root=tmp_path)
    said = []
    assert run(recipe, "train", echo=said.append) == ["x"] and recipe.is_done(recipe.stages["x"])
    assert any("resuming the interrupted run from its step-2 checkpoint" in s for s in said)
    assert not list(tmp_path.glob("runs/x.interrupted-*"))
    steps = [json.loads(line).get("step") for line in
             (run_dir / "train.jsonl").read_text().splitlines()]
    assert steps.count(3) >= 1 and steps.count(1) == 1  # step 1 was trained once
    assert "RESUME x from step 2" in (tmp_path / "runs" / "timing.txt").read_text()
    # an input rewritten after the checkpoint (re-trained upstream): start over, not resume
    from pad_sim.train import recipes

    (run_dir / "summary.json").unlink()
    init = tmp_path / "init.txt"
    st = type(recipe.stages["x"])(**{**recipe.stages["x"].__dict__, "inputs": (str(init),)})
    init.write_text("new")
    os.utime(init, (time.time() + 5, time.time() + 5))
    assert recipes._resumable_step(recipe, st, recipe.resolve(st)) is None
    assert recipes._resumable_step(recipe, recipe.stages["x"], recipe.resolve(st)) == 3
    # a dependency's output rewritten after the checkpoint (the proximity radius recomputed):
    # start over too
    dep = type(st)(**{**st.__dict__, "name": "dep", "output": str(init), "inputs": (),
                      "depends_on": ()})
    recipe.stages["dep"] = dep
    st = type(st)(**{**recipe.stages["x"].__dict__, "depends_on": ("dep",)})
    assert recipes._resumable_step(recipe, st, recipe.resolve(st)) is None
    # a finished run that runs again is stale: never resumed, moved aside as stale
    (run_dir / "summary.json").write_text("{}")
    assert recipes._resumable_step(recipe, recipe.stages["x"], recipe.resolve(st)) is None
    said = []
    recipes._move_aside_interrupted(recipe, recipe.stages["x"], said.append)
    assert (tmp_path / "runs" / "x.stale-1" / "summary.json").exists() and not run_dir.exists()
    assert "stale finished run" in said[0]


def test_named_targets_need_their_group_and_unknown_names_are_refused(tmp_path):
    recipe = load_recipe()
    with pytest.raises(RecipeError, match=r"record-highway.*not done.*recipes record"):
        load_recipe(overrides={"logs": str(tmp_path / "none"),
                               "runs": str(tmp_path / "runs")}).select("train", ["sa-nmp"])
    with pytest.raises(RecipeError, match="unknown train target 'sa-nmpp'"):
        recipe.select("train", ["sa-nmpp"])
    bad = _recipe(tmp_path, [{"name": "a", "group": "g", "command": ["x"], "output": "o",
                              "depends_on": ["b"]}])
    with pytest.raises(RecipeError, match="unknown stage 'b'"):
        load_recipe(bad)


def test_no_shipped_agent_needs_an_ablation_stage():
    """The `ablation` group (the measured runs the chain did not keep) is outside every export's
    dependencies, so `train` and `export` never run it; v3 sa-nmp is the detached run."""
    recipe = load_recipe(V3)
    ablation = {n for n, st in recipe.stages.items() if st.group == "ablation"}
    assert {"sa-nmp-l40", "sa-nmp-l20", "sa-nmp-l10", "sa-nmp-detach-l20"} <= ablation
    for agent, export in recipe.targets["export"].items():
        seen, todo = set(), [export]
        while todo:
            name = todo.pop()
            if name not in seen:
                seen.add(name)
                todo.extend(recipe.stages[name].depends_on)
        assert not seen & ablation, (agent, sorted(seen & ablation))
    assert recipe.targets["train"]["sa-nmp"] == "sa-nmp-detach"
    assert "detach_reweight=true" in recipe.resolve(recipe.stages["sa-nmp-detach"])


def test_the_reruns_are_the_candidates_from_the_dense_card():
    """The ablation reruns of the two detached candidates are their stages' runs but for the
    folder, the --init (the shipped dense v3 card, dense-12k's weights) and the seed, and their
    chains begin with the chain that card records; the dense fine-tunes are dense-12k's stage
    from the same card."""
    recipe = load_recipe(V3)
    dense = tomllib.loads((REPO_ROOT / "agents" / "dense" / "v3.toml").read_text())
    for original, runs in (("sa-nmp-detach", ("sa-nmp-detach-rerun", "sa-nmp-detach-seed1")),
                           ("sa-nmp-detach-l20", ("sa-nmp-detach-l20-rerun",
                                                  "sa-nmp-detach-l20-seed1"))):
        base = recipe.resolve(recipe.stages[original])
        for name, seed in zip(runs, ([], ["--seed", "1"]), strict=True):
            stage = recipe.stages[name]
            assert stage.group == "ablation"
            cmd = recipe.resolve(stage)
            expect = list(base)
            expect[expect.index("--out") + 1] = f"runs/agents-v3/{name}"
            expect[expect.index("--init") + 1] = "agents/dense/v3.toml"
            assert cmd == expect + seed, name
            head, _, last = recipe.chain(name).rpartition(" && ")
            assert head == dense["training"]["train_command"] and last == " ".join(cmd)
    # the box-regression fine-tunes: dense-12k's stage from the card, 1,500 steps, one weight
    base = recipe.resolve(recipe.stages["dense-12k"])
    for name, extra in (("dense-ft-reg05", []), ("dense-ft-reg20", ["--loss", "lambda_reg=2.0"]),
                        ("dense-ft-ac03", ["--loss", "lambda_actor_cost=0.3"]),
                        ("dense-ft-ac10", ["--loss", "lambda_actor_cost=1.0"]),
                        ("dense-ft-ac10-off03", ["--loss", "lambda_actor_cost=1.0", "--loss",
                                                 "lambda_offroad_cost=0.3"]),
                        ("dense-ft-ac10-off10", ["--loss", "lambda_actor_cost=1.0", "--loss",
                                                 "lambda_offroad_cost=1.0"]),
                        ("dense-ft-ac10-off30", ["--loss", "lambda_actor_cost=1.0", "--loss",
                                                 "lambda_offroad_cost=3.0"]),
                        ("dense-ft-ac10-off100", ["--loss", "lambda_actor_cost=1.0", "--loss",
                                                  "lambda_offroad_cost=10.0"])):
        expect = list(base)
        expect[expect.index("--out") + 1] = f"runs/agents-v3/{name}"
        expect[expect.index("--init") + 1] = "agents/dense/v3.toml"
        expect[expect.index("--steps") + 1] = "1500"
        assert recipe.resolve(recipe.stages[name]) == expect + extra, name
        assert recipe.stages[name].group == "ablation"


def test_chain_puts_an_init_cards_recorded_chain_first(tmp_path):
    card = tmp_path / "card.toml"
    card.write_text('[training]\ntrain_command = "python -m pad_sim.train --out runs/a"\n')
    path = _recipe(tmp_path, [
        {"name": "b", "group": "train", "output": "runs/b/summary.json",
         "command": [PY, "-m", "pad_sim.train", "--out", "runs/b", "--init", str(card)]},
        {"name": "c", "group": "train", "output": "runs/c/summary.json", "depends_on": ["b"],
         "command": [PY, "-m", "pad_sim.train", "--out", "runs/c", "--init", "runs/b/last.pt"]},
        {"name": "d", "group": "train", "output": "runs/d/summary.json",
         "command": [PY, "-m", "pad_sim.train", "--out", "runs/d", "--init", "nowhere.toml"]}])
    recipe = load_recipe(path)
    assert recipe.chain("c") == (f"python -m pad_sim.train --out runs/a && "
                                 f"python -m pad_sim.train --out runs/b --init {card} && "
                                 "python -m pad_sim.train --out runs/c --init runs/b/last.pt")
    with pytest.raises(RecipeError, match="--init card .*nowhere.toml does not exist"):
        recipe.chain("d")
    card.write_text("[training]\n")
    with pytest.raises(RecipeError, match="records no \\[training\\] train_command"):
        recipe.chain("b")


def _overrides(cmd: list[str]) -> set[tuple[str, str]]:
    """The (flag, value) pairs of a training command that set the model, loss and noise."""
    return {(f, v) for f, v in zip(cmd, cmd[1:], strict=False)
            if f in ("--model", "--loss", "--attention-noise-end")}


def test_v4_fine_tunes_each_v3_agent_from_its_card_with_the_cost_terms():
    """Each v4 stage is its agent's last v3 stage (same model, loss and noise settings; the
    proximity radius as the v3 card has it) started from the v3 card, for 1,500 steps, plus the
    two hinge terms; its chain is the v3 card's chain followed by it."""
    v3, v4 = load_recipe(V3), load_recipe(V4)
    terms = {("--loss", "lambda_actor_cost=1.0"), ("--loss", "lambda_offroad_cost=3.0")}
    for agent in SHIPPED_LEARNED:
        card_path = REPO_ROOT / "agents" / agent / "v3.toml"
        card = tomllib.loads(card_path.read_text())
        reads = {"proximity-radius": repr(card["model"]["proximity_radius_m"])}
        old = v3.resolve(v3.stages[v3.targets["train"][agent]], reads=reads)
        stage = v4.stages[v4.targets["train"][agent]]
        new = v4.resolve(stage)
        assert new[new.index("--agent") + 1] == agent
        assert new[new.index("--init") + 1] == f"agents/{agent}/v3.toml"
        assert new[new.index("--steps") + 1] == "1500"
        assert _overrides(new) == _overrides(old) | terms, agent
        assert "--seg-checkpoint" not in new  # vehicle-mask: the card holds its segmentation net
        head, _, last = v4.chain(stage.name).rpartition(" && ")
        assert head == card["training"]["train_command"] and last == " ".join(new), agent


def test_v5_fine_tunes_each_v4_agent_from_its_card_with_the_occupancy_header():
    """Each v5 stage is its agent's v4 stage (same model, loss and noise settings) started from
    the v4 card, for 1,500 steps, plus the occupancy header and its term; its chain is the v4
    card's chain followed by it."""
    v4, v5 = load_recipe(V4), load_recipe(V5)
    occ = {("--model", "occupancy_head=true"), ("--loss", "lambda_occupancy=1.0"),
           ("--loss", "occupancy_pos_weight=10")}
    for agent in SHIPPED_LEARNED:
        card = tomllib.loads((REPO_ROOT / "agents" / agent / "v4.toml").read_text())
        old = v4.resolve(v4.stages[v4.targets["train"][agent]])
        stage = v5.stages[v5.targets["train"][agent]]
        new = v5.resolve(stage)
        assert new[new.index("--agent") + 1] == agent
        assert new[new.index("--init") + 1] == f"agents/{agent}/v4.toml"
        assert new[new.index("--steps") + 1] == "1500"
        assert _overrides(new) == _overrides(old) | occ, agent
        head, _, last = v5.chain(stage.name).rpartition(" && ")
        assert head == card["training"]["train_command"] and last == " ".join(new), agent


def test_v6_trains_only_the_occupancy_header_over_each_v4_card():
    """Each v6 stage is its agent's v5 stage with ``--train-only occupancy`` (everything but the
    header frozen at the v4 card's weights); its chain is the v4 card's chain followed by it."""
    v5, v6 = load_recipe(V5), load_recipe(V6)
    assert int(v6.vars["card_version"]) == 6
    for agent in SHIPPED_LEARNED:
        card = tomllib.loads((REPO_ROOT / "agents" / agent / "v4.toml").read_text())
        five = v5.resolve(v5.stages[v5.targets["train"][agent]])
        stage = v6.stages[v6.targets["train"][agent]]
        six = v6.resolve(stage)
        assert six[-2:] == ["--train-only", "occupancy"], agent
        out = six.index("--out")
        assert six[:out] + six[out + 2:-2] == five[:out] + five[out + 2:], agent
        head, _, last = v6.chain(stage.name).rpartition(" && ")
        assert head == card["training"]["train_command"] and last == " ".join(six), agent


def test_v7_widens_v6s_header_and_trains_it_twice_as_long_over_each_v4_card():
    """Each v7 stage is its agent's v6 stage with the wider header (``occupancy_context=4``,
    ``occupancy_width=64``) and 3,000 steps instead of 1,500, still ``--train-only occupancy``
    over the v4 card; its chain is the v4 card's chain followed by it."""
    v6, v7 = load_recipe(V6), load_recipe()
    assert int(v7.vars["card_version"]) == 7
    wide = ["--model", "occupancy_context=4", "--model", "occupancy_width=64"]
    for agent in SHIPPED_LEARNED:
        card = tomllib.loads((REPO_ROOT / "agents" / agent / "v4.toml").read_text())
        six = v6.resolve(v6.stages[v6.targets["train"][agent]])
        stage = v7.stages[v7.targets["train"][agent]]
        seven = v7.resolve(stage)
        assert seven[-2 - len(wide):] == [*wide, "--train-only", "occupancy"], agent
        assert seven[seven.index("--init") + 1] == f"agents/{agent}/v4.toml", agent
        assert seven[seven.index("--steps") + 1] == "3000", agent
        out, steps = seven.index("--out"), seven.index("--steps")
        base = seven[:out] + seven[out + 2:steps] + seven[steps + 2:-2 - len(wide)]
        out6, steps6 = six.index("--out"), six.index("--steps")
        assert base == six[:out6] + six[out6 + 2:steps6] + six[steps6 + 2:-2], agent
        head, _, last = v7.chain(stage.name).rpartition(" && ")
        assert head == card["training"]["train_command"] and last == " ".join(seven), agent


RECIPES = [Path("pad_sim/train/recipes.toml"), Path("pad_sim/train/recipes_v6.toml"),
           Path("pad_sim/train/recipes_v4.toml"), Path("pad_sim/train/recipes_v3.toml"),
           Path("pad_sim/train/recipes_v2.toml")]


@pytest.mark.parametrize("recipe_path", RECIPES, ids=lambda p: p.name)
def test_each_recipe_is_the_chain_of_the_cards_it_made(recipe_path):
    """Each card ``agents/<name>/v<card_version>.toml`` of a recipe: its train_command is the
    recipe's chain up to the stage its export reads, its data command and seeds are the recipe's,
    and its proximity radius is the helper's. Every current card is one of them."""
    from pad_sim.train.recipes import proximity_radius_m

    recipe = load_recipe(REPO_ROOT / recipe_path)
    version = int(recipe.vars["card_version"])
    radius = {2: "8.6"}  # sa-nmp-l40's validation sparsity -> the shipped proximity radius
    cards = 0
    for name in SHIPPED_LEARNED:
        path = REPO_ROOT / "agents" / name / f"v{version}.toml"
        if not path.exists():
            continue
        cards += 1
        card = tomllib.loads(path.read_text())["training"]
        reads = {"proximity-radius": radius.get(version, "")}
        if name == "proximity-mask" and version not in radius:
            model = tomllib.loads(path.read_text())["model"]
            reads["proximity-radius"] = repr(model["proximity_radius_m"])
        export = recipe.stages[recipe.targets["export"][name]]
        checkpoint = export.command[export.command.index("--checkpoint") + 1]
        last = Path(checkpoint).parent.name
        assert recipe.chain(last, reads=reads) == card["train_command"], name
        cmd = recipe.resolve(export, reads=reads)
        assert cmd[cmd.index("--data-command") + 1] == card["data_command"]
        assert cmd[cmd.index("--data-seeds") + 1] == card["data_seeds"]
        train = recipe.resolve(recipe.stages[last], reads=reads)
        if "--init" in train:  # the checkpoint the last stage started from
            assert card["init"] == train[train.index("--init") + 1], name
        else:  # trained from scratch (v3 nmp)
            assert "init" not in card, name
    assert cards or version == max(int(load_recipe(REPO_ROOT / p).vars["card_version"])
                                   for p in RECIPES), f"{recipe_path}: no card v{version}"
    assert proximity_radius_m(0.939) == 8.6  # sa-nmp-l40's 93.9% gave the shipped 8.6 m


def test_every_current_card_is_a_recipes_card():
    versions = {int(load_recipe(REPO_ROOT / p).vars["card_version"]) for p in RECIPES}
    for name in SHIPPED_LEARNED:
        current = tomllib.loads((REPO_ROOT / "agents" / f"{name}.toml").read_text())
        assert current["version"] in versions, (name, current["version"])


@pytest.mark.parametrize("recipe_path", RECIPES, ids=lambda p: p.name)
def test_training_seeds_are_disjoint_from_every_suite(recipe_path):
    """The expert logs a recipe records (its seed range, data, not a parsed shell command) cover
    its seed_start:seed_stop and never share a seed with a benchmark episode."""
    from pad_sim.bench.suite import load_suite, suite_names
    from pad_sim.envs.record import parse_seeds

    recipe = load_recipe(REPO_ROOT / recipe_path)
    train_seeds = set(range(int(recipe.vars["seed_start"]), int(recipe.vars["seed_stop"])))
    record = [s for s in recipe.stages.values() if s.group == "record"]
    assert record
    for family in ("highway", "merge", "roundabout", "intersection"):
        mine = [s for s in record if s.command[s.command.index("--scenario") + 1] == family]
        seeds = [x for s in mine for x in parse_seeds(s.command[s.command.index("--seeds") + 1])]
        assert sorted(seeds) == sorted(train_seeds), (family, len(seeds))  # each seed once
    for suite_name in suite_names():
        suite = load_suite(suite_name)
        bench = {s for spec in suite.scenarios for s in suite.seeds(spec)}
        assert not train_seeds & bench, (suite_name, sorted(train_seeds & bench)[:5])


def test_train_agents_script_is_a_thin_wrapper(tmp_path):
    script = REPO_ROOT / "scripts" / "train_agents.sh"
    env = dict(os.environ, RUNS=str(tmp_path / "runs"), LOGS=str(tmp_path / "logs"),
               PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")
    for args, says in ((["bogus"], "usage"), (["train", "sa-nmpp"], "unknown train target"),
                       (["export", "densee"], "unknown export target")):
        p = subprocess.run(["bash", str(script), *args], capture_output=True, text=True,
                           env=env, timeout=60)
        assert p.returncode == 2 and says in p.stderr, (args, p.returncode, p.stderr)
    p = subprocess.run(["bash", str(script), "list"], capture_output=True, text=True, env=env,
                       timeout=60)
    assert p.returncode == 0 and re.search(r"train\s+sa-nmp-ft\s+todo", p.stdout), p.stdout
    v3 = subprocess.run(["bash", str(script), "list"], capture_output=True, text=True, timeout=60,
                        env=dict(env, RECIPE=str(V3)))
    assert v3.returncode == 0 and re.search(r"train\s+sa-nmp-detach\s+todo", v3.stdout)
    assert re.search(r"ablation\s+sa-nmp-l40\s+todo", v3.stdout), v3.stdout
    v2 = subprocess.run(["bash", str(script), "list"], capture_output=True, text=True, timeout=60,
                        env=dict(env, RECIPE=str(REPO_ROOT / "pad_sim/train/recipes_v2.toml")))
    assert v2.returncode == 0 and re.search(r"train\s+ego-sa-nmp\s+todo", v2.stdout), v2.stdout
    assert "ego-sa-nmp" not in p.stdout  # RECIPE chose the v2 chain, and only there
    assert not (tmp_path / "runs" / "sa-nmpp").exists()
