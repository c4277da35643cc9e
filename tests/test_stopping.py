"""The stopping rules (oracle/stopping.py): every transition of median and halving, and the margin."""

from __future__ import annotations

import statistics

import pytest

from oracle.stopping import (
    StopRules,
    Verdict,
    best_so_far,
    halving_verdicts,
    margin,
    median_verdict,
    rung_points,
)

# Three fully trained candidates of earlier rounds, four points each, that all improved alike.
STEADY = [[0.1, 0.2, 0.3, 0.4], [0.3, 0.4, 0.5, 0.6], [0.5, 0.6, 0.7, 0.8]]
# Three whose rankings crossed after the first point.
CROSSED = [[0.6, 0.6, 0.6, 0.6], [0.1, 0.3, 0.6, 0.9], [0.3, 0.3, 0.7, 0.7]]


def test_defaults_are_kappa_two_history_three_a_quarter_to_a_half_eta_two_and_rungs_at_a_quarter_and_a_half():
    assert StopRules() == StopRules(
        kappa=2.0, min_history=3, min_fraction=0.25, max_fraction=0.5, eta=2, rungs=(0.25, 0.5)
    )


def test_best_so_far_is_the_running_maximum():
    assert best_so_far([0.2, 0.1, 0.5, 0.3]) == [0.2, 0.2, 0.5, 0.5]
    assert best_so_far([]) == []


# -- the margin


def test_the_margin_is_kappa_times_the_spread_of_what_fully_trained_candidates_gained_after_the_point():
    gains = [0.9 - 0.3, 0.6 - 0.6, 0.7 - 0.3]  # final best minus best at point 1, per candidate
    assert margin(CROSSED, 1, StopRules(kappa=2.0)) == pytest.approx(2.0 * statistics.stdev(gains))


def test_candidates_that_improved_alike_give_no_margin():
    assert margin(STEADY, 1, StopRules()) == pytest.approx(0.0, abs=1e-12)


def test_with_fewer_fully_trained_candidates_than_the_minimum_there_is_no_margin():
    assert margin(STEADY[:2], 1, StopRules()) is None
    assert margin(STEADY[:2], 1, StopRules(min_history=2)) is not None


def test_a_history_curve_too_short_for_the_point_is_not_evidence():
    assert margin([*STEADY[:2], [0.1]], 1, StopRules()) is None


# -- median


def test_median_stops_a_candidate_clearly_below_the_median_of_fully_trained_candidates():
    verdict = median_verdict([0.0, 0.05], points=4, history=STEADY)
    assert verdict.stop
    assert "best 0.05" in verdict.reason
    assert "median 0.4" in verdict.reason
    assert "3 fully trained" in verdict.reason


def test_median_keeps_a_candidate_above_the_median():
    assert median_verdict([0.5, 0.5], points=4, history=STEADY) == Verdict.go_on()


def test_median_never_stops_a_candidate_tied_with_the_median():
    sparse = [[0.0, 0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.2, 0.2]]
    assert not median_verdict([0.0, 0.0], points=4, history=sparse).stop
    assert not median_verdict([0.0, 0.4], points=4, history=STEADY, rules=StopRules(kappa=0.0)).stop


def test_median_keeps_a_candidate_within_the_margin_below_the_median():
    # Rankings crossed: at point 1 the median is 0.3 and the margin about 0.6; 0.0 trails by less.
    assert not median_verdict([0.0, 0.0], points=4, history=CROSSED).stop
    assert median_verdict([0.0, 0.0], points=4, history=CROSSED, rules=StopRules(kappa=0.0)).stop


def test_median_stops_nothing_before_the_minimum_share_of_the_budget():
    assert not median_verdict([0.0], points=8, history=STEADY).stop  # 1/8 of the budget
    assert median_verdict([0.0, 0.0], points=8, history=STEADY).stop  # 2/8


def test_median_stops_nothing_past_half_of_the_budget():
    # Four points of eight: 4/8 may stop, 5/8 may not, however far below the median.
    history = [
        [0.1 * (k + 1) for k in range(8)],
        [0.1 * k + 0.2 for k in range(8)],
        [0.1 * k + 0.3 for k in range(8)],
    ]
    assert median_verdict([0.0] * 4, points=8, history=history).stop
    assert not median_verdict([0.0] * 5, points=8, history=history).stop
    assert median_verdict([0.0] * 5, points=8, history=history, rules=StopRules(max_fraction=1.0)).stop


def test_median_stops_nothing_with_fewer_fully_trained_candidates_than_the_minimum():
    assert not median_verdict([0.0, 0.0], points=4, history=STEADY[:2]).stop


def test_median_decides_nothing_at_the_end_of_training():
    assert not median_verdict([0.0, 0.0, 0.0, 0.0], points=4, history=STEADY).stop


def test_median_uses_the_best_so_far_not_the_last_value():
    assert not median_verdict([0.9, 0.0], points=4, history=STEADY).stop


# -- halving rungs


def test_a_profile_with_two_checkpoints_has_one_rung_at_its_first():
    assert rung_points(2) == (0,)


def test_rungs_fall_on_the_first_points_at_a_quarter_and_a_half_of_the_budget():
    assert rung_points(12) == (2, 5)
    assert rung_points(4) == (0, 1)
    assert rung_points(3) == (0, 1)  # 1/3 and 2/3 of three training episodes


def test_a_profile_with_one_point_has_no_rung():
    assert rung_points(1) == ()


# -- halving at a rung


def test_halving_keeps_the_better_of_two_and_stops_the_other():
    verdicts = halving_verdicts({0: 0.1, 1: 0.6}, k=0, points=2, m=0.0)
    assert not verdicts[1].stop
    assert verdicts[0].stop
    assert "best 0.1" in verdicts[0].reason
    assert "halving cut 0.6" in verdicts[0].reason


def test_halving_keeps_a_candidate_tied_with_the_cut():
    verdicts = halving_verdicts({0: 0.0, 1: 0.0}, k=0, points=2, m=0.0)
    assert not any(v.stop for v in verdicts.values())


def test_halving_keeps_the_upper_half_rounded_up():
    verdicts = halving_verdicts({0: 0.9, 1: 0.5, 2: 0.1}, k=1, points=4, m=0.0)
    assert [verdicts[c].stop for c in (0, 1, 2)] == [False, False, True]
    four = halving_verdicts({0: 0.9, 1: 0.5, 2: 0.4, 3: 0.1}, k=1, points=4, m=0.0)
    assert [four[c].stop for c in range(4)] == [False, False, True, True]


def test_halving_keeps_a_candidate_within_the_margin_of_the_cut():
    verdicts = halving_verdicts({0: 0.55, 1: 0.6}, k=0, points=2, m=0.1)
    assert not verdicts[0].stop
    assert halving_verdicts({0: 0.45, 1: 0.6}, k=0, points=2, m=0.1)[0].stop


def test_halving_never_stops_a_lone_candidate():
    assert halving_verdicts({0: 0.0}, k=0, points=2, m=0.0) == {0: Verdict.go_on()}


def test_halving_stops_nothing_without_a_margin():
    verdicts = halving_verdicts({0: 0.0, 1: 0.9}, k=0, points=2, m=None)
    assert not any(v.stop for v in verdicts.values())


def test_a_larger_eta_keeps_fewer():
    verdicts = halving_verdicts({0: 0.9, 1: 0.5, 2: 0.1}, k=0, points=4, m=0.0, rules=StopRules(eta=3))
    assert [verdicts[c].stop for c in (0, 1, 2)] == [False, True, True]


def test_the_plain_rules_without_history_have_no_margin_at_all():
    assert margin([], 0, StopRules(kappa=0.0, min_history=0)) == 0.0
