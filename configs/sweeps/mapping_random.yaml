# Random search over the map and keyframe parameters (seeded: the same 12 samples every
# time), clean and noisy input, two noise seeds: 12 x 2 x 2 = 48 runs. Table only, no
# per-run folders, to keep a large sweep light.
name: mapping_random
base: default
random:
  samples: 12
  seed: 0
  params:
    map.voxel_size: {uniform: [0.03, 0.10]}                 # m
    keyframe.min_distance: {uniform: [0.05, 0.30]}          # m
    keyframe.novelty_threshold: {loguniform: [0.01, 0.20]}
    thesis.check_every: {randint: [1, 6]}                   # inclusive; thesis method only
    thesis.icp_method: {choice: [point_to_plane, point_to_point]}   # thesis method only
datasets: [default]
seeds: [0, 1]
noise: [false, true]
max_frames: 300
out: results/sweeps/mapping_random
run_folders: false
