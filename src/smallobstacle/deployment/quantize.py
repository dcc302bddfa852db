"""INT8 graphs: onnxruntime's static quantisation of the exported network.

``quantize_export(segmenter, record_feeds(segmenter, frames), out_dir)`` takes a
:class:`~smallobstacle.segmenters.network.NetworkSegmenter` on the onnxruntime backend
(float32 graphs, :mod:`smallobstacle.deployment.export`) and writes INT8 graphs of the same four
parts to ``out_dir``:

1. **Calibration inputs**: the segmenter runs on the calibration frames and every input
   it feeds each graph is recorded (:func:`record_feeds`), so the calibration sees what
   run time sees: the same resize, normalisation, HHA with the tracked plane, ROI
   cut-out and propagated skips. Frames come in consecutive pairs (a reset before each
   pair), so the decoder also sees propagated skips.
2. **Quantisation** (``onnxruntime.quantization.quantize_static``): QDQ format,
   per-channel INT8 weights, UINT8 activations (the pair onnxruntime's VNNI kernels
   use), Percentile calibration (:data:`CALIBRATION_METHOD`; or MinMax or Entropy:
   ``export --calibration-method``, :data:`CALIBRATION_METHODS`), after onnxruntime's
   ``quant_pre_process`` (shape inference and graph optimisation). Calibration runs at
   most :data:`CALIBRATION_STRIDE` inputs at a time, in strides as equal as can be
   (:func:`calibration_stride`), and once per graph (the search's trials reuse its
   ranges).
3. **What stays in float**: the flow graph (:data:`FLOAT_GRAPHS`: its bilinear
   ``GridSample`` warp moves features by sub-pixel amounts that 8 bits would round
   away) and the graphs the caller names (``export --keep-float``, by default stage 1's
   encoder, :data:`DEFAULT_FLOAT_GRAPHS`), copied unchanged;
   ``Resize`` and ``GridSample`` nodes are left out of every quantised graph
   (:data:`FLOAT_OPS`). Then **the layers whose quantisation costs accuracy**
   (:func:`quantize_graph`): a graph whose outputs, INT8 against float on (up to 8 of)
   the calibration inputs, keep a signal-to-quantisation-noise ratio of at least
   ``min_sqnr_db`` (:data:`TARGET_SQNR_DB`) is kept whole; else its module groups go
   back to float one at a time, each round the group whose return helps most, until it
   does or ``max_float_groups`` (:data:`MAX_FLOAT_GROUPS`) are back. A group
   (:func:`node_groups`) is a node name's first path component without indices
   (``agant`` for ``/agant.3/agant.3.0/Conv``), or, where that would be more than a
   quarter of the graph (a backbone's ``features``), one layer of it (``features.3``,
   both branches); the nodes the optimiser adds without a name (HardSwish's
   ``HardSigmoid`` and ``Mul``) are named after their op type and grouped by it.
   On the shipped model this finds the stage-1 decoder's ``agant`` convolutions, the
   1x1 layers that read the encoder's fused features and skips: with them in INT8 the
   decoder's logits fell to 2 dB (a third of the pixels changed class), with them in
   float 36 dB (docs/benchmarks.md). ``reduce_range`` (``export --reduce-range``, the
   default; ``--no-reduce-range``) quantises weights to 7 bits, onnxruntime's advice for
   x86 CPUs without VNNI; with the 32 dB search it also held the bounds on a VNNI CPU,
   where 8-bit weights left stage 2 at 18 dB. The default recipe and what it was measured
   to hold: the comment at :data:`TARGET_SQNR_DB`.
   Every list goes into the manifest and the report.

The manifest is the float export's with ``"precision": "int8"``, the new files' SHA-256,
``"float_fingerprint"`` (the float network's
:func:`~smallobstacle.deployment.export.net_fingerprint`,
also kept as ``"fingerprint"``, so :meth:`~smallobstacle.deployment.export.OrtBackend.from_net`
refuses INT8 graphs of another model with one line) and ``"float"``: the float graphs
and op types.
"""

from __future__ import annotations

import inspect
import json
import logging
import re
import shutil
import tempfile
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from smallobstacle.frame import Frame, InputError
from smallobstacle.sources.base import with_sequence_starts

log = logging.getLogger(__name__)

FLOAT_GRAPHS = ("flow",)
FLOAT_OPS = ("Resize", "GridSample")
# The default recipe (``export --precision int8``'s defaults, issue 35): percentile
# calibration on 96 frames, stage 1's encoder kept in float whole, 7-bit weights, and a
# graph whose outputs keep less than 32 dB of SQNR gives up to 5 module groups back to
# float. On the shipped model it holds issue 20's bounds (ODR within 1 point, NOFP within
# 0.2 of float) on both whole test splits, on an AVX2 CPU (ODR 0 / 0, NOFP +0.02 / +0.05
# on the 100-frame report) and on an AVX-512 VNNI one (300 frames: ODR 0 / -0.7 points,
# NOFP -0.04 / +0.02); MinMax with nothing in float and a 12 dB bar, the earlier
# default, missed the ODR bound indoors by one obstacle on VNNI (-1.5 points) and by 5.9
# points on AVX2 (docs/benchmarks.md#int8-on-onnxruntime). The search takes 8-10 minutes
# on two cores instead of one.
TARGET_SQNR_DB = 32.0   # outputs at least this close to float keep a graph whole
MAX_FLOAT_GROUPS = 5    # module groups a graph may give back to float
CALIBRATION_FRAMES = 96
CALIBRATION_METHOD = "percentile"
REDUCE_RANGE = True
DEFAULT_FLOAT_GRAPHS = ("stage1_encoder",)  # kept float whole (the flow graph always is)
SQNR_FEEDS = 8          # calibration inputs the SQNR is measured on
# Calibration runs over this many inputs at a time: onnxruntime's calibrators keep every
# output of every tensor of the inputs they are given until they reduce them (to extremes
# or histograms), and the shipped stage 2's percentile calibration on 96 inputs at once
# ran out of 24 GiB. MinMax over strides is exactly MinMax over all; the histograms are
# merged stride by stride.
CALIBRATION_STRIDE = 16
# How the activations' ranges are calibrated (onnxruntime's CalibrationMethod): MinMax
# takes each tensor's extremes over the calibration inputs; Percentile clips each at the
# 99.999th percentile of its absolute values (a histogram per tensor), Entropy picks the
# range whose 8-bit histogram keeps most of the float one's information.
CALIBRATION_METHODS = {"minmax": "MinMax", "percentile": "Percentile", "entropy": "Entropy"}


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


def calibration_shares(counts: list[int | None], asked: int) -> list[int]:
    """The calibration frames to draw from each source of ``counts`` frames (None: a
    stream of unknown length, taken to hold ``asked``): ``asked`` in all when they hold
    that many, in shares as equal as the sources allow; a source shorter than its share
    gives all it has, and the remainder comes from the longer ones."""
    capacity = [asked if c is None else int(c) for c in counts]
    shares, remaining = [0] * len(capacity), asked
    order = sorted(range(len(capacity)), key=capacity.__getitem__)  # the shortest first
    for k, i in enumerate(order):
        left = len(order) - k
        shares[i] = min(capacity[i], remaining if left == 1 else remaining // left)
        remaining -= shares[i]
    return shares


def calibration_frames(sources: list[Iterable[Frame]], asked: int) -> list[Frame]:
    """``asked`` calibration frames (fewer only when the sources hold fewer) from
    ``sources`` (each with a ``count``, or None for a stream of unknown length), their
    :func:`calibration_shares` each drawn by :func:`calibration_pairs`."""
    counts = [getattr(source, "count", None) for source in sources]
    frames: list[Frame] = []
    for k, (source, count, share) in enumerate(zip(sources, counts, calibration_shares(
            counts, asked), strict=True)):
        for frame in calibration_pairs(source, share, share if count is None else count):
            # the source in the pair's name: two datasets' seq000 are two sequences
            frame.extras["sequence"] = f"{k}/{frame.extras['sequence']}"
            frames.append(frame)
    return frames


def calibration_pairs(frames: Iterable[Frame], count: int, total: int) -> list[Frame]:
    """``count`` frames from a stream of ``total``: consecutive pairs spread evenly over
    it (an odd ``count``'s last one a single frame), each pair marked as a sequence start
    (``extras["sequence"]`` made unique), so a segmenter is reset before each. An
    :class:`InputError` when the stream has fewer than ``count`` frames."""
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
        if len(out) >= count:
            break
    if len(out) < count:
        raise InputError(f"calibration: only {len(out)} frames could be read, fewer than the "
                         f"{count} asked (--calibration-frames)")
    return out


class _Reader:
    """onnxruntime's ``CalibrationDataReader`` protocol over recorded feeds, with the
    ``set_range`` its strided calibration reads them by. onnxruntime wants a length that
    ``stride`` divides; the reader gives the feeds' count rounded up to it, and the last
    range reads the feeds that are left (a shorter last stride)."""

    def __init__(self, feeds: list[dict[str, np.ndarray]], stride: int = 1) -> None:
        self._feeds, self._stride = feeds, stride
        self._it = iter(feeds)

    def __len__(self) -> int:
        return -(-len(self._feeds) // self._stride) * self._stride

    def set_range(self, start_index: int, end_index: int) -> None:
        self._it = iter(self._feeds[start_index:end_index])

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)

    def rewind(self) -> None:  # not needed by MinMax; part of the protocol
        pass


def calibration_stride(count: int, most: int) -> int:
    """The feeds onnxruntime's calibrators run at a time: the fewest strides of at most
    ``most`` feeds that cover ``count``, as equal as can be, the last one shorter where
    they cannot be equal (47 feeds, at most 16: 16, 16 and 15; a prime count no longer
    falls to strides of one feed, each a pass of its own)."""
    strides = max(1, -(-count // max(1, most)))
    return max(1, -(-count // strides))


def module_group(node: str, fine: bool = False) -> str:
    """A node's module group: the first component of its ONNX name without indices
    (``/agant.3/agant.3.0/Conv`` -> ``agant``, ``/blocks.10_1/...`` -> ``blocks``,
    ``Add_2`` -> ``Add``); ``fine``: with the layer's index, the second branch's twin
    (``_1``) joined to it (``/blocks.10_1/...`` -> ``blocks.10``)."""
    head = node.strip("/").split("/")[0]
    if fine:
        return re.sub(r"_\d+$", "", head) or head
    return re.sub(r"([._]\d+)+$", "", head) or head


def node_groups(names: list[str]) -> dict[str, str]:
    """Each node's group for the float search: its :func:`module_group`, or, where that
    group holds more than a quarter of the nodes (a whole backbone: no layer to keep in
    float, INT8 would then run little of the graph), its fine group (one layer of it)."""
    coarse = {n: module_group(n) for n in names}
    sizes = Counter(coarse.values())
    return {n: module_group(n, fine=True) if 4 * sizes[g] > len(names) else g
            for n, g in coarse.items()}


def output_sqnr_db(float_session, int8_session, feeds: list[dict[str, np.ndarray]]) -> float:
    """The smallest, over a graph's outputs, of ``10 log10(sum x^2 / sum (x - y)^2)``
    between the float outputs ``x`` and the INT8 outputs ``y`` on ``feeds``; ``inf``
    when they are equal."""
    signal = noise = None
    for feed in feeds:
        a, b = float_session.run(None, feed), int8_session.run(None, feed)
        s = np.array([float(np.square(x, dtype=np.float64).sum()) for x in a])
        n = np.array([float(np.square(x - y, dtype=np.float64).sum()) for x, y in zip(
            a, b, strict=True)])
        signal, noise = (s, n) if signal is None else (signal + s, noise + n)
    with np.errstate(divide="ignore"):
        return float(np.min(10 * np.log10(signal / noise)))


def _session(path: Path):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def quantize_graph(src: Path, dst: Path, feeds: list[dict[str, np.ndarray]],
                   min_sqnr_db: float = TARGET_SQNR_DB,
                   max_float_groups: int = MAX_FLOAT_GROUPS,
                   reduce_range: bool = REDUCE_RANGE,
                   calibration_method: str = CALIBRATION_METHOD) -> dict:
    """One graph ``src`` → INT8 QDQ ``dst``, calibrated on ``feeds``, with the module
    groups that cost accuracy kept in float (module docstring) until its outputs keep
    ``min_sqnr_db`` or ``max_float_groups`` groups are back. ``reduce_range``: 7-bit
    weights (onnxruntime's advice for x86 CPUs without VNNI, whose ``U8S8`` kernels sum
    pairs of products in 16 bits and can saturate). ``calibration_method``: a key of
    :data:`CALIBRATION_METHODS`. Returns ``{"nodes":
    names left in float, "groups": the groups given back, "sqnr_db": the outputs' SQNR
    in the end, "tried": {group: SQNR with it in float} of the last search round,
    "calibration_method": the method used}``: a histogram method (percentile, entropy)
    that cannot range a tensor of nearly constant value falls back to minmax for the
    graph, with a warning."""
    import onnx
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
    if calibration_method not in CALIBRATION_METHODS:
        raise InputError(f"calibration method {calibration_method!r}: expected one of "
                         f"{', '.join(CALIBRATION_METHODS)}")
    method = getattr(CalibrationMethod, CALIBRATION_METHODS[calibration_method])
    stride = calibration_stride(len(feeds), CALIBRATION_STRIDE)
    with tempfile.TemporaryDirectory(prefix="smallobstacle-int8-") as tmp:
        pre = Path(tmp) / src.name
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        model = onnx.load(str(pre))
        for i, n in enumerate(model.graph.node):  # the optimiser's own nodes (HardSwish's
            if not n.name:                        # HardSigmoid and Mul) get names to group
                n.name = f"{n.op_type}_{i}"
        onnx.save(model, str(pre))
        nodes = [(n.name, n.op_type) for n in model.graph.node]
        group = node_groups([n for n, op in nodes if op not in FLOAT_OPS])
        reference, measured = _session(pre), feeds[:SQNR_FEEDS]

        def floated(groups: list[str]) -> list[str]:
            return [n for n, op in nodes if op in FLOAT_OPS or group[n] in groups]

        # The activations' ranges come from the float graph alone, whatever stays float:
        # calibrated once per graph where onnxruntime keeps them (its calibration cache,
        # 1.32 on), every trial of the search after the first reads them back.
        cache = ({"calibration_cache_path": str(Path(tmp) / "ranges.json")}
                 if "calibration_cache_path" in inspect.signature(quantize_static).parameters
                 else {})

        used = calibration_method

        def quantized(groups: list[str], path: Path) -> float:
            nonlocal method, used
            reader = type("Reader", (_Reader, CalibrationDataReader), {})(feeds, stride)
            try:
                quantize_static(str(pre), str(path), reader, quant_format=QuantFormat.QDQ,
                                per_channel=True, activation_type=QuantType.QUInt8,
                                weight_type=QuantType.QInt8, calibrate_method=method,
                                nodes_to_exclude=floated(groups), reduce_range=reduce_range,
                                extra_options={"CalibStridedMinMax": stride}, **cache)
            except ValueError as e:  # numpy's histogram of a (nearly) constant tensor
                if "bins" not in str(e) or used == "minmax":
                    raise
                # a histogram method cannot range such a tensor; MinMax, its extremes, can
                log.warning("%s: %s calibration failed on a tensor of nearly constant value "
                            "(%s); calibrating this graph with minmax", src.stem, used, e)
                used, method = "minmax", CalibrationMethod.MinMax
                for leftover in Path(tmp).glob("ranges.json*"):
                    leftover.unlink()
                return quantized(groups, path)
            return output_sqnr_db(reference, _session(path), measured)

        groups: list[str] = []
        sqnr, tried = quantized(groups, dst), {}
        candidates = sorted(set(group.values()))
        while sqnr < min_sqnr_db and len(groups) < max_float_groups:
            trial = Path(tmp) / "trial.onnx"
            tried = {g: quantized([*groups, g], trial) for g in candidates if g not in groups}
            best = max(tried, key=tried.get, default=None)
            if best is None or tried[best] <= sqnr:
                break  # no group helps
            groups.append(best)
            sqnr = quantized(groups, dst)
        return {"nodes": floated(groups), "calibration_method": used,
                "groups": groups, "sqnr_db": round(sqnr, 2),
                "tried": {g: round(v, 2) for g, v in tried.items()}}


def quantize_export(segmenter, feeds: dict[str, list[dict[str, np.ndarray]]],
                    out_dir: str | Path, min_sqnr_db: float = TARGET_SQNR_DB,
                    max_float_groups: int = MAX_FLOAT_GROUPS,
                    reduce_range: bool = REDUCE_RANGE,
                    float_graphs: Iterable[str] = DEFAULT_FLOAT_GRAPHS,
                    calibration_method: str = CALIBRATION_METHOD) -> dict:
    """INT8 graphs of ``segmenter``'s float onnxruntime export, calibrated on ``feeds``
    (:func:`record_feeds`), written to ``out_dir`` with their manifest (module docstring;
    ``min_sqnr_db``, ``max_float_groups``, ``reduce_range`` and ``calibration_method`` as in
    :func:`quantize_graph`); the graphs named in ``float_graphs`` are copied in float
    whole, as :data:`FLOAT_GRAPHS` are. Returns the manifest."""
    from smallobstacle.deployment.export import _sha256, check_export_dir

    backend = segmenter.backend
    float_manifest = backend.manifest
    whole = {*FLOAT_GRAPHS, *float_graphs}
    unknown = sorted(whole - set(float_manifest["graphs"]))
    if unknown:
        raise InputError(f"float graphs: no graph {', '.join(unknown)} (the graphs: "
                         f"{', '.join(float_manifest['graphs'])})")
    if float_manifest.get("precision", "fp32") != "fp32":
        raise InputError(f"{backend.dir}: already quantised; calibrate from the float graphs")
    out = check_export_dir(out_dir, finished_ok=False)  # an unfinished one of ours is fine
    out.mkdir(parents=True, exist_ok=True)
    manifest = {**json.loads(json.dumps(float_manifest)), "precision": "int8",
                "float_fingerprint": float_manifest["fingerprint"],
                "calibration_frames": len(feeds.get("stage1_encoder", [])),
                "float": {"graphs": [], "ops": list(FLOAT_OPS), "nodes": {}, "groups": {},
                          "sqnr_db": {}, "target_sqnr_db": min_sqnr_db,
                          "max_float_groups": max_float_groups},
                "reduce_range": reduce_range, "calibration_method": calibration_method,
                "calibration_methods": {}}
    for name, graph in float_manifest["graphs"].items():
        src, dst = backend.dir / graph["file"], out / graph["file"]
        if name in whole:
            shutil.copyfile(src, dst)
            manifest["float"]["graphs"].append(name)
        else:
            kept = quantize_graph(src, dst, feeds[name], min_sqnr_db, max_float_groups,
                                  reduce_range, calibration_method)
            manifest["float"]["nodes"][name] = kept["nodes"]
            manifest["float"]["groups"][name] = kept["groups"]
            manifest["float"]["sqnr_db"][name] = kept["sqnr_db"]
            manifest["calibration_methods"][name] = kept["calibration_method"]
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
