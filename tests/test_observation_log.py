"""The host's hash-chained observation log: durability, integrity and the workspace mirror."""

from __future__ import annotations

import os
import stat
import time

import pytest

from arbo_mcp.workspace import (
    GENESIS,
    ChainBrokenError,
    Observation,
    ObservationLog,
    ObservationLogError,
    RunLayout,
    line_hash,
)
from arbo_mcp.workspace import observations as observations_module


def observation(round: int, reward: float | None = None) -> Observation:
    reward = 0.1 * round if reward is None else reward
    return Observation.model_validate(
        {
            "round": round,
            "mode": "explore" if round <= 5 else "exploit",
            "decision": "rejected",
            "reward": reward,
            "commit": f"{round:040x}",
            "branch": "main",
            "parent": f"{round - 1:040x}",
            "samples_used": 2 * round,
            "attempts_used": round,
            "raw": {
                "candidates": [
                    {
                        "file": f"iteration_{round:03d}/reward1.py",
                        "score": reward,
                        "series": {"rew_dist": {"timesteps": [1, 2, 3], "values": [0.1, 0.2, float("nan")]}},
                        "code_sha": f"{round:064x}",
                        "seconds": 1.0,
                    }
                ]
            },
        }
    )


def filled(tmp_path, rounds: int = 3) -> ObservationLog:
    log = ObservationLog(tmp_path / "observations.jsonl")
    for k in range(1, rounds + 1):
        log.append(observation(k))
    return log


def lines(log: ObservationLog) -> list[bytes]:
    return log.path.read_bytes().splitlines()


def test_appended_rounds_read_back_in_order_and_the_chain_verifies(tmp_path):
    log = ObservationLog(tmp_path / "observations.jsonl")
    heads = [log.append(observation(k)) for k in (1, 2, 3)]
    assert [o.round for o in log.read()] == [1, 2, 3]
    assert log.read()[1].raw.candidates[0].file == "iteration_002/reward1.py"
    assert log.verify(expected_head=heads[-1]) == heads[-1] == log.head
    assert len(log) == 3


def test_each_line_links_to_the_hash_of_the_line_before_and_the_first_to_genesis(tmp_path):
    log = filled(tmp_path)
    raw = lines(log)
    links = [Observation.model_validate_json(line).prev_sha256 for line in raw]
    assert links == [GENESIS, line_hash(raw[0]), line_hash(raw[1])]
    assert log.head == line_hash(raw[2])


def test_a_reopened_log_continues_the_chain_where_it_ended(tmp_path):
    first = filled(tmp_path, rounds=2)
    again = ObservationLog(first.path)
    assert (len(again), again.head, again.repaired_bytes) == (2, first.head, 0)
    head = again.append(observation(3))
    assert ObservationLog(first.path).verify(expected_head=head) == head


def test_a_changed_line_breaks_verify_naming_where_the_chain_breaks(tmp_path):
    log = filled(tmp_path)
    raw = lines(log)
    raw[1] = raw[1].replace(b'"reward":0.2', b'"reward":0.9')
    log.path.write_bytes(b"\n".join(raw) + b"\n")
    with pytest.raises(ChainBrokenError, match=r"line 3 links to .* line 2 was changed"):
        ObservationLog(log.path).verify()


def test_a_changed_last_line_is_caught_against_the_recorded_head(tmp_path):
    log = filled(tmp_path)
    head = log.head
    raw = lines(log)
    raw[2] = raw[2].replace(b'"decision":"rejected"', b'"decision":"accepted"')
    log.path.write_bytes(b"\n".join(raw) + b"\n")
    reopened = ObservationLog(log.path)
    reopened.verify()
    with pytest.raises(ChainBrokenError, match="recorded head"):
        reopened.verify(expected_head=head)


def test_a_removed_line_breaks_the_chain(tmp_path):
    log = filled(tmp_path)
    raw = lines(log)
    log.path.write_bytes(raw[0] + b"\n" + raw[2] + b"\n")
    with pytest.raises(ChainBrokenError, match="line 2 links"):
        ObservationLog(log.path).verify()


def test_a_line_that_is_not_an_observation_is_reported_by_number(tmp_path):
    log = filled(tmp_path)
    raw = lines(log)
    raw[0] = b'{"round": "one"}'
    log.path.write_bytes(b"\n".join(raw) + b"\n")
    with pytest.raises(ChainBrokenError, match="line 1 of the observation log is not a valid observation"):
        ObservationLog(log.path).read()


@pytest.mark.parametrize("torn", [b'{"round":4,"mode":"exploit","decis', b"\0" * 300])
def test_a_torn_last_line_is_repaired_on_open_and_nothing_recorded_before_it_is_lost(tmp_path, torn):
    log = filled(tmp_path)
    before = log.path.read_bytes()
    # What a crash in the middle of the fourth append leaves on disk: a line without its newline.
    with open(log.path, "ab") as f:
        f.write(torn)
    reopened = ObservationLog(log.path)
    assert reopened.repaired_bytes == len(torn)
    assert reopened.path.read_bytes() == before
    assert [o.round for o in reopened.read()] == [1, 2, 3]
    assert reopened.head == log.head
    head = reopened.append(observation(4))
    assert [o.round for o in reopened.read()] == [1, 2, 3, 4]
    assert reopened.verify(expected_head=head) == head


def test_a_torn_first_line_leaves_an_empty_log_that_starts_at_genesis(tmp_path):
    path = tmp_path / "observations.jsonl"
    path.write_bytes(b'{"round":1,')
    log = ObservationLog(path)
    assert (len(log), log.head, log.read()) == (0, GENESIS, [])
    log.append(observation(1))
    log.verify()


def test_a_write_that_fails_midway_is_rolled_back_so_the_next_append_is_whole(tmp_path, monkeypatch):
    log = filled(tmp_path, rounds=2)
    size = log.path.stat().st_size

    def disk_full(fd):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as patch:
        patch.setattr(observations_module.os, "fsync", disk_full)
        with pytest.raises(OSError, match="No space"):
            log.append(observation(3))
    assert log.path.stat().st_size == size
    assert len(log) == 2
    log.append(observation(3))
    assert [o.round for o in ObservationLog(log.path).read()] == [1, 2, 3]


def test_rounds_are_appended_once_each_and_in_order(tmp_path):
    log = filled(tmp_path, rounds=2)
    with pytest.raises(ObservationLogError, match="next is round 3"):
        log.append(observation(2))
    with pytest.raises(ObservationLogError, match="next is round 3"):
        log.append(observation(5))


def test_a_log_changed_by_another_writer_refuses_to_append(tmp_path):
    log = filled(tmp_path, rounds=2)
    other = ObservationLog(log.path)
    other.append(observation(3))
    with pytest.raises(ObservationLogError, match="another process"):
        log.append(observation(3))


def test_a_thousand_rounds_append_at_a_steady_cost(tmp_path):
    log = ObservationLog(tmp_path / "observations.jsonl")
    costs = []
    for k in range(1, 1001):
        start = time.perf_counter()
        log.append(observation(k))
        costs.append(time.perf_counter() - start)
    early, late = sorted(costs[:100])[50], sorted(costs[-100:])[50]
    assert late < 5 * early + 1e-3
    reopened = ObservationLog(log.path)
    assert len(reopened) == 1000
    assert reopened.verify() == log.head


def test_the_mirror_is_a_read_only_copy_of_the_log(tmp_path):
    layout = RunLayout(tmp_path)
    layout.host.mkdir()
    log = filled(layout.host, rounds=2)
    log.mirror_to(layout.mirror)
    assert layout.mirror.read_bytes() == log.path.read_bytes()
    assert stat.S_IMODE(layout.mirror.stat().st_mode) == 0o444
    assert log.check_mirror(layout.mirror)
    assert not log.restore_mirror(layout.mirror)
    if os.geteuid() != 0:
        with pytest.raises(PermissionError):
            layout.mirror.open("ab")


def _edit_same_size(mirror):
    os.chmod(mirror, 0o644)
    data = bytearray(mirror.read_bytes())
    at = data.index(b'"reward":0.2')
    data[at : at + 12] = b'"reward":0.9'
    mirror.write_bytes(bytes(data))
    os.chmod(mirror, 0o444)


def _truncate(mirror):
    os.chmod(mirror, 0o644)
    mirror.write_bytes(mirror.read_bytes().splitlines(keepends=True)[0])


def _make_writable(mirror):
    os.chmod(mirror, 0o644)


def _delete(mirror):
    mirror.unlink()


def _symlink_to_a_copy(mirror):
    copy = mirror.parent.parent / "copy.jsonl"
    copy.write_bytes(mirror.read_bytes())
    os.chmod(copy, 0o444)
    mirror.unlink()
    mirror.symlink_to(copy)


def _folder_swapped_for_a_symlink(mirror):
    elsewhere = mirror.parent.parent / "elsewhere"
    mirror.parent.rename(elsewhere)
    mirror.parent.symlink_to(elsewhere)


def _replaced_by_a_folder(mirror):
    mirror.unlink()
    mirror.mkdir()
    (mirror / "inside").write_text("x")


@pytest.mark.parametrize(
    "tamper",
    [
        _edit_same_size,
        _truncate,
        _make_writable,
        _delete,
        _symlink_to_a_copy,
        _folder_swapped_for_a_symlink,
        _replaced_by_a_folder,
    ],
)
def test_a_tampered_mirror_is_detected_and_restored(tmp_path, tamper):
    layout = RunLayout(tmp_path)
    layout.host.mkdir()
    log = filled(layout.host, rounds=3)
    log.mirror_to(layout.mirror)
    tamper(layout.mirror)
    assert not log.check_mirror(layout.mirror)
    assert log.restore_mirror(layout.mirror)
    assert log.check_mirror(layout.mirror)
    assert not layout.mirror.is_symlink()
    assert not layout.history_dir.is_symlink()
    assert layout.mirror.read_bytes() == log.path.read_bytes()
    assert log.path.read_bytes().count(b"\n") == 3


def test_a_mirror_behind_the_log_is_stale_until_mirrored_again(tmp_path):
    layout = RunLayout(tmp_path)
    layout.host.mkdir()
    log = filled(layout.host, rounds=1)
    log.mirror_to(layout.mirror)
    log.append(observation(2))
    assert not log.check_mirror(layout.mirror)
    log.mirror_to(layout.mirror)
    assert log.check_mirror(layout.mirror)


def test_an_empty_log_mirrors_as_an_empty_file(tmp_path):
    layout = RunLayout(tmp_path)
    log = ObservationLog(layout.observations)
    log.mirror_to(layout.mirror)
    assert layout.mirror.read_bytes() == b""
    assert log.check_mirror(layout.mirror)
    assert log.read() == []
    assert log.verify() == GENESIS
