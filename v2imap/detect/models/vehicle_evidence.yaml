model: vehicle_evidence
features:
- log_points
- seen_length
- seen_width
- length
- width
- height
- range
- elevation
- cabin_step
- roof_share
- top_spread
- z10
- z50
- top
- low_share
- low_slices
- face_spread
- free_share
- over_roof
- map_share
- moving_sensor
architecture: standardise, 16 -> 8 -> 1, sigmoid
training:
  frames: 45
  every: 3
  train:
  - fourway:0
  - fourway:1
  - fourway:2
  - fourway:3
  - fourway:4
  - fourway:5
  - fourway:6
  - fourway:7
  - tjunction:2000
  - tjunction:2001
  - tjunction:2002
  - tjunction:2003
  - tjunction:2004
  - tjunction:2005
  - tjunction:2006
  - tjunction:2007
  - plaza:2000
  - plaza:2001
  - plaza:2002
  - plaza:2003
  - plaza:2004
  - plaza:2005
  - plaza:2006
  - plaza:2007
  validation:
  - fourway:8
  - fourway:9
  - tjunction:2008
  - tjunction:2009
  - plaza:2008
  - plaza:2009
figures:
  train:
    boxes: 8773
    vehicles: 5365
    auc: 0.9888
    vehicles_kept_at_0.5: 0.9329
    background_dropped_at_0.5: 0.9554
  validation:
    boxes: 2383
    vehicles: 1576
    auc: 0.9673
    vehicles_kept_at_0.5: 0.9061
    background_dropped_at_0.5: 0.9009
