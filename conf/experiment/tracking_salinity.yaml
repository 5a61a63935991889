# @package _global_
# Salinity that changes (SPEC §12): the North Atlantic subtropical box at 25 m on a 10 x 10 grid,
# its pattern moved east by 0.01 per window -- a SYNTHETIC drift (the climatology does not move;
# metrics.json and track.nc say so). 36 windows of 10 min-apart re-sampling, 30 robots read for
# 20 s at 10 Hz, noise 0.01 psu; the prior mean is the first window's consensus.
defaults:
  - override /network: grid
  - override /sensors: count
  - override /field: salinity
  - override /noise: gaussian
mode: tracking
network:
  n: 100
sensors:
  count: 30
field:
  box: natl_subtropical
  depth: 25.0
noise:
  sigma: 0.01
prior: consensus
T: 20.0
rate: 10.0
tracking:
  windows: 36
  drift: 0.01
  breathe: 0.0
  q: evidence
  sigma: given
  F: evidence
  prior_cov: true
  length: 0.2
  prior_std: 0.5
  per_window_lam: gcv
