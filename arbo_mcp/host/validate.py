"""`arbo validate`: retrain a finished run's incumbent with fresh seeds and report its spread.

The search trains every candidate with the run's one seed; a score from one seed says little about
how the reward does in general. Validation takes the incumbent (the highest-scoring candidate of the
host's observation log, ties going to the earliest), reads its code from the commit that holds it (not
from the working tree, which the agent may have changed since), trains it once per seed on the run's
profile, one seed per CPU at a time (or on a Ray cluster), and writes `host/validation.json`: each seed's
score or named failure, and the mean, standard deviation (sample, n-1), minimum and maximum over the seeds
that scored. Each seed's result is kept in the run's signed result cache as it comes back, so a validation
that was stopped trains only the seeds it had not finished when it is asked again.
"""

from __future__ import annotations

import os
import queue
import re
import statistics
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from pydantic import BaseModel, ConfigDict, Field

import tasks
from arbo_mcp.host.key import load_key
from arbo_mcp.host.runconfig import read_run_toml
from arbo_mcp.host.signed_record import VALIDATION, write_signed
from arbo_mcp.workspace import (
    CandidateError,
    ObservationLog,
    RunLayout,
    WorkspaceError,
)
from arbo_mcp.workspace.round_archive import scored_commits

if TYPE_CHECKING:
    from arbo_mcp.host.executor_options import ExecutorOptions
    from oracle import CandidateResult, SandboxLimits

SeedProgress = Callable[[int, int, int], None]
"""progress(seed, timesteps done, timesteps total), called from the thread that trains the seed."""

VALIDATION_FILE = "validation.json"

_SPEC_ITEM = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")
_MAX_SEEDS = 1000


class ValidationError(Exception):
    """Validation cannot start; the message says why and what to do."""


class NotARunError(ValidationError):
    """The folder is not a run directory."""


class NoIncumbentError(ValidationError):
    """The run has no scored candidate yet."""


class SeedsSpecError(ValidationError, ValueError):
    """A `--seeds` value that is not `A-B` or `A,B,C`."""


class ValidatedCandidate(BaseModel):
    """The candidate that was retrained: the run's incumbent."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    file: str = Field(description="Workspace path, e.g. iteration_003/reward2.py.")
    commit: str = Field(description="The commit its code was read from.")
    round: int = Field(description="The round that scored it.")
    code_sha: str = Field(description="Hash of its normalised code, as the oracle computes it.")
    search_score: float = Field(description="Its score in the search, with the run's seed.")
    search_seed: int = Field(description="The run's training seed.")


class SeedScore(BaseModel):
    """One seed's training of the incumbent."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int
    score: float | None = Field(description="Acceptance metric of the best checkpoint; None if it failed.")
    error: CandidateError | None = Field(None, description="The named failure, or None if it scored.")
    seconds: float = Field(
        description="Wall time of this seed's evaluation (of the training that made it, if cached)."
    )
    executor: str = Field(
        "local", description="Where it trained: `local`, or `ray:<node id>` for a node of a Ray cluster."
    )
    cached: bool = Field(
        False,
        description="True if the result was read from the run's result cache (trained before, e.g. by a "
        "validation that was stopped), not retrained now.",
    )

    @property
    def ok(self) -> bool:
        return self.error is None and self.score is not None


class ValidationResult(BaseModel):
    """What `host/validation.json` holds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str
    task: str
    profile: str
    metric: str = Field(description="The acceptance metric's key.")
    incumbent: ValidatedCandidate
    seeds: list[SeedScore] = Field(description="One entry per seed, in the order asked for.")
    scored: int = Field(description="How many seeds produced a score.")
    failed: list[int] = Field(description="Seeds whose training failed (see their error).")
    mean: float | None = Field(description="Mean score over the seeds that scored; None if none did.")
    std: float | None = Field(description="Sample standard deviation (n-1); 0 for one score, None for none.")
    min: float | None
    max: float | None
    seconds: float = Field(description="Wall time of the whole validation.")
    created: str = Field(description="When it finished (UTC, ISO 8601).")


def parse_seeds(spec: str) -> list[int]:
    """`1-5` -> [1, 2, 3, 4, 5]; `1,3,7` -> [1, 3, 7]; items may mix: `1-3,9`. Order kept, no repeats."""
    if not spec.strip():
        raise SeedsSpecError("no seeds given: use a range like 1-5 or a list like 1,3,7")
    seeds: list[int] = []
    for item in spec.split(","):
        match = _SPEC_ITEM.match(item)
        if match is None:
            raise SeedsSpecError(
                f"{item.strip()!r} is not a seed or a range: use non-negative integers, "
                "a range like 1-5 or a list like 1,3,7"
            )
        low = int(match.group(1))
        high = int(match.group(2)) if match.group(2) is not None else low
        if high < low:
            raise SeedsSpecError(f"range {low}-{high} is empty: write the smaller seed first")
        if len(seeds) + high - low + 1 > _MAX_SEEDS:
            raise SeedsSpecError(f"more than {_MAX_SEEDS} seeds asked for")
        for seed in range(low, high + 1):
            if seed in seeds:
                raise SeedsSpecError(f"seed {seed} is asked for twice")
            seeds.append(seed)
    return seeds


def find_incumbent(layout: RunLayout) -> tuple[ValidatedCandidate, str]:
    """The highest-scoring fully trained candidate of the host's log (ties: the earliest; never one a
    stopping rule ended early) and its committed code."""
    import oracle

    if not layout.run_toml.is_file():
        raise NotARunError(f"{layout.root} is not a run directory (no run.toml)")
    config = read_run_toml(layout.run_toml)
    log = ObservationLog(layout.observations)
    log.verify()
    best = None
    for observation in log.read():
        for candidate in observation.raw.candidates:
            if candidate.fully_trained and (best is None or candidate.score > best[1].score):
                best = (observation, candidate)
    if best is None:
        raise NoIncumbentError(
            f"{layout.root} has no scored candidate yet: run `arbo run --resume {layout.root}` "
            "(or start it with `arbo run`) first"
        )
    observation, candidate = best
    with scored_commits(layout) as repo:  # the round archive under --history none, else the workspace
        code = repo.read_file_at(observation.commit, candidate.file)
    sha = oracle.code_sha(code)
    if sha != candidate.code_sha:
        raise ValidationError(
            f"{candidate.file} at {observation.commit[:12]} hashes to {sha[:12]}... but the observation "
            f"log scored {candidate.code_sha[:12]}...: the log and the workspace disagree"
        )
    incumbent = ValidatedCandidate(
        file=candidate.file,
        commit=observation.commit,
        round=observation.round,
        code_sha=sha,
        search_score=candidate.score,
        search_seed=config.seed,
    )
    return incumbent, code


def validate_run(
    root: Path | str,
    seeds: Sequence[int],
    *,
    workers: int | None = None,
    progress: SeedProgress | None = None,
    limits: SandboxLimits | None = None,
    executor: ExecutorOptions | None = None,
) -> ValidationResult:
    """Train the run's incumbent once per seed, concurrently, and write `host/validation.json`.

    Each seed's result goes through the run's own signed result cache (`host/cache/`): a seed trained
    before (by an earlier validation that was stopped, or one asked again) is read back, not retrained,
    so a validation stopped half-way resumes seed by seed. `executor` (default: this machine) says where
    the seeds train; on a Ray cluster no per-seed progress is reported. A seed whose training fails is
    kept as a named failure and left out of the statistics.
    """
    import oracle  # the trusted side alone pays for torch and SB3

    if not seeds:
        raise SeedsSpecError("no seeds given")
    if len(set(seeds)) != len(seeds):
        raise SeedsSpecError("a seed is asked for twice")
    layout = RunLayout(Path(root).resolve())
    try:
        incumbent, code = find_incumbent(layout)
    except WorkspaceError as exc:
        raise ValidationError(str(exc)) from None
    config = read_run_toml(layout.run_toml)
    task = tasks.make(config.task)
    task.spec.profile(config.profile)
    started = time.monotonic()
    key = load_key(layout.key)
    # Only entries of the incumbent's code count; each is signed with the run's key, as the host's own.
    cache = oracle.ResultCache(layout.cache, key=key, only=frozenset({incumbent.code_sha}))
    found: dict[int, SeedScore] = {}
    for seed in seeds:
        kept = cache.get(config.task, config.profile, seed, incumbent.code_sha)
        if kept is not None:
            found[seed] = _seed_score(seed, kept, cached=True)
    todo = [seed for seed in seeds if seed not in found]
    job = _Job(config.task, config.profile, incumbent.file, code, limits)
    if executor is None or executor.kind == "local":
        trained = _train_here(job, todo, workers, progress)
    else:
        trained = _train_on(job, todo, executor)
    for seed, (score, result) in zip(todo, trained, strict=True):
        if result is not None:
            cache.put(result)
        found[seed] = score
    per_seed = [found[seed] for seed in seeds]
    scores = [s.score for s in per_seed if s.ok]
    validation = ValidationResult(
        run_id=config.run_id,
        task=config.task,
        profile=config.profile,
        metric=task.spec.metric.key,
        incumbent=incumbent,
        seeds=per_seed,
        scored=len(scores),
        failed=[s.seed for s in per_seed if not s.ok],
        mean=statistics.fmean(scores) if scores else None,
        std=(statistics.stdev(scores) if len(scores) > 1 else 0.0) if scores else None,
        min=min(scores) if scores else None,
        max=max(scores) if scores else None,
        seconds=time.monotonic() - started,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    # Signed with the run's key, so `arbo report` can tell the host's validation from a forgery.
    write_signed(validation_path(layout), key, VALIDATION, config.run_id, validation)
    return validation


class _Job(NamedTuple):
    """What every seed's training shares: the incumbent on the run's task and profile."""

    task: str
    profile: str
    file: str
    code: str
    limits: SandboxLimits | None


_Trained = tuple[SeedScore, "CandidateResult | None"]
"""One seed's score, and the oracle's result to cache (None when the oracle itself crashed)."""


def _train_here(
    job: _Job, seeds: list[int], workers: int | None, progress: SeedProgress | None
) -> list[_Trained]:
    """Each seed on a CPU of its own of this process's, `workers` at a time (default: one per CPU)."""
    import oracle

    if not seeds:
        return []
    allowed = sorted(os.sched_getaffinity(0))
    slots = max(1, min(workers or len(allowed), len(seeds)))
    cpus: queue.SimpleQueue[int] = queue.SimpleQueue()
    for k in range(slots):
        cpus.put(allowed[k % len(allowed)])

    def train(seed: int) -> _Trained:
        cpu = cpus.get()
        began = time.monotonic()
        try:
            candidate = oracle.CandidateJob(
                task_id=job.task,
                code=job.code,
                file=job.file,
                seed=seed,
                profile=job.profile,
                limits=job.limits or oracle.SandboxLimits(),
                cpu=cpu,
            )
            result = oracle.evaluate(
                candidate,
                progress=None if progress is None else lambda _f, done, total: progress(seed, done, total),
            )
        except Exception as exc:  # one seed's crash must not lose the others' results
            error = CandidateError(kind="internal", message=f"{type(exc).__name__}: {exc}")
            return SeedScore(seed=seed, score=None, error=error, seconds=time.monotonic() - began), None
        finally:
            cpus.put(cpu)
        return _seed_score(seed, result), result

    with ThreadPoolExecutor(max_workers=slots) as pool:
        return list(pool.map(train, seeds))


def _train_on(job: _Job, seeds: list[int], options: ExecutorOptions) -> list[_Trained]:
    """Every seed at once on the executor `options` names (a Ray cluster: it places them)."""
    import oracle
    from oracle.errors import ExecutorUnavailable
    from oracle.executors import make_executor

    if not seeds:
        return []
    limits = job.limits or oracle.SandboxLimits()
    jobs = [
        oracle.CandidateJob(
            task_id=job.task, code=job.code, file=job.file, seed=s, profile=job.profile, limits=limits
        )
        for s in seeds
    ]
    try:
        executor = make_executor(
            options.kind, address=options.ray_address, reconnect_timeout=options.reconnect_timeout
        )
        results = executor.run(jobs)
    except ExecutorUnavailable as exc:
        raise ValidationError(
            f"{exc}; the seeds that finished are kept in the run's cache: run the same command again once "
            "the cluster answers"
        ) from None
    return [(_seed_score(seed, result), result) for seed, result in zip(seeds, results, strict=True)]


def _seed_score(seed: int, result: CandidateResult, cached: bool = False) -> SeedScore:
    error = None
    if result.error is not None:
        error = CandidateError(
            kind=result.error.kind, message=result.error.message, traceback=result.error.traceback
        )
    return SeedScore(
        seed=seed,
        score=result.score,
        error=error,
        seconds=result.seconds,
        executor=result.executor,
        cached=cached,
    )


def validation_path(layout: RunLayout) -> Path:
    return layout.host / VALIDATION_FILE
