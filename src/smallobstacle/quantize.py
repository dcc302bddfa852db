"""INT8 graphs: onnxruntime's static quantisation of the exported network.

``quantize_export(segmenter, record_feeds(segmenter, frames), out_dir)`` takes a
:class:`~smallobstacle.segmenters.network.NetworkSegmenter` on the onnxruntime backend
(float32 graphs, :mod:`smallobstacle.export`) and writes INT8 graphs of the same four
parts to ``out_dir``:

1. **Calibration inputs**: the segmenter runs on the calibration frames and every input
   it feeds each graph is recorded (:func:`record_feeds`), so the calibration sees what
   run time sees: the same resize, normalisation, HHA with the tracked plane, ROI
   cut-out and propagated skips. Frames come in consecutive pairs (a reset before each
   pair), so the decoder also sees propagated skips.
2. **Quantisation** (``onnxruntime.quantization.quantize_static``): QDQ format,
   per-channel INT8 weights, UINT8 activations (the pair onnxruntime's VNNI kernels
   use), MinMax calibration, after onnxruntime's ``quant_pre_process`` (shape inference
   and graph optimisation).
3. **What stays in float**: the flow graph (:data:`FLOAT_GRAPHS`: its bilinear
   ``GridSample`` warp moves features by sub-pixel amounts that 8 bits would round
   away), copied unchanged; ``Resize`` and ``GridSample`` nodes are left out of every
   quantised graph (:data:`FLOAT_OPS`). Both lists go into the manifest and the report.

The manifest is the float export's with ``"precision": "int8"``, the new files' SHA-256,
``"float_fingerprint"`` (the float network's :func:`~smallobstacle.export.net_fingerprint`,
also kept as ``"fingerprint"``, so :meth:`~smallobstacle.export.OrtBackend.from_net`
refuses INT8 graphs of another model with one line) and ``"float"``: the float graphs
and op types.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from smallobstacle.frame import Frame, InputError
from smallobstacle.sources.base import with_sequence_starts

FLOAT_GRAPHS = ("flow",)
FLOAT_OPS = ("Resize", "GridSample")


def record_feeds(segmenter, frames: Iterable[Frame]) -> dict[str, list[dict[str, np.ndarray]]]:
    """Run ``segmenter`` (onnxruntime backend) on ``frames`` and return, per graph name,
    the list of input feeds (``{input name: array}``) it gave that graph. A sequence start
    (``with_sequence_starts``) resets the segmenter."""
    backend = segmenter.backend
    if not hasattr(backend, "sessions"):
        raise InputError("INT8 calibration records the onnxruntime graphs' inputs: build the "
                         "segmenter with backend='onnxruntime'")
    feeds: dict[str, list[dict[str, np.ndarray]]] = {name: [] for name in backend.sessions}
    run = backend._run

    def recording(name: str, inputs: list[np.ndarray]) -> list[np.ndarray]:
        names = backend.manifest["graphs"][name]["inputs"]
        feeds[name].append({k: np.array(v, copy=True) for k, v in zip(names, inputs,
                                                                      strict=True)})
        return run(name, inputs)

    backend._run = recording  # an instance attribute over the method, removed below
    try:
        for starts, frame in with_sequence_starts(frames):
            if starts:
                segmenter.reset()
            segmenter.step(frame)
    finally:
        del backend._run
    return feeds


def calibration_pairs(frames: Iterable[Frame], count: int, total: int) -> list[Frame]:
    """``count`` frames (rounded up to pairs) from a stream of ``total``: consecutive pairs
    spread evenly over it, each pair marked as a sequence start (``extras["sequence"]``
    made unique), so a segmenter is reset before each. An :class:`InputError` when the
    stream has fewer than ``count`` frames."""
    if total < count:
        raise InputError(f"calibration: {total} frames, fewer than the {count} asked "
                         "(--calibration-frames)")
    pairs = (count + 1) // 2
    starts = set(np.linspace(0, max(total - 2, 0), pairs).round().astype(int).tolist())
    out: list[Frame] = []
    for i, frame in enumerate(frames):
        first = i in starts
        if first or (i - 1) in starts:  # a pair across a sequence boundary is two starts
            pair = i if first else i - 1
            frame.extras["sequence"] = f"calibration-{pair}-{frame.extras.get('sequence')}"
            out.append(frame)
        if len(out) >= 2 * pairs:
            break
    if len(out) < count:
        raise InputError(f"calibration: only {len(out)} frames could be read, fewer than the "
                         f"{count} asked (--calibration-frames)")
    return out


class _Reader:
    """onnxruntime's ``CalibrationDataReader`` protocol over recorded feeds."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]) -> None:
        self._it = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)

    def rewind(self) -> None:  # not needed by MinMax; part of the protocol
        pass


def _float_nodes(model_path: Path) -> list[str]:
    import onnx

    model = onnx.load(str(model_path))
    return [n.name for n in model.graph.node if n.op_type in FLOAT_OPS]


def quantize_graph(src: Path, dst: Path, feeds: list[dict[str, np.ndarray]]) -> list[str]:
    """One graph ``src`` → INT8 QDQ ``dst``, calibrated on ``feeds``. Returns the names of
    the nodes left in float (:data:`FLOAT_OPS`)."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not feeds:
        raise InputError(f"{src.name}: no calibration inputs were recorded for it")
    reader = type("Reader", (_Reader, CalibrationDataReader), {})(feeds)
    with tempfile.TemporaryDirectory(prefix="smallobstacle-int8-") as tmp:
        pre = Path(tmp) / src.name
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        excluded = _float_nodes(pre)
        quantize_static(str(pre), str(dst), reader, quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8, calibrate_method=CalibrationMethod.MinMax,
                        nodes_to_exclude=excluded)
    return excluded


def quantize_export(segmenter, feeds: dict[str, list[dict[str, np.ndarray]]],
                    out_dir: str | Path) -> dict:
    """INT8 graphs of ``segmenter``'s float onnxruntime export, calibrated on ``feeds``
    (:func:`record_feeds`), written to ``out_dir`` with their manifest (module docstring).
    Returns the manifest."""
    from smallobstacle.export import _sha256

    backend = segmenter.backend
    float_manifest = backend.manifest
    if float_manifest.get("precision", "fp32") != "fp32":
        raise InputError(f"{backend.dir}: already quantised; calibrate from the float graphs")
    out = Path(out_dir)
    if (out / "manifest.json").exists():
        raise InputError(f"{out}: holds an export already; name a new or empty folder")
    out.mkdir(parents=True, exist_ok=True)
    manifest = {**json.loads(json.dumps(float_manifest)), "precision": "int8",
                "float_fingerprint": float_manifest["fingerprint"],
                "calibration_frames": len(feeds.get("stage1_encoder", [])),
                "float": {"graphs": [], "ops": list(FLOAT_OPS), "nodes": {}}}
    for name, graph in float_manifest["graphs"].items():
        src, dst = backend.dir / graph["file"], out / graph["file"]
        if name in FLOAT_GRAPHS:
            shutil.copyfile(src, dst)
            manifest["float"]["graphs"].append(name)
        else:
            manifest["float"]["nodes"][name] = quantize_graph(src, dst, feeds[name])
        manifest["graphs"][name]["sha256"] = _sha256(dst)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def int8_parity(float_backend, int8_backend, feeds: dict[str, list[dict[str, np.ndarray]]],
                limit: int = 8) -> dict[str, dict]:
    """Float against INT8 graphs on up to ``limit`` recorded feeds per graph:
    ``{"max_abs_diff": {graph: d}, "compared_magnitude": {graph: max |output|}}`` over
    every output of each graph (logits, features, skips)."""
    diffs, magnitude = {}, {}
    for name, graph_feeds in feeds.items():
        d = m = 0.0
        for feed in graph_feeds[:limit]:
            a = float_backend.sessions[name].run(None, feed)
            b = int8_backend.sessions[name].run(None, feed)
            d = max([d, *(float(np.abs(x - y).max()) for x, y in zip(a, b, strict=True))])
            m = max([m, *(float(np.abs(x).max()) for x in a)])
        diffs[name], magnitude[name] = d, m
    return {"max_abs_diff": diffs, "compared_magnitude": magnitude}
