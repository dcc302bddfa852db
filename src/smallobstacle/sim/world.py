"""The steppable simulated world: one pybullet scene, a camera pose in, an RGB-D frame and
its ground truth out.

``World(scenario, seed, split)`` builds one random scene (:mod:`smallobstacle.sim.scenes`)
in its own pybullet DIRECT client, so several worlds (and worker processes) coexist.
``render(pose)`` draws RGB, depth and the segmentation buffer in one ``getCameraImage``
call with ``ER_TINY_RENDERER`` (CPU) and derives the ground truth:

* ``scene``: stage-1 class ids (``labels.SCENE_CLASSES[scenario]``), 255 = ignore;
* ``label``: stage 2 (Eqs. 3-4): road = walkable surface; the ROI is the filled outer
  contour of the road pixels (the image's bottom row counts as road: the robot stands on
  it); "objects within road contours are all mapped to obstacle class" (Sec. 3.1), the
  rest is others;
* ``instance``: obstacle instance ids (uint16, 0 = none), stable across frames;
* ``depth``: the sensor model's reading (:mod:`smallobstacle.sim.sensor`), and the exact
  ``depth_true``.

``render_blurred`` renders physical motion blur (mean of sub-frame renders along the
camera motion during the exposure); ``walk`` yields a walking sequence with GT flow.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from smallobstacle import labels
from smallobstacle.frame import CameraIntrinsics, Frame, InputError
from smallobstacle.roi import road_roi, stage2_label  # noqa: F401 (both re-exported by sim)
from smallobstacle.sim.camera import (
    CameraModel,
    exposure_poses,
    interpolate_pose,
    world_camera,
)
from smallobstacle.sim.flow import flow_from_depth
from smallobstacle.sim.scenes import SCENARIOS, SPLITS, Part, Scene, build_scene
from smallobstacle.sim.sensor import DepthSensor


@dataclass
class SimObservation:
    """One rendered frame with its ground truth. Shapes ``(H, W)`` unless said.

    ``rgb`` (H, W, 3) uint8; ``depth`` float32 metres from the sensor model, 0 = no reading;
    ``depth_true`` float32 exact z-depth, 0 = no surface (sky); ``scene`` uint8 stage-1
    ids, 255 ignore; ``label`` uint8 0 road / 1 obstacle / 2 others / 255 ignore;
    ``instance`` uint16 obstacle ids, 0 none; ``pose`` (4, 4) camera in world; ``flow``
    (H, W, 2) float32 [dx, dy] to the previous frame and ``flow_valid`` bool, when known.
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_true: np.ndarray
    scene: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    pose: np.ndarray
    intrinsics: CameraIntrinsics
    camera_height_m: float
    camera_pitch_deg: float
    flow: np.ndarray | None = None
    flow_valid: np.ndarray | None = None

    @property
    def road(self) -> np.ndarray:
        """Binary road image, uint8 1 = road (the paper's binarised stage 2)."""
        return (self.label == labels.ROAD).astype(np.uint8)

    def to_frame(self, timestamp: float = 0.0, name: str = "") -> Frame:
        """The sensor's view of this observation as a :class:`Frame` (no ground truth)."""
        return Frame(self.rgb, self.depth, self.intrinsics, timestamp=timestamp,
                     pose=self.pose, camera_height_m=self.camera_height_m,
                     camera_pitch_deg=self.camera_pitch_deg, name=name)


class World:
    """One simulated scene in its own pybullet client.

    Args:
        scenario: ``"indoor"`` or ``"outdoor"``.
        seed: scene seed; the same (scenario, seed, split) builds the same scene.
        split: ``"train"``, ``"test"`` (test uses meshes and floor textures train never
            uses, see :mod:`smallobstacle.sim.scenes`) or ``"shift"`` (a world that is
            neither: its own textures, meshes and light, a low camera and a D400).
        camera: the camera model (default :func:`~smallobstacle.sim.camera.world_camera`
            of ``split``: 640x480, 1.2 m, pitched 15 deg down; shift 0.5 m, 8 deg).
        sensor: depth sensor model (default :meth:`DepthSensor.for_world`: structured
            light indoors, stereo outdoors; a D415 in the shift world).
        length_m: walkable length of the scene along +x.
        shadows: let the renderer cast shadows (about doubles the render time; flat
            dark distractors stand in for shadows in train and test); None: the scene's
            choice (``Scene.shadows``: on in the shift world's outdoor scenes only).
        scene: a prebuilt :class:`~smallobstacle.sim.scenes.Scene` of ``scenario`` to
            render instead of the random one ``(scenario, seed, split)`` builds (tests and
            tools: a bare wall, a single obstacle); ``seed`` still drives the noise.
    """

    def __init__(self, scenario: str, seed: int, split: str = "train",
                 camera: CameraModel | None = None, sensor: DepthSensor | None = None,
                 length_m: float = 30.0, shadows: bool | None = None,
                 scene: Scene | None = None) -> None:
        import pybullet as p

        if scenario not in SCENARIOS:
            raise InputError(f"unknown scenario {scenario!r} (expected one of "
                             f"{', '.join(SCENARIOS)})")
        if split not in SPLITS:
            raise InputError(f"unknown split {split!r} (expected one of {', '.join(SPLITS)})")
        self.scenario, self.seed, self.split = scenario, int(seed), split
        self.camera = camera or world_camera(split, far=60.0 if scenario == "indoor" else 120.0)
        self.sensor = sensor or DepthSensor.for_world(scenario, split,
                                                      self.camera.intrinsics.fx)
        base = [self.seed, SPLITS.index(split), SCENARIOS.index(scenario)]
        if scene is not None and scene.scenario != scenario:
            raise InputError(f"scene: built for {scene.scenario!r}, not {scenario!r}")
        self.scene: Scene = scene if scene is not None else build_scene(
            scenario, np.random.default_rng(base), split, length_m)
        self.shadows = self.scene.shadows if shadows is None else bool(shadows)
        self._noise_rng = np.random.default_rng(base + [1])
        self._p = p
        self._client = p.connect(p.DIRECT)
        self._tmp = tempfile.mkdtemp(prefix="smallobstacle-sim-")
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        self._proj = self.camera.projection_matrix()

    # --- building ----------------------------------------------------------------------
    def _build(self) -> None:
        p, cid = self._p, self._client
        tex_ids = {}
        for key, img in self.scene.textures.items():
            path = f"{self._tmp}/{key}.png"
            cv2.imwrite(path, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            tex_ids[key] = p.loadTexture(path, physicsClientId=cid)
        classes = labels.SCENE_CLASSES[self.scenario]
        n = len(self.scene.parts)
        self._cls_lut = np.full(n + 1, labels.IGNORE, np.uint8)  # index: body uid + 1
        self._walk_lut = np.zeros(n + 1, bool)
        self._inst_lut = np.zeros(n + 1, np.uint16)
        if self.scenario == "outdoor":
            self._cls_lut[0] = classes.index("sky")
        self.bodies: list[Part] = []
        for part in self.scene.parts:
            uid = self._create(part, tex_ids)
            if uid + 1 >= len(self._cls_lut):
                raise RuntimeError("pybullet body ids are not consecutive")
            self._cls_lut[uid + 1] = classes.index(part.scene_class)
            self._walk_lut[uid + 1] = part.walkable
            self._inst_lut[uid + 1] = part.group if part.group >= 0 else 30000 + uid
            self.bodies.append(part)

    def _create(self, part: Part, tex_ids: dict) -> int:
        p, cid = self._p, self._client
        kw = dict(physicsClientId=cid)
        rgba = list(part.rgba)
        if part.shape == "box" and part.texture is None:
            vs = p.createVisualShape(p.GEOM_BOX, halfExtents=[s / 2 for s in part.size],
                                     rgbaColor=rgba, **kw)
        elif part.shape == "box":
            v, i, uv, nrm = box_mesh(part.size, part.period_m)
            vs = p.createVisualShape(p.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=nrm,
                                     rgbaColor=rgba, **kw)
        elif part.shape == "flat":
            v, i, uv, nrm = flat_mesh(part.polygon, part.period_m, part.position[:2])
            vs = p.createVisualShape(p.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=nrm,
                                     rgbaColor=rgba, **kw)
        elif part.shape == "cylinder":
            vs = p.createVisualShape(p.GEOM_CYLINDER, radius=part.size[0], length=part.size[1],
                                     rgbaColor=rgba, **kw)
        elif part.shape == "sphere":
            vs = p.createVisualShape(p.GEOM_SPHERE, radius=part.size[0], rgbaColor=rgba, **kw)
        elif part.shape == "mesh":
            vs = p.createVisualShape(p.GEOM_MESH, fileName=part.mesh_file,
                                     meshScale=[part.size[0]] * 3, rgbaColor=rgba, **kw)
        else:
            raise ValueError(f"unknown part shape {part.shape!r}")
        uid = p.createMultiBody(0, -1, vs, list(part.position), list(part.orientation), **kw)
        if part.texture is not None:
            p.changeVisualShape(uid, -1, textureUniqueId=tex_ids[part.texture],
                                rgbaColor=rgba, **kw)
        elif part.shape == "mesh":
            p.changeVisualShape(uid, -1, rgbaColor=rgba, **kw)
        return uid

    # --- rendering ---------------------------------------------------------------------
    def _raw(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One ``getCameraImage``: rgb (H, W, 3) uint8, depth_true float32 m, seg int32."""
        p, cam = self._p, self.camera
        w, h = cam.width, cam.height
        sc = self.scene
        light = {} if sc.light_colour is None else {"lightColor": list(sc.light_colour)}
        _, _, rgba, zbuf, seg = p.getCameraImage(
            w, h, cam.view_matrix(pose), self._proj, renderer=p.ER_TINY_RENDERER,
            shadow=int(self.shadows), lightDirection=list(sc.light_direction),
            lightAmbientCoeff=sc.ambient, lightDiffuseCoeff=sc.diffuse,
            lightSpecularCoeff=sc.specular, physicsClientId=self._client, **light)
        rgb = np.asarray(rgba, np.uint8).reshape(h, w, 4)[..., :3]
        seg = np.asarray(seg, np.int32).reshape(h, w)
        depth = cam.linear_depth(np.asarray(zbuf, np.float32).reshape(h, w))
        depth[seg < 0] = 0.0
        if self.scene.sky is not None:
            rgb = self._paint_sky(rgb, seg < 0, pose)
        return np.ascontiguousarray(rgb), depth, seg

    def _paint_sky(self, rgb: np.ndarray, sky: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Background pixels get a zenith-to-horizon gradient by the ray's elevation."""
        if not sky.any():
            return rgb
        k = self.camera.intrinsics
        v, u = np.nonzero(sky)
        rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones(len(u))], axis=1)
        dz = (rays @ pose[:3, :3].T)[:, 2] / np.linalg.norm(rays, axis=1)
        t = np.clip(dz / 0.5, 0, 1)[:, None] ** 0.7
        zenith, horizon = (np.asarray(c) for c in self.scene.sky)
        out = rgb.copy()
        out[v, u] = np.clip((horizon * (1 - t) + zenith * t) * 255, 0, 255).astype(np.uint8)
        return out

    def _ground_truth(self, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        idx = seg + 1
        scene = self._cls_lut[idx]
        road = self._walk_lut[idx].astype(np.uint8)
        label = stage2_label(road, seg >= 0)
        instance = np.where(label == labels.OBSTACLE, self._inst_lut[idx], 0).astype(np.uint16)
        return scene, label, instance

    def render(self, pose: np.ndarray, noise_rng: np.random.Generator | None = None
               ) -> SimObservation:
        """Render the camera at ``pose`` ((4, 4) camera in world, OpenCV axes).

        ``noise_rng`` drives the sensor noise; by default the world's own stream, so the
        same seed and the same sequence of calls give identical bytes.
        """
        pose = _check_pose(pose)
        rgb, depth_true, seg = self._raw(pose)
        return self._observation(rgb, depth_true, seg, pose, noise_rng)

    def _observation(self, rgb, depth_true, seg, pose, noise_rng) -> SimObservation:
        scene, label, instance = self._ground_truth(seg)
        rng = self._noise_rng if noise_rng is None else noise_rng
        depth = self.sensor.apply(depth_true, rgb, rng)
        cam = self.camera
        return SimObservation(rgb, depth, depth_true, scene, label, instance, pose,
                              cam.intrinsics, cam.height_m, cam.pitch_deg)

    def render_blurred(self, pose_start: np.ndarray, pose_end: np.ndarray, n_sub: int = 8,
                       noise_rng: np.random.Generator | None = None) -> SimObservation:
        """Physically rendered motion blur: RGB is the mean of ``n_sub`` renders at the
        sub-exposure midpoints ``(i + 0.5) / n_sub`` of the camera motion from
        ``pose_start`` to ``pose_end``; depth and labels come from the mid-exposure pose
        (reused from the sub-frames when ``n_sub`` is odd)."""
        if not 1 <= int(n_sub) <= 64:
            raise InputError(f"render_blurred: n_sub must lie in 1..64, got {n_sub}")
        pose_start, pose_end = _check_pose(pose_start), _check_pose(pose_end)
        acc = np.zeros((self.camera.height, self.camera.width, 3), np.float32)
        mid = None
        for i in range(n_sub):
            t = (i + 0.5) / n_sub
            rgb, depth, seg = self._raw(interpolate_pose(pose_start, pose_end, t))
            acc += rgb
            if 2 * i + 1 == n_sub:
                mid = (depth, seg)
        pose_mid = interpolate_pose(pose_start, pose_end, 0.5)
        if mid is None:
            _, *mid = self._raw(pose_mid)
        rgb = np.clip(np.rint(acc / n_sub), 0, 255).astype(np.uint8)
        return self._observation(rgb, mid[0], mid[1], pose_mid, noise_rng)

    # --- sequences ---------------------------------------------------------------------
    def trajectory(self, n_frames: int, rng: np.random.Generator, speed: float = 0.8,
                   fps: float = 15.0) -> list[np.ndarray]:
        """Camera poses of a walk from x = 0 along the scene (raises InputError if the walk
        is longer than the scene)."""
        length = speed * (n_frames - 1) / fps
        if length > self.scene.length_m - 3.0:
            raise InputError(f"a walk of {n_frames} frames at {speed} m/s and {fps} fps is "
                             f"{length:.1f} m, longer than the scene "
                             f"({self.scene.length_m - 3.0:.1f} m walkable)")
        return self.camera.trajectory(n_frames, rng, speed, fps,
                                      sway_m=self.scene.walk_half_width_m)

    def walk(self, n_frames: int, rng: np.random.Generator, speed: float = 0.8,
             fps: float = 15.0, blur_exposure: float = 0.0, n_sub: int = 8
             ) -> Iterator[tuple[np.ndarray, SimObservation]]:
        """Yield ``(pose, observation)`` along :meth:`trajectory`, each observation with
        GT ``flow`` to the previous frame (None for the first). ``blur_exposure`` > 0
        renders motion blur over that fraction of the frame interval, centred on the
        frame's pose."""
        poses = self.trajectory(n_frames + 2, rng, speed, fps)
        prev = None
        for k in range(1, n_frames + 1):
            pose = poses[k]
            if blur_exposure > 0:
                obs = self.render_blurred(*exposure_poses(poses[k - 1], pose, poses[k + 1],
                                                          blur_exposure), n_sub)
            else:
                obs = self.render(pose)
            if prev is not None:
                obs.flow, obs.flow_valid = flow_from_depth(obs.depth_true, obs.pose, prev.pose,
                                                           obs.intrinsics, prev.depth_true)
            prev = obs
            yield obs.pose, obs

    # --- lifetime ----------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet client and delete the texture files (idempotent)."""
        if getattr(self, "_client", None) is not None:
            try:
                self._p.disconnect(physicsClientId=self._client)
            except Exception:  # already gone
                pass
            self._client = None
        if getattr(self, "_tmp", None):
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    def noise_rng_for(self, frame_index: int) -> np.random.Generator:
        """A sensor-noise generator for frame ``frame_index`` of this world, independent of
        call order (for resumable writers)."""
        return np.random.default_rng([self.seed, SPLITS.index(self.split),
                                      SCENARIOS.index(self.scenario), 2, int(frame_index)])


def _check_pose(pose) -> np.ndarray:
    pose = np.asarray(pose, np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise InputError(f"pose: expected a finite 4x4 matrix, got shape {pose.shape}")
    return pose


# --- meshes with texture coordinates (the renderer wraps UVs, so textures tile) ----------
def box_mesh(size, period_m: float):
    """A box of full extents ``size`` centred at the origin, as pybullet mesh lists
    (vertices, indices, uvs, normals); UVs in units of ``period_m`` metres."""
    half = np.asarray(size, np.float64) / 2
    verts, uvs, normals, idx = [], [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a, b = [i for i in range(3) if i != axis]
            if sign < 0:
                a, b = b, a  # keep the winding counter-clockwise seen from outside
            n = np.zeros(3)
            n[axis] = sign
            base = len(verts)
            for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = np.zeros(3)
                v[axis] = sign * half[axis]
                v[a], v[b] = sa * half[a], sb * half[b]
                verts.append(v.tolist())
                uvs.append([(v[a] + half[a]) / period_m, (v[b] + half[b]) / period_m])
                normals.append(n.tolist())
            idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return verts, idx, uvs, normals


def flat_mesh(polygon: np.ndarray, period_m: float, origin_xy):
    """A horizontal star-shaped polygon ``(N, 2)`` (metres, about the body origin) as a
    triangle fan facing +z; UVs from world x, y so a texture lines up across pieces."""
    poly = np.asarray(polygon, np.float64)
    pts = np.vstack([[0.0, 0.0], poly])
    verts = np.column_stack([pts, np.zeros(len(pts))]).tolist()
    uvs = ((pts + np.asarray(origin_xy)) / period_m).tolist()
    n = len(poly)
    idx = np.column_stack([np.zeros(n, int), 1 + np.arange(n), 1 + (np.arange(n) + 1) % n])
    return verts, idx.reshape(-1).tolist(), uvs, [[0.0, 0.0, 1.0]] * len(pts)

