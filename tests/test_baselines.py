"""The baseline methods' parts, each against the formula or the rule its paper and code give: settings,
the feedback text, the code parser, RF-Agent's UCT and backup, ShinkaEvolve's parent weights, diffs and
inspirations, REvolve's elite list, R*'s modules, crossover and alignment; and the host's registration."""

from __future__ import annotations

import math
import random
import shlex
import socket

import pytest

from arbo_mcp.experiments.spec import parse_spec
from arbo_mcp.host import agents
from arbo_mcp.host.agents import build_launch, kind_of, own_n_max, shell_capable
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.shared import TokenUsage
from clients import baselines
from clients.baselines import alignment, probe
from clients.baselines.base import rank_weights
from clients.baselines.errors import ModuleFormatError, PatchError, ProbeError, SettingsError
from clients.baselines.feedback import curve_line, policy_feedback
from clients.baselines.llm import strip_reasoning
from clients.baselines.modules import crossover, parse_modular
from clients.baselines.prompts import extract_code
from clients.baselines.revolve import REvolve
from clients.baselines.rf_agent import RFAgent, Tree, parse_rating, parse_thought, uct_scores
from clients.baselines.rstar import crossover_child
from clients.baselines.session import READS, WRITES, Evaluated, missing_tools
from clients.baselines.settings import parse_settings
from clients.baselines.shinka import Shinka, parent_weights
from clients.baselines.shinka_patch import apply_diff, ensure_markers
from clients.baselines.store import Pending, Proposal
from clients.baselines.usage import RoleUsage, Usage, parse_usage

# Settings


def test_each_method_defaults_to_the_seed_papers_settings():
    eureka, revolve, rf, rstar, shinka = (parse_settings(m, []) for m in baselines.METHODS)
    assert (eureka.samples, eureka.batch_size, eureka.temperature) == (4, 4, 1.0)
    assert (revolve.samples, revolve.elite_size, revolve.crossover_prob) == (4, 13, 0.5)
    assert rf.action_counts == (2, 2, 2, 1, 1)
    assert rf.batch_size == 8
    assert (rf.uct_start, rf.uct_end, rf.thought_align, rf.self_verify) == (0.4, 0.1, True, True)
    assert (rstar.population, rstar.reflections, rstar.crossovers, rstar.critics, rstar.retrain_top) == (
        16,
        12,
        4,
        5,
        2,
    )
    assert rstar.batch_size == 18
    assert rstar.initial_size == 16
    assert (shinka.batch_size, shinka.num_islands, shinka.archive_size, shinka.elite_ratio) == (1, 2, 40, 0.3)
    assert (shinka.parent_lambda, shinka.patch_probs, shinka.novelty_judge) == (10.0, (0.6, 0.3, 0.1), True)
    assert shinka.embed_sim_threshold is None  # the seed paper: the embedding filter off, the judge on


def test_overrides_take_numbers_booleans_tuples_and_none():
    rf = parse_settings("rf-agent", ["action_counts=1,0,1,0,0", "initial_size=2", "self-verify=false"])
    assert (rf.action_counts, rf.initial_size, rf.self_verify, rf.batch_size) == (
        (1, 0, 1, 0, 0),
        2,
        False,
        2,
    )
    shinka = parse_settings("shinka", ["embed_sim_threshold=0.99", "max_tokens=none"])
    assert (shinka.embed_sim_threshold, shinka.max_tokens) == (0.99, None)


def test_an_unknown_setting_is_refused_with_the_settings_the_method_has():
    with pytest.raises(
        SettingsError, match="key one of temperature, max_tokens, samples, samples_per_request"
    ):
        parse_settings("eureka", ["sample=16"])
    with pytest.raises(SettingsError, match="samples: Input should be greater than or equal to 1"):
        parse_settings("eureka", ["samples=0"])
    with pytest.raises(SettingsError, match="no baseline method 'funsearch'"):
        parse_settings("funsearch", [])


# The host's registration


def test_a_baseline_agent_needs_an_endpoint_and_takes_its_batch_as_n_max():
    common = {"run_id": "r", "task": "reacher", "budget": 8, "max_attempts": 8}
    endpoint = {"base_url": "http://127.0.0.1:1/v1", "model": "m"}
    with pytest.raises(ValueError, match="--agent baseline:eureka needs --base-url and --model"):
        RunConfig(**common, n_max=4, agent="baseline:eureka")
    with pytest.raises(ValueError, match=r"proposes 8 candidates a round \(its batch\), so N_max is 8"):
        RunConfig(**common, n_max=4, agent="baseline:rf-agent", **endpoint)
    with pytest.raises(ValueError, match="baseline:rstar takes --agent-arg key=value"):
        RunConfig(**common, n_max=18, agent="baseline:rstar", agent_args=["pop=3"], **endpoint)
    with pytest.raises(ValueError, match="agent 'baseline:funsearch'"):
        RunConfig(**common, n_max=4, agent="baseline:funsearch", **endpoint)
    config = RunConfig(**common, n_max=2, agent="baseline:eureka", agent_args=["samples=2"], **endpoint)
    assert config.n_max == own_n_max("baseline:eureka", ["samples=2"]) == 2
    assert own_n_max("baseline:shinka", []) == 1
    assert own_n_max("openai", []) is None
    assert kind_of("baseline:shinka").endpoint
    assert kind_of("openai").endpoint
    assert not kind_of("claude").endpoint


def test_an_experiment_plans_each_baseline_arm_at_its_batch_and_the_others_at_the_default():
    spec = parse_spec(
        {
            "name": "b", "task": "reacher", "seeds": [0], "budget": 8, "profile": "quick",
            "base_url": "http://127.0.0.1:1/v1", "model": "m",
            "arms": {
                "openai": {"agent": "openai"},
                "eureka": {"agent": "baseline:eureka", "agent_arg": ["samples=2"]},
                "rf-agent": {"agent": "baseline:rf-agent"},
                "shinka": {"agent": "baseline:shinka"},
            },
        }
    )  # fmt: skip
    assert {run.arm: run.n_max for run in spec.runs()} == {
        "openai": 4,
        "eureka": 2,
        "rf-agent": 8,
        "shinka": 1,
    }


def test_a_baseline_is_launched_as_its_own_mcp_only_process_with_its_state_folder_and_settings(tmp_path):
    config = RunConfig(
        run_id="r", task="reacher", budget=8, max_attempts=8, n_max=1, seed=3, agent="baseline:shinka",
        agent_args=["num_islands=3"], base_url="http://127.0.0.1:1/v1", model="m", api_key_env="KEY",
        history="no-belief", schedule=ScheduleConfig(kind="none"),
    )  # fmt: skip
    launch = build_launch(config, tmp_path, tmp_path / "workspace", "prompt", tmp_path / "scratch", tmp_path)
    argv = launch.argv
    assert argv[1:5] == ["-m", "clients.baselines", "--method", "shinka"]
    assert argv[argv.index("--state-dir") + 1] == str(tmp_path / baselines.STATE_DIR)
    assert argv[argv.index("--seed") + 1] == "3"
    assert argv[argv.index("--set") + 1] == "num_islands=3"
    assert argv[argv.index("--api-key-env") + 1] == "KEY"
    assert not launch.prompt_on_stdin
    # The state folder exists before the launch, beside workspace/ and host/, and the sandbox shows it
    # writable (the launch's scratch): the rest of the run stays hidden.
    assert launch.scratch == (tmp_path / baselines.STATE_DIR,)
    assert (tmp_path / baselines.STATE_DIR).is_dir()
    assert not shell_capable("baseline:shinka")
    # Its MCP server serves the run's switches (the sandbox hides run.toml from the server it starts).
    server = shlex.split(argv[argv.index("--server-command") + 1])
    assert server[server.index("--history") + 1] == "no-belief"
    assert server[server.index("--schedule") + 1] == "none"
    assert "--session" not in argv


def test_the_usage_line_is_read_back_and_text_echoed_from_the_model_cannot_pass_for_it():
    roles = {"propose": RoleUsage(), "judge": RoleUsage(), "embed": RoleUsage()}
    roles["propose"].add(2, 100, 20)
    roles["judge"].add(1, 30, 5)
    usage = Usage.of(roles, candidates=2, stop="committed")
    assert (usage.prompt_tokens, usage.completion_tokens, set(usage.roles)) == (130, 25, {"propose", "judge"})
    forged = "    " + Usage.of({}, 0, "committed").line()
    transcript = f"[baseline] note\n{usage.line()}\n{forged}\n"
    assert parse_usage(transcript) == usage
    assert agents.parse_usage("baseline:eureka", transcript) == TokenUsage(
        prompt_tokens=130, completion_tokens=25
    )
    unknown = {"propose": RoleUsage()}
    unknown["propose"].add(1, None, None)
    assert Usage.of(unknown, 1, "committed").prompt_tokens is None


def test_a_server_without_the_history_tools_is_refused_with_the_variant_to_use():
    everything = set(READS | WRITES | {"get_trajectories", "write_analysis"})
    assert missing_tools("eureka", everything) is None
    assert missing_tools("rstar", everything, frozenset({"get_trajectories"})) is None
    text = missing_tools("revolve", everything - {"list_candidates", "get_curves"})
    assert "baseline:revolve needs the MCP tools get_curves, list_candidates" in text
    assert "--history full" in text
    assert "--history no-belief" in text
    assert "get_trajectories" in missing_tools(
        "rstar", everything - {"get_trajectories"}, frozenset({"get_trajectories"})
    )


# The feedback text and the parser


def test_a_curve_line_shows_every_kth_value_as_eureka_writes_it():
    values = [i / 10 for i in range(21)]
    line = curve_line("distance", values)
    assert line == (
        "distance: ['0.00', '0.20', '0.40', '0.60', '0.80', '1.00', '1.20', '1.40', '1.60', '1.80', '2.00'], "
        "Max: 2.00, Mean: 1.00, Min: 0.00 \n"
    )
    assert curve_line("x", [0.5, 0.25]) == "x: ['0.50', '0.25'], Max: 0.50, Mean: 0.38, Min: 0.25 \n"


def test_policy_feedback_shows_each_term_and_the_metric_as_task_score_and_leaves_the_total_out():
    curves = {
        "gpt_reward": [1.0, 2.0],
        "rew_effort": [-0.1, -0.2],
        "rew_distance": [-1.0, -0.5],
        "success_rate": [0.0, 0.3],
    }
    text = policy_feedback(curves, "success_rate")
    lines = text.splitlines()
    assert [line.split(":")[0] for line in lines[1:]] == ["distance", "effort", "task_score"]
    assert "gpt_reward" not in text
    assert lines[-1] == "task_score: ['0.00', '0.30'], Max: 0.30, Mean: 0.15, Min: 0.00 "


def test_the_parser_takes_the_first_python_block_adds_missing_imports_and_strips_reasoning():
    reply = strip_reasoning(
        "<think>Maybe ```python\ndef compute_reward(s, a): return 0, {}\n```</think>Final:\n"
        "```python\ndef compute_reward(state, action):\n    d = np.abs(math.pi)\n    return -d, {'d': -d}\n```\n"
        "```python\ndef compute_reward(state, action):\n    return 1, {}\n```"
    )
    code = extract_code(reply)
    assert code.startswith(
        "import math\nimport numpy as np\ndef compute_reward(state, action):\n    d = np.abs"
    )
    assert extract_code("no code here") is None
    assert extract_code("```python\nprint('no reward')\n```") is None
    assert strip_reasoning("half a trace</think> answer") == "answer"


# RF-Agent


def hand_built_tree() -> Tree:
    """root -> A (Q 0.2, 3 visits, verify 0.5), B (Q 0.8, 5, -0.2) -> G (Q 1.0, 1), C (Q 0.0, 1, 0.9)."""
    tree = Tree()
    for action, q, visits, verify in (
        ("initialise", 0.2, 3, 0.5),
        ("initialise", 0.8, 5, -0.2),
        ("initialise", 0.0, 1, 0.9),
    ):
        node = tree.add(0, action)
        node.update(status="trained", Q=q, reward=q, visits=visits, verify=verify)
    grandchild = tree.add(2, "mutation_parameter")
    grandchild.update(status="trained", Q=1.0, reward=1.0, visits=1)
    tree.nodes[0]["visits"] = 9
    return tree


def by_hand(q: float, visits: int, verify: float, c: float) -> float:
    # Qmin 0 and Qmax 1.0 over the whole tree; the root has 9 visits; siblings' verify 0.5, -0.2, 0.9.
    softmax = math.exp(verify) / sum(math.exp(v) for v in (0.5, -0.2, 0.9))
    return q / (1.0 + 1e-8) + c * math.sqrt(2 * math.log(10) / visits) + c * softmax


def test_uct_picks_the_child_the_formula_says_and_descends_to_a_leaf():
    tree = hand_built_tree()
    leaf, steps = tree.select(c=0.4, max_depth=16)
    root_scores = steps[0]["scores"]
    assert root_scores == pytest.approx(
        {1: by_hand(0.2, 3, 0.5, 0.4), 2: by_hand(0.8, 5, -0.2, 0.4), 3: by_hand(0.0, 1, 0.9, 0.4)}
    )
    assert max(root_scores, key=root_scores.get) == 2  # B: 1.250 against A 0.829 and C 1.058
    assert leaf == 4
    assert [s["at"] for s in steps] == [0, 2]


def test_a_larger_uct_constant_favours_the_least_visited_child():
    tree = hand_built_tree()
    children = tree.evaluated(0)
    scores = uct_scores(children, 9, 1.0, 0.0, 1.0)
    assert scores == pytest.approx(
        [by_hand(0.2, 3, 0.5, 1.0), by_hand(0.8, 5, -0.2, 1.0), by_hand(0.0, 1, 0.9, 1.0)]
    )
    assert max(range(3), key=scores.__getitem__) == 2  # C
    assert tree.select(c=0.4, max_depth=1)[0] == 2  # stops at depth 1


def test_the_uct_constant_anneals_linearly_from_0_4_to_0_1():
    method = RFAgent(parse_settings("rf-agent", []), {})
    for sims, c in ((0, 0.4), (40, 0.25), (80, 0.1), (200, 0.1)):
        method.sims = sims
        assert method.c(80) == pytest.approx(c)


def test_backup_mixes_each_ancestors_q_with_its_childrens_best_and_mean():
    tree = Tree()
    a = tree.add(0, "initialise")
    a.update(status="trained", Q=0.5, reward=0.5, visits=1)
    x = tree.add(a["id"], "mutation_mechanism")
    x.update(status="trained", reward=0.9)
    tree.backup(x, d=0.5, best_gamma=0.7, mean_gamma=0.15)
    assert (x["Q"], x["visits"]) == (0.9, 1)
    keep = 1 - 0.7 - 0.15 * 0.5
    assert a["Q"] == pytest.approx(keep * 0.5 + 0.7 * 0.9 + 0.075 * 0.9)
    assert a["visits"] == 2
    assert tree.nodes[0]["Q"] == pytest.approx(0.7 * a["Q"] + 0.075 * a["Q"])
    assert tree.nodes[0]["visits"] == 1


def test_rf_agent_reads_the_braced_thought_and_the_bracketed_rating():
    assert parse_thought("{Reach fast.}\n```python\nX = {'a': 1}\n```") == "Reach fast."
    assert parse_thought("```python\nX = {'a': 1}\n```") == ""
    assert (parse_rating("I'd say [0.35]."), parse_rating("[7]"), parse_rating("no idea")) == (0.35, 1.0, 0.0)


# REvolve


def evaluated(file: str, score: float | None, index: int) -> Evaluated:
    kind = None if score is not None else "exception"
    return Evaluated(file=file, round=1, index=index, score=score, failure=kind, failure_message=None,
                     curves={"rew_d": [0.0, 1.0], "success_rate": [score or 0.0]}, acceptance_key="success_rate")  # fmt: skip


@pytest.mark.anyio
async def test_revolves_elite_list_keeps_the_13_best_trained_best_first_and_weights_them_by_rank():
    method = REvolve(parse_settings("revolve", []), {})
    scores = [0.5, None, 0.1, 0.9, 0.9, *[i / 100 for i in range(12)]]
    pending = Pending(round=1, proposals=[Proposal(index=i + 1, code=f"# {i}") for i in range(len(scores))])
    results = {i + 1: evaluated(f"iteration_001/reward{i + 1}.py", s, i + 1) for i, s in enumerate(scores)}
    await method.observe(None, pending, results)
    assert len(method.elites) == 13
    assert [e["file"] for e in method.elites[:3]] == [
        "iteration_001/reward4.py",
        "iteration_001/reward5.py",
        "iteration_001/reward1.py",
    ]
    assert "iteration_001/reward2.py" not in {e["file"] for e in method.elites}  # it failed
    assert [e["score"] for e in method.elites] == sorted((e["score"] for e in method.elites), reverse=True)
    assert rank_weights(4, 1.0) == [1 / 2, 1 / 3, 1 / 4, 1 / 5]


# ShinkaEvolve


def test_shinka_parent_weights_follow_the_formula_on_a_hand_built_archive():
    scores, children = [0.1, 0.2, 0.4, 0.4, 0.9], [0, 2, 1, 0, 3]
    # median 0.4; absolute deviations 0.3, 0.2, 0, 0, 0.5, so MAD 0.2; lambda 10.
    raw = [1 / (1 + math.exp(-10 * (s - 0.4) / 0.2)) / (1 + n) for s, n in zip(scores, children, strict=True)]
    assert parent_weights(scores, children, 10.0) == pytest.approx([w / sum(raw) for w in raw])
    # Equal scores: the MAD is 0 and its floor 1e-6 leaves every sigmoid at 1/2; children decide.
    assert parent_weights([0.3, 0.3], [0, 1], 10.0) == pytest.approx([2 / 3, 1 / 3])


def shinka_with(scores_by_island: dict[int, list[float]], children: dict[int, int] | None = None) -> Shinka:
    programs = []
    for island, scores in scores_by_island.items():
        for score in scores:
            ident = len(programs)
            programs.append(
                {
                    "id": ident,
                    "island": island,
                    "score": score,
                    "correct": True,
                    "children": (children or {}).get(ident, 0),
                    "code": f"# {ident}",
                }
            )
    return Shinka(
        parse_settings("shinka", []), {"programs": programs, "archive": [p["id"] for p in programs]}
    )


class _Ctx:
    """Only the seeded random source the selection draws from."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)


def test_shinka_samples_the_parent_from_its_island_with_those_weights():
    method = shinka_with({0: [0.1, 0.2, 0.4, 0.4, 0.9], 1: [0.95]}, children={1: 2, 2: 1, 4: 3})
    _, weights = method.sample_parent(_Ctx(0), 0)
    assert weights == pytest.approx(parent_weights([0.1, 0.2, 0.4, 0.4, 0.9], [0, 2, 1, 0, 3], 10.0))
    counts = [0] * 5
    ctx = _Ctx(1)
    for _ in range(4000):
        counts[method.sample_parent(ctx, 0)[0]["id"]] += 1
    assert [c / 4000 for c in counts] == pytest.approx(weights, abs=0.03)


def test_shinka_inspirations_take_the_islands_best_and_top_k_without_the_parent_in_ascending_order():
    method = shinka_with({0: [0.1, 0.2, 0.4, 0.9], 1: [0.95]})
    parent = method.programs[2]
    chosen = method.inspirations(_Ctx(0), 0, parent)
    # The global best (0.95) is on island 1, so the archive pick is random; top-k is the island's best.
    assert 3 in [p["id"] for p in chosen]
    assert parent not in chosen
    assert len(chosen) == 2
    assert [p["score"] for p in chosen] == sorted(p["score"] for p in chosen)
    on_best_island = method.inspirations(_Ctx(0), 0, method.programs[0])
    assert {p["id"] for p in on_best_island} >= {3}


def test_a_diff_applies_inside_the_evolve_block_only():
    code = ensure_markers(
        "import numpy as np\n\nSCALE = 2.0\n\ndef compute_reward(state, action):\n    return SCALE, {}\n"
    )
    assert code.splitlines()[:3] == ["import numpy as np", "", "# EVOLVE-BLOCK-START"]
    assert code.rstrip().endswith("# EVOLVE-BLOCK-END")
    assert ensure_markers(code) == code
    patched = apply_diff(code, "<<<<<<< SEARCH\nSCALE = 2.0\n=======\nSCALE = 3.0\n>>>>>>> REPLACE")
    assert "SCALE = 3.0" in patched
    assert "SCALE = 2.0" not in patched
    with pytest.raises(PatchError, match="not in the EVOLVE block"):
        apply_diff(code, "<<<<<<< SEARCH\nimport numpy as np\n=======\nimport os\n>>>>>>> REPLACE")
    with pytest.raises(PatchError, match="holds no"):
        apply_diff(code, "SCALE = 3.0")


# R*

RECEIVER = """
import numpy as np
PARAMS = {"distance": {"scale": 1.0}, "effort": {"scale": 0.1}}
WEIGHTS = {"distance": 1.0, "effort": 0.5}
def gap(state):
    return float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))
def distance(state, action, p):
    return -p["scale"] * gap(state)
def effort(state, action, p):
    return -p["scale"] * float(np.sum(np.square(action)))
"""
DONOR = """
import numpy as np
PARAMS = {"closeness": {"temperature": 0.1}, "distance": {"scale": 3.0}}
WEIGHTS = {"closeness": 2.0, "distance": 0.25}
def near(state):
    return float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))
def closeness(state, action, p):
    return float(np.exp(-near(state) / p["temperature"]))
def distance(state, action, p):
    return -p["scale"] * near(state) ** 2
def compute_reward(state, action):
    return 0.0, {}
"""


def test_module_crossover_inserts_the_donors_modules_with_their_parameters_weights_and_helpers():
    receiver, donor = parse_modular(RECEIVER), parse_modular(DONOR)
    child = crossover(receiver, donor, ["closeness", "distance"])
    assert list(child.weights) == ["distance", "effort", "closeness"]
    assert child.modules["distance"] == donor.modules["distance"]
    assert child.modules["effort"] == receiver.modules["effort"]
    assert child.weights == {"distance": 0.25, "effort": 0.5, "closeness": 2.0}
    assert child.params["closeness"] == {"temperature": 0.1}
    assert "near" in child.helpers
    assert "gap" in child.helpers
    again = parse_modular(child.code())
    assert (again.modules, again.weights, again.params) == (child.modules, child.weights, child.params)
    assert "def compute_reward(state, action):" in child.code()
    assert "return 0.0, {}" not in child.code()


def test_a_crossover_child_holds_modules_of_both_parents():
    receiver, donor = parse_modular(RECEIVER), parse_modular(DONOR)
    for seed in range(20):
        child, moved = crossover_child(receiver, donor, random.Random(seed))
        assert moved
        assert set(moved) <= set(donor.modules)
        kept = [m for m in receiver.modules if m not in moved]
        assert all(child.modules[m] == donor.modules[m] for m in moved)
        assert all(child.modules[m] == receiver.modules[m] for m in kept)


def test_a_reply_outside_the_module_form_is_refused_with_what_is_wrong():
    with pytest.raises(ModuleFormatError, match="no function effort"):
        parse_modular('WEIGHTS = {"effort": 1.0}\nPARAMS = {}\ndef other(s, a, p):\n    return 0\n')
    with pytest.raises(ModuleFormatError, match="must take exactly"):
        parse_modular('WEIGHTS = {"effort": 1.0}\ndef effort(state, action):\n    return 0\n')
    with pytest.raises(ModuleFormatError, match="literal dict"):
        parse_modular("WEIGHTS = dict(effort=1.0)\ndef effort(state, action, p):\n    return 0\n")
    with pytest.raises(ModuleFormatError, match="identifier"):
        parse_modular('WEIGHTS = {"compute_reward": 1.0}\n')
    with pytest.raises(ModuleFormatError, match="identifier"):
        parse_modular(
            'WEIGHTS = {"effort\\n": 1.0}\nPARAMS = {}\ndef effort(state, action, p):\n    return 0\n'
        )


def test_critic_labels_count_only_where_every_metric_agrees_and_half_the_critics_vote():
    first = {"gap": [0.1, 0.1, 0.5, 0.2], "speed": [1.0, 3.0, 1.0, 1.0]}
    second = {"gap": [0.2, 0.2, 0.4, 0.2], "speed": [2.0, 2.0, 0.5, 1.0]}
    assert alignment.step_labels(first, second, {"gap": "lower", "speed": "lower"}) == [1, 0, -1, 0]
    assert alignment.vote([[1, 1, -1, 0], [1, 0, -1, 0], [0, -1, 1, 1]]) == [1, 0, -1, 0]
    assert alignment.vote([[1, 1], [-1, 0]]) == [0, 1]


def test_segments_are_runs_of_one_label_at_least_the_minimum_long():
    voted = [1] * 6 + [0] * 2 + [-1] * 5 + [-1, 1, 1]
    found = alignment.segments(voted, 0, 1, 6)
    assert [(s.start, s.stop, s.label) for s in found] == [(0, 6, 1), (8, 14, -1)]


def test_the_alignment_keeps_the_parameters_whose_modules_rank_segments_as_the_critics_do():
    rng = random.Random(0)
    segs, steps = [], 8
    labels = [1, -1] * 10
    for k, label in enumerate(labels):
        segs.append(alignment.Segment(first=2 * k, second=2 * k + 1, start=0, stop=steps, label=label))
    offsets = [i * steps for i in range(2 * len(labels))]
    # Setting 1's module is larger on the preferred trajectory; setting 0's says nothing.
    informative = [
        1.0 if labels[(i // steps) // 2] == (1 if (i // steps) % 2 == 0 else -1) else 0.0
        for i in range(len(offsets) * steps)
    ]
    noise = [rng.random() for _ in range(len(offsets) * steps)]
    settings = [({"m": {"s": 1.0}}, {"m": noise}), ({"m": {"s": 2.0}}, {"m": informative})]
    fit = alignment.fit_alignment(settings, {"m": 1.0}, segs, offsets, random.Random(1), 0.7)
    assert fit.params == {"m": {"s": 2.0}}
    assert fit.accuracy == 1.0
    assert (fit.train, fit.validate) == (14, 6)
    assert fit.weights["m"] == pytest.approx(1.0)
    assert alignment.fit_alignment(settings, {"m": 1.0}, segs[:1], offsets, rng, 0.7) is None


def test_parameter_draws_scale_every_number_and_keep_its_sign():
    params = {"a": {"scale": -2.0, "on": True, "name": "x"}, "b": {"t": 0.5}}
    drawn = alignment.perturb(params, random.Random(3), 0.5)
    assert drawn["a"]["scale"] < 0
    assert drawn["a"]["on"] is True
    assert drawn["a"]["name"] == "x"
    assert drawn["b"]["t"] > 0
    assert drawn != params
    assert params["a"]["scale"] == -2.0


def test_llm_written_critic_code_runs_where_it_can_read_or_write_no_file_and_connect_nowhere(tmp_path):
    # R*'s critics and modules are the model's code; the proposer's sandbox leaves its state folder and
    # the workspace writable, so the probe child must not be able to write there (or anywhere), nor read
    # anything to quote (tests/test_critic_confinement.py has the rest).
    target = tmp_path / "state.json"
    target.write_text("{}")
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    layout = [("x", []), ("action", [1])]
    attempts = {
        "append": f"open({str(target)!r}, 'a').write('forged')",
        "truncate": f"open({str(target)!r}, 'w')",
        "create": f"open({str(tmp_path / 'new.txt')!r}, 'x')",
        "remove": f"__import__('os').unlink({str(target)!r})",
        "connect": f"__import__('socket').create_connection(('127.0.0.1', {port}), timeout=5)",
    }
    try:
        for what, line in attempts.items():
            code = f"METRICS = {{'x': 'lower'}}\n\n\ndef measure(state, action):\n    {line}\n    return {{'x': 0.0}}\n"
            with pytest.raises(ProbeError, match="PermissionError"):
                probe.critic_metrics(code, layout, [[0.0, 0.0]])
            assert target.read_text() == "{}", what
        assert not (tmp_path / "new.txt").exists()
        reading = f"METRICS = {{'x': 'lower'}}\nSEEN = open({str(target)!r}).read()\n\n\ndef measure(state, action):\n    return {{'x': float(len(SEEN))}}\n"
        with pytest.raises(ProbeError, match="PermissionError"):
            probe.critic_metrics(reading, layout, [[0.0, 0.0]])
    finally:
        listener.close()
