"""Does autonomy finish the task? Closed-loop completions judged by both success criteria.

For the held-out episodes, each completion method (the paper's joint-space LSTM, the task-space
completion) finishes each letter from each observation length on the simulated Panda, with the
right intention given and the remaining duration estimated; ``task`` and ``strict``
(docs/trajectory.md) judge every execution. Beside them:

- the floor of ``strict``: a second human (``data.build.second_human``: the same past, the
  same writer, fresh randomness in the future) executed the same way, judged the same way;
- a robot that does nothing (the pen lifted at the hand-over): what each criterion credits
  at high observation lengths, where little of the letter is left;
- the calibration of ``task`` on held-out letters: genuine, carrying an operator slip, finished
  as another class;
- the default method's curves with the recogniser's intention (its out-of-fold belief at the
  switch) instead of the right one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from tqdm import tqdm

from modeswitch.data import Dataset, Episode
from modeswitch.data.build import second_human
from modeswitch.errors import ModeswitchError
from modeswitch.parallel import map_jobs
from modeswitch.runtime.operators import OperatorSkill, slip
from modeswitch.switching.rules import SwitchRules
from modeswitch.testbed.panda import PandaKinematics, PandaWriter, TestbedConfig
from modeswitch.trajectory.criteria import LetterJudge, calibration_table, swapped_letters
from modeswitch.trajectory.evaluate import prefix_length
from modeswitch.trajectory.execution import (
    Execution,
    closed_loop_outcomes,
    failure_table,
    nearest_template_classifier,
    panda_executor,
    strict_judge,
    task_judge,
    verdict,
)
from modeswitch.trajectory.ink import Ink
from modeswitch.trajectory.metrics import duration_error
from modeswitch.trajectory.replan import Replan

SWAP_FRACTIONS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7)
SECOND_HUMAN = "second_human"
PEN_LIFTED = "pen_lifted"
REFERENCES = (SECOND_HUMAN, PEN_LIFTED)


def checked_references(references: Sequence[str], where: str) -> tuple[str, ...]:
    """The reference runs in REFERENCES' order, once each; a ModeswitchError naming ``where``
    unless they hold the second human (the floor of strict) and nothing unknown."""
    given = list(references)
    if SECOND_HUMAN not in given or set(given) - set(REFERENCES):
        raise ModeswitchError(
            f"{where}: expected {SECOND_HUMAN!r} (the floor of strict) and any of "
            f"{list(REFERENCES)}, got {given}"
        )
    return tuple(r for r in REFERENCES if r in given)


@dataclass(frozen=True)
class CompletionStudy:
    """What to run: held-out episodes and observation lengths, the seed of the calibration
    draws."""

    episodes: np.ndarray
    observation_pct: tuple[int, ...]
    seed: int = 0


def episode_ink(episode: Episode) -> Ink:
    return Ink.from_path(episode.ee, episode.pen_down)


def fit_letter_judge(train: Dataset) -> LetterJudge:
    """The ``task`` criterion fitted on the training episodes' complete letters."""
    return LetterJudge().fit([episode_ink(e) for e in train], [e.label for e in train])


def calibrate(judge: LetterJudge, held_out: Dataset, seed: int) -> dict[str, Any]:
    """The calibration table on held-out letters (genuine, slipped, swapped)."""
    inks = [episode_ink(e) for e in held_out]
    labels = [e.label for e in held_out]
    skill = OperatorSkill(rho=0.0)
    errors = skill.draw(held_out.episodes, np.random.default_rng([seed, 1]))
    slipped = [
        Ink.from_path(slip(e, held_out.channels, errors[j], skill)[1], e.pen_down)
        for j, e in enumerate(held_out)
    ]
    swapped = swapped_letters(inks, labels, SWAP_FRACTIONS, np.random.default_rng([seed, 2]))
    table = calibration_table(judge, (inks, labels), (slipped, labels), swapped)
    return {**table, "swap_fractions": list(SWAP_FRACTIONS)}


class SecondHuman:
    """A 'predictor' that knows the future's distribution: it completes an episode with a
    second human's remainder (``data.build.second_human``), executed like a completion."""

    name = SECOND_HUMAN
    channels_ = tuple(f"q{i}" for i in range(1, 8))

    def __init__(self, dataset: Dataset, kinematics: PandaKinematics) -> None:
        self.dataset, self.kinematics = dataset, kinematics

    def joint_remainder(self, episode: Episode, switch: int) -> np.ndarray:
        reference = second_human(episode, switch, metadata=self.dataset.metadata)
        # pressed as the recorder presses the whole reference, then cut at the switch
        tips = self.kinematics.paper_to_tip_commands(reference.xyz, reference.pen_down)
        rows = self.dataset.channel_rows(self.channels_, "the second human")
        return self.kinematics.joint_path(tips[:, switch:], episode.k[rows, switch - 1])


def pen_lifted_remainder(
    episode: Episode,
    switch: int,
    channels: Sequence[str],
    kinematics: PandaKinematics,
    lift_m: float = 0.01,
) -> np.ndarray:
    """The robot that does nothing: it lifts the pen off the paper at the hand-over and holds it
    there for the rest of the episode's slots."""
    rows = [list(channels).index(f"q{i}") for i in range(1, 8)]
    q = episode.k[rows, switch - 1]
    tip = kinematics.tip_path(q[:, None])[:, 0]
    remaining = episode.length - switch
    rise = np.clip(np.arange(1, remaining + 1) / 20.0, 0.0, 1.0)
    tips = tip[:, None] + np.outer([0.0, 0.0, lift_m], rise * rise * (3 - 2 * rise))
    return kinematics.joint_path(tips, q)


def _reference_rows(
    kind: str,
    dataset: Dataset,
    study: CompletionStudy,
    judges: dict[str, Any],
    writer: PandaWriter,
    kinematics: PandaKinematics,
    progress: bool,
) -> list[dict[str, Any]]:
    """The rows of a reference run: the second human, or the pen lifted at the hand-over."""
    human = SecondHuman(dataset, kinematics)
    execute = panda_executor(writer, dataset.channels)
    rows = []
    cases = [(p, int(i)) for p in study.observation_pct for i in study.episodes]
    for pct, i in tqdm(cases, desc=kind.replace("_", " "), unit="run", disable=not progress):
        episode = dataset.episodes[i]
        switch = prefix_length(episode.length, pct / 100)
        remainder = (
            human.joint_remainder(episode, switch)
            if kind == SECOND_HUMAN
            else pen_lifted_remainder(episode, switch, dataset.channels, kinematics)
        )
        execution: Execution = execute(episode, switch, remainder, human.channels_)
        rows.append(
            {
                "episode": i,
                "observation_pct": pct,
                "intention": episode.label,
                **{
                    name: verdict(judge(episode, switch, execution))
                    for name, judge in judges.items()
                },
            }
        )
    return rows


def recognised_intentions(
    beliefs: Sequence[np.ndarray], dataset: Dataset, study: CompletionStudy
) -> dict[tuple[int, int], str]:
    """The recogniser's intention at each switch: the argmax of its belief in the last observed
    slot (``beliefs[i]`` (T_i, K), out of fold)."""
    out = {}
    for i in study.episodes:
        episode = dataset.episodes[int(i)]
        for pct in study.observation_pct:
            switch = prefix_length(episode.length, pct / 100)
            out[(int(i), int(pct))] = dataset.classes[int(np.argmax(beliefs[int(i)][switch - 1]))]
    return out


def _job(args: tuple[Any, ...]) -> list[dict[str, Any]]:
    """One worker's share: a method's completions (or the second human's), judged."""
    kind, predictor, dataset, study, judge_letters, train_idx, intentions, replans, progress = args
    classifier = nearest_template_classifier(dataset.subset(train_idx))
    judges = {"task": task_judge(judge_letters), "strict": strict_judge(classifier)}
    testbed = TestbedConfig.of_dataset(dataset)
    with PandaWriter(testbed) as writer:
        if kind in (SECOND_HUMAN, PEN_LIFTED):
            kinematics = PandaKinematics(testbed)
            try:
                return _reference_rows(kind, dataset, study, judges, writer, kinematics, progress)
            finally:
                kinematics.close()
        return closed_loop_outcomes(
            predictor,
            dataset,
            panda_executor(writer, dataset.channels),
            judges,
            indices=study.episodes,
            observation_pct=study.observation_pct,
            intentions=intentions,
            replans=replans,
            progress=progress,
        )


def replan_schedules(
    beliefs: Sequence[np.ndarray], dataset: Dataset, study: CompletionStudy, margin: float = 0.0
) -> tuple[dict[tuple[int, int], str], dict[tuple[int, int], list[Replan]]]:
    """What the runtime's re-planning protocol does at each switch of the study: the intention
    switched on (the leading belief in the last observed slot) and the re-plans that follow,
    wherever error detection (``SwitchRules.detection_fires`` with ``margin``) fires on the
    out-of-fold beliefs of the slots after it (``beliefs[i]`` (T_i, K))."""
    rules = SwitchRules(reference_length=1.0, detection_margin=margin, on_detection="replan")
    intentions, replans = {}, {}
    for i in study.episodes:
        episode, b = dataset.episodes[int(i)], np.asarray(beliefs[int(i)])
        for pct in study.observation_pct:
            switch = prefix_length(episode.length, pct / 100)
            current, schedule = int(np.argmax(b[switch - 1])), []
            for t in range(switch, min(episode.length, b.shape[0])):
                fires = rules.detection_fires(b[t][None, :], np.array([current]), np.array([True]))
                if fires[0]:
                    current = int(np.argmax(b[t]))
                    schedule.append(Replan(t - switch, dataset.classes[current]))
            intentions[(int(i), int(pct))] = dataset.classes[int(np.argmax(b[switch - 1]))]
            replans[(int(i), int(pct))] = schedule
    return intentions, replans


def final_intention(row: dict[str, Any]) -> str:
    """The intention a judged row's task ended on: its last re-plan's, else the switch's."""
    return row["replans"][-1][1] if row.get("replans") else row["intention"]


def run_completions(
    dataset: Dataset,
    train_idx: np.ndarray,
    predictors: dict[str, Any],
    study: CompletionStudy,
    beliefs: Sequence[np.ndarray] | None,
    default: str,
    workers: int = 2,
    progress: bool = True,
    replan_margin: float = 0.0,
    references: Sequence[str] = REFERENCES,
) -> tuple[dict[str, Any], dict[str, list[dict[str, Any]]]]:
    """Every method's curves under both criteria, the ``references`` (the second-human floor; a
    pen lifted at the hand-over: what the criteria credit a robot that does nothing with), the
    calibration and the ``default`` method with the recognised intention. The default is fixed
    in advance, not picked on these held-out letters (that would bias its curve, which the
    agent trains on); ``default_is_best`` says whether these letters agree (lowest mean ``task``
    failure from 50 % observed). Returns the summary for results.json and every judged row, by
    run."""
    if default not in predictors:
        raise ModeswitchError(
            f"the default completion {default!r} is not one of the methods {list(predictors)}"
        )
    references = checked_references(references, "run_completions references")
    judge = fit_letter_judge(dataset.subset(train_idx))
    calibration = calibrate(judge, dataset.subset(study.episodes), study.seed)
    runs = {**predictors, **{name: None for name in references}}
    # one job per (run, observation length), the reruns with the recognised intention after
    # them, all in one batch: the workers stay busy to the end
    jobs = {
        (name, pct): (
            name,
            p,
            dataset,
            replace(study, observation_pct=(pct,)),
            judge,
            train_idx,
            None,
            None,
            False,
        )
        for name, p in runs.items()
        for pct in study.observation_pct
    }
    schedules: dict[str, tuple[dict[tuple[int, int], str], dict[tuple[int, int], Any]]] = {}
    if beliefs is not None:
        schedules[f"{default}_recognised_intention"] = (
            recognised_intentions(beliefs, dataset, study),
            {},
        )
        schedules[f"{default}_replanned"] = replan_schedules(beliefs, dataset, study, replan_margin)
    for run, (intentions, replans) in schedules.items():
        base = (default, predictors[default], dataset, study, judge, train_idx)
        for pct, args in _rerun_jobs(base, intentions, replans).items():
            jobs[(run, pct)] = args
    done = _run_jobs(jobs, workers, progress)
    rows = {name: [r for pct in study.observation_pct for r in done[(name, pct)]] for name in runs}
    tables = {
        c: {name: failure_table(r, c) for name, r in rows.items()} for c in ("task", "strict")
    }
    best = min(predictors, key=lambda name: _late_failure(tables["task"][name]))
    summary: dict[str, Any] = {
        "default_method": default,
        "default_is_best": best == default,
        "methods": list(predictors),
        "criterion": "task",
        "episodes": len(study.episodes),
        "calibration": calibration,
        **tables,
        "duration_mae_pct_of_remaining": {
            name: duration_errors(p, dataset, study) for name, p in predictors.items()
        },
        "judge": {
            "thresholds": judge.thresholds_,
            "slip_threshold": judge.slip_threshold_,  # null without the change-point test
            "neighbours": judge.neighbours_,
            "criterion": vars(judge.criterion),
        },
    }
    if beliefs is not None:
        reruns = {
            run: [r for (name, _), found in done.items() if name == run for r in found]
            for run in schedules
        }
        recognised, replanned = (_with_reruns(rows[default], reruns[run]) for run in schedules)
        rows[f"{default}_recognised_intention"] = recognised
        rows[f"{default}_replanned"] = replanned
        ended_right = [r for r in replanned if final_intention(r) == r["intention_right"]]
        for c in ("task", "strict"):
            summary[f"{c}_recognised_intention"] = {default: failure_table(recognised, c)}
            summary[f"{c}_replanned"] = {default: failure_table(replanned, c)}
            summary[f"{c}_replanned_ended_right"] = {default: failure_table(ended_right, c)}
        summary["replanned_ended_right"] = len(ended_right) / max(len(replanned), 1)
    return summary, rows


def _rerun_jobs(
    base: tuple[Any, ...],
    intentions: dict[tuple[int, int], str],
    replans: dict[tuple[int, int], list[Replan]],
) -> dict[int, tuple[Any, ...]]:
    """The jobs, one per observation length, that run the default method again with the
    recogniser's intention (and, re-planning, its re-plans): where it is the right one and
    nothing is re-planned the completion is the same as with the right intention given, so
    only the others are executed. ``base``: (kind, predictor, data set, study, judge, training
    indices)."""
    kind, predictor, dataset, study, judge, train_idx = base
    jobs = {}
    for pct in study.observation_pct:
        episodes = np.array(
            [
                int(i)
                for i in study.episodes
                if intentions[(int(i), int(pct))] != dataset.episodes[int(i)].label
                or replans.get((int(i), int(pct)))
            ],
            dtype=np.int64,
        )
        if episodes.size:
            jobs[int(pct)] = (
                kind,
                predictor,
                dataset,
                CompletionStudy(episodes, (pct,), study.seed),
                judge,
                train_idx,
                intentions,
                replans,
                False,
            )
    return jobs


def _with_reruns(right: list[dict[str, Any]], redone: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with the right intention given, those run again (``_rerun_jobs``) replaced by
    their reruns; each row keeps the right intention in ``intention_right``."""
    by_case = {(r["episode"], r["observation_pct"]): r for r in redone}
    return [
        {**by_case.get((r["episode"], r["observation_pct"]), r), "intention_right": r["intention"]}
        for r in right
    ]


def duration_errors(predictor: Any, dataset: Dataset, study: CompletionStudy) -> list[float]:
    """The predictor's remaining-duration error (mean absolute, % of the true remaining time)
    per observation length of the study."""
    episodes = [dataset.episodes[int(i)] for i in study.episodes]
    out = []
    for pct in study.observation_pct:
        cuts = [prefix_length(e.length, pct / 100) for e in episodes]
        estimated = predictor.estimate_horizon(
            [e.k[:, :c] for e, c in zip(episodes, cuts, strict=True)], [e.label for e in episodes]
        )
        error = duration_error(
            estimated,
            np.array([e.length - c for e, c in zip(episodes, cuts, strict=True)]),
            np.array([e.length for e in episodes]),
        )
        out.append(round(error["mae_pct_of_remaining"], 3))
    return out


def _late_failure(table: dict[str, Any]) -> float:
    """Mean failure rate from 50 % observed on (where the paper evaluates completions)."""
    rates = [
        r for p, r in zip(table["observation_pct"], table["failure_rate"], strict=True) if p >= 50
    ]
    return float(np.mean(rates)) if rates else float(np.mean(table["failure_rate"]))


def _run_jobs(
    jobs: dict[Any, tuple[Any, ...]], workers: int, progress: bool
) -> dict[Any, list[dict[str, Any]]]:
    names = list(jobs)
    rows = map_jobs(
        _job, [jobs[n] for n in names], workers, "closed-loop completions", "job", progress
    )
    return dict(zip(names, rows, strict=True))
