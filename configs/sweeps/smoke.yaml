# A seconds-long sweep to check a machine or a Dask cluster end to end (datasets visible to
# the workers, results coming back): the noise stage only, on the first 3 frames.
#
#   voxslam sweep configs/sweeps/smoke.yaml --cell noise --scheduler tcp://HOST:8786
name: smoke
base: thesis
grid:
  noise.std: [0.0, 0.01, 0.02]
  noise.probability: [0.3, 1.0]
datasets: [default]
seeds: [0, 1]
max_frames: 3
out: results/sweeps/smoke
run_folders: false
