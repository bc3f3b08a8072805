"""Train the vehicle-evidence classifier (``v2imap.detect.vehicle_evidence``) on simulated
scenes and export it to ONNX.

For every training world and seed: simulate the recording, build the roadside map, run the
``background`` detector over the roadside scans (map subtraction on) and over the vehicle's
scans (subtraction off, ground-truth poses) with the classifier off, and keep the features of
every box of static structure the detector's rules let through. A box is a vehicle
(label 1) when its bird's-eye view overlaps a ground-truth vehicle by IoU >= 0.3, background
(label 0) below 0.05; boxes in between are left out.

The model is a multilayer perceptron (standardisation, two ReLU layers, a sigmoid) trained
with Adam on the class-balanced cross-entropy, full batch, in numpy; the training and
validation worlds/seeds and their figures go into the sidecar YAML. The default worlds are
the project's tuning worlds; held-out seeds (1000 and up) and the families ``skewed`` and
``boulevard`` are never used.

Run::

    .venv/bin/python training/train_vehicle_evidence.py   # features cached in ~/.cache/v2imap
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from v2imap.detect.vehicle_evidence import BUILTIN_MODEL, FEATURES  # noqa: E402

#: (world, first seed, last seed): the tuning worlds; validation takes each world's last seeds
TRAINING = (("fourway", 0, 9), ("tjunction", 2000, 2009), ("plaza", 2000, 2009))
VALIDATION_SHARE = 0.25
RS_TOPIC, V_TOPIC = "/roadside/lidar/points", "/vehicle/lidar/points"
VEHICLE_LABELS = ("Car", "Van", "Truck", "Bus")


# --------------------------------------------------------------------------- harvest


def _world_boxes(path: Path) -> dict[int, np.ndarray]:
    import csv

    out: dict[int, list] = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            if r["label"] in VEHICLE_LABELS and r["role"] != "ego":
                out.setdefault(int(r["stamp_ns"]), []).append(
                    [float(r[k]) for k in ("x", "y", "z", "l", "w", "h", "yaw")])
    return {k: np.array(v) for k, v in out.items()}


def harvest(world: str, seed: int, frames: int, every: int) -> tuple[np.ndarray, np.ndarray]:
    """Features and labels of one simulated recording's boxes of static structure."""
    from v2imap.core.boxes import boxes_to_array
    from v2imap.core.geometry import invert_T
    from v2imap.core.pointcloud import deskew_along
    from v2imap.core.trajectory import Trajectory
    from v2imap.detect import BackgroundConfig
    from v2imap.detect.background import detect_background
    from v2imap.detect.background_config import StaticVehicleConfig, SubtractionConfig
    from v2imap.detect.background_model import BackgroundModel
    from v2imap.detect.iou import bev_iou
    from v2imap.io.inputs import InputSpec
    from v2imap.io.map_files import read_map
    from v2imap.io.poses import read_tum
    from v2imap.jobs.build_map import BuildMapConfig, run_build_map
    from v2imap.jobs.detect import iter_input_scans
    from v2imap.jobs.simulate import simulate
    from v2imap.sim.config import RecordingConfig, ScenarioConfig, SensorsConfig, SimulateConfig
    from v2imap.sim.recording import bag_path

    feats, labels = [], []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        cfg = SimulateConfig(ScenarioConfig(seed=seed, frames=frames), SensorsConfig(camera_every=0),
                             RecordingConfig(previews=False), world=world)
        simulate(cfg, root / "sim")
        bag = str(bag_path(root / "sim", cfg.recording.format))
        run_build_map(BuildMapConfig(inputs=(InputSpec(bag, RS_TOPIC),), output=str(root / "map"),
                                     preview=False))
        mp = read_map(root / "map")
        gt = root / "sim" / "ground_truth"
        truth = _world_boxes(gt / "world_boxes.csv")
        rs_world = read_tum(gt / "roadside_lidar_poses.tum")
        T_map_world = mp.trajectory.T_world_sensor[0] @ invert_T(rs_world.T_world_sensor[0])
        veh_world = read_tum(gt / "vehicle_lidar_poses.tum")
        veh_map = Trajectory(veh_world.stamps_ns, T_map_world[None] @ veh_world.T_world_sensor)
        off = StaticVehicleConfig(classifier="none")
        runs = ((RS_TOPIC, BackgroundConfig(static=off), mp.trajectory, False),
                (V_TOPIC, BackgroundConfig(static=off, subtraction=SubtractionConfig(enabled=False)),
                 veh_map, True))
        for topic, options, traj, moving in runs:
            model = BackgroundModel.from_map(mp.points_map(), options)
            T_world_level = invert_T(T_map_world) @ invert_T(model.T_level_map)
            for i, scan in enumerate(iter_input_scans(bag, topic)[0]):
                if i % every:
                    continue
                T = traj.pose_at(scan.stamp_ns, interpolate=moving)
                pts = scan.points_xyz
                if moving and "time_offset_ns" in scan.fields:
                    pts = deskew_along(pts, scan.fields["time_offset_ns"], scan.stamp_ns, traj)
                cands: list = []
                detect_background(pts, T, model, options, stamp_ns=scan.stamp_ns, candidates=cands)
                if not cands:
                    continue
                boxes = boxes_to_array([b.transformed(T_world_level, "world") for b, _, _ in cands])
                g = truth.get(int(scan.stamp_ns), np.zeros((0, 7)))
                iou = bev_iou(boxes[:, :7], g).max(axis=1) if len(g) else np.zeros(len(boxes))
                for (_, f, _), v in zip(cands, iou, strict=True):
                    if v >= 0.3 or v < 0.05:
                        feats.append(f)
                        labels.append(float(v >= 0.3))
    return np.array(feats, np.float32).reshape(-1, len(FEATURES)), np.array(labels, np.float32)


def _detector_version() -> str:
    """A hash of the detector's sources: harvested features are valid for these only."""
    import hashlib

    h = hashlib.sha256()
    for f in sorted((ROOT / "v2imap" / "detect").glob("*.py")):
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def harvested(world: str, seed: int, frames: int, every: int, cache: Path | None):
    """:func:`harvest`, read from / written to ``cache`` (``.npz``, no pickles), keyed by the
    detector's sources."""
    path = cache / f"{world}_{seed}_{frames}_{every}_{_detector_version()}.npz" if cache else None
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=False) as z:
            if tuple(z["names"]) == FEATURES:
                return z["x"], z["y"]
    x, y = harvest(world, seed, frames, every)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, x=x, y=y, names=np.array(FEATURES))
        tmp.replace(path)
    return x, y


# --------------------------------------------------------------------------- model


def init_mlp(n_in: int, hidden: tuple[int, ...], rng: np.random.Generator) -> list[np.ndarray]:
    sizes = (n_in, *hidden, 1)
    params = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        params += [rng.normal(0, np.sqrt(2.0 / a), (a, b)), np.zeros(b)]
    return params


def forward(params: list[np.ndarray], x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Logits ``(N,)`` and the activations of every layer."""
    acts = [x]
    h = x
    for k in range(0, len(params) - 2, 2):
        h = np.maximum(h @ params[k] + params[k + 1], 0.0)
        acts.append(h)
    return (h @ params[-2] + params[-1])[:, 0], acts


def train_mlp(x: np.ndarray, y: np.ndarray, *, hidden: tuple[int, ...] = (16, 8), epochs: int = 1500,
              lr: float = 3e-3, l2: float = 1e-2, seed: int = 0) -> list[np.ndarray]:
    """Adam on the class-balanced logistic loss, full batch; ``x`` standardised already."""
    rng = np.random.default_rng(seed)
    params = init_mlp(x.shape[1], hidden, rng)
    w = np.where(y > 0.5, 0.5 / max(y.mean(), 1e-9), 0.5 / max(1 - y.mean(), 1e-9)) / len(y)
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    for t in range(1, epochs + 1):
        z, acts = forward(params, x)
        p = 1.0 / (1.0 + np.exp(-z))
        g = (w * (p - y))[:, None]
        grads = [None] * len(params)
        for k in range(len(params) - 2, -1, -2):
            grads[k] = acts[k // 2].T @ g + l2 * params[k]
            grads[k + 1] = g.sum(axis=0)
            if k:
                g = (g @ params[k].T) * (acts[k // 2] > 0)
        for i, gr in enumerate(grads):
            m[i] = 0.9 * m[i] + 0.1 * gr
            v[i] = 0.999 * v[i] + 0.001 * gr * gr
            params[i] -= lr * (m[i] / (1 - 0.9 ** t)) / (np.sqrt(v[i] / (1 - 0.999 ** t)) + 1e-8)
    return params


def export_onnx(params: list[np.ndarray], mean: np.ndarray, std: np.ndarray, path: Path) -> None:
    """The MLP with its standardisation as an ONNX graph: ``features [N, F]`` float32 ->
    ``probability [N, 1]``."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    f32 = lambda a, name: numpy_helper.from_array(np.asarray(a, np.float32), name)  # noqa: E731
    inits = [f32(mean, "mean"), f32(std, "std")]
    nodes = [helper.make_node("Sub", ["features", "mean"], ["centred"]),
             helper.make_node("Div", ["centred", "std"], ["h0"])]
    n_layers = len(params) // 2
    for k in range(n_layers):
        inits += [f32(params[2 * k], f"W{k}"), f32(params[2 * k + 1], f"b{k}")]
        nodes += [helper.make_node("MatMul", [f"h{k}", f"W{k}"], [f"m{k}"]),
                  helper.make_node("Add", [f"m{k}", f"b{k}"], [f"a{k}"])]
        if k < n_layers - 1:
            nodes.append(helper.make_node("Relu", [f"a{k}"], [f"h{k + 1}"]))
    nodes.append(helper.make_node("Sigmoid", [f"a{n_layers - 1}"], ["probability"]))
    graph = helper.make_graph(
        nodes, "vehicle_evidence",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, [None, len(mean)])],
        [helper.make_tensor_value_info("probability", TensorProto.FLOAT, [None, 1])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)],
                              producer_name="v2imap training/train_vehicle_evidence.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(model.SerializeToString())
    tmp.replace(path)


def _auc(p: np.ndarray, y: np.ndarray) -> float:
    order = np.argsort(p)
    ranks = np.empty(len(p))
    ranks[order] = np.arange(1, len(p) + 1)
    pos = y > 0.5
    n1, n0 = int(pos.sum()), int((~pos).sum())
    return float((ranks[pos].sum() - n1 * (n1 + 1) / 2) / max(n1 * n0, 1))


def main(argv: list[str] | None = None) -> int:
    import yaml

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=45, help="frames simulated per recording")
    ap.add_argument("--every", type=int, default=3, help="detect in every k-th frame")
    ap.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "v2imap" / "vehicle_evidence",
                    help="folder for the harvested features (default: ~/.cache/v2imap/vehicle_evidence)")
    ap.add_argument("--no-cache", dest="cache", action="store_const", const=None,
                    help="harvest again without reading or writing the cache")
    ap.add_argument("--out", type=Path, default=BUILTIN_MODEL, help="the .onnx file written")
    ap.add_argument("--worlds", nargs="+", default=[f"{w}:{a}-{b}" for w, a, b in TRAINING],
                    help="WORLD:FIRST-LAST seed ranges")
    ap.add_argument("--epochs", type=int, default=1500)
    args = ap.parse_args(argv)
    sets = []
    for spec in args.worlds:
        world, rng_ = spec.split(":")
        a, b = (int(v) for v in rng_.split("-"))
        seeds = list(range(a, b + 1))
        n_val = max(1, int(round(VALIDATION_SHARE * len(seeds)))) if len(seeds) > 1 else 0
        sets += [(world, s, "train") for s in seeds[:len(seeds) - n_val]]
        sets += [(world, s, "validation") for s in seeds[len(seeds) - n_val:]]
    data = {"train": ([], []), "validation": ([], [])}
    for world, seed, split in sets:
        t = time.perf_counter()
        x, y = harvested(world, seed, args.frames, args.every, args.cache)
        data[split][0].append(x)
        data[split][1].append(y)
        print(f"{world}:{seed} {split}: {len(y)} boxes, {int(y.sum())} vehicles "
              f"({time.perf_counter() - t:.0f} s)", flush=True)
    xt, yt = np.concatenate(data["train"][0]), np.concatenate(data["train"][1])
    mean, std = xt.mean(axis=0), np.maximum(xt.std(axis=0), 1e-3)
    params = train_mlp((xt - mean) / std, yt, epochs=args.epochs)
    figures = {}
    for split, (xs, ys) in data.items():
        if not xs:
            continue
        x, y = np.concatenate(xs), np.concatenate(ys)
        p = 1.0 / (1.0 + np.exp(-forward(params, (x - mean) / std)[0]))
        figures[split] = {"boxes": int(len(y)), "vehicles": int(y.sum()), "auc": round(_auc(p, y), 4),
                          "vehicles_kept_at_0.5": round(float(np.mean(p[y > 0.5] >= 0.5)), 4),
                          "background_dropped_at_0.5": round(float(np.mean(p[y < 0.5] < 0.5)), 4)}
        print(split, figures[split])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(params, mean, std, args.out)
    side = {"model": "vehicle_evidence", "features": list(FEATURES),
            "architecture": f"standardise, {' -> '.join(str(p.shape[1]) for p in params[::2])}, sigmoid",
            "training": {"frames": args.frames, "every": args.every,
                         "train": [f"{w}:{s}" for w, s, sp in sets if sp == "train"],
                         "validation": [f"{w}:{s}" for w, s, sp in sets if sp == "validation"]},
            "figures": figures}
    tmp = args.out.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump(side, sort_keys=False))
    tmp.replace(args.out.with_suffix(".yaml"))
    print(f"wrote {args.out} and {args.out.with_suffix('.yaml').name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
