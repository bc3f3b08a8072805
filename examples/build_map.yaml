# build-map config: `v2imap build-map INPUT... -o MAPDIR --config examples/build_map.yaml`
# Every key is optional; command-line flags (--voxel, --resolution, --mode, --tiles, ...) win.
# A run writes the complete config it used to MAPDIR/config.yaml (inputs and output included):
# `v2imap build-map --config MAPDIR/config.yaml -o OTHER` repeats it.
voxel: 0.2                 # map voxel (m): one point, the centroid, per static voxel
scan:
  min_range_m: 1.0         # range crop of every scan (sensor frame)
  max_range_m: 100.0
  min_range_ratio: 0.25    # the minimum range is at most this times the scan's median range,
                           # so a short-range sensor keeps its scene (null: always min_range_m)
source:
  voxel: 0.4               # a static sensor's scans are downsampled to this before NDT (m)
  max_points: 6000         # cap of NDT source points per frame
  moving_voxel: 0.2        # a moving sensor's frames: finer NDT source (forward bias)
  moving_max_points: 12000
ndt:
  resolution: 1.0          # finest NDT cell (m)
  coarse_to_fine: [2.0]    # coarser NDT levels run first for a moving sensor
  max_cell_ratio: 0.25     # cells and source voxels at most this times the first scan's median
                           # range, for scenes a few metres across (null: as configured)
  coarse_min_jump_m: 0.05  # a moving sensor runs the coarse levels only after a frame that ended
  coarse_min_jump_deg: 0.5 # this far from its prediction (null: every frame)
sensor:
  mode: auto               # auto | static (roadside mast) | moving (vehicle)
keyframes:
  distance_m: 0.3          # a moving sensor adds a keyframe to the NDT target every 0.3 m...
  rotation_deg: 10.0       # ...or every 10 degrees
  static_every: 10         # a static sensor densifies its target with every 10th frame...
  static_count: 5          # ...five times
gates:
  min_nvtl_ratio: 0.1      # health gates: NVTL / its maximum,
  min_fit_ratio: 0.3       # share of points that fit their NDT cell,
  max_jump_m: 1.0          # jump from the prediction (moving sensor),
  max_jump_deg: 5.0
  static_max_jump_m: 0.3   # jump from the reference pose (static sensor)
  static_max_jump_deg: 2.0
  max_consecutive_failures: 10   # this many skipped frames in a row stop the run (map saved)
ground:
  cell_m: 2.0              # ground levelling: frame vs map mean heights in 2 m columns,
  max_spread_m: 0.02       # flat in both (height spread),
  max_offset_m: 0.05       # and within 5 cm of each other
dynamic:                   # moving-object removal
  min_hits: 2              # frames a voxel must be hit in
  static_min_fraction: 0.5 # static sensor: share of frames since first seen it must be hit in
  static_min_span: 10      # static sensor: frames it must have been watched
  max_miss_ratio: 0.5      # seen-through counts allowed per hit
  max_consecutive_misses: 3
  margin_m: 0.3            # rays must end this far (+1% of range) beyond a voxel to see through it
# the run (also flags)
checkpoint_every: 50       # frames between checkpoints (--resume continues from the last)
tiles: 20                  # Autoware tiles of 20 m (pointcloud_map/ + pointcloud_map_metadata.yaml)
package: true              # compressed V2I transfer package (map_package.tar.xz)
