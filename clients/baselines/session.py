"""A baseline's only window on the run: the MCP tools. It reads the round, the task and the trained
candidates' results through them and writes its candidates with `write_candidate` and `commit_round`;
it never opens a file of the run.

The methods are defined on the full history of trained candidates, so a server that hides it (the
`--history no-observations`, `retrieval-*` and `none` variants) is refused at the start with a message that
names what is missing; a server without `write_analysis` (`--history no-belief`) is fine, the round's
notes are then left out.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from mcp import Client

from clients.baselines.errors import ServerRefusal
from clients.baselines.feedback import error_feedback, policy_feedback
from clients.baselines.prompts import TaskText

__all__ = ["READS", "WRITES", "Evaluated", "RunSession", "missing_tools"]

READS = frozenset(
    {"get_round", "list_candidates", "get_candidate", "get_curves", "get_traceback", "read_file"}
)
WRITES = frozenset({"write_candidate", "commit_round"})
MAX_POINTS = 10_000


def missing_tools(method: str, served: set[str], extra: frozenset[str] = frozenset()) -> str | None:
    """The refusal sentence when `served` lacks what `method` needs, else None."""
    missing = sorted((READS | WRITES | extra) - served)
    if not missing:
        return None
    return (
        f"baseline:{method} needs the MCP tools {', '.join(missing)}, which this server does not serve. "
        "The method selects from the history of trained candidates (their code, scores, curves and "
        "tracebacks), so it runs only where that history is served: start the run with `--history full` "
        "or `--history no-belief`, not no-observations, retrieval-* or none."
    )


@dataclass(frozen=True)
class Evaluated:
    """One trained candidate as a baseline reads it."""

    file: str
    round: int
    index: int
    score: float | None
    failure: str | None
    failure_message: str | None
    error: str = ""
    """The traceback (or the failure's message) when the candidate failed."""
    curves: dict[str, list[float]] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    acceptance_key: str = "score"

    @property
    def ok(self) -> bool:
        return self.score is not None and self.failure is None

    @property
    def feedback(self) -> str:
        """Eureka's policy feedback, or the error feedback of a failed candidate."""
        if self.ok:
            return policy_feedback(self.curves, self.acceptance_key)
        return error_feedback(self.error or self.failure_message or str(self.failure))


_INDEX = re.compile(r"reward([1-9][0-9]*)\.py$")
_ACCEPTANCE = re.compile(r"steered by `([^`]+)`")


class RunSession:
    """Typed calls of the run's MCP tools."""

    def __init__(self, client: Client, served: set[str]) -> None:
        self.client, self.served = client, served
        self._task: TaskText | None = None

    async def call(self, name: str, **arguments: Any) -> dict[str, Any]:
        """The tool's structured result; ServerRefusal with its text if it refused."""
        result = await self.client.call_tool(name, {k: v for k, v in arguments.items() if v is not None})
        if result.is_error or result.structured_content is None:
            raise ServerRefusal(f"{name} refused: {_text(result.content) or 'no message'}")
        return result.structured_content

    async def round(self) -> dict[str, Any]:
        return await self.call("get_round")

    async def read_whole(self, path: str) -> str:
        parts, start = [], 1
        while True:
            part = await self.call("read_file", path=path, start_line=start)
            parts.append(part["text"])
            if not part["truncated"]:
                return "".join(parts)
            start = part["end_line"] + 1

    async def task(self) -> TaskText:
        """The task's description, contract and acceptance key (TASK.md), and env.py."""
        if self._task is None:
            task_md = await self.read_whole("TASK.md")
            env = await self.read_whole("env.py")
            self._task = parse_task(task_md, env)
        return self._task

    async def results(self, round_number: int) -> list[Evaluated]:
        """Every candidate the host trained in `round_number`, with curves and tracebacks, by index."""
        task = await self.task()
        rows, cursor = [], None
        while True:
            page = await self.call(
                "list_candidates",
                round=round_number,
                sort="round",
                descending=False,
                fields=["file", "score", "failure", "failure_message", "metrics"],
                limit=500,
                cursor=cursor,
            )
            rows.extend(page["candidates"])
            cursor = page.get("next_cursor")
            if cursor is None:
                break
        evaluated = []
        for row in rows:
            match = _INDEX.search(row["file"])
            if match is None:
                continue
            curves: dict[str, list[float]] = {}
            error = ""
            if row["failure"] is None and row["score"] is not None:
                got = await self.call("get_curves", file=row["file"], max_points=MAX_POINTS)
                curves = {name: series["values"] for name, series in got["curves"].items()}
            else:
                why = await self.call("get_traceback", file=row["file"])
                error = why["traceback"] or why["failure_message"]
            evaluated.append(
                Evaluated(
                    file=row["file"],
                    round=round_number,
                    index=int(match.group(1)),
                    score=row["score"],
                    failure=row["failure"],
                    failure_message=row["failure_message"],
                    error=error,
                    curves=curves,
                    metrics=row.get("metrics") or {},
                    acceptance_key=task.acceptance_key,
                )
            )
        return sorted(evaluated, key=lambda e: e.index)

    async def code_of(self, file: str) -> str | None:
        return (await self.call("get_candidate", file=file))["code"]

    async def trajectories(self, file: str, episodes: int = 20) -> dict[str, Any] | None:
        """The candidate's recorded episodes at full resolution, or None if it has none (or the task
        records none, and the server offers no get_trajectories)."""
        try:
            return await self.call("get_trajectories", file=file, episodes=episodes, max_steps=MAX_POINTS)
        except ServerRefusal:
            return None

    async def write(self, index: int, code: str) -> str | None:
        """Write reward<index>.py; None when written, else the refusal the LLM should read."""
        result = await self.client.call_tool("write_candidate", {"index": index, "code": code})
        if result.is_error:
            return _text(result.content) or "write_candidate refused the file without a message"
        return None

    async def note(self, text: str) -> bool:
        """Write analysis.md if the server has it (not in --history no-belief)."""
        if "write_analysis" not in self.served:
            return False
        await self.call("write_analysis", text=text)
        return True

    async def onto_main(self) -> None:
        """Every round of a baseline goes on main: the method is its own search rule and ignores the
        steering prompt's branch discipline."""
        if "checkout" in self.served:
            await self.call("checkout", branch="main")

    async def commit(self, message: str) -> dict[str, Any]:
        return await self.call("commit_round", message=message[:500])


def parse_task(task_md: str, env_code: str) -> TaskText:
    """TASK.md's description, reward contract and acceptance key; the whole file where it has no sections."""
    sections: dict[str, str] = {}
    heading = ""
    for line in task_md.splitlines():
        if line.startswith("## "):
            heading = line[3:].strip().lower()
            sections[heading] = ""
        elif heading:
            sections[heading] += line + "\n"
        elif not line.startswith("# "):
            sections[""] = sections.get("", "") + line + "\n"
    found = _ACCEPTANCE.search(task_md)
    description = sections.get("", "").strip() or task_md
    return TaskText(
        description=description,
        contract=sections.get("reward contract", "").strip()
        or "compute_reward(state, action) -> (reward, terms)",
        env_code=env_code,
        acceptance_key=found.group(1) if found else "score",
    )


def _text(blocks: list[Any]) -> str:
    return " ".join(getattr(block, "text", "") for block in blocks).strip()
