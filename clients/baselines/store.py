"""A baseline's private state between rounds: one JSON file in its own folder outside the workspace,
replaced atomically, so a host crash or `arbo run --resume` finds either the state before a round's
proposals or the state with them, never half of one.

The state holds the method's own memory (its conversation, elite list, tree, population or archive),
the batch written in the last round and not yet seen trained (`pending`), what each round's selection
chose (`decisions`), and the calls and tokens each run of the proposer spent, by role (`ledger`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from arbo_mcp.shared.atomic import write_atomic
from clients.baselines.usage import Role, RoleUsage

__all__ = ["STATE_FILE", "BaselineState", "LedgerEntry", "Pending", "Proposal", "StateStore"]

STATE_FILE = "state.json"
VERSION = 1


class Proposal(BaseModel):
    """One candidate a method wrote: its file index, code and the method's notes on it."""

    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=1, description="reward<index>.py of the round.")
    code: str = Field(description="The file as written.")
    meta: dict[str, Any] = Field(
        default_factory=dict, description="Operator, parents, reply... (the method's)."
    )


class Pending(BaseModel):
    """The batch of one round, written and committed (or about to be), its results not yet read."""

    model_config = ConfigDict(extra="forbid")

    round: int = Field(ge=1)
    proposals: list[Proposal]


class LedgerEntry(BaseModel):
    """What one run of the proposer spent."""

    model_config = ConfigDict(extra="forbid")

    round: int = Field(ge=1)
    written: int = Field(0, ge=0, description="Candidates the run wrote for its round.")
    roles: dict[Role, RoleUsage] = Field(default_factory=dict)


class BaselineState(BaseModel):
    """Everything a baseline remembers between rounds."""

    model_config = ConfigDict(extra="forbid")

    version: int = VERSION
    method: str
    settings: dict[str, Any] = Field(description="The settings the state was built with.")
    memory: dict[str, Any] = Field(default_factory=dict, description="The method's own state.")
    pending: Pending | None = None
    decisions: dict[str, Any] = Field(default_factory=dict, description="Round number -> what was chosen.")
    ledger: list[LedgerEntry] = Field(default_factory=list)


class StateStore:
    """The state file of one run's baseline."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / STATE_FILE

    def load(self) -> BaselineState | None:
        if not self.path.exists():
            return None
        return BaselineState.model_validate_json(self.path.read_text())

    def save(self, state: BaselineState) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        data = json.dumps(state.model_dump(mode="json"), indent=1).encode()
        write_atomic(self.path, data, mode=0o600)
