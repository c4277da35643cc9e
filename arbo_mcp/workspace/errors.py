"""Errors of the workspace: the run layout, the observation log and the git operations."""

from __future__ import annotations


class WorkspaceError(Exception):
    """Base class of workspace errors."""


class ObservationLogError(WorkspaceError):
    """The observation log cannot be read or appended as asked."""


class ChainBrokenError(ObservationLogError):
    """A line of the observation log does not link to the one before it, or does not parse."""


class RoundFileError(WorkspaceError):
    """`.arbo/round.json` is missing or does not hold a valid round."""


class WorkspaceExistsError(WorkspaceError):
    """The workspace folder already holds files, so it is not initialised again."""


class GitOpError(WorkspaceError):
    """A git operation on the workspace failed; the message carries git's own words."""


class BranchError(GitOpError):
    """A branch name is not allowed, does not exist, already exists, or HEAD is on the wrong branch."""


class MergeConflictError(GitOpError):
    """A merge into `main` conflicts; it was aborted and the working tree is as before."""

    def __init__(self, message: str, paths: list[str]):
        super().__init__(message)
        self.paths = paths


class NothingToCommitError(GitOpError):
    """A commit was asked for with no change to record."""


class NotInCommitError(GitOpError):
    """A path or commit asked for does not exist in the workspace's history."""


class UntrustedFileError(WorkspaceError):
    """A path in a folder an agent controls is not what the host reads or writes there (a link, a FIFO,
    a hard link, too large); the message names it and says what was wrong."""
