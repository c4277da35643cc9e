"""The shared contract of host and server: the run layout, the records, the observation log, git.

Imports only the standard library, pydantic and gitpython: the agent-facing server imports this
package, and must stay free of the oracle, the tasks and the RL stack.
"""

from arbo_mcp.workspace.errors import (
    BranchError,
    ChainBrokenError,
    GitOpError,
    MergeConflictError,
    NothingToCommitError,
    NotInCommitError,
    ObservationLogError,
    RoundFileError,
    WorkspaceError,
    WorkspaceExistsError,
)
from arbo_mcp.workspace.git_ops import (
    EXPLORE_PREFIX,
    MAIN,
    BranchInfo,
    CommitInfo,
    Lineage,
    WorkspaceRepo,
    explore_branch,
    init_workspace,
    validate_branch,
)
from arbo_mcp.workspace.layout import RunLayout, read_round, write_round
from arbo_mcp.workspace.observations import GENESIS, ObservationLog, line_hash
from arbo_mcp.workspace.records import (
    CandidateError,
    CandidateRecord,
    Decision,
    EventKind,
    FailureKind,
    HostEvent,
    Incumbent,
    Mode,
    Observation,
    Raw,
    RoundState,
    RoundStateName,
    Series,
    TokenUsage,
)

__all__ = [
    "EXPLORE_PREFIX",
    "GENESIS",
    "MAIN",
    "BranchError",
    "BranchInfo",
    "CandidateError",
    "CandidateRecord",
    "ChainBrokenError",
    "CommitInfo",
    "Decision",
    "EventKind",
    "FailureKind",
    "GitOpError",
    "HostEvent",
    "Incumbent",
    "Lineage",
    "MergeConflictError",
    "Mode",
    "NotInCommitError",
    "NothingToCommitError",
    "Observation",
    "ObservationLog",
    "ObservationLogError",
    "Raw",
    "RoundFileError",
    "RoundState",
    "RoundStateName",
    "RunLayout",
    "Series",
    "TokenUsage",
    "WorkspaceError",
    "WorkspaceExistsError",
    "WorkspaceRepo",
    "explore_branch",
    "init_workspace",
    "line_hash",
    "read_round",
    "validate_branch",
    "write_round",
]
