"""The one value a candidate's evaluation takes: `CandidateJob`, built by the host, run by an executor.

`oracle.evaluate(job)` trains and scores it here; the executors hand the same job to `evaluate` on a CPU
of their choosing (`cpu`), on this machine or on a Ray worker (where it travels as JSON).
"""

from __future__ import annotations

from collections.abc import Callable

from pydantic import BaseModel, ConfigDict, Field

from oracle.limits import SandboxLimits
from oracle.recording import RecordingSpec

Progress = Callable[[str, int, int], None]
"""progress(file, timesteps done, timesteps total), called from the thread that runs the candidate."""


class CandidateJob(BaseModel):
    """One candidate's training and scoring, as `oracle.evaluate` takes it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    task_id: str = Field(description="Registered task id.")
    code: str = Field(description="The candidate reward's source, as committed.")
    file: str = Field(description="The candidate's name, e.g. iteration_001/reward1.py.")
    seed: int = Field(description="Training seed fixed by the host.")
    profile: str = Field(description="Budget profile of the task.")
    timesteps: int | None = Field(
        None, ge=1, description="Overrides the profile's training budget (checkpoints and episodes stay)."
    )
    limits: SandboxLimits = Field(default_factory=SandboxLimits, description="The reward worker's limits.")
    recording: RecordingSpec | None = Field(
        None, description="Where the candidate's Rerun segments go (a path where `evaluate` runs)."
    )
    keep_policy: str | None = Field(
        None, description="Path to keep the best policy's weights at, or None to keep none."
    )
    cpu: int | None = Field(
        None,
        description="CPU to pin the candidate's processes to; None: the one the learner starts on. "
        "Executors set it for each job they run.",
    )


def profile_label(profile: str, timesteps: int | None, profile_timesteps: int) -> str:
    """The profile a result is stored under: a custom budget is another profile to results and the cache."""
    return profile if timesteps in (None, profile_timesteps) else f"{profile}-{timesteps}"
