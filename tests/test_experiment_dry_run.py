"""`arbo experiment run SPEC --dry-run` (issue 24 §2) and what the runner says and refuses about each arm's
isolation before it starts anything (issue 23 F10). The dry run starts nothing, and a refused arm stops
the runner before its first reference point; one test (marker sumo) runs the accepted arm for real."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

import tasks
from arbo_mcp.cli import main as arbo
from arbo_mcp.experiments import parse_spec
from arbo_mcp.experiments import validation as va
from arbo_mcp.experiments.estimate import Plan, estimate, plan
from arbo_mcp.experiments.isolation import arm_views, refusals
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.reference_points import Baseline
from arbo_mcp.experiments.signing import write_reference_point
from arbo_mcp.host.runconfig import read_run_toml
from arbo_mcp.workspace import CandidateRecord
from tests.conftest import ROOT
from tests.test_experiment_report import candidate, make_run

SPEC = """
name = "dry"
task = "reacher"
seeds = [0, 1]
validate_seeds = [5]
profile = "standard"
budget = 4
n_max = 2
agent = "scripted"

[arms.a]
[arms.b]
agent_arg = ["--explore-sigma", "0.2"]
"""


def dry_run(tmp_path: Path, text: str, *args: str, env: dict[str, str] | None = None):
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    return CliRunner().invoke(
        arbo,
        ["experiment", "run", str(spec), "--experiments-dir", str(tmp_path / "experiments"), *args],
        env=env,
    )


def test_the_dry_run_prints_the_plan_and_its_cost_and_starts_nothing(tmp_path):
    done = dry_run(tmp_path, SPEC, "--dry-run", "--parallel", "2")
    assert done.exit_code == 0, done.output
    assert not (tmp_path / "experiments").exists()  # no folder, no lock, no key
    t = tasks.make("reacher").spec.profile("standard").seconds
    # 2 arms x 2 seeds x 4 candidates; reference and sparse reward at 2 seeds; 4 runs x 1 validation seed.
    assert "│ reacher │ standard │    4 │         16 │                   4 │           4 │" in done.output
    assert f"{t * (16 + 4 + 4) / 3600:.1f} CPU-hours" in done.output
    # The wall time by the formula of docs/experiments.md, at --parallel 2 on this machine's CPUs.
    slots = max(len(os.sched_getaffinity(0)), 2)
    cpus = min(2, max(1, slots // 2))
    run = 2 * math.ceil(2 / cpus) * t + t  # two rounds of two candidates, then one validation seed
    wall = max(t, 4 * t / slots) + max(run, 4 * run / 2)
    assert f"{wall / 3600:.1f} h of wall time at --parallel 2" in done.output
    assert "left to do" not in done.output


def test_a_profile_without_a_measured_time_is_named_and_left_out_of_the_totals(tmp_path):
    done = dry_run(tmp_path, SPEC.replace('"standard"', '"quick"'), "--dry-run")
    assert done.exit_code == 0, done.output
    assert "not measured" in done.output
    assert "not counted: reacher (quick), which has no measured time per candidate" in done.output
    assert "lower bound" in done.output


def test_the_estimate_takes_an_expected_share_of_training_per_candidate(tmp_path):
    found = plan(parse_spec(tomllib.loads(SPEC)), ExperimentLayout(tmp_path / "none"))
    whole = estimate(found, parallel=1, cpus=1)
    half = Plan([dataclasses.replace(r, share=0.5) for r in found.runs], found.points, started=False)
    halved = estimate(half, parallel=1, cpus=1)
    t = tasks.make("reacher").spec.profile("standard").seconds
    assert whole.cpu_hours == pytest.approx(t * (16 + 4 + 4) / 3600)
    assert halved.cpu_hours == pytest.approx(t * (8 + 4 + 4) / 3600)  # the candidates' part alone halves


def test_for_a_started_experiment_the_dry_run_also_says_what_is_left(tmp_path):
    layout = ExperimentLayout(tmp_path / "experiments" / "dry")
    layout.root.mkdir(parents=True)
    c = candidate
    # a/reacher-s0 finished (4 of 4), b/reacher-s0 half-way (2 of 4); reference s0 kept.
    make_run(layout.run_root("a/reacher-s0"), 0, [[c("r1", 0.2), c("r2", 0.6)], [c("r3", 0.9), c("r4", 0.1)]])
    make_run(layout.run_root("b/reacher-s0"), 0, [[c("r1", 0.2), c("r2", 0.6)]])
    record = CandidateRecord.model_validate(candidate("reference.py", 0.5))
    write_reference_point(layout, Baseline("reacher", "standard", "reference", 0), record)
    assert va.stage(layout.run_root("a/reacher-s0"), (5,)).state == va.PENDING
    before = sorted(layout.root.rglob("*"))
    done = dry_run(tmp_path, SPEC, "--dry-run", "--parallel", "2")
    assert done.exit_code == 0, done.output
    assert sorted(layout.root.rglob("*")) == before  # wrote nothing
    left = done.output.split("left to do in", 1)[1]
    # candidates: 0 + 2 + 4 + 4; reference points: sparse s0, reference and sparse s1; validations: 4.
    assert "│ reacher │ standard │    4 │         10 │                   3 │           4 │" in left


# What each arm may see, and the arms a spec may not unsandbox on its own.

UNSAFE = """
name = "unsafe"
task = "reacher"
seeds = [0]
profile = "quick"
budget = 1
agent = "scripted"
agent_env = ["MY_KEY"]

[arms.safe]
[arms.off]
agent_sandbox = "none"
"""


@pytest.mark.parametrize("key", ['agent_sandbox = "none"', "unsafe_agent = true"])
def test_an_arm_that_switches_the_sandbox_off_is_refused_before_anything_starts(tmp_path, key):
    text = UNSAFE.replace('agent_sandbox = "none"', key)
    done = dry_run(tmp_path, text, env={"MY_KEY": "s3cret-value"})
    assert done.exit_code == 1
    assert "nothing was started" in done.output
    assert f"arm 'off' switches the agent sandbox off ({key})" in done.output
    assert "`arbo experiment run SPEC --unsafe-agent`" in done.output
    assert not (tmp_path / "experiments").exists()
    assert "s3cret-value" not in done.output  # names of variables, never their values


def test_a_spec_cannot_accept_an_unsandboxed_arm_for_itself(tmp_path):
    done = dry_run(tmp_path, UNSAFE.replace("[arms.safe]", "unsafe_agent = true\n[arms.safe]"))
    assert done.exit_code == 1
    assert "arm 'safe' switches the agent sandbox off (unsafe_agent = true)" in done.output


def test_the_command_line_accepts_it_and_each_arms_view_is_printed_first(tmp_path):
    done = dry_run(tmp_path, UNSAFE, "--dry-run", "--unsafe-agent")
    assert done.exit_code == 0, done.output
    lines = done.output.splitlines()
    assert lines[0].startswith("what each arm's agent may see (sandboxed: in bubblewrap")
    safe, off = (
        next(line.strip() for line in lines if line.strip().startswith(f"{a}:")) for a in ("safe", "off")
    )
    assert safe.endswith("receives MY_KEY")
    assert off.startswith(
        'off: scripted (built-in: acts only through MCP), NOT sandboxed (agent_sandbox = "none", accepted with --unsafe-agent)'
    )


def test_an_endpoint_agents_key_variable_is_among_what_it_receives():
    spec = parse_spec(
        {
            "name": "e",
            "task": "reacher",
            "seeds": [0],
            "budget": 1,
            "arms": {
                "m": {
                    "agent": "openai",
                    "model": "m",
                    "base_url": "http://127.0.0.1:1/v1",
                    "api_key_env": "M_KEY",
                },
                "c": {"agent": "command:./agent.sh", "agent_env": ["B", "A"]},
            },
        }
    )
    views = {v.arm: v for v in arm_views(spec)}
    assert views["m"].env == ("M_KEY",)
    assert not views["m"].shell
    assert views["c"].env == ("A", "B")
    assert views["c"].shell
    refused = refusals(spec, list(views.values()), unsafe_agent=False)
    if views["c"].isolation == "bwrap":
        assert refused == []
    else:  # no sandbox on this machine: `arbo run` would refuse the shell agent, so the runner does first
        assert refused == [
            f"arm 'c': command:./agent.sh can run commands of its own, and there is no sandbox "
            f"({views['c'].why}), so `arbo run` would refuse it: give this machine the sandbox, or set "
            "unsafe_agent = true in the arm and give `--unsafe-agent` to run it with your access anyway"
        ]


@pytest.mark.sumo
def test_an_arm_accepted_on_the_command_line_runs_unsandboxed_after_its_view_is_printed(tmp_path):
    spec = tmp_path / "off.toml"
    spec.write_text(
        'name = "off"\ntask = "traffic-tiny"\nseeds = [0]\nprofile = "quick"\nbudget = 1\nn_max = 1\n'
        'no_rerun = true\n[arms.off]\nagent = "scripted"\nagent_sandbox = "none"\n'
    )
    command = [sys.executable, "-m", "arbo_mcp.cli", "experiment", "run", str(spec)]
    command += ["--experiments-dir", str(tmp_path / "experiments")]
    refused = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert refused.returncode == 1
    assert not (tmp_path / "experiments").exists()
    done = subprocess.run([*command, "--unsafe-agent"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    said = done.stderr.splitlines()
    view = said.index('  off: scripted (built-in: acts only through MCP), NOT sandboxed (agent_sandbox = "none", '
                      "accepted with --unsafe-agent): it runs as you and through MCP alone; receives no host variable")  # fmt: skip
    assert view < next(i for i, line in enumerate(said) if line.startswith("experiment "))  # before it starts
    run = ExperimentLayout(tmp_path / "experiments" / "off").run_root("off/traffic-tiny-s0")
    assert read_run_toml(run / "run.toml").isolation == "none"


def test_a_training_budget_plans_the_trainings_it_allows_and_a_stopping_rule_says_at_most(tmp_path):
    t = tasks.make("reacher").spec.profile("standard").seconds
    # 600,000 timesteps is two whole Reacher trainings: one round of N_max 2 under none, and under a rule a
    # round opens while less than that is spent, so at most (600,000 - 1) / 300,000 + 2 trainings.
    plain = 'name = "tb"\ntask = "reacher"\nseeds = [0]\nprofile = "standard"\nbudget = 8\nn_max = 2\ntrain_budget = 600000\n[arms.a]\n'
    done = dry_run(tmp_path, plain, "--dry-run")
    assert done.exit_code == 0, done.output
    assert f"about {t * (2 + 2) / 3600:.1f} CPU-hours" in done.output  # 2 trainings, 2 reference points
    pruned = dry_run(tmp_path, plain + 'prune = "median"\n', "--dry-run")
    assert pruned.exit_code == 0, pruned.output
    assert f"at most {t * ((600_000 - 1) / 300_000 + 2 + 2) / 3600:.1f} CPU-hours" in pruned.output
    assert "a stopping rule (--prune) trains some candidates less" in " ".join(pruned.output.split())


def test_a_stopping_rule_without_a_training_budget_counts_every_candidate_whole_as_an_upper_bound(tmp_path):
    t = tasks.make("reacher").spec.profile("standard").seconds
    done = dry_run(
        tmp_path, SPEC.replace("[arms.b]", '[arms.b]\nprune = "halving"'), "--dry-run", "--parallel", "2"
    )
    assert done.exit_code == 0, done.output
    assert f"at most {t * (16 + 4 + 4) / 3600:.1f} CPU-hours" in done.output


def test_the_shipped_pruning_experiment_plans_its_arms_on_both_tasks_and_starts_nothing(tmp_path):
    spec = parse_spec(tomllib.loads((ROOT / "docs" / "experiments" / "prune.toml").read_text()))
    assert {arm: options["prune"] for arm, options in spec.arms.items()} == {
        "none": "none",
        "median": "median",
        "halving": "halving",
    }
    assert (spec.tasks, spec.seeds) == (("traffic-cologne1", "pusher"), (0, 1, 2))
    assert {(r.run.profile, r.run.budget, r.run.n_max, r.run.agent) for r in spec.runs()} == {
        ("standard", 8, 2, "scripted")
    }
    done = dry_run(tmp_path, (ROOT / "docs" / "experiments" / "prune.toml").read_text(), "--dry-run")
    assert done.exit_code == 0, done.output
    assert "18 runs of 3 arms x 2 tasks x 3 seeds" in done.output
    assert "at most" in done.output
    assert not (tmp_path / "experiments").exists()
