"""The host's reads and writes of the workspace as hostile ground (arbo_mcp/workspace/untrusted.py).

Every trick an agent with a shell can leave at a path the host reads or writes is here, on real files:
links at the leaf and on the way, dangling links, hard links, FIFOs, devices, sockets, folders, files
past the limit, setuid programs. Reads that could block run in a thread with a bound, and the FIFO is
released if the bound passes, so a regression fails instead of hanging the suite.
"""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import threading
from pathlib import Path

import pytest

from arbo_mcp.workspace import (
    GitOpError,
    ObservationLog,
    RoundFileError,
    RoundState,
    RunLayout,
    UntrustedFileError,
    WorkspaceRepo,
    init_workspace,
    read_round,
    write_round,
)
from arbo_mcp.workspace.untrusted import (
    MAX_DEPTH,
    clear_setid,
    empty_folder,
    read_file,
    remove_special,
    write_file,
)

LIMIT = 1024


@pytest.fixture
def ground(tmp_path: Path) -> Path:
    """A workspace, and beside it a secret of the host's (what a link would lead to)."""
    (tmp_path / "workspace" / "notes").mkdir(parents=True)
    (tmp_path / "host").mkdir()
    (tmp_path / "host" / "key").write_text("the run's key\n")
    return tmp_path / "workspace"


def secret(ground: Path) -> Path:
    return ground.parent / "host" / "key"


def bounded(action, release=None, seconds: float = 10.0):
    """`action()`'s result (or its exception) if it ends within `seconds`; `release()` unblocks it if not."""
    outcome: dict = {}

    def run() -> None:
        try:
            outcome["value"] = action()
        except BaseException as error:  # handed back to the test
            outcome["error"] = error

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    if thread.is_alive():
        if release is not None:
            release()
        thread.join(seconds)
        pytest.fail(f"the host blocked for more than {seconds:g} s")
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


# read_file


def test_a_regular_file_of_one_link_within_the_limit_is_read(ground: Path):
    (ground / "TASK.md").write_text("the task\n")
    (ground / "notes" / "a.txt").write_bytes(b"x" * LIMIT)
    assert read_file(ground, "TASK.md", LIMIT) == b"the task\n"
    assert read_file(ground, "notes/a.txt", LIMIT) == b"x" * LIMIT
    assert read_file(ground, "./notes/a.txt", LIMIT) == b"x" * LIMIT


def test_a_missing_file_or_folder_is_file_not_found(ground: Path):
    with pytest.raises(FileNotFoundError):
        read_file(ground, "TASK.md", LIMIT)
    with pytest.raises(FileNotFoundError):
        read_file(ground, "nowhere/TASK.md", LIMIT)


def test_a_link_at_the_file_is_refused_and_not_followed(ground: Path):
    (ground / "TASK.md").symlink_to(secret(ground))
    with pytest.raises(UntrustedFileError, match=r"TASK\.md is a symbolic link: the host reads only regular"):
        read_file(ground, "TASK.md", LIMIT)


def test_a_link_to_the_hosts_environment_is_refused(ground: Path):
    (ground / "TASK.md").symlink_to("/proc/self/environ")
    with pytest.raises(UntrustedFileError, match="symbolic link"):
        read_file(ground, "TASK.md", LIMIT)


def test_a_dangling_link_is_refused_not_taken_for_a_missing_file(ground: Path):
    (ground / "TASK.md").symlink_to(ground / "gone")
    with pytest.raises(UntrustedFileError, match="symbolic link"):
        read_file(ground, "TASK.md", LIMIT)


def test_a_link_as_a_folder_on_the_way_is_refused_and_not_followed(ground: Path):
    (ground / ".arbo").symlink_to(secret(ground).parent)
    with pytest.raises(UntrustedFileError, match=r"'\.arbo' on the way is a symbolic link, not a folder"):
        read_file(ground, ".arbo/key", LIMIT)
    (ground / "deep").mkdir()
    (ground / "deep" / "link").symlink_to(secret(ground).parent)
    with pytest.raises(UntrustedFileError, match="'link' on the way is a symbolic link"):
        read_file(ground, "deep/link/key", LIMIT)


def test_a_hard_link_is_refused(ground: Path):
    os.link(secret(ground), ground / "TASK.md")
    with pytest.raises(UntrustedFileError, match=r"TASK\.md has 2 hard links"):
        read_file(ground, "TASK.md", LIMIT)


def test_a_fifo_is_refused_at_once_without_blocking(ground: Path):
    fifo = ground / "TASK.md"
    os.mkfifo(fifo)

    def release() -> None:
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))

    with pytest.raises(UntrustedFileError, match=r"TASK\.md is a FIFO"):
        bounded(lambda: read_file(ground, "TASK.md", LIMIT), release)


def test_a_device_is_refused_without_being_opened(ground: Path):
    try:
        os.mknod(ground / "zero", 0o666 | stat.S_IFCHR, os.makedev(1, 5))
    except PermissionError:
        pytest.skip("this user may not make a device node")
    with pytest.raises(UntrustedFileError, match="zero is a device"):
        bounded(lambda: read_file(ground, "zero", LIMIT))
    (ground / "null").symlink_to("/dev/zero")
    with pytest.raises(UntrustedFileError, match="symbolic link"):
        bounded(lambda: read_file(ground, "null", LIMIT))


def test_a_socket_and_a_folder_are_refused(ground: Path):
    server = socket.socket(socket.AF_UNIX)
    try:
        server.bind(str(ground / "sock"))
        with pytest.raises(UntrustedFileError, match="sock is a socket"):
            read_file(ground, "sock", LIMIT)
    finally:
        server.close()
    with pytest.raises(UntrustedFileError, match="notes is a folder"):
        read_file(ground, "notes", LIMIT)


def test_a_file_over_the_limit_is_refused_without_being_read(ground: Path):
    (ground / "big").write_bytes(b"x" * (LIMIT + 1))
    with pytest.raises(UntrustedFileError, match=rf"big is {LIMIT + 1} bytes, over the {LIMIT} bytes"):
        read_file(ground, "big", LIMIT)
    sparse = ground / "sparse"
    with open(sparse, "wb") as f:
        f.truncate(1 << 40)  # a terabyte of nothing, on disk as nothing
    with pytest.raises(UntrustedFileError, match="over the"):
        read_file(ground, "sparse", LIMIT)


@pytest.mark.parametrize("path", ["/etc/passwd", "../host/key", "notes/../../host/key", "", "."])
def test_a_path_outside_the_folder_is_a_programming_error(ground: Path, path: str):
    with pytest.raises(ValueError, match="is not a relative path inside the folder"):
        read_file(ground, path, LIMIT)


def test_a_root_that_is_a_link_is_refused(ground: Path, tmp_path: Path):
    (tmp_path / "alias").symlink_to(ground)
    with pytest.raises(UntrustedFileError, match="alias is not a real folder: the host follows no link"):
        read_file(tmp_path / "alias", "TASK.md", LIMIT)


# write_file


def test_a_write_makes_the_folders_and_the_file_with_its_mode(ground: Path):
    write_file(ground, ".arbo/round.json", b"{}\n", mode=0o444)
    made = ground / ".arbo" / "round.json"
    assert made.read_bytes() == b"{}\n"
    assert stat.S_IMODE(made.stat().st_mode) == 0o444
    write_file(ground, ".arbo/round.json", b"{ }\n", mode=0o444)  # over a read-only file of its own
    assert made.read_bytes() == b"{ }\n"
    assert sorted(p.name for p in (ground / ".arbo").iterdir()) == ["round.json"]  # no temp file left


def test_a_write_replaces_a_link_at_the_file_and_never_writes_through_it(ground: Path):
    (ground / "round.json").symlink_to(secret(ground))
    write_file(ground, "round.json", b"new\n")
    assert not (ground / "round.json").is_symlink()
    assert (ground / "round.json").read_bytes() == b"new\n"
    assert secret(ground).read_text() == "the run's key\n"


def test_a_write_replaces_a_hard_link_and_leaves_the_other_name_as_it_was(ground: Path):
    os.link(secret(ground), ground / "round.json")
    write_file(ground, "round.json", b"new\n")
    assert secret(ground).read_text() == "the run's key\n"
    assert secret(ground).stat().st_nlink == 1
    assert (ground / "round.json").stat().st_nlink == 1


def test_a_write_replaces_a_fifo_without_blocking(ground: Path):
    os.mkfifo(ground / "round.json")
    bounded(lambda: write_file(ground, "round.json", b"new\n"))
    assert (ground / "round.json").read_bytes() == b"new\n"


def test_a_link_as_a_folder_on_the_way_is_refused_unless_the_host_reclaims_the_folder(ground: Path):
    target = secret(ground).parent
    (ground / ".arbo").symlink_to(target)
    with pytest.raises(UntrustedFileError, match=r"'\.arbo' on the way is a symbolic link"):
        write_file(ground, ".arbo/round.json", b"{}\n")
    assert not (target / "round.json").exists()
    write_file(ground, ".arbo/round.json", b"{}\n", reclaim=True)
    assert (ground / ".arbo").is_dir()
    assert not (ground / ".arbo").is_symlink()
    assert (ground / ".arbo" / "round.json").read_bytes() == b"{}\n"
    assert sorted(p.name for p in target.iterdir()) == ["key"]


def test_a_dangling_link_or_a_file_in_a_folders_place_is_reclaimed(ground: Path):
    (ground / ".arbo").symlink_to("/some/dir/that/is/not/there")
    write_file(ground, ".arbo/round.json", b"{}\n", reclaim=True)
    assert (ground / ".arbo" / "round.json").read_bytes() == b"{}\n"
    (ground / ".arbo_history").write_text("a file where the folder was")
    with pytest.raises(UntrustedFileError, match="is a file, not a folder"):
        write_file(ground, ".arbo_history/observations.jsonl", b"")
    write_file(ground, ".arbo_history/observations.jsonl", b"line\n", reclaim=True)
    assert (ground / ".arbo_history" / "observations.jsonl").read_bytes() == b"line\n"


def test_a_folder_at_the_files_name_is_refused_unless_reclaimed(ground: Path):
    (ground / ".arbo" / "round.json" / "inside").mkdir(parents=True)
    with pytest.raises(UntrustedFileError, match=r"round\.json is a folder: the host writes a file there"):
        write_file(ground, ".arbo/round.json", b"{}\n")
    write_file(ground, ".arbo/round.json", b"{}\n", reclaim=True)
    assert (ground / ".arbo" / "round.json").read_bytes() == b"{}\n"


def test_a_link_inside_a_folder_at_the_files_name_is_removed_not_followed(ground: Path):
    (ground / "round.json").mkdir()
    (ground / "round.json" / "host").symlink_to(secret(ground).parent)
    write_file(ground, "round.json", b"{}\n", reclaim=True)
    assert secret(ground).read_text() == "the run's key\n"


# clear_setid


def test_setuid_and_setgid_bits_are_cleared_and_nothing_else_changes(ground: Path):
    program = ground / "py"
    program.write_bytes(b"\x7fELF")
    program.chmod(0o4755)
    group = ground / "notes" / "g"
    group.write_text("")
    group.chmod(0o2750)
    (ground / "notes").chmod(0o2755)
    plain = ground / "plain.txt"
    plain.write_text("")
    plain.chmod(0o640)
    sweep = clear_setid(ground)
    assert sorted(sweep.changed) == ["notes", "notes/g", "py"]
    assert sweep.closed == []
    assert stat.S_IMODE(program.stat().st_mode) == 0o755
    assert stat.S_IMODE(group.stat().st_mode) == 0o750
    assert stat.S_IMODE((ground / "notes").stat().st_mode) == 0o755
    assert stat.S_IMODE(plain.stat().st_mode) == 0o640
    assert clear_setid(ground).changed == []


def test_a_setuid_file_the_owner_cannot_read_and_one_in_an_unreadable_folder_are_cleared(ground: Path):
    hidden = ground / "locked"
    hidden.mkdir()
    inside = hidden / "py"
    inside.write_text("")
    inside.chmod(0o4111)
    hidden.chmod(0)
    try:
        sweep = clear_setid(ground)
        assert "locked/py" in sweep.changed
    finally:
        hidden.chmod(0o755)
    assert stat.S_IMODE(inside.stat().st_mode) == 0o111


def test_a_link_to_a_setuid_file_outside_is_not_followed(ground: Path):
    outside = ground.parent / "host" / "tool"
    outside.write_text("")
    outside.chmod(0o4755)
    (ground / "tool").symlink_to(outside)
    (ground / "dir").symlink_to(outside.parent)
    assert clear_setid(ground).changed == []
    assert stat.S_IMODE(outside.stat().st_mode) == 0o4755


def test_folders_deeper_than_the_walk_are_closed_to_other_users(ground: Path):
    deep = ground
    for _ in range(MAX_DEPTH + 2):
        deep = deep / "d"
    deep.mkdir(parents=True)
    (deep / "py").write_text("")
    (deep / "py").chmod(0o4755)
    sweep = clear_setid(ground)
    closed = ground.joinpath(*["d"] * (MAX_DEPTH + 1))
    assert sweep.closed == ["/".join(["d"] * (MAX_DEPTH + 1))]
    assert stat.S_IMODE(closed.stat().st_mode) & 0o077 == 0


# The workspace files the host keeps there: the round file (F4, F5) and the observations mirror.


def published(layout: RunLayout) -> RoundState:
    from tests.test_workspace_records import round_state

    state = RoundState.model_validate(round_state())
    write_round(layout, state)
    return state


def test_a_dot_arbo_link_is_replaced_when_the_host_publishes_the_round(tmp_path: Path):
    layout = RunLayout(tmp_path / "run")
    layout.workspace.mkdir(parents=True)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    layout.arbo_dir.symlink_to(elsewhere)
    state = published(layout)
    assert list(elsewhere.iterdir()) == []
    assert not layout.arbo_dir.is_symlink()
    assert read_round(layout) == state


def test_a_dangling_dot_arbo_link_is_replaced_not_a_traceback(tmp_path: Path):
    layout = RunLayout(tmp_path / "run")
    layout.workspace.mkdir(parents=True)
    layout.arbo_dir.symlink_to("/some/dir/that/is/not/there")
    with pytest.raises(RoundFileError, match="symbolic link"):
        read_round(layout)
    state = published(layout)
    assert read_round(layout) == state


def test_a_round_file_swapped_for_a_fifo_or_a_link_is_refused_at_once(tmp_path: Path):
    layout = RunLayout(tmp_path / "run")
    layout.workspace.mkdir(parents=True)
    published(layout)
    layout.round_json.unlink()
    os.mkfifo(layout.round_json)
    with pytest.raises(RoundFileError, match=r"round\.json is a FIFO"):
        bounded(
            lambda: read_round(layout),
            lambda: os.close(os.open(layout.round_json, os.O_WRONLY | os.O_NONBLOCK)),
        )
    layout.round_json.unlink()
    (tmp_path / "key").write_text("secret")
    layout.round_json.symlink_to(tmp_path / "key")
    with pytest.raises(RoundFileError, match="symbolic link") as refused:
        read_round(layout)
    assert "secret" not in str(refused.value)


def test_a_mirror_swapped_for_a_fifo_is_restored_without_blocking(tmp_path: Path):
    from tests.test_observation_log import observation

    layout = RunLayout(tmp_path)
    log = ObservationLog(layout.observations)
    layout.host.mkdir()
    log.append(observation(1))
    log.mirror_to(layout.mirror)
    layout.mirror.unlink()
    os.mkfifo(layout.mirror)
    assert bounded(lambda: log.restore_mirror(layout.mirror)) is True
    assert layout.mirror.read_bytes() == log.path.read_bytes()
    assert stat.S_IMODE(layout.mirror.stat().st_mode) == 0o444


def test_a_mirror_one_line_behind_is_told_apart_from_a_fifo_a_link_or_an_edit_without_blocking(
    tmp_path: Path,
):
    from arbo_mcp.host.integrity import mirror_is_stale_prefix
    from tests.test_observation_log import observation

    layout = RunLayout(tmp_path)
    layout.host.mkdir()
    log = ObservationLog(layout.observations)
    log.append(observation(1))
    log.mirror_to(layout.mirror)
    one_line = layout.mirror.read_bytes()
    log.append(observation(2))
    assert mirror_is_stale_prefix(log, layout)  # what a crash between the append and the mirror leaves

    layout.mirror.unlink()
    os.mkfifo(layout.mirror)
    assert bounded(lambda: mirror_is_stale_prefix(log, layout)) is False
    layout.mirror.unlink()
    (tmp_path / "copy").write_bytes(one_line)
    layout.mirror.symlink_to(tmp_path / "copy")
    assert mirror_is_stale_prefix(log, layout) is False
    layout.mirror.unlink()
    layout.mirror.write_bytes(b"#" + one_line[1:])
    assert mirror_is_stale_prefix(log, layout) is False


def test_remove_special_removes_links_fifos_sockets_and_devices_and_follows_none(ground: Path):
    (ground / "notes" / "keep.txt").write_text("kept")
    (ground / "notes" / "link").symlink_to(secret(ground))
    (ground / "dirlink").symlink_to(secret(ground).parent)
    os.mkfifo(ground / "notes" / "fifo")
    server = socket.socket(socket.AF_UNIX)
    server.bind(str(ground / "sock"))
    server.close()
    sweep = remove_special(ground)
    assert sorted(sweep.changed) == ["dirlink", "notes/fifo", "notes/link", "sock"]
    assert sorted(p.name for p in ground.rglob("*")) == ["keep.txt", "notes"]
    assert secret(ground).read_text() == "the run's key\n"


# empty_folder: the reset of a workspace under --history none.


def test_empty_folder_removes_everything_below_the_root_and_keeps_the_root(ground: Path):
    (ground / "notes" / "a.txt").write_text("a")
    (ground / ".hidden").write_text("b")
    (ground / "notes" / "inner").mkdir()
    (ground / "notes" / "inner" / "c.txt").write_text("c")
    before = ground.stat().st_ino
    empty_folder(ground)
    assert list(ground.iterdir()) == []
    assert ground.stat().st_ino == before  # the same folder: a sandbox's bind mount of it still holds


def test_empty_folder_removes_links_without_following_them(ground: Path):
    (ground / "to-host").symlink_to(secret(ground).parent)
    (ground / "notes" / "key").symlink_to(secret(ground))
    (ground / "dangling").symlink_to(ground / "nowhere")
    empty_folder(ground)
    assert list(ground.iterdir()) == []
    assert secret(ground).read_text() == "the run's key\n"


def test_empty_folder_empties_folders_the_agent_closed_to_its_owner(ground: Path):
    for mode, name in ((0o000, "closed"), (0o500, "read-only"), (0o100, "enter-only")):
        folder = ground / "notes" / name
        folder.mkdir()
        (folder / "inside.txt").write_text(name)
        folder.chmod(mode)
    ground.chmod(0o500)
    empty_folder(ground)
    assert list(ground.iterdir()) == []


def test_empty_folder_removes_fifos_and_sockets_without_blocking(ground: Path):
    os.mkfifo(ground / "notes" / "fifo")
    server = socket.socket(socket.AF_UNIX)
    server.bind(str(ground / "sock"))
    server.close()
    bounded(lambda: empty_folder(ground))
    assert list(ground.iterdir()) == []


def test_empty_folder_removes_a_tree_many_times_deeper_than_the_walk(ground: Path):
    deep = ground.joinpath(*["d"] * (3 * MAX_DEPTH + 7))
    deep.mkdir(parents=True)
    (deep / "bottom.txt").write_text("the bottom")
    empty_folder(ground)
    assert list(ground.iterdir()) == []


# The workspace's repository: the host's git reads it with plain opens.


@pytest.fixture
def repository(tmp_path: Path) -> tuple[RunLayout, str]:
    layout = RunLayout(tmp_path / "run")
    return layout, init_workspace(layout, "x = 1\n", "the task\n")


def git(layout: RunLayout, *args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=layout.workspace, check=True, capture_output=True, text=True
    ).stdout.strip()


def test_a_fifo_at_a_branchs_ref_no_longer_hangs_the_hosts_git(repository):
    layout, bootstrap = repository
    ref = layout.workspace / ".git" / "refs" / "heads" / "explore" / "probe"
    ref.parent.mkdir(parents=True)
    os.mkfifo(ref)

    def heads() -> dict[str, str]:
        with WorkspaceRepo(layout, bootstrap) as repo:
            return repo.branch_heads()

    assert bounded(heads, lambda: os.close(os.open(ref, os.O_WRONLY | os.O_NONBLOCK))) == {"main": bootstrap}


def test_a_fifo_in_place_of_an_object_fails_the_read_instead_of_hanging(repository):
    layout, bootstrap = repository
    blob = git(layout, "rev-parse", f"{bootstrap}:TASK.md")
    loose = layout.workspace / ".git" / "objects" / blob[:2] / blob[2:]
    loose.unlink()
    os.mkfifo(loose)

    def read() -> str:
        with WorkspaceRepo(layout, bootstrap) as repo:
            return repo.read_file_at(bootstrap, "TASK.md")

    with pytest.raises(GitOpError, match=r"TASK\.md in commit \w+ cannot be read: its object is missing"):
        bounded(read, lambda: os.close(os.open(loose, os.O_WRONLY | os.O_NONBLOCK)))
    assert not loose.exists()


@pytest.mark.parametrize("kind", ["link", "gitdir file"])
def test_a_dot_git_that_leads_to_another_repository_is_refused(repository, tmp_path: Path, kind: str):
    layout, bootstrap = repository
    other = RunLayout(tmp_path / "other")
    init_workspace(other, "y = 2\n", "another task\n")
    dot_git = layout.workspace / ".git"
    dot_git.rename(tmp_path / "moved.git")
    if kind == "link":
        dot_git.symlink_to(other.workspace / ".git")
    else:
        dot_git.write_text(f"gitdir: {other.workspace / '.git'}\n")
    with pytest.raises(
        GitOpError, match=r"\.git is not a folder \(a link, or a file naming another repository\)"
    ):
        WorkspaceRepo(layout, bootstrap)


def test_replace_refs_and_alternates_do_not_change_what_a_commit_holds(repository):
    layout, bootstrap = repository
    original = git(layout, "rev-parse", f"{bootstrap}:TASK.md")
    (layout.workspace / "forged.md").write_text("a forged task\n")
    forged = git(layout, "hash-object", "-w", "forged.md")
    git(layout, "replace", original, forged)
    assert git(layout, "cat-file", "-p", original) == "a forged task"  # git itself honours it
    alternates = layout.workspace / ".git" / "objects" / "info" / "alternates"
    alternates.parent.mkdir(exist_ok=True)
    alternates.write_text("/somewhere/else/objects\n")
    with WorkspaceRepo(layout, bootstrap) as repo:
        assert repo.read_file_at(bootstrap, "TASK.md") == "the task\n"
    assert not alternates.exists()


def test_a_setuid_file_or_folder_given_as_the_root_itself_is_cleared(ground: Path):
    login = ground / "login.json"
    login.write_text("{}")
    login.chmod(0o4755)
    assert clear_setid(login).changed == ["."]
    assert stat.S_IMODE(login.stat().st_mode) == 0o755
    ground.chmod(0o2755)
    assert "." in clear_setid(ground).changed
    link = ground.parent / "link"
    link.symlink_to(login)
    assert clear_setid(link).changed == []
