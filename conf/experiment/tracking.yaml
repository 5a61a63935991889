# @package _global_
# A field that changes (SPEC §12): a Gaussian bump on a 10 x 10 grid drifts 0.02 per window and
# breathes; every window the robots re-sample it and the first 20 are read for 10 s at 10 Hz.
# Each window's own posterior, the filter and the smoother are compared per window
# (metrics.json, tracking.png, track.nc). Sweep the drift speed and q:
#   python -m torchfield -m experiment=tracking tracking.drift=0.005,0.02,0.08 tracking.q=evidence,1e-4
defaults:
  - override /network: grid
  - override /sensors: count
  - override /noise: gaussian
mode: tracking
network:
  n: 100
sensors:
  count: 20
noise:
  sigma: 0.01
T: 10.0
rate: 10.0
tracking:
  windows: 20
  drift: 0.02
  breathe: 0.2
  q: evidence
  sigma: given
  F: evidence          # a in [0, 1] chosen with q: mean reversion towards the prior mean
  prior_cov: true      # a smooth prior (the safe choice, docs/tracking.md)
  length: 0.2
  prior_std: 0.5
  per_window_lam: gcv
