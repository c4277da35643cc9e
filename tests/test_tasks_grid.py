"""The power-grid task on the real Grid2Op (LightSim backend): data, state, metric, training, isolation."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import oracle
import tasks
from oracle.executors import LocalExecutor, evaluate_batch
from tasks.grid_case14 import env as doc
from tasks.grid_case14 import score_record
from tasks.spec import HELD_OUT_SEED_BASE
from tasks.state import STATE_KEY, unpack
from tests.conftest import jobs_of

pytestmark = pytest.mark.grid

TASK = "grid_case14"
REFERENCE = tasks.reference_reward_file(tasks.make(TASK)).read_text()
# Another designed reward: pays survival and charges the step's operating cost; trains beside the reference.
COST_REWARD = """
def compute_reward(state, action):
    alive = 0.0 if state["game_over"] > 0 else 1.0
    cost = -float(state["operating_cost"]) / 100.0
    return alive + cost, {"alive": alive, "cost": cost}
"""


@pytest.fixture(scope="module")
def task():
    return tasks.make(TASK)


@pytest.fixture(scope="module")
def world(task):
    world = task.make_env()
    yield world
    world.close()


def test_the_grid_task_passes_check_task(task):
    summary = tasks.check_task(task, rollout_steps=60, metric_episodes=2)
    assert summary["terms"] == {"reference": ["margin"]}
    assert -100.0 <= summary["metric_of_random_policy"] <= 0.0


def test_the_276_actions_are_laid_out_as_env_py_documents(world):
    kinds = [doc.ACTION_KINDS[d.kind] for d in world.decoded]
    assert len(kinds) == 276
    expected = {0: "do_nothing", **dict.fromkeys(range(1, 22), "curtail")}
    expected |= dict.fromkeys(range(22, 58), "redispatch") | dict.fromkeys(range(58, 236), "bus")
    expected |= dict.fromkeys(range(236, 276), "line")
    assert kinds == [expected[i] for i in range(276)]
    assert {world.decoded[i].target for i in range(1, 22)} == {2, 3, 4}  # wind and the two solar units
    assert {world.decoded[i].target for i in range(22, 58)} == {0, 1, 5}  # nuclear, thermal, hydro
    assert {world.decoded[i].target for i in range(236, 276)} == set(range(20))
    assert sorted(world.decoded[i].value for i in range(236, 276)) == [-1.0] * 20 + [1.0] * 20


def test_the_state_carries_the_chosen_action_and_grid2ops_own_step_cost(world):
    """Our operating_cost (env.step_cost on the named state) equals Grid2Op's L2RPNSandBoxScore of the
    same step, under actions that redispatch and curtail (where the cost terms beyond losses appear)."""
    from grid2op.Reward import L2RPNSandBoxScore

    spec = tasks.make(TASK).spec
    official = L2RPNSandBoxScore()
    official.initialize(world.g2o)
    rng = np.random.default_rng(0)
    world.reset(seed=HELD_OUT_SEED_BASE + 2)
    seen = set()
    for _ in range(120):
        action = int(rng.choice([0, 0, 0, *range(1, 58)]))
        _, reward, terminated, truncated, info = world.step(action)
        assert reward == 0.0
        state, applied = unpack(spec.state, spec.action_shape, info[STATE_KEY])
        assert applied[0] == action
        assert applied[1] == world.decoded[action].kind
        if terminated:
            assert state["game_over"] == 1.0
            break
        expected = official(None, world.g2o, False, False, False, False)
        assert state["operating_cost"] == pytest.approx(float(expected), rel=1e-5, abs=1e-4)
        seen.add(doc.ACTION_KINDS[int(applied[1])])
        assert truncated == (state["step"] == doc.EPISODE_STEPS)
    assert {"redispatch", "curtail"} <= seen


def test_step_cost_episode_cost_and_the_score_by_hand():
    # Generators at 100, 50 and 0 MW with costs 40, 70, 0: the 70 $/MWh unit is the marginal one. Losses
    # 150 - 145 = 5 MW, |redispatch| 2 + 1 = 3 MW, curtailment up from 1 to 3 MW: 70 / 12 * 10 = 58.33 $.
    cost = doc.step_cost(
        gen_p=np.array([100.0, 50.0, 0.0]),
        load_p=np.array([100.0, 45.0]),
        gen_cost=np.array([40.0, 70.0, 0.0]),
        actual_dispatch=np.array([2.0, -1.0, 0.0]),
        curtailed_mw=3.0,
        curtailed_mw_before=1.0,
    )
    assert cost == pytest.approx(70.0 / 12.0 * 10.0)
    # Released curtailment is refunded: 70 / 12 * (5 + 3 - 2) = 35.
    assert doc.step_cost(
        np.array([100.0, 50.0, 0.0]), np.array([145.0]), np.array([40.0, 70.0, 0.0]),
        np.array([2.0, -1.0, 0.0]), 1.0, 3.0,
    ) == pytest.approx(35.0)  # fmt: skip
    # Three steps survived of five, the window cut short (no blackout): 1 + 2 + 3, then the demand of steps
    # 4 and 5 at 70 $: 6 + 70 * 90. After a blackout at step 4, only step 5's demand is charged: 6 + 70 * 50.
    demand = [10.0, 20.0, 30.0, 40.0, 50.0]
    assert doc.episode_cost([1.0, 2.0, 3.0], demand, 70.0) == pytest.approx(6306.0)
    assert doc.episode_cost([1.0, 2.0, 3.0], demand, 70.0, blackout=True) == pytest.approx(3506.0)

    fails = doc.Anchors(best=10.0, reco=50.0, do_nothing=250.0, worst=1250.0, do_nothing_completes=False)
    assert doc.scenario_score(30.0, fails) == pytest.approx(90.0)  # half way from 100 to 80
    assert doc.scenario_score(150.0, fails) == pytest.approx(40.0)  # half way from 80 to 0
    assert doc.scenario_score(750.0, fails) == pytest.approx(-50.0)  # half way from 0 to -100
    assert doc.scenario_score(1.0, fails) == 100.0  # clipped at both ends
    assert doc.scenario_score(9e9, fails) == -100.0
    # Do-nothing completes: the 80 point is dropped, 100 -> 0 spans best .. do-nothing.
    completes = doc.Anchors(best=10.0, reco=110.0, do_nothing=110.0, worst=1110.0, do_nothing_completes=True)
    assert doc.scenario_score(60.0, completes) == pytest.approx(50.0)
    assert doc.scenario_score(610.0, completes) == pytest.approx(-50.0)
    assert doc.l2rpn_score([90.0, 40.0, -50.0, -100.0]) == pytest.approx(-5.0)
    with pytest.raises(ValueError, match="must increase"):
        doc.scenario_score(1.0, doc.Anchors(10.0, 300.0, 250.0, 1250.0, False))


def test_a_played_window_is_scored_against_its_anchor_record_by_hand():
    """A 5-step window: the policy survives 2 steps at cost 100 each, blacks out at step 3 (charged
    nothing), then steps 4 and 5 are charged their demand (300 and 400 MW) at 70 $: C = 200 + 49,000 =
    49,200. Anchors: do-nothing 10,200 (failed), worst 70 * 1,100 = 77,000, so the score is
    -100 * (49,200 - 10,200) / (77,000 - 10,200) = -58.38."""
    from tasks.grid_case14.world import EpisodeRecord

    record = EpisodeRecord("tiny", step_costs=[100.0, 100.0], demand=[100.0, 200.0], steps=5, blackout=True)
    anchor = {
        "best": 50.0, "reco": 400.0, "do_nothing": 10_200.0, "worst": 77_000.0,
        "do_nothing_completes": False, "demand": [100.0, 200.0, 100.0, 300.0, 400.0], "max_price": 70.0,
    }  # fmt: skip
    assert score_record(record, anchor) == pytest.approx(-100.0 * 39_000.0 / 66_800.0)


def test_do_nothing_scores_exactly_zero_on_every_held_out_window(task):
    scores = task.scenario_scores(
        lambda obs: np.zeros(len(obs), dtype=np.int64), range(HELD_OUT_SEED_BASE, HELD_OUT_SEED_BASE + 16)
    )
    assert [name for name, _ in scores] == list(doc.HELD_OUT_SCENARIOS)
    assert all(s == pytest.approx(0.0, abs=1e-9) for _, s in scores)


def test_the_anchors_are_computed_once_and_read_from_the_cache(task):
    from tasks.grid_case14.data import anchors_path, load_anchors

    load_anchors()
    before = anchors_path().stat().st_mtime_ns
    anchors = load_anchors()
    assert anchors_path().stat().st_mtime_ns == before
    assert sorted(anchors) == sorted(doc.HELD_OUT_SCENARIOS)
    for name, a in anchors.items():
        assert a["best"] < a["reco"] <= a["do_nothing"] < a["worst"], name
        assert len(a["demand"]) == doc.EPISODE_STEPS
        assert a["do_nothing_completes"] == (a["do_nothing_steps"] == doc.EPISODE_STEPS)
    failing = [n for n, a in anchors.items() if not a["do_nothing_completes"]]
    assert len(failing) == 5, "do-nothing blacks out on five held-out windows (educ 15, 17 evening, 18)"


def test_training_and_held_out_windows_share_no_recorded_step():
    from tasks.grid_case14.data import WINDOW_ROWS, windows

    cut = windows()
    assert len(cut) == 26
    assert not set(doc.HELD_OUT_SCENARIOS) & set(doc.TRAINING_SCENARIOS)
    assert set(doc.HELD_OUT_SCENARIOS) | set(doc.TRAINING_SCENARIOS) == set(cut)
    rows = {}
    for name, (source, first) in cut.items():
        span = set(range(first, first + WINDOW_ROWS))
        for other, taken in rows.items():
            if other[0] == source:
                assert not span & taken, (name, other)
        rows[(source, name)] = span


def test_the_data_folder_is_written_once_into_the_cache_dir_never_the_repository(tmp_path):
    """A fresh cache: the first use writes the folder (windows cut from the packaged rows), a second
    use finds it; the repository and the installed grid2op stay untouched."""
    import pandas as pd

    env = {**os.environ, "ARBO_CACHE_DIR": str(tmp_path)}
    probe = "from tasks.grid_case14.data import data_dir; print(data_dir())"
    first = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    folder = tmp_path / first.stdout.strip().split(str(tmp_path) + "/", 1)[1]
    assert folder.is_dir()
    assert folder.is_relative_to(tmp_path)
    assert sorted(p.name for p in (folder / "chronics").iterdir()) == sorted(
        doc.HELD_OUT_SCENARIOS + doc.TRAINING_SCENARIOS
    )
    from tasks.grid_case14.data import packaged_data

    packaged = pd.read_csv(packaged_data() / "educ_case14_redisp/chronics/2019-01-15/load_p.csv.bz2", sep=";")
    window = pd.read_csv(folder / "chronics/educ_2019-01-15_1/load_p.csv.bz2", sep=";")
    assert np.allclose(window.to_numpy(), packaged.iloc[144:288].to_numpy())
    assert (
        folder / "chronics/educ_2019-01-15_1/start_datetime.info"
    ).read_text().strip() == "2019-01-15 11:55"
    stamp = (folder / "MANIFEST.json").stat().st_mtime_ns
    again = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert again.stdout == first.stdout
    assert (folder / "MANIFEST.json").stat().st_mtime_ns == stamp
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no half-built folder is left"


class ScriptedActions:
    """Action ids by step (do-nothing elsewhere): the same plan for our env and for Grid2Op's Runner."""

    def __init__(self, plan: dict[int, int]):
        self.plan = plan

    def __call__(self, step: int) -> int:
        return self.plan.get(step, 0)


# On educ 15 morning do-nothing blacks out after 88 steps; busbar action 68 at step 76 carries the grid
# to step 93 (found by trying every bus and line action at step 76): a score between 0 and 80.
LONGER_THAN_DO_NOTHING = ("educ_2019-01-15_0", ScriptedActions({76: 68}))
# On sandbox 0000 (second half-day), where do-nothing survives, disconnecting lines 3, 5 and 6 in turn
# from step 30 blacks the grid out: a score between -100 and 0.
BLACKOUT = ("sandbox_0000_1", ScriptedActions({30: 239, 31: 241, 32: 242}))


def test_our_score_matches_grid2ops_scorer_where_its_losses_bug_does_not_reach(task, world, tmp_path):
    """Grid2Op's ScoreL2RPN2020 reads the losses of its 100-point anchor from the load array (so that
    anchor is cost 0); every score below 80 on a window do-nothing fails, and below 0 where it survives,
    never uses that anchor. On such cases both scorers agree to a hundredth of a point; Grid2Op leaves
    out the last step's cost of every run, which is all that separates them."""
    from grid2op.Agent import BaseAgent
    from grid2op.utils import ScoreL2RPN2020

    from tasks.grid_case14.data import GRID_FILES, data_dir, load_anchors
    from tasks.grid_case14.world import make_grid2op, play

    cases = dict([LONGER_THAN_DO_NOTHING, BLACKOUT])
    folder = tmp_path / "env"
    folder.mkdir()
    for name in GRID_FILES:
        shutil.copyfile(data_dir() / name, folder / name)
    for name in cases:
        shutil.copytree(data_dir() / "chronics" / name, folder / "chronics" / name)
    names = sorted(cases)  # Grid2Op plays the chronics in name order

    anchors = load_anchors()
    ours = {}
    for name in names:
        plan = cases[name]
        seed = HELD_OUT_SEED_BASE + doc.HELD_OUT_SCENARIOS.index(name)
        record = play(world, seed, lambda obs, g, plan=plan: plan(world._step))
        ours[name] = (record.played, score_record(record, anchors[name]))

    g2o = make_grid2op(folder, cached=False)  # the Runner and the cache do not mix (grid2op says)
    actions = world.actions

    class Scripted(BaseAgent):
        def __init__(self):
            super().__init__(g2o.action_space)
            self.episode = -1

        def reset(self, obs):
            self.episode += 1

        def act(self, obs, reward, done=False):
            plan = cases[names[self.episode]]
            return actions[plan(int(obs.current_step))]

    scorer = ScoreL2RPN2020(
        g2o, nb_scenario=len(names), env_seeds=[0] * len(names), agent_seeds=[0] * len(names)
    )
    theirs, survived, _ = scorer.get(Scripted())
    for name, their_score, their_survived in zip(names, theirs, survived, strict=True):
        assert ours[name] == (their_survived, pytest.approx(float(their_score), abs=0.01)), name
    assert 0.0 < ours[LONGER_THAN_DO_NOTHING[0]][1] < 80.0
    assert -100.0 < ours[BLACKOUT[0]][1] < 0.0


@pytest.fixture(scope="module")
def reference_alone():
    [job] = jobs_of(TASK, [("reference_reward.py", REFERENCE)])
    return oracle.evaluate(job)


@pytest.mark.e2e
@pytest.mark.timeout(1800)
def test_the_quick_profile_trains_through_the_oracle_and_scores_held_out_windows(reference_alone):
    result = reference_alone
    assert result.ok, result.error
    budget = tasks.make(TASK).spec.profile("quick")
    curve = result.series["l2rpn_score"]
    assert len(curve.values) == budget.checkpoints
    assert result.score == max(curve.values)
    assert -100.0 <= result.score <= 100.0
    assert result.timesteps >= budget.timesteps
    assert "rew_margin" in result.series


# Two learners and two scorers start Grid2Op, torch and SB3 each: minutes on a loaded machine.
@pytest.mark.e2e
@pytest.mark.timeout(1800)
def test_two_grid_candidates_train_in_parallel_and_the_reference_gets_what_it_gets_alone(reference_alone):
    """Each candidate has its own learner process (and Grid2Op env); training two at once changes
    neither: the reference comes back with exactly its score alone, the other reward with its own terms."""
    together = evaluate_batch(
        jobs_of(TASK, [("reference_reward.py", REFERENCE), ("cost_reward.py", COST_REWARD)]),
        executor=LocalExecutor(2),
    )
    assert all(r.ok for r in together), [r.error for r in together]
    reference, cost = together
    assert reference.score == reference_alone.score
    assert reference.series["rew_margin"].values == reference_alone.series["rew_margin"].values
    assert {"rew_alive", "rew_cost"} <= set(cost.series)
