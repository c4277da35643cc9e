"""The messages between a traffic env and the process that runs one of its episodes, used on both sides.

    NetworkEnv / fixed_time_tripinfo --1 byte + the episode's socket (SCM_RIGHTS)--> host
    host --fork--> episode process, which then talks to the env alone on that socket:
        env --EpisodeRequest--> episode                              (once, first)
        env <--Started + obs + states-- episode                      (an episode under control)
        env --Step--> episode --Stepped + obs + states--> env        (each control step)
        env --Draw--> episode --Drawn--> env                         (a rollout logger starts drawing)
        env <--Finished-- episode                                    (a fixed-time run, at its end)
        env <--Failed-- episode or host                              (instead of any reply)

Each message is one length-prefixed frame (multiprocessing's Connection framing): 4 bytes giving the
JSON's length, the JSON, then the arrays that follow `Started` and `Stepped`: the observation
(intersections, row) float32 and the packed states (intersections, state size) float64, whose shapes both
sides know from the network. One frame per message, so a step costs one wake-up each way. The
episode process ends after the step that ends the episode, after `Finished` or `Failed`, or when the
env closes its end. Every model forbids unknown fields, so a renamed field fails at the first message.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from tasks.errors import TaskError
from tasks.traffic.networks import Network


class Message(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class EpisodeRequest(Message):
    """The episode to run: SUMO's options all follow from these fields."""

    network: Network = Field(
        description="The network, its folder resolved (the episode process makes no files)."
    )
    seed: int = Field(description="SUMO's --seed for this episode.")
    tripinfo: str = Field(description="Where SUMO writes the episode's trip records.")
    control: bool = Field(
        True,
        description="True: the env sets the signals step by step; False: the network's own fixed-time "
        "programmes run to the end, and the only reply is Finished.",
    )


Request = TypeAdapter(EpisodeRequest)


class Step(Message):
    kind: Literal["step"] = "step"
    actions: list[int] = Field(description="One green-phase index per intersection, in row order.")


class Draw(Message):
    kind: Literal["draw"] = "draw"
    every: int = Field(ge=1, description="Simulated seconds between two sampled frames from now on.")


Command = TypeAdapter(Annotated[Step | Draw, Field(discriminator="kind")])


class IntersectionFacts(Message):
    """One controlled signal as the episode found it (fixed for the network)."""

    index: int = Field(description="Its row in the observation and state.")
    tls: str = Field(description="SUMO's traffic light id.")
    lanes: list[str] = Field(description="Incoming lanes, in state order.")
    out_lanes: list[str] = Field(description="Outgoing lanes, in state order.")
    greens: list[str] = Field(description="Its green phases' signal states, in action order.")
    full_length: list[float] = Field(description="Length (m) of each incoming lane.")
    speed_limit: list[float] = Field(description="Speed limit (m/s) of each incoming lane.")


class Frame(Message):
    """The vehicles and signals at one simulated second (for a rollout drawing)."""

    time: float = Field(description="SUMO's simulation time (s).")
    positions: list[tuple[float, float]] = Field(
        description="Each vehicle's position in the network plane (m)."
    )
    speeds: list[float] = Field(description="Each vehicle's speed (m/s), in the order of `positions`.")
    lights: dict[str, str] = Field(description="Each controlled signal's state string, by tls id.")


class Scene(Message):
    """What a drawing of the network needs once: lanes and the signals' links."""

    lanes: dict[str, list[tuple[float, float]]] = Field(
        description="Every lane's shape by lane id (internal junction lanes' ids start with ':')."
    )
    links: dict[str, list[list[str]]] = Field(
        description="Per tls id, per signal index, the incoming lane of each link it controls (may be empty)."
    )


class Started(Message):
    kind: Literal["started"] = "started"
    intersections: list[IntersectionFacts]


class Stepped(Message):
    kind: Literal["stepped"] = "stepped"
    done: bool = Field(description="The episode ended: SUMO is closed and its trip records are written.")
    phases: list[int] = Field(description="The green phase each intersection now shows.")
    frames: list[Frame] = Field(description="Frames sampled during the step (empty unless drawing).")


class Drawn(Message):
    kind: Literal["drawn"] = "drawn"
    scene: Scene
    frame: Frame = Field(description="The frame of the moment drawing started.")


class Finished(Message):
    kind: Literal["finished"] = "finished"


class Failed(Message):
    kind: Literal["failed"] = "failed"
    message: str = Field(description="What went wrong, as a sentence for the caller's error.")


Reply = TypeAdapter(Annotated[Started | Stepped | Drawn | Finished | Failed, Field(discriminator="kind")])


def send(conn, message: Message, *arrays: np.ndarray) -> None:
    header = message.model_dump_json().encode()
    conn.send_bytes(b"".join([len(header).to_bytes(4, "little"), header, *(a.tobytes() for a in arrays)]))


def receive(conn, adapter: TypeAdapter) -> tuple[Message, bytes]:
    """The next message, validated by `adapter`, and the bytes of the arrays after it."""
    frame = conn.recv_bytes()
    size = int.from_bytes(frame[:4], "little")
    return adapter.validate_json(frame[4 : 4 + size]), frame[4 + size :]


def arrays(payload: bytes, *layout: tuple[type, tuple[int, ...]]) -> list[np.ndarray]:
    """Split `payload` into writable arrays of these (dtype, shape)s, which must fill it exactly."""
    counts = [math.prod(shape) for _, shape in layout]
    needed = sum(np.dtype(dtype).itemsize * count for (dtype, _), count in zip(layout, counts, strict=True))
    if len(payload) != needed:
        raise TaskError(
            f"the traffic episode process sent {len(payload)} bytes of arrays where {layout} needs {needed}"
        )
    out, offset = [], 0
    for (dtype, shape), count in zip(layout, counts, strict=True):
        array = np.frombuffer(payload, dtype=dtype, count=count, offset=offset)
        out.append(array.reshape(shape).copy())
        offset += array.nbytes
    return out
