"""What ``v2imap info`` and ``v2imap extract`` do, as library calls.

``bag_info(path) -> BagInfo``: topics, types, counts, time span, rates and, for point clouds,
fields and points per message (from the first message of each cloud topic).

``extract_bag(bag, out, config) -> ExtractResult``: scans to ``OUT/<topic>/<stamp_ns>.pcd``,
images to ``.png``, camera infos to ROS camera_info ``.yaml`` (a new file only when the
calibration changes), and ``OUT/index.csv``. A truncated or corrupt bag keeps every frame
decoded before the fault (files and index rows) and then raises a BagError that says so.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BagError, UsageError
from .bags import (
    CAMERA_INFO,
    COMPRESSED_IMAGE,
    IMAGE,
    IMAGE_TYPES,
    POINTCLOUD2,
    SCAN_TYPES,
    VELODYNE_SCAN,
    BagReadError,
    message_to_scan,
    open_bag,
)
from .index import INDEX_NAME, IndexRow, write_index

__all__ = ["BagInfo", "TopicSummary", "bag_info", "ExtractConfig", "ExtractResult",
           "extract_bag", "raise_for_fault", "EXTRACTABLE_TYPES", "topic_folder", "resolve_time"]

EXTRACTABLE_TYPES = (POINTCLOUD2, VELODYNE_SCAN, IMAGE, COMPRESSED_IMAGE, CAMERA_INFO)


@dataclass
class TopicSummary:
    topic: str
    msgtype: str
    count: int
    rate_hz: float | None = None
    fields: tuple[str, ...] = ()
    points: int | None = None  # per message (first message)
    size: str = ""  # images: WxH encoding


@dataclass
class BagInfo:
    path: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicSummary]
    salvaged: bool = False
    fault: str | None = None

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) * 1e-9


def bag_info(path: str | os.PathLike) -> BagInfo:
    """Summarise a bag: one pass over the messages for counts and rates (bag time); the first
    message of each cloud and image topic is decoded for its layout."""
    from .pointcloud2 import pointcloud2_layout

    with open_bag(path) as bag:
        topics = bag.topics
        stamps: dict[str, list[int]] = {t: [] for t in topics}
        first_raw: dict[str, Any] = {}
        fault = None
        try:
            for m in bag.messages(raw=True):
                stamps[m.topic].append(m.bag_stamp_ns)
                if m.topic not in first_raw and m.msgtype in SCAN_TYPES + IMAGE_TYPES:
                    first_raw[m.topic] = m.msg
        except BagReadError as exc:
            fault = exc.detail
        out: list[TopicSummary] = []
        for name, t in topics.items():
            s = TopicSummary(name, t.msgtype, t.count)
            st = stamps[name]
            if len(st) > 1 and st[-1] > st[0]:
                s.rate_hz = (len(st) - 1) / ((st[-1] - st[0]) * 1e-9)
            if name in first_raw:
                try:
                    first = bag.deserialize(first_raw[name], t.msgtype)
                except Exception as exc:  # a damaged first message: report, do not fail
                    fault = fault or f"{name}: {exc}"
                    first = None
                if first is not None and t.msgtype == POINTCLOUD2:
                    lay = pointcloud2_layout(first)
                    s.fields, s.points = lay.fields, lay.points
                elif first is not None and t.msgtype == VELODYNE_SCAN:
                    s.fields = ("packets",)
                    s.points = len(first.packets) * 384
                    s.size = f"{len(first.packets)} packets"
                elif first is not None and t.msgtype == IMAGE:
                    s.size = f"{first.width}x{first.height} {first.encoding}"
                elif first is not None:
                    s.size = str(first.format)
            out.append(s)
        return BagInfo(str(path), bag.start_ns, bag.end_ns, bag.message_count, out,
                       bag.salvaged, fault or (bag.open_fault if bag.salvaged else None))


# --------------------------------------------------------------------------------------------
# extract
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ExtractConfig:
    """``topics`` empty: every PointCloud2, VelodyneScan, Image, CompressedImage and CameraInfo
    topic. ``start``/``end`` in seconds: below 1e9 an offset from the bag's start, otherwise
    absolute epoch seconds; they select by bag time. ``every``: keep every N-th message of
    each topic."""

    topics: tuple[str, ...] = ()
    start: float | None = None
    end: float | None = None
    every: int = 1
    pcd_encoding: str = "binary"
    keep_invalid: bool = False
    velodyne_model: str | None = None

    def __post_init__(self) -> None:
        if self.every < 1:
            raise UsageError(f"--every must be >= 1, got {self.every}")
        if self.start is not None and self.end is not None and self.end < self.start:
            raise UsageError(f"--end {self.end} is before --start {self.start}")
        if self.pcd_encoding not in ("ascii", "binary", "binary_compressed"):
            raise UsageError(f"--pcd-encoding {self.pcd_encoding!r}: use ascii, binary or "
                             f"binary_compressed")


@dataclass
class ExtractResult:
    out: Path
    rows: list[IndexRow] = field(default_factory=list)
    per_topic: dict[str, int] = field(default_factory=dict)
    points: int = 0
    seconds: float = 0.0
    fault: str | None = None

    @property
    def frames(self) -> int:
        return len(self.rows)


def topic_folder(topic: str) -> str:
    """``/lidar/points`` → ``lidar/points`` (folders follow the topic's namespaces)."""
    parts = [p for p in topic.split("/") if p and p not in (".", "..")]
    return "/".join(parts) or "_root"


def resolve_time(value: float | None, bag_start_ns: int) -> int | None:
    if value is None:
        return None
    if abs(value) < 1e9:
        return bag_start_ns + int(round(value * 1e9))
    return int(round(value * 1e9))


def _select_topics(bag: Any, wanted: tuple[str, ...]) -> list[str]:
    topics = bag.topics
    if wanted:
        bag.check_topics(wanted)
        for t in wanted:
            if topics[t].msgtype not in EXTRACTABLE_TYPES:
                raise UsageError(f"topic {t} carries {topics[t].msgtype}, which extract does "
                                 f"not convert (it takes PointCloud2, VelodyneScan, Image, "
                                 f"CompressedImage, CameraInfo)")
        return list(dict.fromkeys(wanted))
    chosen = [t for t, i in topics.items() if i.msgtype in EXTRACTABLE_TYPES]
    if not any(topics[t].msgtype in SCAN_TYPES + IMAGE_TYPES for t in chosen):
        listing = ", ".join(f"{t} ({i.msgtype})" for t, i in topics.items()) or "none"
        raise BagError(f"{bag.path}: the bag has no point-cloud or image topic (topics: "
                       f"{listing}); nothing to extract")
    return chosen


def extract_bag(bag_path: str | os.PathLike, out: str | os.PathLike, config: ExtractConfig,
                *, force: bool = False,
                progress: Callable[[Iterable, int], Iterable] | None = None) -> ExtractResult:
    """Extract a bag into the folder ``out`` (see the module docstring).

    The bag and the topics are checked before ``out`` is touched; an existing non-empty ``out``
    needs ``force``. ``config.yaml`` and ``summary.json`` are written beside ``index.csv``.
    A fault in the bag leaves ``result.fault`` set (see :func:`raise_for_fault`)."""
    from .. import __version__
    from .atomic import prepare_output_dir, write_json, write_yaml
    from .clouds import write_pcd, write_pcd_raw
    from .images import camera_info_to_model, message_to_image, write_camera_info_yaml, write_png
    from .pointcloud2 import pointcloud2_points_for_pcd, stamp_to_ns

    t0 = time.perf_counter()
    try:
        bag_cm = open_bag(bag_path)
    except BagReadError as exc:
        # a bag signature but not one readable message: still say so the way a fault
        # mid-way is said, with an (empty) index where the frames would be
        out = prepare_output_dir(out, force=force, inputs=[bag_path])
        write_index(out / INDEX_NAME, [])
        result = ExtractResult(out, fault=exc.detail, seconds=time.perf_counter() - t0)
        return result
    with bag_cm as bag:
        topics = _select_topics(bag, config.topics)
        out = prepare_output_dir(out, force=force, inputs=[bag_path])
        result = ExtractResult(out)
        start = resolve_time(config.start, bag.start_ns)
        end = resolve_time(config.end, bag.start_ns)
        info = bag.topics
        total = sum(info[t].count for t in topics)
        if config.every > 1:
            total = sum(-(-info[t].count // config.every) for t in topics)
        seen: dict[str, int] = {}
        used_names: set[str] = set()
        last_calib: dict[str, tuple[bytes, str]] = {}

        def stream() -> Iterator[Any]:
            for m in bag.messages(topics, start_ns=start, end_ns=end, raw=True):
                k = seen.get(m.topic, 0)
                seen[m.topic] = k + 1
                if k % config.every:
                    continue
                yield m

        items: Iterable[Any] = stream()
        if progress is not None:
            items = progress(items, total)
        try:
            for m in items:
                msg = bag.deserialize(m.msg, m.msgtype)
                header = msg.header
                stamp = stamp_to_ns(header.stamp)
                folder = topic_folder(m.topic)
                row = IndexRow(stamp, m.bag_stamp_ns, m.topic, m.msgtype, str(header.frame_id), "")
                if m.msgtype in SCAN_TYPES:
                    name = _unique(f"{folder}/{stamp}", ".pcd", used_names)
                    raw_points = None
                    if m.msgtype == POINTCLOUD2 and config.pcd_encoding == "binary":
                        # the common case: the message's point bytes go into the PCD as they
                        # are (fields under the driver's names; reading maps them)
                        raw_points = pointcloud2_points_for_pcd(
                            msg, keep_invalid=config.keep_invalid,
                            where=f"{m.msgtype} on {m.topic}")
                    if raw_points is not None:
                        write_pcd_raw(out / name, raw_points, fsync=False)
                        n_points = len(raw_points)
                    else:
                        m.msg = msg
                        scan = message_to_scan(m, keep_invalid=config.keep_invalid,
                                               model=config.velodyne_model)
                        write_pcd(out / name, scan, encoding=config.pcd_encoding, fsync=False)
                        n_points = len(scan)
                    row.file, row.points = name, n_points
                    result.points += n_points
                elif m.msgtype in IMAGE_TYPES:
                    img, enc = message_to_image(msg, m.msgtype, where=f"{m.msgtype} on {m.topic}")
                    name = _unique(f"{folder}/{stamp}", ".png", used_names)
                    write_png(out / name, img, enc)
                    row.file, row.width, row.height = name, int(img.shape[1]), int(img.shape[0])
                else:  # CameraInfo: a new YAML only when the calibration changes
                    model = camera_info_to_model(msg)
                    key = np.concatenate([model.K.ravel(), model.dist,
                                          [model.width, model.height]]).tobytes()
                    prev = last_calib.get(m.topic)
                    if prev is not None and prev[0] == key:
                        name = prev[1]
                    else:
                        name = _unique(f"{folder}/{stamp}", ".yaml", used_names)
                        write_camera_info_yaml(out / name, model, m.topic.strip("/") or "camera",
                                               msg)
                        last_calib[m.topic] = (key, name)
                    row.file, row.width, row.height = name, model.width, model.height
                result.rows.append(row)
                result.per_topic[m.topic] = result.per_topic.get(m.topic, 0) + 1
        except BagReadError as exc:
            result.fault = exc.detail
        finally:
            result.rows.sort(key=lambda r: (r.bag_stamp_ns, r.topic))
            write_index(out / INDEX_NAME, result.rows)
            result.seconds = time.perf_counter() - t0
            cfg = {"bag": str(bag_path), "output": str(out), **_asdict(config)}
            write_yaml(out / "config.yaml", cfg)
            write_json(out / "summary.json", {
                "command": "extract", "version": __version__, "inputs": [str(bag_path)],
                "bag_start_ns": bag.start_ns, "bag_end_ns": bag.end_ns,
                "frames": result.frames, "points": result.points,
                "per_topic": result.per_topic, "seconds": round(result.seconds, 4),
                "frames_per_s": round(result.frames / result.seconds, 2)
                if result.seconds > 0 else None,
                "fault": result.fault, "salvaged": bag.salvaged})
    return result


def raise_for_fault(result: ExtractResult, bag_path: str | os.PathLike) -> None:
    """The BagError for a bag that broke off: names the file, the fault and what was kept."""
    if result.fault is None:
        return
    raise BagError(f"{bag_path}: the bag is truncated or corrupt ({result.fault}); "
                   f"{result.frames} frames decoded before the fault were kept in "
                   f"{result.out / INDEX_NAME}")


def _asdict(config: ExtractConfig) -> dict:
    from dataclasses import asdict

    d = asdict(config)
    d["topics"] = list(config.topics)
    return d


def _unique(stem: str, suffix: str, used: set[str]) -> str:
    """``stem + suffix``, or ``stem_1 + suffix`` ... when two messages share a header stamp."""
    name = stem + suffix
    k = 0
    while name in used:
        k += 1
        name = f"{stem}_{k}{suffix}"
    used.add(name)
    return name
