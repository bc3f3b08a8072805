"""The start of a track: probation of a global start, and the joint estimate of the first
velocity and the first two poses.

The first sweep cannot be deskewed (no velocity yet); when the second one is tracked, the
velocity and both poses are estimated jointly (deskew with the velocity between the two
poses, re-align both, repeat; the first guess is planar forward motion) and the first frame's
result is revised in place. A global start is on probation for ``start.probation_frames``
frames: if one of them fails the gates, or its first motion is not one a car can make, the
start's frames lose their pose (``uninitialized``, "start rejected") and the global search
runs again — a wrong start that scored well on one sweep rarely keeps tracking.

A wrong start that does keep tracking (NDT holds a wrong place that fits a few structures, or
a copy of the scene under a symmetry of the layout) is caught by the confirmation over the
next ``start.motion_frames`` frames: the vehicle's own scan-to-scan odometry, which never
sees the map, must agree with the motion the map track implies, and at the end of the window
the global search, run again on a view from metres further on, must not find a place that
scores clearly better than the tracked pose.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from v2imap.core.geometry import invert_T, log_se3, rotation_angle_deg
from v2imap.core.scan import Scan
from v2imap.maps import ndt, voxel_filter
from v2imap.maps.localization.prepared_scan import prepare_scan, scan_crop
from v2imap.maps.localization.results import FrameResult

if TYPE_CHECKING:
    from v2imap.maps.localization.localizer import Localizer
    from v2imap.maps.localization.prepared_scan import PreparedScan

__all__ = ["StartUp"]

log = logging.getLogger(__name__)

_REVISED = ("T_map_lidar", "nvtl", "transform_probability", "fitness", "iterations",
            "converged", "degenerate", "covariance", "std_xyz_m", "std_rpy_deg")


class StartUp:
    """The frames of the current start and what is still to settle about them.

    Parameters
    ----------
    loc
        The localizer whose start this is (its matcher, gates and motion belief are used).
    """

    def __init__(self, loc: Localizer) -> None:
        self.loc = loc
        self.probation = 0                          # frames left to confirm a global start
        self.frames: list[FrameResult] = []         # the frames since that start
        self.pending: tuple[Scan, FrameResult] | None = None   # first sweep, to deskew later
        self.odometry = _Odometry()                 # the start's own motion, scan to scan
        self.motion_left = 0                        # frames left to confirm it by motion
        self.place_retries = 0                      # views the place search trusted nothing on
        self.strikes = 0                            # consecutive frames the motion disagrees

    def begin(self, fr: FrameResult, scan: Scan | None, *, global_start: bool) -> None:
        """A start at frame ``fr`` (from ``scan``, kept for its deskew once a velocity is known)."""
        o = self.loc.config.start
        self.probation = o.probation_frames if global_start else 0
        self.motion_left = o.motion_frames if global_start and scan is not None else 0
        self.odometry = _Odometry()
        self.place_retries = 0
        self.strikes = 0
        if self.motion_left:
            self.odometry.start(self._odometry_points(scan))
            self.odometry.base = fr
        self.frames = [fr]
        if (scan is not None and scan.fields.get("time_offset_ns") is not None
                and self.loc.config.scan.deskew):
            self.pending = (scan, fr)

    def reject(self, why: str) -> None:
        """A global start whose next frames do not track cleanly was wrong (or too weak to
        build on): its frames lose their pose and the localizer starts over."""
        for f in self.frames:
            f.state, f.source = "uninitialized", "global"
            f.T_map_lidar = np.full((4, 4), np.nan)
            f.reason = (f.reason + "; " if f.reason else "") + f"start rejected: {why}"
        self.frames = []
        self.probation = 0
        self.motion_left = 0
        self.strikes = 0
        self.odometry = _Odometry()
        self.pending = None
        self.loc.restart()

    def finish(self) -> None:
        """The input ended inside the confirmation window: the start's frames keep their
        pose, flagged as not confirmed."""
        if self.motion_left > 0:
            for f in self.frames:
                if f.has_pose:
                    f.reason = ((f.reason + "; " if f.reason else "")
                                + "start not confirmed (the input ended within "
                                f"{self.loc.config.start.motion_frames} frames of it)")
            self.motion_left = 0

    # -- confirmation by the vehicle's own motion -------------------------------------------
    def _odometry_points(self, scan: Scan) -> np.ndarray:
        """The sweep as the odometry uses it: cropped and downsampled, never deskewed (both
        sweeps of a pair are smeared alike by the same motion, so their increment is not)."""
        cfg = self.loc.config
        pts = np.asarray(scan.points_xyz, float).reshape(-1, 3)
        pts = pts[scan_crop(pts, cfg).keep]
        return voxel_filter.voxel_centroids(pts, cfg.scan.voxel) if len(pts) else pts

    def confirm_motion(self, scan: Scan | None, prep: PreparedScan | None, fr: FrameResult) -> bool:
        """One more frame of a global start under the motion check: the scan-to-scan
        odometry since the start against the motion the map track implies.

        A wrong place that NDT holds (a sparse part of the map that fits a few structures)
        moves with the map, not with the car: it stands still or slides while the sweeps say
        the car drove a metre per frame. The odometry never sees the map, so a track that
        the map pulls away from the car's motion cannot agree with it. Frames without a
        pose (lost), or whose sweep cannot be aligned to the previous one, are counted but
        not compared; the odometry starts again from such a frame.

        Returns
        -------
        bool
            False when the start was rejected (the caller searches again on this frame).
        """
        if self.motion_left <= 0 or not self.frames:
            return True
        if fr is not self.frames[-1]:
            self.frames.append(fr)      # a rejected start takes all of its frames with it
        odo = self.odometry
        pts = None if scan is None else self._odometry_points(scan)
        if pts is None or not fr.has_pose or not odo.step(pts):
            # no increment for this frame (an open place the sweeps barely overlap in, a
            # dropped sweep): the odometry starts again from this frame
            log.debug("start motion check frame %d: odometry restarts (%s)", fr.index,
                      odo.why if pts is not None else "no sweep")
            self.odometry = _Odometry()
            if pts is not None and fr.has_pose:
                self.odometry.start(pts)
                self.odometry.base = fr
            return self._count_down(prep, fr)
        if fr.state not in ("tracking", "recovered") or odo.base is None:
            return self._count_down(prep, fr)
        o = self.loc.config.start
        T_track = invert_T(odo.base.T_map_lidar) @ fr.T_map_lidar
        D = invert_T(odo.T) @ T_track
        dist = float(np.linalg.norm(odo.T[:3, 3]))
        err_m = float(np.linalg.norm(D[:3, 3]))
        err_deg = rotation_angle_deg(D)
        sigma = float(np.sqrt(max(0.0, np.linalg.eigvalsh(odo.cov_t).max())))
        tol_m = o.motion_tol_m + o.motion_tol_ratio * dist + 3.0 * sigma
        log.debug("start motion check frame %d: odometry %.2f m, track %.2f m, disagreement "
                  "%.2f m / %.2f deg (tolerance %.2f m, odometry sigma %.3f m)", fr.index, dist,
                  float(np.linalg.norm(T_track[:3, 3])), err_m, err_deg, tol_m, sigma)
        excess = max(err_m / tol_m, err_deg / o.motion_tol_deg)
        # One tracked frame can be off on its own (a glitch the next frame corrects): a
        # disagreement must persist over two frames, unless it is gross.
        self.strikes = self.strikes + 1 if excess > 1.0 else 0
        if self.strikes >= 2 or excess > 2.0:
            self.reject(f"the map track moved {float(np.linalg.norm(T_track[:3, 3])):.2f} m, "
                        f"the vehicle's own odometry {dist:.2f} m (disagreement {err_m:.2f} m / "
                        f"{err_deg:.1f}° > {tol_m:.2f} m / {o.motion_tol_deg}°)")
            return False
        if self.strikes and self.motion_left == 1:
            return True     # the last frame of the window disagrees: one more decides
        return self._count_down(prep, fr)

    def _count_down(self, prep: PreparedScan | None, fr: FrameResult) -> bool:
        """One frame of the window done; the place check on its last frame."""
        self.motion_left -= 1
        if self.motion_left == 0 and prep is not None and fr.has_pose:
            return self._confirm_place(prep, fr)
        return True

    def _confirm_place(self, prep: PreparedScan, fr: FrameResult) -> bool:
        """The place seen again: the global search on the last frame of the window (a view
        from metres further on) must find the tracked pose, or nothing it trusts. A copy of
        the scene under a symmetry of the layout (an arm of the intersection rotated onto
        another) moves exactly like the car, so the motion alone cannot reject it.

        Returns
        -------
        bool
            False when the start was rejected (the caller searches again on this frame).
        """
        loc = self.loc
        hyps = loc.search(prep)
        best, why = loc.searcher.pick(hyps, fr.stamp_ns, global_=True)
        if best is None:
            # nothing the search trusts on this view: look again on the next frames; a start
            # that passed the motion check and no view contradicts stands
            log.debug("start place check frame %d: no winner (%s)", fr.index, why)
            if self.place_retries < self.loc.config.start.place_retries:
                self.place_retries += 1
                self.motion_left = 1
            return True
        d = float(np.linalg.norm(best.T_map_lidar[:3, 3] - fr.T_map_lidar[:3, 3]))
        a = rotation_angle_deg(invert_T(best.T_map_lidar) @ fr.T_map_lidar)
        if d <= 1.0 and a <= 3.0:
            log.debug("start place check frame %d: the search finds the track (%.2f m / %.1f deg)",
                      fr.index, d, a)
            return True
        # Another place won the search on this view: it refutes the track only if it also
        # scores clearly better than the tracked pose does (the search keeps a few
        # hypotheses and need not have tried the track's).
        tracked = loc.matcher.rank(prep.nonground_xyz, fr.T_map_lidar)
        ratio = loc.config.search.ambiguity_ratio
        log.debug("start place check frame %d: search winner %.2f m / %.1f deg from the track, "
                  "scores %.3f vs the track's %.3f", fr.index, d, a, best.rank_score, tracked)
        if not best.rank_score > ratio * tracked:
            return True
        self.reject(f"searched again at frame {fr.index}, a place {d:.1f} m / {a:.0f}° away "
                    f"scores {best.rank_score:.3f} > {ratio} x the tracked pose's {tracked:.3f}")
        return False

    def deskew_first_frames(self, scan: Scan, fr: FrameResult, velocity_before: np.ndarray | None) -> bool:
        """Once the first velocity is known (frame ``fr`` just established it), deskew this
        sweep (and the first one, revised in place) and align again.

        Returns
        -------
        bool
            False when the start was rejected (its first motion is not a car's): the caller
            searches again on this frame.
        """
        loc = self.loc
        m = loc.motion
        if not (loc.config.scan.deskew and scan.fields.get("time_offset_ns") is not None
                and velocity_before is None and m.velocity is not None
                and fr.state in ("tracking", "recovered")):
            return True
        if self.pending is not None:
            self._joint_first_velocity(scan, fr)
            implausible = self._implausible_motion()
            if implausible:
                self.reject(implausible)
                return False
        else:
            self.redo_with_deskew(scan, fr)
            m.history = [(fr.stamp_ns, fr.T_map_lidar)]
        m.T_last = m.T_fix = fr.T_map_lidar
        return True

    def _joint_first_velocity(self, scan: Scan, fr: FrameResult) -> None:
        """Velocity and both first poses jointly: deskew with the velocity between the two
        poses, re-align both, repeat until the velocity settles (the un-deskewed first
        estimates are biased differently)."""
        s0, f0 = self.pending
        m = self.loc.motion
        forward = self.loc.config.start.forward_motion
        # Start from the motion a car can make (along the LiDAR's x axis, turning about z):
        # the un-deskewed pair often implies a sideways slide, and iterating from there can
        # settle on a self-consistent wrong pair.
        if forward:
            m.velocity = m.velocity * np.array([1.0, 0, 0, 0, 0, 1.0])
        for _ in range(4):
            self.redo_with_deskew(s0, f0)
            self.redo_with_deskew(scan, fr)
            dt = (fr.stamp_ns - f0.stamp_ns) * 1e-9
            v = log_se3(invert_T(f0.T_map_lidar) @ fr.T_map_lidar) / max(dt, 1e-6)
            if forward:
                v = v * np.array([1.0, 1.0, 0, 0, 0, 1.0])  # a car does not climb or roll in 0.1 s
            change = float(np.linalg.norm(v[:3] - m.velocity[:3]))
            m.velocity = v
            if change < 0.05:
                break
        m.history = [(f0.stamp_ns, f0.T_map_lidar), (fr.stamp_ns, fr.T_map_lidar)]
        self.pending = None

    def _implausible_motion(self) -> str:
        """Why the first velocity of a global start is not a car's (empty if it is one)."""
        o = self.loc.config.start
        v = self.loc.motion.velocity
        if not (o.forward_motion and self.probation > 0 and v is not None):
            return ""
        side, a_lat = abs(float(v[1])), abs(float(v[0] * v[5]))
        if side > o.max_side_mps:
            return f"first motion slides sideways at {side:.1f} m/s > {o.max_side_mps}"
        if a_lat > o.max_lateral_accel:
            return (f"first motion turns at {a_lat:.1f} m/s² lateral acceleration > "
                    f"{o.max_lateral_accel}")
        return ""

    def redo_with_deskew(self, scan: Scan, fr: FrameResult) -> None:
        """Deskew ``scan`` with the current velocity, align it again from ``fr``'s pose and,
        if the result passes the gates, revise ``fr`` in place."""
        loc = self.loc
        cfg = loc.config
        prep = prepare_scan(scan.points_xyz, cfg, loc.rng, time_offset_ns=scan.fields.get("time_offset_ns"),
                            velocity=loc.motion.velocity)
        if len(prep.points_xyz) < cfg.scan.min_points // 4:
            return
        res = loc.matcher.align(prep.points_xyz, fr.T_map_lidar, search=True)
        if loc.gates.check(res, None, fr.stamp_ns, check_jump=False):
            return
        new = FrameResult.from_registration(
            fr.index, fr.stamp_ns, loc.matcher.refine(prep.points_xyz, res.T_target_source),
            fr.state, fr.source, fr.reason, res, None, loc.motion.cov)
        for name in _REVISED:
            setattr(fr, name, getattr(new, name))
        if "re-aligned after deskew" not in fr.reason:
            fr.reason = (fr.reason + "; " if fr.reason else "") + "re-aligned after deskew"


#: the engine's reasons for stopping at the optimum without meeting its step tolerances
_AT_OPTIMUM = ("stalled:", "the line search found no better pose")


class _Odometry:
    """Scan-to-scan NDT of the vehicle's own sweeps (each aligned to the one before, started
    from the previous increment), composed since the start: ``T`` (4,4, the start sweep's
    frame) and the accumulated translational covariance ``cov_t`` (3,3) of its Hessians."""

    def __init__(self) -> None:
        self.prev: ndt.NdtMap | None = None
        self.T = np.eye(4)
        self.last = np.eye(4)
        self.cov_t = np.zeros((3, 3))
        self.why = ""
        self.base: FrameResult | None = None    # the frame the composed increments start at
        # the register command's model for a scan pair; its plausibility floors relaxed (a
        # sweep in an open place overlaps the previous one's voxels at under 10 %: the
        # Hessian's covariance says how well the increment is known instead)
        self.options = replace(ndt.NdtConfig(), min_overlap=0.05, min_fit_ratio=0.0,
                               min_nvtl_ratio=0.05)

    def _target(self, pts: np.ndarray) -> ndt.NdtMap | None:
        if len(pts) < ndt.MIN_SOURCE_POINTS * 10:
            return None
        m = ndt.NdtMap.build(pts, self.options.resolution, viewpoint=(0.0, 0.0, 0.0),
                             overlapping_grids=self.options.overlapping_grids)
        m.prepare(self.options)
        return m

    def start(self, pts: np.ndarray) -> None:
        self.prev = self._target(pts)

    def step(self, pts: np.ndarray) -> bool:
        """Add the next sweep; False when it cannot be aligned to the previous one."""
        if self.prev is None or len(pts) < ndt.MIN_SOURCE_POINTS * 10:
            self.why = "too few points"
            return False
        res = ndt.ndt_align(pts, self.prev, init_T_target_source=self.last, options=self.options)
        cov = np.asarray(res.covariance, float)
        # a stalled line search sits at the optimum to millimetres (the score of a sparse
        # sweep is not smooth there): an increment as good as a converged one
        settled = res.converged or res.reason.startswith(_AT_OPTIMUM)
        if not settled or cov.shape != (6, 6) or not np.isfinite(cov).all():
            self.why = res.reason or "no covariance"
            return False
        R = self.T[:3, :3]
        self.cov_t = self.cov_t + R @ cov[:3, :3] @ R.T
        self.last = res.T_target_source
        self.T = self.T @ self.last
        self.prev = self._target(pts)
        return self.prev is not None
