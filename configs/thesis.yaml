# The thesis's method and values exactly (Univ. of Malaga, 2025, chapter 4.1).
# Reproduces its localization (frame-to-frame ICP + keyframes + novelty ratio) and map.
# Values the thesis fixes and nobody tunes are constants of voxslam/localization/thesis.py:
# no range crop of the frames, map crop box +-5 m around the keyframe, at most 2000 novelty
# samples, 30 neighbours per normal, outlier removal on; ICP at most 50 iterations,
# relative fitness / RMSE 1e-3 (voxslam.core.config.IcpConfig).
# Units: metres, seconds, degrees.
seed: 0
localization:
  method: thesis
sensor:
  max_range: 5.0                # rays are cut at 5 m (the thesis's frames are not cropped)
noise:
  model: mask
  mean: 0.0
  std: 0.01
  probability: 0.3
map:
  voxel_size: 0.05              # map resolution; frames are downsampled to it
  prob_hit: 0.7
  prob_miss: 0.4
  clamp_min: 0.12
  clamp_max: 0.97
  occupancy_threshold: 0.5
  ray_casting: true
  max_memory_gb: 0.0
keyframe:
  min_distance: 0.10
  min_angle_deg: 3.0
  novelty_threshold: 0.05
thesis:
  icp_method: point_to_plane
  correspondence_distance: 0.2  # frame-to-frame, frame-to-keyframe, frame-to-map ICP and novelty match
  check_every: 3                # every 3rd frame since the last map update forces a keyframe check
  min_fitness: 0.98             # frame-to-frame acceptance ...
  max_rmse: 0.02
  max_step_distance: 0.06
  max_step_angle_deg: 1.0
  outlier_nb_neighbors: 20      # statistical outlier removal
  outlier_std_ratio: 2.0
  normal_radius_factor: 15      # normal radius = 15 x 0.05 m, at most 30 neighbours
loop_closure:
  enabled: false                # the thesis has no loop closure (its future work)
