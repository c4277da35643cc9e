"""The schedule ψ (Algorithm 1): every transition, then properties over random acceptance records."""

from __future__ import annotations

import random

import pytest
from pydantic import ValidationError

from arbo_mcp.host.schedule import ScheduleConfig, next_mode


def run(acceptances: list[bool], **constants: int) -> list[str]:
    """The modes ψ picks for a search whose rounds are accepted as `acceptances` says, in order."""
    accepted: list[bool] = []
    modes: list[str] = []
    for t, a in enumerate(acceptances, start=1):
        modes.append(next_mode(t, accepted, modes, has_incumbent=any(accepted), **constants))
        accepted.append(a)
    return modes


def runs_of_explore_after(modes: list[str], n0: int) -> list[int]:
    """Lengths of the maximal explore runs that start after round n0."""
    lengths, current = [], 0
    for mode in modes[n0:]:
        if mode == "explore":
            current += 1
        elif current:
            lengths.append(current)
            current = 0
    if current:
        lengths.append(current)
    return lengths


SMALL = {"n0": 3, "mu": 4, "nu": 2}


def test_the_first_n0_rounds_explore_even_after_an_acceptance():
    assert run([True, True, True, True], n0=3, mu=4, nu=2) == ["explore"] * 3 + ["exploit"]


def test_the_first_round_explores_with_the_default_constants():
    assert next_mode(1, [], [], has_incumbent=False) == "explore"


def test_defaults_are_five_twenty_and_five():
    assert ScheduleConfig() == ScheduleConfig(n0=5, mu=20, nu=5)
    assert run([True] * 6) == ["explore"] * 5 + ["exploit"]


def test_exploration_continues_past_n0_until_an_incumbent_exists():
    modes = run([False] * 6 + [True, False], **SMALL)
    assert modes == ["explore"] * 7 + ["exploit"]


def test_a_first_acceptance_after_n0_switches_to_exploit_even_within_nu_rounds():
    # Rounds 4 and 5 explore only for want of an incumbent; round 5 is accepted, so round 6 exploits.
    assert run([False] * 4 + [True, False], **SMALL) == ["explore"] * 5 + ["exploit"]


def test_exploit_holds_once_an_incumbent_exists_and_rounds_keep_being_accepted():
    assert run([True] * 10, **SMALL) == ["explore"] * 3 + ["exploit"] * 7


def test_exploit_holds_through_fewer_than_mu_rejections():
    modes = run([True, True, True] + [False] * 3 + [False], **SMALL)
    assert modes == ["explore"] * 3 + ["exploit"] * 4


def test_mu_consecutive_rejected_exploit_rounds_open_an_explore_burst():
    # Rounds 4..7 are four rejected exploit rounds (mu = 4): round 8 explores.
    modes = run([True, False, False] + [False] * 4 + [False], **SMALL)
    assert modes[3:7] == ["exploit"] * 4
    assert modes[7] == "explore"


def test_the_burst_is_capped_at_nu_rounds_and_then_exploit_resumes():
    modes = run([True, False, False] + [False] * 4 + [False] * 2 + [False], **SMALL)
    assert modes[7:9] == ["explore", "explore"]
    assert modes[9] == "exploit"


def test_a_burst_is_left_early_once_one_of_its_rounds_is_accepted():
    constants = {"n0": 3, "mu": 4, "nu": 5}
    modes = run([True, False, False] + [False] * 4 + [False, True, False], **constants)
    assert modes[7:9] == ["explore", "explore"]
    assert modes[9] == "exploit"


def test_an_accepted_first_burst_round_ends_the_burst_at_once():
    constants = {"n0": 3, "mu": 4, "nu": 5}
    modes = run([True, False, False] + [False] * 4 + [True, False], **constants)
    assert modes[7:] == ["explore", "exploit"]


def test_the_rejection_counter_restarts_after_a_burst():
    # The burst's explore rounds (8-9) break the run: it takes mu fresh rejected exploit rounds (10-13).
    modes = run([True, False, False] + [False] * 4 + [False] * 2 + [False] * 4 + [False], **SMALL)
    assert modes[9:13] == ["exploit"] * 4
    assert modes[13] == "explore"


def test_the_rejection_counter_counts_only_exploit_rounds():
    # Rounds 2-6 are five rejections in a row, but only rounds 4-6 exploited: no burst at round 7.
    modes = run([True] + [False] * 6, **SMALL)
    assert modes == ["explore"] * 3 + ["exploit"] * 4


def test_an_accepted_exploit_round_resets_the_rejection_counter():
    modes = run([True, False, False] + [False] * 3 + [True] + [False] * 3 + [False], **SMALL)
    assert modes[3:11] == ["exploit"] * 8


def test_a_burst_of_one_round_when_nu_is_one():
    modes = run([True, False, False] + [False] * 4 + [False, False], n0=3, mu=4, nu=1)
    assert modes[7:] == ["explore", "exploit"]


def test_the_opening_explore_rounds_are_not_taken_for_a_burst():
    # With n0 < nu, round n0 + 1 exploits although the explore round before it was rejected.
    modes = run([True, False, False], n0=2, mu=4, nu=5)
    assert modes == ["explore", "explore", "exploit"]


def test_mu_of_one_explores_after_every_rejected_exploit_round():
    modes = run([True, False, False, True, False, False], n0=1, mu=1, nu=1)
    assert modes == ["explore", "exploit", "explore", "exploit", "exploit", "explore"]


def test_the_config_method_agrees_with_the_function():
    config = ScheduleConfig(n0=2, mu=3, nu=2)
    accepted = [False, True, False, False, False]
    modes = run([*accepted, False], n0=2, mu=3, nu=2)
    assert config.next_mode(6, accepted, modes[:5], has_incumbent=True) == modes[5] == "explore"


@pytest.mark.parametrize("field", ["n0", "mu", "nu"])
def test_constants_below_one_are_refused(field):
    with pytest.raises(ValidationError):
        ScheduleConfig(**{field: 0})
    with pytest.raises(ValueError, match=field):
        next_mode(1, [], [], has_incumbent=False, **{field: 0})


def test_the_config_is_frozen():
    config = ScheduleConfig()
    with pytest.raises(ValidationError):
        config.mu = 3


def test_records_that_do_not_cover_rounds_one_to_t_minus_one_are_refused():
    with pytest.raises(ValueError, match=r"rounds 1\.\.2"):
        next_mode(3, [True], ["explore"], has_incumbent=True)
    with pytest.raises(ValueError, match=r"rounds 1\.\.1"):
        next_mode(2, [True], [], has_incumbent=True)
    with pytest.raises(ValueError, match="at least 1"):
        next_mode(0, [], [], has_incumbent=False)


def test_an_unknown_past_mode_is_refused():
    with pytest.raises(ValueError, match="unknown modes"):
        next_mode(2, [True], ["refine"], has_incumbent=True)  # type: ignore[list-item]


def random_searches(count: int = 300):
    rng = random.Random(20240531)
    for _ in range(count):
        constants = {"n0": rng.randint(1, 6), "mu": rng.randint(1, 6), "nu": rng.randint(1, 6)}
        p_accept = rng.choice([0.0, 0.05, 0.2, 0.5, 0.9])
        rounds = rng.randint(1, 80)
        yield constants, [rng.random() < p_accept for _ in range(rounds)]


def test_random_searches_never_explore_more_than_nu_rounds_in_a_burst_once_an_incumbent_exists():
    for constants, acceptances in random_searches():
        modes = run(acceptances, **constants)
        first = next((i for i, a in enumerate(acceptances) if a), None)
        if first is None:
            assert set(modes) == {"explore"}
            continue
        # Rounds up to n0 and up to the first acceptance explore unconditionally; bursts come later.
        settled = max(constants["n0"], first + 1)
        assert modes[:settled] == ["explore"] * min(settled, len(modes))
        assert all(n <= constants["nu"] for n in runs_of_explore_after(modes, settled))


def test_random_searches_open_a_burst_exactly_after_mu_rejected_exploit_rounds():
    for constants, acceptances in random_searches():
        modes = run(acceptances, **constants)
        mu = constants["mu"]
        for i, mode in enumerate(modes):
            if mode == "exploit" and i >= mu:
                window = range(i - mu, i)
                assert not all(modes[j] == "exploit" and not acceptances[j] for j in window)
            if i > 0 and modes[i - 1] == "exploit" and mode == "explore":
                window = range(i - mu, i)
                assert i >= mu
                assert all(modes[j] == "exploit" and not acceptances[j] for j in window)


def test_random_searches_leave_a_burst_right_after_an_accepted_round():
    for constants, acceptances in random_searches():
        modes = run(acceptances, **constants)
        for i in range(1, len(modes)):
            if modes[i - 1] == "explore" and acceptances[i - 1] and i >= constants["n0"]:
                assert modes[i] == "exploit"


def test_the_schedule_is_pure_and_deterministic():
    for constants, acceptances in random_searches(50):
        first = run(acceptances, **constants)
        accepted = tuple(acceptances)
        modes = tuple(first)
        for t in range(1, len(acceptances) + 1):
            args = (t, accepted[: t - 1], modes[: t - 1], any(accepted[: t - 1]))
            answers = {next_mode(*args, **constants) for _ in range(3)}
            assert answers == {first[t - 1]}
        assert accepted == tuple(acceptances)  # inputs untouched
        assert run(acceptances, **constants) == first


def test_the_schedule_accepts_lists_and_tuples_alike():
    accepted, modes = [True, False, False, False, False], ["explore"] * 3 + ["exploit"] * 2
    as_lists = next_mode(6, accepted, modes, True, n0=3, mu=2, nu=2)
    as_tuples = next_mode(6, tuple(accepted), tuple(modes), True, n0=3, mu=2, nu=2)
    assert as_lists == as_tuples == "explore"


# The schedule's kinds (the ablations of ψ)


def modes_under(kind: str, acceptances: list[bool]) -> list[str]:
    """The steering each round of a search gets under `kind`, with rounds accepted as `acceptances` says."""
    config = ScheduleConfig(kind=kind, n0=2, mu=2, nu=1)
    accepted: list[bool] = []
    modes: list[str] = []
    for t, a in enumerate(acceptances, start=1):
        modes.append(config.mode_of(t, accepted, modes, has_incumbent=any(accepted)))
        accepted.append(a)
    return modes


RECORD = [True, False, False, False, False, True, False, False]


def test_the_alternating_kind_is_psi_itself():
    assert modes_under("alternating", RECORD) == run(RECORD, n0=2, mu=2, nu=1)
    assert ScheduleConfig().kind == "alternating"


def test_explore_only_explores_every_round_whatever_the_record():
    assert modes_under("explore-only", RECORD) == ["explore"] * len(RECORD)


def test_exploit_only_exploits_every_round_even_before_an_incumbent_exists():
    assert modes_under("exploit-only", [False, False, True]) == ["exploit"] * 3


def test_the_schedule_none_publishes_no_steering_at_all():
    assert modes_under("none", RECORD) == ["none"] * len(RECORD)


def test_an_unknown_schedule_kind_is_refused():
    with pytest.raises(ValidationError, match="alternating"):
        ScheduleConfig(kind="greedy")
