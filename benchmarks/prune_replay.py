"""Replay `--prune`'s stopping rules on recorded searches that trained every candidate to the end.

Run:  .venv/bin/python benchmarks/prune_replay.py RUN_DIR... [--rule median|halving]...
          [--kappa 2] [--min-history 3] [--min-fraction 0.25] [--verbose] [--json]

Each RUN_DIR is a run made without a stopping rule (its run.toml and host/observations.jsonl), so every
candidate's acceptance curve is whole. For each rule the replay walks the run's rounds in order and
decides as the oracle's gate would have, with the same pure rules (oracle/stopping.py: `median_verdict`
at each scoring point; `halving_verdicts` at each of `rung_points`, with `margin`):

- the evidence of a round is the curves of the candidates of earlier rounds the replay let train to the
  end (one it stopped is no evidence, as in a pruned run); repeats and failures are none either;
- median: each candidate, point by point, stopped at the first point whose verdict is stop;
  halving: at each rung, the round's candidates still training, decided at once;
- a candidate stopped at point k of P trains (k + 1) / P of what the log says it trained (its `trained`;
  for a log older than that field, its timesteps in the task's budget unit);
- a repeat (nothing trained) and a failure (no whole curve to decide on) cost what they cost, unstopped.

Per rule and run it prints the candidates the rule stops, the share of the run's training it saves, and
whether the run's incumbent (its best candidate, the earliest of equals) survives; where it does not,
the regret: the incumbent's score minus the best score of the candidates the replay trained to the end.

What a replay cannot say: in a pruned run the agent reads the stopped candidates' partial curves and may
propose otherwise; the replay keeps the recorded proposals. Its numbers are those proposals' under the rule.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import tasks  # noqa: E402
from arbo_mcp.host.runconfig import read_run_toml  # noqa: E402
from arbo_mcp.workspace import Observation  # noqa: E402
from oracle.gates import STOP_RULES  # noqa: E402
from oracle.stopping import StopRules, halving_verdicts, margin, median_verdict, rung_points  # noqa: E402


@dataclass(frozen=True)
class Candidate:
    """One recorded candidate, as the replay needs it."""

    file: str
    score: float | None
    curve: tuple[float, ...] | None
    """Its whole acceptance curve, one value per scoring point; None for a repeat or a failure."""
    cost: int
    """What it trained in the log, in the task's budget unit."""


@dataclass(frozen=True)
class RecordedRun:
    name: str
    task: str
    points: int
    """P: the scoring points of the run's profile."""
    rounds: list[list[Candidate]]

    @property
    def candidates(self) -> list[Candidate]:
        return [c for r in self.rounds for c in r]


@dataclass
class Replay:
    """One rule on one run: what it stops (file: (point, reason)) and what that leaves."""

    run: RecordedRun
    rule: str
    stopped: dict[str, tuple[int, str]] = field(default_factory=dict)

    def trained(self, c: Candidate) -> float:
        if c.file not in self.stopped:
            return c.cost
        return c.cost * (self.stopped[c.file][0] + 1) / self.run.points

    @property
    def full(self) -> int:
        return sum(c.cost for c in self.run.candidates)

    @property
    def saved(self) -> float:
        """The share of the run's training the rule would not have spent."""
        full = self.full
        return 1 - sum(self.trained(c) for c in self.run.candidates) / full if full else 0.0

    @property
    def incumbent(self) -> Candidate | None:
        return best_of(self.run.candidates)

    @property
    def kept_best(self) -> Candidate | None:
        return best_of([c for c in self.run.candidates if c.file not in self.stopped])

    @property
    def survived(self) -> bool:
        return self.incumbent is None or self.incumbent.file not in self.stopped

    @property
    def regret(self) -> float:
        kept = self.kept_best
        if self.survived or self.incumbent is None:
            return 0.0
        return self.incumbent.score - (kept.score if kept is not None else float("-inf"))


def best_of(candidates: list[Candidate]) -> Candidate | None:
    """The highest-scoring candidate with a whole curve, the earliest of equals (what a run returns)."""
    best = None
    for c in candidates:
        if c.curve is not None and (best is None or c.score > best.score):
            best = c
    return best


def replay(run: RecordedRun, rule: str, rules: StopRules) -> Replay:
    """Walk the run's rounds under `rule`, as the gate decides, with the evidence it would have had."""
    found = Replay(run, rule)
    history: list[tuple[float, ...]] = []
    for candidates in run.rounds:
        decided = [c for c in candidates if c.curve is not None]
        if rule == "median":
            for c in decided:
                for k in range(run.points - 1):
                    verdict = median_verdict(c.curve[: k + 1], run.points, history, rules)
                    if verdict.stop:
                        found.stopped[c.file] = (k, verdict.reason or "")
                        break
        else:
            training = dict(enumerate(decided))
            for k in rung_points(run.points, rules):
                bests = {i: max(c.curve[: k + 1]) for i, c in training.items()}
                verdicts = halving_verdicts(bests, k, run.points, margin(history, k, rules), rules)
                for i, verdict in verdicts.items():
                    if verdict.stop:
                        found.stopped[training.pop(i).file] = (k, verdict.reason or "")
        history += [c.curve for c in decided if c.file not in found.stopped]
    return found


def read_run(root: Path) -> RecordedRun:
    """A run directory's rounds; every line parsed as the host's `Observation` (the chain not checked:
    a trimmed copy of a log is read as well as the log)."""
    config = read_run_toml(root / "run.toml")
    spec = tasks.make(config.task).spec
    budget = spec.profile(config.profile)
    units = budget.episodes or budget.timesteps
    if spec.metric.scored_on == "training_episodes":
        points = budget.episodes or budget.checkpoints
    else:
        points = budget.checkpoints
    rounds = []
    for line in (root / "host" / "observations.jsonl").read_text().splitlines():
        observation = Observation.model_validate_json(line)
        rounds.append(
            [
                _candidate(c, spec.metric.key, points, units, budget.timesteps)
                for c in observation.raw.candidates
            ]
        )
    return RecordedRun(root.name, config.task, points, rounds)


def _candidate(record, key: str, points: int, units: int, timesteps: int) -> Candidate:
    if record.stopped_at is not None:
        raise SystemExit(
            f"{record.file} was stopped by --prune {record.stop_rule}: replay runs made without one"
        )
    curve = record.series.get(key)
    whole = record.ok and not record.duplicate and curve is not None and len(curve.values) == points
    cost = 0 if record.duplicate else record.trained or round(record.timesteps / timesteps * units)
    return Candidate(record.file, record.score, tuple(curve.values) if whole else None, cost)


def report(replays: list[Replay], verbose: bool) -> str:
    lines = []
    for rule in dict.fromkeys(r.rule for r in replays):
        lines.append(f"\n{rule}")
        lines.append(f"  {'run':28}{'candidates':>11}{'stopped':>9}{'saved':>8}  incumbent")
        ours = [r for r in replays if r.rule == rule]
        for r in ours:
            if r.survived:
                fate = "survives" if r.incumbent is not None else "none"
            else:
                fate = f"STOPPED, regret {r.regret:.4g}"
            lines.append(
                f"  {r.run.name:28}{len(r.run.candidates):>11}{len(r.stopped):>9}{r.saved:>8.1%}  {fate}"
                + (f" ({r.incumbent.file} {r.incumbent.score:.4g})" if r.incumbent is not None else "")
            )
            if verbose:
                lines += [f"      {file} at point {k + 1}: {why}" for file, (k, why) in r.stopped.items()]
        for task in dict.fromkeys(r.run.task for r in ours):
            of = [r for r in ours if r.run.task == task]
            full = sum(r.full for r in of)
            kept = sum(sum(r.trained(c) for c in r.run.candidates) for r in of)
            survived = sum(r.survived for r in of)
            lines.append(
                f"  {task}: {1 - kept / full if full else 0:.1%} of training saved over {len(of)} runs, "
                f"{sum(len(r.stopped) for r in of)} of {sum(len(r.run.candidates) for r in of)} candidates "
                f"stopped, incumbent kept in {survived} of {len(of)}"
            )
    return "\n".join(lines)


def as_json(replays: list[Replay]) -> list[dict]:
    return [
        {
            "rule": r.rule,
            "run": r.run.name,
            "task": r.run.task,
            "candidates": len(r.run.candidates),
            "stopped": {file: {"point": k, "reason": why} for file, (k, why) in r.stopped.items()},
            "saved": r.saved,
            "incumbent": None if r.incumbent is None else r.incumbent.file,
            "survived": r.survived,
            "regret": r.regret,
        }
        for r in replays
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--rule", action="append", choices=STOP_RULES, help="default: every rule")
    defaults = StopRules()
    parser.add_argument("--kappa", type=float, default=defaults.kappa)
    parser.add_argument("--min-history", type=int, default=defaults.min_history)
    parser.add_argument("--min-fraction", type=float, default=defaults.min_fraction)
    parser.add_argument("--max-fraction", type=float, default=defaults.max_fraction)
    parser.add_argument("--verbose", action="store_true", help="each stop with its reason")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    rules = StopRules(
        kappa=args.kappa,
        min_history=args.min_history,
        min_fraction=args.min_fraction,
        max_fraction=args.max_fraction,
    )
    runs = [read_run(root) for root in args.runs]
    replays = [replay(run, rule, rules) for rule in args.rule or STOP_RULES for run in runs]
    if args.json:
        print(json.dumps(as_json(replays), indent=2))
        return
    print(
        f"stopping rules replayed on {len(runs)} recorded runs (kappa {rules.kappa:g}, min_history "
        f"{rules.min_history}, min_fraction {rules.min_fraction:g}, max_fraction {rules.max_fraction:g}, rungs {rules.rungs}, eta {rules.eta})"
    )
    print(report(replays, args.verbose))


if __name__ == "__main__":
    main()
