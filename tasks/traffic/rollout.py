"""A traffic episode drawn for Rerun: the lane network, the vehicles and every signal, in 2D.

The map is SUMO's network plane in metres with y negated, so north is up in Rerun's 2D view (whose y
axis points down). Logged once per simulated second (`SAMPLE_SECONDS`), on the `rollout_step` (the
control step the second falls in) and `sim_time` timelines:

    legend             static text: what the colours mean
    network/lanes      static line strips, one per lane (internal junction lanes fainter)
    vehicles           a point per vehicle in the network, coloured by speed (red stopped .. green at
                       SPEED_SCALE and above)
    signals/<tls>      a point per controlled link at its stop line, coloured by the light it shows
    signals/<tls>/phase  the green phase index the policy chose, per control step

Imported only by the scorer when it logs a rollout (it imports Rerun).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tasks.traffic import env as doc

SAMPLE_SECONDS = 1
"""Simulated seconds between two logged frames of the vehicles and signals."""
SPEED_SCALE = 13.89
"""m/s (50 km/h) drawn as full green; slower vehicles shade through yellow to red at a standstill."""
LIGHT_COLOURS = {
    "G": (0, 200, 0, 255),
    "g": (0, 140, 0, 255),
    "y": (255, 200, 0, 255),
    "Y": (255, 200, 0, 255),
    "r": (220, 0, 0, 255),
    "s": (220, 0, 0, 255),
    "u": (255, 120, 0, 255),
    "o": (255, 200, 0, 255),
    "O": (120, 120, 255, 255),
}
"""SUMO's signal state letters (sumo.dlr.de, "Traffic Lights": G priority green, g green, y yellow, r red,
s green right-turn arrow used as stop, u red-yellow, o/O blinking or off) as RGBA."""


def _map(points: Any) -> np.ndarray:
    xy = np.asarray(points, dtype=np.float32).reshape(-1, 2)
    return xy * np.array([1.0, -1.0], dtype=np.float32)


def speed_colours(speeds: np.ndarray) -> np.ndarray:
    """RGBA per speed: red at 0, yellow at half SPEED_SCALE, green at SPEED_SCALE and above."""
    f = np.clip(np.asarray(speeds, dtype=np.float64) / SPEED_SCALE, 0.0, 1.0)
    red = np.where(f < 0.5, 1.0, 2.0 * (1.0 - f))
    green = np.where(f < 0.5, 2.0 * f, 1.0)
    rgba = np.stack([red, green, np.zeros_like(f), np.ones_like(f)], axis=-1)
    return np.round(255 * rgba).astype(np.uint8)


class TrafficRolloutLogger:
    """Buffers the episode's frames while it plays; `send` logs them as a handful of column batches."""

    def __init__(self, sample_seconds: int = SAMPLE_SECONDS):
        self.sample_seconds = sample_seconds
        self._lanes: list[np.ndarray] = []
        self._internal: list[np.ndarray] = []
        self._links: dict[str, np.ndarray] = {}
        self._drawn: dict[str, list[int]] = {}
        self._times: list[float] = []
        self._steps: list[int] = []
        self._positions: list[np.ndarray] = []
        self._speeds: list[np.ndarray] = []
        self._lights: dict[str, list[str]] = {}
        self._phases: dict[str, list[int]] = {}
        self._phase_steps: list[int] = []
        self._step = 0
        self._begin = 0.0

    def begin(self, env: Any) -> None:
        scene, frame = env.draw(self.sample_seconds)
        for lane, shape in scene.lanes.items():
            (self._internal if lane.startswith(":") else self._lanes).append(_map(shape))
        for x in env.intersections:
            links = scene.links[x.tls]
            # A signal index can control no link; it has no stop line to draw.
            self._drawn[x.tls] = [i for i, link in enumerate(links) if link]
            stops = [_map(scene.lanes[links[i][0]])[-1] for i in self._drawn[x.tls]]
            self._links[x.tls] = np.asarray(stops, dtype=np.float32).reshape(-1, 2)
            self._lights[x.tls] = []
            self._phases[x.tls] = []
        self._begin = float(env.network.begin)
        self._sample(frame)

    def _sample(self, frame: Any) -> None:
        self._positions.append(_map(frame.positions))
        self._speeds.append(np.array(frame.speeds, dtype=np.float64))
        self._times.append(float(frame.time) - self._begin)
        self._steps.append(self._step)
        for tls, states in self._lights.items():
            states.append(frame.lights[tls])

    def record(self, env: Any) -> None:
        """After reset and after each control step: the frames of the step, and the phase each signal now
        holds."""
        for frame in env.frames:
            self._sample(frame)
        for x, phase in zip(env.intersections, env.phases, strict=True):
            self._phases[x.tls].append(phase)
        self._phase_steps.append(self._step)
        self._step += 1

    def send(self, sink: Any) -> None:
        import rerun as rr

        sink.log("legend", rr.TextDocument(_LEGEND, media_type="text/markdown"), static=True)
        sink.log(
            "network/lanes",
            rr.LineStrips2D(self._lanes, colors=[(150, 150, 150, 255)], radii=0.8),
            static=True,
        )
        if self._internal:
            sink.log(
                "network/internal",
                rr.LineStrips2D(self._internal, colors=[(90, 90, 90, 255)], radii=0.5),
                static=True,
            )
        index = [
            rr.TimeColumn("rollout_step", sequence=self._steps),
            rr.TimeColumn("sim_time", duration=self._times),
        ]
        lengths = [len(p) for p in self._positions]
        positions = np.concatenate(self._positions) if sum(lengths) else np.zeros((0, 2), np.float32)
        colours = speed_colours(np.concatenate(self._speeds)) if sum(lengths) else np.zeros((0, 4), np.uint8)
        sink.send_columns(
            "vehicles",
            index,
            rr.Points2D.columns(
                positions=positions, colors=colours, radii=np.full(len(positions), 1.5)
            ).partition(lengths),
        )
        phase_index = [rr.TimeColumn("rollout_step", sequence=self._phase_steps)]
        for tls, stops in self._links.items():
            frames = self._lights[tls]
            drawn = self._drawn[tls]
            colours = [LIGHT_COLOURS.get(state[i], (255, 255, 255, 255)) for state in frames for i in drawn]
            sink.send_columns(
                f"signals/{tls}",
                index,
                rr.Points2D.columns(
                    positions=np.tile(stops, (len(frames), 1)),
                    colors=colours,
                    radii=np.full(len(colours), 2.0),
                ).partition([len(stops)] * len(frames)),
            )
            sink.send_columns(
                f"signals/{tls}/phase", phase_index, rr.Scalars.columns(scalars=self._phases[tls])
            )


_LEGEND = f"""\
SUMO's network plane, metres, north up. Lanes grey; vehicles coloured by speed (red stopped, yellow
{SPEED_SCALE / 2:.1f} m/s, green {SPEED_SCALE:.1f} m/s and faster); each signal's links at their stop lines in
the colour they show; `signals/<id>/phase` is the green phase the policy chose at each
{doc.CONTROL_STEP} s control step."""
