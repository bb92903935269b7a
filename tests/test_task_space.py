"""Task-space completion on the simulated Panda: it finishes a recorded letter along its own
remainder (both criteria pass), saves and loads, and a failing completion is a failed task."""

from __future__ import annotations

import json

import numpy as np
import pytest

from modeswitch.data import Dataset, Episode
from modeswitch.data.build import BuildConfig, build_dataset
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.experiments.completions import fit_letter_judge
from modeswitch.testbed.panda import PandaWriter
from modeswitch.trajectory import load_predictor, save_predictor
from modeswitch.trajectory.execution import (
    closed_loop_outcomes,
    nearest_template_classifier,
    panda_executor,
    strict_judge,
    task_judge,
)
from modeswitch.trajectory.task_space import TaskSpaceCompletion, TaskSpaceConfig, pen_runs


@pytest.fixture(scope="module")
def letters():
    return build_dataset(
        BuildConfig(task_set="letters", samples=8, seed=21), workers=2, progress=False
    )


@pytest.fixture(scope="module")
def others():
    """Other letters, for judges that have not seen the letters they judge."""
    return build_dataset(
        BuildConfig(task_set="letters", samples=8, seed=22), workers=2, progress=False
    )


@pytest.fixture(scope="module")
def model(letters):
    """One neighbour: a letter of the bank is completed along its own remainder."""
    return TaskSpaceCompletion(TaskSpaceConfig(neighbours=1)).fit(letters, progress=False)


def judges(letters):
    return {
        "task": task_judge(fit_letter_judge(letters)),
        "strict": strict_judge(nearest_template_classifier(letters)),
    }


def test_own_remainder_passes_both_criteria_on_the_panda(letters, others, model):
    with PandaWriter() as writer:
        rows = closed_loop_outcomes(
            model,
            letters,
            panda_executor(writer, letters.channels),
            judges(others),
            indices=[0, 1, 2, 3],
            observation_pct=(50,),
            oracle_horizon=True,
            progress=False,
        )
    for row in rows:
        assert row["task"]["success"], row["task"]
        assert row["strict"]["success"], row


def test_the_plan_starts_at_the_robot_and_follows_the_matched_letter(letters, model):
    episode = letters[2]
    switch = episode.length // 2
    rows = [letters.channels.index(f"q{i}") for i in range(1, 8)]
    predicted = model.predict(episode.k[:, :switch], episode.label, episode.length - switch)
    assert predicted.shape == (7, episode.length - switch)
    # its own letter matches at the cut: the plan is the recorded remainder, to IK accuracy
    np.testing.assert_allclose(predicted[:, ::10], episode.k[rows, switch::10], atol=5e-3)
    estimated = model.estimate_horizon([episode.k[:, :switch]], [episode.label])[0]
    assert abs(estimated - (episode.length - switch)) <= 0.05 * episode.length


def test_neighbours_average_the_matched_remainders(letters, model):
    averaged = TaskSpaceCompletion(TaskSpaceConfig(neighbours=2)).fit(letters, progress=False)
    episode = letters[3]
    prefix = episode.k[:, : episode.length // 2]
    horizon = episode.length - episode.length // 2
    own = model.predict(prefix, episode.label, horizon)
    mean = averaged.predict(prefix, episode.label, horizon)
    assert mean.shape == own.shape and not np.allclose(mean, own, atol=1e-3)
    # the start is the robot's own pen in both: the plans begin at the same posture
    np.testing.assert_allclose(mean[:, 0], own[:, 0], atol=2e-2)


def test_save_and_load_give_the_same_completion(letters, model, tmp_path):
    folder = save_predictor(model, tmp_path / "ts")
    loaded = load_predictor(folder)
    assert isinstance(loaded, TaskSpaceCompletion) and loaded.config == model.config
    episode = letters[5]
    prefix = episode.k[:, : episode.length // 3]
    np.testing.assert_allclose(
        loaded.predict(prefix, episode.label), model.predict(prefix, episode.label)
    )
    weights = folder / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[-20] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="checksum"):
        load_predictor(folder)


def test_the_bank_and_the_plans_use_the_testbed_that_recorded_the_letters(letters, model, tmp_path):
    from modeswitch.data import Dataset
    from modeswitch.testbed.panda_model import TestbedConfig

    recorded = {**letters.metadata.get("testbed", {}), "pen_length_m": 0.14}
    other = Dataset(
        letters.episodes,
        letters.channels,
        letters.classes,
        {**letters.metadata, "testbed": recorded},
    )
    longer = TaskSpaceCompletion(TaskSpaceConfig(neighbours=1)).fit(other, progress=False)
    assert longer.testbed_ == TestbedConfig.of_dataset(other) != model.testbed_
    assert longer.kinematics.config == longer.testbed_
    # the same joint angles put a longer pen's tip elsewhere
    assert np.abs(longer.tips_[0] - model.tips_[0]).max() > 0.005
    folder = save_predictor(longer, tmp_path / "longer")
    assert load_predictor(folder).testbed_ == longer.testbed_
    manifest = folder / "model.json"
    saved = json.loads(manifest.read_text())
    del saved["testbed"]  # a file from before the testbed was kept
    manifest.write_text(json.dumps(saved))
    assert load_predictor(folder).testbed_ == TestbedConfig()


class _NaNPredictor:
    name, channels_ = "nan", tuple(f"q{i}" for i in range(1, 8))

    def predict_many(self, prefixes, labels, horizons=None):
        return [np.full((7, 20), np.nan) for _ in prefixes]


def test_a_completion_that_fails_is_a_failed_task_not_a_crash(letters):
    executed = []

    def executor(*args):
        executed.append(args)

    rows = closed_loop_outcomes(
        _NaNPredictor(),
        letters,
        executor,
        judges(letters),
        indices=[0],
        observation_pct=(30,),
        progress=False,
    )
    assert executed == []  # a NaN plan is never executed
    assert not rows[0]["task"]["success"] and not rows[0]["strict"]["success"]
    assert "NaN or infinite" in rows[0]["task"]["reasons"][0]


def test_a_bug_in_a_completion_still_raises(letters, model):
    def broken(*_):
        raise KeyError("q8")

    with pytest.raises(KeyError):
        closed_loop_outcomes(
            model,
            letters,
            broken,
            judges(letters),
            indices=[0],
            observation_pct=(50,),
            progress=False,
        )


def test_bad_inputs_get_clear_errors(letters, model):
    no_joints = Dataset(
        [Episode(e.label, e.k[7:], e.t, e.slot_period_s) for e in letters.episodes[:2]],
        letters.channels[7:],
        letters.classes,
    )
    with pytest.raises(ModeswitchError, match="lacks"):
        TaskSpaceCompletion().fit(no_joints, progress=False)
    with pytest.raises(ModeswitchError, match="unknown label"):
        model.predict(letters[0].k[:, :50], "z")
    with pytest.raises(ModeswitchError, match="prefix"):
        model.predict(letters[0].k[:3, :50], "a")
    with pytest.raises(ModeswitchError, match="not fitted"):
        TaskSpaceCompletion().predict(letters[0].k[:, :50], "a")
    with pytest.raises(ModeswitchError, match="neighbours"):
        TaskSpaceConfig(neighbours=0)
    no_pen = Dataset(
        [Episode(e.label, e.k, e.t, e.slot_period_s) for e in letters.episodes[:2]],
        letters.channels,
        letters.classes,
    )
    with pytest.raises(ModeswitchError, match="pen paths"):
        closed_loop_outcomes(model, no_pen, None, {}, progress=False)


def test_command_line_trains_and_judges_the_task_space_completion(letters, tmp_path, capsys):
    import json

    from modeswitch.cli import main

    data = tmp_path / "letters.npz"
    letters.save(data)
    model = tmp_path / "ts"
    assert (
        main(
            [
                "trajectory",
                "train",
                "--data",
                str(data),
                "--model",
                "task_space",
                "--out",
                str(model),
                "--quiet",
            ]
        )
        == 0
    )
    assert "a bank of 8 letters" in capsys.readouterr().out
    curve_path = tmp_path / "eps_t.json"
    small = tmp_path / "two.npz"
    letters.subset([0, 1]).save(small)
    assert (
        main(
            [
                "trajectory",
                "eval",
                "--data",
                str(small),
                "--model",
                str(model),
                "--train-data",
                str(data),
                "--executed-curve-out",
                str(curve_path),
                "--criterion",
                "task",
                "--quiet",
                "--threads",
                "1",
            ]
        )
        == 0
    )
    curve = json.loads(curve_path.read_text())
    assert curve["mapping"] == "executed" and "criterion task" in curve["source"]
    # 10..90 % measured, with no credit at 0 % and nothing left to do at 100 %
    assert curve["observation_pct"] == [0, *range(10, 100, 10), 100]
    assert curve["error_mean"][0] == 1.0 and curve["error_mean"][-1] == 0.0
    assert np.mean(curve["error_mean"][5:10]) <= 0.5


class _PlaneKinematics:
    """A robot whose joints 1-3 are the pen tip (x, y, height): plans are read back as they are."""

    def tip_path(self, q):
        return np.asarray(q, dtype=float)[:3]

    def joint_path(self, tips, q_start):
        return np.vstack([tips, np.zeros((4, tips.shape[1]))])


def _line_letters(lifts, alignment, horizon=80, axis=2):
    """Letters along the same straight line (x from 0 to 50 mm), each lifting the pen 5 mm for
    20 slots from the slot in ``lifts`` (None: never lifted); the first letter's first 20 slots
    are observed, so the letters match in the order given. Returns the plan's pen height (its
    x with ``axis=0``)."""
    x = np.linspace(0.0, 0.05, 100)
    tips = []
    for lift in lifts:
        z = np.zeros(100)
        if lift is not None:
            z[lift : lift + 20] = 0.005
        tips.append(np.vstack([x, np.zeros(100), z]))
    channels = tuple(f"q{i}" for i in range(1, 8))
    model = TaskSpaceCompletion(
        TaskSpaceConfig(neighbours=len(lifts), alignment=alignment, phase_candidates=99),
        kinematics=_PlaneKinematics(),
    )._set_bank(tips, np.zeros(len(lifts), dtype=int), ("a",), channels, 0.01)
    prefix = np.vstack([tips[0][:, :20], np.zeros((4, 20))])
    return model.predict(prefix, "a", horizon)[axis]


def _two_lift_times(alignment):
    """Two letters, one lifting from slot 40, the other from slot 60."""
    return _line_letters((40, 60), alignment)


def test_pen_runs_join_short_runs_to_the_run_before():
    down = np.array([1, 1, 0, 1, 1, 1, 0, 0, 0, 1], dtype=bool)
    assert pen_runs(down) == [
        (True, 0, 2),
        (False, 2, 3),
        (True, 3, 6),
        (False, 6, 9),
        (True, 9, 10),
    ]
    assert pen_runs(down, min_slots=2) == [(True, 0, 6), (False, 6, 10)]
    # a short first run (a cut just before a pen edge) joins the run after it
    assert pen_runs(np.array([0, 1, 1, 1, 1, 1, 0, 0, 0, 0], dtype=bool), 3) == [
        (True, 0, 6),
        (False, 6, 10),
    ]
    assert pen_runs(np.zeros(0, dtype=bool)) == []


@pytest.mark.parametrize("strokes", ["strokes", "strokes_arc"])
def test_stroke_alignment_lifts_the_pen_where_every_match_lifts_it(strokes):
    by_time = _two_lift_times("time")
    by_strokes = _two_lift_times(strokes)
    # by time the two lifts overlap by half: the pen is never fully lifted, for about 40 slots
    # half lifted
    assert not np.any(by_time > 0.004) and np.sum(np.isclose(by_time, 0.0025)) >= 35
    # by strokes: one lift of about 20 slots at the mean of the two (from the plan's 30th slot),
    # the pen either down or fully lifted everywhere
    lifted = np.flatnonzero(np.isclose(by_strokes, 0.005))
    assert 19 <= lifted.size <= 21 and 29 <= lifted[0] <= 31
    assert np.all(np.diff(lifted) == 1)
    assert np.all(np.isclose(by_strokes, 0.0) | np.isclose(by_strokes, 0.005))


@pytest.mark.parametrize("strokes", ["strokes", "strokes_arc"])
def test_stroke_alignment_follows_the_commonest_pattern_of_strokes(strokes):
    # the best match never lifts the pen; the two others do, both from slot 50
    plan = _line_letters((None, 50, 50), strokes)
    lifted = np.flatnonzero(np.isclose(plan, 0.005))
    assert 19 <= lifted.size <= 21 and np.all(np.diff(lifted) == 1)
    # by time the pen-down letter is averaged in: a pen two thirds lifted, never fully
    assert not np.any(_line_letters((None, 50, 50), "time") > 0.004)


def test_a_short_horizon_still_starts_on_the_current_stroke():
    # one slot left: the plan's only target is the next point of the stroke (the observed pen
    # is at x = 9.6 mm, a slot is 0.5 mm), not a point of a later run
    for alignment in ("strokes", "strokes_arc", "time"):
        x = _line_letters((40,), alignment, horizon=1, axis=0)
        assert x.shape == (1,) and abs(x[0] - 0.0096) < 0.002, (alignment, x)
        assert _line_letters((40,), alignment, horizon=1).tolist() == [0.0]


@pytest.mark.parametrize("strokes", ["strokes", "strokes_arc"])
def test_stroke_alignment_of_a_letter_with_itself_is_its_remainder(letters, strokes):
    def fitted(alignment):
        config = TaskSpaceConfig(neighbours=1, alignment=alignment)
        return TaskSpaceCompletion(config).fit(letters, progress=False)

    episode = letters[2]
    switch = episode.length // 2
    prefix, horizon = episode.k[:, :switch], episode.length - switch
    plan = fitted(strokes).predict(prefix, episode.label, horizon)
    np.testing.assert_allclose(
        plan, fitted("time").predict(prefix, episode.label, horizon), atol=5e-3
    )
    if strokes == "strokes_arc":
        # one letter drawn at its own pace: the same fraction of the path is the same slot
        by_run_time = fitted("strokes").predict(prefix, episode.label, horizon)
        np.testing.assert_allclose(plan, by_run_time, atol=1e-9)
    with pytest.raises(ModeswitchError, match="alignment"):
        TaskSpaceConfig(alignment="arc")


def test_a_model_file_from_before_the_stroke_alignment_keeps_averaging_on_time(
    letters, model, tmp_path
):
    import json

    folder = save_predictor(model, tmp_path / "old")
    manifest = json.loads((folder / "model.json").read_text())
    del manifest["config"]["alignment"]
    del manifest["config"]["height_tolerance_m"]
    (folder / "model.json").write_text(json.dumps(manifest))
    old = load_predictor(folder).config
    assert old.alignment == "time" and old.height_tolerance_m is None
    new = load_predictor(save_predictor(model, tmp_path / "new")).config
    assert new.alignment == "strokes_arc" and new.height_tolerance_m == 0.002


def _pause_or_rise(height_tolerance_m, observed=1, slots=70):
    """Two letters with the same pen path, which stops at slot 60: the first lifts the pen from
    slot 62, the second rests until slot 80, then lifts. ``slots`` slots of letter ``observed``
    are observed (by default the pen resting); returns the plan's pen height for the rest."""
    x = np.r_[np.linspace(0.0, 0.03, 60), np.full(40, 0.03)]
    rising, resting = np.zeros(100), np.zeros(100)
    rising[62:] = 0.005
    resting[80:] = 0.005
    tips = [np.vstack([x, np.zeros(100), z]) for z in (rising, resting)]
    channels = tuple(f"q{i}" for i in range(1, 8))
    model = TaskSpaceCompletion(
        TaskSpaceConfig(neighbours=1, phase_candidates=99, height_tolerance_m=height_tolerance_m),
        kinematics=_PlaneKinematics(),
    )._set_bank(tips, np.zeros(2, dtype=int), ("a",), channels, 0.01)
    prefix = np.vstack([tips[observed][:, :slots], np.zeros((4, slots))])
    return model.predict(prefix, "a", 100 - slots)[2]


def test_the_pen_at_rest_is_matched_to_a_pen_at_rest_not_to_one_already_lifting(model):
    # a candidate's height is its letter's in the last slot before its cut
    c = model._candidates[0]
    heights = [model.tips_[j][2, m - 1] for j, m in zip(c.letter, c.cut, strict=True)]
    assert np.array_equal(c.height, heights)
    # the same pen path so far: only the pen's height tells the pause from the lift
    resting = _pause_or_rise(0.002)
    assert np.all(resting[:9] == 0.0) and np.all(resting[11:] == 0.005)
    # without the height the first letter (the earlier one, on a tie) is taken: lifted at once
    assert np.all(_pause_or_rise(None) == 0.005)
    # the height compared is the pen's in the last observed slot: the first letter seen up to
    # its first lifted slot goes on lifted, though the slot before it was still resting
    assert np.all(_pause_or_rise(0.002, observed=0, slots=63) == 0.005)
    with pytest.raises(ModeswitchError, match="height_tolerance_m"):
        TaskSpaceConfig(height_tolerance_m=0.0)
    for bad in ("2 mm", True, -0.002, float("nan"), float("inf")):
        with pytest.raises(ModeswitchError, match="height_tolerance_m"):
            TaskSpaceConfig(height_tolerance_m=bad)
    assert TaskSpaceConfig(height_tolerance_m=np.float32(0.002)).height_tolerance_m > 0


def _bowls(alignment):
    """Two letters: the same 30-slot lead-in along x, then the same half circle (radius 20 mm,
    centre (30 mm, 20 mm)) in 70 slots, one fast at first, the other fast at the end; 20 slots
    of the lead-in are observed. Returns the plan's distance from the centre on the half circle
    (its last 60 slots)."""
    lead = np.linspace(0.0, 0.03, 31)[:-1]
    tips = []
    for power in (0.5, 2.0):
        angle = np.pi * np.linspace(0.0, 1.0, 70) ** power - np.pi / 2
        x = np.r_[lead, 0.03 + 0.02 * np.cos(angle)]
        y = np.r_[np.zeros(30), 0.02 + 0.02 * np.sin(angle)]
        tips.append(np.vstack([x, y, np.zeros(100)]))
    channels = tuple(f"q{i}" for i in range(1, 8))
    model = TaskSpaceCompletion(
        TaskSpaceConfig(neighbours=2, alignment=alignment, phase_candidates=99),
        kinematics=_PlaneKinematics(),
    )._set_bank(tips, np.zeros(2, dtype=int), ("a",), channels, 0.01)
    prefix = np.vstack([tips[0][:, :20], np.zeros((4, 20))])
    plan = model.predict(prefix, "a", 80)
    return np.hypot(plan[0, 20:] - 0.03, plan[1, 20:] - 0.02)


def test_equal_arc_alignment_averages_a_bowl_drawn_at_two_speeds_point_by_point():
    # at equal times the two letters are at different points of the half circle: their mean
    # cuts the bowl short by millimetres; at equal fractions of the path it stays on the circle
    # (within the bank's low-pass over 3 slots, which rounds the fast end of the second letter)
    assert np.min(_bowls("strokes")) < 0.016
    assert np.all(np.abs(_bowls("strokes_arc") - 0.02) < 1e-3)
