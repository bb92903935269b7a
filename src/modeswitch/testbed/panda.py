"""A Franka Panda in PyBullet holding a spring-loaded pen that writes on a table.

The pen sits in a compliant holder: a prismatic joint along the hand's approach axis with a
linear spring (stiffness ``pen_stiffness_n_per_m``, preload ``pen_preload_m``), the way pen
plotters and force-controlled writing end effectors keep a bounded normal force while a stiff
position-controlled arm follows a path. The operator's reference commands the pen tip slightly
below the paper surface (``press_depth_m``) while writing; the spring turns that into a normal
force of a few newtons.

Every slot the recorder logs the commanded channels of k_t: joint angles q, joint velocities v,
joint accelerations a (finite difference of v over the slot), and the wrist force/torque sensor
(the reaction at the flange, tared in free air before the task, like a real F/T sensor).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from modeswitch.testbed.panda_model import (
    ARM_JOINTS,
    FINGER_JOINTS,
    GRASP_OFFSET_M,
    HAND_LINK,
    REST_POSE,
    Recording,
    TestbedConfig,
    pen_panda_urdf,
)

__all__ = [
    "ARM_JOINTS",
    "FINGER_JOINTS",
    "GRASP_OFFSET_M",
    "HAND_LINK",
    "REST_POSE",
    "PandaKinematics",
    "PandaWriter",
    "Recording",
    "TestbedConfig",
    "pen_panda_urdf",
]


class PandaWriter:
    """One PyBullet DIRECT world: the Panda, its pen and a table. Not thread-safe."""

    def __init__(self, config: TestbedConfig | None = None) -> None:
        import pybullet

        self.config = config or TestbedConfig()
        self._p = pybullet
        self._client = pybullet.connect(pybullet.DIRECT)
        self._down = pybullet.getQuaternionFromEuler((np.pi, 0.0, 0.0))
        self._build_world()

    def close(self) -> None:
        if self._client >= 0:
            self._p.disconnect(physicsClientId=self._client)
            self._client = -1

    def __enter__(self) -> PandaWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- world ---------------------------------------------------------------------------
    def _build_world(self) -> None:
        p, cid, cfg = self._p, self._client, self.config
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(cfg.physics_dt, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            numSolverIterations=50, deterministicOverlappingPairs=1, physicsClientId=cid
        )
        self.robot = p.loadURDF(
            pen_panda_urdf(cfg.pen_length_m, cfg.pen_mass_kg, cfg.pen_travel_m),
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
            physicsClientId=cid,
        )
        joint_names = [
            p.getJointInfo(self.robot, j, physicsClientId=cid)[1].decode()
            for j in range(p.getNumJoints(self.robot, physicsClientId=cid))
        ]
        self.pen_joint = joint_names.index("pen_joint")
        self.tip_link = joint_names.index("pen_tip_joint")
        top = cfg.paper_origin[2]
        half = (0.25, 0.35, top / 2)
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        self.table = p.createMultiBody(
            0, shape, basePosition=(cfg.paper_origin[0], 0.0, top / 2), physicsClientId=cid
        )
        p.changeDynamics(self.table, -1, lateralFriction=0.15, physicsClientId=cid)
        p.changeDynamics(
            self.robot, self.pen_joint, lateralFriction=0.15, jointDamping=0.0, physicsClientId=cid
        )
        downstream = [HAND_LINK, *FINGER_JOINTS, self.pen_joint, self.tip_link]
        self._payload_kg = sum(
            p.getDynamicsInfo(self.robot, j, physicsClientId=cid)[0] for j in downstream
        )
        # The pen joint is driven by the spring in torque mode: switch its default motor off.
        p.setJointMotorControl2(
            self.robot, self.pen_joint, p.VELOCITY_CONTROL, force=0.0, physicsClientId=cid
        )

    def _fresh_world(self) -> None:
        """The world as ``_build_world`` leaves it, restored from a snapshot taken after the
        first build (loading the Panda's meshes again costs ~0.2 s per execution)."""
        if getattr(self, "_snapshot", None) is None:
            self._build_world()
            self._snapshot = self._p.saveState(physicsClientId=self._client)
        else:
            self._p.restoreState(self._snapshot, physicsClientId=self._client)

    def _seat_pen_on_paper(self) -> None:
        """Compress the pen spring so a tip placed below the paper rests on its surface instead."""
        below = self.config.paper_origin[2] - self.tip_position()[2]
        if below > 0:
            travel = min(below, self.config.pen_travel_m)
            self._p.resetJointState(
                self.robot, self.pen_joint, -travel, physicsClientId=self._client
            )

    def _reset_arm(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        p, cid = self._p, self._client
        v = np.zeros(7) if v is None else v
        for j, (qj, vj) in zip(ARM_JOINTS, zip(q, v, strict=True), strict=True):
            p.resetJointState(self.robot, j, float(qj), float(vj), physicsClientId=cid)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, 0.005, physicsClientId=cid)
        p.resetJointState(self.robot, self.pen_joint, 0.0, physicsClientId=cid)

    # ---- kinematics ----------------------------------------------------------------------
    def hand_target(self, tip: np.ndarray) -> np.ndarray:
        """Hand position that puts the resting pen tip at ``tip`` with the pen vertical."""
        return np.asarray(tip, dtype=float) + np.array([0.0, 0.0, self.config.tip_offset_m])

    def inverse_kinematics(self, tip: np.ndarray) -> np.ndarray:
        """Joint angles (7,) for a vertical pen with its tip at ``tip``, from the current state."""
        solution = self._p.calculateInverseKinematics(
            self.robot,
            HAND_LINK,
            self.hand_target(tip).tolist(),
            self._down,
            restPoses=[*REST_POSE, 0.005, 0.005, 0.0],
            maxNumIterations=self.config.ik_iterations,
            residualThreshold=1e-6,
            physicsClientId=self._client,
        )
        return np.asarray(solution[:7])

    def tip_position(self) -> np.ndarray:
        state = self._p.getLinkState(
            self.robot, self.tip_link, computeForwardKinematics=True, physicsClientId=self._client
        )
        return np.asarray(state[4])

    # ---- stepping ------------------------------------------------------------------------
    def _command_arm(self, q_target: np.ndarray) -> None:
        cfg = self.config
        self._p.setJointMotorControlArray(
            self.robot,
            list(ARM_JOINTS),
            self._p.POSITION_CONTROL,
            targetPositions=q_target.tolist(),
            forces=[87.0] * 4 + [12.0] * 3,
            positionGains=[cfg.arm_position_gain] * 7,
            velocityGains=[cfg.arm_velocity_gain] * 7,
            physicsClientId=self._client,
        )
        self._p.setJointMotorControlArray(
            self.robot,
            list(FINGER_JOINTS),
            self._p.POSITION_CONTROL,
            targetPositions=[0.005, 0.005],
            forces=[20.0, 20.0],
            physicsClientId=self._client,
        )

    def _step_physics(self) -> None:
        p, cid, cfg = self._p, self._client, self.config
        s, s_dot = p.getJointState(self.robot, self.pen_joint, physicsClientId=cid)[:2]
        spring = (
            cfg.pen_stiffness_n_per_m * (cfg.pen_preload_m - s) - cfg.pen_damping_n_s_per_m * s_dot
        )
        p.setJointMotorControl2(
            self.robot, self.pen_joint, p.TORQUE_CONTROL, force=spring, physicsClientId=cid
        )
        p.stepSimulation(physicsClientId=cid)

    def _read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """Joint angles, joint velocities, the wrist wrench from the contacts (hand frame), the
        pen normal force, and the hand's linear velocity and rotation (world frame)."""
        p, cid = self._p, self._client
        states = p.getJointStates(self.robot, list(ARM_JOINTS), physicsClientId=cid)
        q = np.array([s[0] for s in states])
        v = np.array([s[1] for s in states])
        hand = p.getLinkState(
            self.robot,
            HAND_LINK,
            computeLinkVelocity=1,
            computeForwardKinematics=True,
            physicsClientId=cid,
        )
        origin, rotation = np.asarray(hand[4]), np.asarray(p.getMatrixFromQuaternion(hand[5]))
        rotation = rotation.reshape(3, 3)
        force, torque, normal = np.zeros(3), np.zeros(3), 0.0
        for c in p.getContactPoints(self.robot, self.table, physicsClientId=cid):
            on_pen = c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
            force += on_pen
            torque += np.cross(np.asarray(c[5]) - origin, on_pen)
            normal += c[9]
        velocity = np.asarray(hand[6])
        wrench = np.concatenate([rotation.T @ force, rotation.T @ torque])
        return q, v, wrench, normal, velocity, rotation

    def _tip_command(self, xyz: np.ndarray, press: float = 0.0) -> np.ndarray:
        """World-frame tip command for a paper-frame point pressed ``press`` (0..1) into paper."""
        depth = self.config.press_depth_m * press
        return np.asarray(self.config.paper_origin) + np.array([xyz[0], xyz[1], xyz[2] - depth])

    def press_profile(self, pen_down: np.ndarray) -> np.ndarray:
        """How far (0..1) to press per slot: pen_down smoothed over ``press_ramp_s``.

        Ramping the press over a few slots keeps touch-down and lift-off free of force steps.
        """
        pen = np.asarray(pen_down, dtype=float)
        half = max(1, round(self.config.press_ramp_s / self.config.slot_period_s / 2))
        window = np.hanning(2 * half + 3)[1:-1]
        padded = np.pad(pen, half, mode="edge")
        return np.convolve(padded, window / window.sum(), mode="valid")

    def _hover_and_approach(self, start_xyz: np.ndarray, lift_m: float, press: float) -> None:
        """Put the arm at rest above the start point, settle, then descend to the start."""
        cfg = self.config
        above = np.array([start_xyz[0], start_xyz[1], max(start_xyz[2], lift_m)])
        self._reset_arm(np.asarray(REST_POSE))
        for _ in range(3):  # IK from the rest pose converges in a few refinements
            q = self.inverse_kinematics(self._tip_command(above))
            self._reset_arm(q)
        n_settle = max(1, round(cfg.settle_s / cfg.slot_period_s))
        self._command_arm(q)  # a motor command holds until the next one
        for _ in range(n_settle * cfg.substeps):
            self._step_physics()
        n_approach = max(1, round(cfg.approach_s / cfg.slot_period_s))
        for s in _min_jerk(n_approach):
            q = self.inverse_kinematics(
                self._tip_command(above + s * (start_xyz - above), s * press)
            )
            self._command_arm(q)
            for _ in range(cfg.substeps):
                self._step_physics()

    def write(
        self, t: np.ndarray, xyz: np.ndarray, pen_down: np.ndarray, lift_m: float = 0.01
    ) -> Recording:
        """Follow a paper-frame pen-tip reference (T, 3) slot by slot and record every slot."""
        self._fresh_world()
        press = self.press_profile(pen_down)
        self._hover_and_approach(np.asarray(xyz[0], dtype=float), lift_m, press[0])
        return self._record(
            len(t),
            lambda i: self.inverse_kinematics(self._tip_command(xyz[i], press[i])),
            np.asarray(t),
            np.asarray(pen_down, dtype=bool),
        )

    def execute(self, q_start: np.ndarray, v_start: np.ndarray, q_targets: np.ndarray) -> Recording:
        """Start from a recorded joint state and track joint-space targets (T, 7) slot by slot.

        This is how the robot finishes a task on its own: the predicted joint trajectory is
        executed by the same controllers and physics that recorded the operator's part.
        """
        self._fresh_world()
        self._reset_arm(np.asarray(q_start), np.asarray(v_start))
        self._seat_pen_on_paper()
        n = len(q_targets)
        t = np.arange(n) * self.config.slot_period_s
        return self._record(n, lambda i: np.asarray(q_targets[i]), t, np.ones(n, dtype=bool))

    def _record(
        self, n: int, target_at: Callable[[int], np.ndarray], t: np.ndarray, pen_down: np.ndarray
    ) -> Recording:
        cfg = self.config
        q_log, v_log, a_log = np.zeros((n, 7)), np.zeros((n, 7)), np.zeros((n, 7))
        w_log = np.zeros((n, 6))
        tip_log, f_log = np.zeros((n, 3)), np.zeros(n)
        _, v_prev, _, _, hand_v_prev, _ = self._read()
        for i in range(n):
            q_target = target_at(i)
            self._command_arm(q_target)
            for _ in range(cfg.substeps):
                self._step_physics()
            q, v, wrench, force, hand_v, rotation = self._read()
            hand_a = (hand_v - hand_v_prev) / cfg.slot_period_s
            wrench[:3] -= self._payload_kg * (rotation.T @ hand_a)
            q_log[i], v_log[i], w_log[i], f_log[i] = q, v, wrench, force
            a_log[i] = (v - v_prev) / cfg.slot_period_s
            v_prev, hand_v_prev = v, hand_v
            tip_log[i] = self.tip_position()
        return Recording(
            t=t,
            q=q_log,
            v=v_log,
            a=a_log,
            wrench=w_log,
            tip=tip_log,
            contact_force=f_log,
            pen_down=pen_down,
        )


def _min_jerk(n: int) -> np.ndarray:
    s = np.arange(1, n + 1) / n
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class PandaKinematics:
    """Forward kinematics of the pen tip (pen at rest) for joint angles, in its own world."""

    def __init__(self, config: TestbedConfig | None = None) -> None:
        self._writer = PandaWriter(config)

    def close(self) -> None:
        self._writer.close()

    @property
    def config(self) -> TestbedConfig:
        return self._writer.config

    def _set_arm(self, q: np.ndarray) -> None:
        """Joint angles only (the pen at rest, as set at start-up): the fast path of FK/IK."""
        w = self._writer
        w._p.resetJointStatesMultiDof(
            w.robot, list(ARM_JOINTS), [[float(v)] for v in q], physicsClientId=w._client
        )

    def tip_path(self, q: np.ndarray) -> np.ndarray:
        """Pen-tip positions (3, T) for joint angles shaped (7, T)."""
        q = np.asarray(q, dtype=float)
        if q.ndim != 2 or q.shape[0] != 7:
            raise ValueError(f"joint angles must be shaped (7, time), got {q.shape}")
        w = self._writer
        if q.shape[1]:
            w._reset_arm(q[:, 0])
        out = np.zeros((3, q.shape[1]))
        for i in range(q.shape[1]):
            self._set_arm(q[:, i])
            out[:, i] = w.tip_position()
        return out

    def joint_path(self, tips: np.ndarray, q_start: np.ndarray, stride: int = 2) -> np.ndarray:
        """Joint angles (7, H) that put the resting pen tip, vertical, at each world point of
        ``tips`` (3, H), each solved from the previous solution (the first from ``q_start``),
        the way the recorder's controller follows a tip reference. Every ``stride``-th slot
        (and the last) is solved; the joint angles between are interpolated linearly."""
        tips = np.asarray(tips, dtype=float)
        if tips.ndim != 2 or tips.shape[0] != 3:
            raise ValueError(f"tip targets must be shaped (3, time), got {tips.shape}")
        horizon = tips.shape[1]
        solved = np.unique(np.r_[np.arange(0, horizon, max(1, stride)), horizon - 1])
        w = self._writer
        w._reset_arm(np.asarray(q_start, dtype=float))
        q = np.asarray(q_start, dtype=float)
        at = np.zeros((7, solved.size))
        for j, i in enumerate(solved):
            self._set_arm(q)
            q = w.inverse_kinematics(tips[:, i])
            at[:, j] = q
        if solved.size == horizon:
            return at
        return np.stack([np.interp(np.arange(horizon), solved, row) for row in at])

    def paper_to_tip_commands(self, xyz: np.ndarray, pen_down: np.ndarray) -> np.ndarray:
        """World tip commands (3, T) for a paper-frame reference (T, 3) with its pen state,
        pressed into the paper where the pen is down exactly as the recorder does."""
        w = self._writer
        press = w.press_profile(pen_down)
        return np.stack(
            [w._tip_command(point, p) for point, p in zip(xyz, press, strict=True)], axis=1
        )
