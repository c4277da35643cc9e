"""The experiment spec: an arm is a partial of the run options `arbo run` parses into, every bad input
refused with a sentence, before anything starts."""

from __future__ import annotations

import tomllib
from typing import Literal

import pytest
from click.testing import CliRunner

from arbo_mcp.cli import main as arbo
from arbo_mcp.cli.options import model_options
from arbo_mcp.cli.run import run as run_command
from arbo_mcp.experiments import ARM_KEYS, SpecError, parse_spec
from arbo_mcp.experiments.example import EXAMPLE
from arbo_mcp.experiments.status import read_status
from arbo_mcp.host.model_options import argv, check, option_fields
from arbo_mcp.host.runconfig import RunOptions
from arbo_mcp.workspace import ObservationLog, read_observations
from tests.test_observation_log import observation

ISSUE_ARMS = ["minimax", "qwen", "claude", "no-belief", "explore-only", "iid", "codex-bare"]


def spec(**top) -> dict:
    data = {
        "name": "demo",
        "task": "reacher",
        "seeds": [0, 1],
        "profile": "quick",
        "budget": 4,
        "arms": {"a": {"agent": "scripted"}, "b": {"agent": "scripted", "n_max": 2}},
    }
    data.update(top)
    return data


def test_an_unknown_key_is_an_error_that_names_it_and_the_allowed_keys():
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(arms={"a": {"agent": "scripted", "temprature": 0.7}}))
    message = str(caught.value)
    assert "[arms.a]" in message
    assert "unknown key 'temprature'" in message
    for allowed in ("budget", "n_max", "n0", "agent", "agent_arg", "model", "base_url", "api_key_env"):
        assert allowed in message


def test_an_unknown_top_level_key_is_refused_the_same_way():
    with pytest.raises(SpecError, match="unknown key 'budgit'"):
        parse_spec(spec(budgit=3))


def test_options_the_runner_sets_itself_are_refused_with_what_to_do_instead():
    with pytest.raises(SpecError, match=r"'seed' is set by the experiment runner: list the seeds once"):
        parse_spec(spec(seed=3))
    with pytest.raises(SpecError, match="'resume' is set by the experiment runner"):
        parse_spec(spec(arms={"a": {"resume": "x"}}))


@pytest.mark.parametrize("key", ["executor", "ray_address", "ray_wait"])
def test_where_candidates_train_is_refused_in_the_spec_and_given_to_the_runner_instead(key):
    value = {"executor": "ray", "ray_address": "10.0.0.1:6379", "ray_wait": 60}[key]
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(arms={"a": {"agent": "scripted", key: value}}))
    message = str(caught.value)
    assert f"{key!r} is set by the experiment runner" in message
    assert "never frozen into the experiment" in message
    assert "arbo experiment run SPEC --executor ray [--ray-address ADDRESS]" in message


def test_a_bad_value_fails_when_the_spec_loads_with_a_sentence_naming_the_arm_the_key_and_the_bound():
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(arms={"a": {"n_max": 0}}))
    assert str(caught.value) == ("the spec, arm 'a': n_max must be at least 1 (candidates per round); got 0.")


def test_a_bad_default_is_named_as_set_at_the_top_level_for_each_arm_it_reaches():
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(round_timeout=-1.0))
    assert "arm 'a': round_timeout (set at the top level) must be more than 0" in str(caught.value)


@pytest.mark.parametrize(
    ("own", "sentence"),
    [
        ({"agent": "bogus"}, "agent 'bogus': use one of scripted, none, claude"),
        ({"agent": "openai"}, "agent openai needs base_url and model."),
        (
            {"agent": "baseline:eureka", "base_url": "http://h/v1"},
            "agent baseline:eureka needs base_url and model.",
        ),
        ({"agent_env": 5}, "agent_env must be a list of strings"),
        ({"agent_env": ["A B"]}, "agent_env 'A B' is not an environment variable name."),
        ({"agent_arg": [1]}, "every item of agent_arg must be a string; got 1."),
        (
            {"round_timeout": float("nan")},
            "round_timeout must be a finite number (seconds per agent run); got nan.",
        ),
        ({"round_timeout": float("inf")}, "round_timeout must be a finite number"),
        ({"budget": "4"}, "budget must be a whole number"),
        ({"budget": True}, "budget must be a whole number"),
        ({"model": 5}, "model must be a string"),
        ({"agent_sandbox": "off"}, "agent_sandbox must be one of 'auto', 'bwrap', 'none'; got 'off'."),
        ({"n0": 0}, "n0 must be at least 1 (opening explore rounds); got 0."),
        (
            {"agent": "baseline:rf-agent", "base_url": "http://h/v1", "model": "m", "n_max": 4},
            "leave n_max out",
        ),
    ],
)
def test_what_arbo_run_would_refuse_is_refused_when_the_spec_loads(own, sentence):
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(arms={"a": {"agent": "scripted"}, "b": own}))
    message = str(caught.value)
    assert message.startswith("the spec, arm 'b': ")
    assert sentence in message
    for pydantic_wording in ("validation error", "errors.pydantic.dev", "type=", "Input should"):
        assert pydantic_wording not in message


def test_every_bad_key_of_an_arm_gets_its_own_sentence():
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(arms={"a": {"n0": 0, "history": "nope", "unsafe_agent": "yes"}}))
    message = str(caught.value)
    assert "n0 must be at least 1" in message
    assert "history must be one of 'full', 'no-belief'" in message
    assert "unsafe_agent must be true or false (run an agent that has a shell); got 'yes'." in message


@pytest.mark.parametrize("name", ["demo\n", "demo\n\n", "-demo", "a/b", ""])
def test_an_experiment_or_arm_name_must_be_a_folder_name_to_its_last_character(name):
    with pytest.raises(SpecError, match="set name ="):
        parse_spec(spec(name=name))
    with pytest.raises(SpecError, match="arm name"):
        parse_spec(spec(arms={name: {"agent": "scripted"}}))


@pytest.mark.parametrize("seed", [-1, 2**32, 2**64])
def test_a_seed_outside_what_training_takes_is_refused(seed):
    with pytest.raises(SpecError, match=rf"seed {seed} is outside 0 \.\.\. 4294967295"):
        parse_spec(spec(seeds=[0, seed]))


def test_the_seed_list_is_capped_with_what_to_do_instead():
    assert len(parse_spec(spec(seeds=list(range(100)))).seeds) == 100
    with pytest.raises(SpecError, match=r"101 seeds is more than one experiment takes \(100\)"):
        parse_spec(spec(seeds=list(range(101))))


def test_a_missing_budget_an_unknown_task_or_profile_and_a_bad_full_method_are_named():
    data = spec()
    del data["budget"]
    with pytest.raises(SpecError, match=r"set budget = <samples per run>"):
        parse_spec(data)
    with pytest.raises(SpecError, match=r"unknown task 'reachr'; registered tasks: .*reacher"):
        parse_spec(spec(task="reachr"))
    with pytest.raises(SpecError, match="task 'reacher' has no profile 'huge'"):
        parse_spec(spec(profile="huge"))
    with pytest.raises(SpecError, match="full_method = 'c' is not an arm; the arms are a, b"):
        parse_spec(spec(full_method="c"))


def test_each_arm_is_the_defaults_with_its_own_options_on_top_and_runs_go_seed_by_seed():
    parsed = parse_spec(spec(n0=2))
    assert parsed.full_method == "a"
    runs = parsed.runs()
    assert [(r.arm, r.seed) for r in runs] == [("a", 0), ("b", 0), ("a", 1), ("b", 1)]
    b1 = runs[3]
    assert b1.key == "b/reacher-s1"
    assert b1.n_max == 2
    assert runs[0].n_max == 4
    argv = b1.argv()
    assert argv[:4] == ["--task", "reacher", "--seed", "1"]
    assert argv[argv.index("--n-max") : argv.index("--n-max") + 2] == ["--n-max", "2"]
    assert argv[argv.index("--n0") : argv.index("--n0") + 2] == ["--n0", "2"]


def test_lists_become_repeated_options_and_switches_become_flags():
    parsed = parse_spec(
        spec(no_rerun=True, arms={"a": {"agent": "scripted", "agent_arg": ["--explore-sigma", "0.2"]}})
    )
    argv = parsed.runs()[0].argv()
    assert "--no-rerun" in argv
    assert argv[argv.index("--agent-arg") : argv.index("--agent-arg") + 4] == [
        "--agent-arg",
        "--explore-sigma",
        "--agent-arg",
        "0.2",
    ]
    with pytest.raises(
        SpecError,
        match=r"no_rerun \(set at the top level\) must be true or false \(write no Rerun recording\); got 'yes'",
    ):
        parse_spec(spec(no_rerun="yes"))


class _Extended(RunOptions):
    curriculum: Literal["none", "linear"] = "none"
    """How the task's difficulty grows over the search."""


def test_a_field_another_change_adds_to_the_options_is_a_key_an_option_and_an_argument_at_once():
    assert "curriculum" in option_fields(_Extended)
    assert check(_Extended, {"task": "reacher", "budget": 2, "curriculum": "linear"}).curriculum == "linear"
    assert argv(_Extended, {"curriculum": "linear"}) == ["--curriculum", "linear"]
    with pytest.raises(ValueError, match="--curriculum must be one of 'none', 'linear'; got 'bogus'"):
        check(_Extended, {"task": "reacher", "budget": 2, "curriculum": "bogus"})

    @model_options(_Extended, "given")
    def command(given):
        return given

    import click

    cli = click.command()(command)
    parsed = cli.make_context("x", ["--curriculum", "linear", "--n0", "3"])
    assert parsed.params["curriculum"] == "linear"
    result = CliRunner().invoke(cli, ["--curriculum", "bogus"])
    assert result.exit_code == 2
    assert "'bogus' is not one of 'none', 'linear'" in result.output


def test_every_option_of_arbo_run_that_a_spec_may_set_is_a_spec_key():
    flags = {o for p in run_command.params for o in getattr(p, "opts", []) if o.startswith("--")}
    for key in ARM_KEYS:
        if key != "no_rerun":
            assert f"--{key.replace('_', '-')}" in flags
    assert {"task", "seed", "run_id", "runs_dir", "resume", "executor", "rerun"}.isdisjoint(ARM_KEYS)


def test_each_childs_command_line_parses_into_the_very_options_the_spec_checked():
    parsed = parse_spec(
        spec(
            round_timeout=60,
            n0=2,
            no_rerun=True,
            arms={
                "a": {"agent": "scripted", "agent_arg": ["--explore-sigma", "0.2"], "agent_env": ["B", "A"]},
                "b": {
                    "agent": "baseline:eureka",
                    "agent_arg": ["samples=2"],
                    "base_url": "http://h/v1",
                    "model": "m",
                },
                "c": {"history": "retrieval-ga", "schedule": "none", "max_attempts": 9, "unsafe_agent": True},
            },
        )
    )
    for planned in parsed.runs():
        ctx = run_command.make_context("run", planned.argv())
        with ctx:
            given = {}
            for key in option_fields(RunOptions):
                if ctx.get_parameter_source(key).name != "DEFAULT":
                    value = ctx.params[key]
                    given[key] = list(value) if isinstance(value, tuple) else value
        assert check(RunOptions, given) == planned.run, planned.key
        assert "--no-rerun" in planned.argv()
        assert planned.resume_argv() == ["--no-rerun"]


def test_the_ablation_switches_are_spec_keys_passed_to_arbo_run():
    parsed = parse_spec(
        spec(arms={"a": {"agent": "scripted", "history": "retrieval-ga", "schedule": "none"}})
    )
    argv = parsed.runs()[0].argv()
    assert argv[argv.index("--history") + 1] == "retrieval-ga"
    assert argv[argv.index("--schedule") + 1] == "none"
    with pytest.raises(SpecError, match=r"history must be one of 'full', 'no-belief'.*; got 'no-memory'"):
        parse_spec(spec(arms={"a": {"history": "no-memory"}}))


def test_init_writes_the_commented_example_with_the_issues_arms(tmp_path):
    target = tmp_path / "experiment.toml"
    result = CliRunner().invoke(arbo, ["experiment", "init", str(target)])
    assert result.exit_code == 0, result.output
    text = target.read_text()
    assert text == EXAMPLE
    data = tomllib.loads(text)
    assert list(data["arms"]) == ISSUE_ARMS
    assert data["arms"]["minimax"]["agent_arg"] == ["--temperature", "0.7"]
    assert data["arms"]["qwen"]["agent_arg"] == ["--temperature", "0.7"]
    assert data["arms"]["codex-bare"]["schedule"] == "none"
    # The IID control is the full method's backbone with the history switched off, nothing else.
    iid = dict(data["arms"]["iid"])
    assert iid.pop("history") == "none"
    assert iid == data["arms"]["minimax"]
    again = CliRunner().invoke(arbo, ["experiment", "init", str(target)])
    assert again.exit_code != 0
    assert "exists" in again.output


def test_the_example_spec_is_valid_against_arbo_run():
    parsed = parse_spec(tomllib.loads(EXAMPLE))
    assert list(parsed.arms) == ISSUE_ARMS
    assert parsed.full_method == "minimax"


def test_the_reader_beside_a_live_host_leaves_a_torn_last_line_alone(tmp_path):
    path = tmp_path / "observations.jsonl"
    log = ObservationLog(path)
    log.append(observation(1))
    log.append(observation(2))
    with open(path, "ab") as f:
        f.write(b'{"round": 3, "mo')  # the host is writing round 3 right now
    before = path.read_bytes()
    assert [o.round for o in read_observations(path)] == [1, 2]
    assert path.read_bytes() == before
    assert read_observations(tmp_path / "none.jsonl") == []


def test_status_of_a_run_not_created_yet_is_pending(tmp_path):
    row = read_status("a/reacher-s0", tmp_path / "a" / "reacher-s0", "a", "reacher", 0)
    assert (row.state, row.samples, row.best) == ("pending", 0, None)


def test_agent_arg_reaches_the_scripted_and_openai_proposers_command_lines(tmp_path):
    from pathlib import Path

    from arbo_mcp.host.agents.kinds import build_launch
    from arbo_mcp.host.runconfig import RunConfig
    from clients.scripted.__main__ import make_parser

    def launch(**fields):
        config = RunConfig(run_id="r", task="reacher", budget=2, max_attempts=4, n_max=1, **fields)
        return build_launch(
            config, tmp_path, tmp_path / "workspace", "prompt", tmp_path / "s", Path("ref.py")
        )

    scripted = launch(agent="scripted", agent_args=["--explore-sigma", "0.3", "--exploit-sigma", "0.05"])
    args = make_parser().parse_args(scripted.argv[3:])  # after: python -m clients.scripted
    assert (args.explore_sigma, args.exploit_sigma) == (0.3, 0.05)
    openai = launch(
        agent="openai", model="m", base_url="http://127.0.0.1:1/v1", agent_args=["--temperature", "0.2"]
    )
    assert openai.argv[-2:] == ["--temperature", "0.2"]
