"""The messages between the oracle's processes, one model each, used on both sides of every pipe.

    evaluate() --LearnerJob--> learner --LearnerEvent lines--> evaluate()
                               learner <--GateAnswer lines-- evaluate()     (a gated job only)
    learner --WorkerInit--> reward worker --WorkerFailure (when it fails)--> learner
    evaluate() --ScorerStart, then a ScoreRequest line per artefact--> scorer --ScorerEvent lines--> evaluate()

The scorer starts beside the learner and scores each artefact as the learner reports it; the end of its
stdin means training is over (it then records trajectories of the best checkpoint and says done). A
gated learner (`LearnerJob.gated`, the `--prune` rules) waits at each scoring point but the last
(`awaits` on the artefact's event) for one GateAnswer line: the oracle answers once the clean scorer
has scored that point and the trusted gate has decided. Nothing the reward worker writes reaches any of
these pipes: its output goes to its log file.

Every model forbids unknown fields, so a field renamed on one side fails at the first message instead of
reading as a default on the other. The reward worker is the one exception to "both sides": it imports
nothing of ours (it runs the candidate), so it reads WorkerInit as a plain JSON object, and
tests/test_oracle_messages.py checks that the keys it reads are this model's fields.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from oracle.errors import FailureKind
from oracle.limits import SandboxLimits
from oracle.recording import RecordingSpec
from oracle.results import Series, Trajectories


class Message(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


RewardBatch = Literal["rollout", "step"]
"""When the learner asks the reward worker for rewards: once per rollout (all its states in one batch,
at the rollout's end) or once per vectorised step."""


class LearnerJob(Message):
    """What the learner trains: one candidate's reward on the task's fixed configuration."""

    task: str
    code: str = Field(description="The candidate file's text; only the reward worker runs it.")
    filename: str = Field(description="The candidate's name, for its tracebacks.")
    seed: int
    profile: str
    timesteps: int = Field(ge=1, description="Training budget (the profile's, or the caller's override).")
    workdir: str = Field(description="Private directory for checkpoints, episode records and logs.")
    limits: SandboxLimits
    cpu: int | None = Field(
        None, description="CPU to pin the learner and its worker to; None: where it starts."
    )
    reward_batch: RewardBatch | None = Field(
        None,
        description="None: the algorithm's own choice, once per rollout for PPO (rewards are first read "
        "when the rollout ends) and once per step for DQN (it stores and learns from them as it acts).",
    )
    gated: bool = Field(
        False,
        description="Wait at each scoring point but the last for a GateAnswer line on stdin (a stopping "
        "rule is on); False: train the whole budget and read nothing more.",
    )


class Artefact(Message):
    """A file the learner wrote for the scorer, with the hash the scorer checks before reading it."""

    timesteps: int
    path: str
    sha256: str


class IsolationEvent(Message):
    event: Literal["isolation"] = "isolation"
    isolation: Literal["namespaces", "none"]


class ProgressEvent(Message):
    """A rollout ended (or `record_every` timesteps passed): the reward means since the last one."""

    event: Literal["progress"] = "progress"
    timesteps: int
    total: int
    means: dict[str, float] = Field(description="gpt_reward and rew_<term>: per-step means.")


class CheckpointEvent(Artefact):
    event: Literal["checkpoint"] = "checkpoint"
    awaits: bool = Field(False, description="The learner waits for a GateAnswer before training on.")


class EpisodeEvent(Artefact):
    """A training episode ended; its record is the metric's input (tasks scored on training episodes)."""

    event: Literal["episode"] = "episode"
    awaits: bool = Field(False, description="The learner waits for a GateAnswer before training on.")


class GateAnswer(Message):
    """The oracle's answer at a scoring point of a gated learner: train on, or stop training now."""

    stop: bool
    cpu: int | None = Field(
        None, description="Train on pinned to this CPU, with the reward worker (the executor moved it)."
    )


class DoneEvent(Message):
    event: Literal["done"] = "done"
    series: dict[str, Series]
    log: list[str]
    timesteps: int
    reward_seconds: float = Field(description="Wall time the learner waited for the reward worker.")
    reward_batch: RewardBatch = Field(
        description="How the rewards were asked for (the job's or the default)."
    )
    stopped: bool = Field(False, description="Training ended early, at the gate's answer.")
    worker_cpu_seconds: float = Field(
        0.0, description="CPU time of the reward worker's processes that the learner does not reap."
    )


class FailedEvent(Message):
    event: Literal["failed"] = "failed"
    kind: FailureKind
    message: str
    traceback: str = ""
    series: dict[str, Series] = Field(default_factory=dict)
    log: list[str] = Field(default_factory=list)
    timesteps: int = 0
    worker_cpu_seconds: float = 0.0


LearnerEvent = Annotated[
    IsolationEvent | ProgressEvent | CheckpointEvent | EpisodeEvent | DoneEvent | FailedEvent,
    Field(discriminator="event"),
]
LEARNER_EVENT: TypeAdapter[LearnerEvent] = TypeAdapter(LearnerEvent)


class WorkerInit(Message):
    """The reward worker's first message: the candidate and the layout of the state rows to come."""

    code: str
    filename: str
    fields: list[tuple[str, int, list[int]]] = Field(description="(name, size, shape) of each state field.")
    action_shape: list[int]
    progress_fd: int = Field(description="A shared 8-byte counter: states done in the current batch.")
    uid: int | None = Field(description="User to drop to (namespaces sandbox), or None to stay.")
    gid: int | None
    workdir: str


class WorkerFailure(Message):
    """Why the worker stopped, as it reports it. Only the kinds a candidate can cause are accepted: the
    oracle's own (timeout, killed, internal) are decided by the learner, never claimed by the worker."""

    kind: Literal["syntax", "contract", "exception", "memory"]
    message: str
    traceback: str = ""
    row: int | None = Field(None, description="The state of the batch it failed on, if any.")


class ScorerStart(Message):
    """The clean scorer's first line: what it scores with, and where to record."""

    task: str
    episodes: int = Field(ge=1, description="Held-out episodes per checkpoint.")
    cpu: int | None = None
    recording: RecordingSpec | None = None
    on_records: bool = Field(
        False,
        description="Score training-episode records (a task scored on them), not checkpoints; the last "
        "checkpoint is still drawn.",
    )
    trajectories: TrajectoryRequest | None = Field(
        None, description="Training-distribution episodes to record with the best checkpoint, if any."
    )


class ScoreRequest(Artefact):
    """One artefact for the scorer, as the learner reported it: scored at once if it is what the task
    is scored on (a checkpoint, or a record), kept for drawing otherwise."""

    kind: Literal["checkpoint", "record"]


class TrajectoryRequest(Message):
    """Which training-distribution episodes the scorer records with the best checkpoint's policy."""

    seed: int = Field(description="The run's training seed: the first reset seed.")
    episodes: int = Field(ge=1)
    max_values: int = Field(ge=1, description="Most numbers kept per candidate.")
    held_out: int = Field(ge=1, description="Held-out episodes per checkpoint: their seeds are skipped.")


class TrajectoriesEvent(Message):
    event: Literal["trajectories"] = "trajectories"
    trajectories: Trajectories


class ScoredEvent(Message):
    event: Literal["scored"] = "scored"
    timesteps: int
    value: float


class ScorerDoneEvent(Message):
    event: Literal["done"] = "done"


class ScorerFailedEvent(Message):
    event: Literal["failed"] = "failed"
    traceback: str


ScorerEvent = Annotated[
    ScoredEvent | TrajectoriesEvent | ScorerDoneEvent | ScorerFailedEvent, Field(discriminator="event")
]
SCORER_EVENT: TypeAdapter[ScorerEvent] = TypeAdapter(ScorerEvent)
