"""``v2imap evaluate``: the report, the plots, and the exact one-line error of each bad input."""

from __future__ import annotations

import json
import shutil

import pytest


@pytest.fixture(scope="module")
def case(shared_anchors):
    root = shared_anchors / "kitti_eval" / "cases"
    return root / "small_gt_synthetic_s7_f12", root / "small_c01_center_noise"


def test_kitti_report_matches_the_reference_and_plots_are_written(run_evaluate, tmp_path, case):
    gt, c = case
    report = tmp_path / "report.json"
    code, out, err = run_evaluate(str(gt), str(c / "pred"), "-o", str(report), "--plots", str(tmp_path / "plots"))
    assert code == 0, err
    rep = json.loads(report.read_text())
    ex = json.loads((c / "expected.json").read_text())
    for cls in ("Car", "Pedestrian"):
        for m in ("bbox", "bev", "3d", "aos"):
            for d in ("easy", "moderate", "hard"):
                assert rep["results"][cls]["strict"]["R40"][m][d] == pytest.approx(
                    ex["results"][cls]["strict"]["R40"][m][d], abs=1e-4)
    assert rep["num_gt"]["Car"]["moderate"] == 21 and rep["frames"] == 12
    assert "Car" in out and "strict" in out
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == ["pr_Car_strict.png", "pr_Cyclist_strict.png", "pr_Pedestrian_strict.png"]
    assert (tmp_path / "plots" / "pr_Car_strict.png").stat().st_size > 10_000
    # an existing report needs --force
    code, _, err = run_evaluate(str(gt), str(c / "pred"), "-o", str(report))
    assert code == 2 and err.strip() == f"error: report {report} already exists: pass --force to replace it"
    code, _, err = run_evaluate(str(gt), str(c / "pred"), "--plots", str(tmp_path / "plots"))
    assert code == 2 and err.strip() == (f"error: output folder {tmp_path / 'plots'} already exists: "
                                         "pass --force to replace it")
    code, _, _ = run_evaluate(str(gt), str(c / "pred"), "-o", str(report), "--force", "--classes", "car")
    assert code == 0 and list(json.loads(report.read_text())["results"]) == ["Car"]


def test_dair_metric_with_baseline_and_roadside(run_evaluate, tmp_path, case):
    gt, c = case
    report = tmp_path / "dair.json"
    code, out, err = run_evaluate(str(gt), str(c / "pred"), "--metric", "dair", "--baseline", str(gt),
                          "--roadside", str(c / "pred"), "-o", str(report))
    assert code == 0, err
    rep = json.loads(report.read_text())
    assert rep["metric"] == "dair-v2x"
    assert rep["baseline"]["ap"]["Car"]["3d"]["0.7"] == pytest.approx(100.0)   # GT against itself
    assert 0 < rep["ap"]["Car"]["3d"]["0.7"] < rep["ap"]["Car"]["3d"]["0.3"] <= 100
    n_pred = sum(len((c / "pred" / p.name).read_text().splitlines()) for p in gt.glob("*.txt"))
    assert rep["transmission_bytes_per_frame"] == pytest.approx(72 * n_pred / 12)
    assert "transmission cost" in out


def test_bad_inputs_give_one_line_errors(run_evaluate, tmp_path, case):
    gt, c = case
    code, _, err = run_evaluate(str(tmp_path / "none"), str(c / "pred"))
    assert code == 1 and err.strip() == (f"error: {tmp_path / 'none'} does not exist or is not a folder: "
                                         "give a folder of KITTI label files")
    (tmp_path / "empty").mkdir()
    code, _, err = run_evaluate(str(tmp_path / "empty"), str(c / "pred"))
    assert code == 1 and err.strip() == (f"error: {tmp_path / 'empty'} holds no label files (*.txt or "
                                         "DAIR-V2X *.json): give a folder of KITTI label files")
    partial = tmp_path / "partial"
    shutil.copytree(c / "pred", partial)
    (partial / "000003.txt").unlink()
    code, _, err = run_evaluate(str(gt), str(partial))
    assert code == 1 and err.strip() == (f"error: {partial / '000003.txt'} is missing: every ground-truth "
                                         "frame needs a prediction file (pass --missing-pred empty to "
                                         "count it as no detections)")
    code, _, err = run_evaluate(str(gt), str(partial), "--missing-pred", "empty")
    assert code == 0, err
    (partial / "000004.txt").write_text("Car 0 0 0 1 2 3\n")
    code, _, err = run_evaluate(str(gt), str(partial), "--missing-pred", "empty")
    assert code == 1 and err.strip() == (f"error: {partial / '000004.txt'}:1: a KITTI label line has 15 "
                                         "or 16 columns, found 7: fix or remove the line")
    code, _, err = run_evaluate(str(gt), str(c / "pred"), "--classes", "Tram")
    assert code == 2 and err.strip() == ("error: unknown class 'Tram' for --metric kitti: choose from Car, "
                                         "Pedestrian, Cyclist, Van, Person_sitting, Truck")
    code, _, err = run_evaluate(str(gt), str(c / "pred"), "--metric", "dair", "--max-distance", "-5")
    assert code == 2 and err.strip() == "error: --max-distance must be positive, got -5"
    code, _, err = run_evaluate(str(gt), str(c / "pred"), "-o", str(tmp_path))
    assert code == 2 and err.strip() == (f"error: -o {tmp_path} is a folder: give the report file name, "
                                         f"e.g. {tmp_path}/report.json")
    code, _, err = run_evaluate(str(gt), str(c / "pred"), "-o", str(gt / "000000.txt"))
    assert code == 2 and err.strip() == (f"error: -o {gt / '000000.txt'} lies inside the input folder "
                                         f"{gt}: write the report elsewhere")
