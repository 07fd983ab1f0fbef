# The thesis's method and values exactly (Univ. of Malaga, 2025, chapter 4.1).
# Reproduces its localization (frame-to-frame ICP + keyframes + novelty ratio) and map.
# Units: metres, seconds, degrees.
seed: 0
preprocess:
  voxel_size: 0.05              # frames are downsampled to the map resolution
  outlier_removal: true
  outlier_nb_neighbors: 20
  outlier_std_ratio: 2.0
  normal_radius_factor: 15      # radius = 15 x 0.05 m, at most 30 neighbours
  normal_max_nn: 30
  map_normal_radius_factor: 15
noise:
  model: mask
  mean: 0.0
  std: 0.01
  probability: 0.3
icp:
  method: point_to_plane
  max_iterations: 50
  relative_fitness: 1.0e-3
  relative_rmse: 1.0e-3
frame_to_frame:
  check_every: 3                # every 3rd frame since the last map update forces a keyframe check
  min_fitness: 0.98
  max_rmse: 0.02
  max_step_distance: 0.06
  max_step_angle_deg: 1.0
  correspondence_distance: 0.2
keyframe:
  min_distance: 0.10
  min_angle_deg: 3.0
  correspondence_distance: 0.2
  map_correspondence_distance: 0.2
  map_crop_half_extent: 5.0     # crop box +-5 m around the keyframe pose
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
  ray_casting: true
localization:
  method: thesis
loop_closure:
  enabled: false               # the thesis has no loop closure (its future work)
