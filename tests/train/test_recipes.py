"""The recipe runner (pad_sim.train.recipes) and the shipped recipe: a failing stage stops the
chain by name, done stages are skipped on resume, an interrupted training run resumes from its
checkpoint, parallel lanes stop together; the shipped recipe expands to known stages, commands and
dependencies, and is the chain that the shipped (v7) cards record.

Tests that read git history (the v4 cards the recipe restores, the frozen v6 recipe) read it at
the commit hash ARCHIVE (never a tag) and skip when the checkout does not hold it."""

from __future__ import annotations

import hashlib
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
from pad_sim.train.recipes import (
    RecipeError,
    StageFailed,
    load_recipe,
    main,
    restore,
    run,
)

ARCHIVE = "79a8ef47e9d850dc668d453791edcf6a3a981da0"
"""The commit that holds every earlier recipe and card (recipes_v2..v6.toml, agents/<name>/v4.*)."""
AGENTS = ("dense", "sa-nmp", "nmp", "road-mask", "vehicle-mask", "proximity-mask")
RECORDS = [f"record-{family}-{part}" for part in "ab"
           for family in ("highway", "merge", "roundabout", "intersection")]

PY = "python"


def _touch(path: str, also: str = "") -> list[str]:
    """A stage command that appends a line to ``also`` (a run counter) and writes ``path``."""
    code = (f"import pathlib; p = pathlib.Path({also!r}); "
            "p.open('a').write('x') if p.name else None; "
            f"pathlib.Path({path!r}).write_text('ok')")
    return [PY, "-c", code]


def _recipe(tmp_path: Path, stages: list[dict]) -> Path:
    # an absolute runs folder: the CLI (main) runs a recipe from the checkout's root, and its
    # timing.txt must land in tmp_path, not in the checkout
    lines = [f'[vars]\nruns = {_toml(str(tmp_path / "runs"))}\n']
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
    # a variable name with a digit is a variable too: never left in the command as it is
    bad = _recipe(tmp_path, [{"name": "a", "group": "g", "command": ["x", "{round2}"],
                              "output": "o"}])
    with pytest.raises(RecipeError, match=r"unknown variable \{round2\}"):
        load_recipe(bad)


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




# --- the shipped recipe: known stages, commands and dependencies -------------------------------
HEADER_RUN = [
    "--steps", "3000", "--loss", "num_negatives=256", "--logs", "data/logs-v4",
    "--val-every-nth-seed", "20", "--batch-size", "4", "--workers", "0", "--threads", "1",
    "--checkpoint-every", "200", "--val-batches", "40", "--log-every", "50", "--no-progress",
    "--lr", "1e-3", "--loss", "lambda_plan=0.05",
    "--loss", "lambda_actor_cost=1.0", "--loss", "lambda_offroad_cost=3.0",
    "--model", "occupancy_head=true", "--loss", "lambda_occupancy=1.0",
    "--loss", "occupancy_pos_weight=10",
    "--model", "occupancy_context=4", "--model", "occupancy_width=64",
    "--train-only", "occupancy"]
"""The v7 header's run, after each agent's own flags (as the v7 cards record it)."""
OWN_FLAGS = {
    "sa-nmp": ["--model", "attention_init_logit=0.0", "--attention-noise-end", "0.0",
               "--loss", "lambda_attention=4.0", "--loss", "detach_reweight=true"],
    "vehicle-mask": ["--model", "vehicle_dilation_px=3"],
    "proximity-mask": ["--model", "proximity_radius_m=3.8"],
}
"""Each agent's v4 settings that its header run keeps."""


def test_the_shipped_recipe_expands_to_its_stages_commands_and_graph():
    """record (8 stages: 4 families x 2 seed ranges), train (restore the v4 cards, then one header
    run per agent over its card, after every record stage), export (one per agent, after its run),
    each with its exact command."""
    recipe = load_recipe()
    assert recipe.vars["archive"] == ARCHIVE and int(recipe.vars["card_version"]) == 7
    assert set(SHIPPED_LEARNED) == set(AGENTS)
    runs = [f"{a}-ft" for a in AGENTS]
    exports = [f"export-{a}" for a in AGENTS]
    assert recipe.groups == ["record", "train", "export"]
    assert list(recipe.stages) == [*RECORDS, "restore-v4", *runs, *exports]
    assert recipe.targets == {"train": dict(zip(AGENTS, runs, strict=True)),
                              "export": dict(zip(AGENTS, exports, strict=True))}
    rec = recipe.stages["record-intersection-b"]
    assert list(rec.command) == [
        "python", "-m", "pad_sim.envs.record", "--scenario", "intersection", "--seeds",
        "1290:1390", "--out", "data/logs-v4/b", "--set", "duration_s=20", "--perturb-share", "0.5",
        "--workers", "2", "--vary", "drivers.aggressive=0:0.6", "--vary",
        "drivers.defensive=0:0.6", "--vary", "vehicles_count=6:16", "--vary",
        "spawn_probability=0.15:0.5"]
    assert rec.output == "data/logs-v4/b/record_intersection.json" and not rec.depends_on
    paths = [f"agents/{a}/v4.{ext}" for a in AGENTS for ext in ("pt", "toml")]
    restore_stage = recipe.stages["restore-v4"]
    assert list(restore_stage.command) == [
        "python", "-m", "pad_sim.train.recipes", "restore", "--commit", ARCHIVE, "--out",
        "data/archive", *paths]
    assert restore_stage.output == f"data/archive/{paths[-1]}"  # the last one written
    for agent in AGENTS:
        st = recipe.stages[f"{agent}-ft"]
        card = f"data/archive/agents/{agent}/v4.toml"
        assert list(st.command) == [
            "python", "-m", "pad_sim.train", "--agent", agent, "--out",
            f"runs/agents-v7/{agent}-ft", "--init", card, *OWN_FLAGS.get(agent, []), *HEADER_RUN]
        assert st.is_training and st.log == f"runs/agents-v7/{agent}-ft/train.log"
        assert st.output == f"runs/agents-v7/{agent}-ft/summary.json"
        assert st.inputs == (card, card.replace(".toml", ".pt"))
        assert st.depends_on == ("restore-v4", *RECORDS)
        ex = recipe.stages[f"export-{agent}"]
        assert ex.command[:7] == ("python", "-m", "pad_sim.train.export", "--checkpoint",
                                  f"runs/agents-v7/{agent}-ft/last.pt", "--name", agent)
        assert ex.command[7:9] == ("--train-command", f"{{chain:{agent}-ft}}")
        assert ex.command[9:12] == ("--evaluate", "--evaluate-frames", "800")
        assert ex.command[-2] == "--description" and ex.command[-1]  # the registry's line
        assert not ex.is_training and ex.depends_on == (f"{agent}-ft",)
        assert ex.output == f"agents/{agent}/v7.pt"


def test_the_dry_run_says_what_would_run_and_runs_nothing(tmp_path, capsys):
    """Each group's dry run lists the stages to run in order with their commands; a group whose
    dependencies of another group are not done is refused by name; nothing is written."""
    sets = ["--set", f"logs={tmp_path}/logs", "--set", f"runs={tmp_path}/runs",
            "--set", f"archive_dir={tmp_path}/archive"]

    def dry(*args: str) -> tuple[int, list[str]]:
        rc = main([*args, "--dry-run", *sets])
        out = capsys.readouterr()
        return rc, (out.out + out.err).splitlines()

    rc, said = dry("record")
    assert rc == 0 and [line.split()[3].rstrip(":") for line in said] == RECORDS
    assert said[0].endswith(f"--scenario highway --seeds 1040:1290 --out {tmp_path}/logs/a --set "
                            "duration_s=20 --perturb-share 0.5 --workers 2 --vary "
                            "drivers.aggressive=0:0.6 --vary drivers.defensive=0:0.6 --vary "
                            "vehicles_count=20:45 --vary density=0.7:1.6")
    rc, said = dry("train")
    assert rc == 2 and "'record-highway-a' (record) is needed but not done" in said[-1]
    recipe = load_recipe(overrides=dict(a.split("=", 1) for a in sets[1::2]))
    for name in RECORDS:  # as if recorded
        out = recipe.path(recipe.stages[name].output)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("{}")
    rc, said = dry("train", "sa-nmp")
    assert rc == 0 and [line.split()[3].rstrip(":") for line in said] == [
        "restore-v4", "sa-nmp-ft"]  # the record stages are another group's: only checked
    assert said[-2].startswith("[recipes] would run restore-v4: python -m pad_sim.train.recipes "
                               f"restore --commit {ARCHIVE} --out {tmp_path}/archive")
    assert said[-1] == ("[recipes] would run sa-nmp-ft: " + " ".join(
        recipe.stages["sa-nmp-ft"].command))
    assert f"--init {tmp_path}/archive/agents/sa-nmp/v4.toml" in said[-1]
    rc, said = dry("train")
    assert rc == 0 and [line.split()[3].rstrip(":") for line in said] == [
        "restore-v4", *(f"{a}-ft" for a in AGENTS)]
    rc, said = dry("export", "nmp")
    assert rc == 2 and "'nmp-ft' (train) is needed but not done" in said[-1]
    for agent in AGENTS:  # as if trained
        folder = tmp_path / "runs" / f"{agent}-ft"
        folder.mkdir(parents=True)
        (folder / "last.pt").write_text("")
        (folder / "summary.json").write_text("{}")
    rc, said = dry("export")
    assert rc == 0 and [line.split()[3].rstrip(":") for line in said] == [
        f"export-{a}" for a in AGENTS]
    assert "--train-command {chain:dense-ft} --evaluate" in said[0]  # filled in when it runs
    rc, said = dry("bogus")
    assert rc == 2 and "unknown command 'bogus'" in said[-1]
    assert not (tmp_path / "archive").exists() and not (tmp_path / "runs" / "timing.txt").exists()


def test_every_shipped_card_is_the_recipes_version():
    version = int(load_recipe().vars["card_version"])
    for name in SHIPPED_LEARNED:
        current = tomllib.loads((REPO_ROOT / "agents" / f"{name}.toml").read_text())
        assert current["version"] == version, name


def test_training_seeds_are_disjoint_from_every_suite():
    """The expert logs the recipe records cover seed_start:seed_stop of each family once and never
    share a seed with a benchmark episode."""
    from pad_sim.bench.suite import load_suite, suite_names

    recipe = load_recipe()
    train_seeds = set(range(int(recipe.vars["seed_start"]), int(recipe.vars["seed_stop"])))
    assert (min(train_seeds), max(train_seeds)) == (1040, 1389)
    record = [s for s in recipe.stages.values() if s.group == "record"]
    for family in ("highway", "merge", "roundabout", "intersection"):
        mine = [s for s in record if s.command[s.command.index("--scenario") + 1] == family]
        seeds = [x for s in mine
                 for x in range(*map(int, s.command[s.command.index("--seeds") + 1].split(":")))]
        assert sorted(seeds) == sorted(train_seeds), (family, len(seeds))  # each seed once
    for suite_name in suite_names():
        suite = load_suite(suite_name)
        bench = {s for spec in suite.scenarios for s in suite.seeds(spec)}
        assert not train_seeds & bench, (suite_name, sorted(train_seeds & bench)[:5])


def test_restore_refuses_a_commit_the_checkout_does_not_hold(tmp_path):
    with pytest.raises(RecipeError, match=r"commit 0{40} is not in the git history"):
        restore("0" * 40, ["agents/dense.toml"], tmp_path / "out")
    with pytest.raises(RecipeError, match="is not in the git history"):
        restore(ARCHIVE, ["agents/dense.toml"], tmp_path / "out", root=tmp_path)  # no .git
    assert main(["restore", "--commit", "0" * 40, "--out", str(tmp_path), "x"]) == 2
    assert main(["restore", "--out", str(tmp_path), "x"]) == 2  # no --commit: usage
    assert not (tmp_path / "out").exists()


# --- against git history (skipped where the checkout does not hold ARCHIVE) --------------------
def _archive_or_skip() -> None:
    try:
        found = subprocess.run(["git", "cat-file", "-e", f"{ARCHIVE}^{{commit}}"],
                               cwd=REPO_ROOT, capture_output=True).returncode == 0
    except OSError:
        found = False
    if not found:
        pytest.skip(f"commit {ARCHIVE} is not in this checkout's history (shallow clone or no "
                    "git): the archived recipes and cards cannot be read")


def _archived(path: str, tmp_path: Path) -> Path:
    """``path`` as it is at ARCHIVE, copied under ``tmp_path``."""
    _archive_or_skip()
    return restore(ARCHIVE, [path], tmp_path)[0]


@pytest.fixture(scope="module")
def v4_cards(tmp_path_factory) -> Path:
    """The folder the recipe's own restore stage wrote the six v4 cards and weights to."""
    _archive_or_skip()
    folder = tmp_path_factory.mktemp("archive")
    recipe = load_recipe(overrides={"archive_dir": str(folder)})
    assert run(recipe, "train", ["restore-v4"], echo=lambda *_: None) == ["restore-v4"]
    assert run(recipe, "train", ["restore-v4"], echo=lambda *_: None) == []  # done
    return folder


def test_the_restore_stage_writes_the_v4_cards_byte_for_byte(v4_cards):
    for agent in AGENTS:
        card = tomllib.loads((v4_cards / "agents" / agent / "v4.toml").read_text())
        assert card["name"] == agent and card["version"] == 4 and card["weights"] == "v4.pt"
        weights = (v4_cards / "agents" / agent / "v4.pt").read_bytes()
        assert hashlib.sha256(weights).hexdigest() == card["sha256"], agent
    assert not list(v4_cards.rglob("*.tmp"))


def test_the_shipped_cards_are_the_recipes_chain(v4_cards):
    """Each shipped card's [training]: its train_command is the recipe's chain to the agent's run
    (the v4 card's recorded chain, then the header's run), but for where the v4 card was read
    from (agents/ when the cards were made, the restore folder now); its data command, seeds,
    description and init are the export command's."""
    recipe = load_recipe(overrides={"archive_dir": str(v4_cards)})
    for agent in AGENTS:
        card = tomllib.loads((REPO_ROOT / "agents" / f"{agent}.toml").read_text())
        training = card["training"]
        v4 = tomllib.loads((v4_cards / "agents" / agent / "v4.toml").read_text())["training"]
        then, now = f"--init agents/{agent}/v4.toml", f"--init {v4_cards}/agents/{agent}/v4.toml"
        head, _, last = training["train_command"].rpartition(" && ")
        assert head == v4["train_command"] and last.count(then) == 1, agent
        chain = recipe.chain(f"{agent}-ft")
        assert chain == f"{head} && {last.replace(then, now)}", agent
        assert training["init"] == f"agents/{agent}/v4.toml"
        cmd = recipe.resolve(recipe.stages[f"export-{agent}"])
        assert cmd[cmd.index("--train-command") + 1] == chain
        assert cmd[cmd.index("--data-command") + 1] == training["data_command"]
        assert cmd[cmd.index("--data-seeds") + 1] == training["data_seeds"]
        assert cmd[cmd.index("--description") + 1] == card["description"]


def test_v7_widens_v6s_header_and_trains_it_twice_as_long_over_each_v4_card(tmp_path):
    """Each v7 run is its agent's v6 run (the frozen recipe_v6.toml, read at ARCHIVE) with the
    wider header (occupancy_context=4, occupancy_width=64) and 3,000 steps instead of 1,500,
    still --train-only occupancy over the same v4 card."""
    v6 = load_recipe(_archived("pad_sim/train/recipes_v6.toml", tmp_path))
    v7 = load_recipe()
    assert int(v6.vars["card_version"]) == 6
    wide = ["--model", "occupancy_context=4", "--model", "occupancy_width=64"]

    def flags(cmd: list[str]) -> list[str]:  # without --out, --init and --steps
        for flag in ("--out", "--init", "--steps"):
            i = cmd.index(flag)
            cmd = cmd[:i] + cmd[i + 2:]
        return cmd

    for agent in AGENTS:
        six = v6.resolve(v6.stages[v6.targets["train"][agent]])
        seven = v7.resolve(v7.stages[v7.targets["train"][agent]])
        assert six[six.index("--init") + 1] == f"agents/{agent}/v4.toml"
        assert seven[seven.index("--init") + 1] == f"data/archive/agents/{agent}/v4.toml"
        assert (six[six.index("--steps") + 1], seven[seven.index("--steps") + 1]) == (
            "1500", "3000")
        assert six[-2:] == seven[-2:] == ["--train-only", "occupancy"]
        assert flags(seven) == [*flags(six)[:-2], *wide, "--train-only", "occupancy"], agent


@pytest.mark.parametrize("version", [2, 3, 4, 5, 6])
def test_the_archived_recipes_load_or_say_where_to_run_them(version, tmp_path, capsys):
    """docs/training.md: this runner lists and dry-runs the v4 - v6 recipes read from ARCHIVE;
    v2's and v3's use a substitution it no longer has, and the error says so."""
    path = _archived(f"pad_sim/train/recipes_v{version}.toml", tmp_path)
    if version <= 3:
        with pytest.raises(RecipeError, match=r"unknown substitution '\{read:proximity-radius\}'"
                                              r".*runs at its own commit"):
            load_recipe(path)
        return
    recipe = load_recipe(path)
    assert int(recipe.vars["card_version"]) == version
    assert main(["list", "--recipe", str(path)]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert len(listed) == len(recipe.stages) and re.search(r"^train\s+dense-ft\s", listed[8])
    sets = ["--set", f"runs={tmp_path}/runs", "--set", f"logs={tmp_path}/logs"]
    assert main(["record", "--dry-run", "--recipe", str(path), *sets]) == 0
    assert capsys.readouterr().out.count("would run record-") == 8


def test_train_agents_script_is_a_thin_wrapper(tmp_path):
    script = REPO_ROOT / "scripts" / "train_agents.sh"
    env = dict(os.environ, RUNS=str(tmp_path / "runs"), LOGS=str(tmp_path / "logs"),
               PATH=f"{Path(sys.executable).parent}:{os.environ['PATH']}")

    def sh(*args: str, **extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(script), *args], capture_output=True, text=True,
                              env=dict(env, **extra), timeout=60)

    for args, says in ((["bogus"], "unknown command 'bogus'"),
                       (["train", "sa-nmpp"], "unknown train target"),
                       (["export", "densee"], "unknown export target")):
        p = sh(*args)
        assert p.returncode == 2 and says in p.stderr, (args, p.returncode, p.stderr)
    p = sh("list")
    assert p.returncode == 0 and re.search(r"train\s+sa-nmp-ft\s+todo", p.stdout), p.stdout
    p = sh("record", "--dry-run")
    assert p.returncode == 0 and f"--out {tmp_path}/logs/a" in p.stdout, p.stdout  # LOGS
    other = _recipe(tmp_path, [{"name": "only", "group": "g", "command": ["x"], "output": "o"}])
    p = sh("list", RECIPE=str(other), LOGS="")  # its only variable is runs
    assert p.returncode == 0 and re.search(r"^g\s+only\s+todo", p.stdout), p.stdout
    assert not (tmp_path / "runs").exists()
