"""The numbers of a task's world an agent needs, measured from the environment's own code.

A spec carries its world's facts as a static table (`TaskSpec.world`, `episode_steps`, `step_seconds`), so
creating a run needs no simulator (a Ray head may have none). The functions here measure the same facts
from a live environment; tests/test_task_facts.py measures every built-in task with them and checks
its table, as the traffic networks' `dims` are checked at every start. Each family's function imports
its simulator only when called.
"""

from __future__ import annotations

import json
import pprint
import statistics
from pathlib import Path
from typing import Any

from arbo_mcp.workspace.task_facts import ReferenceSpread, WorldFact

__all__ = [
    "SUITE_RECORD",
    "grid2op_world",
    "measure",
    "mujoco_world",
    "number",
    "recorded",
    "suite_spread",
    "traffic_world",
]


def number(value: float) -> str:
    """`value` to 3 significant digits, as the tables print it (-0.0 as 0)."""
    text = f"{value:.3g}"
    return "0" if text == "-0" else text


def mujoco_world(env: Any) -> tuple[tuple[WorldFact, ...], int | None, float]:
    """(facts, episode steps, seconds per step) of a gymnasium MuJoCo env: the control step, every joint
    with a range, and every actuator's control range (the action)."""
    import mujoco

    world = env.unwrapped
    model = world.model
    dt = float(world.dt)
    physics = float(model.opt.timestep)
    skip = round(dt / physics)
    facts = [
        WorldFact(
            name="control step",
            value=f"{number(dt)} s ({number(1 / dt)} Hz): {skip} MuJoCo steps of {number(physics)} s per action",
        )
    ]
    units = {mujoco.mjtJoint.mjJNT_HINGE: "rad", mujoco.mjtJoint.mjJNT_SLIDE: "m"}
    joints = []
    for j in range(model.njnt):
        kind = mujoco.mjtJoint(model.jnt_type[j])
        if kind not in units:
            continue  # a free or ball joint: the body's pose, no range
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint {j}"
        if model.jnt_limited[j]:
            low, high = model.jnt_range[j]
            joints.append(f"{name} [{number(low)}, {number(high)}] {units[kind]}")
        else:
            joints.append(f"{name} unlimited ({units[kind]})")
    facts.append(WorldFact(name="joints and their ranges", value="; ".join(joints)))
    controls = []
    for a in range(model.nu):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) or f"actuator {a}"
        low, high = model.actuator_ctrlrange[a]
        controls.append(f"{name} [{number(low)}, {number(high)}]")
    facts.append(WorldFact(name="action: one control per actuator, clipped to", value="; ".join(controls)))
    steps = env.spec.max_episode_steps if env.spec is not None else None
    return tuple(facts), steps, dt


def traffic_world(network: Any) -> tuple[tuple[WorldFact, ...], int, float]:
    """(facts, control steps per episode, seconds per control step) of a traffic network, read from a
    started simulation: per intersection its lanes (count, lengths, speed limits) and green phases."""
    from tasks.traffic import env as doc
    from tasks.traffic.simulation import NetworkEnv

    world = NetworkEnv(network)
    try:
        world.reset(seed=0)
        intersections = world.intersections
    finally:
        world.close()
    facts = [
        WorldFact(
            name="control step",
            value=f"{doc.CONTROL_STEP} s of simulated time; a phase change spends its first {doc.YELLOW} s "
            "in yellow",
        ),
        WorldFact(
            name="detection",
            value=f"incoming lanes count vehicles within {number(doc.DETECTION_RANGE)} m of the stop line; "
            "outgoing lanes count every vehicle",
        ),
    ]
    for x in intersections:
        lengths, limits = x.full_length, sorted({number(v) for v in x.speed_limit}, key=float)
        value = (
            f"{len(x.lanes)} incoming lanes of {_span(lengths)} m (speed limits {', '.join(limits)} m/s), "
            f"{len(x.out_lanes)} outgoing lanes, {len(x.greens)} green phases"
        )
        facts.append(WorldFact(name=f"intersection {x.index} ({x.tls})", value=value))
    steps = (network.end - network.begin) // doc.CONTROL_STEP
    return tuple(facts), steps, float(doc.CONTROL_STEP)


def grid2op_world(world: Any) -> tuple[tuple[WorldFact, ...], int, float]:
    """(facts, steps per scenario window, seconds per step) of the Grid2Op world: the grid's size and
    the action set."""
    from tasks.grid_case14 import env as doc

    g = world.g2o
    facts = (
        WorldFact(
            name="grid",
            value=f"{g.n_sub} substations, {g.n_line} power lines, {g.n_gen} generators, {g.n_load} loads",
        ),
        WorldFact(name="step", value=f"{doc.STEP_MINUTES} minutes of recorded demand per action"),
        WorldFact(name="actions", value=f"{world.action_space.n} discrete actions (do-nothing is 0)"),
    )
    return facts, doc.EPISODE_STEPS, float(doc.STEP_MINUTES * 60)


def _span(values: list[float]) -> str:
    low, high = number(min(values)), number(max(values))
    return low if low == high else f"{low}-{high}"


# The recorded table: measured once per change of a world, checked by tests/test_task_facts.py.

SUITE_RECORD = Path(__file__).resolve().parent.parent / "benchmarks" / "results" / "suite.jsonl"
"""The suite's measurements (benchmarks/suite_row.py appends to it); the reference spreads come from it."""


def measure(task_id: str) -> dict[str, Any]:
    """The world's facts of the task `task_id`, measured from a live environment, as `recorded` gives them."""
    import tasks

    task = tasks.make(task_id)
    network = getattr(task, "network", None)
    if network is not None:
        facts, steps, seconds = traffic_world(network)
    else:
        env = task.make_env()
        try:
            facts, steps, seconds = grid2op_world(env) if hasattr(env, "g2o") else mujoco_world(env)
        finally:
            env.close()
    return {
        "world": [fact.model_dump() for fact in facts],
        "episode_steps": steps,
        "step_seconds": seconds,
    }


def suite_spread(task_id: str, record: Path = SUITE_RECORD, profile: str = "standard") -> dict | None:
    """The reference reward's range over seeds in the suite record (the latest line per seed counts, as
    `suite_row.py --table` reads it); None if the task has no reference line."""
    latest: dict[int, dict] = {}
    for text in record.read_text().splitlines():
        line = json.loads(text)
        if line["task"] == task_id and line["which"] == "reference" and line.get("profile") == profile:
            latest[line["seed"]] = line
    if not latest:
        return None
    scores = [latest[seed]["score"] for seed in sorted(latest)]
    dates = [line["measured"][:10] for line in latest.values() if "measured" in line]
    return {
        "low": round(min(scores), 4),
        "high": round(max(scores), 4),
        "mean": round(statistics.fmean(scores), 4),
        "seeds": sorted(latest),
        "profile": profile,
        "measured": max(dates) if dates else "",
    }


def recorded(task_id: str) -> dict[str, Any]:
    """The `TaskSpec` fields `world`, `episode_steps`, `step_seconds` and `reference_spread` of a built-in
    task, from the generated table `tasks/measured.py`; none for a task the table does not hold."""
    from tasks.measured import FACTS

    entry = FACTS.get(task_id)
    if entry is None:
        return {}
    spread = entry.get("reference_spread")
    return {
        "world": tuple(WorldFact(**fact) for fact in entry["world"]),
        "episode_steps": entry["episode_steps"],
        "step_seconds": entry["step_seconds"],
        "reference_spread": ReferenceSpread(**spread) if spread else None,
    }


def main() -> None:
    """Measure every built-in task and rewrite tasks/measured.py."""
    import tasks

    table = {}
    for task_id in tasks.registered():
        entry = measure(task_id)
        entry["reference_spread"] = suite_spread(task_id)
        table[task_id] = entry
    target = Path(__file__).with_name("measured.py")
    target.write_text(
        '"""Generated by `python -m tasks.world_facts` from live environments and the suite record; do not\n'
        'edit. tests/test_task_facts.py measures every task again and compares."""\n\n'
        f"FACTS = {pprint.pformat(table, width=105, sort_dicts=True)}\n"
    )
    print(f"wrote {target}")


if __name__ == "__main__":
    main()
