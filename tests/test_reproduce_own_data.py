"""The documented "your own data" path end to end: CSV recordings without joint angles or pen
path, imported, then the whole pipeline (no trajectory stage, no sessions)."""

from __future__ import annotations

import numpy as np

from modeswitch.cli import main
from modeswitch.experiments import reproduce as rep


def write_recordings(root, per_class: int = 8, slots: int = 40) -> None:
    rng = np.random.default_rng(0)
    for label, slope in (("up", 1.0), ("down", -1.0)):
        for i in range(per_class):
            folder = root / label
            folder.mkdir(parents=True, exist_ok=True)
            x = slope * np.linspace(0, 1, slots) + 0.05 * rng.standard_normal(slots)
            y = np.cumsum(0.05 * rng.standard_normal(slots))
            lines = ["time,x,y"] + [f"{0.01 * t:.2f},{x[t]:.5f},{y[t]:.5f}" for t in range(slots)]
            (folder / f"{i}.csv").write_text("\n".join(lines) + "\n")


def test_reproduce_on_imported_recordings_without_a_robot(tmp_path):
    write_recordings(tmp_path / "rec")
    data = tmp_path / "mine.npz"
    assert main(["dataset", "import", str(tmp_path / "rec"), "--out", str(data)]) == 0
    results = rep.reproduce("tiny", tmp_path / "run", data=data, progress=False)
    assert results["trajectory"] is None and results["sessions"] is None
    assert results["agent_other_mapping"] is None
    assert set(results["agent"]["policies"]) >= {"dqn", "conventional", "oracle"}
    page = (tmp_path / "run" / "report.html").read_text()
    assert "No closed-loop sessions ran" in page
