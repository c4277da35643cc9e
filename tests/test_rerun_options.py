"""`--rerun` parsing, and `serve` binding loopback unless told otherwise."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from arbo_mcp.host.recording import RunRecording
from arbo_mcp.host.rerun_options import DEFAULT_SERVE, RerunOptions
from tests.test_rerun_search import free_port


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        (None, RerunOptions()),
        ("serve", RerunOptions(serve=DEFAULT_SERVE)),
        ("serve=:9000", RerunOptions(serve=("127.0.0.1", 9000))),
        ("serve=0.0.0.0:9000", RerunOptions(serve=("0.0.0.0", 9000))),
        (
            "connect=rerun+http://10.0.0.2:9876/proxy",
            RerunOptions(connect="rerun+http://10.0.0.2:9876/proxy"),
        ),
    ],
)
def test_rerun_values_parse_to_their_sinks(value, expected):
    assert RerunOptions.parse(value) == expected


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("watch", "connect=URL, serve or serve=HOST:PORT"),
        ("connect=http://x", r"a Rerun URL like rerun\+http://"),
        ("serve=9000", "serve takes HOST:PORT"),
        ("serve=host:99999", "serve takes HOST:PORT"),
    ],
)
def test_bad_rerun_values_say_what_is_allowed(value, message):
    with pytest.raises(ValueError, match=message):
        RerunOptions.parse(value)


def test_no_rerun_turns_the_recording_off_and_excludes_rerun():
    assert RerunOptions.parse(None, disabled=True).enabled is False
    with pytest.raises(ValueError, match="exclude each other"):
        RerunOptions.parse("serve", disabled=True)


def _listeners(port: int) -> set[str]:
    """Local addresses listening on `port`, from /proc/net/tcp (state 0A is LISTEN)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:
            found.add(".".join(str(int(address[i : i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


def test_serve_binds_loopback_and_children_stream_to_it(tmp_path: Path):
    port = free_port()
    recording = RunRecording(
        tmp_path / "recording.rrd",
        tmp_path / "segments",
        "r",
        "success_rate",
        RerunOptions.parse(f"serve=:{port}"),
    )
    recording.start([])
    try:
        assert _listeners(port) == {"127.0.0.1"}
        assert recording.live_url == f"rerun+http://127.0.0.1:{port}/proxy"
        assert recording.candidate(1, "iteration_001/reward1.py").live_url == recording.live_url
    finally:
        recording.close([])
    assert (tmp_path / "recording.rrd").exists()


def _arbo_view(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    return subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "view", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )


def test_view_without_a_display_says_so_and_what_to_do_instead(tmp_path: Path):
    recording = RunRecording(tmp_path / "one.rrd", tmp_path / "segments", "r", "success_rate", RerunOptions())
    recording.close([])
    done = _arbo_view(str(tmp_path / "one.rrd"))
    assert done.returncode == 1
    assert "there is no display here" in done.stderr
    assert "--web" in done.stderr


def test_view_of_something_that_is_not_a_run_is_refused(tmp_path: Path):
    done = _arbo_view(str(tmp_path), "--runs-dir", str(tmp_path))
    assert done.returncode == 2
    assert "is not a run directory" in done.stderr
