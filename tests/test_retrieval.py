"""The retrievers of the retrieval histories: the formulas by hand, then `retrieve_history` over MCP."""

from __future__ import annotations

import math

import pytest
from ablation_fixtures import variant_run
from mcp import Client
from server_fixtures import structured

from arbo_mcp.server import build_server
from arbo_mcp.server.retrieval_rank import RECENCY_DECAY, TfidfIndex, rank_embed, rank_ga, tokens
from arbo_mcp.server.retrieval_tool import FORMULAS
from arbo_mcp.workspace import (
    CandidateRecord,
    Observation,
    ObservationLog,
    Raw,
    RunLayout,
    WorkspaceRepo,
    read_round,
    write_round,
)

# Tokens and the embedding


def test_tokens_are_lower_case_words_with_the_parts_of_compound_names():
    assert tokens("rew_distance = fingerTipPos * 2.5 + x") == [
        "rew_distance",
        "rew",
        "distance",
        "fingertippos",
        "finger",
        "tip",
        "pos",
    ]


def test_numbers_and_one_letter_words_are_no_tokens():
    assert tokens("0.5 * a + 12 - b_2") == ["b_2"]


def test_a_document_is_most_similar_to_itself_and_unrelated_text_not_at_all():
    index = TfidfIndex(["distance penalty", "velocity bonus", "distance bonus"])
    assert index.similarities("distance penalty")[0] == pytest.approx(1.0)
    assert index.similarities("torque")[:] == [0.0, 0.0, 0.0]
    assert index.similarities("") == [0.0, 0.0, 0.0]


def test_the_tf_idf_weights_follow_the_documented_formula():
    texts = ["distance distance bonus", "bonus", "velocity"]
    index = TfidfIndex(texts)
    n = 3
    idf = {
        t: math.log((1 + n) / (1 + df)) + 1 for t, df in {"distance": 1, "bonus": 2, "velocity": 1}.items()
    }
    raw = {"distance": (1 + math.log(2)) * idf["distance"], "bonus": 1.0 * idf["bonus"]}
    norm = math.sqrt(sum(w * w for w in raw.values()))
    assert index.idf == pytest.approx(idf)
    assert index.vectors[0] == pytest.approx({t: w / norm for t, w in raw.items()})
    # A query "bonus" is the unit vector on "bonus": its cosine with doc 0 is doc 0's bonus weight.
    assert index.similarities("bonus") == pytest.approx([raw["bonus"] / norm, 1.0, 0.0])


# The two rankings


def test_the_embed_ranking_takes_the_most_similar_and_breaks_ties_by_the_newer_round():
    ranked = rank_embed([0.2, 0.9, 0.2, 0.0], rounds=[1, 1, 2, 3], k=3)
    assert [r.index for r in ranked] == [1, 2, 0]
    assert [r.rank_score for r in ranked] == [0.9, 0.2, 0.2]
    assert all(r.recency is None for r in ranked)


def test_the_ga_ranking_sums_the_three_min_max_normalised_terms():
    similarities = [0.1, 0.5, 0.3]
    rounds = [1, 2, 4]
    scores = [0.9, None, 0.4]
    ranked = rank_ga(similarities, rounds, scores, now=5, k=3)
    recency_raw = [RECENCY_DECAY ** (5 - r) for r in rounds]
    lo, hi = min(recency_raw), max(recency_raw)
    recency = [(x - lo) / (hi - lo) for x in recency_raw]
    importance = [1.0, 0.0, 0.0]  # the failed candidate counts as the lowest score, 0.4
    relevance = [0.0, 1.0, 0.5]
    totals = [a + b + c for a, b, c in zip(recency, importance, relevance, strict=True)]
    by_index = {r.index: r for r in ranked}
    for i in range(3):
        assert by_index[i].rank_score == pytest.approx(totals[i])
        assert (by_index[i].recency, by_index[i].importance, by_index[i].relevance) == pytest.approx(
            (recency[i], importance[i], relevance[i])
        )
    assert [r.index for r in ranked] == sorted(range(3), key=lambda i: -totals[i])


def test_a_term_equal_for_every_document_adds_nothing():
    ranked = rank_ga([0.0, 0.0], rounds=[3, 3], scores=[None, None], now=4, k=2)
    assert [(r.index, r.rank_score) for r in ranked] == [(0, 0.0), (1, 0.0)]
    assert rank_ga([], [], [], now=1, k=5) == []


# retrieve_history over MCP

BONUS_REWARD = """def compute_reward(state, action):
    velocity_bonus = 0.1 * float(state["fingertip_vel"][0])
    return velocity_bonus, {"velocity_bonus": velocity_bonus}
"""


def add_round(run, code: str, score: float, analysis: str) -> None:
    """What a round on main leaves: the commit (as commit_round makes it) and the host's line."""
    layout: RunLayout = run.layout
    log = ObservationLog(layout.observations)
    last = log.read()[-1]
    number = last.round + 1
    folder = layout.iteration_dir(number)
    with WorkspaceRepo(layout) as repo:
        repo.checkout("main")
        folder.mkdir()
        (folder / "reward1.py").write_text(code)
        layout.analysis_md.write_text(analysis)
        sha = repo.commit(f"Round {number}: probe", [folder.name, "analysis.md"])
        parent = repo.lineage().commits[-2].sha
    record = CandidateRecord(
        file=f"{folder.name}/reward1.py", score=score, code_sha=f"{number:064x}", seconds=1.0
    )
    log.append(
        Observation(
            round=number,
            mode="exploit",
            decision="rejected",
            reward=score,
            commit=sha,
            branch="main",
            parent=parent,
            samples_used=last.samples_used + 1,
            attempts_used=last.attempts_used + 1,
            raw=Raw(candidates=[record]),
        )
    )
    log.mirror_to(layout.mirror)
    current = read_round(layout)
    write_round(
        layout,
        current.model_copy(update={"round": number + 1, "candidate_dir": f"iteration_{number + 1:03d}"}),
    )


@pytest.fixture
def retrieval_run(tmp_path):
    def make(history: str):
        run = variant_run(tmp_path / history, history)
        add_round(run, BONUS_REWARD, 0.2, "A velocity bonus alone, to see whether motion helps.\n")
        return run

    return make


@pytest.mark.anyio
async def test_the_embedding_retriever_finds_the_candidate_a_query_describes(retrieval_run):
    run = retrieval_run("retrieval-embed")
    async with Client(build_server(run.root)) as client:
        found = structured(
            await client.call_tool("retrieve_history", {"query": "velocity bonus for motion", "k": 2})
        )
    assert (found["retriever"], found["pool"]) == ("embed", 3)
    first = found["observations"][0]
    assert first["file"] == "iteration_003/reward1.py"
    assert first["code"] == BONUS_REWARD
    assert "velocity bonus alone" in first["analysis"]
    assert first["score"] == 0.2
    assert first["similarity"] == first["rank_score"] > found["observations"][1]["similarity"]
    assert len(found["observations"]) == 2
    assert "cosine" in found["formula"]


@pytest.mark.anyio
async def test_the_generative_agents_retriever_without_a_query_ranks_by_recency_and_score(retrieval_run):
    run = retrieval_run("retrieval-ga")
    async with Client(build_server(run.root)) as client:
        found = structured(await client.call_tool("retrieve_history", {"query": "", "k": 3}))
    ranked = found["observations"]
    assert [o["file"] for o in ranked] == [
        "iteration_003/reward1.py",  # newest: recency 1, importance 0 (the lowest score): 1
        "iteration_001/reward1.py",  # best score: importance 1, recency 0: 1, the older of a tie
        "iteration_001/reward2.py",  # failed: importance 0, recency 0
    ]
    assert ranked[0]["recency"] == 1.0
    assert ranked[1]["importance"] == 1.0
    assert ranked[2]["error"]["kind"] == "exception"
    assert all(o["relevance"] == 0.0 for o in ranked)
    assert "Generative Agents" in found["formula"]


@pytest.mark.anyio
async def test_the_tool_describes_its_ranking_and_bounds_k(retrieval_run):
    run = retrieval_run("retrieval-ga")
    async with Client(build_server(run.root)) as client:
        (tool,) = [t for t in (await client.list_tools()).tools if t.name == "retrieve_history"]
        too_many = await client.call_tool("retrieve_history", {"query": "x", "k": 21})
    assert "ranked by recency, score and relevance to `query`" in tool.description
    assert (
        "norm(recency) + norm(importance) + norm(relevance)" in FORMULAS["ga"]
    )  # in every answer's `formula`
    assert tool.annotations.read_only_hint is True
    assert too_many.is_error
