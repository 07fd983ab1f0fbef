# The improved default method: the values of voxslam.Config() exactly (tests/test_odometry.py
# checks this). Localization: local-map odometry (section odometry, voxslam/odometry.py) with
# the thesis's keyframe/novelty test (section keyframe) and loop closure (section loop_closure).
# configs/thesis.yaml keeps the thesis's method and values. Units: metres, seconds, degrees.
seed: 0
preprocess:
  downsample: true
  voxel_size: 0.05
  outlier_removal: true
  outlier_nb_neighbors: 20
  outlier_std_ratio: 2.0
  normal_radius_factor: 15.0
  normal_max_nn: 30
  map_normal_radius_factor: 15.0
  min_range: 0.0
  max_range: 0.0
noise:
  model: mask
  mean: 0.0
  std: 0.01
  probability: 0.3
icp:
  method: point_to_plane
  max_iterations: 50
  relative_fitness: 0.001
  relative_rmse: 0.001
frame_to_frame:
  check_every: 3
  min_fitness: 0.98
  max_rmse: 0.02
  max_step_distance: 0.06
  max_step_angle_deg: 1.0
  correspondence_distance: 0.2
keyframe:
  min_distance: 0.1
  min_angle_deg: 3.0
  correspondence_distance: 0.2
  map_correspondence_distance: 0.2
  map_crop_half_extent: 5.0
  novelty_threshold: 0.05
  novelty_max_samples: 2000
  novelty_match_distance: 0.2
map:
  voxel_size: 0.05
  prob_hit: 0.7
  prob_miss: 0.4
  clamp_min: 0.12
  clamp_max: 0.97
  occupancy_threshold: 0.5
  max_range: 5.0
  ray_casting: true
localization:
  method: local_map
odometry:
  voxel_size: 0.05
  map_voxel_size: 0.05
  min_range: 0.0
  max_range: 5.0
  min_points: 50
  motion_prior: true
  frame_rate: 30.0
  local_map: true
  map_radius: 10.0
  map_max_averaged: 20
  normal_radius_factor: 2.0
  novelty_match_factor: 1.0
  robust_kernel: tukey
  kernel_scale_factor: 0.3
  kernel_sigmas: 0.0
  correspondence_factor: 1.5
  coarse_to_fine: true
  coarse_voxel_factor: 2.0
  max_iterations: 30
  convergence_translation: 0.0001
  convergence_rotation_deg: 0.005
  depth_weighting: true
  map_variance: true
  failure_checks: true
  min_fitness: 0.3
  max_rmse_factor: 1.0
  max_correction: 0.1
  max_correction_deg: 5.0
  min_conditioning: 0.01
  photometric: true
  photometric_keyframes: 3
  photometric_voxel_factor: 0.5
  photometric_max_std_factor: 0.1
  reset_after_s: 0.5
loop_closure:
  enabled: true
  optimize: online
  node_distance: 0.2
  node_angle_deg: 10.0
  voxel_size: 0.0
  max_points: 4000
  min_node_gap: 10
  search_radius: 0.75
  max_view_angle_deg: 45.0
  max_candidates: 2
  drift_per_m: 0.05
  drift_angle_deg_per_m: 2.0
  correction_margin: 0.05
  correction_margin_deg: 2.0
  coarse: auto
  coarse_distance_factor: 4.0
  fine_distance_factor: 1.5
  icp_basin_angle_deg: 10.0
  fpfh_radius_factor: 5.0
  ransac_max_iterations: 20000
  min_fitness: 0.6
  min_overlap: 0.5
  max_rmse_factor: 0.6
  min_conditioning: 0.02
  edge_prune_threshold: 0.25
  preference_loop_closure: 1.0
  max_iterations: 100
