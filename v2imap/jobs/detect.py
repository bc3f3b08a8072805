"""``v2imap detect``: read scans (or result files), run a detector, write a detection folder.

The detection folder (:mod:`v2imap.io.detection_folders`) gets ``config.yaml`` (the
:class:`DetectConfig` that reproduces the run) and ``summary.json``. The CLI builds the
config and calls :func:`run_detect`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from v2imap import __version__
from v2imap.core.boxes import Detections
from v2imap.core.errors import InputError, UsageError
from v2imap.core.scan import Scan
from v2imap.core.trajectory import Trajectory
from v2imap.detect.background_config import BackgroundConfig
from v2imap.detect.tracking import TrackConfig

__all__ = ["DetectConfig", "OnnxConfig", "CameraFusionInputs", "DetectOutcome", "run_detect",
           "iter_input_scans", "read_poses", "make_detector", "tracks", "track_frames", "input_paths",
           "detection_summary"]

log = logging.getLogger(__name__)

CLOUD_SUFFIXES = (".pcd", ".ply", ".bin", ".las", ".laz", ".npy")


@dataclass(frozen=True)
class OnnxConfig:
    """The ``onnx`` detector's model."""

    model: str | None = None              # the model (.onnx only)
    model_config: str | None = None       # its sidecar YAML (examples/detect.yaml)
    threads: int = 2

    def __post_init__(self) -> None:
        if self.threads < 1:
            from v2imap.core.errors import ConfigError

            raise ConfigError(f"onnx.threads must be >= 1, got {self.threads}", field="onnx.threads")


@dataclass(frozen=True)
class CameraFusionInputs:
    """Camera fusion: 2D detections and the camera that saw them (all or none)."""

    labels_2d: str | None = None          # folder of 2D label files <frame>.txt
    intrinsics: str | None = None         # camera intrinsics file (ROS / OpenCV / KITTI / ...)
    extrinsic: str | None = None          # T_camera_lidar file


@dataclass(frozen=True)
class DetectConfig:
    """Everything ``v2imap detect`` does, as one config (``OUT/config.yaml``)."""

    input: str = ""                       # a bag, an extract folder, scan files or result files
    output: str = ""                      # the detection folder to write
    detector: Literal["background", "onnx", "results"] = "background"
    map_dir: str | None = None            # background: the build-map folder (none: no-map baseline)
    poses: str | None = None              # TUM file of T_map_sensor (default: the map's poses.tum)
    topic: str | None = None
    bin_fields: tuple[str, ...] = ()      # layout of flat binary .bin scans (empty: by file name)
    calib: str | None = None              # results: KITTI calib folder (Tr_velo_to_cam, R0_rect)
    deskew: bool = True                   # background with poses: per-point motion correction
    track: bool = True                    # background, static sensor with a map: keep vehicles
                                          # through sparse scans (track_detections)
    max_frames: int | None = None
    force: bool = False
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    tracking: TrackConfig = field(default_factory=TrackConfig)
    onnx: OnnxConfig = field(default_factory=OnnxConfig)
    camera: CameraFusionInputs = field(default_factory=CameraFusionInputs)

    def __post_init__(self) -> None:
        from v2imap.core.errors import ConfigError
        from v2imap.io.flat_binary import parse_bin_fields

        parse_bin_fields(self.bin_fields)
        if self.detector not in ("background", "onnx", "results"):
            raise ConfigError(f"detector must be background, onnx or results, not {self.detector!r}",
                              field="detector")
        if self.max_frames is not None and self.max_frames < 1:
            raise ConfigError(f"max_frames must be >= 1, got {self.max_frames}", field="max_frames")


@dataclass
class DetectOutcome:
    output: Path
    summary: dict


def _scan_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in CLOUD_SUFFIXES)


def _stamp_from_name(path: Path, index: int, period_ns: int = 100_000_000) -> int:
    try:
        return int(path.stem)
    except ValueError:
        return index * period_ns


def iter_input_scans(path: str, topic: str | None = None,
                     bin_fields: Sequence[str] = ()) -> tuple[Iterator[Scan], int | None]:
    """Scans of a bag (+ topic), an extract folder / index.csv, a folder of cloud files or one
    cloud file; returns the iterator and the number of scans where known. ``bin_fields``: the
    layout of flat binary ``.bin`` files (:mod:`v2imap.io.flat_binary`; empty: by file name).

    Unlike :func:`v2imap.io.inputs.iter_input_scans`, a scan keeps the stamp its file carries,
    a file without one is stamped by an integer file name of any length, and an index row's
    ``frame_id`` names the scan's frame: the detection folders' stamps and frames follow.
    """
    from v2imap.io.clouds import read_cloud

    p = Path(path)
    if not p.exists():
        raise InputError(f"{path} does not exist: pass a bag, an extract folder or scan files")
    index = p if p.is_file() and p.name == "index.csv" else (p / "index.csv" if p.is_dir() else None)
    if index is not None and index.is_file():
        from v2imap.io.index import read_index

        rows = [r for r in read_index(index) if r.file.lower().endswith(CLOUD_SUFFIXES)]
        topics = sorted({r.topic for r in rows})
        if topic is None:
            if len(topics) != 1:
                raise UsageError(f"{index} holds scans of {len(topics)} topics "
                                 f"({', '.join(topics)}): choose one as the topic", field="topic")
            topic = topics[0]
        rows = [r for r in rows if r.topic == topic]
        if not rows:
            raise InputError(f"{index} has no scans of topic {topic} (topics: {', '.join(topics)})")

        def gen_index() -> Iterator[Scan]:
            for r in rows:
                scan = read_cloud(index.parent / r.file, bin_fields=bin_fields)
                scan.stamp_ns = r.stamp_ns
                scan.frame_id = r.frame_id or scan.frame_id
                yield scan
        return gen_index(), len(rows)
    if p.is_dir() and not (p / "metadata.yaml").exists() and not any(p.glob("*.bag")):
        files = _scan_files(p)
        if not files:
            raise InputError(f"{path} holds no scans (*.pcd, *.ply, *.bin, ...) and no index.csv")

        def gen_files() -> Iterator[Scan]:
            for i, f in enumerate(files):
                scan = read_cloud(f, bin_fields=bin_fields)
                if not scan.stamp_ns:
                    scan.stamp_ns = _stamp_from_name(f, i)
                yield scan
        return gen_files(), len(files)
    if p.is_file() and p.suffix.lower() in CLOUD_SUFFIXES:
        scan = read_cloud(p, bin_fields=bin_fields)
        return iter([scan]), 1
    # a bag
    from v2imap.io.bags import SCAN_TYPES, open_bag, read_scans

    with open_bag(p) as bag:
        clouds = {t: i for t, i in bag.topics.items() if i.msgtype in SCAN_TYPES}
    if topic is None:
        if len(clouds) != 1:
            raise UsageError(f"{path} has {len(clouds)} point-cloud topics "
                             f"({', '.join(sorted(clouds))}): choose one as the topic", field="topic")
        topic = next(iter(clouds))
    if topic not in clouds:
        raise UsageError(f"{path} has no point-cloud topic {topic} "
                         f"(point-cloud topics: {', '.join(sorted(clouds)) or 'none'})", field="topic")
    count = getattr(clouds[topic], "count", None)
    return read_scans(p, topic), count


def read_poses(path: str, field_name: str = "poses") -> Trajectory:
    """A TUM/KITTI pose file that must hold poses."""
    from v2imap.io.poses import read_trajectory

    traj = read_trajectory(path)
    if len(traj) == 0:
        raise InputError(f"{path} holds no poses", field=field_name)
    return traj


def input_paths(config: DetectConfig) -> list[str]:
    """Every path the run reads (``summary.json``'s ``inputs``; never an output)."""
    return [config.input] + [x for x in (config.map_dir, config.poses, config.onnx.model,
                                         config.onnx.model_config, config.calib,
                                         config.camera.labels_2d, config.camera.intrinsics,
                                         config.camera.extrinsic) if x]


def run_detect(config: DetectConfig, *, progress: Callable | None = None) -> DetectOutcome:
    """Detect objects in every scan of ``config.input`` (or read result files) and write the
    detection folder ``config.output``.

    Parameters
    ----------
    config
        The run.
    progress
        ``progress(iterable, total=, description=)`` wrapping the scans (a progress bar).

    Returns
    -------
    DetectOutcome
        The folder written and its ``summary.json`` content.
    """
    from v2imap.core.config import to_dict
    from v2imap.io.atomic import prepare_output_dir, write_json, write_yaml
    from v2imap.io.detection_folders import frame_name, read_results, write_detection_folder

    if not config.input:
        raise UsageError("no input: give a bag, an extract folder, scan files or result files",
                         field="input")
    if not config.output:
        raise UsageError("no output folder given", field="output")
    _check_camera_inputs(config.camera)
    inputs = input_paths(config)
    t0 = time.perf_counter()
    meta: dict = {"detector": config.detector}
    # the detector (model checks, map) before the output folder: a bad model loses nothing
    detector = make_detector(config) if config.detector != "results" else None
    scans, total = (iter_input_scans(config.input, config.topic, config.bin_fields)
                    if detector is not None else (iter([]), 0))
    out = prepare_output_dir(config.output, force=config.force, inputs=inputs)
    names: list[str] | None = None
    stats: dict = {}
    if config.detector == "results":
        res = read_results(config.input, calib_folder=config.calib)
        frames, names = res.frames, res.names
        meta["frame_id"] = res.meta.get("frame_id", "lidar")
        meta["box_frame"] = res.meta.get("box_frame", "sensor")
    else:
        detect_one, extra_meta = detector
        meta.update(extra_meta)
        frames = _detect_all(config, detect_one, scans, total, progress, stats)
        if tracks(config, extra_meta):
            frames = track_frames(config, frames, detect_one.T_level_sensor, detect_one.T_level_map, stats)
            meta["tracked"] = True
        meta["frame_id"] = frames[0].frame_id
        meta.setdefault("box_frame", config.background.output_frame)
    names = names or [frame_name(i) for i in range(len(frames))]
    if config.camera.labels_2d:
        # keep the LiDAR-only boxes beside the camera-fused ones, so that the gain can be
        # measured with `v2imap evaluate`
        write_detection_folder(out / "lidar_only", frames, names=names, meta=meta)
        frames, stats["camera"] = _camera_fusion(config.camera, frames, names)
        meta["camera_fusion"] = {"labels_2d": config.camera.labels_2d,
                                 "camera": config.camera.intrinsics,
                                 "extrinsic": config.camera.extrinsic}
    write_detection_folder(out, frames, names=names, meta=meta)
    summary = detection_summary(config, frames, meta, stats, time.perf_counter() - t0)
    write_yaml(out / "config.yaml", to_dict(config))
    write_json(out / "summary.json", summary)
    return DetectOutcome(out, summary)


def detection_summary(config: DetectConfig, frames: list[Detections], meta: dict, stats: dict,
                      seconds: float) -> dict:
    """The detection folder's ``summary.json``: inputs, frame and box counts per class, the
    timings in ``stats`` and the map / model facts of ``meta``."""
    per_class: dict[str, int] = {}
    for d in frames:
        for b in d.boxes:
            per_class[b.label] = per_class.get(b.label, 0) + 1
    return {
        "command": "detect", "version": __version__, "inputs": input_paths(config),
        "detector": config.detector, "frames": len(frames), "boxes": int(sum(len(d) for d in frames)),
        "boxes_per_class": per_class, "seconds": round(seconds, 3), **stats,
        **{k: v for k, v in meta.items() if k in ("model_sha256", "map_points", "map_tilt_deg", "vehicle_evidence")},
    }


def _detect_all(config: DetectConfig, detect_one: Callable[[Scan], Detections], scans: Iterator[Scan],
                total: int | None, progress: Callable | None, stats: dict) -> list[Detections]:
    frames: list[Detections] = []
    it = scans if progress is None else progress(scans, total=total, description="detect")
    times = []
    for i, scan in enumerate(it):
        if config.max_frames is not None and i >= config.max_frames:
            break
        t = time.perf_counter()
        frames.append(detect_one(scan))
        times.append(time.perf_counter() - t)
    if not frames:
        raise InputError(f"{config.input}: no scans to detect in")
    stats["ms_per_frame_mean"] = round(1000 * float(np.mean(times)), 2)
    stats["ms_per_frame_max"] = round(1000 * float(np.max(times)), 2)
    return frames


def tracks(config: DetectConfig, meta: dict) -> bool:
    """Whether the run tracks: asked for, and a static sensor detected against a map (the
    ``meta`` of :func:`make_detector` says ``moving_sensor: false``)."""
    return bool(config.track) and "moving_sensor" in meta and not meta["moving_sensor"]


def track_frames(config: DetectConfig, frames: list[Detections], T_level_sensor: list[np.ndarray],
                 T_level_map: np.ndarray, stats: dict) -> list[Detections]:
    """The roadside tracker over ``frames`` in order, in the level map frame; the boxes stay
    in the frame asked for.

    Parameters
    ----------
    config
        The run (``background.output_frame``, ``tracking``).
    frames
        Every frame's detections, in order.
    T_level_sensor
        (4, 4) float64 per frame: the sensor in the level map frame (the detector's
        ``T_level_sensor``, one appended per scan).
    T_level_map
        (4, 4) float64: the map in the level frame.
    stats
        Gets ``track_ms_total``.

    Returns
    -------
    list of Detections
        The tracked frames.
    """
    from v2imap.detect.tracking import track_detections

    t = time.perf_counter()
    box_frame = config.background.output_frame
    if box_frame == "sensor":
        T_track = T_level_sensor[:len(frames)]
    else:
        T_track = [np.eye(4) if box_frame == "level" else T_level_map] * len(frames)
    frames = track_detections(frames, T_track, config.tracking)
    stats["track_ms_total"] = round(1000 * (time.perf_counter() - t), 2)
    return frames


def _check_camera_inputs(camera: CameraFusionInputs) -> None:
    if camera.labels_2d is None:
        return
    if not camera.intrinsics:
        raise UsageError("camera fusion (camera.labels_2d) needs the camera intrinsics: set "
                         "camera.intrinsics", field="camera.intrinsics")
    if not camera.extrinsic:
        raise UsageError("camera fusion (camera.labels_2d) needs T_camera_lidar: set "
                         "camera.extrinsic", field="camera.extrinsic")
    if not Path(camera.labels_2d).is_dir():
        raise InputError(f"2D label folder {camera.labels_2d} does not exist", field="camera.labels_2d")


def _camera_fusion(camera: CameraFusionInputs, frames: list[Detections], names: list[str]
                   ) -> tuple[list[Detections], dict]:
    from v2imap.detect.camera_fusion import fuse_camera, read_2d_labels
    from v2imap.io.calibration_files import read_camera, read_extrinsic

    folder = Path(camera.labels_2d)
    cam = read_camera(camera.intrinsics)
    T = read_extrinsic(camera.extrinsic).T_to_from
    counts = {"frames_with_2d": 0, "confirmed": 0, "unconfirmed": 0, "outside": 0}
    out = []
    for name, det in zip(names, frames, strict=True):
        path = folder / f"{name}.txt"
        if not path.is_file():
            out.append(det)
            continue
        counts["frames_with_2d"] += 1
        fused = fuse_camera(det.boxes, read_2d_labels(path), cam, T)
        for b in fused:
            counts[b.extra["camera"]] += 1
        out.append(Detections(det.stamp_ns, det.frame_id, fused))
    return out, counts


def make_detector(config: DetectConfig) -> tuple[Callable[[Scan], Detections], dict]:
    """The per-frame detector of ``config`` (not ``results``) and the facts for the folder's meta.

    Every detector is stateless from frame to frame: frame ``i``'s boxes depend on scan ``i``
    (and the map) only. The map detector also records, per scan it ran on, the sensor pose
    in the level frame (``detect_one.T_level_sensor``, a list) and carries
    ``detect_one.T_level_map``: what :func:`track_frames` needs.

    Returns
    -------
    (detect_one, meta)
        ``detect_one(scan) -> Detections``; ``meta`` a dict (``moving_sensor`` for the map
        detector, ``model_sha256`` for onnx, ...).
    """
    if config.detector == "onnx":
        return _onnx_detector(config.onnx)
    if config.map_dir is None:
        return _no_map_detector(config.background)
    return _map_detector(config)


def _onnx_detector(onnx: OnnxConfig):
    from v2imap.detect.onnx_detector import OnnxDetector, check_model_file, load_model_config

    if not onnx.model:
        raise UsageError("the onnx detector needs a model: set onnx.model (M.onnx)", field="onnx.model")
    if not onnx.model_config:
        raise UsageError("the onnx detector needs the model's sidecar YAML: set onnx.model_config",
                         field="onnx.model_config")
    check_model_file(onnx.model)  # refuse pickles before reading anything else
    det = OnnxDetector(onnx.model, load_model_config(onnx.model_config), threads=onnx.threads)

    def run_onnx(scan: Scan) -> Detections:
        inten = scan.fields.get("intensity")
        feats = scan.points_xyz if inten is None else np.c_[scan.points_xyz, inten]
        return det.detect(feats, stamp_ns=scan.stamp_ns, frame_id=scan.frame_id or "lidar")
    return run_onnx, {"model": str(onnx.model), "model_sha256": det.sha256}


def _no_map_detector(options: BackgroundConfig):
    from v2imap.detect.background import detect_without_map

    if options.output_frame != "sensor":
        raise UsageError("boxes in the map or level frame need a map: set map_dir (the build-map "
                         "folder)", field="map_dir")

    def run_nomap(scan: Scan) -> Detections:
        return detect_without_map(scan.points_xyz, options, stamp_ns=scan.stamp_ns,
                                  frame_id=scan.frame_id or "lidar")
    return run_nomap, {"map": None}


def _map_detector(config: DetectConfig):
    from v2imap.core.pointcloud import deskew_along
    from v2imap.detect.background import detect_background
    from v2imap.detect.background_model import BackgroundModel
    from v2imap.detect.vehicle_evidence import load_classifier
    from v2imap.io.map_files import read_map

    options = config.background
    mp = read_map(config.map_dir)
    model = BackgroundModel.from_map(mp.points_map(), options)
    traj = read_poses(config.poses) if config.poses else mp.trajectory
    if len(traj) == 0:
        raise InputError(f"{config.map_dir}: the map has no poses; set poses (a TUM file)", field="poses")
    # a static sensor (the map's own roadside run) gets the nearest pose; a moving one the
    # interpolated pose and, with per-point times, deskewing
    moving = float(np.ptp(traj.positions, axis=0).max()) > 1.0 if len(traj) > 1 else False
    T_map_level = np.linalg.inv(model.T_level_map)
    meta = {"map": str(config.map_dir), "poses": str(config.poses or Path(config.map_dir) / "poses.tum"),
            "map_points": model.info["map_points"], "map_tilt_deg": model.info.get("map_tilt_deg"),
            "moving_sensor": moving}
    if options.output_frame in ("map", "level"):
        meta["T_map_frame"] = (np.eye(4) if options.output_frame == "map" else T_map_level).tolist()
    classifier = load_classifier(options.static.classifier) if options.static.enabled else None
    if classifier is not None:
        meta["vehicle_evidence"] = {"model": options.static.classifier, "sha256": classifier.sha256}

    def run_bg(scan: Scan) -> Detections:
        T = traj.pose_at(scan.stamp_ns, interpolate=moving)
        run_bg.T_level_sensor.append(model.T_level_map @ T)   # for the roadside tracker
        pts = scan.points_xyz
        if moving and config.deskew and "time_offset_ns" in scan.fields:
            pts = deskew_along(pts, scan.fields["time_offset_ns"], scan.stamp_ns, traj)
        return detect_background(pts, T, model, options, stamp_ns=scan.stamp_ns,
                                 frame_id=scan.frame_id or "lidar")
    run_bg.T_level_sensor = []
    run_bg.T_level_map = model.T_level_map
    return run_bg, meta
