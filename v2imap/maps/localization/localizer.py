"""The frame-by-frame localizer: the state machine that starts (global search or a given
pose), tracks with NDT under the health gates, recovers (local search, then global) and
bridges dropped frames, and :func:`localize_scans` over a sequence.

Per frame: prediction (:mod:`.motion`), NDT from the prediction (:mod:`.matcher`), the gates
(:mod:`.gates`); a failure is a suspected divergence, answered by a local multi-hypothesis
search around the prediction and, after ``recovery.global_after`` failed frames, the global
search (:mod:`.search`). A frame that cannot be fixed gets the prediction and the state
``lost``; a dropped or empty frame is bridged by the prediction (``bridged``) with a growing
covariance.

Attitude: NDT's roll and pitch are its noisiest axes on a sparse roadside map. A car's
roll/pitch rates are ~0 over the velocity window, so the motion estimate keeps only its yaw
rate (``tracking.planar_rates``) and the tracked roll and pitch are blended with the
prediction (``tracking.attitude_gain``, a first-order low-pass). A frame that fails only the
relative NVTL floor (the view got poorer) while the local search lands next to the
prediction is re-verified and keeps tracking from the search's pose.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from v2imap.core.errors import InputError, UsageError
from v2imap.core.geometry import exp_se3, invert_T, log_se3
from v2imap.core.scan import Scan
from v2imap.core.trajectory import Trajectory
from v2imap.maps.localization._geometry import close
from v2imap.maps.localization.config import LocalizeConfig
from v2imap.maps.localization.gates import HealthGates
from v2imap.maps.localization.localization_map import LocalizationMap
from v2imap.maps.localization.matcher import NdtMatcher
from v2imap.maps.localization.motion import MotionModel
from v2imap.maps.localization.prepared_scan import PreparedScan, prepare_scan
from v2imap.maps.localization.results import FrameResult, Hypothesis, LocalizationResult
from v2imap.maps.localization.search import PoseSearch
from v2imap.maps.localization.startup import StartUp

__all__ = ["Localizer", "localize_scans"]

_NAN_POSE = np.full((4, 4), np.nan)


def _rank_key(h: Hypothesis) -> float:
    return -h.rank_score if np.isfinite(h.rank_score) else np.inf


class Localizer:
    """Frame-by-frame localizer. Feed scans (or ``None`` for a dropped frame) in stamp order
    with :meth:`process`; each call returns that frame's :class:`FrameResult`.

    Parameters
    ----------
    lmap
        The localization map.
    config
        The localizer's config (default: the one the map was built with).
    init_T_map_lidar
        A rough first pose (4,4); None: the global search finds it.
    prior
        Odometry / GNSS trajectory (any frame) whose increments predict the motion.
    prior_T_body_lidar
        The lidar in the prior's body frame (4,4); identity when None.
    """

    def __init__(self, lmap: LocalizationMap, config: LocalizeConfig | None = None, *,
                 init_T_map_lidar: np.ndarray | None = None, prior: Trajectory | None = None,
                 prior_T_body_lidar: np.ndarray | None = None) -> None:
        self.map = lmap
        self.config = config or lmap.config
        self.init_T = None if init_T_map_lidar is None else np.asarray(init_T_map_lidar, float)
        self.rng = np.random.default_rng(self.config.seed)
        self.index = 0
        self.initialized = False
        self.failures = 0
        # the last scan prepared and the velocity it was deskewed with (for _deskew_again)
        self._deskewed: tuple[Scan | None, np.ndarray | None] = (None, None)
        self.motion = MotionModel(self.config.tracking, prior, prior_T_body_lidar)
        self.gates = HealthGates(self.config.gates)
        self.matcher = NdtMatcher(lmap.ndt_map, self.config.ndt)
        self.searcher = PoseSearch(lmap, self.config, self.matcher, self.gates)
        self.startup = StartUp(self)

    # -- what callers read and drive ------------------------------------------------------
    @property
    def velocity(self) -> np.ndarray | None:
        """The body-frame twist (6,) per second, or None before it is known."""
        return self.motion.velocity

    @property
    def probation(self) -> int:
        """Frames left to confirm a global start."""
        return self.startup.probation

    def predict(self, stamp_ns: int) -> np.ndarray | None:
        """``T_map_lidar`` predicted at ``stamp_ns`` (None before the first pose)."""
        return self.motion.predict(stamp_ns)

    def perturb(self, T_delta: np.ndarray) -> None:
        """Kidnap injection for tests and benchmarks: the localizer's belief is moved by
        ``T_delta`` (right-multiplied, lidar frame) without it being told."""
        self.motion.perturb(T_delta)

    def search(self, prep: PreparedScan, *, centre_T: np.ndarray | None = None,
               radius: float | None = None, yaw_half_deg: float | None = None) -> list[Hypothesis]:
        """Hypotheses ranked best first (:meth:`PoseSearch.search`)."""
        return self.searcher.search(prep, centre_T=centre_T, radius=radius, yaw_half_deg=yaw_half_deg)

    def find_pose(self, points_xyz: np.ndarray, *, centre_T: np.ndarray | None = None,
                  radius: float | None = None, yaw_half_deg: float | None = None
                  ) -> tuple[Hypothesis | None, str, list[Hypothesis]]:
        """One-shot pose search for a single scan (no tracking state is changed): the winning
        hypothesis (or None), why there is none, and every aligned hypothesis."""
        prep = prepare_scan(points_xyz, self.config, self.rng)
        hyps = self.search(prep, centre_T=centre_T, radius=radius, yaw_half_deg=yaw_half_deg)
        best, why = self.searcher.pick(hyps, 0, global_=centre_T is None)
        return best, why, hyps

    def restart(self) -> None:
        """Forget the start: the next frame searches again."""
        self.initialized = False
        self.failures = 0
        self.motion.reset()
        self.gates.nvtl_history = []

    # -- main entry -------------------------------------------------------------------------
    def process(self, scan: Scan | None, stamp_ns: int | None = None) -> FrameResult:
        """Localize one frame (``None``: dropped; then ``stamp_ns`` is its stamp)."""
        t0 = time.perf_counter()
        stamp = int(scan.stamp_ns if stamp_ns is None and scan is not None else stamp_ns or 0)
        idx = self.index
        self.index += 1
        prep = self._prepare(scan)
        if prep is None:
            pts = None if scan is None else scan.points_xyz
            fr = self._bridge(idx, stamp, "dropped frame" if scan is None else
                              f"empty frame ({0 if pts is None else len(pts)} points)")
            if self.startup.motion_left > 0 and fr.has_pose:
                self.startup.frames.append(fr)   # bridged from a start still to be confirmed
        elif not self.initialized:
            fr = self._initialize(idx, stamp, prep, scan)
        else:
            velocity_before = self.motion.velocity
            fr = self._track(idx, stamp, prep)
            if (fr is None or not self.startup.deskew_first_frames(scan, fr, velocity_before)
                    or not self.startup.confirm_motion(scan, prep, fr)):
                # The global start was rejected: search again on this frame.
                fr = self._initialize(idx, stamp, prep, scan)
        fr.time_ms = (time.perf_counter() - t0) * 1e3
        if prep is not None:
            fr.n_points = len(prep.points_xyz)
        return fr

    def _prepare(self, scan: Scan | None) -> PreparedScan | None:
        """The prepared scan, or None for a dropped or (nearly) empty frame."""
        o = self.config.scan
        if scan is None or len(scan.points_xyz) < o.min_points:
            return None
        velocity = self.motion.velocity_at(scan.stamp_ns) if self.initialized else None
        prep = prepare_scan(scan.points_xyz, self.config, self.rng,
                            time_offset_ns=scan.fields.get("time_offset_ns"), velocity=velocity)
        self._deskewed = (scan, velocity)
        return None if len(prep.points_xyz) < o.min_points // 4 else prep

    # -- states -----------------------------------------------------------------------------
    def _result(self, idx: int, stamp: int, T: np.ndarray, state: str, source: str, reason: str,
                res, T_pred: np.ndarray | None) -> FrameResult:
        extra = self.motion.consistency_cov() if state in ("tracking", "recovered") else None
        return FrameResult.from_registration(idx, stamp, T, state, source, reason, res, T_pred,
                                             self.motion.cov, extra_cov=extra)

    def _accept(self, T: np.ndarray, stamp: int, res, *, update_velocity: bool) -> None:
        self.motion.accept(T, stamp, None if res is None else res.covariance,
                           update_velocity=update_velocity)
        self.failures = 0
        if res is not None:
            self.gates.record(float(res.nvtl))

    def _smooth_attitude(self, T_pred: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Roll and pitch of a car change slowly, and NDT's are its noisiest axes on a sparse
        roadside map: blend them with the prediction (yaw and position stay NDT's)."""
        gain = self.config.tracking.attitude_gain
        if gain >= 1.0:
            return T
        d = log_se3(invert_T(T_pred) @ T)
        d[3:5] *= gain
        return T_pred @ exp_se3(d)

    def _bridge(self, idx: int, stamp: int, why: str) -> FrameResult:
        T = self.motion.predict(stamp)
        if T is None:
            return FrameResult(idx, stamp, _NAN_POSE.copy(), "uninitialized", "none", why)
        since = self.motion.since_fix(stamp)
        self.motion.coast(T, stamp)
        state = "bridged" if since <= self.config.tracking.max_bridge_s else "lost"
        return self._result(idx, stamp, T, state, "prediction", why, None, T)

    def _initialize(self, idx: int, stamp: int, prep: PreparedScan, scan: Scan | None) -> FrameResult:
        if self.init_T is not None:
            # The given pose is one hypothesis among those of a local search around it (a
            # rough initial pose or GNSS fix converges to the nearest NDT optimum, not always
            # the right one).
            rec = self.config.recovery
            res = self.matcher.align(prep.points_xyz, self.init_T, search=True)
            direct = Hypothesis(res.T_target_source, float("nan"), float("nan"), res)
            direct.rank_score = self.matcher.rank(prep.nonground_xyz, direct.T_map_lidar)
            hyps = self.search(prep, centre_T=self.init_T, radius=rec.local_radius_m,
                               yaw_half_deg=rec.local_yaw_deg)
            if not any(close(direct.T_map_lidar, h.T_map_lidar, 0.3, 2.0) for h in hyps):
                hyps.append(direct)
            hyps.sort(key=_rank_key)
            best, why = self.searcher.pick(hyps, stamp, global_=False)
            source = "init"
        else:
            hyps = self.search(prep)
            best, why = self.searcher.pick(hyps, stamp, global_=True)
            source = "global"
        if best is None:
            return FrameResult(idx, stamp, _NAN_POSE.copy(), "uninitialized", source, why,
                               hypotheses=len(hyps))
        self.initialized = True
        self._accept(best.T_map_lidar, stamp, best.result, update_velocity=False)
        self.motion.velocity = None
        fr = self._result(idx, stamp, best.T_map_lidar, "init", source, "", best.result, None)
        fr.hypotheses = len(hyps)
        self.startup.begin(fr, scan, global_start=source == "global")
        return fr

    def _track(self, idx: int, stamp: int, prep: PreparedScan) -> FrameResult | None:
        """NDT from the prediction, the gates, recovery; None when a global start on
        probation fails (the caller searches again)."""
        m, max_bridge = self.motion, self.config.tracking.max_bridge_s
        T_pred = m.predict(stamp)
        since = m.since_fix(stamp)
        was_lost = self.failures > 0 or since > max_bridge
        # Until a velocity is established over a few frames the prediction may be a metre
        # off: align through the coarse level too (wider basin).
        settled = m.velocity is not None and not was_lost
        res = self.matcher.align(prep.points_xyz, T_pred, search=not settled)
        reasons = (self.gates.check(res, T_pred, stamp, m, check_jump=True) if since <= max_bridge
                   else ["gap too long: " + f"{since:.1f} s"])
        if reasons and self.startup.probation > 0 and not all(r.startswith("nvtl") for r in reasons):
            # Consistency over the first frames: a right start tracks; a wrong one that
            # scored well on one sweep usually does not. (An NVTL-only failure is left to the
            # recovery: at the map's edge a right start's NVTL hovers at the floor.)
            self.startup.reject("; ".join(reasons))
            return None
        if not reasons:
            on_probation = self.startup.probation > 0
            if on_probation:
                self.startup.probation -= 1
            T = self.matcher.refine(prep.points_xyz, res.T_target_source)
            if settled:
                T = self._smooth_attitude(T_pred, T)
                if not was_lost and not on_probation:
                    T, res = self._deskew_again(prep, T, T_pred, stamp, res)
            self._accept(T, stamp, res, update_velocity=not was_lost)
            fr = self._result(idx, stamp, T, "recovered" if was_lost else "tracking", "ndt", "",
                              res, T_pred)
            if on_probation:
                self.startup.frames.append(fr)
            return fr
        return self._recover(idx, stamp, prep, res, T_pred, reasons, since, settled)

    def _deskew_again(self, prep: PreparedScan, T: np.ndarray, T_pred: np.ndarray, stamp: int,
                      res) -> tuple[np.ndarray, object]:
        """The sweep deskewed again with the velocity its own fix implies, where that moves the
        sweep's last point by more than ``tracking.redeskew_m`` / ``redeskew_deg`` against the
        velocity it was deskewed with, and aligned again from the fix (kept if it passes the
        gates). In a turn's wind-in or under hard braking the predicted velocity lags the true
        one; the fix of the sweep itself is the better estimate."""
        o = self.config.tracking
        scan, used = self._deskewed
        offs = None if scan is None else scan.fields.get("time_offset_ns")
        if (used is None or offs is None or len(offs) == 0 or not self.config.scan.deskew
                or (o.redeskew_m <= 0 and o.redeskew_deg <= 0)):
            return T, res
        trial = self.motion.trial()
        trial.accept(T, stamp, None, update_velocity=True)
        new = trial.velocity_at(stamp)
        sweep = float(np.max(offs)) * 1e-9
        d = (new - used) * sweep
        if not (np.linalg.norm(d[:3]) > o.redeskew_m > 0 or np.degrees(abs(d[5])) > o.redeskew_deg > 0):
            return T, res
        again = prepare_scan(scan.points_xyz, self.config, np.random.default_rng(prep.seed),
                             time_offset_ns=offs, velocity=new)
        res2 = self.matcher.align(again.points_xyz, T, search=False)
        if self.gates.check(res2, T_pred, stamp, self.motion, check_jump=True):
            return T, res
        T2 = self._smooth_attitude(T_pred, self.matcher.refine(again.points_xyz, res2.T_target_source))
        return T2, res2

    def _recover(self, idx: int, stamp: int, prep: PreparedScan, res, T_pred: np.ndarray,
                 reasons: list[str], since: float, settled: bool) -> FrameResult:
        """A frame that failed the gates: local search around the prediction (wider after
        longer gaps), then the global one; the prediction (``lost``) when both fail."""
        cfg = self.config
        why = "; ".join(reasons)
        grow = max(0.0, since - 0.1)
        radius = cfg.recovery.local_radius_m + cfg.gates.jump_growth_m_per_s * grow
        yaw_half = min(180.0, cfg.recovery.local_yaw_deg + cfg.gates.jump_growth_deg_per_s * grow)
        hyps = self.search(prep, centre_T=T_pred, radius=min(radius, 30.0), yaw_half_deg=yaw_half)
        best, why2 = self.searcher.pick(hyps, stamp, global_=False)
        source = "local"
        self.failures += 1
        if best is None and ((self.failures >= cfg.recovery.global_after
                              and since >= cfg.recovery.global_after_s)
                             or since > cfg.tracking.max_bridge_s):
            hyps = self.search(prep)
            best, why2 = self.searcher.pick(hyps, stamp, global_=True)
            source = "global"
        if best is None:
            self.motion.coast(T_pred, stamp)
            fr = self._result(idx, stamp, T_pred, "lost", "prediction", f"{why}; {why2}", res, T_pred)
        elif (source == "local" and settled and cfg.tracking.reverify
              and all(r.startswith("nvtl") for r in reasons)
              and close(best.T_map_lidar, T_pred, 0.3, 2.0)):
            # Re-verified: the tracked pose failed only the relative NVTL floor (the scene got
            # poorer, e.g. leaving the roadside map's dense coverage) and the search over the
            # neighbourhood lands next to the prediction: the motion is consistent, so keep
            # tracking (attitude smoothing and the velocity window) from the search's pose
            # rather than restarting from it.
            T = self._smooth_attitude(T_pred, self.matcher.refine(prep.points_xyz, best.T_map_lidar))
            self._accept(T, stamp, best.result, update_velocity=True)
            fr = self._result(idx, stamp, T, "tracking", "local", why + "; re-verified by local search",
                              best.result, T_pred)
        else:
            T = self.matcher.refine(prep.points_xyz, best.T_map_lidar)
            self._accept(T, stamp, best.result, update_velocity=False)
            fr = self._result(idx, stamp, T, "recovered", source, why, best.result, T_pred)
        fr.hypotheses = len(hyps)
        return fr


def localize_scans(scans: Iterable[Scan | None], lmap: LocalizationMap,
                   config: LocalizeConfig | None = None, *,
                   init_T_map_lidar: np.ndarray | None = None, prior: Trajectory | None = None,
                   stamps_ns: Iterable[int] | None = None,
                   on_frame: Callable[[FrameResult], None] | None = None) -> LocalizationResult:
    """Localize a sequence of scans.

    Parameters
    ----------
    scans
        Scans in stamp order, lidar frame; ``None`` entries are dropped frames (their stamps
        come from ``stamps_ns``).
    lmap
        The localization map (map frame).
    config
        The localizer's config (default: the map's).
    init_T_map_lidar
        A rough first pose (4,4), or None for the global search.
    prior
        Odometry / GNSS trajectory whose increments predict the motion.
    stamps_ns
        One stamp per entry of ``scans`` (needed for dropped frames).
    on_frame
        Called with each frame's result (progress).

    Returns
    -------
    LocalizationResult
        Every frame's ``T_map_lidar``, state and metrics.

    Raises
    ------
    UsageError
        A dropped frame without a stamp.
    InputError
        No scans at all.
    """
    config = config or lmap.config
    loc = Localizer(lmap, config, init_T_map_lidar=init_T_map_lidar, prior=prior)
    frames: list[FrameResult] = []
    stamp_iter: Iterator[int] | None = iter(stamps_ns) if stamps_ns is not None else None
    init_time = 0.0
    init_frame = -1
    t_start = time.perf_counter()
    for scan in scans:
        stamp = next(stamp_iter) if stamp_iter is not None else None
        if scan is None and stamp is None:
            raise UsageError("a dropped frame (None) needs its stamp: pass stamps_ns")
        fr = loc.process(scan, stamp)
        if init_frame < 0:
            init_time += fr.time_ms * 1e-3
            if fr.state == "init":
                init_frame = fr.index
        frames.append(fr)
        if on_frame is not None:
            on_frame(fr)
    loc.startup.finish()
    total = time.perf_counter() - t_start
    if not frames:
        raise InputError("no scans to localize: check the input and its topic")
    tracked = [f.time_ms for f in frames if f.state == "tracking"]
    fps = 1000.0 / float(np.mean(tracked)) if tracked else 0.0
    return LocalizationResult(frames, init_time, init_frame, fps,
                              {"total_ms": total * 1e3, **lmap.build_ms})
