"""A Responses API server standing in for the hosted model behind `codex exec`: a real HTTP server on
127.0.0.1 that speaks the streaming wire format Codex uses, with a small deterministic 'model' that plays
one round through the arbo MCP tools Codex offers it.

    python responses_server.py --record FILE

It prints `PORT <n>` once it listens, then appends one JSON line per request to FILE: method, path,
the headers that matter (authorization, accept, user-agent), the request body, what the model decided
(its step and the output items it sent) and the usage it reported.

The round: get_round, checkout (main in exploit mode, explore/<name> in explore mode), write_candidate,
write_analysis, commit_round, then a final message. Codex 0.171.0 offers MCP tools in one of three
ways, by what its model catalog says of the model: as functions in the namespace `mcp__arbo` (a model
it does not know), deferred behind its `tool_search` tool (catalog models with plain tools), or as
methods of `tools` in the JavaScript its `exec` tool runs (code mode). The model takes whichever it is
offered, searching first when the arbo tools are deferred. Each call id names its step, so the model
finds each step's result among the tool outputs it is sent back; a refusal it did not expect makes it
answer in prose, and the round has no commit.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from standin_http import StandInHandler, StandInServer, arguments, serve

CANDIDATE = """import numpy as np


def compute_reward(state, action):
    distance = float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))
    return -distance, {"distance": -distance}
"""

NAMESPACE = "mcp__arbo"
ARBO_TOOLS = ("get_round", "checkout", "write_candidate", "write_analysis", "commit_round")
SEARCH_QUERY = "arbo " + " ".join(ARBO_TOOLS)
DONE = "Round committed: one distance-shaped candidate."
RECORDED_HEADERS = ("authorization", "accept", "user-agent", "content-type", "content-encoding")


def offered_tools(request: dict[str, Any]) -> dict[str, tuple[str, str | None, str]]:
    """Arbo tool name -> (how to call it, namespace, name) as Codex offers it.

    As a function: in `tools`, in a tool search's output, or in an `additional_tools` item. In code
    mode, through JavaScript that the tool `exec` runs, where a deferred MCP tool is a method of
    `tools` (tools.mcp__arbo__get_round): reachable once Codex has announced the server's namespace.
    """
    found: dict[str, tuple[str, str | None, str]] = {}
    runner: list[str | None] = []

    def visit(tool: dict[str, Any], namespace: str | None) -> None:
        if tool.get("type") == "namespace":
            for inner in tool.get("tools", []):
                visit(inner, tool.get("name"))
            return
        name = tool.get("name")
        if tool.get("type") == "custom" and name == "exec":
            runner.append(namespace)
        if tool.get("type") != "function" or not isinstance(name, str):
            return
        # Inside the server's namespace (mcp__arbo) a tool keeps its own name; outside one, Codex
        # prefixes it (mcp__arbo__get_round).
        if namespace == NAMESPACE:
            bare = name
        elif name.startswith(f"{NAMESPACE}__"):
            bare = name[len(NAMESPACE) + 2 :]
        else:
            return
        if bare in ARBO_TOOLS:
            found.setdefault(bare, ("function", namespace, name))

    items = request.get("input") or []
    for tool in request.get("tools") or []:
        visit(tool, None)
    for item in items:
        if item.get("type") in ("tool_search_output", "additional_tools"):
            for tool in item.get("tools") or []:
                visit(tool, None)
    announced = any(item.get("type") == "message" and NAMESPACE in json.dumps(item) for item in items)
    if runner and announced:
        for tool in ARBO_TOOLS:
            found.setdefault(tool, ("code", runner[0], f"{NAMESPACE}__{tool}"))
    return found


def outputs(request: dict[str, Any]) -> dict[str, str]:
    """Tool results by the step their call id names (call_<step>_<n>), as text."""
    results = {}
    for item in request.get("input") or []:
        kinds = ("function_call_output", "custom_tool_call_output", "tool_search_output")
        if item.get("type") in kinds and "call_id" in item:
            parts = str(item["call_id"]).split("_")
            if len(parts) >= 3 and parts[0] == "call":
                results[parts[1]] = output_text(item)
    return results


def output_text(item: dict[str, Any]) -> str:
    output = item.get("output")
    if isinstance(output, list):  # content items: [{"type": "input_text", "text": ...}, ...]
        return "".join(part.get("text", "") for part in output if isinstance(part, dict))
    if isinstance(output, dict):
        return str(output.get("content", ""))
    return json.dumps(item.get("tools")) if output is None else str(output)


def structured(text: str) -> dict[str, Any] | None:
    """The JSON object an MCP tool's result carries, however Codex wrapped it; None for an error."""
    for candidate in (text, *text.splitlines()):
        try:
            value = json.loads(candidate)
        except ValueError:
            continue
        if isinstance(value, dict):
            if value.get("isError") or value.get("is_error"):
                return None
            inner = value.get("structuredContent") or value.get("structured_content")
            if isinstance(inner, dict):
                return inner
            content = value.get("content")
            if isinstance(content, list) and content and isinstance(content[0], dict):
                return structured(str(content[0].get("text", "")))
            return value
    return None


def designer(request: dict[str, Any], n: int) -> tuple[str, list[dict[str, Any]]]:
    """The model's step and its output items: tool calls, a tool search, or a message."""
    tools = offered_tools(request)
    results = outputs(request)

    def call(step: str, tool: str, arguments: dict[str, Any]) -> dict[str, Any]:
        how, namespace, name = tools[tool]
        item: dict[str, Any] = {"id": f"fc_{step}_{n}", "call_id": f"call_{step}_{n}", "status": "completed"}
        if how == "code":
            script = f"const result = await tools.{name}({json.dumps(arguments)});\ntext(JSON.stringify(result));\n"
            item.update(type="custom_tool_call", name="exec", input=script)
        else:
            item.update(type="function_call", name=name, arguments=json.dumps(arguments))
        return item if namespace is None else {**item, "namespace": namespace}

    def say(step: str, text: str) -> tuple[str, list[dict[str, Any]]]:
        content = [{"type": "output_text", "text": text, "annotations": []}]
        message = {"type": "message", "id": f"msg_{n}", "role": "assistant", "status": "completed"}
        return step, [{**message, "content": content}]

    if set(ARBO_TOOLS) - tools.keys():
        offers_search = any(t.get("type") == "tool_search" for t in request.get("tools") or [])
        if offers_search and "search" not in results:
            search = {"query": SEARCH_QUERY, "limit": 20}
            item = {"type": "tool_search_call", "id": f"ts_{n}", "call_id": f"call_search_{n}"}
            return "search", [{**item, "execution": "client", "status": "completed", "arguments": search}]
        missing = ", ".join(sorted(set(ARBO_TOOLS) - tools.keys()))
        return say("no_tools", f"I was not offered the arbo tools {missing}.")
    if "round" not in results:
        return "round", [call("round", "get_round", {})]
    current = structured(results["round"])
    if current is None or "mode" not in current:
        return say("failed", f"get_round failed: {results['round'][:300]}")
    if "checkout" not in results:
        branch = "main" if current["mode"] == "exploit" else "explore/distance"
        return "checkout", [call("checkout", "checkout", {"branch": branch})]
    if structured(results["checkout"]) is None:
        return say("failed", f"checkout failed: {results['checkout'][:300]}")
    if "write" not in results:
        return "write", [call("write", "write_candidate", {"index": 1, "code": CANDIDATE})]
    if structured(results["write"]) is None:
        return say("failed", f"write_candidate failed: {results['write'][:300]}")
    if "analysis" not in results:
        text = (
            f"# Round {current['round']} ({current['mode']})\n\n"
            f"{current['candidate_dir']}/reward1.py: distance only. Hypothesis: closing the distance "
            "raises the success rate.\n"
        )
        return "analysis", [call("analysis", "write_analysis", {"text": text})]
    if "commit" not in results:
        return "commit", [call("commit", "commit_round", {"message": "distance shaping"})]
    if structured(results["commit"]) is None:
        return say("failed", f"commit_round failed: {results['commit'][:300]}")
    return say("done", DONE)


def usage(raw: bytes, previous: bytes, items: list[dict[str, Any]]) -> dict[str, Any]:
    """Tokens as an API would count them, roughly: four bytes a token of what came in and went out.

    The part of the request that repeats the previous one of its conversation counts as cached, as a
    prompt cache would; like the API, the input count includes the cached tokens.
    """
    input_tokens = len(raw) // 4
    output_tokens = 5 + len(json.dumps(items)) // 4
    return {
        "input_tokens": input_tokens,
        "input_tokens_details": {"cached_tokens": shared_prefix(raw, previous) // 4},
        "output_tokens": output_tokens,
        "output_tokens_details": {"reasoning_tokens": 0},
        "total_tokens": input_tokens + output_tokens,
    }


def shared_prefix(a: bytes, b: bytes) -> int:
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return i
    return min(len(a), len(b))


def sse(event: dict[str, Any]) -> bytes:
    return f"event: {event['type']}\ndata: {json.dumps(event)}\n\n".encode()


class Handler(StandInHandler):
    server: ResponsesServer

    def do_GET(self) -> None:
        self.handle_request()

    def do_POST(self) -> None:
        self.handle_request()

    def handle_request(self) -> None:
        raw = self.body()
        n = self.server.number()
        record: dict[str, Any] = {
            "n": n,
            "t": time.monotonic(),
            "method": self.command,
            "path": self.path,
            "headers": {k: self.headers[k] for k in RECORDED_HEADERS if k in self.headers},
        }
        if self.command == "POST" and self.path == "/v1/responses":
            request = json.loads(raw)
            step, items = designer(request, n)
            with self.server.lock:
                key = str(request.get("prompt_cache_key"))
                previous = self.server.previous.get(key, b"")
                self.server.previous[key] = raw
            spent = usage(raw, previous, items)
            record.update(request=request, status=200, step=step, output=items, usage=spent)
            self.server.record(record)
            self.stream(n, request, items, spent)
            return
        # Anything else Codex asks for is recorded and refused, so a test sees what it was.
        record.update(request=raw.decode(errors="replace") or None, status=404)
        self.server.record(record)
        body = {"error": {"message": f"no route {self.command} {self.path}"}}
        self.send(404, "application/json", json.dumps(body).encode())

    def stream(self, n: int, request: dict[str, Any], items: list[dict[str, Any]], spent: dict) -> None:
        response = {"id": f"resp_{n}", "object": "response", "model": request.get("model"), "output": []}
        events = [{"type": "response.created", "response": {**response, "status": "in_progress"}}]
        for index, item in enumerate(items):
            events.append({"type": "response.output_item.added", "output_index": index, "item": item})
            events.append({"type": "response.output_item.done", "output_index": index, "item": item})
        done = {**response, "status": "completed", "output": items, "usage": spent}
        events.append({"type": "response.completed", "response": done})
        self.send(200, "text/event-stream", b"".join(sse(e) for e in events))


class ResponsesServer(StandInServer):
    def __init__(self, handler: type[StandInHandler], options: argparse.Namespace) -> None:
        super().__init__(handler, options)
        self.previous: dict[str, bytes] = {}
        """The last request body of each conversation (prompt_cache_key), for the cached count."""


def main() -> None:
    serve(Handler, arguments(), ResponsesServer)


if __name__ == "__main__":
    main()
