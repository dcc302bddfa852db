"""ONNX export of the two-stage network and the onnxruntime backend of the NetworkSegmenter.

Four graphs, fixed to the config's network input size ``(h, w)`` (batch 1), opset 17,
so that onnxruntime can carry the previous frame's features between frames exactly as
the torch backend does (:mod:`smallobstacle.segmenters.network`):

================== =================================== =====================================
graph              inputs                              outputs
================== =================================== =====================================
``stage1_encoder`` ``rgb (1,3,h,w)``, ``depth (1,1,h,w)`` ``f0`` … ``f4``: fused features,
                   (HHA: ``(1,3,h,w)``)                strides 2 … 32 (padded to 32)
``flow``           ``rgb_c``, ``rgb_p`` (1,3,h,w),       ``s0`` … ``s3``: propagated skips
                   ``p0`` … ``p3`` (previous f0 … f3)    (Eq. 1: FlowNet, scale function,
                                                       warp), ``photometric_error (1,)``
``stage1_decoder`` ``f4``, ``s0`` … ``s3`` (skips: the    ``logits (1,C1,h,w)``
                   propagated ones, or f0 … f3)
``stage2``         ``rgb``, ``depth``, ``roi (1,1,h,w)``   ``logits (1,3,h,w)`` of
                   float {0, 1}; with                  ``W2(I_c ⊗ Mask)`` (Eq. 4)
                   ``model.stage2.roi_crop`` all at
                   the cut-out's ``(h2, w2)``
================== =================================== =====================================

``export_onnx(net, size, out_dir)`` writes them with a ``manifest.json`` (size, opset,
input/output names, SHA-256 of each file, and the network's ``fingerprint``:
:func:`net_fingerprint`, a SHA-256 over the weights, the road classes and the size);
:class:`OrtBackend` loads a directory like that with ``CPUExecutionProvider`` and
``intra_op_num_threads`` threads. :meth:`OrtBackend.from_net` reuses an export directory
only when its fingerprint is the network's: graphs exported from other weights, other
road classes or another size are an :class:`InputError`, never run silently. The graphs are
exported with the TorchScript-based exporter (``dynamo=False``), which needs no
``onnxscript``.

The contract for ``model.depth_encoding: hha``: the ``depth`` inputs take the HHA image,
``(1, 3, h, w)`` float32, ImageNet-normalised like ``rgb``
(:func:`smallobstacle.models.preprocess.to_tensors` with a ground plane; the plane tracking and
the encoding run outside the graphs, in :class:`~smallobstacle.segmenters.network.
NetworkSegmenter`).

:func:`parity` compares the two backends and reports the magnitude of what it compared:
a freshly built :class:`~smallobstacle.models.flow.FlowNet` has zero flow and unit scale
(zero-initialised heads), which would leave ``grid_sample`` and the scale heads
untested, so an untrained network is given random heads first
(:func:`randomize_flow_heads`) and the report says how large the flow was.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import io
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from smallobstacle.frame import InputError
from smallobstacle.models.flow import resize_flow
from smallobstacle.models.rednet import pad_to_multiple
from smallobstacle.models.two_stage import N_SKIPS, TwoStageNet, propagate_by

OPSET = 17
GRAPHS = ("stage1_encoder", "flow", "stage1_decoder", "stage2")
PRECISIONS = ("fp32", "int8")  # float graphs, or smallobstacle.deployment.quantize's INT8 ones
FEATURES = [f"f{i}" for i in range(N_SKIPS + 1)]
PREVIOUS = [f"p{i}" for i in range(N_SKIPS)]
SKIPS = [f"s{i}" for i in range(N_SKIPS)]
# The marker ``smallobstacle export`` keeps in its --out folder while it writes there
# (:func:`writing`): a folder holding it is an export of ours left unfinished.
PARTIAL = ".partial"


def check_export_dir(out_dir: str | Path, finished_ok: bool = True) -> Path:
    """Check before any work that ``out_dir`` can take an export, writing nothing: an
    existing file (or a file on the way to it), a place that cannot be written or, unless
    ``finished_ok``, a finished export (``manifest.json`` without the :data:`PARTIAL`
    marker of an unfinished one) is an :class:`InputError`."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is an existing file; the export needs a folder")
    if not finished_ok and (out / "manifest.json").exists() and not (out / PARTIAL).exists():
        raise InputError(f"{out}: holds an export already; name a new or empty folder")
    existing = out
    while not existing.exists():  # the nearest folder that is there: it gets ours
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{out}: cannot write the export folder: Not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{out}: cannot write the export folder: Permission denied")
    return out


@contextlib.contextmanager
def writing(out_dir: str | Path):
    """Write an export into the folder ``out_dir`` (created) as one step: the
    :data:`PARTIAL` marker is there until the block ends without an error, so a rerun
    after a failure (or a kill) takes the folder as ours, unfinished, and writes over
    its files; nothing else in the folder is removed."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / PARTIAL).write_text("smallobstacle export is writing here; an export that "
                                   "stopped leaves this file, and a rerun writes over it\n")
    except OSError as e:
        raise InputError(f"{out}: cannot write the export folder: {e.strerror or e}") from None
    yield out
    (out / PARTIAL).unlink()


class _Encoder(nn.Module):
    def __init__(self, net: TwoStageNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, rgb: Tensor, depth: Tensor) -> tuple[Tensor, ...]:
        return tuple(self.net.encode1(rgb, depth))


class _Flow(nn.Module):
    def __init__(self, net: TwoStageNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, rgb_c: Tensor, rgb_p: Tensor, *prev: Tensor) -> tuple[Tensor, ...]:
        skips, err = self.net.propagate(rgb_c, rgb_p, list(prev))
        return (*skips, err)


class _Decoder(nn.Module):
    def __init__(self, net: TwoStageNet, size: tuple[int, int]) -> None:
        super().__init__()
        self.net, self.size = net, size

    def forward(self, f4: Tensor, *skips: Tensor) -> Tensor:
        return self.net.decode1([*skips, f4], list(skips), self.size)


class _Stage2(nn.Module):
    def __init__(self, net: TwoStageNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, rgb: Tensor, depth: Tensor, roi: Tensor) -> Tensor:
        return self.net.segment2(rgb, depth, roi)


def _export(module: nn.Module, args: tuple, path: Path, inputs: list[str],
            outputs: list[str]) -> None:
    # torch.onnx.export restores the wrapper's mode afterwards, recursively: a new wrapper
    # is in training mode and would leave the wrapped network in it.
    module.eval()
    kwargs = {}
    if "dynamo" in inspect.signature(torch.onnx.export).parameters:  # torch >= 2.5
        kwargs["dynamo"] = False
    import onnx

    buffer = io.BytesIO()  # the graph is written once, after its clean-up
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # tracer and deprecation chatter
        torch.onnx.export(module, args, buffer, input_names=inputs, output_names=outputs,
                          opset_version=OPSET, do_constant_folding=True, **kwargs)
    model = onnx.load_from_string(buffer.getvalue())
    if _drop_absent_pad_values(model):
        onnx.save(model, str(path))
    else:
        path.write_bytes(buffer.getvalue())


def _drop_absent_pad_values(model) -> bool:
    """Remove the empty third input (``constant_value``, absent: zeros) of every ``Pad``
    of the ``onnx.ModelProto`` ``model``, in place; whether there was one.

    torch writes ``Pad(x, pads, "")``; onnxruntime's Pad fusion requires every input it is
    given to be a constant, reads the empty name as not constant, and so keeps each
    "SAME" pad of EfficientNet-Lite (:class:`~smallobstacle.models.efficientnet.
    SameConv2d`) as a node of its own, with a layout conversion on either side, in place
    of folding it into the convolution's ``pads``. Without the empty input the graph
    means the same (an omitted trailing optional input) and computes the same numbers;
    the compact config's stage 2 graph runs about a fifth faster (docs/benchmarks.md).
    """
    changed = False
    for node in model.graph.node:
        while node.op_type == "Pad" and node.input and node.input[-1] == "":
            node.input.pop()
            changed = True
    return changed


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def net_fingerprint(net: TwoStageNet, size: tuple[int, int],
                    stage2_size: tuple[int, int] | None = None) -> str:
    """SHA-256 (hex) of what the exported graphs are made of: every state-dict entry in
    key order (its name, dtype, shape and bytes), ``net.road_class_ids`` and ``size``.

    Equal fingerprints mean the same weights, buffers and layer shapes for the same
    input size; hyper-parameters that own no tensor (activation choices, padding rules)
    are fixed by the code version, not covered.
    """
    digest = hashlib.sha256()
    for key, tensor in net.state_dict().items():
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    described = {"road_class_ids": [int(i) for i in net.road_class_ids],
                 "size": [int(size[0]), int(size[1])]}
    if stage2_size is not None and tuple(stage2_size) != tuple(size):
        described["stage2_size"] = [int(stage2_size[0]), int(stage2_size[1])]
    digest.update(json.dumps(described).encode())
    return digest.hexdigest()


def export_onnx(net: TwoStageNet, size: tuple[int, int], out_dir: str | Path,
                stage2_size: tuple[int, int] | None = None) -> dict:
    """Write the four graphs and ``manifest.json`` for inputs of ``size = (h, w)``.

    Returns the manifest: ``{"size", "opset", "road_class_ids", "fingerprint",
    "graphs": {name: {"file", "inputs", "outputs", "sha256"}}}`` (``fingerprint``:
    :func:`net_fingerprint`). The flow graph is absent when ``net.flow`` is None.
    ``out_dir`` is created; an existing file there, or a folder that cannot be written,
    is an :class:`InputError` before anything is exported.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is an existing file; the export needs a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise InputError(f"{out}: cannot write the export folder: {e.strerror or e}") from None
    net = net.cpu().eval()
    h, w = int(size[0]), int(size[1])
    h2, w2 = (h, w) if stage2_size is None else (int(stage2_size[0]), int(stage2_size[1]))
    rgb, depth = torch.zeros(1, 3, h, w), torch.zeros(1, net.stage1.depth_channels, h, w)
    with torch.no_grad():
        features = net.encode1(rgb, depth)
    specs = {
        "stage1_encoder": (_Encoder(net), (rgb, depth), ["rgb", "depth"], FEATURES),
        "flow": (_Flow(net), (rgb, rgb, *features[:N_SKIPS]), ["rgb_c", "rgb_p", *PREVIOUS],
                 [*SKIPS, "photometric_error"]),
        "stage1_decoder": (_Decoder(net, (h, w)), (features[N_SKIPS], *features[:N_SKIPS]),
                           [FEATURES[N_SKIPS], *SKIPS], ["logits"]),
        "stage2": (_Stage2(net), (torch.zeros(1, 3, h2, w2),
                                  torch.zeros(1, net.stage1.depth_channels, h2, w2),
                                  torch.ones(1, 1, h2, w2)), ["rgb", "depth", "roi"],
                   ["logits"]),
    }
    if net.flow is None:
        del specs["flow"]
    manifest = {"size": [h, w], "stage2_size": [h2, w2], "opset": OPSET,
                "road_class_ids": net.road_class_ids,
                "fingerprint": net_fingerprint(net, (h, w), (h2, w2)), "graphs": {}}
    for name, (module, args, inputs, outputs) in specs.items():
        path = out / f"{name}.onnx"
        _export(module, args, path, inputs, outputs)
        manifest["graphs"][name] = {"file": path.name, "inputs": inputs, "outputs": outputs,
                                    "sha256": _sha256(path)}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


class OrtBackend:
    """The NetworkSegmenter's four parts on onnxruntime (CPUExecutionProvider).

    Features are numpy arrays; ``encode``/``propagate``/``decode``/``segment2`` have the
    same meaning as :class:`smallobstacle.segmenters.network.TorchBackend`'s.
    """

    def __init__(self, onnx_dir: str | Path, threads: int = 2) -> None:
        import onnxruntime as ort

        self.dir = Path(onnx_dir)
        try:
            self.manifest = json.loads((self.dir / "manifest.json").read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"{self.dir}: not an export directory (manifest.json: {e})"
                             .splitlines()[0]) from None
        self.size = tuple(self.manifest["size"])
        self.stage2_size = tuple(self.manifest.get("stage2_size", self.size))
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        # Idle threads sleep instead of spinning: on two shared cores a spinning pool
        # starves the other stages (and the rest of the robot's software).
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.sessions = {
            name: ort.InferenceSession(str(self.dir / g["file"]), opts,
                                       providers=["CPUExecutionProvider"])
            for name, g in self.manifest["graphs"].items()}

    @classmethod
    def from_net(cls, net: TwoStageNet, size: tuple[int, int], threads: int = 2,
                 onnx_dir: str | Path | None = None,
                 stage2_size: tuple[int, int] | None = None,
                 precision: str = "fp32") -> OrtBackend:
        """Export ``net`` and load it: to a temporary directory when ``onnx_dir`` is None;
        into ``onnx_dir`` when it has no ``manifest.json`` yet; otherwise the graphs there,
        if they were exported from this very network (:func:`net_fingerprint`).

        An existing export of another input size, or from other weights or road classes
        (or one without a fingerprint, from an older version), is an :class:`InputError`:
        the directory is the user's, so it is not overwritten. ``precision="int8"`` loads
        the INT8 graphs :mod:`smallobstacle.deployment.quantize` wrote to ``onnx_dir`` (they cannot
        be made without calibration frames: a missing or float export is an error), under
        the same fingerprint rule: INT8 graphs of another model are refused.
        """
        if precision not in PRECISIONS:
            raise InputError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
        has_manifest = onnx_dir is not None and (Path(onnx_dir) / "manifest.json").is_file()
        if precision == "int8" and not has_manifest:
            raise InputError(f"{onnx_dir or 'no --onnx-dir'}: no INT8 graphs; write them with "
                             "smallobstacle export --precision int8 --calibration DATA --out DIR")
        if onnx_dir is None:
            tmp = tempfile.TemporaryDirectory(prefix="smallobstacle-onnx-")
            export_onnx(net, size, tmp.name, stage2_size)
            backend = cls(tmp.name, threads)
            backend._tmp = tmp  # keep the files for the backend's lifetime
            return backend
        if not has_manifest:
            export_onnx(net, size, onnx_dir, stage2_size)
        backend = cls(onnx_dir, threads)
        found = backend.manifest.get("precision", "fp32")
        if found != precision:
            raise InputError(f"{onnx_dir}: holds {found} graphs, {precision} asked "
                             f"(--precision {found} runs them)")
        if backend.size != tuple(size):
            raise InputError(f"{onnx_dir}: exported for {backend.size}, config wants {size}")
        if backend.manifest.get("fingerprint") != net_fingerprint(net, size, stage2_size):
            what = "INT8 graphs of another model" if precision == "int8" else (
                "exported from another network (weights or road classes differ)")
            raise InputError(f"{onnx_dir}: {what}; export again or choose another directory")
        return backend

    @property
    def has_flow(self) -> bool:
        return "flow" in self.sessions

    def _run(self, name: str, inputs: list[np.ndarray]) -> list[np.ndarray]:
        names = self.manifest["graphs"][name]["inputs"]
        return self.sessions[name].run(None, dict(zip(names, inputs, strict=True)))

    def inputs(self, rgb: Tensor, depth: Tensor) -> tuple[np.ndarray, np.ndarray]:
        return rgb.numpy(), depth.numpy()

    def encode(self, rgb: np.ndarray, depth: np.ndarray) -> list[np.ndarray]:
        return self._run("stage1_encoder", [rgb, depth])

    def propagate(self, rgb_c: np.ndarray, rgb_p: np.ndarray, prev: list[np.ndarray]
                  ) -> tuple[list[np.ndarray], float]:
        *skips, err = self._run("flow", [rgb_c, rgb_p, *prev[:N_SKIPS]])
        return skips, float(err[0])

    def propagate_motion(self, rgb_c: np.ndarray, rgb_p: np.ndarray, prev: list[np.ndarray],
                         flow: np.ndarray) -> tuple[list[np.ndarray], float]:
        """Eq. 1 by the camera's motion ``flow`` (computed outside the graphs, like HHA:
        :mod:`smallobstacle.geometry.motion_flow`), the warp in torch on the graphs'
        arrays; the flow graph does not run."""
        with torch.inference_mode():
            skips, err = propagate_by(torch.from_numpy(rgb_c), torch.from_numpy(rgb_p),
                                      [torch.from_numpy(p) for p in prev[:N_SKIPS]],
                                      torch.from_numpy(flow))
        return [s.numpy() for s in skips], float(err[0])

    def decode(self, features: list[np.ndarray], skips: list[np.ndarray] | None) -> np.ndarray:
        skips = features[:N_SKIPS] if skips is None else skips
        return self._run("stage1_decoder", [features[N_SKIPS], *skips])[0]

    def segment2(self, rgb: np.ndarray, depth: np.ndarray, roi: np.ndarray) -> np.ndarray:
        return self._run("stage2", [rgb, depth, roi[None, None].astype(np.float32)])[0]


def randomize_flow_heads(net: TwoStageNet, seed: int = 0) -> None:
    """Give ``net.flow`` random flow predictors and scale heads, in place (no-op without a
    flow network), so that an untrained network's flow is non-zero and its scale ``S``
    is not 1.

    A new :class:`~smallobstacle.models.flow.FlowNet` starts with zero predictors and
    heads, flow 0 and ``S = exp(0) = 1``: warping by it is the identity and a parity check
    on it never exercises ``grid_sample``'s interpolation or the scale heads. The weights
    drawn here (normal, std 0.01; biases uniform in ±0.25 px per level for the flow and
    normal, std 0.1, for ``log S``) give a few pixels of smoothly varying flow on the
    flow's 1/4 grid and ``S`` of about 0.8-1.25. For checks only: these are no trained
    weights.
    """
    if net.flow is None:
        return
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.flow.predict:
            m.weight.copy_(torch.randn(m.weight.shape, generator=g) * 0.01)
            m.bias.copy_((torch.rand(m.bias.shape, generator=g) * 2 - 1) * 0.25)
        for m in net.flow.scale_heads:
            m.weight.copy_(torch.randn(m.weight.shape, generator=g) * 0.01)
            m.bias.copy_(torch.randn(m.bias.shape, generator=g) * 0.1)


def parity(net: TwoStageNet, onnx_dir: str | Path, seed: int = 0) -> dict[str, dict]:
    """Torch against onnxruntime on one random pair of frames, and what was compared.

    Chains each backend on its own outputs (encoder → flow → decoder; stage 2 on a fixed
    ROI), so the numbers bound the whole loop. Returns ``{"max_abs_diff": {"stage1",
    "flow", "stage2"}, "compared_magnitude": {"flow", "skips", "stage1", "stage2"}}``:
    the max-abs differences of the stage-1 logits, the propagated skips and photometric
    error, and the stage-2 logits; and, from the torch side, the largest flow vector
    ``max |F|`` in pixels of the network input, the largest propagated feature
    ``|s|`` and the largest ``|logit|`` of each stage, so that a difference can be read
    against the size of what it compares (float32 rounding grows with it). A
    ``"flow"`` magnitude of 0 means the warp was the identity on this pair (an untrained
    flow network: see :func:`randomize_flow_heads`). Without a flow network, the
    ``"flow"`` and ``"skips"`` entries are absent.
    """
    ort_backend = OrtBackend(onnx_dir, threads=2)
    h, w = ort_backend.size
    g = torch.Generator().manual_seed(seed)
    rgb_p, rgb_c = torch.randn(1, 3, h, w, generator=g), torch.randn(1, 3, h, w, generator=g)
    c = net.stage1.depth_channels  # 1: depth, 3: HHA
    depth_p, depth_c = torch.rand(1, c, h, w, generator=g), torch.rand(1, c, h, w, generator=g)
    h2, w2 = ort_backend.stage2_size  # the ROI cut-out's size (model.stage2.roi_crop)
    rgb_2 = torch.nn.functional.interpolate(rgb_c, (h2, w2), mode="bilinear")
    depth_2 = torch.nn.functional.interpolate(depth_c, (h2, w2), mode="nearest")
    roi = np.zeros((h2, w2), np.uint8)
    roi[h2 // 3:, w2 // 8:w2 - w2 // 8] = 1
    net = net.cpu().eval()
    with torch.no_grad():
        prev, features = net.encode1(rgb_p, depth_p), net.encode1(rgb_c, depth_c)
        skips, err = (net.propagate(rgb_c, rgb_p, prev) if net.flow is not None
                      else (None, None))
        magnitude = {}
        if net.flow is not None:
            padded = pad_to_multiple(rgb_c)
            flow = net.flow(padded, pad_to_multiple(rgb_p))[0]
            flow = resize_flow(flow, padded.shape[-2:])  # in network-input pixels
            magnitude["flow"] = float(flow.norm(dim=1).max())
            magnitude["skips"] = max(float(s.abs().max()) for s in skips)
        logits1 = net.decode1(features, skips, (h, w)).numpy()
        logits2 = net.segment2(rgb_2, depth_2, torch.from_numpy(roi)[None, None]).numpy()
    o = ort_backend
    prev_o = o.encode(rgb_p.numpy(), depth_p.numpy())
    features_o = o.encode(rgb_c.numpy(), depth_c.numpy())
    diffs = {}
    skips_o = None
    if skips is not None:
        skips_o, err_o = o.propagate(rgb_c.numpy(), rgb_p.numpy(), prev_o)
        diffs["flow"] = max([float(np.abs(a.numpy() - b).max()) for a, b in
                             zip(skips, skips_o, strict=True)] + [abs(float(err[0]) - err_o)])
    diffs["stage1"] = float(np.abs(logits1 - o.decode(features_o, skips_o)).max())
    diffs["stage2"] = float(np.abs(logits2 - o.segment2(rgb_2.numpy(), depth_2.numpy(),
                                                        roi)).max())
    magnitude["stage1"] = float(np.abs(logits1).max())
    magnitude["stage2"] = float(np.abs(logits2).max())
    return {"max_abs_diff": diffs, "compared_magnitude": magnitude}
