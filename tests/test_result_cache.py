"""The result cache serves only entries its owner signed, for the code it was asked about."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from oracle.cache import ResultCache
from oracle.results import CandidateResult

KEY = bytes(range(32))
SHA = "ab" * 32


def result(score: float = 0.5, sha: str = SHA) -> CandidateResult:
    return CandidateResult(task="reacher", file="iteration_001/reward1.py", seed=0, profile="quick",
                           score=score, code_sha=sha, seconds=12.0)  # fmt: skip


def entry(cache: ResultCache, sha: str = SHA) -> Path:
    return cache.root / f"reacher.quick.seed0.{sha}.json"


def test_a_stored_result_comes_back_from_a_cache_with_the_same_key(tmp_path: Path):
    ResultCache(tmp_path, key=KEY).put(result())
    again = ResultCache(tmp_path, key=KEY)
    assert again.get("reacher", "quick", 0, SHA) == result()
    assert again.rejected == []


def test_a_result_a_stopping_rule_ended_is_not_stored():
    # Where it stopped depended on the other candidates of its round, not on its code and seed alone.
    cache = ResultCache(Path("/nonexistent/never-written"), key=KEY)
    stopped = result().model_copy(update={"stopped_at": 1024, "stop_rule": "halving", "stop_reason": "r"})
    assert cache.put(stopped) is False


def test_an_old_entry_without_the_cost_fields_still_reads():
    old = json.loads(result().model_dump_json())
    for name in ("trained", "cpu_seconds", "score_cpu_seconds", "stopped_at", "stop_rule", "stop_reason"):
        del old[name]
    back = CandidateResult.model_validate(old)
    assert (back.trained, back.cpu_seconds, back.stopped_at, back.stop_reason) == (0, 0.0, None, None)


@pytest.mark.parametrize(
    "forge",
    [
        "plain result, no signature",
        "score changed after signing",
        "signed with another key",
        "another code's entry renamed",
        "hard link to a signed entry",
        "symbolic link to a signed entry",
    ],
)
def test_an_entry_its_owner_did_not_write_is_ignored_and_named(tmp_path: Path, forge: str):
    cache = ResultCache(tmp_path / "cache", key=KEY)
    target = entry(cache)
    cache.root.mkdir()
    if forge == "plain result, no signature":
        target.write_text(result(score=1e9).model_dump_json())
    elif forge == "score changed after signing":
        cache.put(result())
        target.write_bytes(target.read_bytes().replace(b'"score":0.5', b'"score":1e9'))
    elif forge == "signed with another key":
        ResultCache(cache.root, key=bytes(32)).put(result(score=1e9))
    elif forge == "another code's entry renamed":
        other = "cd" * 32
        cache.put(result(sha=other))
        entry(cache, other).rename(target)
    else:
        elsewhere = ResultCache(tmp_path / "elsewhere", key=KEY)
        elsewhere.put(result(score=1e9))
        link = os.link if forge.startswith("hard") else os.symlink
        link(entry(elsewhere), target)
    assert cache.get("reacher", "quick", 0, SHA) is None
    assert cache.rejected == [target.name]


def test_only_the_codes_the_owner_names_are_looked_up(tmp_path: Path):
    ResultCache(tmp_path, key=KEY).put(result())
    assert ResultCache(tmp_path, key=KEY, only=frozenset()).get("reacher", "quick", 0, SHA) is None
    assert ResultCache(tmp_path, key=KEY, only={SHA}).get("reacher", "quick", 0, SHA) == result()


def test_a_cache_used_outside_a_run_keeps_a_key_of_its_own_readable_by_its_owner_only(tmp_path: Path):
    ResultCache(tmp_path).put(result())
    key = tmp_path / ".key"
    assert key.stat().st_mode & 0o777 == 0o400
    assert ResultCache(tmp_path).get("reacher", "quick", 0, SHA) == result()
    assert ResultCache(tmp_path, key=KEY).get("reacher", "quick", 0, SHA) is None
    assert json.loads(entry(ResultCache(tmp_path)).read_bytes().split(b"\n", 1)[1])["score"] == 0.5
