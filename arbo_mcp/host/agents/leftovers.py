"""What an agent run leaves behind that would outlive it with power of its own: setuid and setgid bits.

The agent runs with the host's uid (root, on this project's machines). A copy of an interpreter it
leaves in the workspace with mode 4755 would give any local user who reaches it that uid outside the
sandbox. Inside the sandbox every mount is `nosuid`; outside, the run directory is its owner's alone
(0700, creation.py), and once the agent is done the host clears every setuid and setgid bit it could
have set: the workspace, its scratch folders, its CLI's config entries and the `--agent-env` paths
(`agent_view.writable`), or for an agent run without a sandbox, whose reach the host cannot know, the
workspace and the launch's scratch folders alone. The sweep follows no link and changes no file's content
(`workspace/untrusted.py` `clear_setid`).

When: after each round's agent run, after each round a session proposed, and when the session ends.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

from arbo_mcp.host.agents.agent_view import AgentView, writable
from arbo_mcp.workspace import HostEvent
from arbo_mcp.workspace.untrusted import clear_setid

SHOWN = 5
"""How many of the changed paths the event names."""


def agent_writable(workspace: Path, view: AgentView | None, scratch: Sequence[Path] = ()) -> list[Path]:
    """What an agent run could write that outlives it: with a sandbox, what `view` (and the launch's
    `scratch` folders) showed writable; without one, the workspace and the scratch folders."""
    if view is None:
        return list(
            dict.fromkeys(Path(os.path.realpath(p)) for p in (workspace, *scratch) if os.path.exists(p))
        )
    return writable(dataclasses.replace(view, scratch=(*view.scratch, *scratch)))


def clear_setid_left(paths: Sequence[Path], workspace: Path) -> HostEvent | None:
    """Clear the setuid and setgid bits under every one of `paths`; the event to record if any was set
    or a folder was too deep to sweep (paths relative to the workspace where they lie in it)."""
    workspace = Path(os.path.realpath(workspace))
    cleared: list[str] = []
    closed: list[str] = []
    for root in paths:
        try:
            sweep = clear_setid(root)
        except FileNotFoundError:
            continue
        cleared += [_shown(root if p == "." else root / p, workspace) for p in sweep.changed]
        closed += [_shown(root / p, workspace) for p in sweep.closed]
    if not cleared and not closed:
        return None
    said = []
    if cleared:
        said.append(f"cleared the setuid or setgid bit of {_listing(cleared)} that the agent left")
    if closed:
        said.append(f"closed {_listing(closed)}, nested too deep to sweep, to other users")
    first = (cleared or closed)[0]
    return HostEvent(
        kind="setid_cleared",
        message=f"The host {' and '.join(said)}.",
        file=None if os.path.isabs(first) else first,
    )


def _listing(paths: list[str]) -> str:
    named = ", ".join(paths[:SHOWN])
    more = f" and {len(paths) - SHOWN} more" if len(paths) > SHOWN else ""
    return f"{len(paths)} path(s) ({named}{more})"


def _shown(path: Path, workspace: Path) -> str:
    return str(path.relative_to(workspace)) if path.is_relative_to(workspace) else str(path)
