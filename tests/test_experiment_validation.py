"""The experiment's validation stage without training: the spec's `validate_seeds` checks, and where a
run's validation stands as the runner and `experiment status` read it from its files (runs with known
observation logs and signed validation records written here, as `arbo validate` writes them). The
retraining itself runs in tests/test_experiment_run.py (marker e2e)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from click.testing import CliRunner

from arbo_mcp.cli import main as arbo
from arbo_mcp.experiments import SpecError, parse_spec
from arbo_mcp.experiments import validation as va
from arbo_mcp.experiments.example import EXAMPLE
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.host.key import load_key
from arbo_mcp.host.signed_record import VALIDATION, write_signed
from arbo_mcp.host.validate import SeedScore, ValidatedCandidate, ValidationResult, validation_path
from arbo_mcp.workspace import RunLayout
from tests.test_experiment_report import candidate, make_run
from tests.test_experiment_spec import spec


def test_an_old_spec_without_validate_seeds_asks_for_no_validation():
    assert parse_spec(spec()).validate_seeds == ()


def test_validate_seeds_are_kept_in_the_order_given():
    assert parse_spec(spec(seeds=[0, 1], validate_seeds=[7, 5, 6])).validate_seeds == (7, 5, 6)


def test_a_validation_seed_that_is_also_a_search_seed_is_refused_naming_the_seeds():
    with pytest.raises(SpecError) as caught:
        parse_spec(spec(seeds=[0, 1, 2], validate_seeds=[2, 3, 1]))
    message = str(caught.value)
    assert "validate_seeds and seeds share seeds 2, 1" in message
    assert "validate_seeds = [3, 4, 5]" in message  # what to write instead, none of them a search seed
    with pytest.raises(SpecError, match=r"share seed 0: a search picked its incumbent on its own seed"):
        parse_spec(spec(seeds=[0, 1], validate_seeds=[0]))


@pytest.mark.parametrize(
    ("value", "says"),
    [
        (5, r"set validate_seeds = \[0, 1, \.\.\.\], a list of integers"),
        ([], r"set validate_seeds = \[0, 1, \.\.\.\]"),
        ([3, True], r"a list of integers"),
        ([3, "4"], r"a list of integers"),
        ([3, 3], r"validate_seeds \[3, 3\] repeat a seed"),
        ([2**32], r"validate_seeds: seed 4294967296 is outside 0 \.\.\. 4294967295"),
        (list(range(10, 111)), r"validate_seeds: 101 seeds is more than one experiment takes \(100\)"),
    ],
)
def test_a_bad_validate_seeds_value_is_refused_with_a_sentence(value, says):
    with pytest.raises(SpecError, match=says):
        parse_spec(spec(validate_seeds=value))


def test_validate_seeds_belongs_to_the_experiment_not_to_an_arm():
    with pytest.raises(SpecError, match=r"\[arms.a\]: unknown key 'validate_seeds'"):
        parse_spec(spec(arms={"a": {"validate_seeds": [9]}}))


def test_the_example_spec_validates_on_seeds_no_search_uses():
    parsed = parse_spec(tomllib.loads(EXAMPLE))
    assert parsed.validate_seeds
    assert not set(parsed.validate_seeds) & set(parsed.seeds)


# Where a run's validation stands.

SEEDS = (5, 6)


def finished_run(root: Path, seed: int = 0) -> Path:
    """A run that spent its budget of 4; its incumbent is r3 (0.9), r2 second (0.6)."""
    c = candidate
    return make_run(root, seed, [[c("r1", 0.2), c("r2", 0.6)], [c("r3", 0.9), c("r4", None, "syntax")]])


def validate(root: Path, seeds=SEEDS, file: str = "r3", score: float = 0.9, scores=None) -> ValidationResult:
    """A validation record as `arbo validate` writes it, signed with the run's key."""
    scores = scores or [0.5 + 0.1 * k for k in range(len(seeds))]
    incumbent = ValidatedCandidate(
        file=file, commit="a" * 40, round=2, code_sha=file, search_score=score, search_seed=0
    )
    per_seed = [SeedScore(seed=s, score=x, seconds=1.0) for s, x in zip(seeds, scores, strict=True)]
    result = ValidationResult(
        run_id=root.name,
        task="reacher",
        profile="quick",
        metric="success_rate",
        incumbent=incumbent,
        seeds=per_seed,
        scored=len(per_seed),
        failed=[],
        mean=sum(scores) / len(scores),
        std=0.0,
        min=min(scores),
        max=max(scores),
        seconds=2.0,
        created="2026-01-01T00:00:00+00:00",
    )
    layout = RunLayout(root)
    write_signed(validation_path(layout), load_key(layout.key), VALIDATION, root.name, result)
    return result


def test_a_run_not_made_or_not_finished_waits_for_its_search(tmp_path):
    assert va.stage(tmp_path / "none", SEEDS).state == va.WAITING
    c = candidate
    unfinished = make_run(tmp_path / "r", 0, [[c("r1", 0.2), c("r2", 0.6)]])  # 2 of 4 samples
    assert va.stage(unfinished, SEEDS).state == va.WAITING


def test_a_finished_run_without_a_record_is_to_be_validated(tmp_path):
    found = va.stage(finished_run(tmp_path / "r"), SEEDS)
    assert (found.state, found.seeds) == (va.PENDING, [5, 6])
    assert found.state in va.TO_MAKE


def test_a_finished_run_whose_candidates_all_failed_has_nothing_to_validate(tmp_path):
    c = candidate
    root = make_run(tmp_path / "r", 0, [[c("r1", None, "syntax"), c("r2", None, "timeout")], [c("r3", None, "exception"), c("r4", None, "syntax")]])  # fmt: skip
    found = va.stage(root, SEEDS)
    assert found.state == va.NO_INCUMBENT
    assert found.state not in va.TO_MAKE


def test_a_record_of_the_incumbent_on_the_specs_seeds_is_validated_and_shows_its_mean(tmp_path):
    root = finished_run(tmp_path / "r")
    validate(root, seeds=(6, 5), scores=[0.5, 0.7])  # the seeds in another order are the same seeds
    found = va.stage(root, SEEDS)
    assert (found.state, found.mean, found.scored) == (va.VALIDATED, pytest.approx(0.6), 2)
    assert found.shown() == "0.6000 (2/2 seeds)"


def test_a_record_of_other_seeds_or_of_an_earlier_incumbent_is_made_again(tmp_path):
    root = finished_run(tmp_path / "r")
    validate(root, seeds=(5,))
    found = va.stage(root, SEEDS)
    assert (found.state, found.note) == (va.OUTDATED, "the record has seeds 5")
    validate(root, file="r2", score=0.6)  # validated when r2 led; r3 has overtaken it since
    found = va.stage(root, SEEDS)
    assert (found.state, found.note) == (va.OUTDATED, "the record retrained r2, the incumbent is now r3")
    assert found.state in va.TO_MAKE


def test_a_record_that_does_not_verify_is_untrusted_and_never_remade(tmp_path):
    root = finished_run(tmp_path / "r")
    validate(root)
    path = validation_path(RunLayout(root))
    path.write_text(path.read_text().replace('"mean":0.55', '"mean":0.99'))
    found = va.stage(root, SEEDS)
    assert found.state == va.UNTRUSTED
    assert found.state not in va.TO_MAKE  # overwriting it would hide what was there
    assert f"{path} does not verify under its key" in found.note


def test_the_validation_child_holds_the_runs_lock_and_is_told_its_seeds_and_cpus(tmp_path):
    layout = ExperimentLayout(tmp_path / "exp")
    job = va.job(layout, "full/reacher-s0", (5, 6, 7), workers=2)
    assert job.argv == [
        "validate",
        str(layout.run_root("full/reacher-s0")),
        "--seeds",
        "5,6,7",
        "--workers",
        "2",
        "--json",
    ]
    assert job.lock == layout.run_lock("full/reacher-s0")  # the lock its host held: never both at once
    assert job.trains  # so the Ray launcher hands it --executor ray


def test_experiment_status_shows_the_validation_as_a_stage_of_its_own(tmp_path):
    layout = ExperimentLayout(tmp_path / "exp")
    layout.root.mkdir()
    layout.spec.write_text(
        'name = "exp"\ntask = "reacher"\nseeds = [0, 1]\nvalidate_seeds = [5, 6]\nprofile = "quick"\n'
        'budget = 4\n[arms.full]\nagent = "scripted"\n'
    )
    layout.plan.write_text("{}")
    validate(finished_run(layout.run_root("full/reacher-s0")), scores=[0.5, 0.7])
    finished_run(layout.run_root("full/reacher-s1"), seed=1)
    listed = CliRunner().invoke(arbo, ["experiment", "status", "--json", str(layout.root)])
    assert listed.exit_code == 0, listed.output
    data = json.loads(listed.output)
    assert data["validate_seeds"] == [5, 6]
    stages = {row["seed"]: row["validation"] for row in data["runs"]}
    assert stages[0] == {
        "state": "validated",
        "seeds": [5, 6],
        "mean": pytest.approx(0.6),
        "scored": 2,
        "note": "",
    }
    assert stages[1]["state"] == "pending"
    shown = CliRunner().invoke(arbo, ["experiment", "status", str(layout.root)])
    assert shown.exit_code == 0, shown.output
    assert "2/2 runs finished, 1/2 validated" in shown.output
    assert "0.6000 (2/2 seeds)" in shown.output
