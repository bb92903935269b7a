"""The letters operator model: glyphs, sigma-lognormal kinematics, pen lifts and variability."""

import dataclasses

import numpy as np
import pytest

from modeswitch.errors import ModeswitchError
from modeswitch.testbed.glyphs import catmull_rom, letter_strokes, resample_by_arc_length
from modeswitch.testbed.handwriting import (
    LETTERS,
    letter_reference,
    nominal_letter_path,
)
from modeswitch.testbed.operators import (
    HANDWRITING_STYLES,
    HandwritingStyle,
    get_style,
    sample_style,
)

STROKES = {"a": 2, "b": 2, "c": 1, "d": 2}


def _samples(per_letter: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [
        letter_reference(letter, rng, sample_style(rng))
        for letter in LETTERS
        for _ in range(per_letter)
    ]


@pytest.fixture(scope="module")
def samples():
    return _samples(30)


def _pen_down_runs(pen_down: np.ndarray) -> int:
    return int(np.sum(np.diff(pen_down.astype(int)) == 1) + pen_down[0])


def test_glyphs_are_in_x_height_units_and_in_writing_order():
    bowl, stem = letter_strokes("a")
    assert bowl[:, 1].min() == pytest.approx(0.0, abs=0.01)
    assert bowl[:, 1].max() == pytest.approx(1.0, abs=0.01)
    assert stem[0, 1] > stem[-1, 1]  # the stem is written downwards, after the bowl
    assert np.ptp(stem[:, 0]) < 1e-9
    (tall_stem, _) = letter_strokes("b")
    assert tall_stem[:, 1].max() == pytest.approx(1.5, abs=0.01)
    assert len(letter_strokes("c")) == 1


def test_catmull_rom_passes_through_every_vertex_and_resamples_evenly():
    vertices = letter_strokes("c")[0]
    curve = catmull_rom(vertices, samples_per_segment=10)
    nearest = np.min(np.linalg.norm(curve[:, None] - vertices[None], axis=2), axis=0)
    assert nearest.max() < 1e-9
    even = resample_by_arc_length(curve, 0.01)
    steps = np.linalg.norm(np.diff(even, axis=0), axis=1)
    assert np.ptp(steps) < 1e-3 * steps.mean() + 1e-4


def test_same_seed_gives_identical_arrays_and_other_seeds_differ():
    profile = HANDWRITING_STYLES["intermediate"]
    for letter in LETTERS:
        first = letter_reference(letter, np.random.default_rng(7), profile)
        again = letter_reference(letter, np.random.default_rng(7), profile)
        other = letter_reference(letter, np.random.default_rng(8), profile)
        assert np.array_equal(first.xyz, again.xyz)
        assert np.array_equal(first.pen_down, again.pen_down)
        assert np.array_equal(first.t, again.t)
        assert first.xyz.shape != other.xyz.shape or not np.allclose(first.xyz, other.xyz)


def test_reference_layout(samples):
    for ref in samples:
        assert ref.t[0] == 0.0
        assert np.allclose(np.diff(ref.t), ref.slot_period_s)
        assert ref.xyz.shape == (len(ref.t), 3) and ref.pen_down.dtype == bool
        assert ref.operator in HANDWRITING_STYLES
        assert ref.label in LETTERS
        assert not ref.xyz.flags.writeable


def test_durations_are_about_the_papers_330_slots(samples):
    durations = np.array([ref.duration_s for ref in samples])
    assert 3.0 <= durations.mean() <= 3.7
    assert durations.min() >= 1.3 and durations.max() <= 7.5
    assert np.std(durations) > 0.3  # per-sample spread


def test_letter_sizes(samples):
    for ref in samples:
        height = np.ptp(ref.xyz[ref.pen_down, 1])
        if ref.label in "bd":
            assert 0.036 <= height <= 0.07
        else:
            assert 0.024 <= height <= 0.05
        assert np.abs(ref.xyz[:, :2]).max() < 0.05


def test_pen_is_on_the_paper_exactly_when_pen_down_and_lifts_between_strokes(samples):
    for ref in samples:
        z = ref.xyz[:, 2]
        assert np.all(z[ref.pen_down] == 0.0)
        assert np.all(z[~ref.pen_down] > 0.0)
        assert _pen_down_runs(ref.pen_down) == STROKES[ref.label]
        first, last = np.flatnonzero(ref.pen_down)[[0, -1]]
        lifted_inside = ~ref.pen_down[first:last]
        assert lifted_inside.any() == (STROKES[ref.label] > 1)
        assert 0.004 <= z.max() <= 0.009
        assert not ref.pen_down[0] and not ref.pen_down[-1]  # descends first, lifts at the end


def test_speeds_are_human_and_the_motion_is_smooth(samples):
    peaks = []
    for ref in samples:
        step = np.linalg.norm(np.diff(ref.xyz, axis=0), axis=1)
        assert step.max() < 0.0022  # < 22 cm/s, no jumps
        acceleration = np.linalg.norm(np.diff(ref.xyz, 2, axis=0), axis=1) / ref.slot_period_s**2
        assert acceleration.max() < 7.5  # m/s^2; a 1 mm jump alone would give 10
        writing = ref.pen_down[1:] & ref.pen_down[:-1]
        peaks.append(step[writing].max() / ref.slot_period_s)
    assert 0.08 <= np.median(peaks) <= 0.155
    assert np.ptp(samples[0].xyz[:5, :2], axis=0).max() < 1e-3  # settles on the first point


def _arc_resample(xy: np.ndarray, count: int = 120) -> np.ndarray:
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(steps)]
    targets = np.linspace(0.0, arc[-1], count)
    points = np.column_stack([np.interp(targets, arc, xy[:, i]) for i in range(2)])
    return points - points.mean(axis=0)


def test_each_letter_is_nearest_to_its_own_template(samples):
    templates = {
        letter: _arc_resample(np.concatenate(nominal_letter_path(letter))) for letter in LETTERS
    }
    for ref in samples:
        drawn = _arc_resample(ref.xyz[:, :2])
        errors = {k: np.sqrt(np.mean((drawn - v) ** 2)) for k, v in templates.items()}
        assert min(errors, key=errors.get) == ref.label, errors


def test_tremor_is_physiological():
    profile = HANDWRITING_STYLES["novice"]
    steady = dataclasses.replace(profile, tremor_rms_mm=0.0)
    shaky = letter_reference("c", np.random.default_rng(3), profile).xyz[:, 0]
    calm = letter_reference("c", np.random.default_rng(3), steady).xyz[:, 0]
    tremor = shaky - calm
    spectrum = np.abs(np.fft.rfft(tremor))
    frequencies = np.fft.rfftfreq(len(tremor), 0.01)
    assert 8.0 <= frequencies[np.argmax(spectrum)] <= 12.0
    assert 0.5 * profile.tremor_rms_mm <= 1e3 * np.std(tremor) <= 1.6 * profile.tremor_rms_mm
    assert np.abs(tremor).max() < 1e-3  # sub-millimetre


def test_novices_are_slower_and_shakier_than_experts():
    def mean_duration(name: str) -> float:
        rng = np.random.default_rng(11)
        profile = get_style(name)
        return np.mean([letter_reference(x, rng, profile).duration_s for x in LETTERS * 5])

    assert mean_duration("novice") > mean_duration("expert") + 0.5
    novice, expert = HANDWRITING_STYLES["novice"], HANDWRITING_STYLES["expert"]
    assert novice.tremor_rms_mm > expert.tremor_rms_mm
    assert novice.pause_s > expert.pause_s


def test_sample_profile_uses_every_profile_reproducibly():
    drawn = [sample_style(np.random.default_rng(s)).name for s in range(60)]
    assert set(drawn) == set(HANDWRITING_STYLES)
    assert drawn == [sample_style(np.random.default_rng(s)).name for s in range(60)]


def test_slot_period_is_honoured():
    fine = letter_reference("b", np.random.default_rng(2), get_style("expert"), 0.005)
    coarse = letter_reference("b", np.random.default_rng(2), get_style("expert"), 0.02)
    assert fine.slot_period_s == 0.005 and np.allclose(np.diff(fine.t), 0.005)
    assert fine.duration_s == pytest.approx(coarse.duration_s, abs=0.02)


def test_bad_input_is_a_clear_error():
    profile = get_style("expert")
    rng = np.random.default_rng(0)
    with pytest.raises(ModeswitchError, match="unknown letter 'e'"):
        letter_reference("e", rng, profile)
    with pytest.raises(ModeswitchError, match="HandwritingStyle"):
        letter_reference("a", rng, "expert")
    with pytest.raises(ModeswitchError, match="slot_period_s"):
        letter_reference("a", rng, profile, slot_period_s=0.0)
    with pytest.raises(ModeswitchError, match="unknown handwriting style"):
        get_style("wizard")
    with pytest.raises(ModeswitchError, match="speed_cm_s"):
        dataclasses.replace(profile, speed_cm_s=-1.0)
    with pytest.raises(ModeswitchError, match="hesitation_prob"):
        dataclasses.replace(profile, hesitation_prob=1.5)
    assert isinstance(profile, HandwritingStyle)
