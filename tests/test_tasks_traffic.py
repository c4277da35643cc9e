"""The traffic tasks on the real SUMO (libsumo): contract, metric, training through the oracle, isolation."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

import oracle
import tasks
from oracle.executors import LocalExecutor, evaluate_batch
from tasks.state import STATE_KEY
from tasks.traffic import env as traffic_env
from tasks.traffic.networks import TINY, generate_tiny, sumo_home
from tasks.traffic.simulation import fixed_time_tripinfo
from tests.conftest import jobs_of

pytestmark = pytest.mark.sumo

REFERENCE = tasks.reference_reward_file(tasks.make("traffic-tiny")).read_text()
# A different designed reward (RESCO's queue-length idea): trains side by side with the reference.
QUEUE_REWARD = """
import numpy as np

def compute_reward(state, action):
    queue = -float(np.sum(state["lane_queue"] * state["lane_mask"])) / 28.0
    return queue, {"queue": queue}
"""
RESCO_NETWORKS = ["traffic-cologne1", "traffic-cologne8", "traffic-ingolstadt7", "traffic-grid4x4"]


def test_the_tiny_network_passes_check_task_with_one_reward_call_per_intersection():
    summary = tasks.check_task(tasks.make("traffic-tiny"))
    assert summary["terms"] == {"reference": ["wait"]}
    assert -600 <= summary["metric_of_random_policy"] < 0


@pytest.mark.slow
@pytest.mark.parametrize("task_id", RESCO_NETWORKS)
def test_every_resco_network_passes_check_task(task_id):
    summary = tasks.check_task(tasks.make(task_id), rollout_steps=20, metric_episodes=1)
    assert summary["metric_of_random_policy"] < 0


def test_the_metric_is_the_mean_of_time_loss_plus_departure_delay_over_every_record(tmp_path):
    record = tmp_path / "tripinfo.xml"
    record.write_text(
        """<tripinfos>
    <tripinfo id="arrived" depart="10.00" departDelay="0.50" arrival="80.00" timeLoss="12.50"/>
    <tripinfo id="still_driving" depart="20.00" departDelay="2.00" arrival="-1.00" timeLoss="40.00"/>
    <tripinfo id="never_departed" depart="-1" departDelay="30.00" arrival="-1.00" timeLoss="0.00"/>
</tripinfos>"""
    )
    # By hand: (12.5 + 0.5) + (40 + 2) + (0 + 30) = 85 over three trips.
    assert traffic_env.average_delay(record) == pytest.approx(85 / 3)
    assert traffic_env.negative_delay(record) == pytest.approx(-85 / 3)


def test_on_a_generated_network_the_metric_charges_vehicles_that_never_entered_as_resco_does(tmp_path):
    """More demand than the tiny grid can take in 2 minutes: some vehicles never depart. RESCO charges each
    the episode's end minus its scheduled departure, read from the route file; SUMO's own records agree."""
    generate_tiny(tmp_path)
    home = sumo_home()
    subprocess.run(
        [
            sys.executable,
            str(home / "tools" / "randomTrips.py"),
            "-n",
            "tiny.net.xml",
            "-o",
            "heavy.rou.xml",
            "--seed",
            "2",
            "-b",
            "0",
            "-e",
            "200",
            "-p",
            "0.7",
            "--fringe-factor",
            "100",
        ],
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
    network = dataclasses.replace(TINY, routes="heavy.rou.xml", end=120, folder=tmp_path)
    record = fixed_time_tripinfo(network, seed=0, tripinfo=tmp_path / "tripinfo.xml")

    import xml.etree.ElementTree as ET

    departed = {
        t.get("id"): float(t.get("timeLoss")) + float(t.get("departDelay"))
        for t in ET.parse(record).getroot().iter("tripinfo")
        if t.get("depart") != "-1"
    }
    scheduled = {t.get("id"): float(t.get("depart")) for t in ET.parse(tmp_path / "heavy.rou.xml").getroot()}
    never = [
        network.end - depart
        for vid, depart in scheduled.items()
        if depart < network.end and vid not in departed
    ]
    assert len(never) > 10, "the demand was meant to overflow the network"
    expected = (sum(departed.values()) + sum(never)) / (len(departed) + len(never))
    assert traffic_env.average_delay(record) == pytest.approx(expected, rel=1e-9)


@pytest.fixture(scope="module")
def reference_alone():
    [job] = jobs_of("traffic-tiny", [("reference_reward.py", REFERENCE)])
    return oracle.evaluate(job)


def test_the_tiny_task_trains_through_the_oracle_and_scores_its_best_training_episode(reference_alone):
    result = reference_alone
    assert result.ok, result.error
    curve = result.series["negative_delay"]
    episodes = tasks.make("traffic-tiny").spec.profile("quick").episodes
    assert len(curve.values) == episodes  # one score per training episode, from its trip records
    assert result.score == max(curve.values)
    assert -600 < result.score < 0
    assert result.best_checkpoint == curve.timesteps[curve.values.index(result.score)]
    assert "gpt_reward" in result.series
    assert len(result.series["rew_wait"].values) == episodes


def test_two_sumo_candidates_train_in_parallel_without_interfering(reference_alone):
    """libsumo holds one simulation per process: each candidate gets its own learner process, so training
    two at once gives the reference exactly the result it gets alone."""
    together = evaluate_batch(
        jobs_of("traffic-tiny", [("reference_reward.py", REFERENCE), ("queue_reward.py", QUEUE_REWARD)]),
        executor=LocalExecutor(2),
    )
    assert all(r.ok for r in together), [r.error for r in together]
    reference, queue = together
    assert reference.series["negative_delay"].values == reference_alone.series["negative_delay"].values
    assert reference.score == reference_alone.score
    assert queue.series["negative_delay"].values != reference.series["negative_delay"].values
    assert "rew_queue" in queue.series


def test_a_wait_longer_than_sumos_default_memory_is_not_forgotten():
    """SUMO's accumulated waiting time forgets waits older than --waiting-time-memory (100 s by default);
    the env sets it past the episode, so a vehicle held at red for minutes keeps its whole wait."""
    from tasks.state import STATE_KEY, unpack

    task = tasks.make("traffic-tiny")
    world = task.make_env()
    world.reset(seed=0)
    longest = 0.0
    try:
        for _ in range(30):  # 300 s, always the first green: the cross street never gets green
            _, _, _, _, info = world.step([0, 0])
            for row in info[STATE_KEY]:
                state, _ = unpack(task.spec.state, task.spec.action_shape, row)
                longest = max(longest, float(state["lane_max_wait"].max()))
    finally:
        world.close()
    assert longest > 200.0


def _play(world, seed: int, actions: list[list[int]]) -> list[bytes]:
    """Each step's observation and states of one episode from reset(seed), as bytes."""
    obs, _ = world.reset(seed=seed)
    seen = [obs.tobytes()]
    for action in actions:
        obs, _, _, _, info = world.step(action)
        seen.append(obs.tobytes() + info[STATE_KEY].tobytes())
    return seen


def test_two_simulations_in_one_process_run_side_by_side_each_as_it_runs_alone():
    """libsumo holds one simulation per process; each episode runs in a process of its own, so two envs
    of one process interleave their steps and each sees exactly its episode alone."""
    task = tasks.make("traffic-tiny")
    actions = [[k % 2, (k // 3) % 2] for k in range(20)]
    first, second = task.make_env(), task.make_env()
    try:
        alone = _play(first, 0, actions)
        first.reset(seed=0)
        second.reset(seed=5)
        together = []
        for action in actions:
            together.append(first.step(action))
            second.step([1 - a for a in action])
        assert [o.tobytes() + i[STATE_KEY].tobytes() for o, _, _, _, i in together] == alone[1:]
    finally:
        first.close()
        second.close()


def test_an_episode_of_a_seed_is_the_same_whatever_ran_before_it_in_the_process(tmp_path):
    """SUMO's outcome depends on memory addresses: on cologne1, a simulation started after another closed
    in the same process went one way or another by run (a turn across oncoming traffic) from the 2nd to
    4th episode. Each episode runs in a process forked from a host that never ran SUMO, so the trip
    records of a seed are the same whether it runs first, after others, or twice."""
    network = tasks.make("traffic-cologne1").network
    seeds = [2, 3, 4, 2]
    records = {}
    for k, seed in enumerate(seeds):
        body = fixed_time_tripinfo(network, seed, tmp_path / f"{k}.xml").read_text()
        records.setdefault(seed, []).append(body[body.index("<tripinfos") :])
    for seed in reversed(seeds[:3]):
        body = fixed_time_tripinfo(network, seed, tmp_path / f"again-{seed}.xml").read_text()
        records[seed].append(body[body.index("<tripinfos") :])
    assert all(len(set(bodies)) == 1 for bodies in records.values()), {
        seed: len(set(bodies)) for seed, bodies in records.items()
    }
    assert len({bodies[0] for bodies in records.values()}) == 3  # the seeds do draw different episodes


def test_a_failure_inside_an_episode_process_reaches_the_env_as_a_sentence(tmp_path):
    from tasks.traffic.networks import tiny_folder
    from tasks.traffic.simulation import NetworkEnv

    wrong = dataclasses.replace(TINY, dims=(2, 4, 4, 3), folder=tiny_folder())
    world = NetworkEnv(wrong)
    try:
        with pytest.raises(tasks.TaskError, match=r"dims are \(2, 4, 4, 2\), the table says \(2, 4, 4, 3\)"):
            world.reset(seed=0)
    finally:
        world.close()
    missing = dataclasses.replace(TINY, folder=tmp_path)
    with pytest.raises(tasks.TaskError, match="SUMO could not run the episode"):
        fixed_time_tripinfo(missing, 0, tmp_path / "tripinfo.xml")


KILLED_MIDWAY = """
import os, signal, tasks
from tasks.traffic import episodes
world = tasks.make("traffic-tiny").make_env()
world.reset(seed=0)
world.step([0, 0])
host = episodes.host().proc.pid
print(host, open(f"/proc/{host}/task/{host}/children").read().strip(), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_process_killed_with_9_mid_episode_leaves_no_host_or_episode_process_behind():
    done = subprocess.run([sys.executable, "-c", KILLED_MIDWAY], capture_output=True, text=True, timeout=120)
    assert done.returncode == -9, done.stderr
    host, episode = (int(pid) for pid in done.stdout.split())
    deadline = time.monotonic() + 30
    while any(Path(f"/proc/{pid}").exists() and _state(pid) != "Z" for pid in (host, episode)):
        assert time.monotonic() < deadline, "the host or its episode process outlived the killed env"
        time.sleep(0.05)


def _state(pid: int) -> str:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "gone"
    return stat[stat.rindex(")") + 2]


@pytest.mark.e2e
def test_two_trainings_of_one_seed_give_the_same_curve_episode_for_episode():
    """Five training episodes of cologne1 (the network whose episodes used to diverge from the 2nd to 4th
    when SUMO restarted in the learner's process), twice with seed 0: the same delays, bit for bit."""
    episodes = 5
    steps = episodes * (3600 // traffic_env.CONTROL_STEP)
    [job] = jobs_of("traffic-cologne1", [("reference_reward.py", REFERENCE)], timesteps=steps)
    first, second = oracle.evaluate(job), oracle.evaluate(job)
    assert first.ok, first.error
    assert second.ok, second.error
    curve = first.series["negative_delay"].values
    assert len(curve) == episodes
    assert second.series["negative_delay"].values == curve
    assert first.series["gpt_reward"].values == second.series["gpt_reward"].values


@pytest.mark.slow
@pytest.mark.parametrize("task_id", RESCO_NETWORKS)
def test_every_resco_network_trains_one_quick_episode_through_the_oracle(task_id):
    [job] = jobs_of(task_id, [("reward.py", REFERENCE)])
    result = oracle.evaluate(job)
    assert result.ok, result.error
    assert len(result.series["negative_delay"].values) == 1
    assert -3600 < result.score < 0


def test_each_network_states_its_licence_and_reads_its_files_from_the_installed_sumo_rl():
    from tasks.traffic.networks import resco_folder

    for task_id in RESCO_NETWORKS:
        task = tasks.make(task_id)
        assert f"Licence of its files: {task.network.licence}" in task.spec.description
        folder = resco_folder(task.network.name)
        assert "site-packages" in str(folder)
        assert (folder / task.network.net).is_file()
    tracked = subprocess.run(
        ["git", "ls-files", "*.net.xml", "*.rou.xml", "*.sumocfg"],
        cwd=Path(__file__).parent.parent,
        capture_output=True,
        text=True,
        check=True,
    )
    assert tracked.stdout == ""


def test_arbo_tasks_lists_each_traffic_task_with_its_metric_budget_unit_and_measured_time():
    listing = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "tasks"],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "COLUMNS": "200"},
    ).stdout
    # Piped, the table is as wide as it needs: one line per task, the id first.
    rows = {line.split()[0]: line for line in listing.splitlines() if line.strip()}
    for task_id in [*RESCO_NETWORKS, "traffic-tiny"]:
        assert "negative_delay" in rows[task_id]
        assert "episodes" in rows[task_id]
    measured = tasks.make("traffic-cologne1").spec.profile("standard").seconds
    assert f"{measured / 60:.1f} min" in rows["traffic-cologne1"]
