"""Bytes an agent pays for the MCP surface: tools/list, each resource, the prompt, each tool's typical answer.

Run:  .venv/bin/python benchmarks/mcp_sizes.py [--code DIR] [--save before|after] [--rounds 6]

`--code DIR` measures the server of another source tree (default: this one): check out the old code
beside it, e.g. `git archive main | tar -x -C /tmp/arbo-main`, and run with `--code /tmp/arbo-main
--save before`, then from this tree with `--save after`; with both saved, the table prints them side
by side with the ratio, and `scripts/mcp_server_doc.py` puts it in docs/mcp-server.md.

Data: a real run made in a child interpreter of the measured tree (its own `create_run`, so TASK.md
is what that code renders for the task), then --rounds rounds of --candidates committed candidates
each, the way the host records them: real git commits, hash-chained observation lines mirrored into
the workspace, and round.json of the next round, proposing, with an incumbent. Each trained candidate
has the curves a standard Reacher run records (gpt_reward and three terms over ~586 rollouts, the
metric over 12 checkpoints), a 30-line training-log tail and two recorded episodes; one in four
failed with a traceback. The next round holds one uncommitted candidate.

What is counted: the bytes of each JSON-RPC response line the server writes on stdio (structured
content and its text copy together, as a client receives them), from `python -m arbo_mcp.server.cli
--run RUN` started from the measured tree.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RECORD = ROOT / "benchmarks" / "results" / "mcp_sizes.json"
TASK = "reacher"
REWARD = '''import numpy as np


def compute_reward(state, action, scale={scale}):
    """Round {round}, candidate {index}: distance shaping with a control cost."""
    distance = float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))
    control = float(np.square(action).sum())
    bonus = 1.0 if distance < 0.05 else 0.0
    total = -scale * distance - 0.1 * control + bonus
    return total, {{"distance": -scale * distance, "control": -0.1 * control, "bonus": bonus}}
'''
TRACEBACK = """Traceback (most recent call last):
  File "/sandbox/worker.py", line 88, in _step
    reward, terms = compute_reward(state, action)
  File "iteration_{round:03d}/reward{index}.py", line 7, in compute_reward
    bonus = state["tip_speed"] * 2.0
KeyError: 'tip_speed'
"""


def build(run_root: Path, rounds: int, candidates: int) -> None:
    """The child: a run of the measured tree's own making, `rounds` rounds recorded, the next proposing.

    Everything of ours is imported here, in the child, so that it is the measured tree's."""
    import numpy as np

    import tasks
    from arbo_mcp.host.loop import create_run
    from arbo_mcp.host.runconfig import RunConfig

    config = RunConfig(
        run_id=run_root.name, task=TASK, budget=64, max_attempts=32, n_max=candidates, agent="none"
    )
    layout = create_run(run_root.parent, config)
    recorder = _Recorder(layout, np.random.default_rng(0), tasks.make(TASK).spec, candidates)
    recorder.record_rounds(rounds)
    recorder.publish_next(config.budget, config.max_attempts)


class _Recorder:
    """The child's run, recorded the way the host records it: each round's candidate files committed
    and their records appended to the hash-chained log, then the next round published, proposing."""

    def __init__(self, layout, rng, spec, candidates: int) -> None:
        import numpy as np

        self.layout, self.rng, self.candidates = layout, rng, candidates
        self.fields = [{"name": f.name, "shape": list(f.shape)} for f in spec.state]
        self.fields.append({"name": "action", "shape": list(spec.action_shape)})
        self.width = sum(max(1, int(np.prod(f["shape"]))) for f in self.fields)
        self.best: tuple[float, str, str] | None = None
        self.samples = 0
        self.rounds = 0
        self.bootstrap = ""

    def curve(self, n: int, start: float, gain: float) -> list[float]:
        import numpy as np

        t = np.arange(n) / n
        return np.round(start + gain * (1 - np.exp(-4 * t)) + self.rng.normal(0, 0.05, n), 5).tolist()

    def record(self, number: int, index: int):
        """Candidate `index` of round `number`, trained (curves, metrics, two episodes) or, one in four, failed."""
        import numpy as np

        from arbo_mcp.workspace import CandidateError, CandidateRecord, Series, Trajectories

        rng = self.rng
        file = f"iteration_{number:03d}/reward{index}.py"
        common = {"file": file, "code_sha": f"{number:04d}{index:04d}".ljust(64, "a"), "seconds": 354.0}
        common |= {"task": TASK, "seed": 0, "profile": "standard", "timesteps": 300_032}
        n = 586
        steps = [(i + 1) * 512 for i in range(n)]
        series = {
            name: Series(timesteps=steps, values=self.curve(n, -10 * rng.random(), 8 * rng.random()))
            for name in ("gpt_reward", "rew_distance", "rew_control", "rew_bonus")
        }
        checkpoints = [(i + 1) * 25_000 for i in range(12)]
        series["success_rate"] = Series(timesteps=checkpoints, values=self.curve(12, 0.1, 0.8))
        metrics = {}
        for name, s in series.items():
            key = "gpt_reward" if name == "gpt_reward" else name
            values = s.values
            metrics |= {f"{key}_mean": float(np.mean(values)), f"{key}_min": min(values)}
            metrics |= {f"{key}_max": max(values), f"{key}_final": values[-1]}
        log_tail = "\n".join(
            f"| rollout/ep_rew_mean | {v:.4g} | time/total_timesteps | {t} |"
            for v, t in zip(series["gpt_reward"].values[-30:], steps[-30:], strict=True)
        )
        if index % 4 == 0:
            error = CandidateError(
                kind="exception",
                message="KeyError: 'tip_speed'",
                traceback=TRACEBACK.format(round=number, index=index),
            )
            return CandidateRecord(score=None, error=error, train_log=log_tail, **common)
        episodes = [
            {
                "seed": seed,
                "length": 50,
                "stride": 1,
                "steps": list(range(1, 51)),
                "rows": np.round(rng.normal(0, 0.1, (50, self.width)), 5).tolist(),
            }
            for seed in (0, 1)
        ]
        trajectories = Trajectories.model_validate({"layout": self.fields, "episodes": episodes})
        score = round(float(series["success_rate"].values[-1]), 2)
        return CandidateRecord(
            score=score,
            metrics=metrics,
            series=series,
            train_log=log_tail,
            trajectories=trajectories,
            best_checkpoint=checkpoints[-1],
            **common,
        )

    def record_rounds(self, rounds: int) -> None:
        """`rounds` explore rounds, each a probe branch from the bootstrap commit, then main checked out."""
        from arbo_mcp.workspace import Observation, ObservationLog, Raw, WorkspaceRepo

        layout, rng, candidates = self.layout, self.rng, self.candidates
        log = ObservationLog(layout.observations)
        with WorkspaceRepo(layout) as repo:
            self.bootstrap = repo.bootstrap_sha
            for number in range(1, rounds + 1):
                branch = f"probe-{number}"
                repo.create_explore_branch(branch)
                folder = layout.iteration_dir(number)
                folder.mkdir()
                for index in range(1, candidates + 1):
                    text = REWARD.format(scale=round(1 + rng.random(), 3), round=number, index=index)
                    (folder / f"reward{index}.py").write_text(text)
                layout.analysis_md.write_text(f"# Round {number}\n\n" + "One hypothesis per candidate.\n" * 8)
                commit = repo.commit(f"Round {number}: distance shaping", [folder.name, "analysis.md"])
                records = [self.record(number, index) for index in range(1, candidates + 1)]
                self.samples += len(records)
                top = max((r for r in records if r.ok), key=lambda r: r.score)
                accepted = self.best is None or top.score > self.best[0]
                if accepted:
                    self.best = (top.score, top.file, commit)
                log.append(
                    Observation(
                        round=number,
                        mode="explore",
                        decision="accepted" if accepted else "rejected",
                        reward=top.score,
                        commit=commit,
                        branch=f"explore/{branch}",
                        parent=self.bootstrap,
                        samples_used=self.samples,
                        attempts_used=number,
                        raw=Raw(candidates=records),
                    )
                )
            repo.checkout("main")
        log.mirror_to(layout.mirror)
        self.rounds = rounds

    def publish_next(self, samples_max: int, attempts_max: int) -> None:
        """round.json of the round after the recorded ones, exploiting the incumbent, and one uncommitted
        candidate in its folder."""
        from arbo_mcp.workspace import Incumbent, RoundState, RunLayout, write_round
        from arbo_mcp.workspace.prompts import steering_prompt

        layout, best, following = self.layout, self.best, self.rounds + 1
        write_round(
            layout,
            RoundState(
                round=following,
                mode="exploit",
                steering_prompt=steering_prompt("exploit", bootstrap_sha=self.bootstrap),
                state="proposing",
                candidate_dir=RunLayout.iteration_name(following),
                n_max=self.candidates,
                samples_used=self.samples,
                samples_max=samples_max,
                attempts_used=self.rounds,
                attempts_max=attempts_max,
                bootstrap_sha=self.bootstrap,
                incumbent=Incumbent(file=best[1], score=best[0], commit=best[2]),
            ),
        )
        folder = layout.iteration_dir(following)
        folder.mkdir()
        (folder / "reward1.py").write_text(REWARD.format(scale=2.0, round=following, index=1))


class Stdio:
    """A raw JSON-RPC session with the server on stdio: each response's bytes as the server wrote them."""

    def __init__(self, command: list[str], env: dict[str, str]):
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env
        )
        self.next_id = 0

    def ask(self, method: str, params: dict | None = None) -> tuple[int, dict]:
        self.next_id += 1
        message = {"jsonrpc": "2.0", "id": self.next_id, "method": method, "params": params or {}}
        self.process.stdin.write(json.dumps(message).encode() + b"\n")
        self.process.stdin.flush()
        while True:
            line = self.process.stdout.readline()
            if not line:
                raise RuntimeError(f"the server closed stdio while answering {method}")
            reply = json.loads(line)
            if reply.get("id") == self.next_id:
                return len(line.rstrip(b"\n")), reply

    def tell(self, method: str) -> None:
        self.process.stdin.write(json.dumps({"jsonrpc": "2.0", "method": method}).encode() + b"\n")
        self.process.stdin.flush()

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=20)


def measure(code: Path, run_root: Path) -> dict[str, int | None]:
    """Bytes of every response of interest from the server of the tree `code`; None where it has no such call."""
    env = {**os.environ, "PYTHONPATH": str(code)}
    session = Stdio([sys.executable, "-m", "arbo_mcp.server.cli", "--run", str(run_root)], env)
    sizes: dict[str, int | None] = {}
    try:
        session.ask(
            "initialize",
            {
                "protocolVersion": "2025-11-25",
                "capabilities": {},
                "clientInfo": {"name": "sizes", "version": "1"},
            },
        )
        session.tell("notifications/initialized")
        size, tools = session.ask("tools/list")
        sizes["tools/list"] = size
        served = {t["name"] for t in tools["result"]["tools"]}
        size, listed = session.ask("resources/list")
        sizes["resources/list"] = size
        for resource in listed["result"]["resources"]:
            sizes[f"resource {resource['uri']}"] = session.ask("resources/read", {"uri": resource["uri"]})[0]
        round_file = json.loads((run_root / "workspace" / ".arbo" / "round.json").read_text())
        best = round_file["incumbent"]["file"]
        round_number, name = best.split("/")[0].removeprefix("iteration_").lstrip("0"), best.split("/")[1]
        for part in ("code", "curves", "traceback"):
            uri = f"arbo://candidates/{round_number}/{name}/{part}"
            sizes[f"resource arbo://candidates/{{round}}/{{file}}/{part}"] = session.ask(
                "resources/read", {"uri": uri}
            )[0]
        sizes["prompt reward_design"] = session.ask("prompts/get", {"name": "reward_design"})[0]
        for label, tool, arguments in typical_calls(best):
            if tool not in served:
                sizes[label] = None
                continue
            size, reply = session.ask("tools/call", {"name": tool, "arguments": arguments})
            if reply.get("result", {}).get("isError"):
                sizes[label] = None  # this tree cannot answer the call (e.g. diff against HEAD)
                continue
            sizes[label] = size
    finally:
        session.close()
    return sizes


def typical_calls(best: str) -> list[tuple[str, str, dict]]:
    """(label, tool, arguments): what an agent asks in a round, with each tool's default page sizes."""
    return [
        ("get_round", "get_round", {}),
        ("list_rounds", "list_rounds", {}),
        ("list_candidates", "list_candidates", {}),
        ("get_candidate", "get_candidate", {"file": best}),
        ("get_curves", "get_curves", {"file": best}),
        ("get_traceback", "get_traceback", {"file": "iteration_001/reward4.py"}),
        ("get_trajectories", "get_trajectories", {"file": best}),
        ("read_file env.py", "read_file", {"path": "env.py"}),
        ("search_files", "search_files", {"pattern": "def compute_reward"}),
        ("list_files", "list_files", {}),
        ("get_lineage", "get_lineage", {}),
        ("diff HEAD (uncommitted work)", "diff", {"base": "HEAD"}),
        ("wait_for_next_round (timeout)", "wait_for_next_round", {"timeout_seconds": 0.2}),
    ]


def child_build(code: Path, run_root: Path, rounds: int, candidates: int) -> None:
    env = {**os.environ, "PYTHONPATH": str(code)}
    command = [sys.executable, __file__, "--build", str(run_root), "--rounds", str(rounds)]
    command += ["--candidates", str(candidates)]
    subprocess.run(command, env=env, cwd=code, check=True)


def table(record: dict) -> str:
    before, after = record.get("before", {}).get("sizes", {}), record.get("after", {}).get("sizes", {})
    labels = list(dict.fromkeys([*before, *after]))
    lines = ["| what | before (bytes) | after (bytes) | after / before |", "|---|---:|---:|---:|"]
    for label in labels:
        old, new = before.get(label), after.get(label)
        ratio = f"{new / old:.2f}" if old and new else ""
        show = [f"{v:,}" if v is not None else "n/a" for v in (old, new)]
        lines.append(f"| {label} | {show[0]} | {show[1]} | {ratio} |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--code", type=Path, default=ROOT, help="the source tree whose server is measured")
    parser.add_argument("--save", choices=("before", "after"), help="record the sizes in benchmarks/results")
    parser.add_argument(
        "--label", help="what the measured tree is, e.g. main@<commit> (default: its git HEAD)"
    )
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--candidates", type=int, default=4)
    parser.add_argument("--build", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.build is not None:
        build(args.build, args.rounds, args.candidates)
        return 0
    code = args.code.resolve()
    with tempfile.TemporaryDirectory(prefix="arbo-mcp-sizes-") as tmp:
        run_root = Path(tmp) / "sizes-run"
        child_build(code, run_root, args.rounds, args.candidates)
        sizes = measure(code, run_root)
    commit = subprocess.run(
        ["git", "-C", str(code), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    record = json.loads(RECORD.read_text()) if RECORD.exists() else {}
    side = args.save or "after"
    record[side] = {
        "code": args.label or commit or str(code),
        "measured": datetime.now(UTC).date().isoformat(),
        "rounds": args.rounds,
        "candidates": args.candidates,
        "sizes": sizes,
    }
    if args.save:
        RECORD.parent.mkdir(parents=True, exist_ok=True)
        RECORD.write_text(json.dumps(record, indent=2) + "\n")
    print(table(record))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
