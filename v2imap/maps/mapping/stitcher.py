"""Frame-to-map NDT stitching: scans in, a clean static map and the sensor trajectory out.

The first frame is the reference; each later frame is registered with NDT to the map built so
far and merged into it. :class:`MapBuilder` runs that loop frame by frame:

* **Prediction** (:mod:`~v2imap.maps.mapping.motion`) and **de-skewing**: a moving sensor's
  sweep is de-skewed with the recent motion, then again with the motion the registration
  found. While the first motion is being found, x/y/heading come from NDT without the ground
  and the second frame is levelled on the reference sweep's ground (either error would tilt or
  turn the whole map). A static roadside sensor is predicted at its reference pose and NDT
  estimates the per-frame mount jitter (reported as ``correction``). ``sensor.mode="auto"``
  decides per input from the first frames' motion.
* **Registration** (:mod:`~v2imap.maps.mapping.registration`) against the NDT target, which
  grows by keyframes (:mod:`~v2imap.maps.mapping.keyframes`); nothing is rebuilt per frame.
* **Ground levelling** (:mod:`~v2imap.maps.mapping.ground`) of a moving sensor's frames.
* **Map and moving objects**: every kept frame goes into a
  :class:`~v2imap.maps.dynamic.VoxelOccupancy` (bounded by the mapped volume, not by the
  recording's length) that counts hits and free-space misses per voxel; its static voxels'
  centroids are the map, the rest is ``dynamic``.
* **Health gates** (:class:`~v2imap.maps.mapping.config.GatesConfig`): a failing frame is
  skipped with its reason; too many in a row raise :class:`BuildMapAborted`.
* **Checkpoints** (:mod:`~v2imap.maps.mapping.checkpoint`) capture everything needed to
  continue exactly where a run stopped.

Several inputs (roadside stations, bags) go into one map frame: each input starts a new
segment whose first frame is registered to the map so far from its rough pose in the map
frame (default: the previous input's last pose, which is right for a bag split in parts).

Coordinates: poses are ``T_map_sensor`` in the map frame; points are kept relative to the
map's local ``origin`` (float64) so that float32 output stays exact for georeferenced maps.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from v2imap.core.errors import RegistrationError
from v2imap.core.pointcloud import deskew, voxel_centroids
from v2imap.core.scan import Scan
from v2imap.core.trajectory import Trajectory
from v2imap.maps.dynamic import VoxelOccupancy
from v2imap.maps.mapping.config import MappingConfig, scaled_to_scan
from v2imap.maps.mapping.ground import level_on_ground
from v2imap.maps.mapping.keyframes import decide_mode, is_keyframe
from v2imap.maps.mapping.motion import (
    Segment,
    deskew_shift,
    deskew_twist,
    pose_delta,
    predict,
    sweep_twist,
    to_local,
)
from v2imap.maps.mapping.registration import FrameAligner, usable
from v2imap.maps.ndt import RegistrationResult
from v2imap.maps.range_crop import FILTERS, CropTally, RangeCrop, range_crop

__all__ = ["MapBuilder", "MapResult", "BuildMapAborted", "build_map", "crop_row", "crop_of_row"]

log = logging.getLogger(__name__)

# the config field behind each filter of the range crop (named in its warning)
CROP_FIELDS = {"near": "scan.min_range_m, scan.min_range_ratio", "far": "scan.max_range_m"}


def crop_row(crop: RangeCrop) -> dict[str, Any]:
    """A frame's range crop as the columns of its scores row."""
    return {"points_in": crop.points_in, "min_range_m": crop.min_range_m,
            **{f"removed_{k}": v for k, v in crop.removed.items()}}


def crop_of_row(row: dict[str, Any]) -> RangeCrop:
    """The counts :func:`crop_row` put in a scores row."""
    return RangeCrop(None, float(row["min_range_m"]),
                     {k: int(row[f"removed_{k}"]) for k in FILTERS}, int(row["points_in"]))


class BuildMapAborted(RegistrationError):
    """Too many consecutive frames failed the health gates; ``builder`` holds the state so far."""

    def __init__(self, message: str, builder: MapBuilder | None = None) -> None:
        super().__init__(message)
        self.builder = builder


@dataclass
class MapResult:
    """What a finished (or interrupted) build produced.

    ``points_local``/``intensity``: static map (local frame = map frame - ``origin``);
    ``dynamic_local``/``dynamic_intensity``: removed moving points; ``trajectory``:
    ``T_map_sensor`` per kept frame; ``trajectory_inputs``: the input of each pose;
    ``rows``: one dict per input frame (scores.csv); ``stats``: counts and timings."""

    points_local: np.ndarray
    intensity: np.ndarray
    dynamic_local: np.ndarray
    dynamic_intensity: np.ndarray
    origin: np.ndarray
    trajectory: Trajectory
    trajectory_inputs: np.ndarray
    rows: list[dict[str, Any]]
    stats: dict[str, Any]

    @property
    def skipped(self) -> list[dict[str, Any]]:
        """The rows of the skipped frames."""
        return [r for r in self.rows if r.get("status") == "skipped"]


class MapBuilder:
    """Incremental frame-to-map stitching (see the module docstring).

    Parameters
    ----------
    config
        The mapping config.
    origin
        The local origin in the map frame (float64); default the first pose rounded to 1 m.
    T_map_first
        The map-frame pose of the very first frame (identity: the first frame *is* the map frame).
    """

    def __init__(self, config: MappingConfig | None = None, *,
                 origin: Sequence[float] | None = None,
                 T_map_first: np.ndarray | None = None) -> None:
        self.config = config or MappingConfig()
        T0 = np.eye(4) if T_map_first is None else np.asarray(T_map_first, dtype=np.float64)
        if origin is None:
            # round so that tiles and voxels line up with whole metres
            origin = np.round(T0[:3, 3])
        self.origin = np.asarray(origin, dtype=np.float64).reshape(3)
        self.T_map_first = T0
        self.occupancy = VoxelOccupancy(self.config.voxel)
        self.aligner = FrameAligner(self.config)
        self.frame = 0                 # frames integrated (kept) — occupancy's clock
        self.frames_seen = 0
        self.rows: list[dict[str, Any]] = []
        self.stamps: list[int] = []
        self.poses: list[np.ndarray] = []   # T_local_sensor
        self.pose_inputs: list[int] = []
        self.segments: list[Segment] = []
        self.consecutive_failures = 0
        self.keyframes = 0
        self._pending: dict[str, Any] | None = None
        # the first input's start-up frames, kept for the bootstrap refinement
        self._boot: list[dict[str, Any]] | None = [] if self.config.bootstrap.frames > 1 else None
        self.timing = {"align_ms": 0.0, "integrate_ms": 0.0, "carve_ms": 0.0, "frame_ms": 0.0}
        self.crops = CropTally(CROP_FIELDS)
        self.median_range_m: float | None = None  # of the first frame (registration scale)

    # -- inputs ----------------------------------------------------------------------------
    def begin_input(self, init_T_map_sensor: np.ndarray | None = None,
                    mode: str | None = None) -> None:
        """Start the next input (station / bag): its first frame is registered from
        ``init_T_map_sensor`` ((4, 4), map frame; default the last pose so far)."""
        m = mode or self.config.sensor.mode
        seg_mode = "unknown" if m == "auto" else m
        init_local = None
        if init_T_map_sensor is not None:
            init_local = np.asarray(init_T_map_sensor, dtype=np.float64).copy()
            init_local[:3, 3] -= self.origin
        self.segments.append(Segment(len(self.segments), init_local, seg_mode))

    @property
    def _seg(self) -> Segment:
        if not self.segments:
            self.begin_input()
        return self.segments[-1]

    def _predict(self, seg: Segment, stamp_ns: int) -> tuple[np.ndarray, np.ndarray | None]:
        if self.poses:
            fallback = self.poses[-1]
        else:
            fallback = self.T_map_first.copy()
            fallback[:3, 3] -= self.origin
        return predict(seg, stamp_ns, fallback)

    def _row(self, scan: Scan, input_frame: int, **kw: Any) -> dict[str, Any]:
        row = {"frame": self.frames_seen, "input": self._seg.index, "input_frame": input_frame,
               "stamp_ns": int(scan.stamp_ns), "status": "", "reason": "", "keyframe": False,
               "points": len(scan)}
        row.update(kw)
        return row

    # -- frames ----------------------------------------------------------------------------
    def add_scan(self, scan: Scan, *, input_frame: int | None = None) -> dict[str, Any]:
        """Register one scan (sensor frame) and merge it; returns its scores row.

        Raises
        ------
        BuildMapAborted
            After ``gates.max_consecutive_failures`` skipped frames in a row.
        """
        t0 = time.perf_counter()
        cfg = self.config
        seg = self._seg
        if input_frame is None:
            input_frame = seg.frames
        seg.frames += 1
        crop = range_crop(scan.points_xyz, cfg.scan.min_range_m, cfg.scan.max_range_m,
                          cfg.scan.min_range_ratio)
        self.crops.add(crop, f"input {seg.index} frame {input_frame}")
        scan = scan.select(crop.keep) if not crop.keep.all() else scan
        row = self._row(scan, input_frame)
        row.update(crop_row(crop))
        try:
            if len(scan) < cfg.scan.min_points:
                return self._skip(row, f"{len(scan)} points in range [{crop.min_range_m:.3g}, "
                                       f"{cfg.scan.max_range_m:g}] m, need {cfg.scan.min_points}")
            if self.aligner.target is None:
                self._reference(scan, seg, row)
                return row
            return self._register(scan, seg, row)
        finally:
            row["frame_ms"] = (time.perf_counter() - t0) * 1e3
            self.timing["frame_ms"] += row["frame_ms"]
            self.rows.append(row)
            self.frames_seen += 1
            if (row["status"] == "skipped"
                    and self.consecutive_failures >= cfg.gates.max_consecutive_failures):
                raise BuildMapAborted(
                    f"{self.consecutive_failures} consecutive frames failed registration (last, "
                    f"input frame {input_frame}: {row['reason']})", self)

    def _skip(self, row: dict[str, Any], reason: str) -> dict[str, Any]:
        row["status"] = "skipped"
        row["reason"] = reason
        self.consecutive_failures += 1
        return row

    def _can_deskew(self, scan: Scan, seg: Segment) -> bool:
        return (self.config.deskew.enabled and seg.mode != "static"
                and scan.fields.get("time_offset_ns") is not None)

    def _deskewed(self, scan: Scan, twist: np.ndarray) -> np.ndarray:
        return deskew(scan.points_xyz, scan.fields["time_offset_ns"],
                      deskew_twist(twist, self.config.deskew.planar))

    def _reference(self, scan: Scan, seg: Segment, row: dict[str, Any]) -> None:
        """The very first frame: its pose defines the map. A possibly moving sensor's sweep
        cannot be de-skewed before its motion is known, so the frame is held back (registered
        against, not merged) until the next frame gives the velocity."""
        T = self._predict(seg, scan.stamp_ns)[0]
        row["reason"] = "reference frame"
        self._scale_to(float(np.median(np.linalg.norm(scan.points_xyz, axis=1))))
        if self._can_deskew(scan, seg):
            self.aligner.reset_target(voxel_centroids(to_local(scan.points_xyz, T),
                                                      self.config.voxel)[0])
            self._keep(scan, T, row, keyframe=True, pending=True, is_reference=True)
        else:
            self._keep(scan, T, row, keyframe=True)

    def _scale_to(self, median_range_m: float) -> None:
        """Scale the registration to the scene's size (:func:`scaled_to_scan`), once, at the
        first frame."""
        self.median_range_m = median_range_m
        scaled = scaled_to_scan(self.config, median_range_m)
        if scaled is not self.config:
            log.info("registration scaled to a median range of %.2f m: NDT cells of %.3g m",
                     median_range_m, scaled.ndt.resolution)
            self.config = scaled
            self.aligner = FrameAligner(scaled)

    def _align(self, pts: np.ndarray, T_init: np.ndarray, seg: Segment, *, coarse: bool,
               ground_first: bool = True, planar_from_structure: bool = False
               ) -> RegistrationResult:
        if seg.mode == "static":
            return self.aligner.align_static(pts, T_init, self.occupancy, self.frame)
        return self.aligner.align_moving(pts, T_init, coarse=coarse, ground_first=ground_first,
                                         planar_from_structure=planar_from_structure)

    def _pending_of(self, seg: Segment) -> dict[str, Any] | None:
        p = self._pending
        return p if p is not None and p["segment"] == seg.index else None

    def _register(self, scan: Scan, seg: Segment, row: dict[str, Any]) -> dict[str, Any]:
        T_pred, twist = self._predict(seg, scan.stamp_ns)
        pending = self._pending_of(seg)
        t_a = time.perf_counter()
        try:
            res, pts, twist = self._align_frame(scan, seg, T_pred, twist, pending)
        except RegistrationError as exc:
            row["align_ms"] = (time.perf_counter() - t_a) * 1e3
            return self._skip(row, str(exc))
        T = res.T_target_source
        if self.config.ground.enabled and seg.mode != "static" and usable(res):
            T_g = level_on_ground(pts, T, self._ground_reference(pending, twist),
                                  self.config.ground)
            row["ground_m"], row["ground_deg"] = pose_delta(T, T_g)
            T = T_g
        row["align_ms"] = (time.perf_counter() - t_a) * 1e3
        self.timing["align_ms"] += row["align_ms"]
        jump_m, jump_deg = pose_delta(T_pred, T)
        row.update(iterations=res.iterations, converged=res.converged, fitness=res.fitness,
                   nvtl=res.nvtl, transform_probability=res.transform_probability,
                   jump_m=jump_m, jump_deg=jump_deg, degenerate=res.degenerate)
        ref = seg.ref_T if seg.ref_T is not None else T_pred
        row["correction_m"], row["correction_deg"] = pose_delta(ref, T)
        reason = self._gate(res, seg, scan, pending, jump_m, jump_deg)
        if reason is not None:
            return self._skip(row, reason)
        if res.reason and not res.converged and res.reason.startswith("stalled"):
            row["reason"] = "accepted after a stalled line search (sub-mm final step)"
        if pending is not None:
            self._flush_pending(twist)
        hold = seg.kept == 0 and self._can_deskew(scan, seg)
        self._keep(scan, T, row, keyframe=(not hold) and is_keyframe(seg, T, self.config.keyframes),
                   pts_sensor=pts, pending=hold, is_reference=False)
        return row

    def _align_frame(self, scan: Scan, seg: Segment, T_pred: np.ndarray, twist: np.ndarray | None,
                     pending: dict[str, Any] | None
                     ) -> tuple[RegistrationResult, np.ndarray, np.ndarray | None]:
        """Align one frame from the prediction; returns the result, the de-skewed points and
        the twist they were de-skewed with. The motion the registration found de-skews the
        sweep better than the prediction did; while bootstrapping (no velocity yet) this
        iterates, re-de-skewing the held-back first frame as well."""
        dcfg = self.config.deskew
        can_deskew = self._can_deskew(scan, seg)
        pts = scan.points_xyz
        tw_used = None
        if can_deskew and twist is not None:
            tw_d = sweep_twist(seg, dcfg.window)
            tw_used = twist if tw_d is None else tw_d
            pts = self._deskewed(scan, tw_used)
        if not seg.last:
            return self.aligner.align_entry(pts, T_pred), pts, twist
        res = self._align(pts, T_pred, seg, coarse=self._coarse_needed(seg, pending),
                          planar_from_structure=self._structure_planar(pending))
        if not (can_deskew and usable(res)):
            return res, pts, twist
        dt = (scan.stamp_ns - seg.last[-1][0]) * 1e-9
        rounds = (dcfg.bootstrap_rounds if pending is not None else 1) if dcfg.refine else 0
        for _ in range(rounds if dt > 0 else 0):
            twist = sweep_twist(seg, dcfg.window, scan.stamp_ns, res.T_target_source)
            if pending is not None and pending["is_reference"]:
                self._reseed(pending, twist)
            pts = self._deskewed(scan, twist)
            if (pending is None and tw_used is not None
                    and deskew_shift(scan.points_xyz, scan.fields["time_offset_ns"], tw_used,
                                     twist, dcfg.planar) < dcfg.refine_min_shift_m):
                break  # the registration would see the same points to within the bound
            sp = self._structure_planar(pending)
            res2 = self._align(pts, res.T_target_source, seg, coarse=False,
                               ground_first=pending is not None or sp, planar_from_structure=sp)
            res2.iterations += res.iterations
            if not usable(res2):
                break
            res = res2
        return res, pts, twist

    def _coarse_needed(self, seg: Segment, pending: dict[str, Any] | None) -> bool:
        """Whether a moving sensor's frame runs the coarse NDT levels: unless the input's
        previous frame was kept within ``ndt.coarse_min_jump_m`` / ``_deg`` of its prediction
        (and the motion is known)."""
        n = self.config.ndt
        if pending is not None or n.coarse_min_jump_m is None or n.coarse_min_jump_deg is None:
            return True
        prev = self.rows[-1] if self.rows else None
        if (prev is None or prev["input"] != seg.index or prev["status"] != "kept"
                or "jump_m" not in prev):
            return True
        return not (prev["jump_m"] <= n.coarse_min_jump_m
                    and prev["jump_deg"] <= n.coarse_min_jump_deg)

    def _ground_reference(self, pending: dict[str, Any] | None,
                          twist: np.ndarray | None) -> VoxelOccupancy:
        """The ground a frame is levelled on: the map's, or — while the map is still only the
        held-back reference frame — that frame's, de-skewed with the motion just found (the
        one surface whose pose is exact; left unlevelled, the second frame's NDT pitch error
        would become the tilt of the whole map)."""
        if not (self.config.ground.on_reference and pending is not None
                and pending["is_reference"] and len(self.occupancy) == 0):
            return self.occupancy
        ref_occ = VoxelOccupancy(self.config.voxel)
        rs = pending["scan"]
        rp = rs.points_xyz
        if twist is not None and rs.fields.get("time_offset_ns") is not None:
            rp = self._deskewed(rs, twist)
        ref_occ.integrate(to_local(rp, pending["T"]), None, 0)
        return ref_occ

    def _gate(self, res: RegistrationResult, seg: Segment, scan: Scan,
              pending: dict[str, Any] | None, jump_m: float, jump_deg: float) -> str | None:
        """Why a registered frame is skipped (None: it passes the health gates)."""
        g = self.config.gates
        if res.hit_max_iterations:
            return f"hit the iteration cap ({self.config.ndt.max_iterations}) without converging"
        if not usable(res):
            return res.reason or "NDT did not converge"
        if res.nvtl_ratio < g.min_nvtl_ratio:
            return (f"NVTL {res.nvtl:.3f} is {res.nvtl_ratio:.2f} of its maximum, "
                    f"below gates.min_nvtl_ratio {g.min_nvtl_ratio}")
        fit_ratio = getattr(res, "fit_ratio", 1.0)
        if fit_ratio < g.min_fit_ratio:
            return (f"only {100 * fit_ratio:.0f}% of the matched points fit their "
                    f"NDT cell (gates.min_fit_ratio {100 * g.min_fit_ratio:.0f}%)")
        static = seg.mode == "static"
        max_m = g.static_max_jump_m if static else g.max_jump_m
        max_deg = g.static_max_jump_deg if static else g.max_jump_deg
        if pending is not None:
            # no velocity was known: the jump is measured against the first frame's motion,
            # which the gate cannot bound; only the speed limit applies
            max_m = max(max_m, g.max_speed_mps * (scan.stamp_ns - seg.last[-1][0]) * 1e-9)
        if jump_m > max_m or jump_deg > max_deg:
            return (f"jump of {jump_m:.2f} m / {jump_deg:.2f} deg from the "
                    f"prediction exceeds {max_m:g} m / {max_deg:g} deg")
        return None

    def _structure_planar(self, pending: dict[str, Any] | None) -> bool:
        sp = self.config.ndt.structure_planar
        return sp == "always" or (sp == "bootstrap" and pending is not None
                                  and bool(pending["is_reference"]))

    def _reseed(self, pending: dict[str, Any], twist: np.ndarray) -> None:
        """Rebuild the NDT target from the de-skewed reference frame (the only frame in it)."""
        pts = self._deskewed(pending["scan"], twist)
        self.aligner.reset_target(voxel_centroids(to_local(pts, pending["T"]), self.config.voxel)[0])

    def _flush_pending(self, twist: np.ndarray | None) -> None:
        """Merge the held-back first frame of a segment now that its motion is known."""
        p = self._pending
        self._pending = None
        if p is None:
            return
        scan, T = p["scan"], p["T"]
        pts = scan.points_xyz
        if twist is not None and scan.fields.get("time_offset_ns") is not None:
            pts = self._deskewed(scan, twist)
        if p["is_reference"]:
            if twist is not None:
                self._reseed(p, twist)
        elif twist is not None:
            try:  # its pose came from a smeared sweep: polish it de-skewed
                res = self._align(pts, T, self.segments[p["segment"]], coarse=False)
                if usable(res) and pose_delta(T, res.T_target_source)[0] < self.config.gates.max_jump_m:
                    T = res.T_target_source
                    self.poses[p["pose_index"]] = T.copy()
            except RegistrationError:
                pass
        self._merge(scan, pts, T, p["frame"], keyframe=not p["is_reference"])

    def _integrate(self, scan: Scan, pts_sensor: np.ndarray, T: np.ndarray, frame: int) -> np.ndarray:
        """Points of a registered frame into the occupancy (and carved with it); returns them
        in the local frame."""
        dyn = self.config.dynamic
        t_i = time.perf_counter()
        local = to_local(pts_sensor, T)
        self.occupancy.integrate(local, scan.fields.get("intensity"), frame)
        t_c = time.perf_counter()
        if dyn.enabled and frame % max(dyn.carve_every, 1) == 0:
            self.occupancy.carve(pts_sensor, T, frame, dyn)
        self.timing["integrate_ms"] += (t_c - t_i) * 1e3
        self.timing["carve_ms"] += (time.perf_counter() - t_c) * 1e3
        return local

    def _merge(self, scan: Scan, pts_sensor: np.ndarray, T: np.ndarray, frame: int, *,
               keyframe: bool) -> None:
        """A registered frame into the occupancy, and into the NDT target if a keyframe."""
        local = self._integrate(scan, pts_sensor, T, frame)
        if keyframe:
            self.aligner.add_keyframe(local)

    def _keep(self, scan: Scan, T: np.ndarray, row: dict[str, Any], *, keyframe: bool,
              pts_sensor: np.ndarray | None = None, pending: bool = False,
              is_reference: bool = False) -> None:
        seg = self._seg
        if pending:
            self._pending = {"scan": scan, "T": T.copy(), "frame": self.frame,
                             "segment": seg.index, "is_reference": is_reference,
                             "pose_index": len(self.poses)}
        else:
            self._merge(scan, scan.points_xyz if pts_sensor is None else pts_sensor, T,
                        self.frame, keyframe=keyframe)
        if keyframe:
            seg.kf_T = T.copy()
            if seg.mode != "moving":
                seg.static_kf += 1
            self.keyframes += 1
        row["keyframe"] = bool(keyframe)
        row["status"] = "kept"
        self.consecutive_failures = 0
        if seg.ref_T is None:
            seg.ref_T = T.copy()
        seg.last = (seg.last + [(int(scan.stamp_ns), T.copy())])[-max(2, self.config.deskew.window):]
        seg.kept += 1
        self.frame += 1
        self.stamps.append(int(scan.stamp_ns))
        self.poses.append(T.copy())
        self.pose_inputs.append(seg.index)
        decide_mode(seg, self.poses, self.pose_inputs, self.config.sensor)
        self._collect_start_up(scan, seg, keyframe)

    def _collect_start_up(self, scan: Scan, seg: Segment, keyframe: bool) -> None:
        """Keep the first moving input's start-up frames until the bootstrap refinement runs."""
        if self._boot is None:
            return
        if (seg.index != 0 or seg.mode == "static"
                or scan.fields.get("time_offset_ns") is None or not self.config.deskew.enabled):
            self._boot = None
            return
        self._boot.append({"scan": scan, "pose_index": len(self.poses) - 1,
                           "keyframe": bool(keyframe), "frame": self.frame - 1})
        if len(self._boot) >= self.config.bootstrap.frames:
            from v2imap.maps.mapping.bootstrap import refine_start_up

            boot, self._boot = self._boot, None
            refine_start_up(self, seg, boot)

    # -- results ---------------------------------------------------------------------------
    def static_sensor_voxels(self) -> bool:
        """Whether every input is a static sensor (the occupancy's static classification)."""
        return bool(self.segments) and all(s.mode == "static" for s in self.segments)

    def finish(self) -> None:
        """Merge a first frame still held back (an input that ended after one frame)."""
        if self._pending is not None:
            self._flush_pending(None)

    def result(self) -> MapResult:
        """The map so far: static voxels' centroids, the dynamic rest, the trajectory (a
        first frame still held back for de-skewing is not in it until :meth:`finish`)."""
        occ = self.occupancy
        keep = occ.classify(self.config.dynamic, frames_done=self.frame,
                            static_sensor=self.static_sensor_voxels())
        cen = occ.centroids()
        inten = occ.mean_intensity().astype(np.float32)
        poses = np.array(self.poses).reshape(-1, 4, 4)
        T_map = poses.copy()
        T_map[:, :3, 3] += self.origin
        kept = sum(1 for r in self.rows if r["status"] == "kept")
        stats = {
            "frames": len(self.rows), "kept": kept, "skipped": len(self.rows) - kept,
            "keyframes": self.keyframes, "map_points": int(keep.sum()),
            "dynamic_points": int((~keep).sum()), "voxels": len(occ),
            "occupancy_bytes": occ.nbytes,
            "modes": [s.mode for s in self.segments],
            "timing_ms_total": dict(self.timing),
            "filters": self.crops.summary(),
        }
        return MapResult(points_local=cen[keep], intensity=inten[keep], dynamic_local=cen[~keep],
                         dynamic_intensity=inten[~keep], origin=self.origin.copy(),
                         trajectory=Trajectory(np.array(self.stamps, dtype=np.int64), T_map),
                         trajectory_inputs=np.array(self.pose_inputs, dtype=np.int64),
                         rows=list(self.rows), stats=stats)

    # -- checkpoint ------------------------------------------------------------------------
    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, json-able meta) that :meth:`from_state` restores exactly."""
        from v2imap.maps.mapping.checkpoint import builder_state

        return builder_state(self)

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any],
                   config: MappingConfig) -> MapBuilder:
        """The builder :meth:`state` captured, continuing with ``config``."""
        from v2imap.maps.mapping.checkpoint import restore_builder

        return restore_builder(cls(config, origin=meta["origin"],
                                   T_map_first=np.array(meta["T_map_first"])), arrays, meta)


def build_map(inputs: Sequence[Iterable[Scan]], config: MappingConfig | None = None, *,
              inits: Sequence[np.ndarray | None] | None = None,
              origin: Sequence[float] | None = None) -> MapResult:
    """Stitch every scan of every input into one map (in memory, no files).

    Parameters
    ----------
    inputs
        Per input, its scans in time order (sensor frame).
    config
        The mapping config (default :class:`MappingConfig`).
    inits
        ``inits[i]``: (4, 4) map-frame pose of input i's first frame (``inits[0]``
        georeferences the map); None = identity / the previous input's last pose.
    origin
        The map's local origin (default: the first pose rounded to 1 m).
    """
    inits = list(inits or [])
    inits += [None] * (len(inputs) - len(inits))
    b = MapBuilder(config, origin=origin, T_map_first=inits[0] if inits else None)
    for k, scans in enumerate(inputs):
        b.begin_input(inits[k] if k > 0 else None)
        for scan in scans:
            b.add_scan(scan)
    b.finish()
    return b.result()
