"""The IID control's workspace (`--history none`): every round starts in a fresh copy of the bootstrap
commit, so no earlier round's candidates, notes, branches or git objects are there to find, by a tool
or by a shell.

```
 round n opens ──▶ reset(): round.json kept aside; the workspace emptied (.git included); the bootstrap
                   commit copied in from host/rounds.git (a new repository: main alone, no other object);
                   .arbo/task.json and round.json written again
 agent proposes, commits
 commit validated ──▶ keep(n): the round's commit and every branch the agent left pushed into
                   host/rounds.git (workspace/round_archive.py), before anything is scored
```

The copy is made in a folder of `host/` and moved into the workspace by rename, so git never writes
through a link an agent still running (a session) may plant while the reset runs. Both steps are
idempotent: a resumed host keeps a round again (nothing happens) and resets the workspace of a round it
had not journalled as opened. The archive is made when the first round opens, from the workspace no
agent has touched yet.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from arbo_mcp.host.errors import HostError
from arbo_mcp.workspace import RoundFileError, RunLayout, TaskFacts, WorkspaceRepo, read_round, write_round
from arbo_mcp.workspace.round_archive import RoundArchive
from arbo_mcp.workspace.untrusted import empty_folder, write_file

__all__ = ["FreshWorkspace"]

MOVE_TRIES = 3
"""How often the reset starts again when an agent writes into the emptied workspace meanwhile."""


class FreshWorkspace:
    """One run's resets and its round archive."""

    def __init__(self, layout: RunLayout, bootstrap_sha: str, facts: TaskFacts):
        self.layout, self.bootstrap_sha, self.facts = layout, bootstrap_sha, facts
        self.archive = RoundArchive(layout.round_archive)

    def keep(self, n: int, commit: str | None) -> None:
        """Archive round `n` (its validated `commit`, or None, and the branches left in the workspace)."""
        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            self._ensure_archive(repo)
            self.archive.keep(repo, n, commit)

    def reset(self) -> None:
        """Make the workspace the bootstrap commit alone, with the host's two files of `.arbo/`."""
        if not self.archive.exists():
            with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
                self._ensure_archive(repo)
        try:
            published = read_round(self.layout)
        except RoundFileError:
            published = None
        for _ in range(MOVE_TRIES):
            if self._replace_workspace():
                break
        else:
            raise HostError(
                f"{self.layout.workspace} kept being written while the host reset it for the next round: "
                "stop the agent that writes there, then resume the run"
            )
        if published is not None:
            write_round(self.layout, published)
        data = self.facts.model_dump_json(indent=2).encode() + b"\n"
        write_file(self.layout.workspace, ".arbo/task.json", data, mode=0o444, reclaim=True)

    def _ensure_archive(self, repo: WorkspaceRepo) -> None:
        if not self.archive.exists():
            self.archive.create(repo, self.bootstrap_sha)

    def _replace_workspace(self) -> bool:
        # A copy made in host/, then the workspace emptied and the copy's entries renamed into it; False
        # if an agent wrote one of those names meanwhile.
        staging = Path(tempfile.mkdtemp(prefix="fresh-", dir=self.layout.host))
        try:
            copy = staging / "workspace"
            head = self.archive.copy_main(copy)
            if head != self.bootstrap_sha:
                raise HostError(
                    f"{self.layout.round_archive} holds {head[:12]} on main, not the run's bootstrap commit "
                    f"{self.bootstrap_sha[:12]}: the archive was changed; restore it or start a new run"
                )
            os.chmod(copy / "env.py", 0o444)
            empty_folder(self.layout.workspace)
            source = os.open(copy, _FOLDER)
            target = os.open(self.layout.workspace, _FOLDER | os.O_NOFOLLOW)
            try:
                for name in sorted(os.listdir(source)):
                    try:
                        os.rename(name, name, src_dir_fd=source, dst_dir_fd=target)
                    except OSError:
                        return False
                return True
            finally:
                os.close(source)
                os.close(target)
        finally:
            shutil.rmtree(staging, ignore_errors=True)


_FOLDER = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC
