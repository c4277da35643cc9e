"""R* (Li et al., ICML 2025), re-implemented from the paper (it ships no code): reward structure
evolution over module-form rewards, with a parameter-alignment stage.

State: the archive of trained individuals (best first; the top `population` are the crossover pool),
the critic functions (written once, in the first round), and which individuals were aligned already.

Round 1 writes `reflections + crossovers` individuals from the task alone. Each later round holds:
- `reflections` children of the global best, each from one LLM call with a hint drawn from
  {improve, remove, add};
- `crossovers` children made without an LLM call: two distinct parents drawn from the pool with rank
  weights 1 / (rank + 1), some of the second's modules inserted into the first;
- `retrain_top` aligned individuals: the best not aligned yet, with the parameters and weights the
  Bradley-Terry alignment picked (alignment.py) on the critics' labels of the recorded trajectories of
  every trained individual; one whose alignment finds nothing better is not retrained.
When the samples left cannot hold the whole batch, it is cut in that order.

Decisions (the paper leaves them open): a reply that is not in the module form gets one repair call with
the parser's message, then is dropped; critics that do not parse are dropped without a repair; the
alignment runs only where get_trajectories serves the trajectories of at least two individuals. A task
that records none (traffic: the server does not offer the tool there) runs the rest of the method, and
every round's notes say the alignment was skipped.
"""

from __future__ import annotations

from typing import Any

from clients.baselines import alignment
from clients.baselines.base import Context, Method, rank_weights
from clients.baselines.errors import ModuleFormatError, ProbeError
from clients.baselines.modules import ModularReward, crossover, parse_critic, parse_modular
from clients.baselines.probe import critic_metrics, module_values
from clients.baselines.prompts import ANALYSIS_TIPS, task_message
from clients.baselines.session import Evaluated
from clients.baselines.settings import RStarSettings
from clients.baselines.store import Pending

__all__ = ["RStar", "crossover_child"]

MODULE_FORM = """\
Write the reward as separate modules, one per objective. Answer with one ```python block that holds:
- PARAMS: a literal dict from each module's name to a dict of its numeric parameters (scales, \
thresholds, temperatures);
- WEIGHTS: a literal dict from each module's name to its positive weight;
- one function per module, named as in WEIGHTS, taking (state, action, p), where p is the module's \
PARAMS entry, and returning one float.
You may add helper functions and import math and numpy. Do not write compute_reward: it is generated as \
the weighted sum of the modules, each reported as a term of its own. Read only the state fields the \
environment code documents."""

HINTS = {
    "improve": "Improve one module from the inside: change how it computes its value, or its parameters.",
    "remove": "Remove the module that helps least, and adjust the others if they need it.",
    "add": "Add one module for an objective the reward does not cover yet.",
}

CRITIC_FORM = """\
Write a critic: code that judges which of two trajectories of this task is doing better at a step. \
Answer with one ```python block that defines:
- METRICS: a literal dict from each metric's name to "lower" or "higher", the better direction;
- measure(state, action): a dict with a float for every metric in METRICS, from one step's state and \
action.
Use only math and numpy, and read only the state fields the environment code documents."""


def system_message(ctx: Context) -> str:
    return (
        "You are a reward engineer. You write reward functions for reinforcement learning that let a "
        "policy learn the task it is given as well and as quickly as possible.\n\n"
        f"A reward function follows this contract:\n{ctx.task.contract}\n\n{MODULE_FORM}"
    )


def reflection_prompt(ctx: Context, best: dict[str, Any], hint: str) -> str:
    return (
        f"{task_message(ctx.task)}\n\nHere is the best reward function found so far, in module form, and "
        f"what training with it produced.\n```python\n{best['code'].rstrip()}\n```\n"
        f"Training results:\n{best['feedback']}\n{ANALYSIS_TIPS}\n\n{HINTS[hint]}\n\n{MODULE_FORM}"
    )


def crossover_child(
    receiver: ModularReward, donor: ModularReward, rng: Any
) -> tuple[ModularReward, list[str]]:
    """`receiver` with a random non-empty subset of `donor`'s modules inserted."""
    names = list(donor.modules)
    moved = sorted(rng.sample(names, rng.randint(1, len(names))), key=names.index)
    return crossover(receiver, donor, moved), moved


class RStar(Method):
    name = "rstar"
    settings: RStarSettings

    def load(self, memory: dict[str, Any]) -> None:
        self.archive: list[dict[str, Any]] = memory.get("archive", [])
        self.critics: list[dict[str, Any]] = memory.get("critics", [])
        self.aligned: list[str] = memory.get("aligned", [])

    def dump(self) -> dict[str, Any]:
        return {"archive": self.archive, "critics": self.critics, "aligned": self.aligned}

    async def observe(self, ctx: Context, pending: Pending, results: dict[int, Evaluated]) -> None:
        for proposal in pending.proposals:
            evaluated = results.get(proposal.index)
            if evaluated is not None and evaluated.ok:
                self.archive.append(
                    {
                        "file": evaluated.file,
                        "score": evaluated.score,
                        "code": proposal.code,
                        "feedback": evaluated.feedback,
                        "operator": proposal.meta.get("operator"),
                    }
                )
        self.archive.sort(key=lambda individual: -individual["score"])

    async def propose(self, ctx: Context) -> None:
        if not self.critics:
            await self._write_critics(ctx)
        self.decision = {"critics": len(self.critics), "archive": len(self.archive)}
        if not self.archive:
            self.decision["selection"] = "none yet: the task alone"
            for _ in range(min(ctx.room, self.settings.initial_size)):
                await self._from_llm(ctx, task_message(ctx.task) + "\n\n" + MODULE_FORM, operator="initial")
            return
        self.decision["selection"] = "global best for reflection; rank-sampled parents for crossover"
        self.decision["best"] = self.archive[0]["file"]
        for _ in range(min(ctx.room, self.settings.reflections)):
            hint = ctx.rng.choice(self.settings.hints)
            prompt = reflection_prompt(ctx, self.archive[0], hint)
            await self._from_llm(
                ctx, prompt, operator="reflection", parent=self.archive[0]["file"], hint=hint
            )
        for _ in range(min(ctx.room, self.settings.crossovers)):
            await self._crossover(ctx)
        await self._align(ctx)

    async def _write_critics(self, ctx: Context) -> None:
        system = {"role": "system", "content": "You write critics that judge trajectories of a control task."}
        for number in range(1, self.settings.critics + 1):
            user = (
                f"{task_message(ctx.task)}\n\n{CRITIC_FORM}\n\nThis is critic {number} of "
                f"{self.settings.critics}: where you can, judge an aspect of the task the obvious critic would not."
            )
            (reply,) = await ctx.llm.complete(
                "critic", [system, {"role": "user", "content": user}], temperature=self.settings.temperature
            )
            try:
                critic = parse_critic(reply)
            except ModuleFormatError as error:
                ctx.log.note(f"critic {number} dropped: {error}")
                continue
            self.critics.append({"code": critic.code, "directions": critic.directions})

    async def _from_llm(self, ctx: Context, prompt: str, **meta: Any) -> None:
        messages = [{"role": "system", "content": system_message(ctx)}, {"role": "user", "content": prompt}]
        for role in ("propose", "repair"):
            (reply,) = await ctx.llm.complete(role, messages, temperature=self.settings.temperature)
            try:
                reward = parse_modular(reply)
            except ModuleFormatError as error:
                problem = str(error)
            else:
                problem = await ctx.submit(reward.code(), modules=list(reward.weights), **meta)
                if problem is None:
                    return
            messages = [
                *messages,
                {"role": "assistant", "content": reply},
                {
                    "role": "user",
                    "content": f"That answer cannot be used: {problem}\nAnswer again in the module form.",
                },
            ]
        ctx.log.note(f"a {meta['operator']} child was dropped after one repair")

    async def _crossover(self, ctx: Context) -> None:
        pool = self.archive[: self.settings.population]
        if len(pool) < 2:
            return
        weights = rank_weights(len(pool), 0.0)
        for _ in range(8):  # a draw can give back a parent's own code; try a few
            first = ctx.rng.choices(range(len(pool)), weights=weights)[0]
            rest = [r for r in range(len(pool)) if r != first]
            second = ctx.rng.choices(rest, weights=[weights[r] for r in rest])[0]
            receiver, donor = parse_modular(pool[first]["code"]), parse_modular(pool[second]["code"])
            child, moved = crossover_child(receiver, donor, ctx.rng)
            code = child.code()
            if code not in (pool[first]["code"], pool[second]["code"]):
                break
        else:
            return
        await ctx.submit(
            code,
            operator="crossover",
            parents=[pool[first]["file"], pool[second]["file"]],
            ranks=[first, second],
            moved=moved,
            modules=list(child.weights),
        )

    async def _align(self, ctx: Context) -> None:
        targets = [i for i in self.archive if i["file"] not in self.aligned][: self.settings.retrain_top]
        report: list[dict[str, Any]] = []
        self.decision["alignment"] = report
        if not targets or not self.critics or ctx.room < 1:
            return
        layout, rows, offsets, seeds = [], [], [], []
        for individual in self.archive:
            got = await ctx.session.trajectories(individual["file"])
            if got is None:
                continue
            layout = [(name, shape) for name, shape in got["layout"].items()]
            for episode in got["episodes"]:
                offsets.append(len(rows))
                seeds.append((episode["seed"], individual["file"]))
                rows += [_pack(episode["fields"], layout, t) for t in range(len(episode["steps"]))]
        if len({file for _, file in seeds}) < 2:
            report.append({"skipped": "fewer than two individuals have recorded trajectories"})
            return
        lengths = [b - a for a, b in zip(offsets, [*offsets[1:], len(rows)], strict=True)]
        segs = await self._segments(ctx, layout, rows, offsets, lengths, seeds, report)
        for target in targets[: ctx.room]:
            self.aligned.append(target["file"])
            reward = parse_modular(target["code"])
            draws = [reward.params] + [
                alignment.perturb(reward.params, ctx.rng, self.settings.alignment_spread)
                for _ in range(self.settings.alignment_draws)
            ]
            try:
                values = module_values(reward.code(), layout, rows, draws)
            except ProbeError as error:
                report.append(
                    {"file": target["file"], "skipped": f"its modules failed on the trajectories: {error}"}
                )
                continue
            fit = alignment.fit_alignment(
                list(zip(draws, values, strict=True)),
                reward.weights,
                segs,
                offsets,
                ctx.rng,
                self.settings.train_share,
            )
            entry: dict[str, Any] = {"file": target["file"], "segments": len(segs)}
            if fit is None:
                report.append({**entry, "skipped": "fewer than two labelled segments"})
                continue
            entry.update(accuracy=fit.accuracy, baseline_accuracy=fit.baseline_accuracy, train=fit.train)
            if fit.accuracy <= fit.baseline_accuracy:
                report.append(
                    {**entry, "skipped": "no setting predicts the critics better than the current one"}
                )
                continue
            aligned = reward.with_parameters(fit.params, fit.weights)
            refusal = await ctx.submit(
                aligned.code(), operator="aligned", aligned_from=target["file"], modules=list(aligned.weights)
            )
            report.append({**entry, "written": refusal is None})

    async def _segments(self, ctx, layout, rows, offsets, lengths, seeds, report) -> list[alignment.Segment]:
        measured = []
        for critic in self.critics:
            try:
                metrics = critic_metrics(critic["code"], layout, rows)
            except ProbeError as error:
                report.append({"critic_failed": str(error)[-200:]})
                continue
            measured.append((critic["directions"], metrics))
        found: list[alignment.Segment] = []
        for i in range(len(seeds)):
            for j in range(i + 1, len(seeds)):
                if seeds[i][0] != seeds[j][0] or seeds[i][1] == seeds[j][1] or not measured:
                    continue
                labels = []
                for directions, metrics in measured:
                    first = {n: metrics[n][offsets[i] : offsets[i] + lengths[i]] for n in directions}
                    second = {n: metrics[n][offsets[j] : offsets[j] + lengths[j]] for n in directions}
                    labels.append(alignment.step_labels(first, second, directions))
                found += alignment.segments(alignment.vote(labels), i, j, self.settings.min_segment)
        return found


def _pack(fields: dict[str, list], layout: list[tuple[str, list[int]]], t: int) -> list[float]:
    row: list[float] = []
    for name, shape in layout:
        value = fields[name][t]
        row += [float(v) for v in value] if shape else [float(value)]
    return row
