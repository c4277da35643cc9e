"""The round archive: where a run whose workspace starts afresh every round (`--history none`) keeps
the commits its workspace no longer holds.

`host/rounds.git` is a bare repository that only the host opens (the agent's sandbox does not show
`host/`):

```
refs/heads/main                  the bootstrap commit: every round's workspace is a copy of it alone
refs/rounds/NNN/commit           round NNN's commit as the host validated it (none without one)
refs/rounds/NNN/heads/<branch>   every branch the agent left in round NNN's workspace
```

Commits keep their hashes, so an observation's `commit` names a commit here: `arbo validate` and anyone
auditing the run read the code through `scored_commits(layout)`. Objects come in by `git push` from the
workspace's repository, opened as git_ops opens every repository (hermetic config, no hooks), and the
archive checks each object it receives (`receive.fsckObjects`): a malformed object an agent made is
refused, not stored. A round is archived once; archiving it again does nothing, so a resumed host can
always call `keep`.
"""

from __future__ import annotations

import contextlib
import shutil
from pathlib import Path

from arbo_mcp.workspace.errors import GitOpError
from arbo_mcp.workspace.git_ops import IDENTITY, MAIN, WorkspaceRepo, _open_repo
from arbo_mcp.workspace.layout import RunLayout

__all__ = ["RoundArchive", "scored_commits"]

_LEFTOVERS = ("FETCH_HEAD", "ORIG_HEAD")


class RoundArchive:
    """The bare repository at `path` (a run's `host/rounds.git`)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def exists(self) -> bool:
        return self.path.is_dir()

    def create(self, workspace: WorkspaceRepo, bootstrap_sha: str) -> None:
        """Make the archive, holding the workspace's bootstrap commit on `main`: built beside its place and
        renamed into it, so an archive that exists is whole (a crash leaves at most the unfinished one,
        which the next try replaces)."""
        unfinished = self.path.with_name(f".{self.path.name}.unfinished")
        shutil.rmtree(unfinished, ignore_errors=True)
        with _open_repo(unfinished, create=True, bare=True) as repo:
            repo.git.config("--local", "receive.fsckObjects", "true")
        workspace.push(unfinished, [f"{bootstrap_sha}:refs/heads/{MAIN}"])
        unfinished.rename(self.path)

    def has_round(self, n: int) -> bool:
        """Round `n` is archived (its refs exist)."""
        with _open_repo(self.path) as repo:
            return bool(repo.git.for_each_ref("--count=1", f"refs/rounds/{n:03d}/"))

    def keep(self, workspace: WorkspaceRepo, n: int, commit: str | None) -> None:
        """Archive round `n`: its validated `commit` and every branch head of `workspace`. A branch whose
        objects the archive refuses is left out; the round's commit never is (GitOpError)."""
        if self.has_round(n):
            return
        prefix = f"refs/rounds/{n:03d}"
        scored = [f"{commit}:{prefix}/commit"] if commit is not None else []
        heads = [f"{sha}:{prefix}/heads/{name}" for name, sha in sorted(workspace.branch_heads().items())]
        try:
            workspace.push(self.path, [*scored, *heads])
        except GitOpError:
            if not scored:
                return  # nothing of the round was scored: its branches are kept only as a record
            workspace.push(self.path, scored)

    def copy_main(self, target: Path) -> str:
        """A new repository at `target` holding `main` and only the objects it reaches, checked out,
        with no remote, reflog or fetch record; returns main's head."""
        with _open_repo(target, create=True) as repo:
            for key, value in zip(("user.name", "user.email"), IDENTITY, strict=True):
                repo.git.config("--local", key, value)
            try:
                repo.git.fetch(
                    "--quiet",
                    "--no-tags",
                    "--update-head-ok",
                    str(self.path),
                    f"refs/heads/{MAIN}:refs/heads/{MAIN}",
                )
                repo.git.reset("--hard", "--quiet", MAIN)
            except Exception as error:  # gitpython's GitCommandError, said in the workspace's words
                raise GitOpError(f"the bootstrap commit cannot be copied from {self.path}: {error}") from None
            head = repo.head.commit.hexsha
        git_dir = Path(target) / ".git"
        for name in _LEFTOVERS:
            with contextlib.suppress(FileNotFoundError):
                (git_dir / name).unlink()
        shutil.rmtree(git_dir / "logs", ignore_errors=True)
        return head


def scored_commits(layout: RunLayout) -> WorkspaceRepo:
    """The repository that holds every commit the run's observations name: the round archive where the
    run keeps one (`--history none`), else the workspace."""
    archive = layout.round_archive
    return WorkspaceRepo(archive if RoundArchive(archive).exists() else layout.workspace)
