"""Git operations on the workspace (the code package): bootstrap, branches, merge, commits, lineage.

Branch discipline (DESIGN.md): `main` carries the incumbent line; each explore probe lives on
`explore/<name>`, branched from the bootstrap commit; HEAD is always on a named branch.

Every git process runs with the user's global and system config ignored, hooks off and a fixed
identity (`_open_repo`): the host reads a repository that an agent with a shell may have edited, and a
hook or `core.fsmonitor` there must not run on the trusted side. The same identity is written into the
repository's own config, so an agent running git itself commits without any global setup.

The repository's files are hostile ground too (workspace/untrusted.py): gitpython and git open refs,
objects and config with plain opens, so a FIFO at `.git/refs/heads/main` hung the host for ever. Before
a repository is opened, `.git` must be a real folder (not a link, not a `gitdir:` file naming another
repository), everything in it that is neither a file nor a folder is removed, and so are the files that
lead git to another repository's objects (`commondir`, `objects/info/alternates`); replace refs are
ignored (`GIT_NO_REPLACE_OBJECTS`), so a commit's hash names the code it holds.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import re
import stat
import sys
from collections.abc import Iterable, Sequence
from datetime import datetime
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from arbo_mcp.workspace.errors import (
    BranchError,
    GitOpError,
    MergeConflictError,
    NothingToCommitError,
    NotInCommitError,
    WorkspaceExistsError,
)
from arbo_mcp.workspace.layout import RunLayout
from arbo_mcp.workspace.untrusted import remove_special


def _lazy_module(name: str):
    # gitpython costs ~50 ms to import, a tenth of the MCP server's cold start, and no request before
    # the first tool call needs it: load it on first attribute access (the stdlib's LazyLoader recipe).
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


git = _lazy_module("git")

MAIN = "main"
EXPLORE_PREFIX = "explore/"
IDENTITY = ("arbo", "arbo@localhost")
"""Author and committer of every commit made through this module, and of the agent's own."""

GITIGNORE = ".arbo/\n.arbo_history/\n__pycache__/\n*.pyc\n"
# The one file a merge may resolve on its own: the belief, which the round overwrites anyway.
_BELIEF = "analysis.md"

_EXPLORE_NAME = re.compile(r"[a-z0-9][a-z0-9_-]{0,39}")
_SAFE_OPTIONS = [
    f"user.name={IDENTITY[0]}",
    f"user.email={IDENTITY[1]}",
    "core.hooksPath=/dev/null",
    "core.fsmonitor=false",
    "commit.gpgSign=false",
    "core.quotePath=false",
]


class CommitInfo(BaseModel):
    """One commit of the workspace."""

    model_config = ConfigDict(frozen=True)

    sha: str = Field(description="Full commit hash.")
    parents: list[str] = Field(
        description="Parent hashes; the first is the line it continues, two for a merge."
    )
    subject: str = Field(description="First line of the commit message.")
    authored_at: datetime = Field(description="Author time.")
    files: list[str] = Field(description="Paths changed against the first parent (all files for the root).")


class BranchInfo(BaseModel):
    """One local branch and the commit it points at."""

    model_config = ConfigDict(frozen=True)

    name: str = Field(description="main or explore/<name>.")
    head: str = Field(description="Hash of the branch's newest commit.")


class Lineage(BaseModel):
    """The workspace's history: every branch, and every commit on any branch, oldest first."""

    model_config = ConfigDict(frozen=True)

    bootstrap_sha: str = Field(description="The bootstrap commit, root of every line.")
    current_branch: str | None = Field(description="The checked-out branch; None if HEAD is detached.")
    branches: list[BranchInfo] = Field(description="Local branches, by name.")
    commits: list[CommitInfo] = Field(
        description="Commits reachable from any branch, parents before children."
    )


def explore_branch(name: str) -> str:
    """`explore/<name>` for `name` (with or without the prefix), if the name is allowed.

    Allowed: 1 to 40 of a-z, 0-9, `-`, `_`, not starting with `-` or `_`.
    """
    bare = name.removeprefix(EXPLORE_PREFIX)
    if not _EXPLORE_NAME.fullmatch(bare):
        raise BranchError(
            f"{name!r} is not an allowed explore branch name: use explore/<name> where <name> is 1 to 40 "
            "characters of a-z, 0-9, '-' and '_', starting with a letter or digit"
        )
    return EXPLORE_PREFIX + bare


def validate_branch(name: str) -> str:
    """`name` itself if it is `main` or an allowed `explore/<name>`."""
    if name == MAIN:
        return name
    if not name.startswith(EXPLORE_PREFIX):
        raise BranchError(f"{name!r} is not a workspace branch: use main or explore/<name>")
    return explore_branch(name)


def init_workspace(layout: RunLayout, env_py_text: str, task_md_text: str) -> str:
    """Create the workspace repository with its bootstrap commit on `main`; return the commit's hash.

    The commit holds `env.py` (read-only on disk), `TASK.md` and a `.gitignore` for the host's
    `.arbo/` and `.arbo_history/` folders.
    """
    workspace = layout.workspace
    if workspace.exists() and any(workspace.iterdir()):
        raise WorkspaceExistsError(f"{workspace} already holds files; a run's workspace is created once")
    with _open_repo(workspace, create=True) as repo:
        for key, value in zip(("user.name", "user.email"), IDENTITY, strict=True):
            repo.git.config("--local", key, value)
        layout.env_py.write_text(env_py_text)
        os.chmod(layout.env_py, stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        layout.task_md.write_text(task_md_text)
        (workspace / ".gitignore").write_text(GITIGNORE)
        repo.git.add("--", "env.py", "TASK.md", ".gitignore")
        repo.git.commit("-m", "Bootstrap: the task's environment and prompt")
        return repo.head.commit.hexsha


class WorkspaceRepo:
    """The workspace's git repository. Use as a context manager, or call `close()`."""

    def __init__(self, workspace: RunLayout | Path | str, bootstrap_sha: str | None = None):
        path = workspace.workspace if isinstance(workspace, RunLayout) else Path(workspace)
        self.path = path
        self._repo = _open_repo(path)
        self._bootstrap = bootstrap_sha

    def close(self) -> None:
        self._repo.close()

    def __enter__(self) -> WorkspaceRepo:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def bootstrap_sha(self) -> str:
        """The bootstrap commit: the root of `main`, unless given when opening."""
        if self._bootstrap is None:
            roots = self._git("rev-list", "--max-parents=0", f"refs/heads/{MAIN}").split()
            if len(roots) != 1:
                raise GitOpError(f"main has {len(roots)} root commits; a workspace has exactly one")
            self._bootstrap = roots[0]
        return self._bootstrap

    def head_sha(self) -> str:
        return self._repo.head.commit.hexsha

    def current_branch(self) -> str:
        """The checked-out branch's name."""
        if self._repo.head.is_detached:
            raise BranchError("HEAD is detached: check out main or an explore/<name> branch")
        return self._repo.active_branch.name

    def branch_heads(self) -> dict[str, str]:
        """Every local branch and the commit it points at."""
        return {head.name: head.commit.hexsha for head in self._repo.heads}

    def branches_containing(self, sha: str) -> list[str]:
        """The local branches whose history holds commit `sha`, sorted."""
        return sorted(name for name, head in self.branch_heads().items() if self._repo.is_ancestor(sha, head))

    def create_explore_branch(self, name: str) -> str:
        """Create `explore/<name>` at the bootstrap commit and check it out; return its full name.

        Uncommitted changes in the working tree are carried over, as `git switch` does.
        """
        branch = explore_branch(name)
        if branch in self.branch_heads():
            raise BranchError(f"{branch} already exists: check it out, or choose another name")
        self._git("switch", "--create", branch, self.bootstrap_sha)
        return branch

    def checkout(self, branch: str) -> None:
        """Switch to `main` or an existing explore branch."""
        validate_branch(branch)
        heads = self.branch_heads()
        if branch not in heads:
            raise BranchError(f"there is no branch {branch}; the branches are: {', '.join(sorted(heads))}")
        self._git("switch", branch)

    def switch_any(self, branch: str) -> bool:
        """Switch to `branch`, creating it at HEAD if it does not exist; True if it was created.

        For the schedule `none`, which has no branch discipline: the name is the caller's to check
        (`server.guard.check_any_branch`). Uncommitted changes are carried over, as `git switch` does.
        """
        if branch in self.branch_heads():
            self._git("switch", branch)
            return False
        self._git("switch", "--create", branch)
        return True

    def merge_into_current(self, branch: str) -> str:
        """Fold any `branch` into the checked-out one with a merge commit; return the merge's hash.

        For the schedule `none`. As `merge`: a conflict in `analysis.md` alone takes the merged
        branch's version, any other conflict aborts the merge and raises `MergeConflictError`.
        """
        heads = self.branch_heads()
        current = self.current_branch()
        if branch not in heads:
            raise BranchError(f"there is no branch {branch}; the branches are: {', '.join(sorted(heads))}")
        if branch == current:
            raise BranchError(f"{branch} is checked out: a branch cannot be merged into itself")
        if self._repo.is_ancestor(heads[branch], self.head_sha()):
            raise NothingToCommitError(f"{branch} is already part of {current}: nothing to merge")
        return self._merge(branch, current)

    def merge(self, branch: str) -> str:
        """Fold `branch` into `main` with a merge commit (HEAD must be on main); return the merge's hash.

        A conflict in `analysis.md` alone takes the merged branch's version; any other conflict aborts
        the merge and raises `MergeConflictError` with the tree as it was.
        """
        validate_branch(branch)
        if branch == MAIN:
            raise BranchError("main cannot be merged into itself: merge an explore/<name> branch")
        heads = self.branch_heads()
        if branch not in heads:
            raise BranchError(f"there is no branch {branch}; the branches are: {', '.join(sorted(heads))}")
        if self.current_branch() != MAIN:
            raise BranchError(f"HEAD is on {self.current_branch()}: check out main before merging")
        if self._repo.is_ancestor(heads[branch], self.head_sha()):
            raise NothingToCommitError(f"{branch} is already part of main: nothing to merge")
        return self._merge(branch, MAIN)

    def _merge(self, branch: str, into: str) -> str:
        try:
            self._git(
                "merge", "--no-ff", "--no-edit", "-m", f"Merge {branch} into {into}", f"refs/heads/{branch}"
            )
        except GitOpError:
            conflicted = self._git("diff", "--name-only", "--diff-filter=U").splitlines()
            if not conflicted:
                raise
            if conflicted != [_BELIEF]:
                self._git("merge", "--abort")
                raise MergeConflictError(
                    f"merging {branch} into {into} conflicts in {', '.join(conflicted)}; the merge was "
                    "aborted: make those files agree on both branches, or do not merge",
                    conflicted,
                ) from None
            try:
                self._git("checkout", "--theirs", "--", _BELIEF)
                self._git("add", "--", _BELIEF)
                self._git("commit", "--no-edit")
            except GitOpError:
                self._git("merge", "--abort")
                raise
        return self.head_sha()

    def commit(self, message: str, paths: Sequence[str] | None = None) -> str:
        """Stage and commit `paths` (every change if None) on the current branch; return the hash."""
        branch = self.current_branch()
        if not message.strip():
            raise GitOpError("a commit needs a message")
        if paths is not None and not paths:
            raise NothingToCommitError("no paths were given to commit: name the files, or pass None for all")
        pathspec = ["--", *paths] if paths is not None else []
        self._git("add", "--all", *pathspec)
        if not self._git("diff", "--cached", "--name-only", *pathspec):
            raise NothingToCommitError(f"nothing to commit on {branch}: write or change a file first")
        self._git("commit", "-m", message, *pathspec)
        return self.head_sha()

    def commits_since(
        self, base: str | Iterable[str], heads: Iterable[str] | None = None
    ) -> list[CommitInfo]:
        """Commits reachable from `heads` (default: every branch) and not from `base`, oldest first.

        Pass the branch heads recorded when a round opened as `base` to get exactly that round's new
        commits, merges included, on whichever branch they were made.
        """
        bases = [base] if isinstance(base, str) else list(base)
        tips = [f"refs/heads/{name}" for name in self.branch_heads()] if heads is None else list(heads)
        return self._commits([*tips, *(f"^{sha}" for sha in bases)])

    def push(self, target: Path, refspecs: Sequence[str]) -> None:
        """Copy commits into the repository at `target`, each `<sha>:<full ref name>` of `refspecs`,
        with every object they reach (the host's round archive, workspace/round_archive.py)."""
        self._git("push", "--quiet", "--no-verify", str(target), *refspecs)

    def files_changed(self, commit: str) -> list[str]:
        """Paths `commit` changes against its first parent (every path for the bootstrap commit)."""
        return _files(self._commit(commit))

    def files_at(self, commit: str, folder: str) -> list[str]:
        """The paths of the files directly inside `folder` in `commit`'s tree, sorted; [] if none."""
        try:
            tree = self._commit(commit).tree / folder
        except KeyError:
            return []
        if tree.type != "tree":
            return []
        return sorted(f"{folder}/{blob.name}" for blob in tree.blobs)

    def read_file_at(self, commit: str, path: str) -> str:
        """The text of `path` as committed in `commit`."""
        tree = self._commit(commit).tree
        try:
            blob = tree / path
        except KeyError:
            raise NotInCommitError(f"{path} is not in commit {commit[:12]}") from None
        if blob.type != "blob":
            raise NotInCommitError(f"{path} is a folder in commit {commit[:12]}, not a file")
        try:
            return blob.data_stream.read().decode()
        except UnicodeDecodeError:
            raise GitOpError(f"{path} in commit {commit[:12]} is not UTF-8 text") from None
        except ValueError:  # gitpython's word for an object git cannot find
            raise GitOpError(
                f"{path} in commit {commit[:12]} cannot be read: its object is missing from the workspace's "
                "repository"
            ) from None

    def lineage(self) -> Lineage:
        """Every branch and every commit on one, for the agent's view of the search tree."""
        heads = self.branch_heads()
        try:
            current: str | None = self.current_branch()
        except BranchError:
            current = None
        return Lineage(
            bootstrap_sha=self.bootstrap_sha,
            current_branch=current,
            branches=[BranchInfo(name=name, head=sha) for name, sha in sorted(heads.items())],
            commits=self._commits([f"refs/heads/{name}" for name in heads]),
        )

    def _commits(self, revs: list[str]) -> list[CommitInfo]:
        if not revs:
            return []
        try:
            commits = list(self._repo.iter_commits(revs, topo_order=True, reverse=True))
        except git.GitCommandError as exc:
            raise NotInCommitError(f"unknown commit among {' '.join(revs)}: {exc.stderr.strip()}") from None
        return [
            CommitInfo(
                sha=c.hexsha,
                parents=[p.hexsha for p in c.parents],
                subject=c.summary if isinstance(c.summary, str) else c.summary.decode(errors="replace"),
                authored_at=c.authored_datetime,
                files=_files(c),
            )
            for c in commits
        ]

    def _commit(self, rev: str) -> git.Commit:
        try:
            return self._repo.commit(rev)
        except (git.BadName, ValueError):
            raise NotInCommitError(f"there is no commit {rev!r} in the workspace") from None

    def _git(self, *args: str) -> str:
        try:
            return getattr(self._repo.git, args[0].replace("-", "_"))(*args[1:])
        except git.GitCommandError as exc:
            raise GitOpError(f"git {args[0]} failed: {_words(exc)}") from None


def _open_repo(path: Path, create: bool = False, bare: bool = False) -> git.Repo:
    """The one place a `git.Repo` is built: hermetic config, no hooks, fixed identity, a defused `.git`.
    `bare` (with `create`): a repository without a working tree, as the host's round archive."""
    if not create:
        _defuse(Path(path) / ".git")
    try:
        repo = git.Repo.init(path, mkdir=True, initial_branch=MAIN, bare=bare) if create else git.Repo(path)
    except (git.InvalidGitRepositoryError, git.NoSuchPathError):
        raise GitOpError(f"{path} is not a workspace git repository") from None
    repo.git.update_environment(
        GIT_CONFIG_GLOBAL=os.devnull,
        GIT_CONFIG_NOSYSTEM="1",
        GIT_TERMINAL_PROMPT="0",
        GIT_NO_REPLACE_OBJECTS="1",
    )
    repo.git.set_persistent_git_options(c=_SAFE_OPTIONS)
    return repo


_ELSEWHERE = ("commondir", "objects/info/alternates", "objects/info/http-alternates")
"""Files that make git read another repository's objects or refs."""


def _defuse(git_dir: Path) -> None:
    try:
        info = os.lstat(git_dir)
    except FileNotFoundError:
        return  # no repository: opening it says so
    if not stat.S_ISDIR(info.st_mode):
        raise GitOpError(
            f"{git_dir} is not a folder (a link, or a file naming another repository): the host opens only "
            "the workspace's own repository"
        )
    remove_special(git_dir)
    for name in _ELSEWHERE:
        with contextlib.suppress(FileNotFoundError, NotADirectoryError, IsADirectoryError):
            os.unlink(git_dir / name)


def _files(commit: git.Commit) -> list[str]:
    parent = commit.parents[0].tree if commit.parents else None
    return sorted(_changed(parent, commit.tree, ""))


def _changed(old: git.Tree | None, new: git.Tree | None, prefix: str) -> list[str]:
    # Walks only subtrees whose hashes differ, so a round's commit costs a few object reads.
    olds = {entry.name: entry for entry in old} if old is not None else {}
    news = {entry.name: entry for entry in new} if new is not None else {}
    changed = []
    for name in olds.keys() | news.keys():
        a, b = olds.get(name), news.get(name)
        if a is not None and b is not None and a.binsha == b.binsha and a.mode == b.mode:
            continue
        path = prefix + name
        sub_a = a if a is not None and a.type == "tree" else None
        sub_b = b if b is not None and b.type == "tree" else None
        if sub_a is not None or sub_b is not None:
            changed += _changed(sub_a, sub_b, path + "/")
        if (a is not None and a.type != "tree") or (b is not None and b.type != "tree"):
            changed.append(path)
    return changed


def _words(exc: git.GitCommandError) -> str:
    text = exc.stderr if isinstance(exc.stderr, str) else exc.stderr.decode(errors="replace")
    text = text.strip().removeprefix("stderr:").strip().strip("'").strip()
    return text or f"exit status {exc.status}"
