"""``v2imap plan-rig`` end to end on a coarse grid: outputs, ranking, rig search, the written
config reproduces the run, and bad input is one error line."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from v2imap.cli import main

ARGS = ["--extent", "18", "--grid", "3", "--mount", "9,-9", "--mount", "-20,9", "--no-poles",
        "--height", "2.5", "--height", "5.5", "--sensor", "HDL-32E", "--sensor", "VLP-16"]


def _run(argv, capsys):
    capsys.readouterr()
    try:
        main(["-q", *argv])
        code = 0
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr()


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan") / "out"
    main(["-q", "plan-rig", *ARGS, "-o", str(out)])
    return out


def test_outputs(plan):
    rows = list(csv.DictReader((plan / "ranking.csv").open()))
    assert len(rows) == 8 and [int(r["rank"]) for r in rows] == list(range(1, 9))
    scores = [float(r["score"]) for r in rows]
    assert scores == sorted(scores, reverse=True) and 0 < scores[-1] < scores[0] <= 1
    s = json.loads((plan / "summary.json").read_text())
    assert s["candidates"] == 8 and len(s["occlusion_scenarios"]) == 12     # 8 stop-line queues, 4 turning
    assert sum(n.endswith("_turning") for n in s["occlusion_scenarios"]) == 4
    assert s["traffic"]["source"] == "world" and 0 < s["traffic"]["level"] < 1
    presence = s["traffic"]["truck_presence"]          # surveyed from the world's traffic draws
    assert set(presence) == set(s["occlusion_scenarios"]) and all(0 <= p <= 1 for p in presence.values())
    assert all(0 <= float(r["traffic_coverage"]) <= float(r["coverage"]) + 1e-9 for r in rows)
    rig = s["rig"]
    assert rig["method"] == "exhaustive" and rig["rigs_scored"] == 28 and len(rig["members"]) == 2
    assert rig["members"][0]["candidate"] == rows[0]["candidate"]
    assert rig["score"] >= scores[0]
    assert sum(m["gain"] for m in rig["members"]) == pytest.approx(rig["score"], abs=1e-3)
    for pic in s["pictures"]:
        assert (plan / pic).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (plan / "rig_birdseye.png").is_file() and len(list((plan / "heatmaps").glob("*.png"))) == 10


def test_higher_mount_sees_more(plan):
    """The same sensor at the same place: 5.5 m sees over the truck queues that hide the lanes
    from 2.5 m."""
    rows = {r["candidate"]: r for r in csv.DictReader((plan / "ranking.csv").open())}
    hi, lo = rows["p1_h5p5_p0_HDL-32E"], rows["p1_h2p5_p0_HDL-32E"]
    assert float(hi["occlusion_coverage"]) > float(lo["occlusion_coverage"])
    assert float(rows["p0_h5p5_p0_HDL-32E"]["score"]) > float(rows["p0_h5p5_p0_VLP-16"]["score"])


def test_config_reproduces_the_run(plan, tmp_path):
    again = tmp_path / "again"
    main(["-q", "plan-rig", "--config", str(plan / "config.yaml"), "-o", str(again), "--no-pictures"])
    assert (again / "ranking.csv").read_text() == (plan / "ranking.csv").read_text()
    a = json.loads((plan / "summary.json").read_text())
    b = json.loads((again / "summary.json").read_text())
    assert a["rig"] == b["rig"] and a["ranking"] == b["ranking"]


def test_greedy_search_agrees_on_a_small_rig(plan, tmp_path):
    out = tmp_path / "greedy"
    main(["-q", "plan-rig", "--config", str(plan / "config.yaml"), "--search", "greedy", "-o", str(out),
          "--no-pictures"])
    g = json.loads((out / "summary.json").read_text())["rig"]
    e = json.loads((plan / "summary.json").read_text())["rig"]
    assert g["method"] == "greedy" and g["rigs_scored"] == 7
    assert g["score"] <= e["score"] + 1e-9 and g["score"] >= (1 - 1 / np.e) * e["score"]


def test_existing_output_needs_force(plan, capsys):
    code, cap = _run(["plan-rig", "--config", str(plan / "config.yaml"), "-o", str(plan)], capsys)
    assert code != 0 and "--force" in cap.err and "Traceback" not in cap.err


def _one_error_line(code, cap, words):
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert code not in (0, None) and len(lines) == 1 and lines[0].startswith("error:"), cap.err
    assert words in lines[0], lines[0]


@pytest.fixture(scope="module")
def bad_input_files(tmp_path_factory):
    """What the bad-input cases refer to, made once: a sensor YAML without elevations and the
    centre of one of the world's buildings."""
    from v2imap.sim import build_world

    d = tmp_path_factory.mktemp("bad")
    yaml_file = d / "sensor.yaml"
    yaml_file.write_text("azimuth_step_deg: 0.2\nmax_range: 100\n")
    b = next(m for m in build_world("fourway", 0, frames=1).scene.meshes if m.name.startswith("building"))
    c = b.vertices[:, :2].mean(axis=0)
    return {"SENSOR_YAML": str(yaml_file), "NOT_A_PAIR": "1,2,3", "BUILDING": f"{c[0]},{c[1]}"}


@pytest.mark.parametrize("extra, words", [
    (["--sensor", "HDL-64"], "unknown sensor model 'HDL-64'"),
    (["--sensor", "SENSOR_YAML"], "has no elevations_deg"),
    (["--mount", "NOT_A_PAIR"], "--mount takes"),
    (["--mount", "500,0"], "outside the scene"),
    (["--mount", "BUILDING"], "inside a building"),
    (["--world", "moon"], "unknown world 'moon'"),
    (["--grid", "0"], "--grid"),
    (["--traffic", "2"], "--traffic must be within 0..1"),
    (["--areas", "x.geojson"], "needs"),
])
def test_bad_input_is_one_error_line(extra, words, bad_input_files, tmp_path, capsys):
    argv = ["plan-rig", "--extent", "15", "--grid", "5", "--no-poles", "--height", "5", "--no-pictures",
            "-o", str(tmp_path / "out")] + [bad_input_files.get(a, a) for a in extra]
    if "--mount" not in extra:
        argv += ["--mount", "9,-9"]
    code, cap = _run(argv, capsys)
    _one_error_line(code, cap, words)
    assert not (tmp_path / "out").exists()
