"""`retrieve_history(query, k)`: the history tool of the retrieval variants, over `retrieval_rank.py`.

The corpus is every candidate of the observations mirror (the server reads it; the read tools refuse
it in these variants); a document's text is the candidate's committed code and the `analysis.md` of
its round's commit, read from git once per candidate and kept while the mirror does not change.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Annotated, Literal

from mcp.server.mcpserver import Context, MCPServer
from pydantic import BaseModel, Field

from arbo_mcp.server.history import HistoryIndex, Row
from arbo_mcp.server.offer import tool_registrar
from arbo_mcp.server.reads import READ_ONLY
from arbo_mcp.server.retrieval_rank import RECENCY_DECAY, TfidfIndex, rank_embed, rank_ga
from arbo_mcp.server.state import RunState, lifespan_state
from arbo_mcp.workspace import (
    CandidateError,
    Decision,
    Mode,
    RoundFileError,
    Series,
    WorkspaceError,
    WorkspaceRepo,
    read_round,
)
from arbo_mcp.workspace.variants import Variant

CURVE_POINTS = 50
"""Points per curve in a retrieved observation."""

FORMULAS = {
    "embed": "similarity = cosine of the TF-IDF embeddings of the query and of the candidate's code + "
    "its round's analysis.md (tf = 1 + ln count, idf = ln((1 + N) / (1 + df)) + 1, unit vectors); the k "
    "most similar are returned.",
    "ga": "rank = norm(recency) + norm(importance) + norm(relevance), the Generative Agents rule: recency "
    f"= {RECENCY_DECAY} ** (current round - the candidate's round), importance = its score (a failed "
    "candidate counts as the lowest score), relevance = the TF-IDF cosine of the query and its code + "
    "analysis.md, and norm(x) = (x - min) / (max - min) over every past candidate (0 if all are equal).",
}

_DESCRIPTIONS = {
    "embed": "The k past candidates (code, score, curves, failure, their round's analysis) whose code and "
    "analysis read most like `query`, words or code: the only way to see past results in this run.\n\n",
    "ga": "The k past candidates (code, score, curves, failure, their round's analysis) ranked by recency, "
    "score and relevance to `query` (words or code; empty ranks by recency and score): the only way to see "
    "past results in this run.\n\n",
}


class RetrievedObservation(BaseModel):
    """One past candidate as the observations record it, with why the retriever chose it."""

    round: int = Field(description="Round it was proposed in.")
    mode: Mode = Field(description="The round's steering: explore, exploit or none.")
    decision: Decision = Field(description="The round's decision: accepted or rejected.")
    branch: str | None = Field(description="Branch of the round's commit.")
    commit: str | None = Field(description="The round's commit.")
    file: str = Field(description="Workspace path, e.g. iteration_003/reward2.py.")
    score: float | None = Field(description="Acceptance score; None if it failed.")
    metrics: dict[str, float] = Field(
        description="Summaries of the acceptance metric, the reward and each term."
    )
    series: dict[str, Series] = Field(
        description=f"Its curves over training, each cut to {CURVE_POINTS} points."
    )
    error: CandidateError | None = Field(description="The named failure with its traceback, or None.")
    train_log: str = Field(description="Tail of the training log.")
    code_sha: str = Field(description="Hash of the normalised code.")
    duplicate: bool = Field(description="True if the same code was scored before.")
    code: str | None = Field(description="The code as committed; None if the commit no longer holds it.")
    analysis: str | None = Field(description="analysis.md as committed with the round; None if none.")
    similarity: float = Field(description="Cosine of the TF-IDF embeddings of the query and code + analysis.")
    recency: float | None = Field(description="GA only: the normalised recency term.")
    importance: float | None = Field(description="GA only: the normalised importance (score) term.")
    relevance: float | None = Field(description="GA only: the normalised relevance term.")
    rank_score: float = Field(description="What the ranking sorted by: similarity, or the GA sum.")


class Retrieval(BaseModel):
    """What the retriever selected."""

    retriever: Literal["embed", "ga"] = Field(description="embed (similarity) or ga (Generative Agents).")
    formula: str = Field(description="Exactly how the observations were ranked.")
    pool: int = Field(description="How many past candidates were ranked.")
    observations: list[RetrievedObservation] = Field(description="The k selected, best first.")


@dataclass
class _Corpus:
    key: tuple = ()
    rows: list[Row] = field(default_factory=list)
    index: TfidfIndex = field(default_factory=lambda: TfidfIndex([]))
    code: dict[str, str | None] = field(default_factory=dict)
    analysis: dict[str, str | None] = field(default_factory=dict)


class Retriever:
    """The corpus of one server, rebuilt when the mirror changes; texts read from git once each."""

    def __init__(self, history: HistoryIndex):
        self.history = history
        self._corpus = _Corpus()

    def corpus(self, state: RunState) -> _Corpus:
        rows = self.history.rows()
        key = tuple((row.round, row.record.file, row.observation.commit) for row in rows)
        corpus = self._corpus
        if key == corpus.key:
            return corpus
        code, analysis = dict(corpus.code), dict(corpus.analysis)
        with state.repo() as repo:
            for row in rows:
                commit = row.observation.commit
                if row.record.file not in code:
                    code[row.record.file] = _read(repo, commit, row.record.file)
                if commit is not None and commit not in analysis:
                    analysis[commit] = _read(repo, commit, "analysis.md")
        texts = [
            f"{code[row.record.file] or ''}\n{analysis.get(row.observation.commit or '') or ''}"
            for row in rows
        ]
        self._corpus = _Corpus(key, rows, TfidfIndex(texts), code, analysis)
        return self._corpus


def _read(repo: WorkspaceRepo, commit: str | None, path: str) -> str | None:
    if commit is None:
        return None
    with contextlib.suppress(WorkspaceError):
        return repo.read_file_at(commit, path)
    return None


def _now(state: RunState, rows: list[Row]) -> int:
    try:
        return read_round(state.layout).round
    except RoundFileError:
        return (rows[-1].round + 1) if rows else 1


def register(server: MCPServer, variant: Variant, retriever: Retriever) -> None:
    """Add `retrieve_history` to `server` if `variant` serves it."""
    kind = variant.retriever
    if kind is None:
        return
    tool = tool_registrar(server, variant)

    @tool(annotations=READ_ONLY, description=_DESCRIPTIONS[kind] + "Ranking: " + FORMULAS[kind])
    async def retrieve_history(
        ctx: Context,
        query: Annotated[str, Field(max_length=2000, description="What to look for, in words or code.")],
        k: Annotated[int, Field(ge=1, le=20, description="How many observations to return.")] = 5,
    ) -> Retrieval:
        state = lifespan_state(ctx)
        corpus = retriever.corpus(state)
        rows = corpus.rows
        similarities = corpus.index.similarities(query)
        rounds = [row.round for row in rows]
        if kind == "embed":
            ranked = rank_embed(similarities, rounds, k)
        else:
            ranked = rank_ga(similarities, rounds, [row.score for row in rows], _now(state, rows), k)
        chosen = []
        for pick in ranked:
            row = rows[pick.index]
            record, observation = row.record, row.observation
            chosen.append(
                RetrievedObservation(
                    round=row.round,
                    mode=observation.mode,
                    decision=observation.decision,
                    branch=observation.branch,
                    commit=observation.commit,
                    file=record.file,
                    score=record.score,
                    metrics=record.metrics,
                    series={name: s.downsample(CURVE_POINTS) for name, s in sorted(record.series.items())},
                    error=record.error,
                    train_log=record.train_log,
                    code_sha=record.code_sha,
                    duplicate=record.duplicate,
                    code=corpus.code.get(record.file),
                    analysis=corpus.analysis.get(observation.commit or ""),
                    similarity=pick.similarity,
                    recency=pick.recency,
                    importance=pick.importance,
                    relevance=pick.relevance,
                    rank_score=pick.rank_score,
                )
            )
        return Retrieval(retriever=kind, formula=FORMULAS[kind], pool=len(rows), observations=chosen)
