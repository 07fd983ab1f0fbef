# The improved default method: the values of voxslam.Config() exactly (tests/test_config.py
# checks this; regenerate with `python -c "import voxslam; print(voxslam.Config().to_yaml())"`).
# Localization: local-map odometry (section odometry, voxslam/localization/odometry/) with the
# keyframe/novelty test both methods share (section keyframe) and loop closure (section
# loop_closure). One base resolution: map.voxel_size; one sensor range: sensor. nav_grid: the
# height band of the 2D navigation grid written with the results (voxslam/mapping/navgrid.py).
# configs/thesis.yaml keeps the thesis's method and values. Units: metres, seconds, degrees.
seed: 0
localization:
  method: local_map
sensor:
  min_range: 0.0
  max_range: 5.0
noise:
  model: mask
  mean: 0.0
  std: 0.01
  probability: 0.3
map:
  voxel_size: 0.05
  prob_hit: 0.7
  prob_miss: 0.4
  clamp_min: 0.12
  clamp_max: 0.97
  occupancy_threshold: 0.5
  ray_casting: true
  max_memory_gb: 0.0
keyframe:
  min_distance: 0.1
  min_angle_deg: 3.0
  novelty_threshold: 0.05
thesis:
  icp_method: point_to_plane
  correspondence_distance: 0.2
  check_every: 3
  min_fitness: 0.98
  max_rmse: 0.02
  max_step_distance: 0.06
  max_step_angle_deg: 1.0
  outlier_nb_neighbors: 20
  outlier_std_ratio: 2.0
  normal_radius_factor: 15.0
odometry:
  voxel_factor: 1.0
  motion_prior: true
  local_map: true
  local_map_keyframes: 5
  coarse_to_fine: true
  robust_kernel: tukey
  depth_weighting: true
  map_variance: true
  anisotropic_variance: true
  failure_checks: true
  min_fitness: 0.3
  max_correction: 0.1
  max_correction_deg: 5.0
  weak_axes: smooth
  reset_after_s: 0.5
loop_closure:
  enabled: true
  optimize: online
  node_distance: 0.2
  min_node_gap: 10
  search_radius: 0.75
  max_view_angle_deg: 45.0
  drift_per_m: 0.05
  coarse: auto
  min_fitness: 0.6
  min_overlap: 0.5
nav_grid:
  min_height: 0.1
  max_height: 1.5
