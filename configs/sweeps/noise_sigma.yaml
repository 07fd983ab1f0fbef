# ATE, drift and F-score versus the noise sigma, for the thesis config and the default one,
# over three noise seeds on the built-in simulated sequence (notebooks/07_sweeps.ipynb
# runs the same sweep into the same table). 2 configs x 5 sigmas x 3 seeds = 30 runs (a
# config equal to the other resolves to the same cells and runs once).
#
#   voxslam sweep configs/sweeps/noise_sigma.yaml                 # local process pool
#   voxslam sweep configs/sweeps/noise_sigma.yaml --scheduler tcp://HOST:8786
#
# Relative paths are relative to the working directory: run from the project root.
name: noise_sigma
base: [thesis, default]
grid:
  noise.std: [0.0, 0.01, 0.02, 0.03, 0.05]   # m, per axis (thesis mask model, probability 0.3)
datasets: [default]          # the built-in simulated sequence (generated on first use)
seeds: [0, 1, 2]             # noise seeds
noise: true
max_frames: 100              # 6.7 s of the 15 Hz sequence; null = all 901 frames
out: results/sweeps/noise_sigma
table: sweep.parquet
run_folders: true            # results folder per run under out/runs/<cell id>/
plots: false                 # skip the PNG plots in each run folder (speed)
