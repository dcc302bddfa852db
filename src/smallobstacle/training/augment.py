"""Training augmentations for one sample (paper Sec. 3.2, "Motion Blurring for Data
Augmentation", Eqs. 5-6, and Sec. 4.1, "Training Scheme").

Every function works on numpy arrays of ONE sample, takes its randomness from an explicit
``np.random.Generator`` and returns new arrays (inputs are never modified). A sample is a
dict; the keys :class:`Augment` knows and their kinds (:data:`KINDS`):

* ``"rgb"``, ``"rgb_prev"``: ``(H, W, 3)`` uint8 RGB, the current and the previous frame;
* ``"depth"``, ``"depth_prev"``: ``(H, W)`` float32 metres, 0 (or NaN) = no reading;
* ``"hha"``, ``"hha_prev"``: ``(H, W, 3)`` uint8 HHA of that depth, resampled as depth (its
  values are per-pixel geometry, unchanged by scaling and mirroring) and zeroed where the
  depth dropout removes a reading;
* ``"label"``, ``"scene"``: ``(H, W)`` uint8 class maps, 255 = ignore;
* ``"flow"``: ``(H, W, 2)`` float32 ``[dx, dy]`` pixels from the current frame to the
  previous one (docs/architecture.md: current pixel ``x`` shows what the previous frame
  showed at ``x + F(x)``), any value (NaN too) where invalid, 0 there after a transform;
  ``"flow_valid"``: ``(H, W)`` bool, required with ``"flow"``.

What each does:

* :func:`motion_blur_psf`, :func:`motion_blur`, :func:`random_motion_blur`: Eqs. 5-6, a
  uniform linear motion of L = 3, 5 or 7 px at an angle in [-180, 180] deg (Sec. 4.1).
* :func:`colour_jitter`: brightness, contrast, saturation, hue as one 3x4 colour matrix.
* :func:`depth_dropout`: the holes of a real structured-light sensor (measured on three
  TUM Kinect frames, numbers in its docstring; :func:`depth_hole_stats` measures them).
* :func:`scale_crop`, :func:`random_scale_crop` (Sec. 4.1: "cropped to 640x480
  randomly"), :func:`hflip`, :func:`random_hflip`: geometric transforms applied with the
  SAME parameters to every array of a sample, so a (previous, current) pair and its flow
  stay consistent.
* :class:`Augment`: all of them in one fixed order, from a config section.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage, special

from smallobstacle.config import check_number
from smallobstacle.frame import InputError

# --- motion blur (Eqs. 5-6) -------------------------------------------------------------


def motion_blur_psf(length: int, angle_deg: float) -> np.ndarray:
    """The linear motion point spread function of Eq. 6, ``(L, L)`` float32 summing to 1.

    Eq. 6 puts ``1/L`` on the points of the line through the centre at angle theta whose
    distance to the centre is at most ``L/2``: a point moving uniformly over ``L`` pixels.
    On the pixel grid we rasterise that segment by coverage: each pixel gets the length of
    the segment inside its square, divided by ``L``. So only the pixels the segment crosses
    are nonzero (a thin line, not anti-aliased across its width), and for 0 and 90 deg it is
    Eq. 6 exactly: ``L`` pixels of ``1/L``. At other angles the segment's Euclidean length
    is still ``L`` (e.g. 45 deg, L = 7: five diagonal pixels).

    ``angle_deg`` is the motion direction counter-clockwise from the image's +x axis as
    the image is seen (rows grow downwards, so 90 deg is vertical and 30 deg rises to
    the right). Eq. 6 writes the line as ``x = y tan(theta)``, i.e. measures theta from
    the other axis; since theta is drawn uniformly over the full circle (Sec. 4.1) the
    two conventions give the same blur distribution. The kernel is point-symmetric, so
    ``angle_deg`` and ``angle_deg + 180`` give the same PSF.
    """
    if (not isinstance(length, int | np.integer) or isinstance(length, bool) or length < 1
            or length % 2 == 0):
        raise InputError(f"motion blur length must be a positive odd integer, got {length!r}")
    if not math.isfinite(angle_deg):
        raise InputError(f"motion blur angle must be finite, got {angle_deg!r}")
    theta = math.radians(angle_deg)
    direction = (math.cos(theta), -math.sin(theta))  # (x, row): up is -row
    centres = np.arange(length, dtype=np.float64) - (length - 1) / 2
    half = length / 2
    # Liang-Barsky: the segment is s * direction, s in [-L/2, L/2]; per axis, the s-range
    # inside the slab [c - 1/2, c + 1/2] of each pixel centre c.
    slabs = []
    for d in direction:
        if abs(d) < 1e-12:
            inside = np.abs(centres) <= 0.5
            slabs.append((np.where(inside, -np.inf, np.inf), np.where(inside, np.inf, -np.inf)))
        else:
            a, b = (centres - 0.5) / d, (centres + 0.5) / d
            slabs.append((np.minimum(a, b), np.maximum(a, b)))
    (xlo, xhi), (ylo, yhi) = slabs
    lo = np.maximum(np.maximum(ylo[:, None], xlo[None, :]), -half)
    hi = np.minimum(np.minimum(yhi[:, None], xhi[None, :]), half)
    cover = hi - lo
    cover[cover < 1e-9] = 0.0  # segments that only touch a corner
    psf = (cover / cover.sum()).astype(np.float32)
    # float32 rounding: put the residual on the largest weight so the sum is 1 to ~1e-8
    psf.flat[np.argmax(psf)] += np.float32(1.0 - psf.sum(dtype=np.float64))
    return psf


def motion_blur(rgb: np.ndarray, length: int, angle_deg: float) -> np.ndarray:
    """Eq. 5: ``g = y (*) psf``, the image convolved with :func:`motion_blur_psf`.

    ``rgb``: ``(H, W, 3)`` uint8 (any image OpenCV filters works; the dtype is kept).
    ``cv2.filter2D`` correlates, so the kernel is flipped to make it a convolution (a
    no-op for this point-symmetric PSF); the border is replicated. Only the colour image
    is blurred, as in the paper: depth is left as it is, since a depth sensor does not
    integrate the scene over the exposure the way a colour sensor does (structured light
    and stereo fail to match and drop readings instead, which :func:`depth_dropout`
    models). ``length`` 1 returns a copy.
    """
    psf = motion_blur_psf(length, angle_deg)
    if length == 1:
        return np.array(rgb, copy=True)
    return cv2.filter2D(np.ascontiguousarray(rgb), -1, cv2.flip(psf, -1),
                        borderType=cv2.BORDER_REPLICATE)


def random_motion_blur(rgb: np.ndarray, rng: np.random.Generator, p: float,
                       lengths: Sequence[int] = (3, 5, 7), angle_range: float = 180.0
                       ) -> np.ndarray:
    """With probability ``p``, :func:`motion_blur` with ``L`` uniform in ``lengths`` and
    theta uniform in ``[-angle_range, angle_range]`` deg (Sec. 4.1: 3, 5 or 7 px, 0 to
    +-180 deg; those are pixels of the paper's 640x480 input). Else a copy of ``rgb``."""
    _check_p("blur_p", p)
    if rng.random() >= p:
        return np.array(rgb, copy=True)
    length = int(lengths[rng.integers(len(lengths))])
    return motion_blur(rgb, length, float(rng.uniform(-angle_range, angle_range)))


# --- colour jitter ----------------------------------------------------------------------

_LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601, OpenCV's RGB2GRAY
_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114],
                        [0.596, -0.274, -0.322],
                        [0.211, -0.523, 0.312]])


def colour_jitter(rgb: np.ndarray, rng: np.random.Generator, brightness: float = 0.25,
                  contrast: float = 0.25, saturation: float = 0.25, hue_deg: float = 0.0
                  ) -> np.ndarray:
    """Random photometric change: ``(H, W, 3)`` uint8 RGB in, uint8 out (rounded, clipped).

    Draws ``b ~ U[1 - brightness, 1 + brightness]``, ``c ~ U[1 - contrast, 1 + contrast]``,
    ``s ~ U[1 - saturation, 1 + saturation]``, ``h ~ U[-hue_deg, hue_deg]`` (in this order)
    and applies, per pixel ``x`` (float RGB): hue rotation by ``h`` about the luma axis
    (rotation of the YIQ chroma plane), ``x <- g + s (x - g)`` with ``g`` its luma,
    ``x <- m + c (x - m)`` with ``m`` the image's mean luma, ``x <- b x``. All four are
    linear, so they are one 3x4 matrix and one ``cv2.transform`` (saturating uint8). All
    amounts 0 returns an exact copy.
    """
    _check_jitter(brightness, contrast, saturation, hue_deg)
    b = rng.uniform(1 - brightness, 1 + brightness)
    c = rng.uniform(1 - contrast, 1 + contrast)
    s = rng.uniform(1 - saturation, 1 + saturation)
    h = math.radians(rng.uniform(-hue_deg, hue_deg))
    rot = np.array([[1, 0, 0], [0, math.cos(h), -math.sin(h)], [0, math.sin(h), math.cos(h)]])
    hue = np.linalg.inv(_RGB_TO_YIQ) @ rot @ _RGB_TO_YIQ
    sat = s * np.eye(3) + (1 - s) * np.outer(np.ones(3), _LUMA)
    colour = b * c * sat @ hue
    mean_luma = float(np.dot(cv2.mean(rgb)[:3], _LUMA))
    offset = b * (1 - c) * mean_luma
    if np.allclose(colour, np.eye(3), rtol=0, atol=1e-12) and abs(offset) < 1e-9:
        return np.array(rgb, copy=True)
    matrix = np.hstack([colour, np.full((3, 1), offset)]).astype(np.float32)
    return cv2.transform(np.ascontiguousarray(rgb), matrix)


def _check_jitter(brightness: float, contrast: float, saturation: float, hue_deg: float
                  ) -> None:
    for name, v in (("brightness", brightness), ("contrast", contrast),
                    ("saturation", saturation)):
        check_number(f"augment.{name}", v, 0, 1, low_inclusive=True, high_inclusive=True)
    check_number("augment.hue_deg", hue_deg, 0, 180, low_inclusive=True, high_inclusive=True)


# --- depth dropout ----------------------------------------------------------------------


def depth_hole_stats(depth: np.ndarray, rgb: np.ndarray | None = None,
                     edge_rel: float = 0.1) -> dict[str, float]:
    """Fractions of missing depth (0 or NaN) in the regions :func:`depth_dropout` models.

    Sizes scale with the width ``w``: ``band`` is within ``w/40`` px of the image border
    (16 px at 640); ``bottom`` the last ``h/20`` rows (all columns); outside the band,
    ``near_edge`` is within ``w/80`` px (8 at 640) of a depth edge and ``off_edge`` the
    rest; ``dark`` / ``not_dark`` split the pixels outside the band at grey level 30 (needs
    ``rgb``); ``missing`` is the whole image. A depth edge is a pixel whose 3x3 neighbourhood
    spans more than ``edge_rel`` x its minimum depth, on the depth with each hole filled by
    its nearest reading (so an edge runs through a hole between a near and a far surface,
    and a hole bordered by one surface has none). A measuring tool, not a training step
    (about 10 ms at 320x240).
    """
    depth = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0)
    h, w = depth.shape
    missing = depth <= 0
    if missing.all():
        filled = depth
    else:
        rows, cols = ndimage.distance_transform_edt(missing, return_distances=False,
                                                    return_indices=True)
        filled = depth[rows, cols]
    k3 = np.ones((3, 3), np.uint8)
    edge = (cv2.dilate(filled, k3) - cv2.erode(filled, k3)) > edge_rel * cv2.erode(filled, k3)
    n = max(1, round(w / 80))
    near = cv2.dilate(edge.astype(np.uint8), np.ones((2 * n + 1, 2 * n + 1), np.uint8)) > 0
    band = np.zeros_like(missing)
    bw = max(1, round(w / 40))
    band[:bw], band[-bw:], band[:, :bw], band[:, -bw:] = True, True, True, True
    bottom = np.zeros_like(missing)
    bottom[h - max(1, h // 20):] = True
    inner = ~band

    def frac(region: np.ndarray) -> float:
        return float(missing[region].mean()) if region.any() else float("nan")

    stats = {"missing": float(missing.mean()), "band": frac(band), "bottom": frac(bottom),
             "near_edge": frac(near & inner), "off_edge": frac(~near & inner)}
    if rgb is not None:
        dark = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY) < 30
        stats.update(dark=frac(dark & inner), not_dark=frac(~dark & inner))
    return stats


@functools.lru_cache(maxsize=16)
def _unit_variance(h: int, w: int, gh: int, gw: int) -> np.ndarray:
    """``(H, W)`` float32 ``1 / std`` of a ``(gh, gw) -> (H, W)`` ``cv2.resize`` (linear) of
    unit white noise: the norm of each output pixel's weights, read off by resizing the
    identity (its rows are the weights), per axis."""
    norm_y = np.sqrt((cv2.resize(np.eye(gh, dtype=np.float32), (gh, h)) ** 2).sum(1))
    norm_x = np.sqrt((cv2.resize(np.eye(gw, dtype=np.float32), (gw, w)) ** 2).sum(1))
    return (1 / np.outer(norm_y, norm_x)).astype(np.float32)


def _smooth_normal(rng: np.random.Generator, shape: tuple[int, int], cell: float
                   ) -> np.ndarray:
    """A smooth Gaussian field ``(H, W)`` float32, correlated over about ``cell`` px, each
    pixel exactly N(0, 1): white noise on a coarse grid, resized linearly and divided by
    the interpolation's per-pixel standard deviation. Thresholding it at ``ndtri(p)``
    keeps a fraction ``p`` of the pixels in expectation, in blobs about ``cell`` across."""
    h, w = shape
    gh, gw = max(2, round(h / cell) + 1), max(2, round(w / cell) + 1)
    coarse = rng.standard_normal((gh, gw), np.float32)
    return cv2.resize(coarse, (w, h)) * _unit_variance(h, w, gh, gw)


_FAR = np.float32(1e6)  # metres: stands in for "no reading" in min filters


def depth_dropout(depth: np.ndarray, rgb: np.ndarray | None, rng: np.random.Generator, *,
                  p: float = 1.0, band_frac: tuple[float, float] = (0.015, 0.04),
                  edge_rel: float = 0.1, shadow_frac: float = 1 / 96,
                  dark_level: float = 30.0, dark_p: float = 0.15,
                  bottom_p: float = 0.1, bottom_frac: tuple[float, float] = (0.02, 0.08),
                  hole_p: float = 0.005) -> np.ndarray:
    """Real structured-light depth holes on a ``(H, W)`` float32 metres map (0 = none).

    Measured with :func:`depth_hole_stats` (defaults) on the three TUM Kinect v1 frames
    in ``/work/shared/realdata`` (640x480), fractions of pixels with no reading; the same
    statistics of this function's default on the simulator's indoor train frames (seeds
    0-3, the sensor model's depth, 10 draws each; "sim before" is that depth as given):

    ==========  ======  =====  =====  ==========  =========  =========  =================
    region      office  desk1  desk2  sim before  after 320  after 640  what
    ==========  ======  =====  =====  ==========  =========  =========  =================
    missing     0.192   0.333  0.344  0.16-0.19   0.303      0.273      whole image
    band        0.868   0.884  0.889  0.15-0.16   0.876      0.879      <= w/40 px from
                                                                        the border
    bottom      0.547   0.430  0.448  0.003       0.539      0.558      last h/20 rows
    near_edge   0.212   0.366  0.405  0.36-0.56   0.673      0.523      <= w/80 px from a
                                                                        depth edge
    off_edge    0.071   0.222  0.221  0.14-0.15   0.174      0.163      the rest
    dark        0.221   0.085  0.110  0.49-0.59   0.576      0.658      grey < 30
    not_dark    0.095   0.272  0.280  0.16-0.20   0.224      0.190      grey >= 30
    ==========  ======  =====  =====  ==========  =========  =========  =================

    (near_edge to not_dark exclude the band.) Per frame the default loses 16-41 % in all.
    The sim's own sensor model already loses more near edges and on dark pixels than the
    real frames do (1-2 px on both sides of every edge, half of all pixels darker than 25),
    so only the band, the shadows' width and the blobs are what this adds there.

    What the real frames show: a band along the borders (fully missing: office top 13
    rows; bottom 9-12, left 11-24, right 21-31 px at 640x480, i.e. 1.7-4.8 % of the side);
    holes on the far side of depth edges (1.7-3 x the rate away from them; no left/right
    preference in these registered frames); dark surfaces (office: black chair legs, 2.3 x
    the bright rate; not in fr2-desk); small specks (65-79 holes off the band, median
    3-13 px). fr2-desk's large extra loss is the far hall beyond the range, which the
    simulator's sensor already drops beyond 8 m. The floor near the bottom edge is present
    past the border band in these frames (the bottom h/10 rows off the band: 3-5 %
    missing); a lower camera, or one nearer its minimum range, loses it, so it is modelled
    but rare.

    The model, drawn from ``rng``, sizes relative to the image (``w``, ``h``) so one setting
    fits every resolution; noise fields are smooth Gaussian fields thresholded so that the
    stated fractions hold per pixel in expectation:

    * **band**: each side loses a band ``U[band_frac] x`` the image's extent across it
      (``h`` for top and bottom, ``w`` for the sides), its inner edge ragged by a smooth
      profile of standard deviation ``w/320`` px;
    * **shadows**: where a reading lies more than ``edge_rel`` x deeper than one within
      3 px (an edge's far side), the readings behind it (deeper than that near side)
      within a shadow width are lost; the width varies smoothly along the edge, uniform in
      ``[0, shadow_frac x w]`` (its first pixel is lost wherever the width is > 0);
    * **dark**: pixels of grey level below ``dark_level`` lose a fraction ``dark_p``, in
      blobs about w/40 px across (no ``rgb``: skipped);
    * **near floor**: with probability ``bottom_p``, the bottom ``U[bottom_frac] x h`` rows
      (varying by +-50 % along the row) are lost;
    * **random holes**: a fraction ``hole_p`` of all pixels, in blobs about w/80 px across.

    Returns a new float32 array (a copy with probability ``1 - p``); kept readings are
    unchanged, NaN stays NaN where not dropped. About 1.6 ms at 320x240.
    """
    _check_p("depth_dropout_p", p)
    for name, v in (("dark_p", dark_p), ("bottom_p", bottom_p), ("hole_p", hole_p)):
        _check_p(name, v)
    depth = np.asarray(depth)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise InputError(f"depth: expected (H, W) float metres, got {depth.shape} {depth.dtype}")
    out = np.array(depth, np.float32, copy=True)
    if rng.random() >= p:
        return out
    h, w = depth.shape
    rows, cols = np.arange(h)[:, None], np.arange(w)[None, :]

    # band along the four borders (top, bottom, left, right), its inner edge ragged
    ragged = np.stack([_smooth_normal(rng, (1, max(h, w)), max(h, w) / 16)[0]
                       for _ in range(4)]) * (w / 320)  # px, std w/320
    widths = rng.uniform(*band_frac, size=4) * np.array([h, h, w, w])
    lost = (rows < widths[0] + ragged[0, :w]) | (rows >= h - widths[1] - ragged[1, :w])
    lost |= (cols < widths[2] + ragged[2, :h, None]) | (cols >= w - widths[3]
                                                        - ragged[3, :h, None])

    # shadows behind depth edges (the projector and the camera see different sides): a
    # reading within the shadow width of an edge's far side, and deeper than its near side
    z = np.fmax(out, np.float32(0))  # 0 = no reading (NaN too)
    z_or_far = z + (z == 0) * _FAR
    k7 = np.ones((7, 7), np.uint8)  # bridges the 1-2 px gaps sensors leave at edges
    shadow_px = shadow_frac * w
    reach = math.ceil(shadow_px) + 3
    front = cv2.dilate(z, k7) > (1 + edge_rel) * z_or_far  # near side of an edge
    back = (z > (1 + edge_rel) * cv2.erode(z_or_far, k7)).astype(np.uint8)  # far side
    front_depth = cv2.erode(z_or_far * front + _FAR * ~front, np.ones((2 * reach + 1,) * 2,
                                                                      np.uint8))
    dist = cv2.distanceTransform(1 - back, cv2.DIST_L2, 3)
    cand = np.flatnonzero((z > (1 + edge_rel) * front_depth) & (dist < shadow_px))
    width = shadow_px * special.ndtr(_smooth_normal(rng, (h, w), w / 40).flat[cand])
    lost.flat[cand] |= dist.flat[cand] < width

    dark_field = _smooth_normal(rng, (h, w), w / 40)
    if rgb is not None and dark_p > 0:
        grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
        lost |= (grey < dark_level) & (dark_field < special.ndtri(dark_p))
    if rng.random() < bottom_p:
        rise = rng.uniform(*bottom_frac) * h * (1 + 0.5 * np.tanh(_smooth_normal(
            rng, (1, w), w / 4)[0]))
        lost |= rows >= h - rise
    if hole_p > 0:
        lost |= _smooth_normal(rng, (h, w), w / 80) < special.ndtri(hole_p)
    out[lost] = 0.0
    return out


# --- geometric transforms on whole samples ----------------------------------------------

#: Kind of each sample key; the kind decides how a geometric transform treats the array:
#: ``rgb`` linear (area when shrinking), ``depth`` and ``label`` nearest neighbour (depth
#: values are not changed: a zoom is a longer focal length, not a nearer scene), ``flow``
#: resampled like rgb, scaled by the factor, negated in x by a flip, ``flow_valid`` True
#: only where every source pixel was valid and the target lies inside the new image.
KINDS: dict[str, str] = {"rgb": "rgb", "rgb_prev": "rgb", "depth": "depth",
                         "depth_prev": "depth", "hha": "depth", "hha_prev": "depth",
                         "label": "label", "scene": "label",
                         "flow": "flow", "flow_valid": "flow_valid"}


def _sample_kinds(sample: Mapping, kinds: Mapping[str, str] | None) -> tuple[dict, tuple]:
    """Kind per array key and the common ``(H, W)``; non-array values pass through."""
    table = {**KINDS, **(kinds or {})}
    found, size = {}, None
    for key, value in sample.items():
        if not isinstance(value, np.ndarray):
            continue
        if key not in table:
            raise InputError(f"augment: unknown sample key {key!r} (known: "
                             f"{', '.join(sorted(table))}; pass kinds= for others)")
        if table[key] not in ("rgb", "depth", "label", "flow", "flow_valid"):
            raise InputError(f"augment: unknown kind {table[key]!r} for {key!r}")
        if size is None:
            size = value.shape[:2]
        elif value.shape[:2] != size:
            raise InputError(f"augment: {key!r} is {value.shape[:2]}, other arrays {size}")
        found[key] = table[key]
    if "flow" in found and "flow_valid" not in found:
        raise InputError("augment: a sample with 'flow' needs 'flow_valid'")
    return found, size


def _flow_inside(fx: np.ndarray, fy: np.ndarray, valid: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``(H, W, 2)`` flow from its finite planes and validity: invalid where the target
    ``x + F(x)`` leaves the image (as :func:`smallobstacle.sim.flow.flow_from_depth`),
    0 where invalid."""
    h, w = valid.shape
    tx = np.arange(w, dtype=np.float32)[None, :] + fx
    ty = np.arange(h, dtype=np.float32)[:, None] + fy
    valid = valid & (tx > -0.5) & (tx < w - 0.5) & (ty > -0.5) & (ty < h - 0.5)
    keep = valid.astype(np.float32)
    return cv2.merge([fx * keep, fy * keep]), valid


def _flow_planes(sample: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dx, dy, valid)``: contiguous float32 planes, 0 where invalid (NaN-safe)."""
    valid = np.asarray(sample["flow_valid"], bool)
    zero = np.float32(0)
    flow = np.asarray(sample["flow"], np.float32)
    return np.where(valid, flow[..., 0], zero), np.where(valid, flow[..., 1], zero), valid


def scale_crop(sample: Mapping, factor: float, top: int, left: int,
               out_size: tuple[int, int], kinds: Mapping[str, str] | None = None) -> dict:
    """Resize every array of ``sample`` by ``factor`` (to ``round(H f) x round(W f)``),
    then crop ``out_size = (h, w)`` at ``(top, left)``. Returns a new dict.

    rgb: ``cv2.INTER_LINEAR`` (``INTER_AREA`` when shrinking); depth and labels: nearest
    (the pixel whose centre is nearest, as ``INTER_NEAREST_EXACT``), so only values
    present before appear after. Flow: resampled as rgb with invalid pixels weighing in
    as invalid (valid only where all its source pixels were), then multiplied by the
    per-axis factor ``round(W f) / W``, ``round(H f) / H`` (pixel centres map as
    ``x' = (x + 1/2) f - 1/2``, so a displacement scales by ``f``); cropping translates
    both frames alike and leaves flow values unchanged, but flow pointing outside the
    crop becomes invalid (0).
    """
    found, size = _sample_kinds(sample, kinds)
    oh, ow = out_size
    if size is None:
        return dict(sample)
    h, w = size
    nh, nw = round(h * factor), round(w * factor)
    if not (factor > 0 and 0 <= top and top + oh <= nh and 0 <= left and left + ow <= nw):
        raise InputError(f"scale_crop: a {oh}x{ow} crop at ({top}, {left}) does not fit "
                         f"the {h}x{w} sample scaled by {factor} ({nh}x{nw})")
    sx, sy = nw / w, nh / h
    # nearest: source index of each kept output row / column (centre convention)
    src_r = np.minimum(((np.arange(top, top + oh) + 0.5) / sy).astype(np.intp), h - 1)
    src_c = np.minimum(((np.arange(left, left + ow) + 0.5) / sx).astype(np.intp), w - 1)
    interp = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR

    def smooth(a: np.ndarray) -> np.ndarray:
        if (nh, nw) != (h, w):
            a = cv2.resize(a, (nw, nh), interpolation=interp)
        return np.ascontiguousarray(a[top:top + oh, left:left + ow])

    out = dict(sample)
    for key, kind in found.items():
        a = sample[key]
        if kind == "rgb":
            out[key] = smooth(np.ascontiguousarray(a))
        elif kind in ("depth", "label"):
            out[key] = a.take(src_r, 0).take(src_c, 1)
    if "flow" in found:
        fx, fy, valid = _flow_planes(sample)
        valid = smooth(valid.astype(np.float32)) > 1 - 1e-5  # all sources valid
        out["flow"], out["flow_valid"] = _flow_inside(smooth(fx) * np.float32(sx),
                                                      smooth(fy) * np.float32(sy), valid)
    return out


def random_scale_crop(sample: Mapping, rng: np.random.Generator, out_size: tuple[int, int],
                      scale: tuple[float, float] = (1.0, 1.5),
                      kinds: Mapping[str, str] | None = None,
                      focus: np.ndarray | None = None) -> dict:
    """Random scale, then a random ``out_size = (h, w)`` crop (Sec. 4.1), the same for
    every array of ``sample`` (see :func:`scale_crop` for how each kind is resampled).

    The factor is ``s x max(h / H, w / W)`` with ``s ~ U[scale]``: ``s = 1`` is the
    smallest size at which the sample covers ``out_size`` (a crop of the whole width or
    height), so ``scale`` >= 1 never needs padding and the same setting serves 640x480
    sim frames, SUN RGB-D and Cityscapes at any network size. The crop's top-left corner
    is uniform over the positions that fit; with ``focus`` (an ``(H, W)`` bool mask with
    at least one pixel, e.g. the obstacles) over the positions that fit and keep one
    pixel of ``focus``, drawn uniformly, inside the crop.
    """
    lo, hi = scale
    if not 1 <= lo <= hi:
        raise InputError(f"augment: scale must satisfy 1 <= low <= high, got {scale!r}")
    found, size = _sample_kinds(sample, kinds)
    if size is None:
        return dict(sample)
    h, w = size
    oh, ow = out_size
    factor = float(rng.uniform(lo, hi)) * max(oh / h, ow / w)  # round(H f) >= h, round(W f) >= w
    top_max, left_max = round(h * factor) - oh, round(w * factor) - ow
    if focus is not None and focus.any():
        ys, xs = np.nonzero(focus)
        k = int(rng.integers(len(ys)))
        y, x = int(ys[k] * factor), int(xs[k] * factor)  # that pixel after scaling
        top = int(rng.integers(max(0, y - oh + 1), min(y, top_max) + 1))
        left = int(rng.integers(max(0, x - ow + 1), min(x, left_max) + 1))
    else:
        top = int(rng.integers(0, top_max + 1))
        left = int(rng.integers(0, left_max + 1))
    return scale_crop(sample, factor, top, left, out_size, kinds)


def hflip(sample: Mapping, kinds: Mapping[str, str] | None = None) -> dict:
    """Mirror every array of ``sample`` left-right (column ``x`` -> ``W - 1 - x``); flow
    ``dx`` is negated (a target ``x + dx`` mirrors to ``W - 1 - x - dx``), validity and
    targets inside the image are kept. Applied twice it is the identity."""
    found, _ = _sample_kinds(sample, kinds)
    out = dict(sample)
    for key in found:
        out[key] = _flip_lr(sample[key])
    if "flow" in found:
        out["flow"][..., 0] *= -1
    return out


def _flip_lr(a: np.ndarray) -> np.ndarray:
    """``a[:, ::-1]`` as a new contiguous array (``cv2.flip`` where OpenCV takes it)."""
    if a.dtype == bool:
        return _flip_lr(a.view(np.uint8)).view(bool)
    if a.dtype in _CV_DTYPES and (a.ndim == 2 or (a.ndim == 3 and a.shape[2] <= 4)):
        return cv2.flip(np.ascontiguousarray(a), 1)
    return a[:, ::-1].copy()


_CV_DTYPES = tuple(np.dtype(t) for t in (np.uint8, np.int8, np.uint16, np.int16, np.int32,
                                         np.float32, np.float64))


def random_hflip(sample: Mapping, rng: np.random.Generator, p: float = 0.5,
                 kinds: Mapping[str, str] | None = None) -> dict:
    """:func:`hflip` with probability ``p``, else a copy of ``sample`` (arrays copied)."""
    _check_p("flip_p", p)
    if rng.random() < p:
        return hflip(sample, kinds)
    found, _ = _sample_kinds(sample, kinds)
    return {k: (v.copy() if k in found else v) for k, v in sample.items()}


# --- everything, in order -----------------------------------------------------------------


def _check_p(where: str, p: float) -> None:
    check_number(f"augment.{where}", p, 0, 1, low_inclusive=True, high_inclusive=True)


def _as_tuple(where: str, value, expected: str, n: int | None = None) -> tuple:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence) or (
            n is not None and len(value) != n):
        raise InputError(f"config augment.{where}: expected {expected}, got {value!r}")
    return tuple(value)


@dataclass(frozen=True)
class Augment:
    """The training augmentation of one sample, config-driven (``config_section(Augment,
    cfg["augment"], "augment")``). Defaults follow Sec. 4.1 where the paper says.

    ``__call__(sample, rng)`` applies, in this order, with draws from ``rng`` in this order:

    1. **scale and crop** to ``out_size`` (``(h, w)``; None: keep the size, no scaling),
       ``scale`` range (:func:`random_scale_crop`), then **flip** with ``flip_p``
       (:func:`random_hflip`): one geometric transform for all arrays, both frames and
       the flow;
    2. **depth dropout** with ``depth_dropout_p`` (:func:`depth_dropout`, on the
       geometrically transformed depth and colour, before any photometric change, so the
       holes follow the scene's real darkness and sit at the network input's border, as
       a full sensor frame resized for inference has them): drawn ONCE for the pair, one
       sensor: ``depth`` and ``depth_prev`` get the same band and noise fields, their
       holes differ where their edges and dark surfaces do. Set 0 for real depth that has
       its own holes;
    3. **motion blur** with ``blur_p``, ``blur_lengths`` px, angle in
       ``[-blur_angle_deg, blur_angle_deg]`` (Eqs. 5-6, :func:`random_motion_blur`): blur
       happens during the exposure, so before the camera's colour processing; drawn
       INDEPENDENTLY for ``rgb`` and ``rgb_prev`` (each exposure shakes on its own);
    4. **colour jitter** (``brightness``, ``contrast``, ``saturation``, ``hue_deg``,
       :func:`colour_jitter`): IDENTICAL for ``rgb`` and ``rgb_prev`` (one camera's gain
       and white balance over 1/15 s; the flow network's photometric error relies on it).

    Two choices of the training recipe (docs/benchmarks.md, the recipes compared):
    ``obstacle_crop_p``, the chance that step 1's crop keeps a stage-2 obstacle pixel in
    view (``label == 1``; samples without one crop uniformly), and ``ramp``: the fraction
    of the training budget over which the random augmentations grow from none to their
    configured strength (:meth:`at`; 0 = all on from the start).

    Missing keys are skipped; unknown array keys are an :class:`InputError`; values that
    are not arrays pass through. The input dict and arrays are never modified.
    """

    out_size: tuple[int, int] | None = None
    scale: tuple[float, float] = (1.0, 1.5)
    flip_p: float = 0.5
    depth_dropout_p: float = 0.5
    blur_p: float = 1.0  # Sec. 4.1: "each sample is added by random linear blurring"
    blur_lengths: tuple[int, ...] = (3, 5, 7)
    blur_angle_deg: float = 180.0
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.25
    hue_deg: float = 0.0
    obstacle_crop_p: float = 0.0
    ramp: float = 0.0

    def __post_init__(self) -> None:
        if self.out_size is not None:
            size = _as_tuple("out_size", self.out_size, "[h, w]", 2)
            for v in size:
                check_number("augment.out_size", v, 0, integer=True)
            object.__setattr__(self, "out_size", size)
        scale = _as_tuple("scale", self.scale, "[low, high]", 2)
        for v in scale:
            check_number("augment.scale", v, 1, low_inclusive=True)
        if scale[0] > scale[1]:
            raise InputError(f"config augment.scale: expected low <= high, got {list(scale)}")
        object.__setattr__(self, "scale", tuple(float(v) for v in scale))
        lengths = _as_tuple("blur_lengths", self.blur_lengths, "a list of odd pixel lengths")
        if not lengths or any(isinstance(v, int) and v % 2 == 0 for v in lengths):
            raise InputError(f"config augment.blur_lengths: expected odd pixel lengths, got "
                             f"{list(lengths)}")
        for v in lengths:
            check_number("augment.blur_lengths", v, 0, integer=True)
        object.__setattr__(self, "blur_lengths", lengths)
        for name in ("flip_p", "depth_dropout_p", "blur_p", "obstacle_crop_p", "ramp"):
            _check_p(name, getattr(self, name))
        check_number("augment.blur_angle_deg", self.blur_angle_deg, 0, 180,
                     low_inclusive=True, high_inclusive=True)
        _check_jitter(self.brightness, self.contrast, self.saturation, self.hue_deg)

    def at(self, progress: float) -> Augment:
        """The augmentation ``progress`` (0-1) of the way through the training budget:
        with ``ramp`` > 0 the scale range's upper end, the depth dropout, blur and flip
        chances and the colour jitter are ``min(1, progress / ramp)`` of their values
        (the obstacle crops are a sampling choice, not an augmentation: unchanged)."""
        if self.ramp == 0 or progress >= self.ramp:
            return self
        f = max(0.0, progress) / self.ramp
        lo, hi = self.scale
        return dataclasses.replace(
            self, scale=(lo, lo + f * (hi - lo)), flip_p=f * self.flip_p,
            depth_dropout_p=f * self.depth_dropout_p, blur_p=f * self.blur_p,
            brightness=f * self.brightness, contrast=f * self.contrast,
            saturation=f * self.saturation, hue_deg=f * self.hue_deg, ramp=0.0)

    def __call__(self, sample: Mapping, rng: np.random.Generator) -> dict:
        """``sample`` dict -> a new augmented dict (shapes ``out_size`` or as given)."""
        out = dict(sample)
        if self.out_size is not None:
            focus = None
            if self.obstacle_crop_p and "label" in out and rng.random() < self.obstacle_crop_p:
                focus = np.asarray(out["label"]) == 1
            out = random_scale_crop(out, rng, self.out_size, self.scale, focus=focus)
        out = random_hflip(out, rng, self.flip_p)
        seed = int(rng.integers(2 ** 63))
        for d, c, e in (("depth", "rgb", "hha"), ("depth_prev", "rgb_prev", "hha_prev")):
            if d in out:
                out[d] = depth_dropout(out[d], out.get(c), np.random.default_rng(seed),
                                       p=self.depth_dropout_p)
                if e in out:  # the HHA image loses the same readings (0 = none)
                    out[e] = np.where((out[d] > 0)[..., None], out[e], np.uint8(0))
        for c in ("rgb", "rgb_prev"):
            if c in out:
                out[c] = random_motion_blur(out[c], rng, self.blur_p, self.blur_lengths,
                                            self.blur_angle_deg)
        seed = int(rng.integers(2 ** 63))
        for c in ("rgb", "rgb_prev"):
            if c in out:
                out[c] = colour_jitter(out[c], np.random.default_rng(seed), self.brightness,
                                       self.contrast, self.saturation, self.hue_deg)
        return out
