"""The two retrievers of the history variants `retrieval-embed` and `retrieval-ga`, as pure functions.

The corpus is the observations: one document per candidate of every past round (the paper's entries
(R, y, l, e) of the history H), whose text is the candidate's code followed by the `analysis.md`
committed with it. Everything here is deterministic, standard library only, and needs no model.

Embedding (both retrievers). Text is cut into tokens: every identifier-like word (`[A-Za-z_]\\w*`),
lower-cased, plus the parts of a `snake_case` or `camelCase` word; numbers and one-letter tokens are
dropped. Over a corpus of N documents, with c(t, d) the count of token t in document d and df(t) the
number of documents holding t,

    w(t, d) = (1 + ln c(t, d)) * idf(t),     idf(t) = ln((1 + N) / (1 + df(t))) + 1,

and a document's embedding is w(., d) divided by its Euclidean norm. The query is embedded with the
same idf (its tokens absent from the corpus are dropped). similarity(q, d) is the dot product of the
two unit vectors, the cosine, in [0, 1].

`retrieval-embed` ranks by similarity(q, d).

`retrieval-ga` ranks by the rule of Generative Agents (Park et al., 2023), every weight 1:

    rank(d) = norm(recency)(d) + norm(importance)(d) + norm(relevance)(d)
    recency(d)    = 0.99 ** (t - r(d))     t: the current round, r(d): the round d was proposed in
    importance(d) = score(d)               a failed candidate counts as the lowest score of the corpus
    relevance(d)  = similarity(q, d)
    norm(x)(d)    = (x(d) - min x) / (max x - min x) over the corpus, and 0 where max x = min x.

Unlike the paper's agents, recency counts rounds since the candidate was proposed, not since it was
last retrieved (a stateless server cannot know the latter across agent runs), and importance is the
oracle's score rather than a model's rating. Ties go to the newer round, then the lower file index.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["RECENCY_DECAY", "Ranked", "TfidfIndex", "rank_embed", "rank_ga", "tokens"]

RECENCY_DECAY = 0.99
"""The factor recency loses per round of age."""

_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_PART = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+")


def tokens(text: str) -> list[str]:
    """The tokens of `text`: lower-cased identifier words and the parts of compound ones."""
    found: list[str] = []
    for word in _WORD.findall(text):
        lower = word.lower()
        if len(lower) > 1:
            found.append(lower)
        parts = [part.lower() for chunk in word.split("_") for part in _PART.findall(chunk)]
        if len(parts) > 1:
            found += [part for part in parts if len(part) > 1]
    return found


Vector = dict[str, float]


class TfidfIndex:
    """Unit TF-IDF vectors of a fixed corpus, and the cosine of a query against each document."""

    def __init__(self, texts: Sequence[str]):
        counts = [Counter(tokens(text)) for text in texts]
        frequency = Counter(term for count in counts for term in count)
        n = len(texts)
        self.idf: dict[str, float] = {t: math.log((1 + n) / (1 + df)) + 1.0 for t, df in frequency.items()}
        self.vectors: list[Vector] = [self._unit(count) for count in counts]

    def _unit(self, count: Counter[str]) -> Vector:
        weights = {t: (1.0 + math.log(c)) * self.idf[t] for t, c in count.items() if t in self.idf}
        norm = math.sqrt(sum(w * w for w in weights.values()))
        return {t: w / norm for t, w in weights.items()} if norm > 0 else {}

    def embed(self, text: str) -> Vector:
        return self._unit(Counter(tokens(text)))

    def similarities(self, query: str) -> list[float]:
        """cosine(query, d) for every document d, in corpus order."""
        q = self.embed(query)
        return [sum(w * vector.get(t, 0.0) for t, w in q.items()) for vector in self.vectors]


@dataclass(frozen=True)
class Ranked:
    """One selected document: where it is in the corpus and why it was selected."""

    index: int
    """Position in the corpus."""
    similarity: float
    """cosine(query, document)."""
    rank_score: float
    """What the ranking sorted by: the similarity (embed) or the sum of the three terms (GA)."""
    recency: float | None = None
    """GA only: the normalised recency term."""
    importance: float | None = None
    """GA only: the normalised importance term."""
    relevance: float | None = None
    """GA only: the normalised relevance term."""


def _top(keys: Sequence[float], rounds: Sequence[int], k: int) -> list[int]:
    order = sorted(range(len(keys)), key=lambda i: (-keys[i], -rounds[i], i))
    return order[:k]


def rank_embed(similarities: Sequence[float], rounds: Sequence[int], k: int) -> list[Ranked]:
    """The k documents most similar to the query (`rounds[i]`: the round of document i)."""
    return [Ranked(i, similarities[i], similarities[i]) for i in _top(similarities, rounds, k)]


def _normalised(values: Sequence[float]) -> list[float]:
    low, high = min(values), max(values)
    if high == low:
        return [0.0] * len(values)
    return [(v - low) / (high - low) for v in values]


def rank_ga(
    similarities: Sequence[float],
    rounds: Sequence[int],
    scores: Sequence[float | None],
    now: int,
    k: int,
) -> list[Ranked]:
    """The k documents with the highest recency + importance + relevance, each min-max normalised.

    `scores[i]` is document i's score (None if it failed); `now` is the current round.
    """
    if not similarities:
        return []
    known = [s for s in scores if s is not None]
    floor = min(known) if known else 0.0
    recency = _normalised([RECENCY_DECAY ** (now - r) for r in rounds])
    importance = _normalised([floor if s is None else s for s in scores])
    relevance = _normalised(similarities)
    totals = [a + b + c for a, b, c in zip(recency, importance, relevance, strict=True)]
    return [
        Ranked(i, similarities[i], totals[i], recency[i], importance[i], relevance[i])
        for i in _top(totals, rounds, k)
    ]
