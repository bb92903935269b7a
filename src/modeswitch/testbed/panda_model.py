"""The writing testbed's physical parameters (``TestbedConfig``), what it records per slot
(``Recording``), and the Panda URDF with a spring-loaded pen added (``pen_panda_urdf``).

``testbed.panda`` simulates it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.errors import ModeswitchError

ARM_JOINTS = tuple(range(7))
HAND_LINK = 8
FINGER_JOINTS = (9, 10)
GRASP_OFFSET_M = 0.105
REST_POSE = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785)


@dataclass(frozen=True)
class TestbedConfig:
    """Physical parameters of the writing testbed (SI units)."""

    slot_period_s: float = 0.01
    substeps: int = 5
    paper_origin: tuple[float, float, float] = (0.55, 0.0, 0.10)
    pen_length_m: float = 0.10
    pen_mass_kg: float = 0.05
    pen_stiffness_n_per_m: float = 500.0
    pen_damping_n_s_per_m: float = 8.0
    pen_preload_m: float = 0.002
    pen_travel_m: float = 0.02
    press_depth_m: float = 0.004
    press_ramp_s: float = 0.06
    arm_position_gain: float = 0.3
    arm_velocity_gain: float = 1.0
    ik_iterations: int = 60
    approach_s: float = 0.4
    settle_s: float = 0.2

    def __post_init__(self) -> None:
        if self.slot_period_s <= 0 or self.substeps < 1:
            raise ValueError("slot_period_s must be positive and substeps at least 1")

    @classmethod
    def from_metadata(cls, values: Any, where: str) -> TestbedConfig:
        """The testbed a data set was recorded on, from its metadata's 'testbed' object (the
        defaults where it is absent); a ModeswitchError names the field that is not valid."""
        if values is None:
            return cls()
        if not isinstance(values, dict):
            raise ModeswitchError(f"{where}: metadata field 'testbed' must be an object")
        known = {f.name: f for f in dataclasses.fields(cls)}
        kwargs: dict[str, Any] = {}
        for key, value in values.items():
            if key not in known:
                continue
            if key == "paper_origin":
                ok = isinstance(value, list | tuple) and len(value) == 3
                value = tuple(value) if ok else value
                ok = ok and all(_finite_number(v) for v in value)
            else:
                ok = _finite_number(value) and (
                    value > 0 or (value == 0 and key != "slot_period_s")
                )
            if not ok or (key in ("substeps", "ik_iterations") and value != int(value)):
                raise ModeswitchError(
                    f"{where}: metadata field 'testbed.{key}' is {value!r}, expected "
                    f"{'three numbers' if key == 'paper_origin' else 'a number >= 0'}"
                )
            kwargs[key] = int(value) if key in ("substeps", "ik_iterations") else value
        try:
            return cls(**kwargs)
        except ValueError as exc:
            raise ModeswitchError(f"{where}: metadata field 'testbed': {exc}") from None

    @classmethod
    def of_dataset(cls, dataset: Any) -> TestbedConfig:
        """The testbed that recorded ``dataset`` (a modeswitch Dataset): its metadata's."""
        return cls.from_metadata(dataset.metadata.get("testbed"), "the data set")

    @property
    def physics_dt(self) -> float:
        return self.slot_period_s / self.substeps

    @property
    def tip_offset_m(self) -> float:
        """Distance from the hand frame to the pen tip along the approach axis, pen at rest."""
        return GRASP_OFFSET_M + self.pen_length_m


@dataclass(frozen=True)
class Recording:
    """What the testbed records, one row per slot."""

    t: np.ndarray  # (T,)
    q: np.ndarray  # (T, 7)
    v: np.ndarray  # (T, 7)
    a: np.ndarray  # (T, 7)
    wrench: np.ndarray  # (T, 6) wrist force (N) and torque (N*m), tared, in the hand frame
    tip: np.ndarray  # (T, 3) pen tip, world frame, metres
    contact_force: np.ndarray  # (T,) pen-paper normal force, N
    pen_down: np.ndarray  # (T,) operator intent

    def channels(self) -> np.ndarray:
        """k_t as (27, T): q, v, a, wrist force, wrist torque."""
        return np.concatenate([self.q, self.v, self.a, self.wrench], axis=1).T


@functools.cache
def pen_panda_urdf(pen_length_m: float, pen_mass_kg: float, pen_travel_m: float) -> str:
    """Write the Panda URDF from pybullet_data with a spring-loaded pen added; return its path."""
    import pybullet_data

    source = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
    text = source.read_text()
    text = re.sub(r'filename="package://', f'filename="{source.parent}/', text)
    tip_radius = 0.003
    pen = f"""
  <joint name="pen_joint" type="prismatic">
    <parent link="panda_hand"/>
    <child link="pen"/>
    <origin rpy="0 0 0" xyz="0 0 {GRASP_OFFSET_M}"/>
    <axis xyz="0 0 1"/>
    <limit effort="200" lower="{-pen_travel_m}" upper="0.0" velocity="2.0"/>
  </joint>
  <link name="pen">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 {pen_length_m / 2}"/>
      <mass value="{pen_mass_kg}"/>
      <inertia ixx="4e-5" ixy="0" ixz="0" iyy="4e-5" iyz="0" izz="1e-6"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 {pen_length_m / 2}"/>
      <geometry><cylinder length="{pen_length_m}" radius="0.005"/></geometry>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 {pen_length_m - tip_radius}"/>
      <geometry><sphere radius="{tip_radius}"/></geometry>
    </collision>
  </link>
  <joint name="pen_tip_joint" type="fixed">
    <parent link="pen"/>
    <child link="pen_tip"/>
    <origin rpy="0 0 0" xyz="0 0 {pen_length_m}"/>
  </joint>
  <link name="pen_tip">
    <inertial>
      <mass value="0.001"/>
      <inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/>
    </inertial>
  </link>
</robot>"""
    text = text.replace("</robot>", pen)
    folder = Path(tempfile.gettempdir()) / "modeswitch-urdf"
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / f"panda_pen_{pen_length_m:.4f}_{pen_mass_kg:.4f}_{pen_travel_m:.4f}.urdf"
    if not target.exists() or target.read_text() != text:
        tmp = target.with_suffix(f".{np.random.default_rng().integers(1 << 30)}.tmp")
        tmp.write_text(text)
        tmp.replace(target)
    return str(target)


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
