"""What a task may add to the Rerun rollout the oracle logs of a scored policy (all optional).

The oracle's scorer logs one held-out episode of each candidate's best checkpoint. For a MuJoCo task it
draws the model's own bodies and geoms; a task adds its extras with `rollout_markers`, or replaces the
whole logger (a SUMO task draws lanes and vehicles in 2D) with `rollout_logger`:

    class MyTask:
        def rollout_markers(self, env) -> Sequence[Marker]: ...   # after reset and after every step
        def rollout_logger(self) -> RolloutLogger: ...            # replaces the MuJoCo logger
        def rollout_action(self, policy, obs) -> action: ...      # default: policy(obs[None])[0]
        rollout_view = "2d"                                       # default "3d": the viewer's layout

Nothing here imports Rerun; a custom logger does, since it builds Rerun archetypes itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable


@dataclass(frozen=True)
class Marker:
    """A point (a sphere of `radius`) or, with `vector`, an arrow from `position`, in world coordinates."""

    name: str
    """Entity name under the rollout; the same names should come back at every step."""
    position: Sequence[float]
    radius: float = 0.01
    vector: Sequence[float] | None = None
    """An arrow from `position` (for example the commanded velocity), or None for a point."""
    color: tuple[int, int, int, int] = (255, 200, 0, 255)


@runtime_checkable
class RecordingSink(Protocol):
    """Where a rollout logger sends its data: entity paths are relative to the rollout's own path."""

    def send_columns(self, entity: str, indexes: Sequence[Any], columns: Any) -> None:
        """`rerun.send_columns` under the rollout's path: the batched way to log many steps at once."""
        ...

    def log(self, entity: str, *archetypes: Any, static: bool = False) -> None:
        """`rerun.log` under the rollout's path, for what does not change over the episode."""
        ...


@runtime_checkable
class RolloutLogger(Protocol):
    """Logs one episode. `begin` after reset, `record` after reset and after each step, `send` at the end.

    `record` should only copy the step's state into buffers; `send` logs everything as columns over the
    `rollout_step` timeline (and may add others), so a whole episode costs a handful of calls.
    """

    def begin(self, env: Any) -> None: ...

    def record(self, env: Any) -> None: ...

    def send(self, sink: RecordingSink) -> None: ...


def view_of(task: Any) -> str:
    """The kind of view a task's rollout is drawn for: "3d" (the default, MuJoCo worlds) or "2d" (maps)."""
    view = getattr(task, "rollout_view", "3d")
    if view not in ("2d", "3d"):
        raise ValueError(f"rollout_view must be '2d' or '3d', not {view!r}")
    return view
