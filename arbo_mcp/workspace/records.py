"""The records the host writes and the server serves: one observation line per round, and round.json.

The candidate record mirrors the oracle's `CandidateResult` field for field, so the host copies a result
in with `CandidateRecord.model_validate(result.model_dump())`; it is defined here rather than imported
because the agent-facing server must never import `oracle`. Field names follow the method's published
prompts, so its instruction texts read these lines unchanged.
"""

from __future__ import annotations

from typing import Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, model_validator

from arbo_mcp.shared.usage_line import TokenUsage
from arbo_mcp.shared.vocabulary import FailureKind, Mode

Decision = Literal["accepted", "rejected", "no_commit"]
RoundStateName = Literal["proposing", "evaluating", "done"]
EventKind = Literal[
    "dropped_beyond_n_max",
    "dropped_beyond_budget",
    "invalid_commit",
    "mirror_restored",
    "log_repaired",
    "agent_timeout",
    "agent_error",
    "log_restored",
    "journal_restored",
    "cache_entry_rejected",
    "setid_cleared",
]
"""Things the host did or saw in a round besides training candidates."""

_SHA = r"^[0-9a-f]{40}([0-9a-f]{24})?$"

# Curves and metrics can hold NaN or infinities right before a failure; plain JSON has no spelling for
# them, so they are written as the strings "NaN" / "Infinity" and read back as floats.
_RECORD = ConfigDict(frozen=True, extra="forbid", ser_json_inf_nan="strings")


class Series(BaseModel):
    """One curve over training: values at the given timesteps."""

    model_config = _RECORD

    timesteps: list[int] = Field(default_factory=list, description="Training timesteps of the points.")
    values: list[float] = Field(default_factory=list, description="Curve values, one per timestep.")

    def downsample(self, max_points: int) -> Series:
        """At most `max_points` (>= 2) evenly spaced points, always keeping the first and the last."""
        n = len(self.values)
        if n <= max_points:
            return self
        picks = sorted({round(i * (n - 1) / (max_points - 1)) for i in range(max_points)})
        return Series(
            timesteps=[self.timesteps[i] for i in picks] if len(self.timesteps) == n else [],
            values=[self.values[i] for i in picks],
        )


class TrajectoryField(BaseModel):
    """One named part of a packed trajectory row."""

    model_config = _RECORD

    name: str = Field(description="A state field of the task (as in env.py), or 'action'.")
    shape: list[int] = Field(description="Its shape; [] for a scalar.")


class TrajectoryEpisode(BaseModel):
    """One episode of the best checkpoint's policy, reset from the training distribution."""

    model_config = _RECORD

    seed: int = Field(description="The reset seed: a training seed, never a held-out evaluation seed.")
    length: int = Field(description="Steps the episode lasted.")
    stride: int = Field(description="Every stride-th step was kept (1: every step).")
    steps: list[int] = Field(description="Episode step numbers of the kept rows, from 1.")
    rows: list[list[float]] = Field(description="Per kept step: the state fields, then the action, packed.")


class Trajectories(BaseModel):
    """A few training-distribution episodes of a scored policy: the named state and the action per step."""

    model_config = _RECORD

    layout: list[TrajectoryField] = Field(description="How each row is packed, in order.")
    episodes: list[TrajectoryEpisode] = Field(default_factory=list, description="The recorded episodes.")


class CandidateError(BaseModel):
    """Why a candidate has no score."""

    model_config = _RECORD

    kind: FailureKind = Field(
        description="Named failure: syntax, contract, exception, nan_reward, timeout, memory, killed or internal."
    )
    message: str = Field(description="One line: what went wrong.")
    traceback: str = Field("", description="The candidate's own traceback, where there is one.")


class CandidateRecord(BaseModel):
    """One trained candidate of a round: score, per-term curves and failure (the oracle's result)."""

    model_config = _RECORD

    file: str = Field(description="The candidate's path in the workspace, e.g. iteration_001/reward1.py.")
    score: float | None = Field(
        description="Acceptance metric of the best checkpoint; None if the candidate failed."
    )
    metrics: dict[str, float] = Field(
        default_factory=dict,
        description="<acceptance>_{mean,min,max,final} over checkpoints; gpt_reward_* and rew_<term>_* over rollouts.",
    )
    series: dict[str, Series] = Field(
        default_factory=dict,
        description="gpt_reward and rew_<term>: per-rollout means over training timesteps; <acceptance>: per checkpoint.",
    )
    error: CandidateError | None = Field(None, description="The named failure, or None if it trained.")
    train_log: str = Field("", description="Tail of the training log and of the reward's own output.")
    code_sha: str = Field(description="Hash of the normalised code (comments and formatting removed).")
    seconds: float = Field(description="Wall time of this evaluation (near 0 for a duplicate).")
    duplicate: bool = Field(
        False,
        description="True when the same normalised code was scored before: the score is copied, not retrained.",
    )
    duplicate_of: str | None = Field(
        None,
        description="For a duplicate: the earlier candidate (workspace path) whose result it copies.",
    )
    task: str = Field("", description="Task id the candidate was trained on.")
    seed: int | None = Field(None, description="Training seed fixed by the host.")
    profile: str = Field("", description="Budget profile of the training run.")
    train_seconds: float = Field(0.0, description="Wall time of the learner process.")
    score_seconds: float = Field(
        0.0,
        description="Wall time of scoring after training ended; the checkpoints before the last are scored "
        "beside training, as they are saved.",
    )
    reward_seconds: float = Field(
        0.0,
        description="Part of train_seconds spent waiting for the reward's values: its compute_reward calls "
        "in the sandbox, and their transfer.",
    )
    timesteps: int = Field(0, description="Timesteps trained before the run ended or failed.")
    trained: int = Field(
        0,
        description="What it cost in the task's budget unit: timesteps trained, or training episodes for a "
        "task budgeted in episodes; 0 for a duplicate.",
    )
    cpu_seconds: float = Field(
        0.0, description="CPU time of its processes (learner, reward worker, scorer); 0 for a duplicate."
    )
    score_cpu_seconds: float = Field(0.0, description="The scorer's part of cpu_seconds.")
    stopped_at: int | None = Field(
        None,
        description="Where a stopping rule (--prune) ended its training, in the budget unit; None if it "
        "trained its whole budget. A stopped candidate's score is the best of the checkpoints it reached.",
    )
    stop_rule: str | None = Field(
        None, description="The rule that stopped it: median or halving; None if none."
    )
    stop_reason: str | None = Field(
        None, description="Its best score where it stopped, and the cut and margin it fell below."
    )
    best_checkpoint: int | None = Field(None, description="Timestep of the checkpoint that gave the score.")
    isolation: str = Field("", description="How the reward worker was sandboxed: namespaces or none.")
    trajectories: Trajectories | None = Field(
        None,
        description="A few training-distribution episodes of the best checkpoint (states and actions per "
        "step); None when the task records none or the candidate failed.",
    )
    executor: str = Field(
        "local", description="Where it was trained: `local`, or `ray:<node id>` for a node of a Ray cluster."
    )

    @property
    def ok(self) -> bool:
        return self.error is None and self.score is not None

    @property
    def fully_trained(self) -> bool:
        """Scored on its whole profile: no failure, and no stopping rule (--prune) ended it early. Only
        such a candidate counts in a round's `reward`, its acceptance and the incumbent."""
        return self.ok and self.stopped_at is None


class Raw(BaseModel):
    """The round's candidates, one record each, in file order."""

    model_config = _RECORD

    candidates: list[CandidateRecord] = Field(
        default_factory=list, description="Every trained candidate of the round, failed ones included."
    )


class HostEvent(BaseModel):
    """Something the host did or saw in the round besides training, e.g. a dropped file."""

    model_config = _RECORD

    kind: EventKind = Field(description="What happened.")
    message: str = Field(description="One sentence about it, for the agent to read.")
    file: str | None = Field(None, description="The workspace path concerned, where there is one.")


class Observation(BaseModel):
    """One line of observations.jsonl: one round, its decision and every candidate's result."""

    model_config = _RECORD

    round: int = Field(ge=1, description="Round number, from 1.")
    mode: Mode = Field(
        description="Steering prompt of the round: explore or exploit; none under the schedule `none`."
    )
    decision: Decision = Field(
        description="accepted (the incumbent improved: `reward` beats it), rejected, or no_commit (the agent "
        "committed nothing)."
    )
    reward: float | None = Field(
        description="The round's best acceptance value over its fully trained candidates (scored, and not "
        "stopped early by --prune: a stopped candidate's score is of a partial training and never counts "
        "here); None if none of them scored."
    )
    commit: str | None = Field(None, pattern=_SHA, description="The round's commit; None for no_commit.")
    branch: str | None = Field(None, description="Branch the round's commit is on; None for no_commit.")
    parent: str | None = Field(
        None, pattern=_SHA, description="First parent of the round's commit; None for no_commit."
    )
    samples_used: int = Field(
        ge=0, description="Samples (trained candidates) spent so far, this round included."
    )
    attempts_used: int = Field(ge=1, description="Attempts (rounds) spent so far, this round included.")
    raw: Raw = Field(default_factory=Raw, description="The candidates of this round.")
    events: list[HostEvent] = Field(
        default_factory=list, description="Host events of the round: dropped files, restored mirror, ..."
    )
    tokens: TokenUsage | None = Field(None, description="Token usage of the proposer, if reported.")
    prev_sha256: str = Field(
        "",
        pattern=r"^([0-9a-f]{64})?$",
        description="SHA-256 (hex) of the previous line's bytes, or the genesis value on line 1; set by the host's log.",
    )

    def condensed(self, max_points: int = 20, max_chars: int = 4000) -> Observation:
        """This line cut to a bounded size, for round.json's `last_round`: every curve to `max_points`
        points, each traceback and training log to its last `max_chars` characters."""

        def tail(text: str) -> str:
            return text if len(text) <= max_chars else "..." + text[-max_chars:]

        candidates = [
            c.model_copy(
                update={
                    "series": {name: s.downsample(max_points) for name, s in c.series.items()},
                    "train_log": tail(c.train_log),
                    "error": None
                    if c.error is None
                    else c.error.model_copy(update={"traceback": tail(c.error.traceback)}),
                }
            )
            for c in self.raw.candidates
        ]
        return self.model_copy(update={"raw": Raw(candidates=candidates)})

    @model_validator(mode="after")
    def _consistent(self) -> Observation:
        if self.decision == "no_commit" and (self.commit is not None or self.raw.candidates):
            raise ValueError("a no_commit round has no commit and no candidates")
        if self.decision != "no_commit" and self.commit is None:
            raise ValueError(f"an {self.decision} round names its commit")
        if self.decision == "accepted" and self.reward is None:
            raise ValueError("an accepted round has a reward")
        return self


class Incumbent(BaseModel):
    """The highest-scoring fully trained candidate so far (never one a stopping rule ended early)."""

    model_config = _RECORD

    file: str = Field(description="Workspace path of the candidate, e.g. iteration_003/reward2.py.")
    score: float = Field(description="Its acceptance score.")
    commit: str = Field(pattern=_SHA, description="The commit that holds it.")


class CandidateProgress(BaseModel):
    """How far one candidate's training has come while its round evaluates."""

    model_config = _RECORD

    file: str = Field(description="The candidate's workspace path.")
    done: int = Field(ge=0, description="Timesteps trained so far.")
    total: int = Field(ge=1, description="Timesteps it trains in all.")


class RoundState(BaseModel):
    """`.arbo/round.json`: the round the host has published, written only by the host."""

    model_config = _RECORD

    round: int = Field(ge=1, description="Round number, from 1.")
    mode: Mode = Field(
        description="explore: a new explore/<name> branch from bootstrap; exploit: main; none: no "
        "steering (the schedule `none`), any branch."
    )
    steering_prompt: str = Field(
        description="The full steering prompt text for this round; empty under the schedule `none`."
    )
    state: RoundStateName = Field(
        description="proposing (the agent may write and commit), evaluating (the host trains), done (run over)."
    )
    candidate_dir: str = Field(
        pattern=r"^iteration_\d{3,}$", description="This round's candidate folder, relative to the workspace."
    )
    n_max: int = Field(
        ge=1, description="Most candidate files a round may hold; files beyond it are dropped."
    )
    samples_used: int = Field(ge=0, description="Samples spent before this round.")
    samples_max: int = Field(ge=1, description="Sample budget of the whole run.")
    attempts_used: int = Field(ge=0, description="Attempts spent before this round.")
    attempts_max: int = Field(ge=1, description="Attempt budget of the whole run.")
    trained_used: int | None = Field(
        None,
        ge=0,
        description="Training the run's candidates spent before this round, in the task's budget unit "
        "(timesteps, or training episodes for a task budgeted in episodes); None where the agent is shown "
        "no results (history none: what a candidate trained says whether it failed or was stopped).",
    )
    train_max: int | None = Field(
        None,
        ge=1,
        description="Training budget of the whole run (--train-budget), in the same unit: no round opens "
        "once trained_used reaches it; None when the run has none.",
    )
    bootstrap_sha: str = Field(pattern=_SHA, description="The bootstrap commit; explore branches start here.")
    incumbent: Incumbent | None = Field(
        None, description="Best candidate so far; None until one is accepted."
    )
    deadline: AwareDatetime | None = Field(
        None, description="When the host stops waiting for this round's commit (UTC); None for no limit."
    )
    last_round: Observation | None = Field(
        None,
        description="Under the history `no-observations` only: the previous round's observation line "
        "(curves cut to a few points, logs to their tails), the one past round the agent may read. "
        "None in every other history (whose server summarises the last round from the log), and before "
        "round 2.",
    )
    progress: list[CandidateProgress] = Field(
        default_factory=list,
        description="While the round evaluates: each candidate's training so far, rewritten by the host "
        "every few seconds; empty otherwise.",
    )

    @model_validator(mode="after")
    def _within_budget(self) -> RoundState:
        if self.samples_used > self.samples_max or self.attempts_used > self.attempts_max:
            raise ValueError("the round's budget counts exceed their maxima")
        return self
