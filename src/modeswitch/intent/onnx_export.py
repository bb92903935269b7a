"""The streaming recogniser's per-slot step as an ONNX graph, and a recogniser running it.

``export_intent(model)`` re-expresses one ``update`` of the model's stream as a torch module
over the trained weights (``StreamStep`` for the network, ``RocketStep`` for the feature
recogniser, ``EnsembleStep`` for the mean of both: ``intent/rocket_onnx.py``) and exports
it: inputs ``k_t`` (sessions, channels) raw commands and every state tensor, outputs
``beliefs`` (sessions, classes) and the next state. The state is explicit, so a robot
computer runs the graph slot by slot with nothing but onnxruntime: feed each ``<name>_next``
output back as ``<name>`` at the next slot, start from zeros, and zero a session's rows to
restart it. The math is the streaming update's: for the network float32 convolutions over
ring buffers of the last inputs and float64 running sums for the global and the
recent-window means; for the feature recogniser float64 throughout.

``OnnxIntentModel`` (from a saved export or from a recogniser) has ``stream(n)`` like
``IntentRecogniser``; its ``OnnxStreamingRecogniser`` has the ``update``/``reset`` protocol
the runtime uses, on a single-threaded onnxruntime session.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from modeswitch import __version__
from modeswitch.errors import ModelFileError, ModeswitchError, renamed, renamed_names
from modeswitch.intent.inputs import check_slot, stream_selection
from modeswitch.intent.model import IntentRecogniser
from modeswitch.intent.rocket_onnx import EnsembleStep, RocketStep, rocket_state_layout
from modeswitch.intent.rocket_stream import rocket_description
from modeswitch.intent.streaming import StreamWeights
from modeswitch.onnx_support import (
    OPSET,
    SESSIONS,
    GraphExport,
    check_sealed,
    check_signature,
    export_module,
    inference_session,
    read_export,
    sealed,
    tensor_spec,
)

FORMAT = "modeswitch-intent-onnx"
STEM = "intent_step"
_DTYPES = {"float32": np.float32, "float64": np.float64, "int64": np.int64}


def state_layout(weights: StreamWeights) -> list[dict[str, Any]]:
    """The state tensors of one step, in graph input order: name, dtype, per-session shape."""
    widths = [int(weights.mean.shape[0])] + [int(b.shape[0]) for b in weights.conv_b]
    features = widths[-1]
    layout = [
        {"name": f"window_{i}", "dtype": "float32", "shape": [(k - 1) * d + 1, widths[i]]}
        for i, (k, d) in enumerate(zip(weights.kernels, weights.dilations, strict=True))
    ]
    layout += [
        {"name": "sum", "dtype": "float64", "shape": [features]},
        {"name": "count", "dtype": "int64", "shape": []},
    ]
    if weights.recent_window:
        layout += [
            {"name": "ring", "dtype": "float32", "shape": [weights.recent_window, features]},
            {"name": "recent_sum", "dtype": "float64", "shape": [features]},
        ]
    return layout


class StreamStep(nn.Module):
    """One ``StreamingRecogniser.update`` for every session as a pure function of the state.

    The ring of recent features is a float32 shift register per session (its oldest entry is
    the feature of W slots ago, or zero); the numpy recogniser keeps the same float32 values
    (exactly, as float64) at one ring position shared by all streams. No position input is
    needed, and a session restarts by zeroing its rows.
    """

    def __init__(self, weights: StreamWeights) -> None:
        super().__init__()

        def constant(name: str, array: np.ndarray) -> None:
            self.register_buffer(name, torch.from_numpy(np.array(array, dtype=np.float32)))

        constant("mean", weights.mean)
        constant("scale", weights.scale)
        for i, (w, b) in enumerate(zip(weights.conv_w, weights.conv_b, strict=True)):
            constant(f"conv_w_{i}", w)
            constant(f"conv_b_{i}", b)
        for name in ("dense_w", "dense_b", "head_w", "head_b"):
            constant(name, getattr(weights, name))
        self.n_convs = len(weights.kernels)
        self.dilations = list(weights.dilations)
        self.slope = float(weights.negative_slope)
        self.window = int(weights.recent_window)

    def forward(self, k_t: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        n = self.n_convs
        h, windows = self._features(k_t, state[:n])
        total, count = state[n] + h.double(), state[n + 1] + 1
        slots = count.double()[:, None]
        pooled, rest = (total / slots).float(), []
        if self.window:
            ring, recent = state[n + 2], state[n + 3]
            recent = recent + h.double() - ring[:, 0].double()
            recent_mean = (recent / torch.clamp(slots, max=float(self.window))).float()
            pooled = torch.cat([pooled, recent_mean], dim=1)
            rest = [_shift_in(ring, h), recent]
        z = F.leaky_relu(pooled @ self.dense_w + self.dense_b, self.slope)
        beliefs = torch.softmax(z @ self.head_w + self.head_b, dim=1)
        return (beliefs, *windows, total, count, *rest)

    def _features(
        self, k_t: torch.Tensor, windows: tuple[torch.Tensor, ...]
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The last conv layer's features (sessions, filters) and the updated input windows."""
        h = (k_t - self.mean) * self.scale
        updated = []
        for i, window in enumerate(windows):
            window = _shift_in(window, h)
            taps = window if self.dilations[i] == 1 else window[:, :: self.dilations[i]]
            h = taps.flatten(1) @ getattr(self, f"conv_w_{i}") + getattr(self, f"conv_b_{i}")
            h = F.leaky_relu(h, self.slope)
            updated.append(window)
        return h, updated


def _shift_in(buffer: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """(sessions, length, width) with the oldest entry dropped and ``value`` appended (also
    for length 1, so that the buffer stays an input of the graph)."""
    return torch.cat([buffer[:, 1:], value[:, None]], dim=1)


def initial_state(layout: list[dict[str, Any]], n_sessions: int) -> dict[str, np.ndarray]:
    return {
        s["name"]: np.zeros((n_sessions, *s["shape"]), dtype=_DTYPES[s["dtype"]]) for s in layout
    }


def export_intent(model: IntentRecogniser, source: dict[str, Any] | None = None) -> GraphExport:
    """The streaming step of a fitted recogniser as ``intent_step.onnx`` + its sidecar."""
    step, layout = step_module(model)
    names = [s["name"] for s in layout]
    example = (
        torch.zeros(2, len(model.channels_)),
        *(torch.from_numpy(a) for a in initial_state(layout, 2).values()),
    )
    outputs = ["beliefs", *(f"{n}_next" for n in names)]
    dynamic = {n: {0: SESSIONS} for n in ["k_t", *names, *outputs]}
    graph = export_module(step, example, ["k_t", *names], outputs, dynamic)
    return sealed(STEM, graph, _sidecar(model, layout, source or {}))


def step_module(model: IntentRecogniser) -> tuple[nn.Module, list[dict[str, Any]]]:
    """The step of the model's method (the network's, the feature recogniser's or the mean
    of both) and its state layout."""
    model._require_fitted()
    parts: list[tuple[nn.Module, list[dict[str, Any]]]] = []
    if model.network_ is not None:
        weights = model._stream_weights()
        parts.append((StreamStep(weights), state_layout(weights)))
    if model.rocket_ is not None:
        rocket = RocketStep(model.rocket_, model.mean_, model.std_)
        parts.append((rocket, rocket_state_layout(model.rocket_)))
    if len(parts) == 1:
        return parts[0]
    (network, first), (rocket, second) = parts
    return EnsembleStep(network, rocket, len(first)), first + second  # type: ignore[arg-type]


def signature(
    n_channels: int, n_classes: int, layout: list[dict[str, Any]]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The step graph's inputs and outputs (``tensor_spec``s), as its sidecar lists them."""
    inputs = [
        tensor_spec("k_t", "float32", [SESSIONS, n_channels]),
        *(tensor_spec(s["name"], s["dtype"], [SESSIONS, *s["shape"]]) for s in layout),
    ]
    outputs = [
        tensor_spec("beliefs", "float32", [SESSIONS, n_classes]),
        *(tensor_spec(f"{s['name']}_next", s["dtype"], [SESSIONS, *s["shape"]]) for s in layout),
    ]
    return inputs, outputs


def _sidecar(
    model: IntentRecogniser, layout: list[dict[str, Any]], source: dict[str, Any]
) -> dict[str, Any]:
    inputs, outputs = signature(len(model.channels_), len(model.classes_), layout)
    return {
        "format": FORMAT,
        "format_version": 1,
        "graph": f"{STEM}.onnx",
        "opset": OPSET,
        "producer": {"modeswitch": __version__, "torch": torch.__version__},
        "usage": (
            "Call once per slot with k_t, the raw commands of every session (no normalisation: "
            "the graph applies it), and the state; feed each output '<name>_next' back as input "
            "'<name>' at the next slot. Initial state: all zeros. To restart a session, zero its "
            "rows (axis 0) of every state tensor. 'beliefs' is L(t), softmax over 'classes'."
        ),
        "classes": list(model.classes_),
        "channels": list(model.channels_),
        "normalisation": {
            "mean": model.mean_.tolist(),
            "std": model.std_.tolist(),
            "applied_in_graph": True,
        },
        "method": model.params.method,
        **_descriptions(model),
        "inputs": inputs,
        "outputs": outputs,
        "state": [
            {
                "input": s["name"],
                "output": f"{s['name']}_next",
                "dtype": s["dtype"],
                "shape": [SESSIONS, *s["shape"]],
                "initial": 0,
            }
            for s in layout
        ],
        "source": source,
    }


def _descriptions(model: IntentRecogniser) -> dict[str, Any]:
    """What the sidecar says of the parts: the network's architecture, the feature
    recogniser's settings."""
    out: dict[str, Any] = {}
    if model.network_ is not None:
        arch = model.network_.arch
        out["architecture"] = {
            "filters": arch.filters,
            "kernel_sizes": list(arch.kernel_sizes),
            "dilations": list(arch.dilations),
            "dense_units": arch.dense_units,
            "negative_slope": arch.negative_slope,
            "recent_window": arch.recent_window,
        }
    if model.rocket_ is not None:
        out["rocket"] = rocket_description(model.rocket_)
    return out


class OnnxIntentModel:
    """An exported streaming step on onnxruntime, with ``stream(n)`` like IntentRecogniser."""

    def __init__(self, graph: bytes, sidecar: dict[str, Any], origin: str = "export") -> None:
        self.sidecar = sidecar
        self.classes_, self.channels_, self.layout = _check_sidecar(sidecar, origin)
        self.session = inference_session(graph)
        inputs, outputs = signature(len(self.channels_), len(self.classes_), self.layout)
        check_signature(self.session, inputs, outputs, origin)
        check_sealed(self.session, sidecar, origin)

    @classmethod
    def load(cls, folder: str | Path) -> OnnxIntentModel:
        """The ``intent_step`` graph of an export folder (``modeswitch export onnx``)."""
        graph, sidecar = read_export(folder, STEM, FORMAT)
        return cls(graph, sidecar, str(Path(folder) / f"{STEM}.json"))

    @classmethod
    def from_recogniser(cls, model: IntentRecogniser) -> OnnxIntentModel:
        """Export a fitted recogniser in memory and run it on onnxruntime."""
        export = export_intent(model)
        return cls(export.graph, export.sidecar)

    from_recognizer = classmethod(renamed(from_recogniser.__func__, "from_recognizer"))  # pre-#18

    def stream(self, n_streams: int = 1) -> OnnxStreamingRecogniser:
        return OnnxStreamingRecogniser(self, n_streams)


def _check_sidecar(
    sidecar: dict[str, Any], origin: str
) -> tuple[tuple[str, ...], tuple[str, ...], list[dict[str, Any]]]:
    try:
        classes = tuple(str(c) for c in sidecar["classes"])
        channels = tuple(str(c) for c in sidecar["channels"])
        layout = [
            {"name": s["input"], "dtype": s["dtype"], "shape": [int(n) for n in s["shape"][1:]]}
            for s in sidecar["state"]
        ]
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(
            f"{origin}: the description of the graph is incomplete ({exc})"
        ) from None
    if len(classes) < 2 or not channels or any(s["dtype"] not in _DTYPES for s in layout):
        raise ModelFileError(f"{origin}: needs >= 2 classes, >= 1 channel and known state dtypes")
    for name, names in (("classes", classes), ("channels", channels)):
        if len(set(names)) != len(names):
            raise ModelFileError(f"{origin}: field {name!r} must hold distinct names")
    return classes, channels, layout


class OnnxStreamingRecogniser:
    """L(t) for ``n_streams`` streams on onnxruntime; the same protocol as StreamingRecogniser.

    Two sets of state buffers take turns as the graph's inputs and outputs (onnxruntime I/O
    bindings to fixed numpy buffers), so a slot allocates nothing but the returned beliefs.
    """

    def __init__(self, model: OnnxIntentModel, n_streams: int) -> None:
        if int(n_streams) < 1:
            raise ModeswitchError(f"n_streams must be >= 1, got {n_streams}")
        self.model = model
        self.n_streams = int(n_streams)
        self.n_channels = len(model.channels_)
        self._slot = np.zeros((self.n_streams, self.n_channels), dtype=np.float32)
        self._beliefs = np.zeros((self.n_streams, len(model.classes_)), dtype=np.float32)
        self._buffers = [initial_state(model.layout, self.n_streams) for _ in range(2)]
        self._bindings = [self._bind(self._buffers[i], self._buffers[1 - i]) for i in range(2)]
        self._turn = 0  # self._buffers[self._turn] holds the current state

    def _bind(self, source: dict[str, np.ndarray], target: dict[str, np.ndarray]) -> Any:
        binding = self.model.session.io_binding()
        binding.bind_cpu_input("k_t", self._slot)
        for name, array in source.items():
            binding.bind_cpu_input(name, array)
        outputs = {"beliefs": self._beliefs, **{f"{n}_next": a for n, a in target.items()}}
        for name, array in outputs.items():
            binding.bind_output(name, "cpu", 0, array.dtype, array.shape, array.ctypes.data)
        return binding

    @property
    def slots_seen(self) -> np.ndarray:
        """How many slots each stream has received since its last reset."""
        state = self._buffers[self._turn]
        return state["count" if "count" in state else "rocket_count"].copy()

    def reset(self, stream_index: Any = None) -> None:
        """Forget the history of one stream, a list of streams, or (None) all of them."""
        index = stream_selection(stream_index, self.n_streams)
        for array in self._buffers[self._turn].values():
            array[index] = 0

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        self._slot[...] = check_slot(k_t, self.n_streams, self.n_channels)
        self.model.session.run_with_iobinding(self._bindings[self._turn])
        self._turn = 1 - self._turn
        return self._beliefs.copy()


def verify_intent(
    model: IntentRecogniser, export: GraphExport, sessions: int = 3, slots: int = 64, seed: int = 0
) -> float:
    """Largest |onnxruntime - numpy streaming| belief difference over ``slots`` random slots
    (drawn around the channel normalisation) of ``sessions`` sessions."""
    rng = np.random.default_rng(seed)
    ours = model.stream(sessions)
    theirs = OnnxIntentModel(export.graph, export.sidecar).stream(sessions)
    worst = 0.0
    for _ in range(slots):
        k = model.mean_ + model.std_ * rng.standard_normal((sessions, len(model.channels_)))
        worst = max(worst, float(np.abs(ours.update(k) - theirs.update(k)).max()))
    return worst


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"OnnxStreamingRecognizer": "OnnxStreamingRecogniser"})
