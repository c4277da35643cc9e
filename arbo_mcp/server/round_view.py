"""What `get_round` (and the resource `arbo://round/current`) answer: the published round with a sense of
time: how much budget is left, how far this round's training has come, whether the run is over, and the
last round where the run's history allows it.

round.json is the host's record; the view adds what follows from it (`rounds_left`, `samples_left`,
`finished`, and `train_left` where results are shown) and, under the histories that serve the observation log, a summary of the log's last line.
Its `last_round` field depends on the variant, and so does the model: the full line under
`no-observations` (the one past round that history shows), a summary under `full` and `no-belief`, and
no field at all under the retrieval histories, whose observations come only through `retrieve_history`.
Under `none` (the IID control) the round has no incumbent, no training progress and no training spent
either (`RoundWithoutResults`): nothing in it depends on an earlier round's result (what a candidate
trained depends on whether it failed or was stopped).
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, Field

from arbo_mcp.server.history import HistoryIndex
from arbo_mcp.workspace import (
    CandidateProgress,
    Decision,
    FailureKind,
    Incumbent,
    Mode,
    Observation,
    RoundState,
    RoundStateName,
)
from arbo_mcp.workspace.variants import Variant

__all__ = ["RoundView", "RoundWithoutResults", "round_view", "view_model"]


class RoundWithoutResults(BaseModel):
    """The published round: mode, steering, state, budget used and left (history none: no incumbent, no
    training progress, nothing of an earlier round)."""

    round: int = Field(description="Round number, from 1.")
    mode: Mode = Field(description="explore, exploit, or none (no steering).")
    state: RoundStateName = Field(
        description="proposing (write and commit), evaluating (the host trains), done (run over)."
    )
    finished: bool = Field(description="True once the run is over: no round follows.")
    steering_prompt: str = Field(description="This round's steering prompt; empty without steering.")
    candidate_dir: str = Field(description="This round's candidate folder.")
    n_max: int = Field(description="Most candidate files this round may hold.")
    samples_used: int = Field(description="Samples spent before this round.")
    samples_max: int = Field(description="Sample budget of the whole run (one sample per candidate file).")
    samples_left: int = Field(description="Samples not spent yet, this round's included.")
    attempts_used: int = Field(description="Rounds spent before this round.")
    attempts_max: int = Field(description="Round budget of the whole run, rounds without a commit included.")
    rounds_left: int = Field(
        description="Rounds still to play at most, this one included (a training budget, where the run "
        "has one, may end it sooner); 0 once finished."
    )
    bootstrap_sha: str = Field(description="The bootstrap commit; explore branches start here.")
    deadline: datetime | None = Field(description="When the host stops waiting for this round's commit.")


class RoundView(RoundWithoutResults):
    """The published round: mode, steering, state, budget used and left, incumbent, training progress."""

    incumbent: Incumbent | None = Field(
        description="Best fully trained candidate so far (file, score, commit); None yet. A candidate a "
        "stopping rule ended early is never the incumbent."
    )
    progress: list[CandidateProgress] = Field(
        description="While evaluating: timesteps trained so far per candidate, every few seconds."
    )
    trained_used: int | None = Field(
        description="Training spent before this round by the run's candidates, in the task's budget unit "
        "(timesteps, or training episodes for a task budgeted in episodes); None from a host that did not "
        "record it."
    )
    train_max: int | None = Field(
        description="Training budget of the whole run in that unit; no round opens once it is spent. None "
        "without one."
    )
    train_left: int | None = Field(
        description="train_max minus trained_used (0 once spent): this round trains all its candidates "
        "whatever is left; None without a training budget."
    )


class CandidateLine(BaseModel):
    """One candidate of the last round."""

    file: str = Field(description="Workspace path, e.g. iteration_003/reward2.py.")
    score: float | None = Field(description="Acceptance score; None if it failed.")
    failure: FailureKind | None = Field(description="The named failure, or None.")
    stopped_at: int | None = Field(
        description="Where a stopping rule ended its training (budget unit): its score is then of a "
        "partial curve; None if it trained its whole budget."
    )


class LastRound(BaseModel):
    """The last recorded round, summarised; the history tools have the rest."""

    round: int = Field(description="Its number.")
    mode: Mode = Field(description="Its steering.")
    decision: Decision = Field(description="accepted, rejected or no_commit.")
    best_score: float | None = Field(description="Its best candidate's score; None if none scored.")
    candidates: list[CandidateLine] = Field(description="Every candidate it trained, in file order.")


class RoundViewWithSummary(RoundView):
    """The published round (as RoundView), with the last recorded round summarised (histories full and
    no-belief)."""

    last_round: LastRound | None = Field(description="The last recorded round; None before round 2.")


class RoundViewWithLine(RoundView):
    """The published round (as RoundView), with the previous round's observation line (history
    no-observations)."""

    last_round: dict[str, Any] | None = Field(
        description="The previous round's observation line, curves cut to a few points and logs to their "
        "tails (fields as in the prompt); None before round 2."
    )


def view_model(variant: Variant) -> type[RoundWithoutResults]:
    """The model `get_round` answers with under `variant`."""
    if not variant.results_shown:
        return RoundWithoutResults
    if variant.bounded_context:
        return RoundViewWithLine
    if variant.history_tools:
        return RoundViewWithSummary
    return RoundView


def round_view(state: RoundState, variant: Variant, history: HistoryIndex) -> RoundWithoutResults:
    """`state` as the agent reads it under `variant`, the log's last line summarised where it is served."""
    finished = state.state == "done"
    samples_left = state.samples_max - state.samples_used
    rounds_left = 0 if finished else max(0, min(state.attempts_max - state.attempts_used, samples_left))
    model = view_model(variant)
    withheld = (
        {"last_round"}
        if issubclass(model, RoundView)
        else {"last_round", "incumbent", "progress", "trained_used", "train_max"}
    )
    fields = state.model_dump(exclude=withheld)
    fields |= {"finished": finished, "samples_left": samples_left, "rounds_left": rounds_left}
    if issubclass(model, RoundView):
        known = state.train_max is not None and state.trained_used is not None
        left = max(0, state.train_max - state.trained_used) if known else None
        fields["train_left"] = left
    if model is RoundViewWithLine:
        line = state.last_round
        fields["last_round"] = line.model_dump(mode="json") if line is not None else None
    elif model is RoundViewWithSummary:
        observations = history.observations()
        fields["last_round"] = _summary(observations[-1]) if observations else None
    return model(**fields)


def _summary(o: Observation) -> LastRound:
    return LastRound(
        round=o.round,
        mode=o.mode,
        decision=o.decision,
        best_score=o.reward,
        candidates=[
            CandidateLine(
                file=c.file, score=c.score, failure=c.error.kind if c.error else None, stopped_at=c.stopped_at
            )
            for c in o.raw.candidates
        ],
    )
