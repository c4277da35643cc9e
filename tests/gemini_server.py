"""A stand-in for the Gemini API as Gemini CLI uses it: a real HTTP server on 127.0.0.1 with a small
deterministic 'model' that drives one arbo round through the CLI's MCP tools.

    python gemini_server.py --record FILE

It prints `PORT <n>` once it listens, then appends one JSON line per request to FILE: the method,
path, API key header and body it was sent, and the status and chunks it answered. Point the CLI at
it with GOOGLE_GEMINI_BASE_URL=http://127.0.0.1:<n> and any GEMINI_API_KEY.

The CLI sends two kinds of request. `:generateContent` is a side request: the router asks a small
model to score the prompt's complexity (a JSON answer) before each turn. `:streamGenerateContent?alt=sse`
is the main conversation, answered as server-sent events. The CLI names an MCP tool `mcp_<server>_<tool>`
for the model, so the designer calls `mcp_arbo_get_round`, then checkout (explore/<name> in explore mode),
write_candidate, then write_analysis and commit_round in one turn (commit_round waiting for the one
before it), and ends in prose once the commit is back. A result it did not expect makes it answer in
prose at once, which the host then records as a round without a commit.
"""

from __future__ import annotations

import json
import re
import time
from typing import Any
from urllib.parse import urlsplit

from chat_server import CANDIDATE
from standin_http import StandInHandler, arguments, serve

PREFIX = "mcp_arbo_"
PROSE = "I would shape the reward on the distance to the target."
DONE = "The round is committed."
THOUGHT = "Following the round's mode, one candidate on the fingertip distance."
UNTRUSTED = re.compile(r"<untrusted_context>\n?(?P<text>.*?)\n?</untrusted_context>", re.DOTALL)
ROUTE = re.compile(r"^/v1beta/models/(?P<model>[^/:]+):(?P<method>[A-Za-z]+)$")


def tool_results(contents: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each arbo tool's latest functionResponse.response, by the tool's own name."""
    results = {}
    for content in contents:
        for part in content.get("parts", []):
            response = part.get("functionResponse")
            if response and response.get("name", "").startswith(PREFIX):
                results[response["name"][len(PREFIX) :]] = response.get("response", {})
    return results


def result_text(response: dict[str, Any]) -> str:
    """What the CLI handed back for one call, as text ('Error...' when the call failed).

    The CLI fences an MCP server's output in <untrusted_context> tags before the model sees it.
    """
    if "error" in response:
        return f"Error: {response['error']}"
    output = response.get("output", response)
    text = output if isinstance(output, str) else json.dumps(output)
    fenced = UNTRUSTED.fullmatch(text)
    return fenced["text"] if fenced else text


def is_error(response: dict[str, Any]) -> bool:
    return result_text(response).startswith("Error")


def structured(response: dict[str, Any]) -> dict[str, Any]:
    """The JSON object an arbo tool returned (its text content is that object)."""
    return json.loads(result_text(response))


def call(name: str, args: dict[str, Any]) -> dict[str, Any]:
    return {"functionCall": {"name": PREFIX + name, "args": args}}


def designer(contents: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The parts of the model's next turn: function calls, or prose where the conversation ends."""
    results = tool_results(contents)

    def prose(why: str) -> list[dict[str, Any]]:
        return [{"text": f"{PROSE} ({why})"}]

    if "get_round" not in results:
        return [call("get_round", {})]
    if is_error(results["get_round"]):
        return prose(f"get_round failed: {result_text(results['get_round'])[:300]}")
    current = structured(results["get_round"])
    if "checkout" not in results:
        branch = "main" if current["mode"] == "exploit" else "explore/distance-probe"
        return [call("checkout", {"branch": branch})]
    if is_error(results["checkout"]):
        return prose(f"checkout failed: {result_text(results['checkout'])[:300]}")
    if "write_candidate" not in results:
        return [call("write_candidate", {"index": 1, "code": CANDIDATE})]
    if is_error(results["write_candidate"]):
        return prose(f"write_candidate failed: {result_text(results['write_candidate'])[:300]}")
    if "commit_round" not in results:
        analysis = (
            f"# Round {current['round']} ({current['mode']})\n\n"
            f"{current['candidate_dir']}/reward1.py: distance only. Hypothesis: closing the distance "
            "raises the success rate.\n"
        )
        return [
            call("write_analysis", {"text": analysis}),
            call("commit_round", {"message": "distance shaping", "wait_for_previous": True}),
        ]
    if is_error(results["commit_round"]):
        return prose(f"commit_round failed: {result_text(results['commit_round'])[:300]}")
    return [{"text": DONE}]


def usage(raw: bytes, parts: list[dict[str, Any]], thoughts: int) -> dict[str, int]:
    # Counts that follow the text sent and answered, so each request's numbers differ.
    prompt = len(raw) // 4
    candidates = 3 + len(json.dumps(parts)) // 4
    return {
        "promptTokenCount": prompt,
        "candidatesTokenCount": candidates,
        "thoughtsTokenCount": thoughts,
        "totalTokenCount": prompt + candidates + thoughts,
    }


def answer_stream(model: str, raw: bytes) -> list[dict[str, Any]]:
    """The SSE chunks of one main turn: a thought, then the turn's parts with finishReason and usage."""
    request = json.loads(raw)
    parts = designer(request["contents"])
    thought = {"text": THOUGHT, "thought": True}
    first = {"candidates": [{"content": {"role": "model", "parts": [thought]}, "index": 0}]}
    last = {
        "candidates": [{"content": {"role": "model", "parts": parts}, "finishReason": "STOP", "index": 0}],
        "usageMetadata": usage(raw, parts, thoughts=len(THOUGHT) // 4),
    }
    return [{**first, "modelVersion": model}, {**last, "modelVersion": model}]


def answer_side(model: str, raw: bytes) -> tuple[int, dict[str, Any]]:
    """A side request's answer: the router's complexity score is the only one the CLI was seen to send."""
    request = json.loads(raw)
    schema = request.get("generationConfig", {}).get("responseJsonSchema", {})
    if "complexity_score" not in schema.get("properties", {}):
        return 400, error_body(400, f"the stand-in does not know this request: {raw[:300]!r}")
    verdict = {"complexity_reasoning": "One scripted round of tool calls.", "complexity_score": 30}
    parts = [{"text": json.dumps(verdict)}]
    return 200, {
        "candidates": [{"content": {"role": "model", "parts": parts}, "finishReason": "STOP", "index": 0}],
        "usageMetadata": usage(raw, parts, thoughts=0),
        "modelVersion": model,
    }


def error_body(code: int, message: str) -> dict[str, Any]:
    status = {400: "INVALID_ARGUMENT", 404: "NOT_FOUND"}[code]
    return {"error": {"code": code, "message": message, "status": status}}


class Handler(StandInHandler):
    protocol_version = "HTTP/1.1"  # the SDK keeps its connection alive between turns

    def do_GET(self) -> None:
        self.respond()

    def do_POST(self) -> None:
        self.respond()

    def respond(self) -> None:
        raw = self.body()
        n = self.server.number()
        arrived = time.monotonic()
        url = urlsplit(self.path)
        route = ROUTE.match(url.path) if self.command == "POST" else None
        chunks: list[dict[str, Any]] | None = None
        body: dict[str, Any] | None = None
        try:
            if route and route["method"] == "streamGenerateContent" and url.query == "alt=sse":
                status, chunks = 200, answer_stream(route["model"], raw)
            elif route and route["method"] == "generateContent":
                status, body = answer_side(route["model"], raw)
            else:
                status, body = 404, error_body(404, f"no route {self.command} {self.path}")
        except (KeyError, ValueError, TypeError) as e:
            # A request the script cannot read: a 400, which the CLI does not retry, names the cause.
            status, body = 400, error_body(400, f"the stand-in could not read this request: {e!r}")
        self.server.record(
            {
                "n": n,
                "t": arrived,
                "method": self.command,
                "path": self.path,
                "api_key": self.headers.get("x-goog-api-key"),
                "user_agent": self.headers.get("user-agent"),
                "request": json.loads(raw) if raw else None,
                "status": status,
                "response": body,
                "chunks": chunks,
            }
        )
        if chunks is None:
            self.send(status, "application/json", json.dumps(body).encode())
        else:
            events = "".join(f"data: {json.dumps(chunk)}\r\n\r\n" for chunk in chunks)
            self.send(status, "text/event-stream", events.encode())


def main() -> None:
    serve(Handler, arguments())


if __name__ == "__main__":
    main()
