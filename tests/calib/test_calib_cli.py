"""``v2imap calibrate`` end to end on small rendered scenarios (640x480) and its errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from v2imap.cli import main
from v2imap.sim.calibration import write_calibration_scenario


def _run(capsys, *args):
    try:
        main(["-q", *args])
        code = 0
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr()


def test_calib_cli_intrinsics_extrinsic_convert(tmp_path, capsys, calib_small_rendered):
    scn = calib_small_rendered
    sim = write_calibration_scenario(scn, tmp_path / "sim")
    board = ["--board", "9x7", "--square", "0.15", "--board-size",
             f"{scn.board.plate_size[0]}x{scn.board.plate_size[1]}"]
    images = sorted(str(p) for p in (sim / "intrinsics" / "images").glob("*.png"))
    code, _ = _run(capsys, "calibrate", "intrinsics", *images, *board[:4], "-o", str(tmp_path / "intr"))
    assert code == 0
    intr = json.loads((tmp_path / "intr" / "summary.json").read_text())
    assert intr["fx"] == pytest.approx(scn.camera.fx, rel=0.003)
    code, cap = _run(capsys, "calibrate", "extrinsic", "--pairs", str(sim / "pairs"), "--camera",
                     str(tmp_path / "intr" / "camera_info.yaml"), *board, "--bootstrap", "5",
                     "-o", str(tmp_path / "ext"))
    assert code == 0, cap.err
    out = cap.out
    assert "T_camera_lidar =" in out and "LiDAR-to-image" in out
    ext = json.loads((tmp_path / "ext" / "summary.json").read_text())
    T = np.array(ext["T_camera_lidar"])
    assert np.linalg.norm(T[:3, 3] - scn.T_camera_lidar[:3, 3]) < 0.02
    assert ext["intrinsic_rms_px"] == pytest.approx(intr["rms_px"])
    for name in ("autoware.yaml", "camera_info.yaml", "opencalib.json", "kitti_calib.txt",
                 "T_camera_lidar.yaml", "report.json", "overlays/000.png"):
        assert (tmp_path / "ext" / name).exists(), name
    # convert Autoware -> KITTI keeps the direction
    code, _ = _run(capsys, "calibrate", "convert", str(tmp_path / "ext" / "autoware.yaml"),
                   "--to", "kitti", "-o", str(tmp_path / "calib.txt"))
    assert code == 0
    from v2imap.io.calibration_files import read_kitti

    _, e = read_kitti(tmp_path / "calib.txt")
    assert np.allclose(e.T_to_from, T, atol=1e-9)
    # existing output needs --force
    code, cap = _run(capsys, "calibrate", "convert", str(tmp_path / "ext" / "autoware.yaml"),
                     "--to", "kitti", "-o", str(tmp_path / "calib.txt"))
    assert code == 2 and "pass --force" in cap.err


def test_calib_cli_bad_inputs(tmp_path, capsys):
    junk = tmp_path / "camera.yaml"
    junk.write_text("hello: [world\n")
    pairs = tmp_path / "pairs"
    (pairs / "images").mkdir(parents=True)
    (pairs / "clouds").mkdir()
    code, cap = _run(capsys, "calibrate", "extrinsic", "--pairs", str(pairs), "--camera", str(junk),
                     "--board", "9x7", "--square", "0.1", "-o", str(tmp_path / "o"))
    assert code == 1
    assert cap.err.strip() == f"error: {junk}: unrecognised calibration file (not ROS camera_info, " \
                              "OpenCV, Autoware, OpenCalib, KITTI, plain or COLMAP)"
    code, cap = _run(capsys, "calibrate", "intrinsics", "x.png", "--board", "9by7", "--square", "0.1",
                     "-o", str(tmp_path / "o2"))
    assert code == 2 and 'takes inner corners as COLSxROWS' in cap.err
