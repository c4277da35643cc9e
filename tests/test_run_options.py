"""One model of a run's options: `arbo run`'s command line is generated from it, run.toml is it plus the
run's identity, and every bad value, on the command line or in run.toml, is a sentence."""

from __future__ import annotations

import json
import shutil
import stat
from datetime import UTC, datetime
from pathlib import Path

import pytest
from click.testing import CliRunner

from arbo_mcp.cli import main as arbo
from arbo_mcp.cli.run import run as run_command
from arbo_mcp.host.loop import create_run
from arbo_mcp.host.model_options import OptionsError, argv, check, nest, option_fields
from arbo_mcp.host.runconfig import NewRun, RunConfig, RunOptions, read_run_toml, write_run_toml
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.workspace import ObservationLog, RunLayout
from tests.test_observation_log import observation

PYDANTIC_WORDING = ("validation error", "errors.pydantic.dev", "type=", "Input should", "Traceback")


def invoke(*args: str):
    result = CliRunner().invoke(arbo, list(args))
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), (
        result.exception
    )
    return result


def made_run(root: Path, **fields) -> Path:
    config = RunConfig(
        run_id=root.name,
        task="reacher",
        profile="quick",
        budget=fields.pop("budget", 2),
        max_attempts=fields.pop("max_attempts", 4),
        n_max=2,
        created=datetime.now(UTC).isoformat(timespec="seconds"),
        **fields,
    )
    return create_run(root.parent, config).root


# The model and its keys


def test_a_nested_model_is_flattened_into_keys_of_its_own_and_a_field_may_take_another_key():
    fields = option_fields(RunOptions)
    assert fields["schedule"].path == ("schedule", "kind")
    assert fields["n0"].path == ("schedule", "n0")
    assert fields["agent_arg"].path == ("agent_args",)
    assert "agent_args" not in fields
    assert nest(RunOptions, {"n0": 3, "schedule": "none", "agent_arg": ["x"]}) == {
        "schedule": {"n0": 3, "kind": "none"},
        "agent_args": ["x"],
    }
    assert argv(RunOptions, {"schedule": "none", "agent_arg": ["--t", "1"], "unsafe_agent": False}) == [
        "--schedule",
        "none",
        "--agent-arg",
        "--t",
        "--agent-arg",
        "1",
    ]


def test_the_computed_defaults_are_twice_the_budget_and_the_agents_batch():
    plain = check(RunOptions, {"task": "reacher", "budget": 5})
    assert (plain.max_attempts, plain.n_max, plain.schedule) == (10, 4, ScheduleConfig())
    baseline = check(
        RunOptions,
        {"task": "reacher", "budget": 8, "agent": "baseline:eureka", "agent_arg": ["samples=3"]}
        | {"base_url": "http://h/v1", "model": "m"},
    )
    assert baseline.n_max == 3
    given = check(RunOptions, {"task": "reacher", "budget": 5, "max_attempts": 7, "n_max": 1})
    assert (given.max_attempts, given.n_max) == (7, 1)


def test_a_computed_default_is_not_reported_missing_when_what_it_is_computed_from_is_wrong():
    with pytest.raises(OptionsError) as caught:
        check(RunOptions, {"task": "reacher", "budget": "many"})
    assert caught.value.problems == [
        "--budget must be a whole number (trained candidates over the whole search); got 'many'."
    ]


@pytest.mark.parametrize(
    ("values", "sentence"),
    [
        ({"budget": 0}, "--budget must be at least 1 (trained candidates over the whole search); got 0."),
        ({"seed": -1}, "--seed must be at least 0 (training seed of every candidate); got -1."),
        ({"seed": 2**32}, "--seed must be at most 4294967295 (training seed of every candidate); got 4294967296."),
        ({"round_timeout": float("nan")}, "--round-timeout must be a finite number (seconds per agent run); got nan."),
        ({"round_timeout": 0.0}, "--round-timeout must be more than 0 (seconds per agent run); got 0.0."),
        ({"history": "nothing"}, "--history must be one of 'full', 'no-belief', 'no-observations', "
         "'retrieval-embed', 'retrieval-ga', 'none'; got 'nothing'."),
        ({"agent_env": [5]}, "every item of --agent-env must be a string; got 5."),
        ({"agent": "openai"}, "--agent openai needs --base-url and --model."),
        ({"agent": "command:  "}, "--agent 'command:  ': use one of scripted"),
        ({"train_budget": 0}, "--train-budget must be at least 1 (training over the whole search); got 0."),
        ({"prune": "fast"}, "--prune must be one of 'none', 'median', 'halving'; got 'fast'."),
    ],
)  # fmt: skip
def test_each_refusal_is_a_sentence_naming_the_flag_and_what_is_allowed(values, sentence):
    with pytest.raises(OptionsError) as caught:
        check(RunOptions, {"task": "reacher", "budget": 2, **values})
    assert sentence in str(caught.value)
    assert not [w for w in PYDANTIC_WORDING if w in str(caught.value)]


def test_the_stopping_rule_and_the_training_budget_are_frozen_in_run_toml_and_given_to_a_child(tmp_path):
    root = made_run(tmp_path / "pruned", prune="halving", train_budget=50_000)
    text = (root / "run.toml").read_text()
    assert 'prune = "halving"' in text
    assert "train_budget = 50000" in text
    frozen = read_run_toml(root / "run.toml")
    assert (frozen.prune, frozen.train_budget) == ("halving", 50_000)
    assert argv(RunOptions, {"prune": "median", "train_budget": 7}) == [
        "--prune",
        "median",
        "--train-budget",
        "7",
    ]
    plain = read_run_toml(made_run(tmp_path / "plain") / "run.toml")
    assert (plain.prune, plain.train_budget) == ("none", None)
    assert "train_budget" not in (tmp_path / "plain" / "run.toml").read_text()  # TOML has no null


@pytest.mark.parametrize("run_id", ["r\n", "r\n\n", "-r", "a/b", "x" * 101])
def test_a_run_id_is_a_folder_name_to_its_last_character(run_id):
    with pytest.raises(OptionsError, match="--run-id must be a name matching"):
        check(NewRun, {"run_id": run_id})
    with pytest.raises(ValueError, match="run_id"):
        RunConfig(run_id=run_id, task="reacher", budget=1, max_attempts=1, n_max=1)


# The command line generated from the model


def test_every_option_of_arbo_run_but_the_per_invocation_ones_is_a_field_with_its_help_and_default():
    params = {p.name: p for p in run_command.params}
    for part in (RunOptions, NewRun):
        for key, field in option_fields(part).items():
            param = params.pop(key)
            assert param.opts == [field.flag]
            assert param.help.startswith(field.help.rstrip("."))
            if not field.repeated and not field.switch and field.default is not None:
                assert param.default == field.default
                assert param.show_default
    assert set(params) == {"runs_dir", "resume", "executor", "ray_address", "ray_wait", "rerun", "no_rerun"}


def test_arbo_run_help_shows_the_defaults_choices_and_ranges_of_the_model():
    shown = " ".join(invoke("run", "--help").output.split())
    for text in (
        "[default: 1800.0; x>0]",
        "[default: OPENAI_API_KEY]",
        "[default: full]",
        "[default: standard]",
        "[default: 0; 0<=x<=4294967295]",
        "[default: 2 x budget]",
        "[default: 4; a baseline's own batch size for --agent baseline:<method>]",
        "[default: <task>-<UTC time>-s<seed>]",
        "--schedule [alternating|explore-only|exploit-only|none]",
        "--agent-sandbox [auto|bwrap|none]",
        "--agent-arg ARG",
        "--resume RUN",
    ):
        assert text in shown


@pytest.mark.parametrize(
    ("args", "sentence"),
    [
        ([], "a new run needs --task and --budget (or --resume RUN)"),
        (["--round-timeout", "nan"], "--round-timeout must be a finite number (seconds per agent run); got nan."),
        (["--round-timeout", "inf"], "--round-timeout must be a finite number"),
        (["--run-id", "r\n"], "--run-id must be a name matching"),
        (["--seed", "-1"], "-1 is not in the range 0<=x<=4294967295"),
        (["--agent", "bogus"], "--agent 'bogus': use one of scripted, none, claude"),
        (["--agent", "openai"], "--agent openai needs --base-url and --model."),
        (["--agent-env", "A-B"], "--agent-env 'A-B' is not an environment variable name."),
        (["--agent", "baseline:rf-agent", "--base-url", "http://h/v1", "--model", "m", "--n-max", "4"],
         "--agent baseline:rf-agent proposes 8 candidates a round (its batch), so N_max is 8: leave --n-max "
         "out, or change the batch with --agent-arg"),
        (["--task", "reachr"], "unknown task 'reachr'"),
    ],
)  # fmt: skip
def test_arbo_run_refuses_bad_options_with_a_sentence_and_creates_nothing(tmp_path, args, sentence):
    base = [] if not args else ["--task", "reacher", "--budget", "2"]
    result = invoke("run", *base, *args, "--runs-dir", str(tmp_path / "runs"))
    assert result.exit_code == 2, result.output
    assert sentence in " ".join(result.output.split())
    assert not [w for w in PYDANTIC_WORDING if w in result.output]
    assert not (tmp_path / "runs").exists()


# One type for a run argument


def test_a_run_argument_is_a_folder_or_an_id_under_runs_dir_given_before_or_after_it(tmp_path):
    root = made_run(tmp_path / "runs" / "r1")
    for args in (
        [str(root)],
        ["r1", "--runs-dir", str(tmp_path / "runs")],
        ["--runs-dir", str(tmp_path / "runs"), "r1"],
    ):
        result = invoke("summary", *args, "--json")
        assert result.exit_code == 0, result.output
        assert json.loads(result.output)["run"].endswith("r1")


@pytest.mark.parametrize(
    ("command", "runs_dir"),
    [
        (["summary"], True),
        (["validate"], True),
        (["view"], True),
        (["run", "--resume"], True),
        (["serve", "--run"], False),
        (["mcp-config", "--client", "claude", "--run"], False),
    ],
)
def test_every_run_argument_refuses_a_non_run_with_the_one_sentence(tmp_path, command, runs_dir):
    where = ["--runs-dir", str(tmp_path)] if runs_dir else []
    result = invoke(*command, str(tmp_path / "nothing"), *where)
    assert result.exit_code == 2
    text = " ".join(result.output.split())
    assert f"{tmp_path / 'nothing'} is not a run directory (no " in text
    assert "give the run's folder (runs/<run-id>) or its id under --runs-dir" in text


# run.toml: the model plus the run's identity, old files still read, damage named


OLDEST_RUN_TOML = """\
# Frozen configuration of this search; `arbo run --resume` reads it back.

run_id = "old"
task = "reacher"
profile = "quick"
seed = 0
budget = 2
max_attempts = 4
n_max = 2
agent = "scripted"
round_timeout = 1800.0
created = "2026-11-01T10:00:00+00:00"

[schedule]
n0 = 5
mu = 20
nu = 5
"""
"""run.toml as the first `arbo run` wrote it (no agent_env, agent_args, isolation, history or kind)."""

BEFORE_THE_SCHEMA_RUN_TOML = """\
# Frozen configuration of this search; `arbo run --resume` reads it back.

run_id = "older"
task = "reacher"
profile = "quick"
seed = 3
budget = 2
max_attempts = 4
n_max = 2
history = "no-belief"
agent = "openai"
agent_env = ["HF_TOKEN"]
agent_args = ["--temperature", "0.7"]
model = "m"
base_url = "http://127.0.0.1:1/v1"
api_key_env = "KEY"
round_timeout = 60.0
isolation = "none"
unsafe_agent = false
created = "2026-12-01T10:00:00+00:00"

[schedule]
kind = "explore-only"
n0 = 2
mu = 20
nu = 5
"""
"""run.toml as the version before the one schema wrote it (identity fields among the options)."""


def test_run_toml_files_written_by_older_versions_still_read(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(OLDEST_RUN_TOML)
    oldest = read_run_toml(path)
    assert (oldest.run_id, oldest.budget, oldest.isolation, oldest.history, oldest.schedule.kind) == (
        "old",
        2,
        "bwrap",
        "full",
        "alternating",
    )
    path.write_text(BEFORE_THE_SCHEMA_RUN_TOML)
    older = read_run_toml(path)
    assert (older.agent_args, older.schedule.kind, older.isolation, older.round_timeout) == (
        ["--temperature", "0.7"],
        "explore-only",
        "none",
        60.0,
    )
    again = tmp_path / "again.toml"
    write_run_toml(again, older)
    assert read_run_toml(again) == older
    assert older.options == RunOptions(**older.model_dump(exclude={"run_id", "isolation", "created"}))


DAMAGE = [
    ("budget = ", "it cannot be read as TOML"),
    ('run_id = "r"\ntask = "reacher"\nbudget = 0\nmax_attempts = 2\nn_max = 1\n', "budget must be at least 1"),
    ('run_id = "r"\nbudget = 2\nmax_attempts = 2\nn_max = 1\n', "task is not set"),
    ('run_id = "r"\ntask = "reacher"\nbudget = 2\nmax_attempts = 2\nn_max = 1\nfoo = 1\n', "no option 'foo'"),
    ('run_id = "r"\ntask = "reacher"\nbudget = 2\nmax_attempts = 2\nn_max = 1\n[schedule]\nkind = "x"\n',
     "schedule.kind must be one of"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "problem"), DAMAGE)
def test_a_damaged_run_toml_is_a_sentence_in_summary_status_report_and_resume(tmp_path, text, problem):
    root = made_run(tmp_path / "runs" / "r")
    run_toml = root / "run.toml"
    run_toml.chmod(0o644)
    run_toml.write_text(text)
    said = f"{run_toml} is not a run's frozen configuration ("
    for args in (
        ["summary", str(root)],
        ["run", "--resume", str(root)],
        ["report", str(root), "--no-measure-baselines", "--out", str(tmp_path / "report")],
    ):
        result = invoke(*args)
        assert result.exit_code == 1, (args, result.output)
        text_out = " ".join(result.output.split())
        assert said in text_out, (args, text_out)
        assert problem in text_out, (args, text_out)
        assert "restore it from a copy of the run, or start a new run" in text_out
        assert not [w for w in PYDANTIC_WORDING if w in result.output]


def test_experiment_status_shows_a_run_with_a_damaged_run_toml_as_failed_saying_why(tmp_path):
    experiments = tmp_path / "experiments"
    spec = tmp_path / "spec.toml"
    spec.write_text(
        'name = "e"\ntask = "reacher"\nseeds = [0]\nprofile = "quick"\nbudget = 2\n[arms.a]\nagent = "scripted"\n'
    )
    root = experiments / "e"
    (root / "runs" / "a").mkdir(parents=True)
    shutil.copy(spec, root / "spec.toml")
    (root / "plan.json").write_text("{}")
    run = made_run(root / "runs" / "a" / "reacher-s0")
    (run / "run.toml").chmod(0o644)
    (run / "run.toml").write_text("budget = ")
    result = invoke("experiment", "status", str(root), "--json")
    assert result.exit_code == 0, result.output
    [row] = json.loads(result.output)["runs"]
    assert row["state"] == "failed"
    assert "is not a run's frozen configuration (it cannot be read as TOML" in row["note"]


def test_resume_refuses_a_run_that_spent_more_than_its_run_toml_allows_and_changes_nothing(tmp_path):
    root = made_run(tmp_path / "runs" / "r", budget=1, max_attempts=4)
    ObservationLog(RunLayout(root).observations).append(observation(1))  # 2 samples against a budget of 1
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    result = invoke("run", "--resume", str(root))
    assert result.exit_code == 1
    assert (
        f"{root} has spent 2 samples and 1 attempts, more than its run.toml allows (budget 1, max_attempts 4): "
        "run.toml was changed after the run started. Put its budget and max_attempts back, or start a new run."
    ) in " ".join(result.output.split())
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before


@pytest.mark.e2e
@pytest.mark.mujoco
def test_resume_of_a_finished_run_whose_budget_was_lowered_is_a_sentence_not_a_traceback(
    finished_run: Path, tmp_path: Path
):
    root = tmp_path / "lowered"
    shutil.copytree(finished_run, root, symlinks=True)
    run_toml = root / "run.toml"
    run_toml.chmod(stat.S_IRUSR | stat.S_IWUSR)
    run_toml.write_text(run_toml.read_text().replace("budget = 2", "budget = 1"))
    result = invoke("run", "--resume", str(root))
    assert result.exit_code == 1
    assert "has spent 2 samples and 1 attempts, more than its run.toml allows (budget 1" in " ".join(
        result.output.split()
    )


# arbo experiment init


def test_experiment_init_into_a_missing_folder_says_to_make_it(tmp_path):
    target = tmp_path / "no" / "such" / "experiment.toml"
    result = invoke("experiment", "init", str(target))
    assert result.exit_code == 2
    text = " ".join(result.output.split())
    assert f"the folder {target.parent} does not exist: make it first (mkdir -p {target.parent})" in text
    assert not target.parent.exists()
