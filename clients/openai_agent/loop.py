"""One round of the OpenAI-compatible proposer: a tool-calling loop over a Chat Completions endpoint,
with the run's MCP tools as its functions, until `commit_round` succeeds or the turns run out.

A turn is one completion. The loop tells the model its turn budget and the turn by which it must have
written (as the method's instruction file does), reminds it once when that turn comes without a
written candidate, and nudges it once when it answers without a tool call; a second answer in a row
without one ends the round with no commit. Its own texts name only the tools the server serves (no
write_analysis under the history `no-belief`), and speak of a history or of results only where the
server shows them (not under `--history none`, whose `get_round` carries no incumbent).

`run_session` (the host's launch under the schedule `none`) plays every round in one conversation:
after each commit it waits for the next round itself, tells the model the round is open, and gives it
a fresh turn budget; it reports its usage after every round, so the host can count each round's.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TextIO

import httpx2
import openai
from mcp import Client
from openai import AsyncOpenAI

from clients.openai_agent.tools import function_definitions, list_all_tools, run_tool_call
from clients.openai_agent.usage import Stop, Usage

__all__ = ["NEW_ROUND_MARK", "Settings", "TranscriptLog", "chat_client", "run_round", "run_session"]

_SYSTEM = """\
You are the proposer of {what} of a reward-design search. Everything you do happens through the \
tools: read the round, the task{and_history} with them, then write this round's candidates{and_notes} \
and call commit_round once. Text you write outside tool calls is not recorded.

You have {max_turns} tool-calling turns{per_round}, and the round scores nothing until candidates are \
written and committed, so make your first write_candidate call by turn {write_by_turn}."""

_REMINDER = """\
This is turn {turn} of {max_turns} and no candidate is written yet. Write your candidates now with \
write_candidate, then {steps}: a round without a commit earns nothing."""

_NUDGE = """\
You answered without calling a tool, and nothing is recorded until you call the tools. Continue the \
round with a tool call: write_candidate, then {steps}. Another answer without a tool call ends the \
round with no commit."""

NEW_ROUND_MARK = "A new round is open"
_NEW_ROUND = (
    NEW_ROUND_MARK
    + """: round {round}, candidate folder {candidate_dir}, {samples_used} of \
{samples_max} samples and {attempts_used} of {attempts_max} rounds used.{results_in} You have \
{max_turns} turns for this round; read what you need and commit again."""
)
_RESULTS_IN = " The results of your last commit are in."


def _results_shown(tools: list[Any]) -> bool:
    # Under --history none the round's schema has no incumbent: there are no results to speak of.
    round_tool = next((tool for tool in tools if tool.name == "get_round"), None)
    schema = (round_tool.output_schema or {}) if round_tool is not None else {}
    return "incumbent" in schema.get("properties", {})


def _steps(offered: frozenset[str]) -> str:
    return "write_analysis, then commit_round" if "write_analysis" in offered else "commit_round"


@dataclass(frozen=True)
class Settings:
    """What one round's loop is allowed to do."""

    model: str
    """The model name the endpoint serves."""
    temperature: float = 0.7
    """Sampling temperature of every completion."""
    max_turns: int = 40
    """Most completions in the round."""
    write_by_turn: int | None = None
    """The turn by which a candidate must be written; None means half of max_turns."""
    max_tokens: int | None = None
    """Cap on each completion's tokens; None leaves it to the endpoint."""

    def __post_init__(self) -> None:
        if self.max_turns < 1:
            raise ValueError(f"max_turns must be at least 1, got {self.max_turns}")
        if self.write_by_turn is not None and not 1 <= self.write_by_turn <= self.max_turns:
            raise ValueError(
                f"write_by_turn must lie in 1..max_turns ({self.max_turns}), got {self.write_by_turn}"
            )
        if self.max_tokens is not None and self.max_tokens < 1:
            raise ValueError(f"max_tokens must be at least 1, got {self.max_tokens}")

    @property
    def write_turn(self) -> int:
        return self.write_by_turn if self.write_by_turn is not None else max(1, self.max_turns // 2)


class TranscriptLog:
    """The readable per-turn log on stderr. Everything that came from the model or a tool is indented,
    so no line of it can pass for the usage line the host parses."""

    _LIMIT = 2000

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def note(self, text: str) -> None:
        print(f"[openai_agent] {text}", file=self.stream, flush=True)

    def block(self, heading: str, text: str, limit: int = _LIMIT) -> None:
        if len(text) > limit:
            text = f"{text[:limit]}\n... ({len(text) - limit} more characters)"
        body = "\n".join(f"    {line}" for line in text.splitlines() or [""])
        print(f"[openai_agent] {heading}\n{body}", file=self.stream, flush=True)


def chat_client(
    base_url: str, api_key: str, *, max_retries: int, timeout: float, log: TranscriptLog
) -> AsyncOpenAI:
    """The Chat Completions client: the SDK's own retries (408, 409, 429, 5xx and dropped connections,
    exponential back-off from 0.5 s capped at 8 s, or the server's Retry-After up to 2 minutes), with
    every refusal written to the transcript."""

    async def on_response(response: httpx2.Response) -> None:
        # The SDK logs a retry without saying why; the transcript should show the refusal itself.
        if response.status_code >= 400:
            after = response.headers.get("retry-after")
            log.note(
                f"HTTP {response.status_code} from {response.request.url.path}"
                + (f", Retry-After {after}" if after else "")
            )

    http = openai.DefaultAsyncHttpxClient(event_hooks={"response": [on_response]})
    return AsyncOpenAI(
        base_url=base_url, api_key=api_key, max_retries=max_retries, timeout=timeout, http_client=http
    )


class _Tally:
    def __init__(self) -> None:
        self.prompt: int | None = 0
        self.completion: int | None = 0
        self.turns = 0

    def add(self, usage: Any) -> None:
        self.turns += 1
        if usage is None or usage.prompt_tokens is None or usage.completion_tokens is None:
            self.prompt = self.completion = None
        elif self.prompt is not None and self.completion is not None:
            self.prompt += usage.prompt_tokens
            self.completion += usage.completion_tokens

    def usage(self, stop: Stop) -> Usage:
        return Usage(
            prompt_tokens=self.prompt, completion_tokens=self.completion, turns=self.turns, stop=stop
        )


async def run_round(
    mcp: Client, chat: AsyncOpenAI, settings: Settings, prompt: str, log: TranscriptLog
) -> Usage:
    """Propose the current round with the model behind `chat`; returns what it spent and why it ended."""
    tally = _Tally()
    conversation = await _Conversation.open(mcp, settings, prompt, log, tally, session=False)
    if conversation is None:
        return tally.usage("mcp_error")
    return tally.usage(await conversation.round(chat))


async def run_session(
    mcp: Client,
    chat: AsyncOpenAI,
    settings: Settings,
    prompt: str,
    log: TranscriptLog,
    report: Callable[[Usage], None],
    wait_seconds: float = 600,
) -> Usage:
    """Propose every round of the search in one conversation, until the run is done or a round ends
    without a commit; `report` gets the usage so far after each round."""
    tally = _Tally()
    conversation = await _Conversation.open(mcp, settings, prompt, log, tally, session=True)
    if conversation is None:
        return tally.usage("mcp_error")
    while True:
        stop = await conversation.round(chat)
        report(tally.usage(stop))
        if stop != "committed":
            return tally.usage(stop)
        try:
            current = await _next_round(mcp, conversation.committed_round, wait_seconds)
        except Exception as error:  # the MCP session broke while waiting
            log.note(f"the MCP session failed while waiting for the next round: {error!r}")
            return tally.usage("mcp_error")
        if current is None or current["state"] == "done":
            log.note("the run is done")
            return tally.usage("committed")
        results_in = _RESULTS_IN if conversation.results_shown else ""
        conversation.messages.append(
            {
                "role": "user",
                "content": _NEW_ROUND.format(max_turns=settings.max_turns, results_in=results_in, **current),
            }
        )
        log.block(f"round {current['round']} opened", conversation.messages[-1]["content"])


async def _next_round(mcp: Client, committed: int | None, wait_seconds: float) -> dict[str, Any] | None:
    """The round published after the one just committed (or the final state), waiting in bounded calls.

    It waits for a round after `committed`, not after the current one: the host may publish the next
    round between the commit and this call, and waiting past that round would wait for ever."""
    if committed is None:
        committed = (await mcp.call_tool("get_round", {})).structured_content["round"]
    while True:
        result = await mcp.call_tool(
            "wait_for_next_round", {"after_round": committed, "timeout_seconds": wait_seconds}
        )
        waited = result.structured_content or {}
        if waited.get("advanced"):
            return (await mcp.call_tool("get_round", {})).structured_content


class _Conversation:
    """The messages and the offered tools of one proposer run, one or many rounds long."""

    def __init__(self, mcp: Client, settings: Settings, log: TranscriptLog, tally: _Tally):
        self.mcp, self.settings, self.log, self.tally = mcp, settings, log, tally
        self.messages: list[dict[str, Any]] = []
        self.functions: list[dict[str, Any]] = []
        self.offered: frozenset[str] = frozenset()
        self.results_shown = True
        """The server shows earlier rounds' results (get_round carries an incumbent)."""
        self.committed_round: int | None = None
        """The round of the last successful commit_round."""

    @classmethod
    async def open(
        cls, mcp: Client, settings: Settings, prompt: str, log: TranscriptLog, tally: _Tally, session: bool
    ) -> _Conversation | None:
        conversation = cls(mcp, settings, log, tally)
        try:
            tools = await list_all_tools(mcp)
        except Exception as error:  # the server did not answer: nothing was spent yet
            log.note(f"could not list the MCP server's tools: {error!r}")
            return None
        conversation.functions = function_definitions(tools)
        conversation.offered = frozenset(f["function"]["name"] for f in conversation.functions)
        conversation.results_shown = _results_shown(tools)
        system = _SYSTEM.format(
            and_history=" and the history" if conversation.results_shown else "",
            what="every round" if session else "one round",
            and_notes=" and analysis" if "write_analysis" in conversation.offered else "",
            max_turns=settings.max_turns,
            per_round=" per round" if session else "",
            write_by_turn=settings.write_turn,
        )
        conversation.messages = [{"role": "system", "content": system}, {"role": "user", "content": prompt}]
        log.note(
            f"model {settings.model}, {len(conversation.functions)} tools, at most {settings.max_turns} turns"
            f"{' per round' if session else ''}, first write by turn {settings.write_turn}, temperature "
            f"{settings.temperature:g}"
        )
        return conversation

    async def round(self, chat: AsyncOpenAI) -> Stop:
        """Turns until commit_round succeeds or the round's turns run out."""
        settings, log, messages = self.settings, self.log, self.messages
        steps = _steps(self.offered)
        written = reminded = nudged = False
        turns = 0
        while turns < settings.max_turns:
            turns += 1
            turn = turns
            if not written and not reminded and turn >= settings.write_turn:
                reminder = _REMINDER.format(turn=turn, max_turns=settings.max_turns, steps=steps)
                messages.append({"role": "user", "content": reminder})
                reminded = True
                log.block(f"turn {turn}: reminder sent", reminder)
            try:
                completion = await chat.chat.completions.create(
                    **_request(settings, messages, self.functions)
                )
            except openai.APIError as error:
                log.note(f"turn {turn}: the endpoint failed: {_describe(error)}")
                return "api_error"
            self.tally.add(completion.usage)
            if not completion.choices:
                log.note(f"turn {turn}: the endpoint returned no choices")
                return "api_error"
            message = completion.choices[0].message
            _log_completion(log, turn, completion)
            calls = message.tool_calls or []
            assistant = _assistant_message(message, calls, self.tally.turns)
            messages.append(assistant)
            if not calls:
                if nudged:
                    log.note(
                        f"turn {turn}: a second answer without a tool call; the round ends without a commit"
                    )
                    return "no_tool_call"
                nudged = True
                nudge = _NUDGE.format(steps=steps)
                messages.append({"role": "user", "content": nudge})
                log.block(f"turn {turn}: nudge sent", nudge)
                continue
            nudged = False
            for entry in assistant["tool_calls"]:
                call_id, name, raw = entry["id"], entry["function"]["name"], entry["function"]["arguments"]
                log.block(f"turn {turn}: call {name}", _readable_arguments(raw))
                try:
                    outcome = await run_tool_call(self.mcp, self.offered, name, raw)
                except Exception as error:  # the MCP session broke: no later call can succeed
                    log.note(f"turn {turn}: the MCP session failed during {name}: {error!r}")
                    return "mcp_error"
                messages.append({"role": "tool", "tool_call_id": call_id, "content": outcome.text})
                log.block(f"turn {turn}: {name} {'ok' if outcome.ok else 'refused'}", outcome.text, limit=800)
                written = written or (outcome.ok and name == "write_candidate")
                if outcome.ok and name == "commit_round":
                    # The round is the host's now; any later call in this message could only be refused.
                    self.committed_round = json.loads(outcome.text)["round"]
                    log.note(f"turn {turn}: round committed")
                    return "committed"
        log.note(f"the {settings.max_turns} turns are spent without a commit")
        return "max_turns"


def _request(settings: Settings, messages: list[dict[str, Any]], functions: list[dict[str, Any]]) -> dict:
    request: dict[str, Any] = {
        "model": settings.model,
        "messages": messages,
        "temperature": settings.temperature,
    }
    if functions:
        request["tools"] = functions
        request["tool_choice"] = "auto"
    if settings.max_tokens is not None:
        # max_tokens rather than max_completion_tokens: the local servers people point this at (vLLM,
        # Ollama, llama.cpp) all read it.
        request["max_tokens"] = settings.max_tokens
    return request


def _call_id(call: Any, turn: int, index: int) -> str:
    # Some local servers leave tool-call ids out; the tool message still has to name its call.
    return getattr(call, "id", None) or f"call_{turn}_{index}"


def _function_of(call: Any) -> tuple[str, str | None]:
    function = getattr(call, "function", None)
    if function is None:  # a custom (non-function) tool call, which no tool here accepts
        return getattr(call, "type", "unknown"), None
    return function.name, function.arguments


def _assistant_message(message: Any, calls: list[Any], turn: int) -> dict[str, Any]:
    # Rebuilt field by field: echoing the SDK's whole object back would send fields (refusal, audio,
    # a server's reasoning_content) that some endpoints refuse in a request.
    entry: dict[str, Any] = {"role": "assistant", "content": message.content or ""}
    if calls:
        entry["tool_calls"] = []
        for index, call in enumerate(calls):
            name, arguments = _function_of(call)
            function = {"name": name, "arguments": arguments or ""}
            entry["tool_calls"].append(
                {"id": _call_id(call, turn, index), "type": "function", "function": function}
            )
    return entry


def _readable_arguments(raw: str | None) -> str:
    # Code and notes read as themselves in the transcript, not as one escaped JSON string.
    try:
        arguments = json.loads(raw or "{}")
    except json.JSONDecodeError:
        return raw or ""
    if not isinstance(arguments, dict):
        return raw or ""
    lines = []
    for key, value in arguments.items():
        if isinstance(value, str) and "\n" in value:
            lines.append(f"{key}:")
            lines.extend(f"    {line}" for line in value.splitlines())
        else:
            lines.append(f"{key}: {json.dumps(value, ensure_ascii=False)}")
    return "\n".join(lines) or "(no arguments)"


def _log_completion(log: TranscriptLog, turn: int, completion: Any) -> None:
    choice = completion.choices[0]
    usage = completion.usage
    spent = (
        f"{usage.prompt_tokens} prompt + {usage.completion_tokens} completion tokens"
        if usage is not None
        else "no usage reported"
    )
    calls = len(choice.message.tool_calls or [])
    log.note(f"turn {turn}: {calls} tool call(s), finish {choice.finish_reason}, {spent}")
    if choice.message.content:
        log.block(f"turn {turn}: assistant", choice.message.content)


def _describe(error: openai.APIError) -> str:
    if isinstance(error, openai.APIStatusError):
        body = json.dumps(error.body)[:300] if error.body is not None else ""
        return f"HTTP {error.status_code}: {error.message} {body}".strip()
    return f"{type(error).__name__}: {error}"
