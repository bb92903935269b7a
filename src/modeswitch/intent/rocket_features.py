"""A streaming feature recogniser in the MiniRocket style (Dempster et al. 2021), written for
prefixes: every feature is a running mean, so it updates in O(1) per slot.

Features. The 84 kernels of length 9 with weights -1 and 2 (three positions at 2, summing to
zero), at dilations spaced exponentially up to the longest training episode, are applied
*causally* (the output at slot t uses slots t - 8d ... t). Before slot 0 the signal is taken to
sit at zero, the training mean of every channel (``rocket_padding="zero"``, MiniRocket's
padding): the kernels are zero-sum, so only the step from that mean to the first slots lets them
see where a series starts, which on recordings whose classes start at different places (LASA) is
what the first slots tell. Model files written before this choice repeat the first slot
(``"edge"``), which hides the starting level. Each (kernel, dilation) pair convolves one *view*:
the sum of a random subset of the channels (a sum of convolutions is the convolution of the sum,
so this is MiniRocket's channel combination). Each pair has a few biases, quantiles of its
outputs on a training episode; a feature is the proportion of slots so far whose output exceeds
its bias (PPV), and optionally beside it an exponential moving average of the same indicator
(``rocket_recent``: time constant in slots, 0 off), which lets a recent event weigh more than
1/t.

The classifier on these features is in ``intent/rocket.py``, slot-by-slot inference in
``intent/rocket_stream.py``.

Exactness. Views and convolutions are computed in float64 from float32 inputs with small
integer weights, summed in the same order in batch and streaming, so both get the same
convolution outputs and the same indicators; they differ only in the rounding of the
classifier's sums (~1e-12).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from modeswitch.errors import ConfigError, renamed_names

KERNEL_LENGTH = 9
# the three positions of weight 2 of each kernel; the other six weigh -1
TRIPLES = np.array(list(itertools.combinations(range(KERNEL_LENGTH), 3)), dtype=np.int64)
N_KERNELS = len(TRIPLES)  # 84
_GOLDEN = (math.sqrt(5.0) + 1.0) / 2.0
MAX_TRAINING_ROWS = 6000
MAX_DILATION = 2**17  # a kernel spans at most about a million slots (its history is kept)
MAX_SLOTS = 10**8  # a longer moving average or reference length is no series' (years of slots)
# running mean of the indicators (PPV); their running count over a reference length, with the
# elapsed slots over the same length beside it; their exponential moving average
POOLINGS = ("mean", "sum", "recent")  # prefixes in the classifier's design matrix (memory and time)
PADDINGS = ("zero", "edge")  # the signal before slot 0: the training mean, or the first slot


@dataclass(frozen=True)
class RocketConfig:
    """The feature recogniser's settings (``IntentConfig.rocket``)."""

    # thresholds in all (each kernel, dilation and view gets this share, rounded down, at
    # least 1); each pooling makes one classifier input of every threshold
    rocket_features: int = 4_000
    rocket_max_dilations: int = 8  # dilations per kernel at most
    rocket_views: int = 8  # channel combinations the kernels see
    rocket_pooling: tuple[str, ...] = ("sum", "recent")  # design matrix: of "mean", "sum", "recent"
    rocket_recent: int = 16  # slots of the 'recent' pooling's moving average
    rocket_gates: int = 5  # gates of the elapsed-slots feature
    rocket_prefixes: int = 16  # random training prefixes per episode
    # ridge penalties tried by cross-validation
    rocket_alphas: tuple[float, ...] = tuple(float(a) for a in np.logspace(-2, 4, 13))
    rocket_cv_folds: int = 3  # folds of that cross-validation, grouped by episode
    rocket_min_prefix_fraction: float = 0.05  # shortest training prefix, of its episode
    rocket_padding: str = "zero"  # before slot 0: "zero" (the training mean) or "edge"

    def __post_init__(self) -> None:
        object.__setattr__(self, "rocket_pooling", tuple(str(p) for p in self.rocket_pooling))
        object.__setattr__(self, "rocket_alphas", tuple(float(a) for a in self.rocket_alphas))
        if not N_KERNELS <= self.rocket_features <= 100_000:
            raise ConfigError(
                f"rocket_features must be in [{N_KERNELS}, 100000], got {self.rocket_features}"
            )
        if not 1 <= self.rocket_max_dilations <= 64:
            raise ConfigError(
                f"rocket_max_dilations must be in [1, 64], got {self.rocket_max_dilations}"
            )
        pooling = self.rocket_pooling
        if not pooling or len(set(pooling)) != len(pooling) or not set(pooling) <= set(POOLINGS):
            raise ConfigError(
                f"rocket_pooling must be distinct names out of {list(POOLINGS)}, "
                f"got {list(pooling)}"
            )
        if not 1 <= self.rocket_recent <= MAX_SLOTS:
            raise ConfigError(
                f"rocket_recent must be in [1, {MAX_SLOTS}] slots, got {self.rocket_recent}"
            )
        if not 1 <= self.rocket_views <= 64:
            raise ConfigError(f"rocket_views must be in [1, 64], got {self.rocket_views}")
        if not 1 <= self.rocket_gates <= 16:
            raise ConfigError(f"rocket_gates must be in [1, 16], got {self.rocket_gates}")
        if self.rocket_prefixes < 1:
            raise ConfigError(f"rocket_prefixes must be >= 1, got {self.rocket_prefixes}")
        alphas = self.rocket_alphas
        if not alphas or not all(a > 0 and math.isfinite(a) for a in alphas):
            raise ConfigError(f"rocket_alphas must be positive numbers, got {list(alphas)}")
        if self.rocket_padding not in PADDINGS:
            raise ConfigError(
                f"rocket_padding must be one of {list(PADDINGS)}, got {self.rocket_padding!r}"
            )
        if self.rocket_cv_folds < 2:
            raise ConfigError(f"rocket_cv_folds must be >= 2, got {self.rocket_cv_folds}")
        if not 0.0 <= self.rocket_min_prefix_fraction <= 1.0:
            raise ConfigError(
                "rocket_min_prefix_fraction must be in [0, 1], got "
                f"{self.rocket_min_prefix_fraction}"
            )


# ---------------------------------------------------------------------------- the features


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
    padding: str = "edge"  # before slot 0: "zero" or the first slot repeated ("edge")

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
        """Causal convolution outputs (pairs, time) of one normalised episode (channels, time).

        Summed in one fixed order, the streaming kernel's (``intent/stream_kernels.py``): each
        view channel by channel, each output as 3 (x_a + x_b + x_c) - (x_0 + ... + x_8) over
        its taps. So both get the same bits even where float64 rounds (inputs spanning more
        than ~2^25 in magnitude), and an output that ties its bias compares alike."""
        views = self.channel_sums(x)  # (G, time)
        pad = self.reach - 1
        n_views, time = views.shape
        past = np.zeros((n_views, pad)) if self.padding == "zero" else views[:, :1]
        padded = np.concatenate([np.broadcast_to(past, (n_views, pad)), views], axis=1)
        out = np.empty((len(self.dilations), N_KERNELS, n_views, time))
        for i, d in enumerate(self.dilations.tolist()):
            # tap j lags (8 - j) * d slots
            taps = np.stack([padded[:, pad - lag : pad - lag + time] for lag in causal_lags(d)])
            everything = taps[0].copy()
            for tap in taps[1:]:
                everything += tap
            picked = taps[TRIPLES[:, 0]] + taps[TRIPLES[:, 1]] + taps[TRIPLES[:, 2]]
            out[i] = 3.0 * picked - everything
        return out.reshape(-1, time)

    def channel_sums(self, x: np.ndarray) -> np.ndarray:
        """(G, time) float64: each view's channels added in channel order."""
        x64 = x.astype(np.float64)
        views = np.zeros((len(self.views), x64.shape[1]))
        for c in range(x64.shape[0]):
            views += self.views[:, c : c + 1] * x64[c]
        return views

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


def causal_lags(d: int) -> list[int]:
    return [(KERNEL_LENGTH - 1 - j) * d for j in range(KERNEL_LENGTH)]


def exponential_average(values: np.ndarray, rate: float) -> np.ndarray:
    """e_t = rate * v_t + (1 - rate) e_{t-1} along axis 0, starting from e_{-1} = 0."""
    return lfilter([rate], [1.0, -(1.0 - rate)], values, axis=0)


def dilation_grid(reference_length: int, max_dilations: int) -> np.ndarray:
    """MiniRocket's dilations: 2^u for u evenly spaced in [0, log2((L - 1) / 8)], floored."""
    top = max(0.0, math.log2(max(reference_length - 1, 1) / (KERNEL_LENGTH - 1)))
    top = min(top, math.log2(MAX_DILATION))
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
    episodes: list[np.ndarray], params: RocketConfig, rng: np.random.Generator
) -> RocketFeatures:
    """Draw the views and fit each pair's biases: quantiles of its outputs on one random
    training episode, at low-discrepancy levels (as MiniRocket)."""
    lengths = [e.shape[1] for e in episodes]
    dilations = dilation_grid(max(lengths), params.rocket_max_dilations)
    views = channel_views(episodes[0].shape[0], params.rocket_views, rng)
    n_pairs = N_KERNELS * len(dilations) * len(views)
    per_pair = max(1, params.rocket_features // n_pairs)
    levels = ((np.arange(1, n_pairs * per_pair + 1) * _GOLDEN) % 1.0).reshape(n_pairs, per_pair)
    unfitted = RocketFeatures(
        views, dilations, np.zeros((n_pairs, per_pair)), padding=params.rocket_padding
    )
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
        params.rocket_padding,
    )


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"RocketParams": "RocketConfig"})
