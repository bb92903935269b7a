"""Cross-validated RRMSE of trajectory predictors and the eps_t(x) curve of the ``rrmse`` mapping.

Folds are by episode, stratified by class and seeded. For each fold every method is fitted on the
training episodes and measured at each observation length x (a prefix of round(x T) slots, at
least 2 and at most T - 1): training RRMSE on the training episodes, testing RRMSE on the held-out
ones, with the true remaining length (``oracle``, the paper's evaluation) and with the method's
own estimate (``estimated``, as at run time), plus the duration error of that estimate.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from modeswitch import paper
from modeswitch.atomic import Scratch, write_json
from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError
from modeswitch.intent.evaluate import stratified_folds
from modeswitch.parallel import out_of_process, submit_jobs
from modeswitch.trajectory.metrics import channel_scale, duration_error, rrmse

OBSERVATION_PCT = (50, 60, 70, 80, 90)
CURVE_PCT = (10, 20, 30, 40, 50, 60, 70, 80, 90)
PAPER_RRMSE_PCT = paper.RRMSE_PCT


class Predictor(Protocol):
    name: str
    channels_: tuple[str, ...]

    def fit(self, dataset: Dataset, progress: bool = ...) -> Any: ...

    def predict_many(
        self,
        prefixes: Sequence[np.ndarray],
        labels: Sequence[int | str] | np.ndarray,
        horizons: Sequence[int] | np.ndarray | None = ...,
    ) -> list[np.ndarray]: ...

    def estimate_horizon(
        self, prefixes: Sequence[np.ndarray], labels: Sequence[int | str] | np.ndarray
    ) -> np.ndarray: ...


@dataclass
class PrefixCases:
    """Each episode cut at one observation fraction: prefixes (all channels) and the truth."""

    prefixes: list[np.ndarray]
    labels: np.ndarray
    horizons: np.ndarray
    lengths: np.ndarray
    remainders: list[np.ndarray]  # true remainder of the predicted channels
    scales: list[np.ndarray]  # per-channel RRMSE scale of the whole true episode


def prefix_length(length: int, fraction: float) -> int:
    return int(np.clip(round(fraction * length), 2, length - 1))


def prefix_cases(
    dataset: Dataset,
    indices: Sequence[int] | np.ndarray,
    fraction: float,
    channels: Sequence[str],
    normaliser: str = "episode_range",
) -> PrefixCases:
    rows = dataset.channel_rows(channels, "the trajectory predictor")
    episodes = [dataset.episodes[int(i)] for i in indices]
    cut = [prefix_length(e.length, fraction) for e in episodes]
    return PrefixCases(
        prefixes=[e.k[:, :n] for e, n in zip(episodes, cut, strict=True)],
        labels=dataset.labels[np.asarray(indices, dtype=np.int64)],
        horizons=np.array([e.length - n for e, n in zip(episodes, cut, strict=True)]),
        lengths=np.array([e.length for e in episodes]),
        remainders=[e.k[rows, n:] for e, n in zip(episodes, cut, strict=True)],
        scales=[channel_scale(e.k[rows], normaliser) for e in episodes],
    )


def kfold_splits(labels: np.ndarray, folds: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, test) episode indices per fold: the intent stage's stratified folds, so both
    stages hold out the same episodes for the same seed."""
    everything = np.arange(len(labels))
    return [
        (np.setdiff1d(everything, test), test) for test in stratified_folds(labels, folds, seed)
    ]


def mean_rrmse(predictor: Predictor, cases: PrefixCases, oracle: bool = True) -> float:
    horizons = cases.horizons if oracle else None
    predicted = predictor.predict_many(cases.prefixes, cases.labels, horizons)
    return float(
        np.mean(
            [
                rrmse(p, t, s)
                for p, t, s in zip(predicted, cases.remainders, cases.scales, strict=True)
            ]
        )
    )


def measure_fold(
    predictor: Predictor,
    dataset: Dataset,
    train: np.ndarray,
    test: np.ndarray,
    observation_pct: Sequence[int],
    curve_pct: Sequence[int],
    normaliser: str,
) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {
        k: []
        for k in (
            "train",
            "test",
            "curve",
            "estimated",
            "dur_slots",
            "dur_pct_remaining",
            "dur_pct_task",
        )
    }
    channels = predictor.channels_
    for pct in observation_pct:
        out["train"].append(
            mean_rrmse(predictor, prefix_cases(dataset, train, pct / 100, channels, normaliser))
        )
        cases = prefix_cases(dataset, test, pct / 100, channels, normaliser)
        out["estimated"].append(mean_rrmse(predictor, cases, oracle=False))
        err = duration_error(
            predictor.estimate_horizon(cases.prefixes, cases.labels), cases.horizons, cases.lengths
        )
        out["dur_slots"].append(err["mae_slots"])
        out["dur_pct_remaining"].append(err["mae_pct_of_remaining"])
        out["dur_pct_task"].append(err["mae_pct_of_task"])
    for pct in curve_pct:
        out["curve"].append(
            mean_rrmse(predictor, prefix_cases(dataset, test, pct / 100, channels, normaliser))
        )
    out["test"] = [
        out["curve"][list(curve_pct).index(p)]
        if p in curve_pct
        else mean_rrmse(predictor, prefix_cases(dataset, test, p / 100, channels, normaliser))
        for p in observation_pct
    ]
    return out


def _summarise(
    per_fold: list[dict[str, list[float]]], fit_times: list[float], epochs: list[int | None]
) -> dict[str, Any]:
    def stat(key: str) -> tuple[list[float], list[float]]:
        values = np.array([f[key] for f in per_fold])
        return values.mean(axis=0).round(4).tolist(), values.std(axis=0).round(4).tolist()

    names = {
        "train": "train_rrmse_pct",
        "test": "test_rrmse_pct",
        "curve": "curve_test_rrmse_pct",
        "estimated": "estimated_test_rrmse_pct",
        "dur_slots": "duration_mae_slots",
        "dur_pct_remaining": "duration_mae_pct_of_remaining",
        "dur_pct_task": "duration_mae_pct_of_task",
    }
    out: dict[str, Any] = {}
    for key, name in names.items():
        out[name], out[f"{name}_std"] = stat(key)
    out["fit_time_s"] = [round(t, 3) for t in fit_times]
    out["epochs"] = epochs
    return out


@dataclass(frozen=True)
class _FitJob:
    dataset: Dataset
    name: str
    make: Callable[[], Predictor]
    train: np.ndarray
    test: np.ndarray
    observation_pct: tuple[int, ...]
    curve_pct: tuple[int, ...]
    normaliser: str
    save_to: Path | None  # where a worker leaves the fitted predictor for ``on_fit``
    progress: bool
    keep: bool = False  # whether ``on_fit`` wants the fitted predictor


def _fit(job: _FitJob) -> tuple[Predictor, tuple[dict[str, list[float]], float, int | None]]:
    """Fit one method on one fold's training episodes and measure it on the test fold."""
    start = time.perf_counter()
    predictor = job.make().fit(job.dataset.subset(job.train), progress=job.progress)
    fit_time = time.perf_counter() - start
    history = getattr(predictor, "history_", None)
    measured = measure_fold(
        predictor,
        job.dataset,
        job.train,
        job.test,
        job.observation_pct,
        job.curve_pct,
        job.normaliser,
    )
    return predictor, (measured, fit_time, len(history.val_loss) if history is not None else None)


def _fit_job(job: _FitJob) -> tuple[tuple[dict[str, list[float]], float, int | None], Any]:
    """``_fit``, and the predictor when it is wanted: in a worker process it comes back as a
    model folder (``job.save_to``), in this process as itself."""
    predictor, result = _fit(job)
    if job.save_to is not None:
        from modeswitch.trajectory.io import save_predictor

        save_predictor(predictor, job.save_to)
        return result, None
    return result, predictor if job.keep else None


class CrossValidation:
    """``cross_validate``'s fits, handed to the workers when it is made
    (``parallel.submit_jobs``: they start on idle workers, the rest wait for those that other
    batches leave idle) and collected
    by ``collect``. The arguments are ``cross_validate``'s; ``keep``: whether ``collect``'s
    ``on_fit`` will want the fitted predictors; ``scratch``: where the workers leave them
    (default: a temporary folder)."""

    def __init__(
        self,
        dataset: Dataset,
        methods: dict[str, Callable[[], Predictor]],
        *,
        folds: int = 5,
        seed: int = 0,
        observation_pct: Sequence[int] = OBSERVATION_PCT,
        curve_pct: Sequence[int] = CURVE_PCT,
        normaliser: str = "episode_range",
        progress: bool = True,
        keep: bool = False,
        workers: int = 1,
        scratch: Path | None = None,
    ) -> None:
        self.names = list(methods)
        self.settings = {
            "observation_pct": list(observation_pct),
            "curve_pct": list(curve_pct),
            "folds": folds,
            "seed": seed,
            "normaliser": normaliser,
            "episodes": len(dataset),
        }
        in_workers = out_of_process(workers)  # more than one worker, or Ray tasks
        self._scratch = Scratch(scratch, "modeswitch-trajectory-cv-")
        self.jobs = [
            _FitJob(
                dataset,
                name,
                make,
                train,
                test,
                tuple(observation_pct),
                tuple(curve_pct),
                normaliser,
                self._scratch.path / f"fold{f}-{name}" if keep and in_workers else None,
                progress and not in_workers,
                keep,
            )
            for f, (train, test) in enumerate(kfold_splits(dataset.labels, folds, seed))
            for name, make in methods.items()
        ]
        self._batch = submit_jobs(_fit_job, self.jobs, workers, "cross-validation", "fit", progress)

    def collect(
        self, on_fit: Callable[[str, np.ndarray, Predictor], None] | None = None
    ) -> dict[str, Any]:
        """The RRMSE results (``cross_validate``'s); ``on_fit(method, test_indices, predictor)``
        sees every fitted predictor (made with ``keep``)."""
        if on_fit is not None and not self.jobs[0].keep:
            raise ModeswitchError("CrossValidation.collect(on_fit) needs one made with keep=True")
        per_method: dict[str, list[dict[str, list[float]]]] = {name: [] for name in self.names}
        fit_times: dict[str, list[float]] = {name: [] for name in self.names}
        epochs: dict[str, list[int | None]] = {name: [] for name in self.names}
        try:
            for job, (result, predictor) in zip(self.jobs, self._batch.results(), strict=True):
                measured, fit_time, n_epochs = result
                per_method[job.name].append(measured)
                fit_times[job.name].append(fit_time)
                epochs[job.name].append(n_epochs)
                if on_fit is not None and job.keep:
                    if predictor is None:
                        from modeswitch.trajectory.io import load_predictor

                        predictor = load_predictor(job.save_to)
                    on_fit(job.name, job.test, predictor)
        finally:
            self._scratch.remove()
        return {
            **self.settings,
            "methods": {
                name: _summarise(per_method[name], fit_times[name], epochs[name])
                for name in self.names
            },
            "paper_rrmse_pct": PAPER_RRMSE_PCT,
        }

    def cancel(self) -> None:
        """Drop the fits that have not started (a run that will not collect them)."""
        self._batch.cancel()
        self._scratch.remove()


def cross_validate(
    dataset: Dataset,
    methods: dict[str, Callable[[], Predictor]],
    *,
    folds: int = 5,
    seed: int = 0,
    observation_pct: Sequence[int] = OBSERVATION_PCT,
    curve_pct: Sequence[int] = CURVE_PCT,
    normaliser: str = "episode_range",
    progress: bool = True,
    on_fit: Callable[[str, np.ndarray, Predictor], None] | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """RRMSE of each method (a factory of unfitted predictors) on the same seeded folds.

    ``on_fit(method, test_indices, predictor)`` sees every fitted predictor (to keep one).
    ``workers`` > 1 fits that many at once, one process and one torch thread each; the
    factories must then be picklable (``functools.partial(TrajectoryPredictor, config)``, not
    a lambda) and the predictors savable, and the caller's script needs the
    ``if __name__ == "__main__":`` guard that process pools ask for."""
    return CrossValidation(
        dataset,
        methods,
        folds=folds,
        seed=seed,
        observation_pct=observation_pct,
        curve_pct=curve_pct,
        normaliser=normaliser,
        progress=progress,
        keep=on_fit is not None,
        workers=workers,
    ).collect(on_fit)


def rrmse_curve(results: dict[str, Any], method: str = "lstm", source: str = "") -> dict[str, Any]:
    """eps_t(x) in the ``rrmse`` mapping: the test RRMSE (oracle horizon) as a probability, with
    eps_t(100 %) = 0 (nothing is left to predict)."""
    if method not in results["methods"]:
        raise ModeswitchError(f"no results for method {method!r}; have {list(results['methods'])}")
    m = results["methods"][method]
    pct = [*results["curve_pct"], 100]
    return {
        "name": "eps_t",
        "mapping": "rrmse",
        "observation_pct": pct,
        "error_mean": [round(v / 100, 6) for v in m["curve_test_rrmse_pct"]] + [0.0],
        "error_std": [round(v / 100, 6) for v in m["curve_test_rrmse_pct_std"]] + [0.0],
        "source": source
        or (
            f"modeswitch trajectory eval: {method} test RRMSE (oracle horizon), "
            f"{results['folds']}-fold CV by episode, seed {results['seed']}, "
            f"{results['episodes']} episodes"
        ),
    }


def write_curve(path: str | Path, curve: dict[str, Any]) -> None:
    write_json(path, curve)
