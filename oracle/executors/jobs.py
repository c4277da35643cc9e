"""What travels between the host and wherever a candidate trains: all plain data, each a model.

A `CandidateJob` (oracle/job.py) goes out; a `CandidateOutcome` (the result, the Rerun segments, the
policy if asked) comes back by value. The Ray executor's driver process and the host trade
`DriverMessage`s, one JSON line each, so that the host never imports ray and survives the driver's death.

With a stopping rule, a job's scoring points travel like its progress and the answers come back:

    worker --post Scored--> board actor --drain--> driver --Scored line--> host gate
    worker <--answer (blocks)-- board actor <--decide-- driver <--Answer line (stdin)-- host gate

The scores are the worker's clean scorer's; the reward worker, sandboxed without a network where the
oracle has namespaces, cannot reach the cluster to post one.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from oracle.job import CandidateJob  # re-exported: what travels out
from oracle.results import CandidateResult

_PLAIN = ConfigDict(frozen=True, extra="forbid", ser_json_bytes="base64", val_json_bytes="base64")


class Segment(BaseModel):
    """One whole .rrd segment file written by a remote learner or scorer."""

    model_config = _PLAIN

    name: str = Field(description="File name, unique across machines (time, entity, role, pid, count).")
    data: bytes


class CandidateOutcome(BaseModel):
    """Everything a remote evaluation returns by value; checkpoints and logs stay on the worker."""

    model_config = _PLAIN

    result: CandidateResult
    segments: list[Segment] = Field(default_factory=list)
    policy: bytes | None = Field(None, description="The kept policy's weights, when the job asked for them.")


# The Ray driver's reports to the host, in the order they happen.


class Connected(BaseModel):
    """The driver reached the cluster."""

    model_config = _PLAIN
    kind: Literal["connected"] = "connected"
    nodes: int
    cpus: float


class Unreachable(BaseModel):
    """The driver could not reach the cluster; the host may try again later."""

    model_config = _PLAIN
    kind: Literal["unreachable"] = "unreachable"
    message: str


class Started(BaseModel):
    """A worker began a job (attempt 1, or 2 after a dead worker)."""

    model_config = _PLAIN
    kind: Literal["started"] = "started"
    index: int
    attempt: int
    node: str
    pid: int


class Progressed(BaseModel):
    """Timesteps trained so far by a job."""

    model_config = _PLAIN
    kind: Literal["progress"] = "progress"
    index: int
    timesteps: int
    total: int


class Scored(BaseModel):
    """A gated job's scoring point, scored by the clean scorer on its worker; the job waits there until
    the host's gate answers (an `Answer` line on the driver's stdin)."""

    model_config = _PLAIN
    kind: Literal["scored"] = "scored"
    index: int
    point: int = Field(description="k, the point's place among the job's scoring points, from 0.")
    points: int = Field(description="P, the job's scoring points.")
    units: int = Field(description="What it had trained there, in the task's budget unit.")
    curve: list[float] = Field(description="The metric at points 0..k.")


class Retrying(BaseModel):
    """A job's worker died; the job runs once more, on another node where there is one."""

    model_config = _PLAIN
    kind: Literal["retrying"] = "retrying"
    index: int
    message: str


class Finished(BaseModel):
    """A job's outcome."""

    model_config = _PLAIN
    kind: Literal["finished"] = "finished"
    index: int
    outcome: CandidateOutcome


class Failed(BaseModel):
    """A job ended without an outcome: its worker died on the second attempt too (`killed`), or the
    oracle's own code failed on the worker (`internal`)."""

    model_config = _PLAIN
    kind: Literal["failed"] = "failed"
    index: int
    node: str
    failure: Literal["killed", "internal"]
    message: str
    traceback: str = ""
    seconds: float


class Cancelled(BaseModel):
    """The driver cancelled every job it had running and cleaned the workers' scratch dirs."""

    model_config = _PLAIN
    kind: Literal["cancelled"] = "cancelled"
    nodes_cleaned: int


DriverMessage = Annotated[
    Connected | Unreachable | Started | Progressed | Scored | Retrying | Finished | Failed | Cancelled,
    Field(discriminator="kind"),
]


class DriverRequest(BaseModel):
    """What the host sends the driver on its stdin first: the cluster and the jobs (by the host's index)."""

    model_config = _PLAIN

    address: str | None = Field(description="The cluster's address; None lets Ray find it (RAY_ADDRESS).")
    jobs: dict[int, CandidateJob]
    gated: bool = Field(
        False, description="A stopping rule is on: the jobs wait for `Answer`s at their points."
    )


class Answer(BaseModel):
    """The host's gate's answer at a job's scoring point: the lines after the request on the driver's stdin."""

    model_config = _PLAIN

    index: int
    point: int
    stop: bool
    rule: Literal["median", "halving"]
    reason: str | None = None
