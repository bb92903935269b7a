"""The robot of the sessions: a whole task's joint targets executed on the PyBullet Panda."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from modeswitch.data import Dataset, Episode, joint_rows
from modeswitch.runtime.session_setup import SessionError
from modeswitch.testbed.panda_model import TestbedConfig
from modeswitch.trajectory.execution import Execution


class PandaSessionExecutor:
    """Executes a whole task's joint targets on the PyBullet Panda from the episode's recorded
    start state, on ``testbed`` (the default Panda when None; ``for_dataset`` takes the one that
    recorded the data set); contact is a pen-paper normal force above ``contact_threshold_n``.
    The writer is created on first use, so the object can be sent to worker processes."""

    def __init__(
        self,
        channels: Sequence[str],
        contact_threshold_n: float = 0.5,
        testbed: TestbedConfig | None = None,
    ) -> None:
        self.channels = tuple(channels)
        self.q_rows, self.v_rows = joint_rows(self.channels, "q"), joint_rows(self.channels, "v")
        if self.q_rows is None or len(self.q_rows) != 7:
            raise SessionError(
                f"the Panda executor needs channels q1..q7, got {list(self.channels)}"
            )
        self.contact_threshold_n = contact_threshold_n
        self.testbed = testbed
        self._writer: Any = None

    @classmethod
    def for_dataset(
        cls, dataset: Dataset, contact_threshold_n: float = 0.5
    ) -> PandaSessionExecutor:
        """An executor on the testbed that recorded ``dataset`` (its metadata's)."""
        testbed = TestbedConfig.of_dataset(dataset)
        return cls(dataset.channels, contact_threshold_n, testbed)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_writer": None}

    def __call__(self, episode: Episode, q_targets: np.ndarray) -> Execution:
        if self._writer is None:
            from modeswitch.testbed.panda import PandaWriter

            self._writer = PandaWriter(self.testbed)
        q_start = episode.k[self.q_rows, 0]
        v_start = episode.k[self.v_rows, 0] if self.v_rows else np.zeros(7)
        record = self._writer.execute(q_start, v_start, np.asarray(q_targets))
        return Execution.from_recording(record, self.contact_threshold_n)
