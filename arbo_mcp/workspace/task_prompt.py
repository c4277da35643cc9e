"""The task prompt, TASK.md: the task, its reward contract, how a reward is trained and scored, the
world's numbers and the budget, rendered from one `TaskFacts` value (the spec the oracle trains with).

Standard library and the records only: the host renders it at run creation, the server serves it.
"""

from __future__ import annotations

from arbo_mcp.workspace.task_facts import TaskFacts, TrainingFacts
from arbo_mcp.workspace.variants import Variant

__all__ = ["render_task_prompt"]

_FULL = Variant()

_TASK_PROMPT = """\
# Task: {task_id}

{task_description}

## Reward contract

{reward_contract}

## How your reward is trained

{training}

## The world in numbers

{world}

## Candidates and budget

Each round you write N candidate rewards, N between 1 and {n_max}, as reward1.py .. rewardN.py in that \
round's candidate folder; files beyond {n_max}, or beyond the samples left, are dropped. The host trains \
all N in parallel, each with the same fixed RL configuration and training budget, and every file costs \
one sample, whether it trains well, crashes or repeats an earlier candidate. The search may spend \
{max_samples} samples in at most {max_attempts} attempts (one attempt per round); {budget_where} says \
how many of each are used. {folders}

`env.py` at the workspace root is the complete task, and it is read-only.

## Acceptance metric

The search is steered by `{acceptance_key}`, this task's acceptance metric ({metric_kind}; range \
{metric_range}; {direction}). A candidate's score is the {aggregation}, taken at the best checkpoint its \
training reached. {acceptance} The description above states the goal; read the documentation at the top of \
env.py and the code that computes `{acceptance_key}` for its exact formula. Write a training reward that \
teaches the policy to reach that goal: do not reimplement or imitate the evaluator.

{results}
"""

_ACCEPTED = (
    "A round is accepted only if its best candidate's score beats the incumbent's, and nothing else counts."
)
_BEST_KEPT = "The search keeps its best single candidate, and nothing else counts."

_FOLDERS = "Only the current round's folder is trained; earlier `iteration_*` folders are history."
_FOLDER_ALONE = (
    "Only the current round's folder is trained, and every round starts from the bootstrap commit: no "
    "earlier round's folder is in the workspace."
)

_SUMMARIES = """In {metrics_where}, `{acceptance_key}_*` summarise the acceptance metric over training; \
`gpt_reward_*` summarise your reward as the policy actually received it, whose size or growth alone is \
not progress; `rew_<term>_*` summarise each of your named terms and show which ones are dead, \
saturated, exploding or drowning out the rest. Judge candidates by trends, not by absolute values."""
_NO_RESULTS = (
    "This run shows you no result of any round: the host trains and scores every candidate and keeps "
    "the best, and tells you neither scores nor training curves nor failures."
)

_NORMALISED = (
    "your reward is divided by a running estimate of the standard deviation of its discounted return "
    "(SB3's VecNormalize, with the gamma above) and clipped to [-10, 10] before the learner sees it: its overall "
    "scale hardly matters, the relative sizes of its terms and when they pay do"
)
_RAW = (
    "none: the learner receives your reward exactly as you return it, so its scale matters (a Q-value "
    "grows with it, and so do its errors)"
)


def render_task_prompt(
    facts: TaskFacts, *, n_max: int, max_samples: int, max_attempts: int, variant: Variant = _FULL
) -> str:
    """The task prompt: what `TASK.md` holds, fixed for the whole run."""
    for name, value in (("n_max", n_max), ("max_samples", max_samples), ("max_attempts", max_attempts)):
        if value < 1:
            raise ValueError(f"{name} must be at least 1, got {value}")
    low, high = facts.metric_range
    if not variant.results_shown:
        budget_where, metrics_where = "the round (`get_round`)", ""
    elif variant.history_tools:
        budget_where, metrics_where = "every line of the observation log", "the observation log"
    elif variant.retriever is not None:
        budget_where, metrics_where = "the round (`get_round`)", "every observation"
    else:
        budget_where, metrics_where = "the round (`get_round`)", "the last round's observation line"
    aggregation = facts.aggregation.strip().rstrip(".")
    return _TASK_PROMPT.format(
        task_id=facts.task_id,
        task_description=facts.description.strip(),
        reward_contract=facts.reward_contract.strip(),
        training=_training(facts),
        world=_world(facts),
        acceptance_key=facts.acceptance_key,
        metric_kind=facts.metric_kind,
        metric_range=f"[{low:g}, {high:g}]",
        direction="higher is better" if facts.higher_is_better else "lower is better",
        aggregation=aggregation[4:] if aggregation.lower().startswith("the ") else aggregation,
        n_max=n_max,
        max_samples=max_samples,
        max_attempts=max_attempts,
        budget_where=budget_where,
        acceptance=_ACCEPTED if variant.results_shown else _BEST_KEPT,
        folders=_FOLDERS if variant.results_shown else _FOLDER_ALONE,
        results=(
            _SUMMARIES.format(metrics_where=metrics_where, acceptance_key=facts.acceptance_key)
            if variant.results_shown
            else _NO_RESULTS
        ),
    )


def _training(facts: TaskFacts) -> str:
    t = facts.training
    envs = "one environment" if t.n_envs == 1 else f"{t.n_envs} environments stepped together"
    lines = [
        f"Every candidate is trained the same way, from scratch: stable-baselines3 {t.algorithm} with an "
        f"{t.policy} ({_layers(t.net_arch)}), {envs}, the run's seed fixed.",
        "",
        f"- Budget ({t.profile} profile): {_budget(facts, t)}.",
        f"- Episodes: {_episode(facts)}.",
        f"- Discount factor gamma = {t.gamma:g}: a reward k steps ahead counts gamma^k, so the learner looks about "
        f"1/(1 - gamma) = {1 / (1 - t.gamma):.3g} steps ahead."
        if t.gamma < 1
        else f"- Discount factor gamma = {t.gamma:g}.",
        f"- Reward normalisation: {_NORMALISED if t.normalize_reward else _RAW}.",
        "- Observation normalisation: "
        + (
            "the policy's observations are normalised by their running mean and variance."
            if t.normalize_obs
            else "none."
        ),
        f"- Scoring: {_scoring(t)}",
        f"- Every other setting of {t.algorithm}: "
        + (
            ", ".join(f"{k} {v}" for k, v in sorted(t.hyperparameters.items()) if k != "gamma")
            or "SB3's defaults"
        )
        + f". Source: {t.source.rstrip('.')}.",
    ]
    spread = facts.reference_spread
    if spread is not None:
        seeds = ", ".join(str(s) for s in spread.seeds)
        caveat = (
            ""
            if spread.profile == t.profile
            else f" This run trains on the {t.profile} profile, where seeds may move a score further."
        )
        lines += [
            "",
            f"Noise: trained on seeds {seeds} ({spread.profile} profile), the task's reference reward scored "
            f"within a range {spread.width:.3g} wide (measured {spread.measured}, {spread.source}). Seeds "
            "alone move a score that much: a difference between two candidates smaller than that is not "
            f"evidence that one reward is better.{caveat}",
        ]
    return "\n".join(lines)


def _layers(net_arch: str) -> str:
    return f"hidden layers {net_arch}" if net_arch.startswith("[") else f"{net_arch} hidden layers"


def _budget(facts: TaskFacts, t: TrainingFacts) -> str:
    text = f"{t.timesteps:,} environment steps"
    if t.n_envs > 1:
        text += f" summed over the {t.n_envs} environments"
    if t.episodes is not None:
        text += f" ({t.episodes} training episodes)"
    elif facts.episode_steps:
        text += f" (about {t.timesteps // (facts.episode_steps * t.n_envs):,} episodes per environment)"
    if t.seconds is not None:
        text += f"; one candidate took about {t.seconds / 60:.2g} minutes to train on the project's machine"
    return text


def _episode(facts: TaskFacts) -> str:
    if facts.episode_steps is None:
        return "as env.py describes them"
    text = f"at most {facts.episode_steps} steps"
    if facts.step_seconds is not None:
        total = facts.episode_steps * facts.step_seconds
        text += f" of {facts.step_seconds:g} s ({total:g} s of simulated time)"
    return text + "; env.py says what ends one early"


def _scoring(t: TrainingFacts) -> str:
    if t.scored_on == "training_episodes":
        return (
            "every training episode is scored from its own record; the candidate's score is its best "
            "training episode's (there are no held-out episodes and no recorded trajectories)."
        )
    return (
        f"{t.checkpoints} checkpoint{'s' if t.checkpoints != 1 else ''}, evenly spaced over training (the last "
        f"at its end), each scored on {t.eval_episodes} held-out episodes with the deterministic policy; the "
        "candidate's score is its best checkpoint's."
    )


def _world(facts: TaskFacts) -> str:
    if not facts.world:
        return "env.py documents the world; this task records no measured numbers beyond it."
    lines = [f"- {fact.name}: {fact.value}" for fact in facts.world]
    return "Measured from the environment's own code (env.py says the rest):\n\n" + "\n".join(lines)
