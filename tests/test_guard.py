"""The guard on agent input, against real files and real symbolic links under tmp_path."""

from __future__ import annotations

import ast
import os
from collections.abc import Callable
from pathlib import Path

import pytest

from arbo_mcp.server import guard
from arbo_mcp.server.guard import (
    GuardError,
    candidate_filename,
    check_analysis_size,
    check_branch,
    check_code_size,
    check_cursor,
    check_limit,
    check_line_range,
    check_max_points,
    check_regex,
    check_round_id,
    explore_branch,
    make_cursor,
    resolve_read_path,
    resolve_write_path,
)

ROUND = "iteration_003"


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A run directory as DESIGN.md lays it out, plus a folder outside it with a secret in it."""
    run = tmp_path / "run"
    ws = run / "workspace"
    for name, text in {
        "env.py": "STATE = {}\n",
        "TASK.md": "# Task\n",
        "analysis.md": "belief\n",
        "iteration_001/reward1.py": "def reward(s): ...\n",
        "iteration_001/analysis.md": "round 1\n",
        ".arbo_history/observations.jsonl": "{}\n",
        ".arbo/round.json": "{}\n",
        ".git/HEAD": "ref: refs/heads/main\n",
        ".git/config": "[core]\n",
        ".gitignore": "*.pyc\n",
        "notes/résumé.md": "unicode\n",
        "../host/observations.jsonl": "{}\n",
        "../../outside/secret.txt": "secret\n",
    }.items():
        path = ws / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    (ws / ROUND).mkdir()
    return run


@pytest.fixture
def ws(run_dir: Path) -> Path:
    return run_dir / "workspace"


@pytest.fixture
def outside(run_dir: Path) -> Path:
    return run_dir.parent / "outside"


def link(at: Path, to: str | Path) -> Path:
    at.parent.mkdir(parents=True, exist_ok=True)
    at.symlink_to(to)
    return at


def refusal(call: Callable[[], object]) -> str:
    with pytest.raises(GuardError) as caught:
        call()
    return str(caught.value)


# Reading: what is allowed


@pytest.mark.parametrize(
    "path",
    [
        "TASK.md",
        "env.py",
        "analysis.md",
        "iteration_001/reward1.py",
        "iteration_001/analysis.md",
        ".arbo_history/observations.jsonl",
        ".arbo/round.json",
        ".gitignore",
        "notes/résumé.md",
    ],
)
def test_every_file_the_agent_needs_is_readable_where_it_lies(ws: Path, path: str):
    resolved = resolve_read_path(ws, path)
    assert resolved == ws.resolve() / path
    assert resolved.is_file()


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        ("./iteration_001/reward1.py", "iteration_001/reward1.py"),
        ("iteration_001//reward1.py", "iteration_001/reward1.py"),
        ("iteration_001/./reward1.py", "iteration_001/reward1.py"),
        ("././TASK.md", "TASK.md"),
        ("iteration_001/", "iteration_001"),
        (".arbo/", ".arbo"),
    ],
)
def test_harmless_spellings_of_a_path_resolve_to_the_same_place(ws: Path, path: str, expected: str):
    assert resolve_read_path(ws, path) == ws.resolve() / expected


@pytest.mark.parametrize("path", [".", "./", ".//."])
def test_a_lone_dot_names_the_workspace_root(ws: Path, path: str):
    assert resolve_read_path(ws, path) == ws.resolve()


@pytest.mark.parametrize("path", ["iteration_009/reward1.py", "missing.md", "a/b/c/d.txt", "TASK.md/x"])
def test_paths_that_do_not_exist_are_left_for_the_caller_to_report(ws: Path, path: str):
    assert resolve_read_path(ws, path) == ws.resolve() / path


@pytest.mark.parametrize(
    "path",
    [
        "...",
        "..hidden",
        "a..b",
        ".. ",
        "%2e%2e/%2e%2e/etc/passwd",
        "~/secret.txt",
        "~root",
        "x-.py",
        "a-b/c-d.md",
        "iteration_001/host",
        "notes/host/x.md",
        "x.git",
        ".gitattributes",
        ".github/workflows/ci.yml",
        "日本語/ファイル.md",
        "emoji-🙂.md",
        "with space.md",
    ],
)
def test_names_that_only_look_like_tricks_are_plain_names_inside_the_workspace(ws: Path, path: str):
    assert resolve_read_path(ws, path) == ws.resolve() / path


def test_names_and_paths_at_the_length_limits_are_allowed(ws: Path):
    longest_name = "a" * guard.MAX_NAME_BYTES
    assert resolve_read_path(ws, longest_name) == ws.resolve() / longest_name
    longest_path = "/".join(["b" * 204] * 5)
    assert len(longest_path) == guard.MAX_PATH_CHARS
    assert resolve_read_path(ws, longest_path) == ws.resolve() / longest_path


# Reading: lexical refusals


@pytest.mark.parametrize("path", ["", None, 3, b"TASK.md"])
def test_a_missing_or_non_text_path_is_refused(ws: Path, path: object):
    assert "relative to the workspace root" in refusal(lambda: resolve_read_path(ws, path))  # type: ignore[arg-type]


@pytest.mark.parametrize("path", ["/etc/passwd", "//etc/passwd", "/", "/TASK.md", "///x"])
def test_absolute_paths_are_refused(ws: Path, path: str):
    assert "relative to the workspace root" in refusal(lambda: resolve_read_path(ws, path))


def test_an_absolute_path_is_refused_even_when_it_points_into_the_workspace(ws: Path):
    assert "absolute" in refusal(lambda: resolve_read_path(ws, str(ws / "TASK.md")))


@pytest.mark.parametrize(
    "path",
    [
        "..",
        "../",
        "../host/observations.jsonl",
        "../../outside/secret.txt",
        "iteration_001/../../etc/passwd",
        "iteration_001/../TASK.md",
        "./../workspace/TASK.md",
        "a/b/../../..",
        "iteration_001/..",
        "notes/../../../../../../../../etc/shadow",
    ],
)
def test_parent_components_are_refused_even_when_they_would_stay_inside(ws: Path, path: str):
    assert "without '..'" in refusal(lambda: resolve_read_path(ws, path))


@pytest.mark.parametrize(
    "path",
    [
        "..\\host\\observations.jsonl",
        "iteration_001\\..\\..\\etc\\passwd",
        "iteration_001\\reward1.py",
        "C:\\Windows\\win.ini",
        "\\\\server\\share",
        "a/b\\..",
    ],
)
def test_backslashes_are_refused_so_windows_parent_tricks_mean_nothing(ws: Path, path: str):
    assert "'/'" in refusal(lambda: resolve_read_path(ws, path))


@pytest.mark.parametrize(
    "path",
    ["TASK.md\x00.py", "\x00", "iteration_001/\x00/x", "a\nb", "a\rb", "tab\there", "del\x7f", "\x1b[31mred"],
)
def test_nul_and_control_characters_are_refused(ws: Path, path: str):
    assert "control character" in refusal(lambda: resolve_read_path(ws, path))


def test_an_unpaired_surrogate_is_refused_as_invalid_unicode(ws: Path):
    assert "Unicode" in refusal(lambda: resolve_read_path(ws, "\ud800.md"))


@pytest.mark.parametrize(
    "path", ["-rf", "--output=/tmp/x", "iteration_001/-x.py", "./-n", "a/b/--c", "-", "notes/-"]
)
def test_components_starting_with_a_dash_are_refused_so_nothing_reads_as_an_option(ws: Path, path: str):
    assert "'-'" in refusal(lambda: resolve_read_path(ws, path))


@pytest.mark.parametrize(
    "path",
    [
        "a" * 256,
        "é" * 128,  # 128 characters, 256 bytes
        "🙂" * 64,  # 64 characters, 256 bytes
        "notes/" + "x" * 300,
        "a/" * 600,
        "/".join(["b" * 200] * 6),
        "x" * 100_000,
    ],
)
def test_over_long_names_and_paths_are_refused_before_the_filesystem_sees_them(ws: Path, path: str):
    message = refusal(lambda: resolve_read_path(ws, path))
    assert "at most" in message
    assert len(message) < 200


# Reading: private places


@pytest.mark.parametrize(
    "path",
    [
        ".git",
        ".git/",
        ".git/config",
        "./.git/HEAD",
        ".git/hooks/pre-commit",
        "iteration_001/.git/config",
        ".GIT/config",
        ".Git/HEAD",
    ],
)
def test_git_data_is_refused_at_any_depth_and_in_any_case(ws: Path, path: str):
    assert "get_lineage" in refusal(lambda: resolve_read_path(ws, path))


@pytest.mark.parametrize(
    "path", ["host", "host/", "host/observations.jsonl", "./host/journal.jsonl", "HOST/x"]
)
def test_a_top_level_host_folder_is_refused_although_the_layout_never_has_one(ws: Path, path: str):
    assert ".arbo_history/observations.jsonl" in refusal(lambda: resolve_read_path(ws, path))


def test_a_host_folder_inside_the_workspace_stays_unreachable_if_the_server_is_pointed_at_the_run(
    run_dir: Path,
):
    assert "trusted side" in refusal(lambda: resolve_read_path(run_dir, "host/observations.jsonl"))
    assert resolve_read_path(run_dir, "workspace/TASK.md") == run_dir.resolve() / "workspace/TASK.md"


# Reading: symbolic links


@pytest.mark.parametrize(
    ("name", "target", "path"),
    [
        ("leak", "../host/observations.jsonl", "leak"),
        ("abs_leak", "OUTSIDE/secret.txt", "abs_leak"),
        ("passwd", "/etc/passwd", "passwd"),
        ("dangling", "/nonexistent/anywhere", "dangling"),
        ("linked_dir", "OUTSIDE", "linked_dir/secret.txt"),
        ("linked_dir", "OUTSIDE", "linked_dir"),
        ("linked_dir", "OUTSIDE", "linked_dir/not-there.txt"),
        ("up", "..", "up/host/observations.jsonl"),
        ("root", "/", "root/etc/passwd"),
        ("iteration_001/sneaky.py", "../../host/journal.jsonl", "iteration_001/sneaky.py"),
    ],
)
def test_a_symlink_that_leads_outside_the_workspace_is_refused(
    ws: Path, outside: Path, name: str, target: str, path: str
):
    link(ws / name, target.replace("OUTSIDE", str(outside)))
    assert "leads outside" in refusal(lambda: resolve_read_path(ws, path))


def test_a_chain_of_symlinks_is_judged_by_where_it_finally_lands(ws: Path, outside: Path):
    link(ws / "hop1", "hop2")
    link(ws / "hop2", outside / "secret.txt")
    assert "leads outside" in refusal(lambda: resolve_read_path(ws, "hop1"))


@pytest.mark.parametrize(
    ("name", "target", "path", "lands"),
    [
        ("alias.md", "TASK.md", "alias.md", "TASK.md"),
        ("abs_alias.md", "WS/TASK.md", "abs_alias.md", "TASK.md"),
        ("latest", "iteration_001", "latest/reward1.py", "iteration_001/reward1.py"),
        ("notes/obs", "../.arbo_history/observations.jsonl", "notes/obs", ".arbo_history/observations.jsonl"),
        ("up", "..", "up/workspace/env.py", "env.py"),
    ],
)
def test_a_symlink_that_lands_inside_the_workspace_is_followed_to_its_real_file(
    ws: Path, name: str, target: str, path: str, lands: str
):
    link(ws / name, target.replace("WS", str(ws)))
    assert resolve_read_path(ws, path) == ws.resolve() / lands


@pytest.mark.parametrize(
    ("name", "target", "path"),
    [
        ("gitlink", ".git/config", "gitlink"),
        ("gitdir", ".git", "gitdir/HEAD"),
        ("notes/g", "../.git", "notes/g"),
    ],
)
def test_a_symlink_into_git_data_is_refused_though_it_stays_inside(
    ws: Path, name: str, target: str, path: str
):
    link(ws / name, target)
    assert "get_lineage" in refusal(lambda: resolve_read_path(ws, path))


@pytest.mark.parametrize("path", ["loop_a", "loop_b", "loop_a/x", "me"])
def test_symlink_loops_are_refused(ws: Path, path: str):
    link(ws / "loop_a", "loop_b")
    link(ws / "loop_b", "loop_a")
    link(ws / "me", "me")
    assert "loop" in refusal(lambda: resolve_read_path(ws, path))


def test_a_workspace_reached_through_a_symlink_serves_its_real_files(ws: Path, tmp_path: Path):
    via = link(tmp_path / "via", ws)
    assert resolve_read_path(via, "TASK.md") == ws.resolve() / "TASK.md"
    link(ws / "leak", "../host/observations.jsonl")
    assert "leads outside" in refusal(lambda: resolve_read_path(via, "leak"))


# Writing: what is allowed


@pytest.mark.parametrize(
    ("path", "expected"),
    [
        ("iteration_003/reward1.py", "iteration_003/reward1.py"),
        ("iteration_003/reward8.py", "iteration_003/reward8.py"),
        ("iteration_003/reward16.py", "iteration_003/reward16.py"),
        ("iteration_003/analysis.md", "iteration_003/analysis.md"),
        ("iteration_003/Notes_2.v1-final.txt", "iteration_003/Notes_2.v1-final.txt"),
        ("analysis.md", "analysis.md"),
        ("./analysis.md", "analysis.md"),
        ("./iteration_003/reward2.py", "iteration_003/reward2.py"),
        ("iteration_003//reward3.py", "iteration_003/reward3.py"),
        ("iteration_003/./reward4.py", "iteration_003/reward4.py"),
    ],
)
def test_this_rounds_candidate_files_and_the_analysis_are_writable(ws: Path, path: str, expected: str):
    assert resolve_write_path(ws, ROUND, path) == ws.resolve() / expected


@pytest.mark.parametrize("candidate_dir", ["iteration_003", "iteration_003/", "./iteration_003"])
def test_the_candidate_folder_may_be_spelled_with_a_slash_or_a_dot(ws: Path, candidate_dir: str):
    assert (
        resolve_write_path(ws, candidate_dir, "iteration_003/reward1.py")
        == ws.resolve() / ROUND / "reward1.py"
    )


def test_a_candidate_may_be_written_before_its_folder_exists(ws: Path):
    assert resolve_write_path(ws, "iteration_004", "iteration_004/reward1.py") == (
        ws.resolve() / "iteration_004/reward1.py"
    )


def test_an_existing_regular_file_may_be_overwritten(ws: Path):
    (ws / ROUND / "reward1.py").write_text("old\n")
    assert resolve_write_path(ws, ROUND, "iteration_003/reward1.py") == ws.resolve() / ROUND / "reward1.py"
    assert resolve_write_path(ws, ROUND, "analysis.md") == ws.resolve() / "analysis.md"


def test_writes_work_in_a_workspace_reached_through_a_symlink(ws: Path, tmp_path: Path):
    via = link(tmp_path / "via", ws)
    assert resolve_write_path(via, ROUND, "analysis.md") == ws.resolve() / "analysis.md"


# Writing: refusals


@pytest.mark.parametrize(
    "path",
    [
        "TASK.md",
        "env.py",
        "reward1.py",
        "iteration_001/reward1.py",
        "iteration_002/reward1.py",
        "iteration_0031/reward1.py",
        "iteration_00/reward1.py",
        "Iteration_003/reward1.py",
        "iteration_003",
        "iteration_003/",
        "iteration_003/sub/reward1.py",
        "iteration_003/reward1.py/x",
        ".arbo/round.json",
        ".arbo_history/observations.jsonl",
        ".git/config",
        ".git/hooks/post-commit",
        "host/observations.jsonl",
        "notes/analysis.md",
        "Analysis.md",
        "analysis.MD",
        "analysis.md/x",
        "iteration_003/.gitattributes",
        "iteration_003/.hidden.py",
        "iteration_003/_private.py",
        "iteration_003/réward.py",
        "iteration_003/rew ard.py",
        "iteration_003/reward1.py ",
        "iteration_003/a:b.py",
        "iteration_003/" + "a" * 101,
        ".",
    ],
)
def test_writes_anywhere_else_are_refused_with_a_message_naming_the_allowed_targets(ws: Path, path: str):
    message = refusal(lambda: resolve_write_path(ws, ROUND, path))
    assert "'iteration_003/'" in message
    assert "'analysis.md'" in message


@pytest.mark.parametrize(
    "path",
    [
        "",
        "../analysis.md",
        "iteration_003/../analysis.md",
        "iteration_003/../../host/observations.jsonl",
        "/analysis.md",
        str(Path("/work") / "analysis.md"),
        "iteration_003\\reward1.py",
        "iteration_003\\..\\..\\host\\x",
        "iteration_003/-x.py",
        "-analysis.md",
        "iteration_003/reward1.py\x00",
        "analysis.md\n",
        "iteration_003/" + "a" * 300,
    ],
)
def test_lexical_tricks_in_a_write_path_are_refused_and_still_name_the_allowed_targets(ws: Path, path: str):
    message = refusal(lambda: resolve_write_path(ws, ROUND, path))
    assert "'iteration_003/'" in message
    assert "'analysis.md'" in message


@pytest.mark.parametrize("target", ["OUTSIDE", "iteration_001", "../host"])
def test_writing_through_a_symlinked_candidate_folder_is_refused_wherever_it_points(
    ws: Path, outside: Path, target: str
):
    (ws / ROUND).rmdir()
    link(ws / ROUND, target.replace("OUTSIDE", str(outside)))
    message = refusal(lambda: resolve_write_path(ws, ROUND, "iteration_003/reward1.py"))
    assert "symbolic link such as 'iteration_003'" in message


@pytest.mark.parametrize(
    ("path", "target"),
    [
        ("iteration_003/reward1.py", "OUTSIDE/secret.txt"),
        ("iteration_003/reward2.py", "../TASK.md"),
        ("iteration_003/reward3.py", "/nonexistent/x"),
        ("iteration_003/reward4.py", "../.arbo_history/observations.jsonl"),
        ("iteration_003/reward5.py", "reward5.py"),
        ("analysis.md", "OUTSIDE/secret.txt"),
        ("analysis.md", "TASK.md"),
        ("analysis.md", "../host/observations.jsonl"),
    ],
)
def test_writing_to_a_file_that_is_a_symlink_is_refused_wherever_it_points(
    ws: Path, outside: Path, path: str, target: str
):
    (ws / path).unlink(missing_ok=True)
    link(ws / path, target.replace("OUTSIDE", str(outside)))
    assert "never through a symbolic link" in refusal(lambda: resolve_write_path(ws, ROUND, path))
    assert (outside / "secret.txt").read_text() == "secret\n"


@pytest.mark.parametrize("path", ["iteration_003/reward1.py", "analysis.md"])
def test_writing_to_a_file_hard_linked_elsewhere_is_refused(ws: Path, run_dir: Path, path: str):
    (ws / path).unlink(missing_ok=True)
    os.link(run_dir / "host/observations.jsonl", ws / path)
    assert "another hard link" in refusal(lambda: resolve_write_path(ws, ROUND, path))


@pytest.mark.parametrize("path", ["iteration_003/reward1.py", "analysis.md"])
def test_writing_over_a_folder_is_refused(ws: Path, path: str):
    (ws / path).unlink(missing_ok=True)
    (ws / path).mkdir()
    assert "regular files" in refusal(lambda: resolve_write_path(ws, ROUND, path))


def test_writing_into_a_candidate_folder_that_is_a_file_is_refused(ws: Path):
    (ws / ROUND).rmdir()
    (ws / ROUND).write_text("not a folder\n")
    assert "not a folder" in refusal(lambda: resolve_write_path(ws, ROUND, "iteration_003/reward1.py"))


@pytest.mark.parametrize(
    "candidate_dir", ["", "a/b", "..", "../iteration_003", "-x", ".git", "/abs", "host", ".arbo", None]
)
def test_a_malformed_candidate_folder_from_the_host_is_refused(ws: Path, candidate_dir: str):
    assert "one plain folder name" in refusal(lambda: resolve_write_path(ws, candidate_dir, "analysis.md"))


# Candidate file names


@pytest.mark.parametrize(
    ("index", "n_max", "name"),
    [(1, 1, "reward1.py"), (3, 8, "reward3.py"), (8, 8, "reward8.py"), (16, 16, "reward16.py")],
)
def test_candidate_filenames_run_from_one_to_n_max(index: int, n_max: int, name: str):
    assert candidate_filename(index, n_max) == name


@pytest.mark.parametrize("index", [0, -1, 9, 100, True, 1.0, "1", None])
def test_candidate_indices_outside_one_to_n_max_are_refused(index: object):
    assert "from 1 to N_max=8" in refusal(lambda: candidate_filename(index, 8))  # type: ignore[arg-type]


# Sizes


@pytest.mark.parametrize(
    "text",
    [
        "def reward(state):\n    return 0.0\n",
        b"def reward(state):\n    return 0.0\n",
        "# é 🙂 日本\nx = 1\n",
        "a" * guard.CODE_LIMIT_BYTES,
        "é" * (guard.CODE_LIMIT_BYTES // 2),
    ],
)
def test_code_within_the_limit_is_returned_as_text(text: str | bytes):
    assert check_code_size(text) == (text.decode() if isinstance(text, bytes) else text)


@pytest.mark.parametrize(
    "text",
    [
        "a" * (guard.CODE_LIMIT_BYTES + 1),
        "é" * (guard.CODE_LIMIT_BYTES // 2 + 1),  # fewer characters than the limit, more bytes
        "🙂" * (guard.CODE_LIMIT_BYTES // 4 + 1),
        b"a" * (guard.CODE_LIMIT_BYTES + 1),
    ],
)
def test_code_over_the_limit_is_refused_by_its_utf8_size(text: str | bytes):
    assert "at most 65,536 bytes" in refusal(lambda: check_code_size(text))


def test_the_code_limit_can_be_set_by_the_caller():
    assert check_code_size("x = 1\n", limit_bytes=6) == "x = 1\n"
    assert "at most 5 bytes" in refusal(lambda: check_code_size("x = 1\n", limit_bytes=5))


@pytest.mark.parametrize("text", ["", "   ", "\n\n\t\n", b""])
def test_blank_code_is_refused_before_it_costs_a_sample(text: str | bytes):
    assert "blank" in refusal(lambda: check_code_size(text))


@pytest.mark.parametrize(
    "text",
    ["## Hypotheses\n- r1: distance\n", "", "ü" * (guard.ANALYSIS_LIMIT_BYTES // 2), b"# plain\n"],
)
def test_an_analysis_within_the_limit_is_returned_as_text(text: str | bytes):
    assert check_analysis_size(text) == (text.decode() if isinstance(text, bytes) else text)


def test_an_analysis_over_32_kib_is_refused():
    assert "at most 32,768 bytes" in refusal(lambda: check_analysis_size("a" * (32 * 1024 + 1)))


@pytest.mark.parametrize("check", [check_code_size, check_analysis_size])
@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("x = 1\x00", "NUL"),
        (b"x = 1\x00", "NUL"),
        (b"\xff\xfe x", "not valid UTF-8"),
        (b"caf\xe9", "not valid UTF-8"),
        ("x = '\udcff'", "unpaired surrogate"),
        (12, "UTF-8 text"),
    ],
)
def test_nul_bytes_and_text_that_is_not_utf8_are_refused(
    check: Callable[[object], str], text: object, reason: str
):
    assert reason in refusal(lambda: check(text))


# Branches


@pytest.mark.parametrize(
    ("name", "branch"),
    [
        ("sparse", "explore/sparse"),
        ("explore/sparse", "explore/sparse"),
        ("sparse-distance_2", "explore/sparse-distance_2"),
        ("a", "explore/a"),
        ("0", "explore/0"),
        ("9lives", "explore/9lives"),
        ("trailing-", "explore/trailing-"),
        ("a" * 40, "explore/" + "a" * 40),
        ("explore", "explore/explore"),
        ("explore/explore", "explore/explore"),
        ("mainline", "explore/mainline"),
    ],
)
def test_explore_branch_accepts_a_bare_name_or_the_full_branch(name: str, branch: str):
    assert explore_branch(name) == branch


@pytest.mark.parametrize(
    "name",
    [
        "",
        "explore/",
        "main",
        "explore/main",
        "master",
        "head",
        "explore/head",
        "HEAD",
        "Main",
        "-x",
        "explore/-x",
        "_x",
        "a..b",
        "..",
        "explore/..",
        "a.lock",
        "x.lock",
        "x@{1}",
        "@",
        "a@{-1}",
        "a/b",
        "explore/a/b",
        "explore//a",
        "explore/explore/x",
        "refs/heads/main",
        "refs/heads/explore/x",
        "origin/main",
        "EXPLORE/x",
        "Explore/x",
        "explore\\x",
        "a b",
        " a",
        "a\n",
        "a\x00",
        "a\t",
        "a" * 41,
        "Sparse",
        "spärse",
        "\uff41",  # fullwidth a
        "\u0661",  # Arabic-Indic digit one
        "a~1",
        "a^",
        "a:b",
        "a?",
        "a*",
        "a[",
        "a\\b",
        "a.b",
        None,
        7,
    ],
)
def test_explore_branch_refuses_names_git_or_the_protocol_could_misread(name: str):
    assert "Explore branches are 'explore/<name>'" in refusal(lambda: explore_branch(name))


@pytest.mark.parametrize("name", ["main", "master", "head", "explore/main"])
def test_reserved_probe_names_point_the_agent_to_main(name: str):
    assert "switch to the incumbent line as 'main'" in refusal(lambda: explore_branch(name))


@pytest.mark.parametrize(
    ("name", "branch"),
    [("main", "main"), ("explore/x", "explore/x"), ("x", "explore/x"), ("explore/a-1", "explore/a-1")],
)
def test_check_branch_accepts_main_and_explore_branches(name: str, branch: str):
    assert check_branch(name) == branch


@pytest.mark.parametrize(
    "name",
    [
        "master",
        "HEAD",
        "main ",
        " main",
        "Main",
        "refs/heads/main",
        "explore/",
        "origin/main",
        "main/x",
        "-main",
        "explore/Main",
        "feature/x",
        "",
        "main\n",
        "explore/main",
        None,
    ],
)
def test_check_branch_refuses_every_other_name(name: str):
    assert "Branches are 'main' or 'explore/<name>'" in refusal(lambda: check_branch(name))


# Ids, counts, cursors and ranges


@pytest.mark.parametrize(("value", "latest"), [(1, 1), (3, 5), (5, 5), (999, 1000)])
def test_round_ids_from_one_to_the_latest_are_accepted(value: int, latest: int):
    assert check_round_id(value, latest) == value


@pytest.mark.parametrize("value", [0, -1, 6, 10**9, True, 2.0, "3", None])
def test_round_ids_outside_one_to_the_latest_are_refused(value: object):
    assert "from 1 to 5" in refusal(lambda: check_round_id(value, 5))  # type: ignore[arg-type]


def test_no_round_id_is_valid_before_the_first_round_is_recorded():
    assert "No round has been recorded yet" in refusal(lambda: check_round_id(1, 0))


@pytest.mark.parametrize("limit", [1, 50, 500])
def test_limits_from_one_to_the_maximum_are_accepted(limit: int):
    assert check_limit(limit, 500) == limit


@pytest.mark.parametrize("limit", [0, -5, 501, False, 10.0, "10", None])
def test_limits_outside_one_to_the_maximum_are_refused(limit: object):
    assert "from 1 to 500" in refusal(lambda: check_limit(limit, 500))  # type: ignore[arg-type]


@pytest.mark.parametrize(("cursor", "offset"), [(None, 0), ("0", 0), ("25", 25), ("9" * 18, 10**18 - 1)])
def test_cursors_decode_to_their_offsets(cursor: str | None, offset: int):
    assert check_cursor(cursor) == offset


@pytest.mark.parametrize("offset", [0, 1, 20, 12345, 10**17])
def test_a_cursor_made_by_the_server_decodes_to_the_same_offset(offset: int):
    assert check_cursor(make_cursor(offset)) == offset


@pytest.mark.parametrize(
    "cursor",
    [
        "",
        " ",
        "-1",
        "+1",
        " 1",
        "1 ",
        "01",
        "00",
        "1.5",
        "0x10",
        "1e3",
        "1_000",
        "abc",
        "\u0663",  # Arabic-Indic digit three
        "\uff11",  # fullwidth one
        "9" * 19,
        "1\n",
        "\x00",
        "null",
        5,
        0,
        b"1",
    ],
)
def test_anything_but_a_server_made_cursor_is_refused(cursor: object):
    assert "next_cursor" in refusal(lambda: check_cursor(cursor))  # type: ignore[arg-type]


@pytest.mark.parametrize("offset", [-1, True, 1.0, "3"])
def test_the_server_cannot_make_a_cursor_for_a_bad_offset(offset: object):
    with pytest.raises(ValueError, match="non-negative integer"):
        make_cursor(offset)  # type: ignore[arg-type]


@pytest.mark.parametrize("n", [2, 3, 100, 10_000])
def test_max_points_from_two_to_ten_thousand_are_accepted(n: int):
    assert check_max_points(n) == n


@pytest.mark.parametrize("n", [0, 1, -2, 10_001, 10**9, True, 2.0, "100", None])
def test_max_points_outside_two_to_ten_thousand_are_refused(n: object):
    assert "from 2 to 10,000" in refusal(lambda: check_max_points(n))  # type: ignore[arg-type]


@pytest.mark.parametrize(("start", "end"), [(1, None), (1, 1), (5, 10), (10, 10), (3, None), (1, 10**9)])
def test_one_based_inclusive_line_ranges_are_accepted(start: int, end: int | None):
    assert check_line_range(start, end) == (start, end)


def test_a_line_range_defaults_to_the_whole_file():
    assert check_line_range() == (1, None)


@pytest.mark.parametrize(
    ("start", "end"),
    [(0, None), (-1, 5), (0, 0), (5, 4), (2, 1), (True, None), (1, True), (1.0, 2), (1, "3"), (None, 3)],
)
def test_line_ranges_that_start_before_one_or_end_before_they_start_are_refused(start: object, end: object):
    assert "1-based and inclusive" in refusal(lambda: check_line_range(start, end))  # type: ignore[arg-type]


# Regular expressions


@pytest.mark.parametrize(
    "pattern",
    [
        "def reward",
        r"rew_\w+",
        r"^\s*return\b",
        "(foo|bar)+",
        "(?:ab)+",
        "a+b+c*",
        ".*error.*",
        r"[(+]+",
        r"\(a+\)+",
        r"[a+]+",
        "(a+)?",
        "(a+)??",
        "(a+){1}",
        "(a+){0,1}",
        "(ab){3}",
        "(a|b){2,}",
        "(?i)reward",
        "(?P<name>x)y",
        "(?=a)b",
        "(?<=a)b",
        "(?!x)y",
        "(?>ab)+",
        "a{2,5}",
        "x{}",
        "[]a]+",
        "[^]a]+",
        "[^[]+",
        "[a-]",
        r"[\]\[]+",
        r"\0",
        "(?#just a comment)x",
        "a" * guard.MAX_REGEX_CHARS,
    ],
)
def test_ordinary_search_patterns_compile(pattern: str):
    assert check_regex(pattern).pattern == pattern


@pytest.mark.parametrize(
    "pattern",
    [
        "(a+)+",
        "(a*)*",
        "(a+)*",
        "(a*)+",
        "(?:a+)+",
        "((a+)b)+",
        "((a)+)+",
        "(a?)+",
        r"(\w+\s?){2,}",
        "(a+){2}",
        "(a+){,}",
        "(a+){2,9}",
        "(a+)++",
        "(a+)*?",
        "(a|aa+)*",
        "(.*a){10}",
        "(?P<x>a+)+",
        "(?i:a+)+",
        "(a+)(?#comment)+",
        r"^(\d+)+$",
        "(x(y(z+)))*",
        r"\d{1,3}(?:\.\d{1,3}){3}",  # harmless, but the heuristic is coarse by design
    ],
)
def test_a_repeated_group_that_holds_a_quantifier_is_refused_as_catastrophic(pattern: str):
    assert "(a+)+" in refusal(lambda: check_regex(pattern))


@pytest.mark.parametrize("pattern", [r"(a)\1", r"(a)(b)\2", "(?P<x>a)(?P=x)", "(a)?(?(1)b|c)"])
def test_backreferences_and_conditional_groups_are_refused(pattern: str):
    assert "backreferences" in refusal(lambda: check_regex(pattern))


@pytest.mark.parametrize("pattern", ["(?x)a", "(?x: a )", "(?ix)a", "(?-x:a)", "(?sx)a # (\n"])
def test_verbose_mode_is_refused_because_the_heuristic_reads_patterns_literally(pattern: str):
    assert "verbose mode" in refusal(lambda: check_regex(pattern))


@pytest.mark.parametrize("pattern", ["[[a]", "[a--b]", "[a&&b]", "[a||b]", "[a~~b]", "[]--]"])
def test_set_syntax_that_python_warns_about_is_refused(pattern: str):
    assert "character class" in refusal(lambda: check_regex(pattern))


@pytest.mark.parametrize(
    "pattern", ["(", "a)", "*a", "[a", "a{99999999999999999999}", "(?<=a+)b", r"\q", "(?P<1>x)", "a**"]
)
def test_patterns_that_do_not_compile_are_refused(pattern: str):
    assert "valid Python regular expressions" in refusal(lambda: check_regex(pattern))


@pytest.mark.parametrize("pattern", ["", "a" * (guard.MAX_REGEX_CHARS + 1), "x" * 100_000, None, b"a"])
def test_empty_over_long_or_non_text_patterns_are_refused(pattern: object):
    assert "1 to 200 characters" in refusal(lambda: check_regex(pattern))  # type: ignore[arg-type]


def test_check_regex_returns_a_compiled_pattern_that_can_ignore_case():
    assert check_regex("reward").search("REWARD") is None
    assert check_regex("reward", ignore_case=True).search("REWARD") is not None


# The errors themselves


REFUSALS: list[Callable[[Path], object]] = [
    lambda ws: resolve_read_path(ws, ""),
    lambda ws: resolve_read_path(ws, "/etc/passwd"),
    lambda ws: resolve_read_path(ws, "../x"),
    lambda ws: resolve_read_path(ws, "a\\b"),
    lambda ws: resolve_read_path(ws, "a\x00"),
    lambda ws: resolve_read_path(ws, "\ud800"),
    lambda ws: resolve_read_path(ws, "-x"),
    lambda ws: resolve_read_path(ws, "x" * 5000),
    lambda ws: resolve_read_path(ws, "y" * 300),
    lambda ws: resolve_read_path(ws, ".git/config"),
    lambda ws: resolve_read_path(ws, "host/x"),
    lambda ws: resolve_write_path(ws, ROUND, "TASK.md"),
    lambda ws: resolve_write_path(ws, ROUND, "../x"),
    lambda ws: resolve_write_path(ws, "a/b", "analysis.md"),
    lambda ws: candidate_filename(0, 4),
    lambda ws: check_code_size(""),
    lambda ws: check_code_size("a" * 70_000),
    lambda ws: check_code_size(b"\xff"),
    lambda ws: check_analysis_size("\x00"),
    lambda ws: explore_branch("Bad Name"),
    lambda ws: explore_branch("main"),
    lambda ws: check_branch("master"),
    lambda ws: check_round_id(0, 3),
    lambda ws: check_round_id(1, 0),
    lambda ws: check_limit(0, 10),
    lambda ws: check_cursor("x"),
    lambda ws: check_max_points(1),
    lambda ws: check_line_range(0, None),
    lambda ws: check_regex(""),
    lambda ws: check_regex("(a+)+"),
    lambda ws: check_regex("("),
    lambda ws: check_regex("[[x]"),
]


@pytest.mark.parametrize("call", REFUSALS)
def test_every_refusal_is_a_value_error_carrying_a_short_sentence_for_the_agent(ws: Path, call):
    with pytest.raises(ValueError, match=r"(?s).") as caught:
        call(ws)
    assert isinstance(caught.value, GuardError)
    message = str(caught.value)
    assert message[0].isupper() or message[0] == "'"
    assert message.endswith(".")
    assert "\n" not in message
    assert len(message) < 400


def test_a_huge_input_is_echoed_only_in_part():
    message = refusal(lambda: explore_branch("x" * 10_000))
    assert "x" * 61 not in message
    assert "..." in message


def test_the_guard_imports_nothing_but_the_standard_library():
    tree = ast.parse(Path(guard.__file__).read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module}
    assert imported <= {"__future__", "collections.abc", "os", "re", "pathlib"}


def test_every_public_name_is_listed_in_all():
    public = {name for name in vars(guard) if not name.startswith("_") and callable(getattr(guard, name))}
    public -= {"Mapping", "Path", "annotations"}
    assert public <= set(guard.__all__)


@pytest.mark.parametrize(
    "name", ["HEAD", "main", "explore/probe", "abcd", "0123456789abcdef0123456789abcdef01234567"]
)
@pytest.mark.parametrize("any_branch", [False, True])
def test_check_revision_accepts_head_branches_and_commit_hashes(name, any_branch):
    assert guard.check_revision(name, any_branch=any_branch) in (name, f"explore/{name}")


@pytest.mark.parametrize(
    "name", ["-p", "HEAD~1", "HEAD^", "head", "@", "main..explore/x", "A1B2C3D4", "x" * 41, ""]
)
def test_check_revision_refuses_options_ranges_and_other_refs(name):
    message = refusal(lambda: guard.check_revision(name))
    assert "commit hash" in message


# Listing: list_files reaches folders of the workspace's own, never through a link


@pytest.mark.parametrize(
    ("path", "expected"), [(".", ""), ("iteration_001", "iteration_001"), ("env.py", "env.py")]
)
def test_list_files_lists_a_folder_or_a_file_of_the_workspace(ws: Path, path: str, expected: str):
    assert guard.resolve_list_root(ws, path) == ws.resolve() / expected


@pytest.mark.parametrize(
    ("path", "words"),
    [
        (".git", "Git's own data"),
        ("iteration_001/.GIT", "Git's own data"),
        ("host", "trusted side"),
        ("../host", "without '..'"),
        ("/etc", "not the absolute"),
        ("missing", "does not"),
    ],
)
def test_list_files_refuses_what_read_file_refuses_and_what_is_not_there(ws: Path, path: str, words: str):
    assert words in refusal(lambda: guard.resolve_list_root(ws, path))


def test_list_files_never_lists_through_a_link_even_one_that_stays_inside(ws: Path, outside: Path):
    link(ws / "inside", "iteration_001")
    link(ws / "out", outside)
    link(ws / "nested" / "hop", "../iteration_001")
    for path in ("inside", "nested/hop", "inside/reward1.py"):
        assert "never through a symbolic link" in refusal(lambda p=path: guard.resolve_list_root(ws, p)), path
    assert "leads outside" in refusal(lambda: guard.resolve_list_root(ws, "out"))


def test_list_files_refuses_a_withheld_folder_with_its_own_sentence(ws: Path):
    hidden = {".arbo_history": "only through retrieve_history"}
    assert refusal(lambda: guard.resolve_list_root(ws, ".arbo_history", hidden)) == hidden[".arbo_history"]


@pytest.mark.parametrize("pattern", [None, "*.py", "iteration_*/reward[12].py", "?nv.py", "a" * 200])
def test_a_glob_of_printable_characters_is_accepted(pattern):
    assert guard.check_glob(pattern) == pattern


@pytest.mark.parametrize("pattern", ["", "a" * 201, "*\n*", "x\x00", 7])
def test_an_empty_long_or_unprintable_glob_is_refused_with_an_example(pattern):
    assert "such as '*.py'" in refusal(lambda: guard.check_glob(pattern))
