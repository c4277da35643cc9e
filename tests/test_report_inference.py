"""`arbo report`'s inference on runs with known scores (no training): IQM and its interval, P(A > B) and the
sentence that says whether two arms are separated, validated scores and the selection gap, normalised
scores over two tasks; and the report's refusals of records that do not verify (a forged journal or
log line, a tampered or moved reference point, a tampered validation). Every expected number is computed
here, from the scores the test wrote, without the module's code."""

from __future__ import annotations

import json
import math
import random
import re
import shutil
from pathlib import Path
from statistics import NormalDist, mean

import pytest

from arbo_mcp.experiments import ReportError
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.report import write_report
from arbo_mcp.experiments.signing import key_path
from arbo_mcp.host.journal import Journal, ObservationPrepared
from arbo_mcp.host.key import load_key
from arbo_mcp.host.signed_record import VALIDATION, write_signed
from arbo_mcp.host.validate import SeedScore, ValidatedCandidate, ValidationResult, validation_path
from arbo_mcp.shared.atomic import write_atomic
from arbo_mcp.workspace import CandidateRecord, Observation, ObservationLog, RunLayout
from arbo_mcp.workspace.observations import line_hash
from tests.test_experiment_report import candidate, keep_point, make_run
from tests.test_report_stats import enumerate_stratified, exact_quantiles, pairs_share, trimmed

FULL = [0.90, 0.80, 0.85, 0.95, 0.70]
NARROW = [0.30, 0.50, 0.40, 0.45, 0.35]  # below every FULL run
CLOSE = [0.60, 0.92, 0.75, 0.88, 0.65]  # overlaps FULL


def run_with_best(layout: ExperimentLayout, key: str, seed: int, best: float, task: str = "reacher") -> Path:
    """A run of two rounds of two candidates whose incumbent (r2, round 1) scores `best`."""
    c = candidate
    rounds = [[c("r1", best - 0.05), c("r2", best)], [c("r3", best - 0.1), c("r4", best - 0.2)]]
    return make_run(layout.run_root(key), seed, rounds, task=task)


def experiment(root: Path, arms: dict[str, dict[str, list[float]]]) -> ExperimentLayout:
    """An experiment directory whose arm `arm` on `task` has one run per score, seeds 0, 1, ..."""
    layout = ExperimentLayout(root)
    layout.root.mkdir()
    first = next(iter(arms))
    layout.spec.write_text(
        f'name = "exp"\nfull_method = "{first}"\n' + "".join(f"[arms.{a}]\n" for a in arms)
    )
    layout.plan.write_text("{}")
    for arm, per_task in arms.items():
        for task, bests in per_task.items():
            for seed, best in enumerate(bests):
                run_with_best(layout, f"{arm}/{task}-s{seed}", seed, best, task)
    return layout


def section(layout: ExperimentLayout, name: str = "reacher") -> dict:
    return json.loads((layout.report / "tables.json").read_text())[name]


def rows(layout: ExperimentLayout, table: str, name: str = "reacher") -> dict[str, list[str]]:
    return {row[0]: row[1:] for row in section(layout, name)[table]["rows"]}


def numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+\.\d+", text)]


def resampled_interval(x: list[float], y: list[float], draws: int = 20_000) -> tuple[float, float]:
    """P(X > Y)'s 95% percentile interval, by a plain bootstrap written here (its own generator)."""
    rng = random.Random(7)
    values = sorted(pairs_share([rng.choice(x) for _ in x], [rng.choice(y) for _ in y]) for _ in range(draws))
    return values[int(0.025 * draws)], values[int(0.975 * draws) - 1]


@pytest.fixture(scope="module")
def three_arms(tmp_path_factory) -> ExperimentLayout:
    layout = experiment(
        tmp_path_factory.mktemp("inference") / "exp",
        {"full": {"reacher": FULL}, "narrow": {"reacher": NARROW}, "close": {"reacher": CLOSE}},
    )
    for seed in range(5):
        keep_point(layout, "reference", seed, 0.6)
        keep_point(layout, "sparse", seed, 0.2)
    write_report([layout.root], measure_baselines=False)
    return layout


def test_each_arms_iqm_and_its_interval_are_the_trimmed_mean_and_its_exact_bootstrap_percentiles(three_arms):
    scores = rows(three_arms, "scores")
    for arm, bests in (("full", FULL), ("narrow", NARROW), ("close", CLOSE)):
        low, high = exact_quantiles(enumerate_stratified([bests], trimmed))
        assert scores[arm][:3] == ["5", f"{mean(bests):.3f}", f"{trimmed(bests):.3f} [{low:.3f}, {high:.3f}]"]
        assert scores[arm][3:] == ["0/5", "n/a", "n/a", "n/a"]  # no validation records


def test_a_pair_whose_runs_all_differ_one_way_is_separated(three_arms):
    pair = rows(three_arms, "pairwise")["full vs narrow"]
    assert pairs_share(FULL, NARROW) == 1.0
    assert pair[:3] == ["1.00", "[1.00, 1.00]", "5, 5"]
    assert pair[3] == "full beats narrow (P = 1.00 [1.00, 1.00])"


def test_a_pair_that_overlaps_is_not_separated_and_the_seeds_it_would_need_are_said(three_arms):
    pair = rows(three_arms, "pairwise")["full vs close"]
    p = pairs_share(FULL, CLOSE)
    low, high = numbers(pair[1])
    assert (low, high) == pytest.approx(resampled_interval(FULL, CLOSE), abs=0.04)
    assert low <= 0.5 <= high
    z = NormalDist().inv_cdf
    needed = max(math.ceil((z(0.975) + z(0.8)) ** 2 / (6 * (p - 0.5) ** 2)), 6)
    assert pair[3] == (
        f"full and close are not separated at 95% with 5 seeds (P = {p:.2f} [{low:.2f}, {high:.2f}]): "
        f"about {needed} seeds per arm would be needed at the observed spread"
    )
    assert rows(three_arms, "pairwise")["narrow vs close"][3].startswith("close beats narrow (P = ")


def test_three_seeds_are_never_called_separated(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": FULL[:3]}, "narrow": {"reacher": NARROW[:3]}})
    write_report([layout.root], measure_baselines=False)
    verdict = rows(layout, "pairwise")["full vs narrow"][3]
    assert verdict.startswith(
        "full and narrow are not separated at 95% with 3 seeds (P = 1.00 [1.00, 1.00]): "
    )
    assert f"the smallest attainable p-value is {2 / math.comb(6, 3):.2f}" in verdict


def test_one_seed_per_arm_is_said_in_the_singular_and_never_separated(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": FULL[:1]}, "narrow": {"reacher": NARROW[:1]}})
    write_report([layout.root], measure_baselines=False)
    verdict = rows(layout, "pairwise")["full vs narrow"][3]
    assert verdict.startswith("full and narrow are not separated at 95% with 1 seed (P = 1.00): "), verdict


def test_every_number_of_report_md_is_in_tables_json(three_arms):
    report = (three_arms.report / "report.md").read_text()
    kept = json.dumps(json.loads((three_arms.report / "tables.json").read_text()))
    missing = sorted({x for x in re.findall(r"-?\d[\d,]*\.?\d*", report) if x not in kept})
    assert missing == []
    assert json.loads(kept)["about"]["bootstrap"] == {"resamples": 50_000, "seed": 0, "confidence": 0.95}
    assert {p.name for p in three_arms.report.glob("*-reacher.png")} >= {
        "interval-estimates-reacher.png",
        "performance-profile-reacher.png",
    }


def validate(layout: ExperimentLayout, key: str, seed: int, scores: list[float], **changes) -> Path:
    """The validation record the runner keeps for the run, signed with the run's key."""
    run = RunLayout(layout.run_root(key))
    observation = Observation.model_validate_json(run.observations.read_bytes().splitlines()[0])
    best = max((c for c in observation.raw.candidates if c.ok), key=lambda c: c.score)
    incumbent = ValidatedCandidate(
        file=best.file,
        commit="a" * 40,
        round=1,
        code_sha=best.code_sha,
        search_score=best.score,
        search_seed=seed,
    )
    seeds = changes.pop("seeds", list(range(100, 100 + len(scores))))
    result = ValidationResult(
        run_id=run.root.name,
        task="reacher",
        profile="quick",
        metric="success_rate",
        incumbent=changes.pop("incumbent", incumbent),
        seeds=[SeedScore(seed=s, score=v, seconds=1.0) for s, v in zip(seeds, scores, strict=True)],
        scored=len(scores),
        failed=[],
        mean=mean(scores),
        std=0.0,
        min=min(scores),
        max=max(scores),
        seconds=1.0,
        created="2026-12-24T00:00:00+00:00",
    )
    path = validation_path(run)
    write_signed(path, load_key(run.key), VALIDATION, run.root.name, result)
    return path


def test_validated_scores_become_the_headline_and_the_selection_gap_is_final_best_minus_validated(tmp_path):
    full, narrow = [0.9, 0.8, 0.85, 0.95], [0.6, 0.7, 0.65, 0.75]
    layout = experiment(tmp_path / "exp", {"full": {"reacher": full}, "narrow": {"reacher": narrow}})
    validated = {"full": [0.55, 0.6, 0.5, 0.7], "narrow": [0.6, 0.66, 0.62, 0.7]}
    for arm, values in validated.items():
        for seed, value in enumerate(values):
            validate(layout, f"{arm}/reacher-s{seed}", seed, [value - 0.01, value + 0.01])
    write_report([layout.root], measure_baselines=False)
    scores = rows(layout, "scores")
    for arm, bests in (("full", full), ("narrow", narrow)):
        values = validated[arm]
        low, high = exact_quantiles(enumerate_stratified([values], trimmed))
        assert scores[arm][3] == "4/4"
        # Compared as numbers: four scores' means end in 5 at the fourth decimal, where the
        # validation's own float sums may round either way.
        assert numbers(" ".join(scores[arm][4:])) == pytest.approx(
            [
                mean(values),
                trimmed(values),
                low,
                high,
                mean(b - v for b, v in zip(bests, values, strict=True)),
            ],
            abs=0.0006,
        )
    tables = section(layout)
    assert tables["pairwise"]["title"].endswith("on the validated score, every pair of arms")
    pair = rows(layout, "pairwise")["full vs narrow"]
    # On the final best, full wins every pair; on validated scores it is behind.
    assert pair[0] == f"{pairs_share(validated['full'], validated['narrow']):.2f}"


def test_a_validation_of_another_incumbent_or_on_the_search_seed_is_not_used_and_the_report_says_why(
    tmp_path,
):
    layout = experiment(
        tmp_path / "exp", {"full": {"reacher": [0.9, 0.8]}, "narrow": {"reacher": [0.5, 0.6]}}
    )
    stale = ValidatedCandidate(
        file="r1", commit="a" * 40, round=1, code_sha="r1", search_score=0.85, search_seed=0
    )
    validate(layout, "full/reacher-s0", 0, [0.5], incumbent=stale)
    validate(layout, "full/reacher-s1", 1, [0.5, 0.6], seeds=[1, 2])
    write_report([layout.root], measure_baselines=False)
    note = section(layout)["scores"]["note"]
    assert "the run went on after it was validated; validate it again" in note
    assert "its seeds include the run's search seed 1" in note
    assert "The headline score is the final best: 0 of 4 runs that scored have a usable validation" in note
    assert rows(layout, "scores")["full"][3] == "0/2"


def test_a_tampered_validation_stops_the_report_naming_the_run(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9, 0.8]}})
    path = validate(layout, "full/reacher-s0", 0, [0.5])
    path.write_bytes(path.read_bytes().replace(b'"mean":0.5', b'"mean":0.9'))
    with pytest.raises(ReportError) as refused:
        write_report([layout.root], measure_baselines=False)
    message = str(refused.value)
    assert message.startswith(f"{layout.run_root('full/reacher-s0')}: its records do not verify")
    assert f"{path} does not verify under its key" in message
    assert "validate the run again (`arbo validate " in message
    # An unsigned record (as `arbo validate` wrote before validations were signed) is refused too.
    path.write_bytes(path.read_bytes().split(b',"mac":')[0] + b"}")
    with pytest.raises(ReportError, match="carries no signature"):
        write_report([layout.root], measure_baselines=False)


def test_scores_are_normalised_per_task_and_aggregated_over_both(tmp_path):
    arms = {
        "full": {"reacher": [0.9, 0.7, 0.8], "pusher": [0.3, 0.2, 0.35]},
        "ablated": {"reacher": [0.5, 0.4, 0.65], "pusher": [0.1, 0.15, 0.05]},
    }
    layout = experiment(tmp_path / "exp", arms)
    points = {"reacher": ([0.5, 0.7, 0.6], [0.1, 0.3, 0.2]), "pusher": ([0.2, 0.3, 0.25], [0.0, 0.0, 0.0])}
    for task, (reference, sparse) in points.items():
        for seed in range(3):
            keep_point(layout, "reference", seed, reference[seed], task)
            keep_point(layout, "sparse", seed, sparse[seed], task)
    write_report([layout.root], measure_baselines=False)
    zero_one = {t: (mean(s), mean(r)) for t, (r, s) in points.items()}
    normalisation = rows(layout, "normalisation", "all tasks")
    assert normalisation["reacher"] == ["final best", "sparse", "0.200", "0.600", "6"]
    assert normalisation["pusher"] == ["final best", "sparse", "0.000", "0.250", "6"]
    aggregate = rows(layout, "aggregate", "all tasks")
    for arm, per_task in arms.items():
        # The report lists the tasks in sorted order: pusher, then reacher.
        strata = [
            [(v - zero_one[t][0]) / (zero_one[t][1] - zero_one[t][0]) for v in per_task[t]]
            for t in ("pusher", "reacher")
        ]
        low, high = exact_quantiles(enumerate_stratified(strata, trimmed))
        pooled = strata[0] + strata[1]
        assert aggregate[arm] == [
            "6",
            "2",
            f"{trimmed(pooled):.3f} [{low:.3f}, {high:.3f}]",
            f"{mean(pooled):.3f}",
        ]
    p = mean(pairs_share(arms["full"][t], arms["ablated"][t]) for t in ("pusher", "reacher"))
    assert rows(layout, "pairwise", "all tasks")["full vs ablated"][0] == f"{p:.2f}"
    assert len(list(layout.report.glob("*-all-tasks.png"))) == 2


def test_a_task_without_a_second_reference_point_is_left_out_of_the_aggregate_by_name(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9, 0.7], "pusher": [0.3, 0.2]}})
    for task in ("reacher", "pusher"):
        for seed in range(2):
            keep_point(layout, "reference", seed, 0.25, task)
    keep_point(layout, "sparse", 0, 0.0, "reacher")
    keep_point(layout, "sparse", 1, 0.1, "reacher")
    write_report([layout.root], measure_baselines=False)
    tables = section(layout, "all tasks")
    assert (
        "Left out of the aggregate: pusher: no second reference point was measured"
        in tables["normalisation"]["note"]
    )
    assert rows(layout, "aggregate", "all tasks")["full"][:2] == ["2", "1"]


def test_a_chained_line_the_journal_never_announced_stops_the_report_naming_the_run(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9, 0.8]}})
    log = ObservationLog(RunLayout(layout.run_root("full/reacher-s1")).observations)
    forged = Observation.model_validate(
        {"round": 3, "mode": "explore", "decision": "accepted", "reward": 0.999, "samples_used": 4,
         "attempts_used": 3, "commit": "a" * 40, "branch": "main", "parent": "a" * 40,
         "raw": {"candidates": [candidate("r5", 0.999)]}}
    )  # fmt: skip
    log.append(forged)  # it links to the chain: only the signed journal tells it from the host's
    with pytest.raises(ReportError) as refused:
        write_report([layout.root], measure_baselines=False)
    message = str(refused.value)
    assert "full/reacher-s1: its records do not verify, so it is not reported" in message
    assert "line 3 was not written by this run's host" in message
    assert "move this run directory out of the way" in message


def test_a_journal_signed_with_another_key_stops_the_report(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9]}})
    run = RunLayout(layout.run_root("full/reacher-s0"))
    run.journal.unlink()
    forged = Journal(run.journal, b"k" * 32)
    for n, line in enumerate(run.observations.read_bytes().splitlines(), start=1):
        forged.append(ObservationPrepared(round=n, head=line_hash(line)))
    with pytest.raises(ReportError, match=r"journal\.jsonl line 1 does not verify under the run's key"):
        write_report([layout.root], measure_baselines=False)
    run.key.chmod(0o600)
    run.key.unlink()
    with pytest.raises(ReportError, match=r"full/reacher-s0: its records do not verify.*host/key is missing"):
        write_report([layout.root], measure_baselines=False)


def test_a_run_whose_host_stopped_between_journal_and_append_is_reported(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9]}})
    run = RunLayout(layout.run_root("full/reacher-s0"))
    Journal(run.journal, load_key(run.key)).append(ObservationPrepared(round=3, head="b" * 64))
    write_report([layout.root], measure_baselines=False)
    assert rows(layout, "final_best")["full"][2] == "0.900"
    assert run.journal.read_bytes().count(b"\n") == 3  # the report read it, and wrote nothing


@pytest.mark.parametrize(
    ("damage", "said"),
    [
        ("score", "does not verify under its key"),
        ("moved", "does not verify under its key"),
        ("unsigned", "carries no signature"),
        ("garbage", "carries no signature"),
        ("no key", "the experiment's key"),
    ],
)
def test_a_reference_point_that_does_not_verify_stops_the_report_naming_it(tmp_path, damage, said):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9, 0.8]}})
    for seed, score in ((0, 0.5), (1, 0.7)):
        keep_point(layout, "reference", seed, score)
    path = layout.baseline("reacher", "quick", "reference", 0)
    if damage == "score":
        path.write_bytes(path.read_bytes().replace(b'"score":0.5', b'"score":0.1'))
    elif damage == "moved":
        shutil.copy(layout.baseline("reacher", "quick", "reference", 1), path)
    elif damage == "unsigned":
        write_atomic(
            path, CandidateRecord.model_validate(candidate("reference.py", 0.5)).model_dump_json().encode()
        )
    elif damage == "garbage":
        path.write_bytes(b"\x00\xffnot json")
    else:
        key_path(layout).chmod(0o600)
        key_path(layout).unlink()
    with pytest.raises(ReportError) as refused:
        write_report([layout.root], measure_baselines=False)
    message = str(refused.value)
    assert message.startswith("the reference point reference reacher-s0 (quick) is not reported: ")
    assert said in message
    assert f"delete {path} and run `arbo report` again to measure it afresh" in message


def test_an_agent_label_with_dollar_signs_is_drawn_as_text(tmp_path):
    roots = [
        run_with_best(ExperimentLayout(tmp_path / "e"), f"a/reacher-s{seed}", seed, best)
        for seed, best in enumerate([0.9, 0.8])
    ]
    for root in roots:
        text = (
            (root / "run.toml")
            .read_text()
            .replace('agent = "scripted"', 'agent = "scripted"\nmodel = "$x^{2$ costs $5$"')
        )
        (root / "run.toml").write_text(text)
    out = write_report(roots, out=tmp_path / "r", measure_baselines=False)
    assert (
        json.loads((out / "tables.json").read_text())["reacher"]["scores"]["rows"][0][0]
        == "scripted:$x^{2$ costs $5$"
    )
    assert len(list(out.glob("*.png"))) == 6


def test_a_corrupt_run_toml_is_a_sentence(tmp_path):
    layout = experiment(tmp_path / "exp", {"full": {"reacher": [0.9]}})
    (layout.run_root("full/reacher-s0") / "run.toml").write_text("task = [unclosed")
    with pytest.raises(
        ReportError, match=r"run\.toml is not a run's frozen configuration .*restore it.*report the others"
    ):
        write_report([layout.root], measure_baselines=False)
