"""The simulated Panda: tracking while writing, pen contact force, determinism, FK and replay."""

import numpy as np
import pytest

from modeswitch.data.build import BuildConfig, build_dataset
from modeswitch.testbed.handwriting import letter_reference
from modeswitch.testbed.operators import HANDWRITING_STYLES
from modeswitch.testbed.panda import PandaKinematics, PandaWriter
from modeswitch.testbed.panda import TestbedConfig as Config

FORCE_RANGE_N = (1.0, 8.0)  # documented in docs/testbed.md


@pytest.fixture(scope="module")
def writer():
    with PandaWriter() as w:
        yield w


@pytest.fixture(scope="module")
def letter(writer):
    profile = next(iter(HANDWRITING_STYLES.values()))
    reference = letter_reference("b", np.random.default_rng(3), profile)
    return reference, writer.write(reference.t, reference.xyz, reference.pen_down)


def _steady_writing(pen_down: np.ndarray, margin: int = 8) -> np.ndarray:
    """Pen-down slots at least ``margin`` slots away from a touch-down or lift-off."""
    down = pen_down.astype(int)
    steady = down.copy()
    for shift in range(1, margin + 1):
        steady &= np.roll(down, shift) & np.roll(down, -shift)
    steady[:margin] = steady[-margin:] = 0
    return steady.astype(bool)


def test_pen_tip_tracks_the_reference_within_millimetres(letter, writer):
    reference, rec = letter
    target = np.asarray(writer.config.paper_origin) + reference.xyz
    error_xy = np.linalg.norm((rec.tip - target)[:, :2], axis=1)
    down = reference.pen_down
    assert error_xy[down].mean() < 1e-3
    assert np.percentile(error_xy[down], 99) < 3e-3


def test_pen_force_is_a_few_newtons_while_writing(letter):
    reference, rec = letter
    steady = _steady_writing(reference.pen_down)
    force = rec.contact_force[steady]
    assert steady.sum() > 50
    assert FORCE_RANGE_N[0] < force.min() and force.max() < FORCE_RANGE_N[1]
    # the tared wrist sensor sees the same push along the pen axis
    np.testing.assert_allclose(-rec.wrench[steady, 2], force, atol=0.6)


def test_pen_is_off_the_paper_when_lifted(letter):
    reference, rec = letter
    lifted = reference.xyz[:, 2] > 2e-3
    assert lifted.any()
    assert np.all(rec.contact_force[lifted] == 0.0)


def test_recorded_channels_are_consistent(letter, writer):
    _, rec = letter
    k = rec.channels()
    assert k.shape == (27, len(rec.t)) and np.all(np.isfinite(k))
    np.testing.assert_allclose(
        np.diff(rec.v, axis=0) / writer.config.slot_period_s, rec.a[1:], atol=1e-9
    )


def test_forward_kinematics_matches_the_simulated_tip(letter):
    reference, rec = letter
    kin = PandaKinematics()
    try:
        tip = kin.tip_path(rec.q.T)
    finally:
        kin.close()
    lifted = reference.xyz[:, 2] > 2e-3
    # with the pen lifted the spring holds it at rest: FK and simulation agree
    np.testing.assert_allclose(tip[:, lifted].T, rec.tip[lifted], atol=1.5e-3)


def test_executing_the_recorded_joints_redraws_the_letter(letter, writer):
    reference, rec = letter
    start = int(np.argmax(reference.pen_down)) + 20
    replay = writer.execute(rec.q[start], rec.v[start], rec.q[start + 1 :])
    error = np.linalg.norm((replay.tip - rec.tip[start + 1 :])[:, :2], axis=1)
    assert np.percentile(error, 95) < 2e-3


def test_build_is_deterministic_and_worker_independent():
    spec = BuildConfig(task_set="letters", samples=3, seed=11)
    serial = build_dataset(spec, workers=1, progress=False)
    parallel = build_dataset(spec, workers=2, progress=False)
    for a, b in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(a.k, b.k)
        np.testing.assert_array_equal(a.ee, b.ee)
    other = build_dataset(
        BuildConfig(task_set="letters", samples=3, seed=12), workers=1, progress=False
    )
    assert not np.array_equal(serial[0].ee[:, :50], other[0].ee[:, :50])


def test_config_rejects_bad_slot_period():
    with pytest.raises(ValueError, match="slot_period_s"):
        Config(slot_period_s=0.0)
