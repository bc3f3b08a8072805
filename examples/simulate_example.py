"""Simulate one frame of the intersection through the library: a roadside scan, a vehicle scan
with motion during the sweep, ground-truth boxes with occlusion, and a small camera image.

Run: .venv/bin/python examples/simulate_example.py
"""

from __future__ import annotations

import numpy as np

from v2imap.sim import HDL32E, VLP16, build_scenario, deskew_scan, render_image, simulate_sweep
from v2imap.sim.camera import scale_camera
from v2imap.sim.groundtruth import sensor_truth


def main() -> None:
    scn = build_scenario(seed=0, frames=10)
    st = int(scn.stamps_ns[5])
    rng = np.random.default_rng(0)

    # roadside HDL-32E on the signal gantry
    roadside_scene = scn.scene_at(st)
    rs = simulate_sweep(roadside_scene, scn.roadside_T_world_lidar(st), HDL32E, rng, stamp_ns=st,
                        frame_id="roadside_lidar")
    print(f"roadside scan: {len(rs.scan)} points, objects hit: {len(set(rs.track_id) - {-1})}")

    # vehicle VLP-16 driving through (its own body, track 0, is not in its view)
    vehicle_scene = scn.scene_at(st, exclude_track_ids=(0,))
    T0 = scn.vehicle_T_world_lidar(st)
    T1 = scn.vehicle_T_world_lidar(st + VLP16.period_ns)
    vs = simulate_sweep(vehicle_scene, T0, VLP16, rng, stamp_ns=st, T_world_lidar_end=T1,
                        frame_id="vehicle_lidar")
    fixed = deskew_scan(vs.scan, T0, T1, VLP16.period_ns)
    shift = np.linalg.norm(fixed.points_xyz - vs.scan.points_xyz, axis=1).max()
    print(f"vehicle scan: {len(vs.scan)} points; motion during the sweep moves points by up to {shift:.2f} m")

    # ground truth of the vehicle's view: occlusion 0-3 from the ray-cast visible fraction
    truth = sensor_truth(scn, "vehicle", st, vehicle_scene, sweep=vs)
    for box in truth.lidar_boxes[:8]:
        print(f"  track {box.track_id:2d} {box.label:10s} at {np.round(box.center_xyz, 1)} "
              f"occlusion {box.occlusion} (visible {box.extra['visible_fraction']:.2f}, "
              f"{box.extra['num_points']} points)")

    # a small camera image of the same instant
    cam = scale_camera(scn.vehicle.camera, 480, 270)
    render = render_image(vehicle_scene, cam, scn.vehicle_T_world_camera(st), rng=rng)
    print(f"vehicle camera image {render.image.shape}, sky fraction {(render.mesh_index < 0).mean():.2f}")


if __name__ == "__main__":
    main()
