"""The from-scratch chain (pad_sim/train/scratch.toml, issue 29 item 4) runs end to end on a tiny
budget: expert logs, the segmentation net, six agents from random initialisation, six cards that
plan; equal steps and terms for every agent; a second run does nothing."""

from __future__ import annotations

import shlex
import tomllib

import numpy as np
import pytest

from pad_sim.agents import make_agent
from pad_sim.agents.registry import SHIPPED_LEARNED
from pad_sim.diagnostics import golden_frame
from pad_sim.train.recipes import RecipeError, load_recipe, run

SCRATCH = "pad_sim/train/scratch.toml"
TINY = {"seed_start": "1059", "seed_mid": "1060", "seed_stop": "1061",
        "duration": "duration_s=6", "steps": "2", "seg_steps": "2", "evaluate_frames": "4",
        "dagger_one_seeds": "5000:5001", "dagger_two_seeds": "5001:5002",
        "dagger_scenarios": "highway", "dagger_duration": "duration_s=6", "dagger_workers": "1",
        "dagger_steps": "2"}
"""One 6 s log per family and part (1059: validation, seed % 20 == 19; 1060: training), two
steps per run; one 6 s highway episode per DAgger round and traffic mode: the whole chain in a
few minutes."""
GROUPS = ("record", "train", "export", "dagger", "export-dagger")
MASK_FLAGS = {"sa-nmp": {"attention_init_logit=0.0", "--attention-noise-end", "0.0",
                         "detach_reweight=false", "gamma1=0.5", "attention_tile=4",
                         "attention_keep=0.05",
                         "lambda_attention=0.0", "--attention-keep-start", "1.0"},
              "vehicle-mask": {"--seg-checkpoint", "vehicle_dilation_px=3"},
              "proximity-mask": {"proximity_radius_m=3.8"}}
"""What may differ between the agents' commands: the settings that define each mask."""


def _commands(card_path) -> list[list[str]]:
    card = tomllib.loads(card_path.read_text())
    return [shlex.split(c) for c in card["training"]["train_command"].split(" && ")]


def _flags(cmd: list[str], agent: str) -> set[str]:
    """A training command's flags and values, less its agent, out folder, seg checkpoint path
    and its mask's own settings."""
    skip = {cmd[cmd.index(k) + 1] for k in ("--agent", "--out", "--seg-checkpoint") if k in cmd}
    return {a for a in cmd[3:] if a not in skip and a not in MASK_FLAGS.get(agent, set())}


@pytest.mark.slow
def test_the_scratch_chain_trains_every_agent_from_random_initialisation(tmp_path):
    recipe = load_recipe(SCRATCH, TINY, root=tmp_path)
    assert set(recipe.targets["train"]) == {*SHIPPED_LEARNED, "vehicle-seg"}
    for group in GROUPS[:3]:
        run(recipe, group, jobs=2, echo=lambda *_: None)
    obs, info = golden_frame.frame()
    flags = {}
    for name in SHIPPED_LEARNED:
        card = tmp_path / "agents" / f"{name}.toml"
        assert (tmp_path / "agents" / name / "v8.pt").is_file()
        commands = _commands(card)
        *before, own = commands
        assert own[:5] == ["python", "-m", "pad_sim.train", "--agent", name]
        assert "--init" not in own and own[own.index("--steps") + 1] == "2"
        # the one extra network: vehicle-mask's frozen segmentation net, trained first
        assert [c[4] for c in before] == (["vehicle-seg"] if name == "vehicle-mask" else [])
        flags[name] = _flags(own, name)
        agent = make_agent(name, card=card)
        assert agent.config.plan_upsample == "resize"
        if name == "sa-nmp":  # the top 5% of each frame's 4 x 4 tiles (configuration 4)
            assert (agent.config.attention_tile, agent.config.attention_keep) == (4, 0.05)
        plan = agent.plan(obs, info)
        assert np.isfinite(plan.trajectory).all()
    # equal roles, equal training: every agent's command is the same but for its mask
    assert all(f == flags["dense"] for f in flags.values()), flags
    # DAgger: round 1 driven by v7 dense, round 2 by the chain's dense; every agent fine-tuned
    # from its own run on the expert logs and both rounds, exported as v9
    import json

    for group in GROUPS[3:]:
        run(recipe, group, jobs=2, echo=lambda *_: None)
    for k, agent in ((1, "dense@v7"), (2, "dense+runs/agents-v8/dense/last.pt")):
        whole = json.loads((tmp_path / f"data/dagger/r{k}/round.json").read_text())
        assert whole["round"] == k and whole["agent"] == agent
        assert {x["traffic"] for x in whole["summaries"]} == {"reactive", "nonreactive"}
    fine = {}
    for name in SHIPPED_LEARNED:
        card = tmp_path / "agents" / f"{name}.toml"
        assert (tmp_path / "agents" / name / "v9.pt").is_file()
        *before, scratch, own = _commands(card)
        assert scratch[4] == name and own[4] == name
        assert own[own.index("--init") + 1] == f"runs/agents-v8/{name}/last.pt"
        assert own[own.index("--steps") + 1] == "2"
        assert {own[i + 1] for i, a in enumerate(own) if a == "--logs"} == {
            "data/logs-v4", "data/dagger/r1", "data/dagger/r2"}
        fine[name] = _flags([a for a in own if a != f"runs/agents-v8/{name}/last.pt"], name)
        assert np.isfinite(make_agent(name, card=card).plan(obs, info).trajectory).all()
    assert all(f == fine["dense"] for f in fine.values()), fine
    # everything is done: a second run starts nothing
    assert [run(recipe, g, jobs=2, echo=lambda *_: None) for g in GROUPS] == [[]] * len(GROUPS)


def test_only_sa_nmps_run_from_random_weights_starts_its_mask_dense():
    """The top-k budget falls from every tile to 5% in sa-nmp's from-scratch run; its DAgger
    fine-tune keeps the trained mask's 5% from step 0 (no --attention-keep-start), with every
    other mask flag the same."""
    recipe = load_recipe(SCRATCH)
    scratch, fine = (recipe.stages[n].command for n in ("sa-nmp", "sa-nmp-dagger"))
    assert scratch[scratch.index("--attention-keep-start") + 1] == "1.0"
    assert "--attention-keep-start" not in fine
    mask = MASK_FLAGS["sa-nmp"] - {"--attention-keep-start", "1.0"}
    assert mask <= set(fine) and mask <= set(scratch)


def test_the_scratch_recipe_includes_the_expert_logs_and_passes_overrides_on(tmp_path):
    """The record stages come from recipes.toml (one definition of the data); --set reaches
    the included recipe's variables; a bad include names what is wrong."""
    default = load_recipe("pad_sim/train/recipes.toml")
    scratch = load_recipe(SCRATCH, {"seed_start": "1059", "steps": "7"})
    records = [n for n, st in scratch.stages.items() if st.group == "record"]
    assert records == [n for n, st in default.stages.items() if st.group == "record"]
    assert "1059:1290" in scratch.stages["record-merge-a"].command
    assert scratch.stages["dense"].command[scratch.stages["dense"].command.index("--steps") + 1] \
        == "7"
    assert scratch.vars["logs"] == default.vars["logs"]  # its training reads what is recorded
    with pytest.raises(RecipeError, match="no such variable"):
        load_recipe(SCRATCH, {"nonsense": "1"})
    bad = tmp_path / "bad.toml"
    target = default.path("pad_sim/train/recipes.toml")
    bad.write_text(f'include = [{{ recipe = "{target}", groups = ["nope"] }}]\n')
    with pytest.raises(RecipeError, match=r"has no group \['nope'\]"):
        load_recipe(bad)
    bad.write_text('include = [{ recipe = "x.toml" }]\n')
    with pytest.raises(RecipeError, match="exactly the keys"):
        load_recipe(bad)
