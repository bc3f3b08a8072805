"""Is a static cluster a vehicle? A small trained classifier over the body's measured shape.

Parked cars are part of the map, so the map cannot tell them from street furniture: a skip,
a site container, a kiosk, a pair of round bushes or a planter under a tree crown has a
vehicle's extents. What tells them apart is how the body is built, as the scan sees it:

* a vehicle stands on wheels: under its body only the four wheels reach the ground, so the
  lowest 0.3 m of its side faces is hit over a small share of its length; a skip or a
  container stands on the ground over all of it (``low_slices``, ``low_share``);
* a vehicle's cabin is shorter and higher than its body (``cabin_step``, ``roof_share``,
  ``top_spread``: :func:`~v2imap.detect.boxfit.cabin_profile`);
* its faces are planes: the points of its sides lie on the visible footprint's edges,
  where a bush's lie over a rounded volume (``face_spread``);
* its body is opaque (``free_share``: :meth:`~v2imap.detect.free_space.FreeSpace.fraction`)
  and open space lies over its roof (``over_roof``);
* the height distribution of its points (``z10``, ``z50`` of the box height, ``top``),
  its size seen and completed, the number of points, the range and the angle it is seen
  from (a roadside mast sees roofs, a car's sensor sides), and the share of its points that
  are map points (``map_share``; 1 for the map's own clusters).

The classifier is a multilayer perceptron (features standardised inside the graph, two
hidden layers, a sigmoid) trained on simulated scenes whose ground truth is exact
(``training/train_vehicle_evidence.py``: the training worlds and seeds are in the model's
sidecar YAML). It is stored as ONNX and run with onnxruntime; a model file never executes
code when loaded. The sidecar names the features in order; a model whose features differ
from :data:`FEATURES` is refused.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from v2imap.core.errors import InputError, ModelError
from v2imap.detect.boxfit import points_over_top, profile_of_tops, slice_tops

if TYPE_CHECKING:
    from v2imap.core.boxes import Box3D
    from v2imap.detect.free_space import FreeSpace

__all__ = ["FEATURES", "BUILTIN_MODEL", "LOW_BAND", "body_features", "low_points", "VehicleClassifier", "load_classifier"]

#: the classifier's inputs, in order (the model's sidecar lists the same names)
FEATURES = ("log_points", "seen_length", "seen_width", "length", "width", "height", "range",
            "elevation", "cabin_step", "roof_share", "top_spread", "z10", "z50", "top",
            "low_share", "low_slices", "face_spread", "free_share", "over_roof", "map_share",
            "moving_sensor")

#: the model shipped with v2imap (``background.static.classifier: builtin``)
BUILTIN_MODEL = Path(__file__).with_name("models") / "vehicle_evidence.onnx"

_SLICE = 0.4      # m, slices along the length for the profile and the ground contact
#: m above the ground: below a vehicle's body clearance (0.15-0.35 m) only its wheels
LOW_BAND = (0.08, 0.3)


def body_features(box: Box3D, pts: np.ndarray, ground_z: float, sensor_xyz: np.ndarray,
                  free: FreeSpace | None = None, scan: np.ndarray | None = None,
                  low: np.ndarray | None = None, map_share: float = 1.0,
                  moving_sensor: bool = False) -> np.ndarray:
    """The :data:`FEATURES` of one vehicle box and the cluster it was fitted to.

    Parameters
    ----------
    box
        The completed box (level frame, z up), ``extra["visible_lw"]`` set.
    pts
        ``(N, 3)`` the cluster's points in the same frame.
    ground_z
        Ground height under the cluster (m).
    sensor_xyz
        ``(3,)`` the sensor's position in the same frame.
    free
        The scan's free space (``free_share`` is 0 without it).
    scan
        ``(M, 3)`` the whole scan in the same frame, for the space over the roof (0 without).
    low
        ``(K, 3)`` the scan's points less than a metre over the ground: x, y and their height
        above the ground (:func:`low_points`), for the body's ground contact (the cluster
        itself starts at the ground clearance, above the wheels' reach); ``None``: the
        cluster's own points.
    map_share
        Share of the cluster's points that are map points.
    moving_sensor
        The scan is from a moving sensor detected without map subtraction.

    Returns
    -------
    numpy.ndarray
        ``(len(FEATURES),)`` float32.
    """
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    rel = p[:, 2] - ground_z
    top = float(rel.max()) if len(rel) else 0.0
    h = max(float(box.size_lwh[2]), 0.1)
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    u = p[:, 0] * c + p[:, 1] * s
    v = -p[:, 0] * s + p[:, 1] * c
    d = np.asarray(sensor_xyz, dtype=np.float64)[:3] - np.r_[box.center_xyz[:2], ground_z]
    rng = float(np.hypot(d[0], d[1]))
    seen_top = slice_tops(p, ground_z, box.yaw, _SLICE)
    step, roof_share = profile_of_tops(seen_top)
    top_spread = float(np.std(seen_top) / h) if len(seen_top) > 1 else 0.0
    low_share, low_slices = _ground_contact(u, v, rel, c, s, low)
    face = rel < 0.6 * top
    if np.count_nonzero(face) >= 3:
        du = np.minimum(u[face] - u.min(), u.max() - u[face])
        dv = np.minimum(v[face] - v.min(), v.max() - v[face])
        face_spread = float(np.median(np.minimum(du, dv)))
    else:
        face_spread = 0.0
    free_share = 0.0
    if free is not None:
        bottom = float(box.center_xyz[2] - box.size_lwh[2] / 2)
        rays = free.reach > 0
        free_share = free.fraction(box.center_xyz[:2], box.yaw, float(box.size_lwh[0]),
                                   float(box.size_lwh[1]), ground_z=bottom if rays else None,
                                   height=h if rays else 0.0)
    over_roof = float(np.log1p(points_over_top(box, scan, 0.15, 2.0))) if scan is not None else 0.0
    seen_l, seen_w = box.extra.get("visible_lw", (float(np.ptp(u)), float(np.ptp(v))))
    return np.array([
        np.log1p(len(p)), seen_l, seen_w, box.size_lwh[0], box.size_lwh[1], h, rng,
        np.arctan2(d[2], max(rng, 0.1)), step, roof_share, top_spread,
        float(np.quantile(rel, 0.1)) / h if len(rel) else 0.0,
        float(np.median(rel)) / h if len(rel) else 0.0, top, low_share, low_slices,
        face_spread, free_share, over_roof, map_share, float(moving_sensor)], dtype=np.float32)


def low_points(points: np.ndarray, height: np.ndarray) -> np.ndarray:
    """``(K, 3)`` x, y and height above the ground of the points from ``LOW_BAND[0]`` to 1 m
    over it (``points`` ``(N, 3)``, ``height`` ``(N,)``): the input of :func:`body_features`'
    ground contact, cut once per scan."""
    m = (height > LOW_BAND[0]) & (height < 1.0)
    return np.c_[points[m, :2], height[m]]


def _ground_contact(u: np.ndarray, v: np.ndarray, rel: np.ndarray, c: float, s: float,
                    low: np.ndarray | None) -> tuple[float, float]:
    """``(low_share, low_slices)``: of the points up to 1 m over the cluster's footprint, the
    share in the wheels' band, and the share of the length slices that have one there."""
    if len(u) == 0:
        return 0.0, 0.0
    if low is not None:
        lu = low[:, 0] * c + low[:, 1] * s
        lv = -low[:, 0] * s + low[:, 1] * c
        m = ((lu >= u.min() - 0.1) & (lu <= u.max() + 0.1)
             & (lv >= v.min() - 0.1) & (lv <= v.max() + 0.1))
        u0, lu, lrel = u.min(), lu[m], low[m, 2]
    else:
        u0, lu, lrel = u.min(), u, rel
    lowish = lrel < 1.0
    band = (lrel > LOW_BAND[0]) & (lrel <= LOW_BAND[1])
    if not lowish.any():
        return 0.0, 0.0
    k = np.floor((lu - u0) / _SLICE).astype(np.int64)
    sides = np.unique(k[lowish])
    return (float(np.count_nonzero(band) / np.count_nonzero(lowish)),
            float(len(np.unique(k[band])) / len(sides)))


class VehicleClassifier:
    """The probability that boxes are vehicles, from their :func:`body_features` (an ONNX
    model run with onnxruntime on one CPU thread).

    Parameters
    ----------
    path
        The ``.onnx`` file; its sidecar ``<stem>.yaml`` names the features in order.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import onnxruntime as ort
        import yaml

        from v2imap.detect.onnx_detector import check_model_file

        path = Path(path)
        self.sha256 = check_model_file(path)
        side = path.with_suffix(".yaml")
        if not side.is_file():
            raise InputError(f"{path}: its sidecar {side.name} (the feature list) is missing")
        with open(side) as fh:
            self.info = yaml.safe_load(fh) or {}
        names = tuple(self.info.get("features", ()))
        if names != FEATURES:
            raise ModelError(f"{path.name}: its features {list(names)} are not this version's "
                             f"{list(FEATURES)}; retrain it with training/train_vehicle_evidence.py")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:   # onnxruntime raises its own types for a broken graph
            raise ModelError(f"{path.name}: onnxruntime cannot load it ({str(exc).splitlines()[0]})") from None
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or inputs[0].shape[-1] != len(FEATURES):
            raise ModelError(f"{path.name}: expected one input of {len(FEATURES)} features")
        self.input_name = inputs[0].name

    def probability(self, features: np.ndarray) -> np.ndarray:
        """``(N,)`` float64 probabilities of ``(N, len(FEATURES))`` features."""
        x = np.asarray(features, dtype=np.float32).reshape(-1, len(FEATURES))
        if len(x) == 0:
            return np.zeros(0)
        out = self.session.run(None, {self.input_name: x})[0]
        return np.asarray(out, dtype=np.float64).reshape(-1)


@functools.lru_cache(maxsize=4)
def load_classifier(name: str) -> VehicleClassifier | None:
    """The classifier of ``background.static.classifier``: ``"builtin"`` (the shipped model),
    a path to an ``.onnx`` file, or ``"none"`` / ``""`` (no classifier: ``None``)."""
    if name in ("", "none"):
        return None
    return VehicleClassifier(BUILTIN_MODEL if name == "builtin" else name)
