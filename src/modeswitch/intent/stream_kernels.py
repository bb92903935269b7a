"""The per-slot updates of both recognisers, compiled (numba, as MiniRocket's reference code).

A slot's update is a few hundred thousand multiply-adds; written as numpy calls it took ~40
calls of ~1 us overhead each, which cost more than the arithmetic. Here an update is one call:

- the network: each layer's ring of recent inputs takes the new slot, then one BLAS product of
  every stream's taps with the layer's weights (numba's own loops there were five times slower),
  LeakyReLU, the running and recent-window means, the dense layers and the softmax, in float32
  as the numpy version (the same products, summed in another order);
- the feature recogniser: the convolutions in float64 from the same float32 inputs with weights
  -1 and 2 (exact in any order, so the indicators equal the batch ones). Each stream keeps its
  last indicators and their coefficient sum (the share); a slot flips a few per cent of them
  (letters: ~8 %), so the share follows by adding or removing just those rows instead of
  summing all (``follow_flips`` finds them 8 at a time). It then differs from the batch sum by
  rounding only (~1e-15 relative).

The ensemble's ``ensemble_step`` runs both steps and their mean in one call: one dispatch and no
numpy temporaries (a fifth of its cost, ~10 us, had been the two calls, their checks and the
mean). Each step first tests that the slot and its normalised values are finite and returns
False, moving nothing, if not.

The state lives in the caller's arrays; the functions read the weights and update the state.
``cache=True`` keeps the compiled code beside this file, so it is compiled once per install.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from modeswitch.intent.rocket_features import KERNEL_LENGTH


@njit(cache=True)
def normalises_finitely(x: np.ndarray, mean: np.ndarray, spread: np.ndarray, divide: bool) -> bool:
    """Whether every value of a slot (n, channels) and its normalised value are finite, the
    latter computed as the step does: (x - mean) / spread or (x - mean) * spread in float32
    (a finite value far out can overflow there). The steps test it first, so a slot they
    refuse moves no state."""
    for s in range(x.shape[0]):
        for c in range(x.shape[1]):
            shifted = x[s, c] - mean[c]
            value = shifted / spread[c] if divide else shifted * spread[c]
            if not np.isfinite(value):
                return False
    return True


@njit(cache=True)
def ensemble_step(
    x: np.ndarray,  # (n, channels) float32, raw
    fcn_state: tuple,  # fcn_step's arguments between x and out
    rocket_state: tuple,  # rocket_step's arguments between x and out
    member_out: np.ndarray,  # (n, classes) float32: scratch for the network's L(t)
    out: np.ndarray,  # (n, classes) float32: the mean of both members' L(t)
) -> bool:
    """Both members' steps and their mean in one call (one dispatch, no numpy temporaries).
    Both members' tests come before either step, so neither moves unless both will."""
    if not normalises_finitely(x, fcn_state[0], fcn_state[1], False):
        return False
    if not normalises_finitely(x, rocket_state[0], rocket_state[1], True):
        return False
    fcn_step(x, *fcn_state, member_out)
    rocket_step(x, *rocket_state, out)
    half = np.float32(0.5)
    for s in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[s, k] = (member_out[s, k] + out[s, k]) * half
    return True


@njit(cache=True)
def rocket_step(
    x: np.ndarray,  # (n, channels) float32, raw
    mean: np.ndarray,  # (channels,) float32
    std: np.ndarray,  # (channels,) float32
    views: np.ndarray,  # (G, channels) float64, 0/1
    buffer: np.ndarray,  # (n, 2 * reach, G) float64: every slot at p and p + reach
    position: np.ndarray,  # (1,) int64: where the last slot was written; advanced here
    row_table: np.ndarray,  # (reach, D * 9) buffer rows of the taps, for each position
    triples: np.ndarray,  # (84, 3) the weight-2 taps of each kernel
    biases: np.ndarray,  # (pairs, B)
    coef: np.ndarray,  # (pairs * B, M) float32, M = gates * poolings * classes, gate-major
    indicators: np.ndarray,  # (n, pairs * B rounded up to 8) bool: the last slot's, then False
    share: np.ndarray,  # (n, M) float64: the last slot's indicators @ coef
    pooled: np.ndarray,  # (n, M) float64
    decay: np.ndarray,  # (M,) each column's pooling: 1 - rate ("recent") or 1
    gain: np.ndarray,  # (M,) rate ("recent") or 1
    scale: np.ndarray,  # (M,) 1 / L ("sum"), 1 ("recent") or 0 ("mean": 1 / t instead)
    is_mean: np.ndarray,  # (M,) 1.0 where the column's pooling is "mean"
    count: np.ndarray,  # (n,) int64, slots seen; incremented here
    zero_past: bool,  # a fresh stream's past is zero (else its first slot)
    intercept: np.ndarray,  # (gates, classes)
    elapsed: np.ndarray,  # (gates, classes) logits per elapsed slot
    gate_table: np.ndarray,  # (L + 1, gates) the gates' weights by elapsed slots
    out: np.ndarray,  # (n, classes) float32: L(t)
) -> bool:
    if indicators.shape[1] % 8 or indicators.shape[1] < coef.shape[0]:
        raise ValueError("rocket_step: indicators must be whole 8-byte words, one per row")
    if not normalises_finitely(x, mean, std, True):
        return False
    n, channels = x.shape
    n_views = views.shape[0]
    reach = buffer.shape[1] // 2
    position[0] = (position[0] + 1) % reach
    write_at = position[0]
    rows = row_table[write_at]
    n_dilations = rows.shape[0] // KERNEL_LENGTH
    n_kernels = triples.shape[0]
    per_pair = biases.shape[1]
    n_gates, n_classes = intercept.shape
    width = coef.shape[1]
    normalised = np.empty(channels, dtype=np.float32)
    slot = np.empty(n_views)
    taps = np.empty((KERNEL_LENGTH, n_views))
    everything = np.empty(n_views)
    logits = np.empty((n_gates, n_classes))
    n_words = indicators.shape[1] // 8
    fresh = np.zeros(n_words * 8, dtype=np.bool_)  # this slot's indicators; the tail stays False
    fresh_words = fresh.view(np.uint64)
    flat_biases = biases.ravel()
    for s in range(n):
        for c in range(channels):
            normalised[c] = (x[s, c] - mean[c]) / std[c]
        for g in range(n_views):
            total = 0.0
            for c in range(channels):
                total += views[g, c] * np.float64(normalised[c])
            slot[g] = total
        if count[s] == 0:
            for r in range(2 * reach):
                for g in range(n_views):
                    buffer[s, r, g] = 0.0 if zero_past else slot[g]
            indicators[s, :] = False
            share[s, :] = 0.0
        for g in range(n_views):
            buffer[s, write_at, g] = slot[g]
            buffer[s, write_at + reach, g] = slot[g]
        for d in range(n_dilations):
            for j in range(KERNEL_LENGTH):
                for g in range(n_views):
                    taps[j, g] = buffer[s, rows[d * KERNEL_LENGTH + j], g]
            for g in range(n_views):
                total = 0.0
                for j in range(KERNEL_LENGTH):
                    total += taps[j, g]
                everything[g] = total
            for k in range(n_kernels):
                a, b, c3 = triples[k, 0], triples[k, 1], triples[k, 2]
                first_pair = (d * n_kernels + k) * n_views
                if per_pair == 1:  # the usual case, and a loop the compiler vectorises
                    for g in range(n_views):
                        picked = taps[a, g] + taps[b, g] + taps[c3, g]
                        value = 3.0 * picked - everything[g]  # 2 picked - (everything - picked)
                        fresh[first_pair + g] = value > flat_biases[first_pair + g]
                    continue
                for g in range(n_views):
                    picked = taps[a, g] + taps[b, g] + taps[c3, g]
                    value = 3.0 * picked - everything[g]
                    pair = first_pair + g
                    for q in range(per_pair):
                        fresh[pair * per_pair + q] = value > biases[pair, q]
        follow_flips(fresh_words, indicators[s].view(np.uint64), coef, share[s])
        indicators[s, :] = fresh
        count[s] += 1
        t = count[s]
        for m in range(width):
            pooled[s, m] = pooled[s, m] * decay[m] + gain[m] * share[s, m]
        for gate in range(n_gates):
            for k in range(n_classes):
                logits[gate, k] = intercept[gate, k] + t * elapsed[gate, k]
        poolings = width // (n_gates * n_classes)
        for gate in range(n_gates):
            for p in range(poolings):
                for k in range(n_classes):
                    m = (gate * poolings + p) * n_classes + k
                    weight = scale[m] + is_mean[m] / t
                    logits[gate, k] += weight * pooled[s, m]
        row_of_gates = min(t, gate_table.shape[0] - 1)
        best = -np.inf
        blended = np.zeros(n_classes)
        for k in range(n_classes):
            for gate in range(n_gates):
                blended[k] += gate_table[row_of_gates, gate] * logits[gate, k]
            best = max(best, blended[k])
        total = 0.0
        for k in range(n_classes):
            blended[k] = np.exp(blended[k] - best)
            total += blended[k]
        for k in range(n_classes):
            out[s, k] = blended[k] / total
    return True


def _lowest_bit_table(de_bruijn: int) -> np.ndarray:
    """The index of a power of two p's bit, at ((p * de_bruijn) mod 2**64) >> 58."""
    table = np.zeros(64, dtype=np.int64)
    for bit in range(64):
        table[(((1 << bit) * de_bruijn) % 2**64) >> 58] = bit
    return table


_DE_BRUIJN_SEQUENCE = 0x03F79D71B4CB0A89
_LOWEST_BIT = _lowest_bit_table(_DE_BRUIJN_SEQUENCE)
_DE_BRUIJN = np.uint64(_DE_BRUIJN_SEQUENCE)


@njit(cache=True)
def follow_flips(
    fresh: np.ndarray,  # (words,) uint64: this slot's indicators, 8 per word (one per byte)
    last: np.ndarray,  # (words,) uint64: the last slot's
    coef: np.ndarray,  # (rows, M) float32
    share: np.ndarray,  # (M,) float64: last @ coef, becomes fresh @ coef
) -> None:
    """Add the coefficients of the indicators that turned on and subtract those that turned
    off, in row order (as a test per row would). A slot flips a few per cent of them (letters:
    ~8 %); a branch per row mispredicted on each flip and cost a third of the update, so the
    flips are found 8 rows at a time from the XOR of the words, each set byte's row from its
    lowest bit (little-endian bytes: the lowest bit is the first row)."""
    width = coef.shape[1]
    for w in range(fresh.shape[0]):
        changed = fresh[w] ^ last[w]
        while changed != 0:
            lowest = changed & (~changed + np.uint64(1))
            row = w * 8 + (_LOWEST_BIT[(lowest * _DE_BRUIJN) >> np.uint64(58)] >> 3)
            sign = 2.0 * np.float64((fresh[w] & lowest) != 0) - 1.0  # no branch to mispredict
            for m in range(width):
                share[m] += sign * coef[row, m]
            changed ^= lowest


@njit(cache=True)
def fcn_step(
    x: np.ndarray,  # (n, channels) float32, raw
    mean: np.ndarray,  # (channels,) float32
    scale: np.ndarray,  # (channels,) float32: 1 / std
    layers: np.ndarray,  # (layers, 7) int64: kernel, dilation, in, out; weight, bias, window at
    weights: np.ndarray,  # float32: each layer's (kernel * in, out) tap-major block, its biases
    windows: np.ndarray,  # (n, total) float32: each layer's ring of its last inputs
    positions: np.ndarray,  # (layers,) int64: where each ring wrote last (every stream alike)
    total: np.ndarray,  # (n, filters) float64: running sum of the last layer's features
    count: np.ndarray,  # (n,) int64; incremented here
    ring: np.ndarray,  # (W, n, filters) float64: the last W features (W = 0: no recent pooling)
    ring_position: np.ndarray,  # (1,) int64: where this slot's features go; advanced here
    recent_total: np.ndarray,  # (n, filters) float64
    dense_w: np.ndarray,  # (pooled, units) float32
    dense_b: np.ndarray,
    head_w: np.ndarray,  # (units, classes) float32
    head_b: np.ndarray,
    negative_slope: float,
    out: np.ndarray,  # (n, classes) float32: L(t)
) -> bool:
    if not normalises_finitely(x, mean, scale, False):
        return False
    n, channels = x.shape
    slope = np.float32(negative_slope)
    h = np.empty((n, channels), dtype=np.float32)
    for s in range(n):
        for c in range(channels):
            h[s, c] = (x[s, c] - mean[c]) * scale[c]
    for layer in range(layers.shape[0]):
        kernel, dilation = layers[layer, 0], layers[layer, 1]
        width_in, width_out = layers[layer, 2], layers[layer, 3]
        w_at, b_at, win_at = layers[layer, 4], layers[layer, 5], layers[layer, 6]
        span = (kernel - 1) * dilation + 1
        # a ring of 2 * span slots, each written at p and p + span: the last span slots are
        # always the contiguous run p + 1 ... p + span, oldest first
        p = (positions[layer] + 1) % span
        positions[layer] = p
        first, second = win_at + p * width_in, win_at + (p + span) * width_in
        taps = np.empty((n, kernel * width_in), dtype=np.float32)
        for s in range(n):
            window = windows[s]
            window[first : first + width_in] = h[s, :width_in]
            window[second : second + width_in] = h[s, :width_in]
            for tap in range(kernel):
                row = win_at + (p + 1 + tap * dilation) * width_in
                taps[s, tap * width_in : (tap + 1) * width_in] = window[row : row + width_in]
        # one BLAS product for every stream (numba's own loops here were 5x slower)
        block = weights[w_at:b_at].reshape(kernel * width_in, width_out)
        h = np.dot(taps, block)
        for s in range(n):
            for o in range(width_out):
                value = h[s, o] + weights[b_at + o]
                h[s, o] = max(value, slope * value)  # LeakyReLU, slope in [0, 1)
    filters = total.shape[1]
    recent = ring.shape[0]
    at = ring_position[0]
    pooled = np.empty((n, dense_w.shape[0]), dtype=np.float32)
    for s in range(n):
        count[s] += 1
        for f in range(filters):
            total[s, f] += h[s, f]
            pooled[s, f] = total[s, f] / count[s]
        if recent:
            seen = min(count[s], recent)
            for f in range(filters):
                recent_total[s, f] += h[s, f]
                recent_total[s, f] -= ring[at, s, f]
                ring[at, s, f] = h[s, f]
                pooled[s, filters + f] = recent_total[s, f] / seen
    z = np.dot(pooled, dense_w)
    for s in range(n):
        for u in range(dense_w.shape[1]):
            value = z[s, u] + dense_b[u]
            z[s, u] = max(value, slope * value)
    logits = np.dot(z, head_w)
    n_classes = head_w.shape[1]
    for s in range(n):
        best = -np.inf
        for k in range(n_classes):
            logits[s, k] += head_b[k]
            best = max(best, logits[s, k])
        norm = 0.0
        for k in range(n_classes):
            out[s, k] = np.exp(logits[s, k] - best)
            norm += out[s, k]
        for k in range(n_classes):
            out[s, k] /= norm
    if recent:
        ring_position[0] = (at + 1) % recent
    return True
