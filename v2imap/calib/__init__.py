"""Camera intrinsics and camera-LiDAR extrinsics."""
