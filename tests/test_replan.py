"""Re-planning from the robot's own path: the schedule the closed-loop completions measure and the
plan they execute."""

from __future__ import annotations

import numpy as np
import pytest

from modeswitch.data import Dataset, Episode
from modeswitch.errors import ModeswitchError
from modeswitch.experiments.completions import CompletionStudy, final_intention, replan_schedules
from modeswitch.trajectory.replan import Replan, own_commands, replanned_plan

CHANNELS = (*(f"{p}{i}" for p in "qva" for i in range(1, 8)), "f")


class Ramp:
    """Continues each joint at its last rate; records the labels it was asked for."""

    channels_ = tuple(f"q{i}" for i in range(1, 8))

    def __init__(self, horizon: int = 10) -> None:
        self.horizon, self.asked = horizon, []

    def predict_many(self, prefixes, labels, horizons=None):
        self.asked.extend((p.shape[1], label) for p, label in zip(prefixes, labels, strict=True))
        return [
            p[:7, -1:] + (p[:7, -1:] - p[:7, -2:-1]) * np.arange(1, self.horizon + 1)
            for p in prefixes
        ]


def prefix(length: int = 6) -> np.ndarray:
    k = np.zeros((len(CHANNELS), length))
    k[:7] = np.linspace(0.0, 0.5, length)
    k[7:14] = 0.1
    k[-1] = 2.0
    return k


def test_own_commands_carry_the_targets_their_rates_and_the_held_channels():
    q = np.tile(np.array([0.6, 0.8, 1.1]), (7, 1))
    own = own_commands(prefix(), q, CHANNELS, 0.1)
    assert np.allclose(own[:7], q)
    assert np.allclose(own[7:14], np.array([1.0, 2.0, 3.0]))  # from the last received q, 0.5
    assert np.allclose(own[14:21], np.array([9.0, 10.0, 10.0]))  # from the last received v, 0.1
    assert np.all(own[-1] == 2.0)
    with pytest.raises(ModeswitchError, match="joints"):
        own_commands(prefix(), q[:3], CHANNELS, 0.1)


def test_a_replanned_plan_follows_each_plan_until_the_next_and_holds_a_finished_one():
    ramp = Ramp(horizon=4)
    plan = replanned_plan(ramp, prefix(), "c", [Replan(2, "a"), Replan(9, "d")], CHANNELS, 0.1)
    # c's first 2 slots, then a's plan (4 slots, its end held to offset 9), then d's 4
    assert plan.shape == (7, 13)
    assert ramp.asked == [(6, "c"), (8, "a"), (15, "d")]
    step = 0.1  # the prefix's slope per slot
    assert np.allclose(plan[0, :6], 0.5 + step * np.arange(1, 7))
    assert np.allclose(plan[0, 6:9], plan[0, 5])  # a's plan ended: held
    assert np.allclose(plan[0, 9:], plan[0, 5])  # d's from a standing robot: standing
    assert np.array_equal(replanned_plan(Ramp(4), prefix(), "c", [], CHANNELS, 0.1).shape, (7, 4))


def test_schedules_follow_error_detection_on_the_beliefs_after_the_switch():
    episodes = [
        Episode(label, np.zeros((len(CHANNELS), 20)), np.arange(20) * 0.01, 0.01)
        for label in ("a", "c")
    ]
    dataset = Dataset(episodes, CHANNELS, ("a", "c", "d"))
    lead_c_then_a = np.tile([0.2, 0.7, 0.1], (20, 1))
    lead_c_then_a[12:] = [0.7, 0.2, 0.1]
    steady_c = np.tile([0.1, 0.8, 0.1], (20, 1))
    study = CompletionStudy(np.array([0, 1]), (50,))
    intentions, replans = replan_schedules([lead_c_then_a, steady_c], dataset, study)
    assert intentions == {(0, 50): "c", (1, 50): "c"}
    # switched after 10 slots: the belief moves at slot 12, after 2 autonomous slots
    assert replans == {(0, 50): [Replan(2, "a")], (1, 50): []}
    assert final_intention({"intention": "c", "replans": [[2, "a"]]}) == "a"
    assert final_intention({"intention": "c", "replans": []}) == "c"


def test_a_replan_off_a_wrong_intention_is_its_detection():
    from types import SimpleNamespace

    from modeswitch.runtime.pipeline import RuntimeEvent
    from modeswitch.runtime.session import detection_delays

    intention = np.array([-1] * 4 + [2] * 5 + [0] * 5 + [1] * 6)  # c, then a, then b
    events = [RuntimeEvent(0, 4, "switch", ""), RuntimeEvent(0, 9, "replan", "")]
    events.append(RuntimeEvent(0, 14, "replan", ""))
    result = SimpleNamespace(events=events, intention=intention)
    report = SimpleNamespace(episodes=[SimpleNamespace(label="a")], classes=("a", "b", "c"))
    delays, undetected, wrong = detection_delays(report, SimpleNamespace(results=[result]))
    # the wrong c is caught by the re-plan to a after 5 slots; the re-plan to b is never caught
    assert (delays, undetected, wrong) == ([5], 1, 2)
