"""`arbo experiment run`: every run of a spec (and the baselines its report needs), many at once, resumable.

Each run is a real `arbo run` host, a child process (see launch.py). Running the same spec again picks
up where the last runner stopped, however it stopped: a finished run is skipped, a started one goes on
with `arbo run --resume`, and a run directory whose host never journalled anything (so spent nothing)
is made afresh. The runner holds a lock on the experiment, and each host holds its run's lock, so a
second runner, or a host left over from a killed one, can never drive a run another host drives.

Stages: the reference points first, then the runs seed by seed; with `validate_seeds` in the spec, each
run that has finished is validated next (`arbo validate`, see validation.py), before the runs still
waiting, under the run's lock and on CPU slots of its own.

Concurrency: `parallel` runs at once (default: the CPUs the launcher offers divided by the largest
N_max of the spec, at least 1: this process's CPUs, or with `--executor ray` the cluster's). The CPUs
are shared out in slots: each run gets min(N_max, slots / parallel) CPUs of its own, each validation
min(validation seeds, slots / parallel), each baseline one, and a job starts when its slots are free.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console, Group
from rich.live import Live
from rich.progress import Progress, SpinnerColumn, TaskID, TextColumn, TimeElapsedColumn
from rich.text import Text

from arbo_mcp.experiments import reference_points as bl
from arbo_mcp.experiments import validation as va
from arbo_mcp.experiments.errors import ExperimentBusyError, SpecError
from arbo_mcp.experiments.launch import Job, LocalLauncher, Started, lock_owner, try_lock
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.spec import ExperimentSpec, PlannedRun
from arbo_mcp.experiments.status import (
    FAILED,
    FINISHED,
    PENDING,
    RUNNING,
    STOPPED,
    WAITING,
    RunStatus,
    arms_line,
    read_status,
    started,
    status_table,
    validated_count,
)
from arbo_mcp.shared.atomic import write_atomic

POLL_S = 1.0
STOP_GRACE_S = 60.0


def default_parallel(spec: ExperimentSpec, cpus: int) -> int:
    """What the cores allow: the CPUs divided by the largest N_max of any run, at least 1."""
    return max(1, cpus // max(run.n_max for run in spec.runs()))


@dataclass
class Outcome:
    """How `run()` ended."""

    finished: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    stopped: bool = False


class _Stop(Exception):
    """SIGTERM: stop the children as Ctrl-C would."""


@dataclass
class _Queued:
    job: Job
    slots: int
    planned: PlannedRun | None = None
    baseline: bl.Baseline | None = None
    baseline_file: Path | None = None
    validates: str | None = None
    """For a validation: the key of the run it validates."""


class ExperimentRunner:
    """Drives every run of one spec under `experiments_dir/<name>/`."""

    def __init__(
        self,
        spec: ExperimentSpec,
        spec_text: str,
        experiments_dir: Path,
        parallel: int | None = None,
        launcher: LocalLauncher | None = None,
        console: Console | None = None,
    ):
        self.spec = spec
        self.spec_text = spec_text
        self.layout = ExperimentLayout(Path(experiments_dir) / spec.name)
        self.launcher = launcher or LocalLauncher()
        self.cpus = sorted(os.sched_getaffinity(0))  # where a pinned job's slots fall on this machine
        self.capacity = self.launcher.cpus()  # the CPUs candidates train on: these, or a Ray cluster's
        self.parallel = parallel or default_parallel(spec, self.capacity)
        self.slots = max(self.capacity, self.parallel)
        self.console = console or Console(stderr=True)
        if not self.console.is_terminal:
            self.console.width = max(self.console.width, 160)
        self._free = list(range(self.slots))
        self._running: dict[str, tuple[Started, list[int]]] = {}
        self._states: dict[str, tuple[str, str]] = {}
        self._baselines: dict[str, tuple[bl.Baseline, str]] = {}
        self._validations: dict[str, va.ValidationStage] = {}
        self._later: list[_Queued] = []
        """Validations of runs that finished while the runner drove: they go to the front of the queue."""

    def run(self) -> Outcome:
        """Run every unfinished run and missing baseline; return what finished and what failed."""
        self.layout.root.mkdir(parents=True, exist_ok=True)
        lock = try_lock(self.layout.lock)
        if lock is None:
            raise ExperimentBusyError(
                f"another `arbo experiment run` (pid {lock_owner(self.layout.lock)}) is driving "
                f"{self.layout.root}: wait for it, or stop it and run this again"
            )
        os.ftruncate(lock, 0)
        os.pwrite(lock, f"{os.getpid()}\n".encode(), 0)
        previous = signal.signal(signal.SIGTERM, _raise_stop)
        try:
            self._record_plan()
            queue = self._queue()
            return self._drive(queue)
        finally:
            signal.signal(signal.SIGTERM, previous)
            os.close(lock)

    # What to run.

    def _record_plan(self) -> None:
        plan = json.loads(self.layout.plan.read_text()) if self.layout.plan.exists() else {}
        for run in self.spec.runs():
            argv = run.argv()
            was = plan.get(run.key)
            if was is not None and was != argv and started(self.layout.run_root(run.key)):
                raise SpecError(
                    f"arm {run.arm!r} changed since {run.key} started: it ran with `arbo run "
                    f"{' '.join(was)}`, the spec now says `arbo run {' '.join(argv)}`. Put the arm's old "
                    "options back, or give the changed arm a new name (or the experiment a new name)"
                )
            plan[run.key] = argv
        write_atomic(self.layout.plan, (json.dumps(plan, indent=2) + "\n").encode())
        write_atomic(self.layout.spec, self.spec_text.encode())

    def _queue(self) -> list[_Queued]:
        runs = self.spec.runs()
        per_run = max(1, self.slots // self.parallel)
        queue = []
        for baseline, file in bl.needed(self.layout, [(r.task, r.profile, r.seed) for r in runs]):
            job = baseline.job(self.layout, file)
            queue.append(_Queued(job, 1, baseline=baseline, baseline_file=file))
            self._baselines[baseline.key] = (baseline, PENDING)
        for run in runs:
            self._states[run.key] = (PENDING, "")
            if self.spec.validate_seeds:
                self._validations[run.key] = va.ValidationStage(va.WAITING, list(self.spec.validate_seeds))
            if self._status(run).finished:
                self._states[run.key] = (FINISHED, "")
                queue += self._validation(run.key)
                continue
            job = Job(
                key=run.key,
                argv=[],  # decided once the run's lock is held (see _start)
                log=self.layout.run_log(run.key),
                lock=self.layout.run_lock(run.key),
                cpus=run.n_max,
                trains=True,
            )
            queue.append(_Queued(job, min(run.n_max, per_run), planned=run))
        return queue

    def _validation(self, key: str) -> list[_Queued]:
        """The validation job of finished run `key`, if the spec asks for one and it is not made yet."""
        seeds = self.spec.validate_seeds
        if not seeds:
            return []
        found = va.stage(self.layout.run_root(key), seeds)
        self._validations[key] = found
        if found.state not in va.TO_MAKE:
            return []
        slots = min(len(seeds), max(1, self.slots // self.parallel))
        return [_Queued(va.job(self.layout, key, seeds, slots), slots, validates=key)]

    def _argv(self, run: PlannedRun) -> list[str]:
        root = self.layout.run_root(run.key)
        if started(root):
            return ["run", "--resume", str(root), *run.resume_argv()]
        if root.exists():
            shutil.rmtree(root)  # created but never started: nothing in it was spent
        return ["run", *run.argv(), "--runs-dir", str(root.parent), "--run-id", run.run_id]

    # Driving.

    def _drive(self, queue: list[_Queued]) -> Outcome:
        outcome = Outcome()
        shown: tuple[str, ...] = ()
        with Live(console=self.console, auto_refresh=False, transient=True) as live:
            try:
                while queue or self._running:
                    queue = self._start_what_fits(queue)
                    self._reap(outcome)
                    queue, self._later = self._later + queue, []
                    if self.console.is_terminal:
                        live.update(self._display(), refresh=True)
                    else:  # the live table draws nothing there: read the runs' statuses once, for the log
                        shown = self._log_progress(shown)
                    if queue or self._running:
                        time.sleep(POLL_S)
            except (KeyboardInterrupt, _Stop):
                outcome.stopped = True
                self._stop_all()
                self._reap(outcome)
        self.console.print(self._display())
        outcome.finished = [k for k, (s, _) in self._states.items() if s == FINISHED]
        for key, found in self._validations.items():  # a validation that failed, or a record forged
            if found.state in (va.FAILED, va.UNTRUSTED):
                outcome.failed[f"validation {key}"] = found.note
        return outcome

    def _start_what_fits(self, queue: list[_Queued]) -> list[_Queued]:
        left = []
        runs_running = sum(1 for s, _ in self._running.values() if s.job.key in self._states)
        blocked = False
        for item in queue:
            is_run = item.planned is not None
            if blocked or len(self._free) < item.slots or (is_run and runs_running >= self.parallel):
                blocked = True  # in order: a big run is not starved by the small jobs behind it
                left.append(item)
                continue
            fd = try_lock(item.job.lock)
            if fd is None:
                self._set(item, WAITING, f"an earlier host (pid {lock_owner(item.job.lock)}) still runs it")
                left.append(item)
                continue
            slots = [self._free.pop(0) for _ in range(item.slots)]
            cpus = sorted({self.cpus[s % len(self.cpus)] for s in slots})
            job = item.job
            if is_run:
                job = dataclasses.replace(job, argv=self._argv(item.planned))
            elif job.stdout is not None:
                job.stdout.parent.mkdir(parents=True, exist_ok=True)
            try:
                handle = self.launcher.start(job, cpus, fd)
            except BaseException:
                self._free += slots
                raise
            self._running[job.key] = (handle, slots)
            self._set(item, RUNNING, "")
            runs_running += is_run
        return left

    def _reap(self, outcome: Outcome) -> None:
        for key, (handle, slots) in list(self._running.items()):
            code = handle.poll()
            if code is None:
                continue
            del self._running[key]
            self._free = sorted(self._free + slots)
            if key in self._baselines:
                self._reap_baseline(key, code, handle, outcome)
            elif key not in self._states:
                self._reap_validation(key, code, handle, outcome)
            elif code == 0:
                self._states[key] = (FINISHED, "")
                self._later += self._validation(key)
            else:
                why = "stopped" if outcome.stopped else f"exit {code}: {_last_line(handle.job.log)}"
                state = STOPPED if outcome.stopped else FAILED
                self._states[key] = (state, f"{why} (log: {handle.job.log})")
                if not outcome.stopped:
                    outcome.failed[key] = self._states[key][1]

    def _reap_baseline(self, key: str, code: int, handle: Started, outcome: Outcome) -> None:
        baseline, _ = self._baselines[key]
        if code != 0:
            note = f"exit {code}: {_last_line(handle.job.log)}"
            self._baselines[key] = (baseline, STOPPED if outcome.stopped else FAILED)
            if not outcome.stopped:
                outcome.failed[key] = note
            return
        try:
            record = bl.keep(self.layout, baseline, handle.job)
        except ValueError as exc:
            self._baselines[key] = (baseline, FAILED)
            outcome.failed[key] = str(exc)
            return
        shown = f"{record.score:.4f}" if record.ok else f"failed ({record.error.kind})"
        self._baselines[key] = (baseline, f"{FINISHED} {shown}")

    def _reap_validation(self, key: str, code: int, handle: Started, outcome: Outcome) -> None:
        run = key.removeprefix("validation ")
        seeds = list(self.spec.validate_seeds)
        if code != 0:
            state = va.PENDING if outcome.stopped else va.FAILED
            why = "stopped" if outcome.stopped else f"exit {code}: {_last_line(handle.job.log)}"
            self._validations[run] = va.ValidationStage(state, seeds, note=f"{why} (log: {handle.job.log})")
            return
        found = va.stage(self.layout.run_root(run), self.spec.validate_seeds)
        if found.state != va.VALIDATED:
            note = f"`arbo validate` ended, but the run's validation is {found.shown()}: {found.note}"
            found = va.ValidationStage(va.FAILED, seeds, note=note)
        self._validations[run] = found

    def _stop_all(self) -> None:
        for handle, _ in self._running.values():  # each child leads its own session: only we can stop it
            handle.interrupt()
        deadline = time.monotonic() + STOP_GRACE_S
        while self._running and time.monotonic() < deadline:
            if all(h.proc.poll() is not None for h, _ in self._running.values()):
                break
            time.sleep(0.2)
        for handle, _ in self._running.values():
            if handle.proc.poll() is None:
                handle.kill()
                handle.proc.wait()

    def _set(self, item: _Queued, state: str, note: str) -> None:
        if item.baseline is not None:
            self._baselines[item.job.key] = (item.baseline, state)
        elif item.validates is not None:
            stage = va.RUNNING if state == RUNNING else va.PENDING
            self._validations[item.validates] = va.ValidationStage(
                stage, list(self.spec.validate_seeds), note=note
            )
        else:
            self._states[item.job.key] = (state, note)

    # The display.

    def _status(self, run: PlannedRun) -> RunStatus:
        return read_status(run.key, self.layout.run_root(run.key), run.arm, run.task, run.seed)

    def _rows(self) -> list[RunStatus]:
        rows = []
        for run in self.spec.runs():
            status = self._status(run)
            state, note = self._states.get(run.key, (PENDING, ""))
            if state != PENDING or not status.finished:
                status.state, status.note = state, note or status.note
            status.validation = self._validations.get(run.key)
            rows.append(status)
        return rows

    def _title(self, rows: list[RunStatus]) -> str:
        return (
            f"experiment {self.spec.name}: {sum(r.state == FINISHED for r in rows)}/{len(rows)} runs finished"
            f"{validated_count(rows)}, "
            f"{sum(r.state == RUNNING for r in rows)} running "
            f"(parallel {self.parallel}, {self.launcher.where(self.capacity)})"
        )

    def _baselines_line(self) -> str:
        pending = [f"{b.key}: {state}" for b, state in self._baselines.values()]
        return "baselines: " + "; ".join(pending) if pending else ""

    def _display(self) -> Group:
        rows = self._rows()
        parts = [status_table(rows, self._title(rows)), Text(arms_line(rows))]
        if baselines := self._baselines_line():
            parts.append(Text(baselines))
        return Group(*parts)

    def _log_progress(self, shown: tuple[str, ...]) -> tuple[str, ...]:
        """Off a terminal (output to a file, CI) the live table never shows: instead, a timestamped line
        whenever the title or the baselines' line changes, that line alone. Returns what is shown now."""
        now = (self._title(self._rows()), self._baselines_line())
        for before, line in zip(shown or ("", ""), now, strict=True):
            if line and line != before:
                self.console.print(f"{time.strftime('%H:%M:%S')} {line}", markup=False, highlight=False)
        return now


def _raise_stop(signum, frame) -> None:
    raise _Stop()


def _last_line(log: Path) -> str:
    try:
        lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    return lines[-1][-200:] if lines else "no output"


def measure(layout: ExperimentLayout, todo: list[tuple[bl.Baseline, Path]], console: Console) -> list[str]:
    """Measure missing baselines (for `arbo report`), one per CPU; return the failures' messages."""
    cpus = sorted(os.sched_getaffinity(0))
    launcher = LocalLauncher()
    queue = list(todo)
    running: dict[str, tuple[bl.Baseline, Started, int]] = {}
    failures = []
    columns = (SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True) as bar:
        bar.add_task(f"training the task's shipped rewards: {len(todo)} baselines", total=None)
        lines: dict[str, TaskID] = {}
        try:
            while queue or running:
                while queue and len(running) < len(cpus):
                    baseline, file = queue[0]
                    job = baseline.job(layout, file)
                    fd = try_lock(job.lock)
                    if fd is None:
                        break  # another process measures it right now: wait for it
                    queue.pop(0)
                    cpu = next(c for c in cpus if c not in {r[2] for r in running.values()})
                    job.stdout.parent.mkdir(parents=True, exist_ok=True)
                    running[job.key] = (baseline, launcher.start(job, [cpu], fd), cpu)
                    lines[job.key] = bar.add_task(f"  {job.key}", total=None)
                for key, (baseline, handle, _) in list(running.items()):
                    code = handle.poll()
                    if code is None:
                        continue
                    del running[key]
                    bar.remove_task(lines.pop(key))
                    if code != 0:
                        failures.append(f"{key}: exit {code}: {_last_line(handle.job.log)}")
                        continue
                    try:
                        record = bl.keep(layout, baseline, handle.job)
                    except ValueError as exc:
                        failures.append(str(exc))
                        continue
                    shown = f"{record.score:.4f}" if record.ok else f"failed ({record.error.kind})"
                    console.print(f"baseline {key}: {shown}")
                if queue or running:
                    time.sleep(0.5)
        finally:
            for _, handle, _ in running.values():
                handle.kill()
                handle.proc.wait()
    for failure in failures:
        console.print(f"[bold red]baseline not measured[/]: {failure}")
    return failures
