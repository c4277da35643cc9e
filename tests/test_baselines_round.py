"""One round of a baseline through a real MCP session (in process) on a real run, against the scripted
backbone in reward_server.py over HTTP: what it writes and commits, what it keeps, what it sends next
round, how it replays a round cut short by a crash, and how it meets a server without the history."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import git
import pytest
from mcp import Client
from server_fixtures import build_run

from arbo_mcp.server import ServerSettings, build_server
from arbo_mcp.workspace import CandidateError, CandidateRecord, Observation, ObservationLog, Raw, Series
from arbo_mcp.workspace.variants import Variant
from clients.baselines.errors import LLMError
from clients.baselines.llm import LLM, Log
from clients.baselines.proposer import Options, play_round
from clients.baselines.settings import parse_settings
from clients.baselines.store import StateStore
from clients.openai_agent.loop import chat_client

pytestmark = pytest.mark.anyio

REWARD_SERVER = Path(__file__).with_name("reward_server.py")


@pytest.fixture
def backbone(stand_in):
    """Start the scripted backbone: `start(*options) -> (url, record file)`."""

    def start(*options: str) -> tuple[str, Path]:
        port, record = stand_in(REWARD_SERVER, *options)
        return f"http://127.0.0.1:{port}/v1", record

    return start


def requests(record: Path) -> list[dict]:
    return [json.loads(line) for line in record.read_text().splitlines()]


async def play(root: Path, url: str, method: str, *overrides: str, server=None, state: Path | None = None):
    """One round of `method` on the run at `root`; (stop, committed, llm, transcript)."""
    stream = io.StringIO()
    log = Log(stream)
    chat = chat_client(url, "sk-test", max_retries=0, timeout=30, log=log)
    llm = LLM(chat, "scripted", log)
    store = StateStore(state or root / "proposer")
    async with Client(server or build_server(root)) as mcp:
        stop, committed = await play_round(
            mcp, method, parse_settings(method, list(overrides)), Options(), store, llm, log
        )
    await chat.close()
    return stop, committed, llm, stream.getvalue()


def round_files(root: Path, number: int) -> dict[str, str]:
    head = git.Repo(root / "workspace").heads["main"].commit
    assert head.message.startswith(f"Round {number}: baseline"), head.message
    folder = head.tree / f"iteration_{number:03d}"
    return {blob.name: blob.data_stream.read().decode() for blob in folder.blobs}


def host_records_round(root: Path, number: int, scores: dict[str, float | None]) -> None:
    """What the host does after training a round: append its observation, mirror it, publish the next."""
    records = []
    for name, score in scores.items():
        series = {
            "rew_distance": Series(timesteps=[0, 1], values=[-0.5, -0.25]),
            "success_rate": Series(timesteps=[1], values=[score or 0.0]),
        }
        error = (
            None
            if score is not None
            else CandidateError(kind="exception", message="KeyError", traceback="KeyError: 'no_such_field'")
        )
        records.append(
            CandidateRecord(
                file=f"iteration_{number:03d}/{name}",
                score=score,
                error=error,
                series=series if score is not None else {},
                code_sha=f"{len(records)}" * 64,
                seconds=1.0,
            )
        )
    log = ObservationLog(root / "host" / "observations.jsonl")
    last = log.read()[-1]
    commit = git.Repo(root / "workspace").heads["main"].commit
    best = max((s for s in scores.values() if s is not None), default=None)
    log.append(
        Observation(
            round=number,
            mode="exploit",
            decision="rejected",
            reward=best,
            commit=commit.hexsha,
            branch="main",
            parent=commit.parents[0].hexsha,
            samples_used=last.samples_used + len(records),
            attempts_used=last.attempts_used + 1,
            raw=Raw(candidates=records),
        )
    )
    log.mirror_to(root / "workspace" / ".arbo_history" / "observations.jsonl")


async def test_eureka_samples_its_batch_in_one_request_commits_it_and_keeps_it_pending(run, backbone):
    url, record = backbone()
    stop, committed, llm, _transcript = await play(run.root, url, "eureka", "samples=3")
    assert (stop, committed) == ("committed", 3)
    (sent,) = requests(record)
    assert sent["request"]["n"] == 3
    assert sent["request"]["temperature"] == 1.0
    assert [m["role"] for m in sent["request"]["messages"]] == ["system", "user"]
    assert "def success(state)" in sent["request"]["messages"][1]["content"]  # env.py, read through MCP
    files = round_files(run.root, 3)
    assert sorted(files) == ["reward1.py", "reward2.py", "reward3.py"]
    assert "# Round 3: baseline eureka" in (run.root / "workspace" / "analysis.md").read_text()
    state = StateStore(run.root / "proposer").load()
    assert state.pending.round == 3
    assert [p.code for p in state.pending.proposals] == [files[f"reward{i}.py"] for i in (1, 2, 3)]
    assert llm.roles["propose"].requests == 1
    assert llm.roles["propose"].completions == 3
    assert state.ledger[-1].roles["propose"].completions == 3
    assert state.ledger[-1].written == 3
    assert "Scripted reasoning" not in state.pending.proposals[0].meta["reply"]  # the trace is stripped


async def test_the_next_round_sends_the_previous_batchs_best_and_its_feedback_and_nothing_else(run, backbone):
    url, record = backbone()
    await play(run.root, url, "eureka", "samples=3")
    first = StateStore(run.root / "proposer").load().pending.proposals
    host_records_round(run.root, 3, {"reward1.py": None, "reward2.py": 0.3, "reward3.py": 0.1})
    run.publish_next_round()
    stop, committed, _, _ = await play(run.root, url, "eureka", "samples=3")
    assert (stop, committed) == ("committed", 3)
    messages = requests(record)[-1]["request"]["messages"]
    assert [m["role"] for m in messages] == ["system", "user", "assistant", "user"]
    assert messages[2]["content"] == first[1].meta["reply"]
    assert "distance: ['-0.50', '-0.25']" in messages[3]["content"]
    assert "task_score: ['0.30'], Max: 0.30, Mean: 0.30, Min: 0.30" in messages[3]["content"]
    for other in (first[0], first[2]):
        assert other.code.strip() not in json.dumps(messages)
    decisions = StateStore(run.root / "proposer").load().decisions
    assert decisions["4"]["conditioned_on"] == "iteration_003/reward2.py"


async def test_a_round_cut_short_after_its_batch_was_saved_writes_the_same_files_with_no_new_calls(
    tmp_path, run, backbone
):
    url, record = backbone()
    await play(run.root, url, "eureka", "samples=2")
    # The same state in a run whose round 3 was never committed: the host died between the two.
    other = build_run(tmp_path / "other")
    shutil.copytree(run.root / "proposer", other.root / "proposer")
    before = len(requests(record))
    stop, committed, llm, transcript = await play(other.root, url, "eureka", "samples=2")
    assert (stop, committed) == ("committed", 2)
    assert len(requests(record)) == before
    assert llm.roles["propose"].requests == 0
    assert round_files(other.root, 3) == round_files(run.root, 3)
    assert "writing the same files again" in transcript


async def test_an_endpoint_that_fails_mid_round_leaves_no_batch_but_its_calls_in_the_ledger(run, backbone):
    url, _ = backbone("--fail-after", "2")
    log = Log(io.StringIO())
    chat = chat_client(url, "sk-test", max_retries=0, timeout=30, log=log)
    llm = LLM(chat, "scripted", log)
    settings = parse_settings("revolve", ["samples=3"])
    async with Client(build_server(run.root)) as mcp:
        with pytest.raises(LLMError, match="HTTP 500"):
            await play_round(mcp, "revolve", settings, Options(), StateStore(run.root / "proposer"), llm, log)
    await chat.close()
    state = StateStore(run.root / "proposer").load()
    assert state.pending is None
    assert state.memory == {}
    (entry,) = state.ledger
    assert (entry.round, entry.roles["propose"].completions) == (3, 2)
    head = git.Repo(run.root / "workspace").heads["main"].commit
    assert not head.message.startswith("Round 3:")


async def test_a_server_that_hides_the_history_is_refused_before_any_call(run, backbone):
    url, record = backbone()
    server = build_server(run.root)
    server.remove_tool("get_curves")
    server.remove_tool("list_candidates")
    stop, committed, _llm, transcript = await play(run.root, url, "revolve", server=server)
    assert (stop, committed) == ("refused", 0)
    assert "needs the MCP tools get_curves, list_candidates" in transcript
    assert "--history full" in transcript
    assert requests(record) == []
    assert not (run.root / "proposer").exists()


@pytest.mark.parametrize("method", ["eureka", "revolve", "rf-agent", "rstar", "shinka"])
async def test_every_baseline_refuses_the_iid_control_by_name_before_any_call(run, backbone, method):
    url, record = backbone()
    server = build_server(ServerSettings(run=run.root, variant=Variant(history="none")))
    stop, committed, _llm, transcript = await play(run.root, url, method, server=server)
    assert (stop, committed) == ("refused", 0)
    assert f"baseline:{method} needs the MCP tools" in transcript
    assert "not no-observations, retrieval-* or none" in transcript
    assert requests(record) == []


async def test_without_write_analysis_the_round_is_committed_without_notes(run, backbone):
    url, _ = backbone()
    server = build_server(run.root)
    server.remove_tool("write_analysis")
    stop, committed, _, _ = await play(run.root, url, "revolve", "samples=2", server=server)
    assert (stop, committed) == ("committed", 2)
    head = git.Repo(run.root / "workspace").heads["main"].commit
    assert sorted(head.stats.files) == ["iteration_003/reward1.py", "iteration_003/reward2.py"]


async def test_rstar_asks_for_its_critics_once_and_repairs_a_reply_outside_the_module_form(run, backbone):
    url, _record = backbone()
    stop, committed, llm, _transcript = await play(
        run.root, url, "rstar", "reflections=2", "crossovers=0", "critics=2", "retrain_top=1"
    )
    assert (stop, committed) == ("committed", 2)
    assert llm.roles["critic"].completions == 2
    # The backbone's very first reward is a plain crashing file, not the module form: one repair.
    assert llm.roles["repair"].completions == 1
    assert llm.roles["propose"].completions == 2
    files = round_files(run.root, 3)
    assert all("_MODULES = {" in code and "PARAMS = " in code for code in files.values())
    state = StateStore(run.root / "proposer").load()
    assert len(state.memory["critics"]) == 2
    assert state.decisions["3"]["selection"] == "none yet: the task alone"


async def test_the_same_backbone_serves_the_tool_calling_loop_so_one_experiment_can_compare_them(
    run, backbone
):
    from clients.openai_agent.loop import Settings, TranscriptLog, run_round

    url, record = backbone()
    log = TranscriptLog(io.StringIO())
    chat = chat_client(url, "sk-test", max_retries=0, timeout=30, log=log)
    async with Client(build_server(run.root)) as mcp:
        usage = await run_round(mcp, chat, Settings(model="scripted"), "Round prompt.", log)
    await chat.close()
    assert usage.stop == "committed"
    assert all(r["request"].get("tools") for r in requests(record))


async def test_shinka_embeds_through_the_endpoint_when_asked_and_counts_the_call(run, backbone):
    url, record = backbone()
    stream = io.StringIO()
    log = Log(stream)
    chat = chat_client(url, "sk-test", max_retries=0, timeout=30, log=log)
    settings = parse_settings("shinka", ["embeddings=api", "embedding_model=embed-small"])
    llm = LLM(chat, "scripted", log, embeddings="api", embedding_model="embed-small")
    async with Client(build_server(run.root)) as mcp:
        stop, committed = await play_round(
            mcp, "shinka", settings, Options(), StateStore(run.root / "proposer"), llm, log
        )
    await chat.close()
    assert (stop, committed) == ("committed", 1)
    (embedded,) = [r for r in requests(record) if r["path"] == "/v1/embeddings"]
    assert embedded["request"]["model"] == "embed-small"
    assert llm.roles["embed"].requests == 1
    program = StateStore(run.root / "proposer").load().memory["programs"][0]
    assert len(program["embedding"]) == len(embedded["response"]["data"][0]["embedding"])
