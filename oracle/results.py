"""What the oracle returns for one candidate. Written only by the trusted side."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from oracle.errors import FailureKind


class Series(BaseModel):
    """One curve over training: values at the given timesteps."""

    model_config = ConfigDict(frozen=True)

    timesteps: list[int] = Field(default_factory=list)
    values: list[float] = Field(default_factory=list)


class TrajectoryField(BaseModel):
    """One named part of a packed trajectory row."""

    model_config = ConfigDict(frozen=True)

    name: str = Field(description="A state field of the task, or 'action'.")
    shape: list[int] = Field(description="Its shape; [] for a scalar.")


class TrajectoryEpisode(BaseModel):
    """One episode of the best checkpoint's policy, from a training-distribution reset."""

    model_config = ConfigDict(frozen=True)

    seed: int = Field(description="The reset seed: a training seed, never a held-out evaluation seed.")
    length: int = Field(description="Steps the episode lasted.")
    stride: int = Field(description="Every stride-th step was kept (1: all).")
    steps: list[int] = Field(description="Episode step numbers of the kept rows, from 1.")
    rows: list[list[float]] = Field(description="Per kept step: the state fields then the action, packed.")


class Trajectories(BaseModel):
    """A few training-distribution episodes of a scored policy, states and actions per step."""

    model_config = ConfigDict(frozen=True)

    layout: list[TrajectoryField] = Field(description="How each row is packed, in order.")
    episodes: list[TrajectoryEpisode] = Field(default_factory=list)


class CandidateError(BaseModel):
    """Why a candidate has no score."""

    model_config = ConfigDict(frozen=True)

    kind: FailureKind = Field(description="Named failure.")
    message: str = Field(description="One line: what went wrong.")
    traceback: str = Field("", description="The candidate's own traceback, where there is one.")


class CandidateResult(BaseModel):
    """Score, per-term curves and failure of one candidate reward trained once."""

    task: str
    file: str = Field(
        description="The candidate's name as given to the oracle (e.g. iteration_001/reward1.py)."
    )
    seed: int
    profile: str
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
    error: CandidateError | None = None
    train_log: str = Field("", description="Tail of the training log and of the reward's own output.")
    code_sha: str = Field(description="Hash of the normalised code (comments and formatting removed).")
    seconds: float = Field(description="Wall time of this evaluation (0 work for a duplicate).")
    train_seconds: float = Field(0.0, description="Wall time of the learner process (start-up and training).")
    score_seconds: float = Field(
        0.0,
        description="Wall time of scoring after training ended (the last checkpoint, the trajectories); "
        "the checkpoints before it are scored beside training, as they are saved.",
    )
    reward_seconds: float = Field(
        0.0,
        description="Wall time of training spent waiting for the candidate's rewards (the sandboxed "
        "worker's round trips, its own compute_reward calls included).",
    )
    timesteps: int = Field(0, description="Timesteps trained before the run ended or failed.")
    trained: int = Field(
        0,
        description="What it cost in the task's budget unit: timesteps trained, or training episodes "
        "finished for a task budgeted in episodes (traffic); 0 for a duplicate.",
    )
    cpu_seconds: float = Field(
        0.0,
        description="CPU time (user + system) of its processes: learner, reward worker and scorer; 0 for "
        "a duplicate.",
    )
    score_cpu_seconds: float = Field(0.0, description="The scorer's part of cpu_seconds.")
    stopped_at: int | None = Field(
        None,
        description="Where a stopping rule ended its training, in the budget unit (the scoring point "
        "it reached last); None if it trained its whole budget.",
    )
    stop_rule: str | None = Field(None, description="The rule that stopped it (median or halving), or None.")
    stop_reason: str | None = Field(
        None, description="Its best score there, and the cut and margin it fell below; None if not stopped."
    )
    best_checkpoint: int | None = Field(None, description="Timestep of the checkpoint that gave the score.")
    isolation: str = Field("", description="How the reward worker was sandboxed: namespaces or none.")
    duplicate: bool = Field(False, description="True when this code was scored before and not retrained.")
    trajectories: Trajectories | None = Field(
        None, description="Training-distribution episodes of the best checkpoint; None if none were recorded."
    )
    executor: str = Field(
        "local", description="Where it was trained: `local`, or `ray:<node id>` for a node of a Ray cluster."
    )
    duplicate_of: str | None = Field(
        None, description="For a duplicate: the earlier candidate whose result it copies (the host fills it)."
    )

    @property
    def ok(self) -> bool:
        return self.error is None and self.score is not None
