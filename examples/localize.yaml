# Options of `v2imap localize` as the library's LocalizeOptions (config.yaml of a run holds the
# resolved copy). Load with: LocalizeOptions(**yaml.safe_load(open("examples/localize.yaml")))
voxel: 0.5                 # scan downsample [m]
min_range: 1.5
max_range: 80.0
resolution: 1.0            # NDT resolution [m]
max_iterations: 30
min_nvtl: 0.2              # health gates
nvtl_ratio: 0.7
max_jump_m: 1.0
max_jump_deg: 5.0
max_std_m: 0.5
local_radius_m: 6.0        # recovery: local search first ...
local_yaw_deg: 40.0
global_after: 3            # ... global search after 3 failed frames and 2 s without a fix
global_after_s: 2.0
coarse_step_m: 2.0         # global search lattice
coarse_yaw_deg: 8.0
