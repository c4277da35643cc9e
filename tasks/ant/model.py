"""The Ant's MuJoCo model: gymnasium's ant.xml with its eight torque motors made position servos, and for
`ant_rough` its floor plane made the heightfield of tasks/ant/terrain.py.

MuJoCo needs the model as a file for gymnasium's MujocoEnv, so the edited XML is written once per
process into the temp directory, under a name that carries the hash of its content.
"""

from __future__ import annotations

import functools
import hashlib
import re
import tempfile
from pathlib import Path

import numpy as np

from arbo_mcp.shared.atomic import write_atomic
from tasks.ant import terrain

_MOTOR = re.compile(r'<motor ctrllimited="true" ctrlrange="-1.0 1.0" joint="(\w+)" gear="150"/>')


def _servos(xml: str, kp: float, kv: float, torque_limit: float) -> str:
    """Each motor replaced by a position servo on the same joint: torque = kp (target - angle) - kv
    (angular velocity), clipped to +-torque_limit, with the target range the joint's own range."""
    servo = (
        f'<position joint="\\1" kp="{kp}" kv="{kv}" inheritrange="1" forcelimited="true" '
        f'forcerange="-{torque_limit} {torque_limit}"/>'
    )
    edited, count = _MOTOR.subn(servo, xml)
    if count != 8:
        raise RuntimeError(f"ant.xml has {count} motors in the expected form, not 8: the edit needs updating")
    return edited


def _heightfield(xml: str) -> str:
    floor = next(line for line in xml.splitlines() if 'name="floor"' in line)
    heights = terrain.terrain_heights()
    # MuJoCo reads the XML's elevation rows from +y down to -y; heights[0] is the row at y = -half size.
    elevation = " ".join(f"{h / terrain.TERRAIN_MAX_HEIGHT:.3g}" for h in np.flipud(heights).ravel())
    hfield = (
        f'<hfield name="terrain" nrow="{terrain.TERRAIN_CELLS}" ncol="{terrain.TERRAIN_CELLS}" '
        f'size="{terrain.TERRAIN_HALF_SIZE} {terrain.TERRAIN_HALF_SIZE} {terrain.TERRAIN_MAX_HEIGHT} 0.1" '
        f'elevation="{elevation}"/>'
    )
    ground = (
        '<geom conaffinity="1" condim="3" material="MatPlane" name="floor" pos="0 0 0" '
        'rgba="0.8 0.9 0.8 1" type="hfield" hfield="terrain"/>'
    )
    if xml.count("</asset>") != 1:
        raise RuntimeError("ant.xml no longer has the layout the rough terrain edit expects")
    return xml.replace("</asset>", f"  {hfield}\n  </asset>").replace(floor.strip(), ground)


@functools.cache
def model_xml(ground: str, kp: float, kv: float, torque_limit: float) -> str:
    """The edited model's XML, built once per process: the rough ground's 241 x 241 elevation text
    takes most of the time a rough env takes to build, and every env (16 per learner, one per
    held-out episode in the scorer) asks for it."""
    import gymnasium

    source = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "ant.xml"
    xml = _servos(source.read_text(), kp, kv, torque_limit)
    if ground == "rough":
        xml = _heightfield(xml)
    elif ground != "flat":
        raise ValueError(f"terrain must be 'flat' or 'rough', got {ground!r}")
    return xml


def model_file(ground: str, kp: float, kv: float, torque_limit: float) -> str:
    """Path of the edited model (written on first use in this temp dir, and again if it went away)."""
    xml = model_xml(ground, kp, kv, torque_limit)
    digest = hashlib.sha256(xml.encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f"arbo-ant-{ground}-{digest}.xml"
    if not path.exists():
        # Another process may write the same file at the same time: write aside, then rename.
        write_atomic(path, xml.encode(), mode=0o600)
    return str(path)
