"""Helpers for the IO tests: PointCloud2 messages of any layout, small real bags."""

from __future__ import annotations

import numpy as np
import pytest

from v2imap.io.bags import make_typestore
from v2imap.io.pointcloud2 import make_header

CODES = {np.dtype("i1"): 1, np.dtype("u1"): 2, np.dtype("i2"): 3, np.dtype("u2"): 4,
         np.dtype("i4"): 5, np.dtype("u4"): 6, np.dtype("f4"): 7, np.dtype("f8"): 8}


def make_pc2(typestore, arr: np.ndarray, *, height: int = 1, bigendian: bool = False,
             row_pad: int = 0, stamp_ns: int = 1_600_000_000_000_000_000, frame_id: str = "lidar",
             names: dict[str, str] | None = None):
    """A PointCloud2 holding structured array ``arr`` exactly as laid out (offsets, gaps,
    itemsize), optionally big-endian, organised into ``height`` rows with ``row_pad`` bytes
    after each row. ``names`` renames fields in the message."""
    PointField = typestore.types["sensor_msgs/msg/PointField"]
    dt = arr.dtype
    order = ">" if bigendian else "<"
    fields = []
    formats = []
    for name in dt.names:
        sub, off = dt.fields[name][:2]
        base = sub.base.newbyteorder("=")
        count = int(np.prod(sub.shape)) if sub.shape else 1
        fields.append(PointField(name=(names or {}).get(name, name), offset=off,
                                 datatype=CODES[base], count=count))
        formats.append((sub.base.newbyteorder(order), sub.shape) if sub.shape
                       else sub.base.newbyteorder(order))
    out_dt = np.dtype({"names": list(dt.names), "formats": formats,
                       "offsets": [dt.fields[n][1] for n in dt.names], "itemsize": dt.itemsize})
    packed = np.zeros(len(arr), dtype=out_dt)
    for name in dt.names:
        packed[name] = arr[name]
    width = len(arr) // height
    rows = packed.view(np.uint8).reshape(height, width * dt.itemsize)
    if row_pad:
        rows = np.concatenate([rows, np.full((height, row_pad), 0xAB, np.uint8)], axis=1)
    data = np.ascontiguousarray(rows).reshape(-1)
    Msg = typestore.types["sensor_msgs/msg/PointCloud2"]
    return Msg(header=make_header(typestore, stamp_ns, frame_id), height=height, width=width,
               fields=fields, is_bigendian=bigendian, point_step=dt.itemsize,
               row_step=width * dt.itemsize + row_pad, data=data, is_dense=False)


@pytest.fixture(scope="session", name="make_pc2")
def make_pc2_fixture():
    return make_pc2


@pytest.fixture(scope="session")
def ros2_store():
    return make_typestore(False)


@pytest.fixture(scope="session")
def ros1_store():
    return make_typestore(True)
