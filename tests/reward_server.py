"""A Chat Completions server for the baseline proposers' tests: a real HTTP server on 127.0.0.1 that
speaks the API's wire format (and the embeddings route), with a scripted 'model' that answers each
kind of request a baseline sends with the kind of text its parser expects: Reacher reward files
(plain, with a braced design idea, in R*'s module form, or in ShinkaEvolve's tags and diffs),
critics, summaries, ratings and novelty verdicts. A request that offers tools (the `--agent openai`
loop) gets chat_server.py's designer, so one backbone serves a whole experiment.

    python reward_server.py --record FILE [--no-crash] [--judge-rejects N] [--fail-after N]

It prints `PORT <n>` once it listens, then appends one JSON line per request to FILE (as chat_server.py).
The very first reward it writes crashes at its first step (a KeyError), so every method meets a failed
candidate in its first batch; every later one trains. Rewards differ by their weights, so no two are
the same code.
"""

from __future__ import annotations

import hashlib
import json
import re
import threading
import time
from typing import Any

from chat_server import designer
from standin_http import StandInHandler, StandInServer, arguments, serve

# The key is computed, so write_candidate's static check lets it through: it crashes in training.
CRASH = 'def compute_reward(state, action):\n    key = "no_such_field"\n    return float(state[key]), {}\n'
WEIGHTS = [(1.0, 0.05, 0.5, 0.1), (2.0, 0.1, 1.0, 0.05), (0.5, 0.01, 2.0, 0.2), (1.5, 0.2, 0.0, 0.1)]


def reward(k: int) -> str:
    w_distance, w_effort, w_close, temperature = WEIGHTS[k % len(WEIGHTS)]
    w_distance += 0.01 * (k // len(WEIGHTS))
    return f"""import numpy as np


def compute_reward(state, action):
    distance = float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))
    effort = float(np.sum(np.square(action)))
    closeness_temperature = {temperature}
    closeness = float(np.exp(-distance / closeness_temperature))
    terms = {{
        "distance": -{w_distance:.2f} * distance,
        "effort": -{w_effort} * effort,
        "closeness": {w_close} * closeness,
    }}
    return sum(terms.values()), terms
"""


def modular(k: int, hint: str | None) -> str:
    w_distance, w_effort, w_close, temperature = WEIGHTS[k % len(WEIGHTS)]
    modules = {
        "distance": (f'{{"scale": {1.0 + 0.01 * k:.2f}}}', 'return -p["scale"] * _gap(state)'),
        "effort": (f'{{"scale": {w_effort}}}', 'return -p["scale"] * float(np.sum(np.square(action)))'),
        "closeness": (
            f'{{"temperature": {temperature}}}',
            'return float(np.exp(-_gap(state) / p["temperature"]))',
        ),
    }
    weights = {"distance": w_distance, "effort": 1.0, "closeness": max(w_close, 0.5)}
    if hint == "remove":
        modules.pop("effort"), weights.pop("effort")
    if hint == "add":
        modules["stillness"] = (
            '{"scale": 0.01}',
            'return -p["scale"] * float(np.sum(np.square(state["fingertip_vel"])))',
        )
        weights["stillness"] = 1.0
    params = ", ".join(f'"{name}": {p}' for name, (p, _) in modules.items())
    functions = "\n\n".join(
        f"def {name}(state, action, p):\n    {body}\n" for name, (_, body) in modules.items()
    )
    return (
        "import numpy as np\n\n"
        f"PARAMS = {{{params}}}\nWEIGHTS = {json.dumps(weights)}\n\n\n"
        'def _gap(state):\n    return float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))\n\n\n'
        f"{functions}"
    )


CRITICS = [
    ('{"gap": "lower"}', '{"gap": float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))}'),
    (
        '{"gap": "lower", "speed": "lower"}',
        '{"gap": float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"])), '
        '"speed": float(np.linalg.norm(state["fingertip_vel"]))}',
    ),
    (
        '{"reach": "higher"}',
        '{"reach": -float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))}',
    ),
]


def critic(k: int) -> str:
    metrics, measured = CRITICS[k % len(CRITICS)]
    return (
        f"import numpy as np\n\nMETRICS = {metrics}\n\n\ndef measure(state, action):\n    return {measured}\n"
    )


_CURRENT = re.compile(r"# Current program\n\n```python\n(.*?)```", re.DOTALL)
_NUMBER = re.compile(r"(?<![\w.])(\d+\.\d+)")


def diff_of(user: str, k: int) -> str:
    """A SEARCH/REPLACE that scales the first decimal constant inside the current program's evolve block."""
    program = _CURRENT.search(user).group(1)
    block = program.split("# EVOLVE-BLOCK-START", 1)[1].split("# EVOLVE-BLOCK-END", 1)[0]
    line = next(line for line in block.splitlines() if _NUMBER.search(line))
    number = _NUMBER.search(line).group(1)
    changed = line.replace(number, f"{float(number) * (1.5 + 0.1 * k):.4f}", 1)
    return f"<<<<<<< SEARCH\n{line}\n=======\n{changed}\n>>>>>>> REPLACE"


class RewardServer(StandInServer):
    def __init__(self, handler, options) -> None:
        super().__init__(handler, options)
        self._rewards = 0
        self._others = 0
        self._judged = 0
        self._counter_lock = threading.Lock()

    def next_reward(self) -> int:
        with self._counter_lock:
            self._rewards += 1
            return self._rewards

    def next_other(self) -> int:
        with self._counter_lock:
            self._others += 1
            return self._others

    def next_judgement(self) -> int:
        with self._counter_lock:
            self._judged += 1
            return self._judged


def tool_calling(server: RewardServer, request: dict[str, Any]) -> dict[str, Any]:
    """A request that offers tools comes from the tool-calling loop (`--agent openai`): the designer
    of chat_server.py answers it, so one backbone serves every arm of an experiment."""
    return designer(request["messages"], [], False, server.next_other())


def answer(server: RewardServer, request: dict[str, Any]) -> str:
    """One completion's text for the conversation in `request`."""
    messages = request["messages"]
    system = next((m["content"] for m in messages if m["role"] == "system"), "")
    user = messages[-1]["content"]
    if "NOVEL or NOT_NOVEL" in user:
        rejected = server.next_judgement() <= server.options.judge_rejects
        return "NOT_NOVEL\nOnly a constant moved." if rejected else "NOVEL\nIt reshapes the reward."
    if "rating alone in square brackets" in user:
        return f"[{(server.next_other() % 9) / 10 - 0.4:.1f}]"
    if "fewer than four sentences" in user:
        return f"It pays for closing the distance to the target and charges for effort (summary {server.next_other()})."
    if "Write a critic" in user:
        return f"A critic.\n```python\n{critic(server.next_other())}```"
    k = server.next_reward()
    if k == 1 and not server.options.no_crash:
        code = CRASH
    elif "Do not write compute_reward" in system:
        hint = next(
            (h for h in ("remove", "add") if f"{h.capitalize()} " in user.split("Training results")[-1]), None
        )
        code = modular(k, hint)
    else:
        code = reward(k)
    if "<DIFF>" in system:
        return f"<NAME>\nscale_{k}\n</NAME>\n<DESCRIPTION>\nScale one constant.\n</DESCRIPTION>\n<DIFF>\n{diff_of(user, k)}\n</DIFF>"
    if "<CODE>" in system:
        return f"<NAME>\nrewrite_{k}\n</NAME>\n<DESCRIPTION>\nA reshaped reward.\n</DESCRIPTION>\n<CODE>\n```python\n{code}```\n</CODE>"
    if "inside curly braces" in user:
        return f"{{Close the distance quickly, pay little effort, variant {k}.}}\n```python\n{code}```"
    return f"<think>Scripted reasoning {k}.</think>Here is the reward function.\n```python\n{code}```"


def embedding(text: str, dimensions: int = 16) -> list[float]:
    digest = hashlib.sha256(text.encode()).digest()
    return [b / 255 - 0.5 for b in digest[:dimensions]]


class Handler(StandInHandler):
    server: RewardServer

    def do_POST(self) -> None:
        raw = self.body()
        n = self.server.number()
        arrived = time.monotonic()
        request = json.loads(raw) if raw else {}
        if self.server.options.fail_after is not None and n > self.server.options.fail_after:
            status, body = 500, {"error": {"message": "scripted outage", "type": "server_error"}}
        elif self.path == "/v1/chat/completions":
            if request.get("tools"):
                message = tool_calling(self.server, request)
                calls = message.get("tool_calls") or []
                finish = "tool_calls" if calls else "stop"
                choices = [
                    {
                        "index": 0,
                        "message": {"refusal": None, **message},
                        "logprobs": None,
                        "finish_reason": finish,
                    }
                ]
            else:
                choices = [
                    {
                        "index": i,
                        "message": {
                            "role": "assistant",
                            "content": answer(self.server, request),
                            "refusal": None,
                        },
                        "logprobs": None,
                        "finish_reason": "stop",
                    }
                    for i in range(request.get("n", 1))
                ]
            completion_tokens = sum(len(json.dumps(c["message"])) for c in choices) // 4
            body: dict[str, Any] = {
                "id": f"chatcmpl-{n}",
                "object": "chat.completion",
                "created": int(time.time()),
                "model": request["model"],
                "choices": choices,
                "usage": {
                    "prompt_tokens": len(raw) // 4,
                    "completion_tokens": completion_tokens,
                    "total_tokens": len(raw) // 4 + completion_tokens,
                },
            }
            status = 200
        elif self.path == "/v1/embeddings":
            texts = request["input"] if isinstance(request["input"], list) else [request["input"]]
            body = {
                "object": "list",
                "model": request["model"],
                "data": [
                    {"object": "embedding", "index": i, "embedding": embedding(t)}
                    for i, t in enumerate(texts)
                ],
                "usage": {
                    "prompt_tokens": sum(len(t) for t in texts) // 4,
                    "total_tokens": sum(len(t) for t in texts) // 4,
                },
            }
            status = 200
        else:
            status, body = (
                404,
                {"error": {"message": f"no route {self.path}", "type": "invalid_request_error"}},
            )
        self.server.record(
            {"n": n, "t": arrived, "path": self.path, "request": request, "status": status, "response": body}
        )
        self.send(status, "application/json", json.dumps(body).encode())


def main() -> None:
    parser = arguments()
    parser.add_argument("--no-crash", action="store_true", help="no crashing first reward")
    parser.add_argument(
        "--judge-rejects", type=int, default=0, help="the first N novelty verdicts say NOT_NOVEL"
    )
    parser.add_argument("--fail-after", type=int, help="answer every request after the first N with HTTP 500")
    serve(Handler, parser, RewardServer)


if __name__ == "__main__":
    main()
