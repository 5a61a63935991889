# @package _global_
# Paper Fig. "estimate grid": Gaussian field, 10 x 10 grid, k = 30, T = 50 s at 10 Hz.
defaults:
  - override /network: grid
  - override /sensors: count
network:
  n: 100
sensors:
  count: 30
T: 50.0
rate: 10.0
lam: 1.0e-6
