"""The multi-hypothesis pose search (place recognition): global over the map's drivable
cells, or local around a prediction, and the choice of a winner.

Global hypotheses lie on every drivable cell of the map (one per ``coarse_step_m`` block)
within the region, every ``coarse_yaw_deg`` of heading. A cascade of bird's-eye likelihood
fields of the structure band (1 m cells blurred 2 m, then 1 m, 0.5 m, 0.25 m; 5×5×5 sub-grids
around the survivors) prunes them; the survivors are scored with NDT at
``ndt.score_resolution``, the best few (by NDT and by bird's-eye score) are aligned, and they
are ranked by the coarse NVTL of their non-ground points. The winner must pass the gates and
beat a distinct runner-up by ``ambiguity_ratio``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from v2imap.core.geometry import invert_T, rotation_angle_deg
from v2imap.maps.localization import _kernels as K
from v2imap.maps.localization._geometry import close, nms
from v2imap.maps.localization.config import LocalizeConfig
from v2imap.maps.localization.gates import HealthGates
from v2imap.maps.localization.localization_map import LocalizationMap
from v2imap.maps.localization.matcher import NdtMatcher
from v2imap.maps.localization.prepared_scan import PreparedScan
from v2imap.maps.localization.results import Hypothesis

__all__ = ["PoseSearch"]


def _by_score(h: Hypothesis, value: float) -> float:
    return -value if np.isfinite(value) else np.inf


class PoseSearch:
    """Hypotheses for a prepared scan, and the pick among them.

    Parameters
    ----------
    lmap
        The localization map (drivable cells, likelihood fields, NDT voxels).
    config
        The localizer's config (``search``, ``recovery`` and ``start`` are used).
    matcher
        NDT alignment and scoring.
    gates
        The health gates a winner must pass.
    """

    def __init__(self, lmap: LocalizationMap, config: LocalizeConfig, matcher: NdtMatcher,
                 gates: HealthGates) -> None:
        self.map = lmap
        self.config = config
        self.matcher = matcher
        self.gates = gates
        self.debug: Callable[[str, object], None] | None = None   # (stage, seeds) diagnostics

    def search(self, prep: PreparedScan, *, centre_T: np.ndarray | None = None,
               radius: float | None = None, yaw_half_deg: float | None = None) -> list[Hypothesis]:
        """Hypotheses ranked best first: global (no ``centre_T``) over the region, or local
        within ``radius`` and ``±yaw_half_deg`` of ``centre_T`` (``T_map_lidar``). Each
        carries its NDT alignment (``result``)."""
        if len(prep.bev_xy) < 10:
            return []
        cand, yaws, step, ystep = self._lattice(prep, centre_T, radius, yaw_half_deg)
        if len(cand) == 0:
            return []
        seeds = self._bev_cascade(prep, cand, yaws, step, ystep)
        return self._ndt_stage(prep, seeds)

    def _lattice(self, prep: PreparedScan, centre_T: np.ndarray | None, radius: float | None,
                 yaw_half_deg: float | None) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Candidate positions (K,2) and headings (Y,) in the level frame, and their spacing."""
        o, m = self.config.search, self.map
        step = o.coarse_step_m
        ystep = math.radians(o.coarse_yaw_deg)
        if centre_T is None:
            cand = m.drivable_xy
            if o.region is not None:
                cand = cand[o.region.contains(m.level_to_map_xy(cand))]
            # one candidate per step × step block (the drivable cells are 1 m)
            if len(cand):
                _, first = np.unique(np.floor(cand / step).astype(np.int64), axis=0, return_index=True)
                cand = cand[np.sort(first)]
            return cand, np.arange(0.0, 2 * math.pi, ystep), step, ystep
        rec = self.config.recovery
        cx, cy, cyaw = m.hypothesis_from_pose(centre_T, prep.T_level_lidar)
        r = radius or rec.local_radius_m
        step = min(step, max(0.5, r / 6.0))   # a small search area gets a finer lattice
        gx = np.arange(-r, r + 1e-9, step)
        grid = np.stack(np.meshgrid(gx, gx), axis=-1).reshape(-1, 2)
        cand = grid[np.hypot(grid[:, 0], grid[:, 1]) <= r + 1e-9] + [cx, cy]
        yh = math.radians(yaw_half_deg if yaw_half_deg is not None else rec.local_yaw_deg)
        ystep = min(ystep, max(math.radians(1.0), yh / 8.0))
        return cand, cyaw + np.arange(-yh, yh + 1e-9, ystep), step, ystep

    def _bev_cascade(self, prep: PreparedScan, cand: np.ndarray, yaws: np.ndarray, step: float,
                     ystep: float) -> np.ndarray:
        """The (x, y, yaw) seeds (S,3) surviving the bird's-eye likelihood fields."""
        o, m = self.config.search, self.map
        # Stage 0: every candidate × every yaw on the most blurred field (its blur covers the
        # lattice spacing, so the true pose's nearest lattice point still scores high).
        l0 = m.levels[0]
        pts0 = prep.bev_xy[:: max(1, len(prep.bev_xy) // o.coarse_points)]
        scores = K.grid_scores(l0.field, l0.origin_xy, l0.cell, pts0, yaws, cand)
        flat = scores.reshape(-1)
        k = min(o.keep_coarse * 4, flat.size)
        top = np.argpartition(-flat, k - 1)[:k]
        top = top[np.argsort(-flat[top])]
        yi, ci = np.unravel_index(top, scores.shape)
        seeds = nms(np.column_stack([cand[ci], yaws[yi]]), step * 1.5, ystep * 1.5, o.keep_coarse)
        if self.debug is not None:
            self.debug("coarse", seeds)
        # Stages 1..: 5 × 5 × 5 sub-grids around each seed on sharper fields, halving the
        # spacing each time.
        half_xy, half_yaw = step * 0.75, ystep * 0.75
        keeps = np.linspace(o.keep_coarse, o.keep_fine, len(m.levels)).astype(int)[1:]
        for lvl, keep in zip(m.levels[1:], keeps, strict=True):
            dx = np.linspace(-half_xy, half_xy, 5)
            dyaw = np.linspace(-half_yaw, half_yaw, 5)
            off = K.subgrid_offsets(dx, dyaw)
            sc = K.subgrid_scores(lvl.field, lvl.origin_xy, lvl.cell, prep.bev_xy, seeds, dx, dyaw)
            best = np.argmax(sc, axis=1)
            seeds = seeds + off[best]
            order = np.argsort(-sc[np.arange(len(seeds)), best])
            seeds = nms(seeds[order], max(0.5, half_xy), max(math.radians(2.0), half_yaw), int(keep))
            half_xy, half_yaw = half_xy / 2, half_yaw / 2
            if self.debug is not None:
                self.debug(f"level {lvl.cell}", seeds)
        return seeds

    def _ndt_stage(self, prep: PreparedScan, seeds: np.ndarray) -> list[Hypothesis]:
        """NDT score of the seeds, alignment of the best few, ranking (best first)."""
        o = self.config.search
        sub = prep.points_xyz[:: max(1, len(prep.points_xyz) // o.search_points)]
        hyps = []
        for rank, (x, y, yaw) in enumerate(seeds):
            T = self.map.pose_from_hypothesis(x, y, yaw, prep.T_level_lidar)
            _tp, nv = self.matcher.score(sub, T)
            hyps.append(Hypothesis(T, float(-rank), float(nv)))   # bev_score: -rank (higher = better)
        by_ndt = sorted(hyps, key=lambda h: _by_score(h, h.ndt_score))
        if self.debug is not None:
            self.debug("ndt-score", by_ndt)
        # Align the best few by NDT score and the best few by the bird's-eye score: far from
        # the roadside pole the un-aligned NDT score is noisy and can demote the true pose.
        chosen = {id(h) for h in by_ndt[: o.keep_ndt]}
        order = by_ndt[: o.keep_ndt] + [h for h in hyps[: o.keep_ndt] if id(h) not in chosen]
        out: list[Hypothesis] = []
        for h in order:
            h.result = self.matcher.align(sub, h.T_map_lidar, search=True)
            h.T_map_lidar = h.result.T_target_source
            if any(close(h.T_map_lidar, g.T_map_lidar, 0.3, 2.0) for g in out):
                continue  # converged onto a pose we already have
            out.append(h)
        # Rank by NVTL at the coarse resolution of the points off the ground: at 1 m a wrong
        # pose where a few points fit well can out-score the truth (NVTL averages only points
        # near a voxel), and ground points fit on every road (autoware_universe#2044's
        # "no-ground score"); the coarse structure score tells the places apart.
        for h in out:
            h.rank_score = self.matcher.rank(prep.nonground_xyz, h.T_map_lidar)
        out.sort(key=lambda h: _by_score(h, h.rank_score))
        if out and len(sub) < len(prep.points_xyz):
            # the winner's final figures with every point (comparable with tracking frames)
            best = out[0]
            best.result = self.matcher.align(prep.points_xyz, best.T_map_lidar)
            best.T_map_lidar = best.result.T_target_source
        return out

    def pick(self, hyps: list[Hypothesis], stamp_ns: int, *, global_: bool) -> tuple[Hypothesis | None, str]:
        """The first hypothesis that passes the gates (no jump check) and is not ambiguous,
        or None and why.

        The NVTL floor here is the absolute one: the search has compared the alternatives
        (ranking and ambiguity), and a scene that became poorer (occlusion, the edge of the
        map) must not keep the localizer lost forever."""
        for i, h in enumerate(hyps):
            if self.gates.check(h.result, None, stamp_ns, check_jump=False, relative=False):
                if global_:
                    # Only the best-ranked place may start: one ranked lower is accepted only
                    # because the better one failed a gate (often a marginal NVTL at the map's
                    # edge), i.e. against the very score that tells places apart.
                    break
                continue
            floor = self.config.start.min_rank_score
            if global_ and not (h.rank_score >= floor):
                # The best place scores low: the scan sees too little of the map here (edge of
                # the map, occlusion) and a wrong start is likelier than a right one; wait.
                return None, (f"weak: best score {h.rank_score:.3f} < {floor} "
                              "(too little of the map in view)")
            why = self._ambiguity(h, hyps[i + 1:], global_=global_)
            return (None, why) if why else (h, "")
        if not hyps:
            return None, "no hypothesis (too few structure points in the scan or no drivable cell)"
        r = self.gates.check(hyps[0].result, None, stamp_ns, check_jump=False, relative=False)
        return None, "best hypothesis fails: " + "; ".join(r)

    def _ambiguity(self, h: Hypothesis, others: list[Hypothesis], *, global_: bool) -> str:
        """Why ``h`` cannot be told apart from a lower-ranked hypothesis (empty if it can)."""
        o = self.config.search
        for other in others:
            if not (np.isfinite(other.rank_score) and np.isfinite(h.rank_score)):
                continue
            dist = float(np.linalg.norm(other.T_map_lidar[:3, 3] - h.T_map_lidar[:3, 3]))
            ang = rotation_angle_deg(invert_T(h.T_map_lidar) @ other.T_map_lidar)
            # A distinct runner-up with a nearly equal score means we cannot tell them apart.
            if (dist > 1.0 or ang > 5.0) and h.rank_score < o.ambiguity_ratio * other.rank_score:
                return (f"ambiguous: two poses {dist:.1f} m / {ang:.0f}° apart score "
                        f"{h.rank_score:.3f} and {other.rank_score:.3f}")
            # Two optima a few decimetres apart with the same score: the alignment cannot
            # say which is right (either may be ~0.5 m off); a global start waits.
            if global_ and dist > 0.3 and h.rank_score < o.local_ambiguity_ratio * other.rank_score:
                return (f"ambiguous: two optima {dist:.1f} m / {ang:.1f}° apart score "
                        f"{h.rank_score:.3f} and {other.rank_score:.3f}")
        return ""
