"""A Messages API server for Claude Code's tests: a real HTTP server on 127.0.0.1 that speaks the
Anthropic wire format as Claude Code uses it, with a small deterministic 'model' that picks its next
tool call from the conversation it is sent.

    python anthropic_server.py --record FILE [--script designer|silent]

It prints `PORT <n>` once it listens, then appends one JSON line per request to FILE: its method,
path, the headers that carry the key and the client's identity, the body, the status and the message
it answered (for a stream, the message the events add up to), and when it arrived.

Claude Code (2.1.346) sends `HEAD /api/hello` first, then `POST /v1/messages?beta=true` with
`"stream": true`, the MCP tools by their full names (`mcp__arbo__get_round`) in `tools`, and its
environment as a `role: "system"` entry inside `messages`. A request that offers no arbo tools (a
side request of the client's own) is answered in one sentence of prose.

The designer reads the round with get_round, checks out the branch its mode asks for, writes one
candidate, the analysis, and commits, one tool call per turn, then answers in prose. Each call's id
names its step, so the model finds each step's result among the tool_result blocks it is sent back;
an error there makes it answer in prose instead, which the host then sees as a round without a commit.
"""

from __future__ import annotations

import json
import time
from typing import Any
from urllib.parse import urlsplit

from chat_server import CANDIDATE
from standin_http import StandInHandler, arguments, serve

TOOL_PREFIX = "mcp__arbo__"
PROSE = "I would shape the reward on the distance to the target."
DONE = "The round is committed: one candidate on the distance to the target."
EXPLORE_BRANCH = "explore/distance-shaping"
# Headers worth keeping: the key, the API version and betas, the client's name.
RECORDED_HEADERS = ("x-api-key", "authorization", "anthropic-version", "anthropic-beta", "user-agent")


def text_of(content: Any) -> str:
    if isinstance(content, str):
        return content
    return "".join(b.get("text", "") for b in content or [] if isinstance(b, dict))


def tool_results(messages: list[dict[str, Any]]) -> dict[str, tuple[str, bool]]:
    """(text, is_error) of each tool_result, by the step its tool_use id names (toolu_<step>_<n>)."""
    results = {}
    for message in messages:
        if message.get("role") != "user" or not isinstance(message.get("content"), list):
            continue
        for block in message["content"]:
            if block.get("type") == "tool_result" and block["tool_use_id"].startswith("toolu_"):
                step = block["tool_use_id"].split("_")[1]
                results[step] = (text_of(block.get("content")), bool(block.get("is_error")))
    return results


def designer(request: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """The next assistant turn's content blocks: a sentence and one tool call, or prose alone."""
    offered = {t.get("name") for t in request.get("tools") or []}
    results = tool_results(request["messages"])

    def prose(why: str) -> list[dict[str, Any]]:
        return [{"type": "text", "text": f"{PROSE} ({why})"}]

    def use(step: str, tool: str, arguments: dict[str, Any], say: str) -> list[dict[str, Any]]:
        name = TOOL_PREFIX + tool
        if name not in offered:
            return prose(f"{name} was not among the tools offered")
        call = {"type": "tool_use", "id": f"toolu_{step}_{n}", "name": name, "input": arguments}
        return [{"type": "text", "text": say}, call]

    def failed(step: str) -> bool:
        return results[step][1] or results[step][0].startswith("Error")

    if "round" not in results:
        return use("round", "get_round", {}, "I will read the round first.")
    if failed("round"):
        return prose(f"get_round failed: {results['round'][0][:200]}")
    current = json.loads(results["round"][0])
    if "checkout" not in results:
        branch = "main" if current["mode"] == "exploit" else EXPLORE_BRANCH
        return use("checkout", "checkout", {"branch": branch}, f"This round's branch is {branch}.")
    for step, tool, tool_input in (
        ("write", "write_candidate", {"index": 1, "code": CANDIDATE}),
        ("analysis", "write_analysis", {"text": analysis(current)}),
        ("commit", "commit_round", {"message": "Distance shaping: reward closing on the target"}),
    ):
        previous = {"write": "checkout", "analysis": "write", "commit": "analysis"}[step]
        if failed(previous):
            return prose(f"{previous} failed: {results[previous][0][:200]}")
        if step not in results:
            return use(step, tool, tool_input, f"Next: {tool}.")
    if failed("commit"):
        return prose(f"commit failed: {results['commit'][0][:200]}")
    return [{"type": "text", "text": DONE}]


def analysis(current: dict[str, Any]) -> str:
    return (
        f"# Round {current['round']} ({current['mode']})\n\n"
        f"{current['candidate_dir']}/reward1.py: distance only. Hypothesis: closing the distance "
        "raises the success rate.\n"
    )


def usage_of(request: dict[str, Any], raw: bytes, content: list[dict[str, Any]]) -> dict[str, int]:
    """Deterministic counts in the API's fields: the system prompt as a cache write on a conversation's
    first turn and a cache read after it, the rest as input; output from the blocks' length."""
    prompt = len(raw) // 4
    system = min(prompt, len(json.dumps(request.get("system", ""))) // 4)
    later_turn = any(m.get("role") == "assistant" for m in request["messages"])
    output = 5 + sum(len(b.get("text", "")) + len(json.dumps(b.get("input", ""))) for b in content) // 4
    return {
        "input_tokens": prompt - system,
        "cache_creation_input_tokens": 0 if later_turn else system,
        "cache_read_input_tokens": system if later_turn else 0,
        "output_tokens": output,
    }


def sse(message: dict[str, Any]) -> bytes:
    """`message` as the event stream the API sends: its blocks in pieces, the usage at start and end."""
    usage = message["usage"]
    start = {**message, "content": [], "stop_reason": None, "usage": {**usage, "output_tokens": 1}}
    events: list[dict[str, Any]] = [{"type": "message_start", "message": start}, {"type": "ping"}]
    for index, block in enumerate(message["content"]):
        if block["type"] == "text":
            opening, text = {"type": "text", "text": ""}, block["text"]
            half = len(text) // 2
            deltas = [{"type": "text_delta", "text": part} for part in (text[:half], text[half:])]
        else:
            opening = {**block, "input": {}}
            raw = json.dumps(block["input"])
            third = max(1, len(raw) // 3)
            pieces = [raw[i : i + third] for i in range(0, len(raw), third)]
            deltas = [{"type": "input_json_delta", "partial_json": ""}]
            deltas += [{"type": "input_json_delta", "partial_json": piece} for piece in pieces]
        events.append({"type": "content_block_start", "index": index, "content_block": opening})
        events += [{"type": "content_block_delta", "index": index, "delta": d} for d in deltas]
        events.append({"type": "content_block_stop", "index": index})
    stop = {"stop_reason": message["stop_reason"], "stop_sequence": None}
    events.append(
        {"type": "message_delta", "delta": stop, "usage": {"output_tokens": usage["output_tokens"]}}
    )
    events.append({"type": "message_stop"})
    return b"".join(f"event: {e['type']}\ndata: {json.dumps(e)}\n\n".encode() for e in events)


class Handler(StandInHandler):
    protocol_version = "HTTP/1.1"  # the client keeps its connection; every answer has a length

    def do_HEAD(self) -> None:
        self.serve()

    def do_GET(self) -> None:
        self.serve()

    def do_POST(self) -> None:
        self.serve()

    def serve(self) -> None:
        raw = self.body()
        n = self.server.number()
        arrived = time.monotonic()
        status, body, payload, kind = self.answer(raw, n)
        self.server.record(
            {
                "n": n,
                "t": arrived,
                "method": self.command,
                "path": self.path,
                "headers": {k: self.headers[k] for k in RECORDED_HEADERS if k in self.headers},
                "request": json.loads(raw) if raw else None,
                "status": status,
                "response": body,
            }
        )
        self.send(status, kind, payload, {"request-id": f"req_standin_{n}"})

    def answer(self, raw: bytes, n: int) -> tuple[int, Any, bytes, str]:
        path = urlsplit(self.path).path
        if self.command == "HEAD" and path == "/api/hello":  # the client's reachability check
            return 200, None, b"", "text/plain"
        if self.command != "POST" or path not in ("/v1/messages", "/v1/messages/count_tokens"):
            return error(404, "not_found_error", f"no route {self.command} {self.path}")
        if self.headers.get("x-api-key") is None and self.headers.get("authorization") is None:
            return error(401, "authentication_error", "x-api-key header is required")
        request = json.loads(raw)
        if path == "/v1/messages/count_tokens":
            counted = {"input_tokens": len(raw) // 4}
            return 200, counted, json.dumps(counted).encode(), "application/json"
        arbo_tools = any(str(t.get("name", "")).startswith(TOOL_PREFIX) for t in request.get("tools") or [])
        if self.server.options.script == "silent" or not arbo_tools:
            content = [{"type": "text", "text": PROSE}]
        else:
            content = designer(request, n)
        message = {
            "id": f"msg_standin_{n}",
            "type": "message",
            "role": "assistant",
            "model": request["model"],
            "content": content,
            "stop_reason": "tool_use" if content[-1]["type"] == "tool_use" else "end_turn",
            "stop_sequence": None,
            "usage": usage_of(request, raw, content),
        }
        if request.get("stream"):
            return 200, message, sse(message), "text/event-stream"
        return 200, message, json.dumps(message).encode(), "application/json"


def error(status: int, kind: str, message: str) -> tuple[int, Any, bytes, str]:
    body = {"type": "error", "error": {"type": kind, "message": message}}
    return status, body, json.dumps(body).encode(), "application/json"


def main() -> None:
    parser = arguments()
    parser.add_argument("--script", choices=["designer", "silent"], default="designer")
    serve(Handler, parser)


if __name__ == "__main__":
    main()
