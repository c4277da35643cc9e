"""Where everything of a run lives (DESIGN.md "Run directory"), and the host's round.json writes.

`.arbo/round.json` lies in the workspace, which an agent with a shell controls: it is written and read
through `untrusted` (no link followed, on the way or at the file; never a FIFO; a size cap), and a
`.arbo` that is not a real folder is replaced by one when the round is published.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from arbo_mcp.workspace.errors import RoundFileError, UntrustedFileError
from arbo_mcp.workspace.records import RoundState
from arbo_mcp.workspace.untrusted import read_file, write_file

ROUND_FILE_LIMIT = 1 << 20
"""The largest round.json read back (a published round is a few kilobytes)."""


@dataclass(frozen=True)
class RunLayout:
    """The paths of one run directory, `runs/<run-id>/`. Computing a path creates nothing."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    @property
    def run_toml(self) -> Path:
        return self.root / "run.toml"

    @property
    def workspace(self) -> Path:
        return self.root / "workspace"

    @property
    def env_py(self) -> Path:
        return self.workspace / "env.py"

    @property
    def task_md(self) -> Path:
        return self.workspace / "TASK.md"

    @property
    def analysis_md(self) -> Path:
        return self.workspace / "analysis.md"

    @property
    def history_dir(self) -> Path:
        return self.workspace / ".arbo_history"

    @property
    def mirror(self) -> Path:
        """The read-only copy of the observations that the agent reads."""
        return self.history_dir / "observations.jsonl"

    @property
    def arbo_dir(self) -> Path:
        return self.workspace / ".arbo"

    @property
    def round_json(self) -> Path:
        return self.arbo_dir / "round.json"

    @property
    def task_facts(self) -> Path:
        """What the host tells the server about the task (`task_facts.TaskFacts`), written at creation."""
        return self.arbo_dir / "task.json"

    @property
    def host(self) -> Path:
        return self.root / "host"

    @property
    def task_prompt(self) -> Path:
        """The host's own copy of TASK.md, from which every round's prompt is built: the workspace's
        copy is the agent's to change (a link to the key, a FIFO) and is never read by the host."""
        return self.host / "TASK.md"

    @property
    def observations(self) -> Path:
        """The authoritative, hash-chained observation log."""
        return self.host / "observations.jsonl"

    @property
    def round_archive(self) -> Path:
        """Under `--history none`: the host's bare repository of every round's commits, which the
        workspace no longer holds (workspace/round_archive.py)."""
        return self.host / "rounds.git"

    @property
    def journal(self) -> Path:
        return self.host / "journal.jsonl"

    @property
    def key(self) -> Path:
        """The run's secret, which signs the journal and the result cache; only the host reads it."""
        return self.host / "key"

    @property
    def cache(self) -> Path:
        return self.host / "cache"

    @property
    def policies(self) -> Path:
        return self.host / "policies"

    @property
    def logs(self) -> Path:
        return self.host / "logs"

    @property
    def recording(self) -> Path:
        return self.root / "recording.rrd"

    @staticmethod
    def iteration_name(round: int) -> str:
        """`iteration_001` for round 1: the candidate folder's path relative to the workspace."""
        if round < 1:
            raise ValueError(f"rounds count from 1, not {round}")
        return f"iteration_{round:03d}"

    def iteration_dir(self, round: int) -> Path:
        return self.workspace / self.iteration_name(round)


def write_round(layout: RunLayout, round_state: RoundState) -> None:
    """Publish `round_state` as `.arbo/round.json`, atomically (temp file, fsync, rename), read-only;
    whatever stands at `.arbo` or at the file (a link, a file, a folder) is replaced, never followed."""
    data = round_state.model_dump_json(indent=2).encode() + b"\n"
    layout.workspace.mkdir(parents=True, exist_ok=True)
    write_file(layout.workspace, _ROUND_FILE, data, mode=0o444, reclaim=True)


def read_round(layout: RunLayout) -> RoundState:
    """The round the host last published; `RoundFileError` if there is none, or none to trust."""
    try:
        data = read_file(layout.workspace, _ROUND_FILE, ROUND_FILE_LIMIT)
    except FileNotFoundError:
        raise RoundFileError(
            f"{layout.round_json} does not exist: the host has not published a round yet"
        ) from None
    except UntrustedFileError as exc:
        raise RoundFileError(str(exc)) from None
    try:
        return RoundState.model_validate_json(data)
    except ValidationError as exc:
        raise RoundFileError(f"{layout.round_json} does not hold a valid round: {exc}") from None


_ROUND_FILE = ".arbo/round.json"
