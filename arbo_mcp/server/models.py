"""What the tools return: pydantic models whose field descriptions become the tools' output schemas."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from arbo_mcp.workspace import Decision, FailureKind, HostEvent, Mode, RoundStateName, Series

CandidateField = Literal[
    "round",
    "file",
    "score",
    "failure",
    "failure_message",
    "duplicate",
    "code_sha",
    "seconds",
    "timesteps",
    "trained",
    "cpu_seconds",
    "stopped_at",
    "stop_rule",
    "stop_reason",
    "mode",
    "decision",
    "branch",
    "commit",
    "metrics",
    "curves",
]
"""Columns `list_candidates` can return."""

DEFAULT_CANDIDATE_FIELDS: tuple[CandidateField, ...] = ("round", "file", "score", "failure", "stopped_at")


class Page(BaseModel):
    """What every paginated listing says about itself."""

    total: int = Field(description="How many items matched, over all pages.")
    truncated: bool = Field(description="True when more items follow: call again with next_cursor.")
    next_cursor: str | None = Field(
        description="Pass as `cursor` to get the next page; None on the last page."
    )


class RoundSummary(BaseModel):
    """One past round, without its candidates' curves."""

    round: int = Field(description="Round number.")
    mode: Mode = Field(description="explore or exploit.")
    decision: Decision = Field(description="accepted, rejected or no_commit.")
    best_score: float | None = Field(
        description="The best score of the round's fully trained candidates (the observation line's "
        "`reward`; a candidate stopped early never counts); None if none of them scored."
    )
    commit: str | None = Field(description="The round's commit.")
    branch: str | None = Field(description="Branch of the round's commit.")
    parent: str | None = Field(description="First parent of the round's commit.")
    samples_used: int = Field(description="Samples spent so far, this round included.")
    attempts_used: int = Field(description="Attempts spent so far, this round included.")
    candidates: int = Field(description="How many candidates the round trained.")
    failed: int = Field(description="How many of them failed (no score).")
    stopped: int = Field(
        description="How many of them a stopping rule ended early (scored on a partial curve)."
    )
    best_file: str | None = Field(description="The round's best-scoring fully trained candidate file.")
    events: list[HostEvent] = Field(description="What the host did or saw besides training.")


class RoundsPage(Page):
    """A page of round summaries, oldest first."""

    rounds: list[RoundSummary] = Field(description="The rounds of this page.")


class CandidatesPage(Page):
    """A page of candidates across rounds."""

    fields: list[CandidateField] = Field(description="The columns each row holds.")
    candidates: list[dict[str, Any]] = Field(description="One row per candidate, holding only `fields`.")


class CandidateDetail(BaseModel):
    """One candidate: its code and full record, curves summarised by name."""

    round: int = Field(description="Round the candidate was proposed in.")
    file: str = Field(description="Workspace path, e.g. iteration_003/reward2.py.")
    mode: Mode = Field(description="The round's mode.")
    decision: Decision = Field(description="The round's decision.")
    commit: str | None = Field(description="The commit the candidate was trained from.")
    branch: str | None = Field(description="Branch of that commit.")
    score: float | None = Field(description="Acceptance score; None if it failed.")
    failure: FailureKind | None = Field(description="The named failure (the record's error.kind), or None.")
    failure_message: str | None = Field(description="One line about the failure, or None.")
    duplicate: bool = Field(description="True if the same normalised code was scored before.")
    metrics: dict[str, float] = Field(
        description="Summaries of the acceptance metric, the reward and each term."
    )
    curves: dict[str, int] = Field(
        description="Curve names (gpt_reward, rew_<term>, the acceptance metric) and their point counts; "
        "read them with get_curves."
    )
    train_log: str = Field(description="Tail of the training log.")
    code_sha: str = Field(description="Hash of the normalised code.")
    seconds: float = Field(description="Wall time of the evaluation.")
    timesteps: int = Field(description="Timesteps trained.")
    trained: int = Field(
        description="What it cost in the task's budget unit (timesteps, or training episodes); 0 for a duplicate."
    )
    cpu_seconds: float = Field(description="CPU time of its processes; 0 for a duplicate.")
    stopped_at: int | None = Field(
        description="Where a stopping rule ended its training (budget unit); None if it trained its whole "
        "budget. A stopped candidate's score is the best of the checkpoints it reached, and it is never "
        "the incumbent."
    )
    stop_rule: str | None = Field(description="The rule that stopped it (median or halving); None if none.")
    stop_reason: str | None = Field(
        description="Its best score where it stopped, and the cut and margin it fell below; None if none."
    )
    code: str | None = Field(description="The code as committed; None if the commit no longer holds it.")


class Curves(BaseModel):
    """A candidate's training curves, each downsampled to at most `max_points`."""

    file: str = Field(description="The candidate's workspace path.")
    available: list[str] = Field(description="Every curve the candidate has.")
    curves: dict[str, Series] = Field(description="The curves asked for.")
    downsampled: bool = Field(description="True if any curve had more points than max_points.")


class TracebackView(BaseModel):
    """Why a candidate failed, in its own words."""

    file: str = Field(description="The candidate's workspace path.")
    failed: bool = Field(description="False if the candidate trained and scored.")
    failure: FailureKind | None = Field(description="The named failure (the record's error.kind), or None.")
    failure_message: str = Field(description="One line about the failure; empty if none.")
    traceback: str = Field(description="The candidate's traceback; empty if none.")
    train_log: str = Field(description="Tail of the training log and the reward's own output.")


class TrajectoryView(BaseModel):
    """One recorded episode, with the fields asked for."""

    seed: int = Field(description="Its reset seed: a training seed, never a held-out evaluation seed.")
    length: int = Field(description="Steps the episode lasted.")
    stride: int = Field(description="The oracle kept every stride-th step of the episode (1: every step).")
    steps: list[int] = Field(description="Episode step number (from 1) of each value below.")
    fields: dict[str, list[float] | list[list[float]]] = Field(
        description="Per field, its value at each step in `steps`: a number for a scalar, a flat list "
        "otherwise; 'action' is the action the environment received."
    )


class TrajectoriesView(BaseModel):
    """A few training-distribution episodes of a candidate's best checkpoint."""

    file: str = Field(description="The candidate's workspace path.")
    layout: dict[str, list[int]] = Field(description="Every field the record holds, with its shape.")
    recorded_episodes: int = Field(description="Episodes the oracle recorded for this candidate.")
    episodes: list[TrajectoryView] = Field(description="The episodes asked for.")
    downsampled: bool = Field(description="True if any episode had more steps than max_steps.")


class FileSlice(BaseModel):
    """A range of lines of one workspace file."""

    path: str = Field(description="The file's workspace path.")
    start_line: int = Field(description="First line returned (1-based).")
    end_line: int = Field(description="Last line returned (inclusive); start_line - 1 if none.")
    total_lines: int = Field(description="Lines in the whole file.")
    text: str = Field(description="The lines, joined with their newlines.")
    truncated: bool = Field(description="True if lines were left out: ask again from end_line + 1.")
    line_cut: bool = Field(
        False, description="True if the last line is longer than 256 KB and was cut there."
    )


class ListedFile(BaseModel):
    """One file of the workspace."""

    path: str = Field(description="Workspace path.")
    bytes: int = Field(description="Size in bytes.")


class FileList(Page):
    """The workspace's files below a folder, sorted by path."""

    files: list[ListedFile] = Field(description="The files of this page.")
    links_skipped: int = Field(description="Symbolic links left out (never followed).")
    walk_capped: bool = Field(description="True if the walk stopped at 20,000 entries: narrow `under`.")


class SearchMatch(BaseModel):
    """One line that matched."""

    path: str = Field(description="Workspace path of the file.")
    line: int = Field(description="Line number (1-based).")
    text: str = Field(description="The line, cut to 300 characters.")


class SearchResult(Page):
    """Lines of workspace files that match a regular expression."""

    matches: list[SearchMatch] = Field(description="The matches of this page, by path and line.")
    files_scanned: int = Field(description="Text files searched.")
    files_skipped: int = Field(
        description="Files left out: over 2 MB (read them with read_file line ranges) or not UTF-8 text."
    )
    scan_capped: bool = Field(description="True if the scan stopped at its byte cap: narrow `under`.")


class LineageCandidate(BaseModel):
    """A candidate a commit holds, with its score."""

    round: int = Field(description="Round it was proposed in.")
    file: str = Field(description="Workspace path.")
    score: float | None = Field(description="Acceptance score; None if it failed.")


class LineageCommit(BaseModel):
    """One commit of the search tree."""

    commit: str = Field(description="Full commit hash.")
    parents: list[str] = Field(description="Parent hashes; two for a merge.")
    subject: str = Field(description="First line of the message.")
    heads: list[str] = Field(description="Branches whose newest commit this is.")
    files: list[str] = Field(description="Paths changed against the first parent.")
    round: int | None = Field(description="The round whose commit this is, if the host recorded it.")
    candidates: list[LineageCandidate] = Field(description="The candidates trained from this commit.")


class LineageView(Page):
    """Branches and commits of the workspace, oldest commit first."""

    bootstrap_sha: str = Field(description="The bootstrap commit; explore branches start here.")
    current_branch: str | None = Field(description="The checked-out branch.")
    branches: dict[str, str] = Field(description="Branch name to head commit.")
    commits: list[LineageCommit] = Field(description="The commits of this page.")


class DiffView(BaseModel):
    """A unified diff between two versions."""

    base: str = Field(description="The version compared from.")
    head: str = Field(description="The version compared to; 'working tree' for uncommitted files.")
    files: list[str] = Field(description="Paths that differ.")
    diff: str = Field(description="The unified diff text.")
    truncated: bool = Field(description="True if the diff was cut at the size cap: give a `path`.")


class CheckoutResult(BaseModel):
    """Where HEAD is now."""

    branch: str = Field(description="The checked-out branch.")
    created: bool = Field(description="True if the branch was created from the bootstrap commit.")
    head: str = Field(description="The branch's newest commit.")


class MergeResult(BaseModel):
    """A merge of an explore branch into main."""

    merged: str = Field(description="The branch that was folded in.")
    commit: str = Field(description="The merge commit on main.")


class WriteResult(BaseModel):
    """A file written into this round."""

    path: str = Field(description="Workspace path written.")
    bytes: int = Field(description="Size in UTF-8 bytes.")
    replaced: bool = Field(description="True if it overwrote an earlier version.")


class CommitResult(BaseModel):
    """The round's one commit."""

    round: int = Field(description="The round committed.")
    commit: str = Field(description="The commit's hash.")
    branch: str = Field(description="The branch it is on.")
    files: list[str] = Field(description="Paths the commit records.")
    state: Literal["evaluating"] = Field(description="The round's state now: the host evaluates it.")


class WaitResult(BaseModel):
    """What `wait_for_next_round` saw; get_round has the round itself."""

    advanced: bool = Field(description="True if the host published a later round (or ended the run).")
    waited_seconds: float
    round: int | None = Field(description="The round now published; None if there is none yet.")
    state: RoundStateName | None = Field(description="Its state.")
    finished: bool = Field(description="True once the run is over.")
