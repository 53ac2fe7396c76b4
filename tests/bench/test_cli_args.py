"""Bad command-line arguments fail at once, naming the valid choices."""

from __future__ import annotations

import subprocess
import sys

import pytest

from pad_sim.agents.base import AGENT_FACTORIES, register_agent
from pad_sim.bench.cli import BenchArgs, check_agents_build, parse_args
from pad_sim.config import REPO_ROOT


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pad_sim.bench", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args,needle", [
    (["--agent", "no-such-agent"], "valid agents"),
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
    if needle == "valid agents":
        assert "constant-velocity" in p.stderr and "expert" in p.stderr


def test_defaults_and_repeatable_agent():
    a = parse_args([])
    assert a.agent == ("sa-nmp",) and a.mode == "all" and a.suite == "default"
    assert a.modes == ["open", "closed-nonreactive", "closed-reactive"]
    b = parse_args(["--agent", "expert", "--agent", "constant-velocity", "--mode", "open"])
    assert b.agent == ("expert", "constant-velocity") and b.modes == ["open"]
    with pytest.raises(ValueError, match="workers"):
        BenchArgs(workers=0)


def test_bad_agent_specs_say_which_and_why():
    from pad_sim.agents.base import UnknownAgentError, resolve_agent

    with pytest.raises(UnknownAgentError):
        resolve_agent("nobody+forecast3")
    with pytest.raises(ValueError) as e:
        BenchArgs(agent=("nobody", "expert+forecast3"))
    message = str(e.value)
    # the unknown name alone; the known one with the reason it cannot take the option
    assert message.startswith("unknown agent(s) ['nobody', \"expert+forecast3 (agent ")
    assert "only learned agents have a cost to add forecasts" in message
    assert "valid agents: [" in message


def test_agent_that_cannot_be_built_fails_clearly():
    register_agent("broken-test-agent", "pad_sim.no_such_module:make")
    try:
        with pytest.raises(SystemExit, match="agent 'broken-test-agent' cannot be built"):
            check_agents_build(("broken-test-agent",))
    finally:
        AGENT_FACTORIES.pop("broken-test-agent")
