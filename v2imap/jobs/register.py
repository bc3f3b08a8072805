"""What ``v2imap register`` does, as a library call: read two clouds, align one to the other
with NDT, write the result JSON and, optionally, the source cloud moved into the target frame.

:class:`RegisterConfig` is the whole run (inputs, outputs, voxel filter, initial guess, the NDT
engine as ``ndt``); :func:`run_register` executes it and returns a :class:`RegisterRun`.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from v2imap.core.config import to_dict
from v2imap.core.errors import OutputExistsError, RegistrationError, UsageError
from v2imap.io.flat_binary import parse_bin_fields
from v2imap.maps.ndt import NdtConfig
from v2imap.maps.registration import CloudRegistration, register_clouds, rigid_transform

__all__ = ["RegisterConfig", "RegisterRun", "run_register", "IDENTITY", "NotConvergedError"]

IDENTITY: tuple[tuple[float, float, float, float], ...] = tuple(
    tuple(float(v) for v in row) for row in np.eye(4))


@dataclass(frozen=True)
class RegisterConfig:
    """One pairwise registration.

    ``source`` is aligned to ``target`` (point-cloud files); ``output`` is the result JSON and
    ``aligned`` the moved source cloud (both optional). ``voxel`` (m): centroid voxel filter on
    both clouds, None or 0 = off. ``init_T_target_source``: the initial guess, a row-major 4x4
    (or 3x4); ``orthonormalize``: use the nearest rotation when its rotation block is not one
    (otherwise such a guess is refused with its orthonormality error). ``global_alignment``:
    start from a global alignment found from the clouds alone (FPFH + RANSAC on a
    ``global_voxel`` m grid) instead of a guess. ``target_viewpoint``: where the target was
    scanned from, in its frame (a scan in its own sensor frame: the origin), for
    ``ndt.edge_on_deg``; None = a map of many scans. ``bin_fields``: the layout of flat binary
    ``.bin`` inputs (:mod:`v2imap.io.flat_binary`; empty: by name). ``strict``: a run that
    does not converge is an error (:class:`NotConvergedError`) once its outputs are written.
    """

    source: Path | None = None
    target: Path | None = None
    output: Path | None = None
    aligned: Path | None = None
    voxel: float | None = 0.1
    init_T_target_source: tuple[tuple[float, float, float, float], ...] = IDENTITY
    orthonormalize: bool = False
    global_alignment: bool = False
    global_voxel: float = 0.5
    target_viewpoint: tuple[float, float, float] | None = (0.0, 0.0, 0.0)
    bin_fields: tuple[str, ...] = ()
    strict: bool = False
    ndt: NdtConfig = field(default_factory=NdtConfig)

    def __post_init__(self) -> None:
        if self.voxel is not None and not self.voxel >= 0:
            raise UsageError(f"voxel must be >= 0 m (0 = off), got {self.voxel}", field="voxel")
        if not self.global_voxel > 0:
            raise UsageError(f"global_voxel must be > 0 m, got {self.global_voxel}",
                             field="global_voxel")
        rigid_transform(np.array(self.init_T_target_source, dtype=float),
                        orthonormalize=self.orthonormalize)
        if self.global_alignment and self.initial_guess() is not None:
            raise UsageError("give an initial guess (init_T_target_source) or ask for the "
                             "global alignment (global_alignment), not both",
                             field="global_alignment")
        parse_bin_fields(self.bin_fields)

    def initial_guess(self) -> np.ndarray | None:
        """The (4, 4) initial guess to start NDT from (orthonormalized when asked), or None
        for none (the identity)."""
        T = np.array(self.init_T_target_source, dtype=float)
        if T.shape == (4, 4) and np.array_equal(T, np.eye(4)):
            return None
        return rigid_transform(T, orthonormalize=self.orthonormalize)[0]


class NotConvergedError(RegistrationError):
    """A ``strict`` registration that did not converge; ``run`` holds it (its outputs are
    written)."""

    exit_code = 3

    def __init__(self, message: str, run: RegisterRun) -> None:
        super().__init__(message)
        self.run = run


@dataclass
class RegisterRun:
    """The registration and the report written to ``config.output`` (a JSON-ready dict)."""

    registration: CloudRegistration
    report: dict


def _finite_points(path: Path, bin_fields: tuple[str, ...]):
    from v2imap.io.clouds import read_cloud

    scan = read_cloud(path, bin_fields=bin_fields)
    # organised clouds carry NaN placeholders; they are not data, so drop them here
    return scan, scan.points_xyz[np.isfinite(scan.points_xyz).all(axis=1)]


def run_register(config: RegisterConfig, *, force: bool = False) -> RegisterRun:
    """Read ``config.source`` and ``config.target``, align, write the outputs.

    Parameters
    ----------
    config
        The run; ``source`` and ``target`` are required.
    force
        Replace existing output files.

    Returns
    -------
    RegisterRun
        ``registration.result.T_target_source`` maps source points into the target frame.

    Raises
    ------
    UsageError
        No source or target, an output that is one of the inputs, or an ``aligned`` path
        whose suffix is no cloud format.
    OutputExistsError
        An output exists and ``force`` is not set.
    NotConvergedError
        ``strict`` and the registration did not converge (after the outputs are written).
    """
    _check_outputs(config, force)
    src_scan, src_pts = _finite_points(config.source, config.bin_fields)
    tgt_scan, tgt_pts = _finite_points(config.target, config.bin_fields)
    reg = register_clouds(src_pts, tgt_pts, voxel=config.voxel or None,
                          init_T_target_source=config.initial_guess(),
                          target_viewpoint=config.target_viewpoint, ndt=config.ndt,
                          global_init=config.global_alignment, global_voxel=config.global_voxel)
    report = _report(config, reg)
    _write_outputs(config, report, src_scan.transformed(reg.T_target_source,
                                                        frame_id=tgt_scan.frame_id or None))
    run = RegisterRun(reg, report)
    if config.strict and not reg.result.converged:
        written = " (its result is written)" if config.output or config.aligned else ""
        raise NotConvergedError(f"the registration did not converge{written}: "
                                f"{reg.result.reason or 'no reason given'}; give a rough "
                                f"initial guess or the global alignment", run)
    return run


def _check_outputs(config: RegisterConfig, force: bool) -> None:
    """Everything about the outputs that can fail, checked before the registration runs."""
    from v2imap.io.atomic import check_not_input
    from v2imap.io.clouds import CLOUD_SUFFIXES

    if config.source is None or config.target is None:
        raise UsageError("register needs both a source and a target cloud file (source, target)")
    inputs = [config.source, config.target]
    for out in (config.output, config.aligned):
        if out is not None:
            check_not_input(out, inputs)
            if Path(out).exists() and not force:
                raise OutputExistsError(f"{out} already exists: pass --force to replace it")
    if config.aligned is not None and Path(config.aligned).suffix.lower() not in CLOUD_SUFFIXES:
        raise UsageError(f"aligned {config.aligned}: unknown point-cloud suffix "
                         f"{Path(config.aligned).suffix or '(none)'!r}; v2imap writes "
                         f"{', '.join(CLOUD_SUFFIXES)}", field="aligned")


def _write_outputs(config: RegisterConfig, report: dict, aligned_scan) -> None:
    """The result JSON and the moved source cloud, both or neither (a failed write removes
    the other and any folder it created)."""
    from v2imap.io.atomic import created_parents, write_json
    from v2imap.io.clouds import write_cloud

    with contextlib.ExitStack() as stack:
        for out in (config.output, config.aligned):
            if out is not None:
                stack.enter_context(created_parents(out))
        try:
            if config.output is not None:
                write_json(config.output, report)
            if config.aligned is not None:
                write_cloud(config.aligned, aligned_scan)
        except BaseException:
            if config.output is not None:
                Path(config.output).unlink(missing_ok=True)
            raise


def _report(config: RegisterConfig, reg: CloudRegistration) -> dict:
    result = reg.result
    d = result.to_dict()
    return {"T_target_source": d.pop("T_target_source"), "converged": d.pop("converged"),
            "reason": d.pop("reason"), "initial_alignment": reg.initial_alignment,
            "global_alignment": None if reg.global_alignment is None
            else reg.global_alignment.to_dict(),
            "map_build_ms": result.timings_ms["map_build_ms"],
            "align_ms": result.timings_ms["align_ms"], **d,
            "inputs": {"source": str(config.source), "target": str(config.target),
                       **reg.inputs()},
            "config": {"voxel": config.voxel or None,
                       "init_T_target_source": [list(r) for r in config.init_T_target_source],
                       "orthonormalize": config.orthonormalize,
                       "global_alignment": config.global_alignment,
                       "global_voxel": config.global_voxel,
                       "bin_fields": list(config.bin_fields), "strict": config.strict,
                       "target_viewpoint": None if config.target_viewpoint is None
                       else list(config.target_viewpoint),
                       "options": to_dict(config.ndt)}}
