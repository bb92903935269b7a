"""The feature recogniser's classifier: ridge classifiers on the running-mean features of random
prefixes of every training episode, blended by the elapsed slots, their penalty and softmax
temperature chosen by grouped cross-validation over episodes (``intent/rocket_features.py``
for the features, ``intent/rocket_stream.py`` for slot-by-slot inference)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.linalg import solve

from modeswitch.intent.rocket_features import (
    MAX_TRAINING_ROWS,
    RocketConfig,
    RocketFeatures,
    exponential_average,
    fit_features,
)


# ---------------------------------------------------------------------------- the classifier
@dataclass(frozen=True)
class RocketModel:
    """Features and the linear classifiers on them (standardisation folded in), float64: one
    per gate, blended by the gate weights of the elapsed slots."""

    features: RocketFeatures
    coef: np.ndarray  # (gates, n_features, classes)
    intercept: np.ndarray  # (gates, classes)

    def belief_trajectory(self, x: np.ndarray) -> np.ndarray:
        """(time, classes) float32: L(t) at every slot of one normalised episode.

        The logits are linear in the pooled indicators, so each pooling's share is the same
        pooling of the per-slot contributions ind_t @ W (a few numbers per slot, not F)."""
        f = self.features
        ind = f.indicators(x)
        time = len(ind)
        steps = np.arange(1, time + 1, dtype=np.float64)
        gates, classes = self.intercept.shape
        coef = self.indicator_coef().astype(np.float64)
        shares = (ind @ coef).reshape(time, gates, len(f.pooling), classes)
        logits = np.broadcast_to(self.intercept, (time, gates, classes)).copy()
        for i, name in enumerate(f.pooling):
            share = shares[:, :, i]
            if name == "mean":
                logits += np.cumsum(share, axis=0) / steps[:, None, None]
            elif name == "sum":
                logits += np.cumsum(share, axis=0) / f.reference_length
            else:
                logits += exponential_average(share, f.ema_rate)
        logits += np.multiply.outer(steps, self.elapsed_coef())
        blended = np.einsum("tm,tmk->tk", f.gate_weights(steps), logits)
        return softmax(blended).astype(np.float32)

    def indicator_coef(self) -> np.ndarray:
        """(F, gates * poolings * classes) float32: the indicators' coefficients, gate-major.
        Float32 halves the memory a slot reads (batch inference uses the same values)."""
        n, pools = self.features.n_indicators, len(self.features.pooling)
        blocks = self.coef[:, : n * pools].reshape(len(self.coef), pools, n, -1)
        return np.ascontiguousarray(blocks.transpose(2, 0, 1, 3).reshape(n, -1), np.float32)

    def elapsed_coef(self) -> np.ndarray:
        """(gates, classes): the logits per elapsed slot (the "sum" pooling's last feature)."""
        if "sum" not in self.features.pooling:
            return np.zeros(self.intercept.shape)
        return self.coef[:, -1] / self.features.reference_length

    def column_pooling(self) -> dict[str, np.ndarray]:
        """Per column of ``indicator_coef`` (gate-major, then pooling, then class), float64:
        ``decay`` and ``gain`` of the pooled sum (1 - rate and rate for "recent", else 1),
        ``scale`` of it in the logits (1/L for "sum", 1 for "recent", 0 for "mean", which is
        scaled by 1/t instead) and ``is_mean``; for the per-slot updates."""
        f = self.features
        n_gates, n_classes = self.intercept.shape
        rate = f.ema_rate
        per_pooling = {
            "decay": {"mean": 1.0, "sum": 1.0, "recent": 1.0 - rate},
            "gain": {"mean": 1.0, "sum": 1.0, "recent": rate},
            "scale": {"mean": 0.0, "sum": 1.0 / f.reference_length, "recent": 1.0},
            "is_mean": {"mean": 1.0, "sum": 0.0, "recent": 0.0},
        }
        return {
            name: np.tile(np.repeat([values[p] for p in f.pooling], n_classes), n_gates)
            for name, values in per_pooling.items()
        }

    def gate_table(self) -> np.ndarray:
        """(L + 1, gates): the gates' weights by elapsed slots (from L on they stay put)."""
        return self.features.gate_weights(np.arange(self.features.reference_length + 1))


def softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z


def training_prefixes(
    lengths: np.ndarray, per_episode: int, min_fraction: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Per episode: the whole episode and ``per_episode - 1`` prefixes at fractions drawn
    uniformly from [min_fraction, 1] (sorted, in slots, at least 1)."""
    out = []
    for length in lengths.tolist():
        fractions = rng.uniform(min_fraction, 1.0, per_episode - 1)
        ends = np.maximum(1, np.ceil(fractions * length).astype(np.int64))
        out.append(np.sort(np.append(ends, length)))
    return out


def fit_rocket(
    episodes: list[np.ndarray], labels: np.ndarray, n_classes: int, params: RocketConfig, seed: int
) -> tuple[RocketModel, dict[str, Any]]:
    """Fit features and classifier on normalised episodes; returns the model and a summary."""
    rng = np.random.default_rng(seed)
    features = fit_features(episodes, params, rng)
    lengths = np.array([e.shape[1] for e in episodes])
    per_episode = max(2, min(params.rocket_prefixes, MAX_TRAINING_ROWS // len(episodes)))
    ends = training_prefixes(lengths, per_episode, params.rocket_min_prefix_fraction, rng)
    rows = np.vstack([features.features(e, n) for e, n in zip(episodes, ends, strict=True)])
    groups = np.repeat(np.arange(len(episodes)), per_episode)
    targets = np.repeat(labels, per_episode)
    mean = rows.mean(axis=0)
    std = rows.std(axis=0)
    std[std < 1e-6] = 1.0
    z = (rows - mean) / std
    gate = np.vstack([features.gate_weights(n) for n in ends])  # (rows, gates)
    # a linear model per gate on the gated features phi * g_m: its Gram matrix is K * (G G^T)
    gram = (torch.from_numpy(z) @ torch.from_numpy(z).T).double().numpy() * (gate @ gate.T)
    alpha, temperature, cv_loss = choose_alpha(
        gram, targets, groups, labels, n_classes, params, seed
    )
    dual, offset = fit_ridge(gram, targets, n_classes, alpha)
    z64, scale = z.T.astype(np.float64), temperature / std[:, None].astype(np.float64)
    coef = np.stack([scale * (z64 @ (gate[:, m, None] * dual)) for m in range(gate.shape[1])])
    intercept = temperature * offset - np.einsum("f,mfk->mk", mean.astype(np.float64), coef)
    info = {
        "features": features.n_features,
        "dilations": features.dilations.tolist(),
        "training_prefixes": len(rows),
        "alpha": alpha,
        "temperature": round(temperature, 4),
        "cv_loss": cv_loss,
    }
    return RocketModel(features, coef, intercept), info


def one_hot(y: np.ndarray, n_classes: int) -> np.ndarray:
    return np.eye(n_classes)[y]


def fit_ridge(
    gram: np.ndarray, y: np.ndarray, n_classes: int, alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ridge regression of the one-hot labels in the dual: W = Z^T A with
    (K + alpha I) A = Y - mean(Y) and the intercept mean(Y); returns (A, intercept)."""
    targets = one_hot(y, n_classes)
    offset = targets.mean(axis=0)
    system = gram + alpha * np.eye(len(gram))
    return solve(system, targets - offset, assume_a="pos"), offset


def choose_alpha(
    gram: np.ndarray,
    targets: np.ndarray,
    groups: np.ndarray,
    labels: np.ndarray,
    n_classes: int,
    params: RocketConfig,
    seed: int,
) -> tuple[float, float, dict[str, float]]:
    """The ridge penalty, and the softmax temperature on its scores, with the lowest
    out-of-fold cross-entropy over k folds of whole episodes (stratified by class; prefixes of
    one episode never on both sides). One eigendecomposition per fold serves every penalty."""
    from modeswitch.intent.evaluate import stratified_folds

    alphas = sorted(params.rocket_alphas)
    folds = min(params.rocket_cv_folds, int(np.bincount(labels).min()))
    if folds < 2:
        return alphas[len(alphas) // 2], 1.0, {}
    scores = np.zeros((len(alphas), len(targets), n_classes))
    for test in stratified_folds(labels, folds, seed):
        held = np.isin(groups, test)
        inner = gram[np.ix_(~held, ~held)]
        values, vectors = np.linalg.eigh(inner)
        y = one_hot(targets[~held], n_classes)
        projected = vectors.T @ (y - y.mean(axis=0))
        cross = gram[np.ix_(held, ~held)] @ vectors
        for i, alpha in enumerate(alphas):
            scores[i, held] = (cross / (np.maximum(values, 0.0) + alpha)) @ projected + y.mean(0)
    fitted = [best_temperature(s, targets) for s in scores]
    best = min(range(len(alphas)), key=lambda i: (fitted[i][1], -alphas[i]))
    losses = {f"{a:g}": round(loss, 5) for a, (_, loss) in zip(alphas, fitted, strict=True)}
    return float(alphas[best]), fitted[best][0], losses


def best_temperature(scores: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """The scale tau minimising the cross-entropy of softmax(tau * scores) (golden section on
    log tau in [-3, 5]: the loss is convex in tau) and that loss."""

    def loss(log_tau: float) -> float:
        logits = math.exp(log_tau) * scores
        logits -= logits.max(axis=1, keepdims=True)
        log_z = np.log(np.exp(logits).sum(axis=1))
        return float(np.mean(log_z - logits[np.arange(len(y)), y]))

    low, high = -3.0, 5.0
    inv = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = high - inv * (high - low), low + inv * (high - low)
    fa, fb = loss(a), loss(b)
    for _ in range(40):
        if fa < fb:
            high, b, fb = b, a, fa
            a = high - inv * (high - low)
            fa = loss(a)
        else:
            low, a, fa = a, b, fb
            b = low + inv * (high - low)
            fb = loss(b)
    log_tau = (low + high) / 2.0
    return math.exp(log_tau), loss(log_tau)
