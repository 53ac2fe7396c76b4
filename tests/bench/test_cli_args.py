"""Bad command-line arguments fail at once, naming the valid choices."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pad_sim.agents.registry import AGENTS, register_agent
from pad_sim.bench.cli import BenchArgs, check_agents_build, parse_args
from pad_sim.config import REPO_ROOT


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pad_sim.bench", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args,needle", [
    (["--agent", "no-such-agent"], "unknown agent(s) ['no-such-agent']; agents: ["),
    (["--mode", "sideways"], "valid modes"),
    (["--suite", "no-such-suite"], "valid suites"),
    (["--backend", "threads"], "valid backends"),
    (["--resume"], "--out"),
    (["--retry-failed", "--out", "x"], "--resume"),
])
def test_bad_arguments_fail_at_once_with_choices(args, needle):
    p = run_cli(*args)
    assert p.returncode == 2
    assert needle in p.stderr
    if needle.startswith("unknown agent"):
        assert "'constant-velocity'" in p.stderr and "'expert'" in p.stderr
        assert "planner specs: ['dense-driving'" in p.stderr and "'sa-nmp-driving'" in p.stderr


def test_defaults_and_repeatable_agent():
    a = parse_args([])
    assert a.agent == ("sa-nmp",) and a.mode == "all" and a.suite == "default"
    assert a.modes == ["open", "closed-nonreactive", "closed-reactive"]
    b = parse_args(["--agent", "expert", "--agent", "constant-velocity", "--mode", "open"])
    assert b.agent == ("expert", "constant-velocity") and b.modes == ["open"]
    with pytest.raises(ValueError, match="workers"):
        BenchArgs(workers=0)


def test_agents_by_name_named_spec_spec_file_and_version(tmp_path):
    spec = tmp_path / "mine.toml"
    spec.write_text('name = "dense-mine"\nnetwork = "dense"\n[map]\nweight = 2.0\n')
    a = parse_args(["--agent", "sa-nmp-driving", "--agent", str(spec), "--agent", "dense@v4"])
    assert a.agent == ("sa-nmp-driving", str(spec), "dense@v4")
    # one record name twice: the spec file names itself what another flag names
    twice = tmp_path / "twice.toml"
    twice.write_text('name = "sa-nmp-driving"\nnetwork = "sa-nmp"\n')
    with pytest.raises(ValueError, match=r"agent given twice: .*\(names \['sa-nmp-driving', "
                                         r"'sa-nmp-driving'\]\)"):
        BenchArgs(agent=("sa-nmp-driving", str(twice)))


def test_bad_agents_say_which_and_why(tmp_path):
    from pad_sim.agents import UnknownAgentError, resolve_planner

    with pytest.raises(UnknownAgentError):
        resolve_planner("nobody-driving")
    bad_spec = tmp_path / "bad.toml"
    bad_spec.write_text('name = "x"\nnetwork = "expert"\n')
    with pytest.raises(ValueError) as e:
        BenchArgs(agent=("nobody", "expert@v2", str(bad_spec)))
    message = str(e.value)
    # the unknown name alone; the known one and the bad file with the reason
    assert message.startswith("unknown agent(s) ['nobody', \"expert@v2 (agent 'expert' has no "
                              "weights, so no version 2)\", ")
    assert f"{bad_spec}: planner spec 'x': network 'expert' is not a learned agent" in message
    assert "; agents: [" in message and "; planner specs: [" in message
    # a version that does not exist is caught when the agents are built, before any episode
    with pytest.raises(SystemExit, match=r"agent 'sa-nmp@v5' cannot be built: ValueError: "
                                         r"agent 'sa-nmp' has no version 5 \(v5 was not kept"):
        check_agents_build(("sa-nmp@v5",))


def test_agent_that_cannot_be_built_fails_clearly():
    register_agent("broken-test-agent", "pad_sim.no_such_module:make")
    try:
        with pytest.raises(SystemExit, match="agent 'broken-test-agent' cannot be built"):
            check_agents_build(("broken-test-agent",))
    finally:
        AGENTS.pop("broken-test-agent")
