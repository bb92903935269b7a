"""Build a data set by letting operator models write with the simulated Panda.

Each episode is simulated in a fresh PyBullet world from its own seed, so an episode's arrays
depend only on (task set, seed, episode index), not on which worker process ran it. Inside
``parallel.backend("ray")`` the episodes are Ray tasks of ``RAY_EPISODES_PER_TASK`` episodes each
(one PyBullet writer per task), so the build spreads over a cluster like the later stages.
"""

from __future__ import annotations

import math
import multiprocessing
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch import __version__
from modeswitch.data.format import FORMAT_VERSION, PANDA_CHANNELS, PANDA_UNITS, Dataset, Episode
from modeswitch.errors import ModeswitchError, renamed_names
from modeswitch.parallel import RAY, current_backend, iterate_jobs
from modeswitch.testbed.panda import PandaWriter, TestbedConfig

TASK_SETS = ("letters", "lasa")
DEFAULT_SAMPLES = {"letters": 600}
LASA_DEMOS_PER_SHAPE = 7
# About 25 s of simulation a task here: far above Ray's per-task cost, and 24 tasks for the
# 600 letters, enough to spread over many machines.
RAY_EPISODES_PER_TASK = 25


@dataclass(frozen=True)
class BuildConfig:
    """What to build: the task set, how many episodes, the seed and the testbed parameters."""

    task_set: str = "letters"
    samples: int | None = None
    seed: int = 0
    lasa_shapes: tuple[str, ...] | None = None
    lasa_augment: int = 0
    testbed: TestbedConfig = field(default_factory=TestbedConfig)

    def __post_init__(self) -> None:
        if self.task_set not in TASK_SETS:
            raise ModeswitchError(
                f"task set {self.task_set!r} is unknown; expected one of {', '.join(TASK_SETS)}"
            )
        if self.samples is not None and self.samples < 1:
            raise ModeswitchError(f"samples must be at least 1, got {self.samples}")
        if self.lasa_augment < 0:
            raise ModeswitchError(f"augment must be 0 or more, got {self.lasa_augment}")


@dataclass(frozen=True)
class _Job:
    index: int
    label: str
    seed: int
    demo: int  # LASA demonstration index, -1 for synthetic letters
    augmented: bool
    spec: BuildConfig


def letters_jobs(spec: BuildConfig) -> list[_Job]:
    from modeswitch.testbed.handwriting import LETTERS

    n = spec.samples or DEFAULT_SAMPLES["letters"]
    return [
        _Job(i, LETTERS[i % len(LETTERS)], _episode_seed(spec.seed, i), -1, False, spec)
        for i in range(n)
    ]


def lasa_jobs(spec: BuildConfig) -> list[_Job]:
    from modeswitch.testbed.lasa import DEFAULT_LASA_SHAPES, lasa_shapes

    shapes = spec.lasa_shapes or DEFAULT_LASA_SHAPES
    unknown = sorted(set(shapes) - set(lasa_shapes()))
    if unknown:
        raise ModeswitchError(
            f"unknown LASA shape(s) {unknown}; available: {', '.join(lasa_shapes())}"
        )
    copies = 1 + spec.lasa_augment
    if spec.samples is not None:
        copies = max(copies, math.ceil(spec.samples / (len(shapes) * LASA_DEMOS_PER_SHAPE)))
    jobs = []
    for copy in range(copies):
        for demo in range(LASA_DEMOS_PER_SHAPE):
            for shape in shapes:
                i = len(jobs)
                jobs.append(_Job(i, shape, _episode_seed(spec.seed, i), demo, copy > 0, spec))
    return jobs[: spec.samples] if spec.samples is not None else jobs


def _episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


_WRITER: PandaWriter | None = None


def _writer(config: TestbedConfig) -> PandaWriter:
    global _WRITER
    if _WRITER is None or _WRITER.config != config:
        _WRITER = PandaWriter(config)
    return _WRITER


def simulate_job(job: _Job) -> Episode:
    """Run one episode: the operator model's reference, followed by the simulated Panda."""
    spec = job.spec
    rng = np.random.default_rng(job.seed)
    slot = spec.testbed.slot_period_s
    if spec.task_set == "letters":
        from modeswitch.testbed.handwriting import letter_reference
        from modeswitch.testbed.operators import sample_style

        reference = letter_reference(job.label, rng, sample_style(rng), slot_period_s=slot)
    else:
        from modeswitch.testbed.lasa import lasa_reference

        reference = lasa_reference(
            job.label,
            job.demo,
            rng if job.augmented else None,
            slot_period_s=slot,
            augment=job.augmented,
        )
    recording = _writer(spec.testbed).write(reference.t, reference.xyz, reference.pen_down)
    return Episode(
        label=job.label,
        k=recording.channels(),
        t=recording.t,
        slot_period_s=slot,
        ee=recording.tip.T.copy(),
        pen_down=recording.pen_down.copy(),
        operator=reference.operator,
        seed=job.seed,
    )


def simulate_jobs(jobs: Sequence[_Job]) -> list[Episode]:
    """One Ray task's episodes, in order."""
    return [simulate_job(job) for job in jobs]


def _run_jobs(jobs: Sequence[_Job], workers: int, progress: bool) -> Iterator[Episode]:
    desc = f"simulating {jobs[0].spec.task_set}"
    bar = tqdm(total=len(jobs), desc=desc, unit="episode", disable=not progress)
    if current_backend() == RAY:
        chunks = [
            jobs[i : i + RAY_EPISODES_PER_TASK] for i in range(0, len(jobs), RAY_EPISODES_PER_TASK)
        ]
        for episodes in iterate_jobs(simulate_jobs, chunks, 1, desc, progress=False):
            for episode in episodes:
                yield _writable(episode)
                bar.update()
        bar.close()
        return
    if workers <= 1:
        for job in jobs:
            yield simulate_job(job)
            bar.update()
    else:
        context = multiprocessing.get_context("fork")
        with context.Pool(workers) as pool:
            for episode in pool.imap(simulate_job, jobs, chunksize=4):
                yield episode
                bar.update()
    bar.close()


def _writable(episode: Episode) -> Episode:
    """An episode with arrays of its own: those Ray hands back are read-only views."""
    arrays = {
        name: None if getattr(episode, name) is None else getattr(episode, name).copy()
        for name in ("k", "t", "ee", "pen_down")
    }
    return replace(episode, **arrays)


def build_dataset(spec: BuildConfig, workers: int | None = None, progress: bool = True) -> Dataset:
    """Simulate every episode of ``spec`` (on ``workers`` processes, default: all cores)."""
    jobs = letters_jobs(spec) if spec.task_set == "letters" else lasa_jobs(spec)
    workers = min(workers or os.cpu_count() or 1, len(jobs))
    episodes = list(_run_jobs(jobs, workers, progress))
    classes = tuple(sorted({job.label for job in jobs}))
    return Dataset(episodes, PANDA_CHANNELS, classes, build_metadata(spec, len(episodes)))


def build_metadata(spec: BuildConfig, n_episodes: int) -> dict[str, Any]:
    return {
        "task_set": spec.task_set,
        "seed": spec.seed,
        "episodes": n_episodes,
        "source": "modeswitch simulated testbed (PyBullet Franka Panda, spring-loaded pen)",
        "generator": f"modeswitch {__version__}",
        "format_version": FORMAT_VERSION,
        "units": PANDA_UNITS,
        "ee_frame": "world, metres; the paper lies at testbed.paper_origin, x right, y up the page",
        "force_frame": "tool wrench on the flange in the hand frame (z along the pen, down)",
        "lasa_shapes": list(spec.lasa_shapes) if spec.lasa_shapes else None,
        "lasa_augment": spec.lasa_augment,
        "testbed": asdict(spec.testbed),
    }


def second_human(
    episode: Episode, switch_slot: int, variant: int = 1, metadata: dict[str, Any] | None = None
) -> Any:
    """The reference a second human of the same writer would have followed: identical to the
    one that recorded ``episode`` before ``switch_slot``, the same letter written on with fresh
    randomness from there (``testbed.handwriting.letter_continuation``; ``variant`` seeds it).

    Only letters built by this testbed can be regenerated: the episode's seed and operator
    profile must reproduce it (checked against the recorded operator's name).
    """
    from modeswitch.testbed.handwriting import LETTERS, letter_continuation, letter_reference
    from modeswitch.testbed.operators import sample_style

    if metadata is not None and metadata.get("task_set") != "letters":
        raise ModeswitchError(
            "a second human can only be regenerated for the simulated letters "
            f"(task set {metadata.get('task_set')!r})"
        )
    if episode.label not in LETTERS or episode.seed < 0:
        raise ModeswitchError(
            f"episode {episode.label!r} (seed {episode.seed}) was not written by "
            "the simulated testbed; no second human can be regenerated"
        )
    rng = np.random.default_rng(episode.seed)
    profile = sample_style(rng)
    if profile.name != episode.operator:
        raise ModeswitchError(
            f"seed {episode.seed} gives operator {profile.name!r}, but the "
            f"episode was written by {episode.operator!r}: not this testbed's"
        )
    state = rng.bit_generator.state
    original = letter_reference(episode.label, rng, profile, slot_period_s=episode.slot_period_s)
    if original.slots != episode.length:
        raise ModeswitchError(
            f"seed {episode.seed} regenerates a {original.slots}-slot "
            f"{episode.label!r}, but the episode has {episode.length} slots: "
            "it was written by another version of the testbed"
        )
    rng.bit_generator.state = state
    future = np.random.default_rng([episode.seed, int(variant)])
    return letter_continuation(
        episode.label, rng, profile, switch_slot, future, slot_period_s=episode.slot_period_s
    )


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"BuildSpec": "BuildConfig"})
