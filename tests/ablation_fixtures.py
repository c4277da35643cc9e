"""Run directories under each ablation switch, laid out as the host lays them out, for the server tests."""

from __future__ import annotations

from pathlib import Path

from server_fixtures import Run, build_run, toy_facts

from arbo_mcp.host.fresh_workspace import FreshWorkspace
from arbo_mcp.host.runconfig import RunConfig, write_run_toml
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.workspace import ObservationLog, read_round, write_round, write_task_facts
from arbo_mcp.workspace.prompts import steering_prompt
from arbo_mcp.workspace.variants import Variant


def write_variant(run: Run, variant: Variant) -> None:
    """What `arbo run --history ... --schedule ...` leaves for the server: run.toml, the mirror or its
    absence, round.json's steering and bounded context, and under `--history none` the round without
    its incumbent in a fresh copy of the bootstrap commit (the host's own reset)."""
    config = RunConfig(
        run_id=run.root.name,
        task="reacher",
        budget=20,
        max_attempts=10,
        n_max=3,
        history=variant.history,
        schedule=ScheduleConfig(kind=variant.schedule),
    )
    write_run_toml(run.layout.run_toml, config)
    if not variant.mirror:
        run.layout.mirror.unlink()
    current = read_round(run.layout)
    update = {}
    if variant.bounded_context:
        update["last_round"] = ObservationLog(run.layout.observations).read()[-1].condensed()
    if not variant.steered:
        update |= {"mode": "none", "steering_prompt": ""}
    if not variant.results_shown:
        update["incumbent"] = None
        if variant.steered:
            update["steering_prompt"] = steering_prompt(
                current.mode, bootstrap_sha=run.bootstrap, variant=variant
            )
    write_round(run.layout, current.model_copy(update=update))
    if variant.fresh_workspace:
        fresh = FreshWorkspace(run.layout, run.bootstrap, toy_facts())
        for observation in ObservationLog(run.layout.observations).read():
            fresh.keep(observation.round, observation.commit)
        fresh.reset()


def variant_run(
    root: Path, history: str = "full", schedule: str = "alternating", trajectories: bool = True
) -> Run:
    """The server tests' run (two observed rounds, round 3 proposing) under one variant, on a task that
    records trajectories or (`trajectories=False`, like traffic) not."""
    run = build_run(root)
    write_variant(run, Variant(history=history, schedule=schedule))
    if not trajectories:
        run.layout.task_facts.chmod(0o644)
        write_task_facts(run.layout.task_facts, toy_facts(records_trajectories=False))
    return run
