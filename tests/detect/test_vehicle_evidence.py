"""The vehicle-evidence classifier: the body's features, the ONNX export, the shipped model.

Scans are ray cast by the simulator's own LiDAR model from a mast over a parked car (the
simulator's car mesh: wheels, body clearance, cabin) and over vehicle-sized furniture of the
same footprint (a builder's skip, a site container)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from v2imap.core.errors import ModelError
from v2imap.detect import BackgroundConfig
from v2imap.detect.background import detect_background
from v2imap.detect.background_config import StaticVehicleConfig
from v2imap.detect.background_model import BackgroundModel
from v2imap.detect.vehicle_evidence import FEATURES, VehicleClassifier, load_classifier

REPO = Path(__file__).resolve().parents[2]
MAST = np.array([0.0, 0.0, 6.0])


def _scene(kind: str, xy=(14.0, -4.0)):
    from v2imap.sim.furniture import furniture_item
    from v2imap.sim.meshes import box_mesh
    from v2imap.sim.scene import Scene, SceneMesh
    from v2imap.sim.traffic import object_mesh

    gv, gt = box_mesh([0.0, 0.0, -0.05], [80.0, 80.0, 0.1])
    meshes = [SceneMesh("ground", gv, gt)]
    if kind == "car":
        m = object_mesh("Car", np.array([4.4, 1.85, 1.5]), (0.6, 0.1, 0.1), 1)
        meshes.append(SceneMesh("car", m.vertices + np.array([xy[0], xy[1], 0.75]), m.triangles))
    else:
        rng = np.random.default_rng(3)
        meshes.append(furniture_item(kind, rng, np.array(xy, float), 0.0, 0.0, 0)[0])
    return Scene(meshes)


def _static_candidates(kind: str, classifier: str = "none"):
    from v2imap.sim import HDL32E, simulate_scan

    T = np.eye(4)
    T[:3, 3] = MAST
    hits = simulate_scan(_scene(kind), T, HDL32E, np.random.default_rng(0)).points_xyz
    options = BackgroundConfig(static=StaticVehicleConfig(classifier=classifier))
    world = hits + MAST
    model = BackgroundModel.from_map(world, options)
    cands: list = []
    dets = detect_background(hits, T, model, options, candidates=cands)
    near = [c for c in cands if np.linalg.norm(c[0].center_xyz[:2] - np.array([14.0, -4.0])) < 3.0]
    return near, dets


def test_the_body_features_tell_wheels_from_a_box_on_the_ground():
    car, _ = _static_candidates("car")
    skip, _ = _static_candidates("skip")
    assert len(car) == 1 and len(skip) == 1
    f_car, f_skip = car[0][1], skip[0][1]
    assert f_car.shape == (len(FEATURES),) and f_car.dtype == np.float32
    i = FEATURES.index
    # the skip's side reaches the ground over its whole length, the car's at its wheels only
    assert f_skip[i("low_slices")] > f_car[i("low_slices")] + 0.3
    assert f_car[i("cabin_step")] > f_skip[i("cabin_step")] + 0.3   # bonnet and boot below the roof
    assert np.isnan(car[0][2])                                       # no classifier: not judged


def test_the_shipped_model_keeps_the_car_and_drops_skip_and_container():
    clf = load_classifier("builtin")
    p = {k: clf.probability(_static_candidates(k)[0][0][1][None])[0] for k in ("car", "skip", "container")}
    assert p["car"] >= 0.5
    assert p["skip"] < 0.5 and p["container"] < 0.5
    _, dets = _static_candidates("skip", "builtin")
    assert not [b for b in dets.boxes if b.extra.get("static")]
    _, dets = _static_candidates("car", "builtin")
    kept = [b for b in dets.boxes if b.extra.get("static")]
    assert len(kept) == 1 and kept[0].score < 0.6                   # x score_scale x probability


def _training():
    sys.path.insert(0, str(REPO / "training"))
    try:
        import train_vehicle_evidence
    finally:
        sys.path.pop(0)
    return train_vehicle_evidence


def test_the_exported_graph_computes_the_trained_network(tmp_path):
    t = _training()
    rng = np.random.default_rng(1)
    x = rng.normal(size=(400, len(FEATURES))).astype(np.float32) * 3 + 1
    y = (x[:, 0] + 0.5 * x[:, 5] > 1.5).astype(np.float32)
    mean, std = x.mean(axis=0), x.std(axis=0)
    params = t.train_mlp((x - mean) / std, y, hidden=(8, 4), epochs=300)
    path = tmp_path / "m.onnx"
    t.export_onnx(params, mean, std, path)
    (tmp_path / "m.yaml").write_text("features: [" + ", ".join(FEATURES) + "]\n")
    got = VehicleClassifier(path).probability(x)
    want = 1.0 / (1.0 + np.exp(-t.forward(params, (x - mean) / std)[0]))
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.mean((got >= 0.5) == (y > 0.5)) > 0.9                 # it learned the rule


def test_a_model_with_other_features_or_a_pickle_is_refused(tmp_path):
    t = _training()
    n = len(FEATURES)
    params = t.init_mlp(n, (4,), np.random.default_rng(0))
    path = tmp_path / "m.onnx"
    t.export_onnx(params, np.zeros(n), np.ones(n), path)
    (tmp_path / "m.yaml").write_text("features: [a, b]\n")
    with pytest.raises(ModelError, match="features"):
        VehicleClassifier(path)
    pkl = tmp_path / "m.pkl"
    pkl.write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(ModelError, match="pickle"):
        VehicleClassifier(pkl)


def test_a_missing_model_is_named_before_anything_is_written(tmp_path):
    from v2imap.core.errors import InputError

    with pytest.raises(InputError, match="does not exist"):
        load_classifier(str(tmp_path / "absent.onnx"))
    assert load_classifier("none") is None
