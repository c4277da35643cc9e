"""What each arm's agent may see, and the arms a spec may not unsandbox on its own (issue 23 F10).

A spec is code: `agent = "command:..."` runs a program of the spec's choosing every round, and
`agent_env` hands it host variables. The sandbox is what keeps such an agent away from the other arms'
runs (their results, their keys). So a spec cannot switch the sandbox off by itself: an arm with
`agent_sandbox = "none"` or `unsafe_agent = true` is refused unless the person running the experiment
says so on the command line (`arbo experiment run SPEC --unsafe-agent`), and before anything starts
the runner prints, per arm, its agent, its isolation and the names of the variables it receives.

Whatever `arbo run` would refuse about an arm's isolation is refused here too, before any reference
point trains: `agent_sandbox = "bwrap"` where bubblewrap cannot run, an agent with a shell left without
a sandbox and without `unsafe_agent`, and a CLI agent that is not installed.
"""

from __future__ import annotations

from dataclasses import dataclass

from arbo_mcp.experiments.spec import ExperimentSpec
from arbo_mcp.host.agents import (
    CLI_AGENTS,
    SandboxError,
    agent_sandbox,
    find_cli,
    kind_of,
    missing_cli_message,
    shell_capable,
)

SANDBOXED = (
    "sandboxed: in bubblewrap, an agent sees its run's workspace, a fresh HOME with its CLI's config, the "
    "paths its variables name and the network; no other run, never host/"
)
"""What `sandboxed` means in the lines of `ArmView.describe`."""


@dataclass(frozen=True)
class ArmView:
    """What one arm's agent runs as and may read."""

    arm: str
    agent: str
    isolation: str
    """`bwrap` or `none`, as `arbo run` will resolve the arm's `agent_sandbox` on this machine."""
    why: str
    """Why there is no sandbox (empty under `bwrap`); a refusal's sentence if it cannot be had at all."""
    shell: bool
    """The agent can run commands of its own (a CLI agent, a `command:`)."""
    env: tuple[str, ...]
    """The host variables it receives: `agent_env`, and the API key's variable of an endpoint agent."""
    switched_off: str | None
    """The spec's key that switches the sandbox off (`agent_sandbox = "none"`, `unsafe_agent = true`)."""
    unsafe_agent: bool

    def describe(self, accepted: bool = False) -> str:
        """One line: the agent, its isolation, its variables (`accepted`: --unsafe-agent was given)."""
        kind = "runs commands of its own" if self.shell else "built-in: acts only through MCP"
        if self.isolation == "bwrap":
            where = "sandboxed"
        else:
            why = self.why
            if self.switched_off:
                why = f"{self.switched_off}, {'accepted with' if accepted else 'refused without'} --unsafe-agent"
            reach = "can read and change every run of this experiment" if self.shell else "through MCP alone"
            where = f"NOT sandboxed ({why}): it runs as you and {reach}"
        env = ", ".join(self.env) if self.env else "no host variable"
        return f"{self.arm}: {self.agent} ({kind}), {where}; receives {env}"


def arm_views(spec: ExperimentSpec) -> list[ArmView]:
    """Each arm's view, resolved on this machine as `arbo run` will resolve it."""
    views = []
    for arm, run in spec.checked.items():
        options = spec.options(arm)
        choice = options.get("agent_sandbox", "auto")
        try:
            found = agent_sandbox.resolve(choice)
            isolation, why = found.isolation, found.reason
        except SandboxError as exc:
            isolation, why = "none", str(exc)
        switched = (
            'agent_sandbox = "none"'
            if choice == "none"
            else "unsafe_agent = true"
            if run.unsafe_agent
            else None
        )
        env = [*run.agent_env, *([run.api_key_env] if kind_of(run.agent).endpoint else [])]
        views.append(
            ArmView(
                arm,
                run.agent,
                isolation,
                why,
                shell_capable(run.agent),
                tuple(dict.fromkeys(env)),
                switched,
                run.unsafe_agent,
            )
        )
    return views


def refusals(spec: ExperimentSpec, views: list[ArmView], unsafe_agent: bool) -> list[str]:
    """One sentence per arm that may not run as the spec and the command line have it."""
    found = []
    for view in views:
        where = f"arm {view.arm!r}"
        if view.switched_off is not None and not unsafe_agent:
            found.append(
                f"{where} switches the agent sandbox off ({view.switched_off}): without it the agent runs "
                "as you, and could read and forge every arm's results. A spec cannot decide that alone: "
                "remove the key, or accept it on the command line with `arbo experiment run SPEC "
                "--unsafe-agent`"
            )
        elif spec.options(view.arm).get("agent_sandbox") == "bwrap" and view.isolation != "bwrap":
            found.append(f'{where} sets agent_sandbox = "bwrap": {view.why}')
        elif view.isolation == "none" and view.shell and not view.unsafe_agent:
            why = view.switched_off or view.why
            found.append(
                f"{where}: {view.agent} can run commands of its own, and there is no sandbox ({why}), "
                "so `arbo run` would refuse it: give this machine the sandbox, or set unsafe_agent = true in "
                "the arm and give `--unsafe-agent` to run it with your access anyway"
            )
        if view.agent in CLI_AGENTS and find_cli(view.agent) is None:
            found.append(f"{where}: {missing_cli_message(view.agent)}")
    return found
