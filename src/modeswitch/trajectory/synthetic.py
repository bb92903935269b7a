"""A small synthetic family of joint trajectories, for tests and smoke runs of the predictors.

Each class is a smooth joint-space curve of normalised time; every episode scales its amplitude,
warps its time, varies its duration and adds noise, as a human operator varies a letter. The end
effector is a planar three-link arm's pen tip (``planar_fk``), so the closed-loop success check
can be exercised without the PyBullet testbed.
"""

from __future__ import annotations

import numpy as np

from modeswitch.data import Dataset, Episode

LINK_LENGTHS_M = (0.4, 0.3, 0.2)


def planar_fk(q: np.ndarray) -> np.ndarray:
    """Pen tip (3, T) of a planar arm whose first three channels are its joint angles (rad)."""
    q = np.asarray(q, dtype=np.float64)
    angles = np.cumsum(q[:3], axis=0)
    x = sum(length * np.cos(angles[i]) for i, length in enumerate(LINK_LENGTHS_M))
    y = sum(length * np.sin(angles[i]) for i, length in enumerate(LINK_LENGTHS_M))
    return np.stack([x, y, np.zeros_like(x)])


def _class_curve(rng: np.random.Generator, n_joints: int) -> np.ndarray:
    """(n_joints, 4) parameters: amplitude, frequency, phase, drift of each joint."""
    return np.stack(
        [
            rng.uniform(0.2, 0.6, n_joints),
            rng.uniform(0.5, 2.0, n_joints),
            rng.uniform(0.0, 2 * np.pi, n_joints),
            rng.uniform(-0.5, 0.5, n_joints),
        ],
        axis=1,
    )


def _joint_path(params: np.ndarray, tau: np.ndarray, scale: float) -> np.ndarray:
    amp, freq, phase, drift = params.T
    wave = amp[:, None] * np.sin(2 * np.pi * freq[:, None] * tau[None] + phase[:, None])
    return scale * (wave + drift[:, None] * tau[None]) + 0.3


def synthetic_dataset(
    n_per_class: int = 20,
    n_classes: int = 3,
    n_joints: int = 3,
    length_range: tuple[int, int] = (80, 140),
    seed: int = 0,
    slot_period_s: float = 0.01,
) -> Dataset:
    """Channels q1..qn, v1..vn, a1..an (finite differences of q); classes 'a', 'b', ...."""
    if n_joints < 3:
        raise ValueError(f"n_joints must be at least 3 for the planar arm, got {n_joints}")
    rng = np.random.default_rng(seed)
    curves = [_class_curve(rng, n_joints) for _ in range(n_classes)]
    classes = tuple(chr(ord("a") + i) for i in range(n_classes))
    episodes = []
    for c, label in enumerate(classes):
        for _ in range(n_per_class):
            length = int(rng.integers(length_range[0], length_range[1] + 1))
            tau = np.linspace(0.0, 1.0, length)
            warp = rng.uniform(-0.08, 0.08)
            tau = tau + warp * np.sin(np.pi * tau)
            q = _joint_path(curves[c], tau, rng.uniform(0.85, 1.15))
            q = q + rng.normal(0.0, 0.002, q.shape)
            v = np.gradient(q, slot_period_s, axis=1)
            a = np.gradient(v, slot_period_s, axis=1)
            episodes.append(
                Episode(
                    label=label,
                    k=np.concatenate([q, v, a]),
                    t=np.arange(length) * slot_period_s,
                    slot_period_s=slot_period_s,
                    ee=planar_fk(q),
                    pen_down=np.ones(length, dtype=bool),
                    operator="synthetic",
                    seed=seed,
                )
            )
    channels = tuple(f"{kind}{i}" for kind in "qva" for i in range(1, n_joints + 1))
    return Dataset(episodes, channels, classes, {"task_set": "synthetic", "seed": seed})
