"""A streaming feature recogniser in the MiniRocket style (Dempster et al. 2021), written for
prefixes: every feature is a running mean, so it updates in O(1) per slot.

Features. The 84 kernels of length 9 with weights -1 and 2 (three positions at 2, summing to
zero), at dilations spaced exponentially up to the longest training episode, are applied
*causally* (the output at slot t uses slots t - 8d ... t; before slot 0 the first slot is
repeated). Each (kernel, dilation) pair convolves one *view*: the sum of a random subset of the
channels (a sum of convolutions is the convolution of the sum, so this is MiniRocket's channel
combination). Each pair has a few biases, quantiles of its outputs on a training episode; a
feature is the proportion of slots so far whose output exceeds its bias (PPV), and optionally
beside it an exponential moving average of the same indicator (``rocket_recent``: time
constant in slots, 0 off), which lets a recent event weigh more than 1/t.

Classifier. Multinomial logistic regression on the standardised features of random prefixes
of every training episode (one model for every prefix length), L2 penalty chosen by grouped
k-fold cross-validation over episodes. Being linear, the logits of a running mean are the
running mean of per-slot logit contributions: streaming keeps K running sums, not the features.

Exactness. Views and convolutions are computed in float64 from float32 inputs with small
integer weights, so batch and streaming get the same convolution outputs and the same
indicators; they differ only in the rounding of the final sums (~1e-12).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.linalg import solve
from scipy.signal import lfilter

from modeswitch.errors import ModeswitchError
from modeswitch.intent.inputs import check_slot, check_stream_index

KERNEL_LENGTH = 9
# the three positions of weight 2 of each kernel; the other six weigh -1
TRIPLES = np.array(list(itertools.combinations(range(KERNEL_LENGTH), 3)), dtype=np.int64)
N_KERNELS = len(TRIPLES)  # 84
_GOLDEN = (math.sqrt(5.0) + 1.0) / 2.0
_MAX_TRAINING_ROWS = 6000
# running mean of the indicators (PPV); their running count over a reference length, with the
# elapsed slots over the same length beside it; their exponential moving average
POOLINGS = ("mean", "sum", "recent")  # prefixes in the classifier's design matrix (memory and time)


@dataclass(frozen=True)
class RocketParams:
    """Hyper-parameters of the feature recogniser (fields of ``IntentParams`` by name)."""

    rocket_features: int = 4_000
    rocket_max_dilations: int = 8
    rocket_views: int = 8
    rocket_pooling: tuple[str, ...] = ("sum", "recent")
    rocket_recent: int = 16
    rocket_gates: int = 5
    rocket_prefixes: int = 16
    rocket_alphas: tuple[float, ...] = tuple(float(a) for a in np.logspace(-2, 4, 13))
    rocket_cv_folds: int = 3
    min_prefix_fraction: float = 0.05

    def __post_init__(self) -> None:
        if not N_KERNELS <= self.rocket_features <= 100_000:
            raise ValueError(
                f"rocket_features must be in [{N_KERNELS}, 100000], got {self.rocket_features}"
            )
        if not 1 <= self.rocket_max_dilations <= 64:
            raise ValueError(
                f"rocket_max_dilations must be in [1, 64], got {self.rocket_max_dilations}"
            )
        pooling = self.rocket_pooling
        if not pooling or len(set(pooling)) != len(pooling) or not set(pooling) <= set(POOLINGS):
            raise ValueError(
                f"rocket_pooling must be distinct names out of {list(POOLINGS)}, "
                f"got {list(pooling)}"
            )
        if self.rocket_recent < 1:
            raise ValueError(f"rocket_recent must be >= 1 slot, got {self.rocket_recent}")
        if not 1 <= self.rocket_views <= 64:
            raise ValueError(f"rocket_views must be in [1, 64], got {self.rocket_views}")
        if not 1 <= self.rocket_gates <= 16:
            raise ValueError(f"rocket_gates must be in [1, 16], got {self.rocket_gates}")
        if self.rocket_prefixes < 1:
            raise ValueError(f"rocket_prefixes must be >= 1, got {self.rocket_prefixes}")
        alphas = self.rocket_alphas
        if not alphas or not all(a > 0 and math.isfinite(a) for a in alphas):
            raise ValueError(f"rocket_alphas must be positive numbers, got {list(alphas)}")
        if self.rocket_cv_folds < 2:
            raise ValueError(f"rocket_cv_folds must be >= 2, got {self.rocket_cv_folds}")


# ---------------------------------------------------------------------------- the features
def kernel_weights() -> np.ndarray:
    """(84, 9): weight 2 at each kernel's three positions, -1 at the other six."""
    weights = -np.ones((N_KERNELS, KERNEL_LENGTH))
    np.put_along_axis(weights, TRIPLES, 2.0, axis=1)
    return weights


WEIGHTS = kernel_weights()


@dataclass(frozen=True)
class RocketFeatures:
    """The fixed convolutions and biases. A *pair* is (dilation, kernel, view), in that order
    (index (d * 84 + k) * G + g); each pair has the same number of biases, and feature
    p * biases_per_pair + j compares pair p with its j-th bias."""

    views: np.ndarray  # (G, channels) 0/1 float64: the channel subsets summed
    dilations: np.ndarray  # (D,) int64
    biases: np.ndarray  # (pairs, biases per pair) float64
    pooling: tuple[str, ...] = ("mean",)
    reference_length: int = 1  # "sum": counts and elapsed slots are divided by it
    recent: int = 16  # "recent": the moving average's time constant in slots
    gates: int = 1  # classifiers blended by the elapsed slots (see gate_weights)

    @property
    def n_indicators(self) -> int:
        return int(self.biases.size)

    @property
    def n_features(self) -> int:
        """Classifier inputs: one per indicator and pooling, and the elapsed slots with "sum"."""
        return self.n_indicators * len(self.pooling) + ("sum" in self.pooling)

    @property
    def reach(self) -> int:
        """Slots the longest kernel spans (the streaming history)."""
        return (KERNEL_LENGTH - 1) * int(self.dilations.max()) + 1

    @property
    def ema_rate(self) -> float:
        return 1.0 / self.recent

    def gate_weights(self, slots: np.ndarray) -> np.ndarray:
        """(len(slots), gates): hat functions of u = min(slots / reference_length, 1) at
        u = 0, 1 / (gates - 1), ..., 1; they sum to 1, at most two are non-zero."""
        if self.gates == 1:
            return np.ones((len(slots), 1))
        u = np.minimum(np.asarray(slots, dtype=np.float64) / self.reference_length, 1.0)
        centres = np.arange(self.gates)
        return np.maximum(0.0, 1.0 - np.abs(u[:, None] * (self.gates - 1) - centres))

    def convolutions(self, x: np.ndarray) -> np.ndarray:
        """Causal convolution outputs (pairs, time) of one normalised episode (channels, time)."""
        views = self.views @ x.astype(np.float64)  # (G, time)
        pad = self.reach - 1
        padded = np.concatenate([np.repeat(views[:, :1], pad, axis=1), views], axis=1)
        n_views, time = views.shape
        out = np.empty((len(self.dilations), N_KERNELS, n_views, time))
        for i, d in enumerate(self.dilations.tolist()):
            # tap j lags (8 - j) * d slots
            taps = np.stack([padded[:, pad - lag : pad - lag + time] for lag in _lags(d)])
            out[i] = (WEIGHTS @ taps.reshape(KERNEL_LENGTH, -1)).reshape(N_KERNELS, n_views, time)
        return out.reshape(-1, time)

    def indicators(self, x: np.ndarray) -> np.ndarray:
        """(time, F) float64: does each feature's convolution exceed its bias at each slot."""
        conv = self.convolutions(x).T  # (time, pairs)
        return (conv[:, :, None] > self.biases).reshape(len(conv), -1).astype(np.float64)

    def features(self, x: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(len(ends), n_features) float32: the features after the prefixes of ``ends`` slots."""
        ind = self.indicators(x)
        counts = np.cumsum(ind, axis=0)[ends - 1]
        blocks = {
            "mean": lambda: counts / ends[:, None],
            "sum": lambda: counts / self.reference_length,
            "recent": lambda: exponential_average(ind, self.ema_rate)[ends - 1],
        }
        out = [blocks[name]() for name in self.pooling]
        if "sum" in self.pooling:
            out.append(ends[:, None] / self.reference_length)
        return np.hstack(out).astype(np.float32)


def _lags(d: int) -> list[int]:
    return [(KERNEL_LENGTH - 1 - j) * d for j in range(KERNEL_LENGTH)]


def exponential_average(values: np.ndarray, rate: float) -> np.ndarray:
    """e_t = rate * v_t + (1 - rate) e_{t-1} along axis 0, starting from e_{-1} = 0."""
    return lfilter([rate], [1.0, -(1.0 - rate)], values, axis=0)


def dilation_grid(reference_length: int, max_dilations: int) -> np.ndarray:
    """MiniRocket's dilations: 2^u for u evenly spaced in [0, log2((L - 1) / 8)], floored."""
    top = max(0.0, math.log2(max(reference_length - 1, 1) / (KERNEL_LENGTH - 1)))
    return np.unique(np.floor(2.0 ** np.linspace(0.0, top, max_dilations)).astype(np.int64))


def channel_views(n_channels: int, most: int, rng: np.random.Generator) -> np.ndarray:
    """(G, channels): every channel alone when there are at most ``most``; else ``most``
    random subsets, sizes log-uniform in [1, min(channels, 9)] as MiniRocket's combinations."""
    if n_channels <= most:
        return np.eye(n_channels)
    top = math.log2(min(n_channels, KERNEL_LENGTH) + 1)
    views = np.zeros((most, n_channels))
    for row in views:
        size = max(1, int(2.0 ** rng.uniform(0.0, top)))
        row[rng.choice(n_channels, size=size, replace=False)] = 1.0
    return views


def fit_features(
    episodes: list[np.ndarray], params: RocketParams, rng: np.random.Generator
) -> RocketFeatures:
    """Draw the views and fit each pair's biases: quantiles of its outputs on one random
    training episode, at low-discrepancy levels (as MiniRocket)."""
    lengths = [e.shape[1] for e in episodes]
    dilations = dilation_grid(max(lengths), params.rocket_max_dilations)
    views = channel_views(episodes[0].shape[0], params.rocket_views, rng)
    n_pairs = N_KERNELS * len(dilations) * len(views)
    per_pair = max(1, params.rocket_features // n_pairs)
    levels = ((np.arange(1, n_pairs * per_pair + 1) * _GOLDEN) % 1.0).reshape(n_pairs, per_pair)
    unfitted = RocketFeatures(views, dilations, np.zeros((n_pairs, per_pair)))
    source = rng.integers(0, len(episodes), n_pairs)
    biases = np.empty((n_pairs, per_pair))
    for e in np.unique(source):
        conv = unfitted.convolutions(episodes[e])
        for pair in np.flatnonzero(source == e):
            biases[pair] = np.quantile(conv[pair], levels[pair])
    return RocketFeatures(
        views,
        dilations,
        biases,
        tuple(params.rocket_pooling),
        int(np.median(lengths)),
        params.rocket_recent,
        params.rocket_gates,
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
        shares = (ind @ self.indicator_coef()).reshape(time, gates, len(f.pooling), classes)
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
        """(F, gates * poolings * classes): the indicators' coefficients, gate-major."""
        n, pools = self.features.n_indicators, len(self.features.pooling)
        blocks = self.coef[:, : n * pools].reshape(len(self.coef), pools, n, -1)
        return np.ascontiguousarray(blocks.transpose(2, 0, 1, 3).reshape(n, -1))

    def elapsed_coef(self) -> np.ndarray:
        """(gates, classes): the logits per elapsed slot (the "sum" pooling's last feature)."""
        if "sum" not in self.features.pooling:
            return np.zeros(self.intercept.shape)
        return self.coef[:, -1] / self.features.reference_length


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
    episodes: list[np.ndarray], labels: np.ndarray, n_classes: int, params: RocketParams, seed: int
) -> tuple[RocketModel, dict[str, Any]]:
    """Fit features and classifier on normalised episodes; returns the model and a summary."""
    rng = np.random.default_rng(seed)
    features = fit_features(episodes, params, rng)
    lengths = np.array([e.shape[1] for e in episodes])
    per_episode = max(2, min(params.rocket_prefixes, _MAX_TRAINING_ROWS // len(episodes)))
    ends = training_prefixes(lengths, per_episode, params.min_prefix_fraction, rng)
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
    params: RocketParams,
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


# ------------------------------------------------------------------------------- streaming
class RocketStream:
    """L(t) of the feature recogniser for ``n_streams`` streams, one slot each per update."""

    def __init__(
        self, model: RocketModel, mean: np.ndarray, std: np.ndarray, n_streams: int
    ) -> None:
        if int(n_streams) < 1:
            raise ModeswitchError(f"n_streams must be >= 1, got {n_streams}")
        f = model.features
        self.n_streams = int(n_streams)
        self.n_channels = int(f.views.shape[1])
        self._mean, self._std = mean.astype(np.float32), std.astype(np.float32)
        self._views_t = np.ascontiguousarray(f.views.T)
        self._reach = f.reach
        # Every value is written at p and p + reach, so the last `reach` slots are always one
        # contiguous run ending at p + reach; tap rows are fixed offsets back from there.
        self._buffer = np.zeros((self.n_streams, 2 * self._reach, len(f.views)))
        self._position = 0
        lags = np.concatenate([_lags(int(d)) for d in f.dilations])  # dilation-major
        # the buffer rows of every tap, for each write position p (newest slot at p + reach)
        self._rows = np.arange(self._reach)[:, None] + self._reach - lags[None, :]
        self._n_dilations = len(f.dilations)
        self._biases = f.biases
        n_gates, k = model.intercept.shape
        self._coef = model.indicator_coef()  # (F, gates * poolings * classes)
        self._intercept = model.intercept
        self._elapsed = model.elapsed_coef()
        self._gate_weights = f.gate_weights
        recent = np.array([name == "recent" for name in f.pooling])
        self._decay = np.where(recent, 1.0 - f.ema_rate, 1.0)[:, None]
        self._gain = np.where(recent, f.ema_rate, 1.0)[:, None]  # (poolings, 1)
        # each pooling's pooled contributions are scaled by 1/t ("mean"), 1/L ("sum") or 1
        self._scale = np.array(
            [
                1.0 / f.reference_length if n == "sum" else 0.0 if n == "mean" else 1.0
                for n in f.pooling
            ]
        )
        self._is_mean = np.array([name == "mean" for name in f.pooling], dtype=np.float64)
        self._pooled = np.zeros((self.n_streams, n_gates, len(f.pooling), k))
        self._count = np.zeros(self.n_streams, dtype=np.int64)
        self._fresh = True  # some stream has seen no slot since its reset

    @property
    def slots_seen(self) -> np.ndarray:
        return self._count.copy()

    def reset(self, stream_index: Any = None) -> None:
        index = (
            slice(None)
            if stream_index is None
            else check_stream_index(stream_index, self.n_streams)
        )
        self._pooled[index] = 0.0
        self._count[index] = 0
        self._fresh = True

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        x = check_slot(k_t, self.n_streams, self.n_channels)
        self._write(((x - self._mean) / self._std).astype(np.float64) @ self._views_t)
        ind = self._convolutions() > self._biases  # (n, pairs, biases per pair)
        share = (ind.reshape(self.n_streams, -1).astype(np.float64) @ self._coef).reshape(
            self._pooled.shape
        )
        self._pooled *= self._decay
        share *= self._gain
        self._pooled += share
        self._count += 1
        scale = self._scale + np.outer(1.0 / self._count, self._is_mean)  # (n, poolings)
        logits = np.einsum("np,nmpk->nmk", scale, self._pooled)
        logits += self._intercept
        logits += np.multiply.outer(self._count, self._elapsed)
        blended = np.einsum("nm,nmk->nk", self._gate_weights(self._count), logits)
        return softmax(blended).astype(np.float32)

    def _convolutions(self) -> np.ndarray:
        """(n_streams, pairs, 1): every pair's output at the newest slot."""
        n = self.n_streams
        taps = self._buffer[:, self._rows[self._position]]  # (n, D * 9, G)
        taps = taps.reshape(n, self._n_dilations, KERNEL_LENGTH, -1)
        return (WEIGHTS @ taps).reshape(n, -1, 1)  # (n, D, 84, G) in pair order

    def _write(self, x: np.ndarray) -> None:
        """Append one slot of views; a stream's first slot also fills its past (edge padding)."""
        self._position = (self._position + 1) % self._reach
        if self._fresh:
            fresh = self._count == 0
            self._buffer[fresh] = x[fresh, None, :]
            self._fresh = False
        self._buffer[:, self._position] = x
        self._buffer[:, self._position + self._reach] = x


# ------------------------------------------------------------------------------ model files
ROCKET_PREFIX = "rocket."
_ROCKET_TENSORS = ("views", "dilations", "biases", "coef", "intercept")


def rocket_tensors(model: RocketModel) -> dict[str, torch.Tensor]:
    f = model.features
    arrays = {
        "views": f.views,
        "dilations": f.dilations,
        "biases": f.biases,
        "coef": model.coef,
        "intercept": model.intercept,
    }
    return {ROCKET_PREFIX + k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()}


def rocket_description(model: RocketModel) -> dict[str, Any]:
    f = model.features
    return {
        "pooling": list(f.pooling),
        "reference_length": f.reference_length,
        "recent": f.recent,
        "gates": f.gates,
    }


def rocket_from_file(
    path: Any, tensors: dict[str, torch.Tensor], meta: dict[str, Any], channels: int, classes: int
) -> RocketModel:
    """The feature recogniser from a model file's tensors and its "rocket" description;
    ModelFileError naming the field for anything missing or inconsistent."""
    from modeswitch.errors import ModelFileError

    description = meta.get("rocket")
    if not isinstance(description, dict):
        raise ModelFileError(f"{path}: field 'rocket' is missing from the model description")
    missing = [k for k in _ROCKET_TENSORS if ROCKET_PREFIX + k not in tensors]
    if missing:
        raise ModelFileError(f"{path}: the feature recogniser's weights {missing} are missing")
    arrays = {k: tensors[ROCKET_PREFIX + k].numpy() for k in _ROCKET_TENSORS}
    try:
        features = RocketFeatures(
            np.asarray(arrays["views"], dtype=np.float64),
            np.asarray(arrays["dilations"], dtype=np.int64),
            np.asarray(arrays["biases"], dtype=np.float64),
            tuple(str(p) for p in description["pooling"]),
            int(description["reference_length"]),
            int(description["recent"]),
            int(description["gates"]),
        )
        model = RocketModel(features, arrays["coef"].astype(np.float64), arrays["intercept"])
        _check_rocket(model, channels, classes)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: the feature recogniser is not valid ({exc})") from None
    return model


def _check_rocket(model: RocketModel, channels: int, classes: int) -> None:
    f = model.features
    gates = f.gates
    pairs = N_KERNELS * len(f.dilations) * len(f.views)
    expected = {
        "views": ((len(f.views), channels), f.views.shape),
        "biases": ((pairs, f.biases.shape[1] if f.biases.ndim == 2 else -1), f.biases.shape),
        "coef": ((gates, f.n_features, classes), model.coef.shape),
        "intercept": ((gates, classes), model.intercept.shape),
    }
    for name, (want, got) in expected.items():
        if tuple(want) != tuple(got):
            raise ValueError(f"'rocket.{name}' has shape {tuple(got)}, expected {tuple(want)}")
    if not set(f.pooling) <= set(POOLINGS) or not f.pooling:
        raise ValueError(f"'pooling' must name some of {list(POOLINGS)}, got {list(f.pooling)}")
    if f.dilations.ndim != 1 or len(f.dilations) == 0 or f.dilations.min() < 1:
        raise ValueError("'rocket.dilations' must be positive integers")
    if f.reference_length < 1 or f.recent < 1 or gates < 1:
        raise ValueError("'reference_length', 'recent' and 'gates' must be >= 1")
    for name, value in (("biases", f.biases), ("coef", model.coef)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"'rocket.{name}' holds NaN or infinite values")
