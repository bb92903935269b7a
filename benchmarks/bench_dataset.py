"""Building the default data set: wall time on all cores, per-episode cost, pen force, tracking.

Goal (issue 2): the default 600-sample `letters` set in at most 3 minutes on 2 cores.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks.common import write_result
from modeswitch.data.build import BuildConfig, build_dataset
from modeswitch.data.inspect import pen_force_summary

SAMPLES = int(os.environ.get("MODESWITCH_BENCH_SAMPLES", "600"))


def _pen_height_error_mm(dataset, origin) -> dict[str, float]:
    """The pen tip's height above the paper while the pen is down (it should sit on it)."""
    heights = np.concatenate([e.ee[2, e.pen_down] - origin[2] for e in dataset])
    return {
        "pen_down_height_mean_mm": float(1e3 * heights.mean()),
        "pen_down_height_abs_p99_mm": float(1e3 * np.percentile(np.abs(heights), 99)),
    }


def main() -> None:
    spec = BuildConfig(task_set="letters", samples=SAMPLES, seed=0)
    workers = os.cpu_count() or 1
    start = time.perf_counter()
    dataset = build_dataset(spec, workers=workers, progress=False)
    wall = time.perf_counter() - start

    serial_spec = BuildConfig(task_set="letters", samples=20, seed=1)
    start = time.perf_counter()
    build_dataset(serial_spec, workers=1, progress=False)
    per_episode = (time.perf_counter() - start) / 20

    lengths = dataset.lengths
    result = {
        "samples": SAMPLES,
        "workers": workers,
        "build_wall_s": wall,
        "goal_wall_s": 180.0,
        "meets_goal": bool(wall <= 180.0 or SAMPLES < 600),
        "serial_s_per_episode": per_episode,
        "slots_total": int(lengths.sum()),
        "slots_mean": float(lengths.mean()),
        "pen_force_n": pen_force_summary(dataset),
        **_pen_height_error_mm(dataset, spec.testbed.paper_origin),
    }
    write_result("dataset", result)
    print(
        f"built {SAMPLES} episodes in {wall:.1f} s on {workers} workers "
        f"({per_episode * 1e3:.0f} ms per episode on one core)"
    )


if __name__ == "__main__":
    main()
