"""Stateful two-stage inference: ``NetworkSegmenter.step(frame) -> SegResult`` (Sec. 3.1).

The NetworkSegmenter keeps the previous frame's stage-1 encoder features and network-input RGB
and, on the next frame, propagates the features by the estimated flow (Eq. 1) into the
stage-1 decoder's skips (:mod:`smallobstacle.models.two_stage`). It does not propagate

* on the first frame and after :meth:`NetworkSegmenter.reset`;
* when the frame size changes (a different stream);
* at a detected scene cut: the mean absolute difference, in 0–1 intensity, between the
  current frame and the previous frame warped by the estimated flow is above
  ``model.flow.scene_cut`` (the flow cannot explain the change);

and then uses the current frame's own features (plain RedNet); with
``model.flow.propagate: false`` it never propagates (the ablation's "without flow
propagation", ``--no-propagation``). Frames are resized to the
config's network resolution (``model.width × model.height``) by
:func:`smallobstacle.models.preprocess.to_tensors` and the class maps are resized back to the
frame's size with nearest-neighbour interpolation.

With ``model.depth_encoding: hha`` the depth branches take the HHA image instead of the
depth (:mod:`smallobstacle.geometry.hha`), computed here, outside the network and its
ONNX graphs: the segmenter tracks the ground plane over the stream
(:class:`~smallobstacle.geometry.plane.GroundPlaneTracker`, reset with the flow state),
falls back to the frame's mounting or ``model.hha_mounting`` where no confident plane is
found (:func:`~smallobstacle.geometry.hha.hha_ground`; ``SegResult.plane_source`` says
which), and hands the graphs a ``(1, 3, h, w)`` ImageNet-normalised tensor in place of
the ``(1, 1, h, w)`` depth. The cost is in ``timings_ms["encoding"]``.

With ``model.obstacle_min_height_m: h`` (``--obstacle-min-height-m``; beyond the paper)
stage 2's obstacle pixels whose depth reading lies within ``h`` of the ground plane (the
plane HHA uses, when it is tracked or the frame's mounting; never against the assumed
``model.hha_mounting``, which may lie centimetres off the real floor;
:func:`smallobstacle.geometry.plane.heights_at`) become road: a component the network
spreads over the flat ground round an obstacle shrinks to what stands up, and a stain it
takes for an obstacle goes. Pixels without a reading keep the network's class.

The ground plane is the stream's, fitted once per frame for every user
(:func:`smallobstacle.geometry.camera.ground_plane`: the plane
:meth:`~smallobstacle.geometry.camera.CameraGeometry.mount` attached); a frame without
one is fitted by the segmenter's own tracker.

With ``model.stages: 1`` (``--one-stage``, the ablation's one-stage row) stage 2 does not
run: stage 1's road classes are the road, the non-road pixels inside their Eq. 3 ROI the
obstacles (:func:`smallobstacle.roi.stage2_label`, the ground truth's own rule).

Two interchangeable backends run the same four parts (stage-1 encoder, flow + warp,
stage-1 decoder, stage 2): :class:`TorchBackend` and
:class:`smallobstacle.deployment.export.OrtBackend` (onnxruntime on the exported graphs). The ROI
(Eq. 3) runs on the CPU with OpenCV between them.

Weights are one ``safetensors`` file holding the :class:`TwoStageNet` state dict, keys
prefixed ``stage1.``, ``stage2.`` and ``flow.``. A *model* is such a file that also
carries its config (YAML, in the safetensors metadata under ``config``) and has its
SHA-256 in a ``.sha256`` file beside it: :func:`save_model` writes one (fp16 storage by
default), :func:`load_model` checks the hash and the architecture before loading, and
:meth:`NetworkSegmenter.from_model` runs one (``None``: the shipped default,
:data:`DEFAULT_MODEL`).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from smallobstacle.frame import Frame, InputError
from smallobstacle.geometry.camera import ground_plane
from smallobstacle.geometry.camera_pose import frame_pose, pose_jumps, rigid
from smallobstacle.geometry.hha import choose_ground, hha
from smallobstacle.geometry.motion_flow import motion_flow
from smallobstacle.geometry.plane import GroundPlaneTracker, heights_at
from smallobstacle.labels import OBSTACLE, ROAD, ROAD_SCENE_CLASSES, road_class_ids
from smallobstacle.models.config import ModelConfig, model_config
from smallobstacle.models.crop import crop_box, crop_intrinsics, cut, paste
from smallobstacle.models.flow import FlowConfig, FlowNet, flow_config
from smallobstacle.models.preprocess import depth_tensor, image_tensor, to_tensors
from smallobstacle.models.two_stage import (
    TwoStageNet,
    binary_road,
    class_map,
    propagate_by,
    roi_mask,
    stage2_classes,
)
from smallobstacle.roi import stage2_label
from smallobstacle.segmenters.base import SegResult

log = logging.getLogger(__name__)

MODEL_FORMAT = "smallobstacle-model-v1"
# The shipped default model: the compact config trained by ``smallobstacle train``
# (README, "The default model", gives the commands).
DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "weights" / "compact.safetensors"
PRECISIONS = ("fp32", "fp16", "int8")  # fp16: torch autocast; int8: onnxruntime's graphs
GIVEN_PLANES = ("tracked", "mounting")  # the planes the 2 cm rule runs against (not "default")


def build_two_stage(mc: ModelConfig, fc: FlowConfig | None = None) -> TwoStageNet:
    """A fresh (randomly initialised) :class:`TwoStageNet` for a model config, in eval mode."""
    fc = flow_config(mc.flow) if fc is None else fc
    stage1, stage2 = mc.build_stage(1), mc.build_stage(2)
    flow = (FlowNet(stage1.channels[:4], width=fc.width, input_scale=fc.input_scale)
            if fc.enabled else None)
    roads = road_class_ids(mc.scene_classes, ROAD_SCENE_CLASSES[mc.scene])
    return TwoStageNet(stage1, stage2, flow, roads).eval()


def load_weights(net: TwoStageNet, path: str | Path) -> None:
    """Load a safetensors state dict (keys ``stage1.``/``stage2.``/``flow.``) into ``net``."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such weights file")
    try:
        state = load_file(str(path))
    except Exception as e:  # a corrupt or foreign file is the user's error
        raise InputError(f"{path}: cannot read safetensors weights: {e}".splitlines()[0]) from None
    own = net.state_dict()
    stem = f"stage1.encoder_depth.{net.stage1.encoder_depth.first_conv}"
    if stem in state and stem in own and state[stem].shape[1] != own[stem].shape[1]:
        encoding = {1: "depth", 3: "hha"}
        raise InputError(
            f"{path}: a model trained on {encoding.get(state[stem].shape[1], '?')} input, but "
            f"the config's model.depth_encoding is {encoding.get(own[stem].shape[1], '?')} "
            "(use the config it was trained with)")
    shapes = [k for k, v in state.items() if k in own and own[k].shape != v.shape]
    if shapes:
        raise InputError(f"{path}: weights do not fit this config ({len(shapes)} tensors of "
                         f"another shape, e.g. {shapes[0]!r} {tuple(state[shapes[0]].shape)} "
                         f"vs {tuple(own[shapes[0]].shape)})")
    missing, unexpected = net.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise InputError(f"{path}: weights do not fit this config ({len(missing)} missing, "
                         f"{len(unexpected)} unexpected keys, e.g. "
                         f"{(missing or unexpected)[0]!r})")


def save_weights(net: TwoStageNet, path: str | Path) -> None:
    """Write ``net``'s state dict as safetensors (the format :func:`load_weights` reads)."""
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(path))


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_model(net: TwoStageNet, config: dict, path: str | Path, half: bool = True) -> str:
    """Write a model file: ``net``'s state dict (floating tensors as fp16 when ``half``),
    ``config`` as YAML in the metadata, and ``PATH.sha256`` beside it; returns the hash.
    The file is written under a temporary name and renamed, so it is never half-written."""
    import yaml
    from safetensors.torch import save_file

    path = Path(path)
    state = {k: (v.half() if half and v.is_floating_point() else v).contiguous()
             for k, v in net.state_dict().items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(state, str(tmp), metadata={"format": MODEL_FORMAT,
                                         "config": yaml.safe_dump(config, sort_keys=False)})
    tmp.chmod(0o644)  # a model is data to share, whatever the temporary file's mode was
    tmp.replace(path)
    sha = file_sha256(path)
    path.with_name(path.name + ".sha256").write_text(f"{sha}  {path.name}\n")
    return sha


def load_model(path: str | Path | None = None) -> tuple[dict, TwoStageNet, str]:
    """``(config, net in eval mode, sha256)`` of a model file (None: :data:`DEFAULT_MODEL`).

    Raises:
        InputError: the file is missing or not safetensors, has no config, its SHA-256
            differs from ``PATH.sha256`` (when that file exists; always for the shipped
            default), or its tensors do not fit the architecture its config names.
    """
    import yaml
    from safetensors import safe_open

    path = DEFAULT_MODEL if path is None else Path(path)
    if not path.is_file():
        hint = (" (the shipped default model is missing from this installation)"
                if path == DEFAULT_MODEL else "")
        raise InputError(f"{path}: no such model file{hint}")
    sha = file_sha256(path)
    sha_file = path.with_name(path.name + ".sha256")
    if sha_file.is_file():
        expected = sha_file.read_text().split()[0] if sha_file.read_text().split() else ""
        if expected != sha:
            raise InputError(f"{path}: SHA-256 {sha[:12]}… differs from {sha_file.name} "
                             f"({expected[:12]}…): the file is corrupt or was replaced")
    elif path == DEFAULT_MODEL:
        raise InputError(f"{sha_file}: missing; the shipped model cannot be checked")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
    except Exception as e:  # not safetensors at all
        raise InputError(f"{path}: not a safetensors model: {e}".splitlines()[0]) from None
    if meta.get("format") != MODEL_FORMAT or "config" not in meta:
        raise InputError(f"{path}: a weights file without a config (not a {MODEL_FORMAT} "
                         "model); pass it with --weights and its --config instead")
    try:
        config = yaml.safe_load(meta["config"])
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        raise InputError(f"{path}: its embedded config is not valid YAML"
                         + (f" (line {where.line + 1})" if where else "")) from None
    if not isinstance(config, dict):
        raise InputError(f"{path}: its embedded config is not a mapping of sections "
                         f"(got {type(config).__name__})")
    net = build_two_stage(model_config(config))
    load_weights(net, path)
    return config, net.float().eval(), sha


class TorchBackend:
    """The four parts on PyTorch for inputs of ``size = (h, w)``; features stay tensors,
    logits come back as ``(1, C, h, w)`` float32 numpy. ``precision="fp16"`` runs each
    part under ``torch.autocast`` in float16 on the device (the weights stay float32;
    autocast keeps the ops it deems unsafe in float16, such as the softmax, in float32)."""

    def __init__(self, net: TwoStageNet, size: tuple[int, int], device: str = "cpu",
                 precision: str = "fp32") -> None:
        self.net, self.size, self.device = net.to(device).eval(), size, torch.device(device)
        self.precision = precision

    def _cast(self):
        """The context each part runs in: float16 autocast for ``"fp16"``, else none."""
        if self.precision == "fp16":
            return torch.autocast(device_type=self.device.type, dtype=torch.float16)
        return contextlib.nullcontext()

    @property
    def has_flow(self) -> bool:
        return self.net.flow is not None

    def inputs(self, rgb: Tensor, depth: Tensor) -> tuple[Tensor, Tensor]:
        return rgb.to(self.device), depth.to(self.device)

    @torch.inference_mode()
    def encode(self, rgb: Tensor, depth: Tensor) -> list[Tensor]:
        with self._cast():
            features = self.net.encode1(rgb, depth)
        if self.device.type == "cuda":  # so the Segmenter's part timings are true
            torch.cuda.synchronize(self.device)
        return features

    @torch.inference_mode()
    def propagate(self, rgb_c: Tensor, rgb_p: Tensor, prev: list[Tensor]
                  ) -> tuple[list[Tensor], float]:
        with self._cast():
            skips, err = self.net.propagate(rgb_c, rgb_p, prev)
        return skips, float(err[0])

    @torch.inference_mode()
    def propagate_motion(self, rgb_c: Tensor, rgb_p: Tensor, prev: list[Tensor],
                         flow: np.ndarray) -> tuple[list[Tensor], float]:
        with self._cast():
            skips, err = propagate_by(rgb_c, rgb_p, prev, torch.from_numpy(flow).to(self.device))
        return skips, float(err[0])

    @torch.inference_mode()
    def decode(self, features: list[Tensor], skips: list[Tensor] | None) -> np.ndarray:
        with self._cast():
            logits = self.net.decode1(features, skips, self.size)
        return logits.float().cpu().numpy()

    @torch.inference_mode()
    def segment2(self, rgb: Tensor, depth: Tensor, roi: np.ndarray) -> np.ndarray:
        roi_t = torch.from_numpy(roi).to(self.device)[None, None]
        with self._cast():
            logits = self.net.segment2(rgb, depth, roi_t)
        return logits.float().cpu().numpy()


class NetworkSegmenter:
    """Stateful two-stage segmentation of a stream of frames.

    Args:
        config: a loaded config (:func:`smallobstacle.config.load_config`).
        weights: a ``.safetensors`` file of the two-stage network, or None for a random
            initialisation (there is no trained model yet; a one-line notice says so).
        backend: ``"torch"`` or ``"onnxruntime"``.
        device: torch device for the torch backend.
        threads: onnxruntime intra-op threads.
        onnx_dir: onnxruntime graphs written by ``smallobstacle export`` for this config
            and these weights (exported there first if the directory has no
            ``manifest.json``; an export from another network is an :class:`InputError`,
            see :meth:`smallobstacle.deployment.export.OrtBackend.from_net`); None exports to a
            temporary directory.
        precision: ``"fp32"``, ``"fp16"`` (torch only: float16 autocast on ``device``,
            meant for a GPU; :class:`TorchBackend`) or ``"int8"``: the INT8 graphs of
            ``smallobstacle export --precision int8`` in ``onnx_dir`` (onnxruntime only;
            no INT8 graphs ship with the package: docs/benchmarks.md says why).
    """

    def __init__(self, config: dict, weights: str | Path | None = None, backend: str = "torch",
                 device: str = "cpu", threads: int = 2, onnx_dir: str | Path | None = None,
                 net: TwoStageNet | None = None, model_sha256: str | None = None,
                 precision: str = "fp32") -> None:
        if backend not in ("torch", "onnxruntime"):
            raise InputError(f"backend {backend!r}: expected torch or onnxruntime")
        if precision not in PRECISIONS:
            raise InputError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
        if precision == "int8" and backend != "onnxruntime":
            raise InputError("--precision int8 runs on onnxruntime's INT8 kernels: add "
                             "--backend onnxruntime")
        if precision == "fp16" and backend != "torch":
            raise InputError("--precision fp16 runs under torch's float16 autocast: use "
                             "--backend torch (a GPU: --device cuda)")
        self.config = config
        self.model_config = model_config(config)
        self.flow_config = flow_config(self.model_config.flow)
        self.size = self.model_config.size  # (h, w) of the network input
        self.scene_classes = self.model_config.scene_classes
        self.model_sha256 = model_sha256
        if net is not None:
            self.net = net
        else:
            self.net = build_two_stage(self.model_config, self.flow_config)
            if weights is not None:
                load_weights(self.net, weights)
                self.model_sha256 = file_sha256(weights)
            else:
                log.warning("no weights given: the two-stage network is randomly initialised")
        if backend == "torch":
            self.backend = TorchBackend(self.net, self.size, device, precision)
        else:
            from smallobstacle.deployment.export import OrtBackend
            self.backend = OrtBackend.from_net(self.net, self.size, threads=threads,
                                               onnx_dir=onnx_dir,
                                               stage2_size=self.model_config.stage2_size,
                                               precision=precision)
        self.backend_name = backend
        self.precision = precision
        # which flow propagated (Eq. 1), and why the motion's was not taken
        self.flow_sources = {"network": 0, "motion": 0}
        self.motion_fallbacks = {"no_pose": 0, "bad_pose": 0, "jump": 0, "intrinsics": 0}
        self.tracker = (GroundPlaneTracker() if self.model_config.depth_encoding == "hha"
                        or self.model_config.obstacle_min_height_m is not None else None)
        self.reset()

    @classmethod
    def from_model(cls, path: str | Path | None = None, backend: str = "torch",
                   device: str = "cpu", threads: int = 2,
                   onnx_dir: str | Path | None = None,
                   precision: str = "fp32") -> NetworkSegmenter:
        """The segmenter of a model file (:func:`load_model`; None = the shipped default)."""
        config, net, sha = load_model(path)
        return cls(config, backend=backend, device=device, threads=threads, onnx_dir=onnx_dir,
                   net=net, model_sha256=sha, precision=precision)

    def reset(self) -> None:
        """Forget the previous frame: the next step does not propagate."""
        self._prev_rgb = None
        self._prev_features = None
        self._prev_frame_size: tuple[int, int] | None = None
        self._prev_motion: tuple | None = None   # (pose, intrinsics, stamp) of the last frame
        if self.tracker is not None:
            self.tracker.reset()

    def step(self, frame: Frame) -> SegResult:
        """Segment one frame; the maps come back at ``frame``'s size."""
        if not isinstance(frame, Frame):
            raise InputError(f"NetworkSegmenter.step: expected a Frame, got {type(frame).__name__}")
        t0 = time.perf_counter()
        b = self.backend
        plane, plane_source = None, None
        if self.tracker is not None:  # HHA, outside the graphs (geometry.hha.hha_ground)
            plane, plane_source = choose_ground(
                ground_plane(frame, self.tracker),
                (frame.camera_height_m, frame.camera_pitch_deg), self.model_config.hha_mounting)
        hha_plane = plane if self.model_config.depth_encoding == "hha" else None
        rgb, depth = b.inputs(*to_tensors(frame, self.size, self.model_config.max_depth,
                                          hha_plane))
        frame_size = (frame.height, frame.width)

        t1 = time.perf_counter()
        features = b.encode(rgb, depth)
        t2 = time.perf_counter()
        skips, propagated, t3, flow_source = None, False, t2, None
        motion = self._motion(frame)
        if (b.has_flow and self.flow_config.propagate and self._prev_features is not None
                and self._prev_frame_size == frame_size):
            source = self._flow_source(motion)
            if source == "motion":
                flow = motion_flow(frame.depth, frame.intrinsics, motion[0],
                                   self._prev_motion[0], self.size, plane,
                                   self._prev_motion[1])
                propagated_skips, err = b.propagate_motion(rgb, self._prev_rgb,
                                                           self._prev_features, flow)
            else:
                propagated_skips, err = b.propagate(rgb, self._prev_rgb, self._prev_features)
            self.flow_sources[source] += 1
            if err <= self.flow_config.scene_cut:  # else a scene cut: the frame's own skips
                skips, propagated, flow_source = propagated_skips, True, source
            t3 = time.perf_counter()
        self._prev_motion = motion
        logits1 = b.decode(features, skips)
        t4 = time.perf_counter()
        scene = class_map(logits1[0])
        roi = roi_mask(scene, self.net.road_class_ids)
        t5 = time.perf_counter()
        if self.model_config.stages == 1:  # stage 1's road alone, enclosed non-road = obstacle
            stage2 = stage2_label(np.isin(_resize_nearest(scene, frame_size),
                                          self.net.road_class_ids))
        elif self.model_config.stage2.roi_crop is None:  # the paper's: the whole frame
            logits2 = b.segment2(rgb, depth, roi)
            stage2 = _resize_nearest(stage2_classes(logits2[0], roi), frame_size)
        else:
            stage2 = self._segment2_crop(frame, _resize_nearest(roi, frame_size), hha_plane)
        if (self.model_config.obstacle_min_height_m is not None
                and plane_source in GIVEN_PLANES):
            stage2 = flat_obstacles_to_road(stage2, frame.depth, frame.intrinsics, plane,
                                            self.model_config.obstacle_min_height_m)
        t6 = time.perf_counter()

        self._prev_rgb, self._prev_features, self._prev_frame_size = rgb, features, frame_size
        maps = [*(_resize_nearest(m, frame_size) for m in (scene, roi)), stage2]
        road = binary_road(maps[2])
        t7 = time.perf_counter()
        ms = 1000.0
        timings = {"encoding": ms * (t1 - t0), "stage1": ms * ((t2 - t1) + (t4 - t3)),
                   "flow": ms * (t3 - t2), "roi": ms * (t5 - t4), "stage2": ms * (t6 - t5),
                   "total": ms * (t7 - t0)}
        return SegResult(*maps, road, timings, propagated, plane_source, flow_source)

    def _motion(self, frame: Frame) -> tuple | None:
        """``(pose, intrinsics, stamp)`` of ``frame`` for the motion flow (None: no pose,
        or one that is not a finite rigid transform, counted and said once)."""
        if self.flow_config.source == "network":
            return None
        pose = frame_pose(frame)
        if pose is None:
            return None
        if not rigid(pose):
            self.motion_fallbacks["bad_pose"] += 1
            if self.motion_fallbacks["bad_pose"] == 1:
                log.warning("motion flow: a frame's pose is not a rigid transform; such "
                            "frames take the flow network's flow (counted)")
            return None
        return pose, frame.intrinsics, float(frame.timestamp)

    def _flow_source(self, motion: tuple | None) -> str:
        """``"motion"`` where this frame and the last carry poses of one camera without a
        jump between them, else ``"network"`` (counted in ``motion_fallbacks``)."""
        if self.flow_config.source == "network":
            return "network"
        prev = self._prev_motion
        why = None
        if motion is None or prev is None:
            why = "no_pose"
        elif motion[1] != prev[1]:
            why = "intrinsics"
        elif pose_jumps(prev[0], motion[0], motion[2] - prev[2]):
            why = "jump"
        if why is None:
            return "motion"
        self.motion_fallbacks[why] += 1
        if why == "no_pose" and self.flow_config.source == "motion" and \
                self.motion_fallbacks[why] == 1:
            log.warning("model.flow.source: motion, but the stream's frames carry no camera "
                        "pose (odometry, TF or a dataset's poses): the flow network's flow "
                        "is used")
        elif why in ("jump", "intrinsics") and self.motion_fallbacks[why] == 1:
            log.warning("motion flow: %s between two frames; the flow network's flow is "
                        "used there (counted)", {"jump": "the pose jumps",
                                                 "intrinsics": "the intrinsics change"}[why])
        return "network"


    def _segment2_crop(self, frame: Frame, roi: np.ndarray, plane) -> np.ndarray:
        """Stage 2 on the ROI's box cut from the full-resolution frame
        (:mod:`smallobstacle.models.crop`); ``roi`` ``(H, W)`` at the frame's size. Returns the
        ``(H, W)`` stage-2 classes, *others* outside the box and the ROI."""
        size = self.model_config.stage2.roi_crop
        box = crop_box(roi, size)
        if box is None:
            return paste(np.zeros(size, np.uint8), None, roi.shape)
        rgb = image_tensor(cut(frame.rgb, box, size, cv2.INTER_LINEAR))
        depth = cut(np.nan_to_num(frame.depth), box, size)
        if plane is None:
            depth_t = depth_tensor(depth, self.model_config.max_depth)
        else:
            depth_t = image_tensor(hha(depth, crop_intrinsics(frame.intrinsics, box, size),
                                       plane))
        roi_c = cut(roi, box, size)
        logits2 = self.backend.segment2(*self.backend.inputs(rgb, depth_t), roi_c)
        return paste(stage2_classes(logits2[0], roi_c), box, roi.shape)


def flat_obstacles_to_road(stage2: np.ndarray, depth: np.ndarray, intrinsics, plane,
                           min_height_m: float) -> np.ndarray:
    """``stage2`` ``(H, W)`` uint8 with its obstacle pixels whose ``depth`` reading (metres;
    0 or NaN: none) lies less than ``min_height_m`` from the ground ``plane`` made road (a
    drop deeper than that stays an obstacle); a new array. Heights are computed at the
    obstacle pixels only (:func:`~smallobstacle.geometry.plane.heights_at`)."""
    rows, cols = np.nonzero(stage2 == OBSTACLE)
    out = stage2.copy()
    if len(rows):
        flat = np.abs(heights_at(depth, intrinsics, plane, rows, cols)) < min_height_m
        out[rows[flat], cols[flat]] = ROAD  # NaN compares False: no reading, no change
    return out


def _resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if image.shape[:2] == size:
        return image
    return cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
