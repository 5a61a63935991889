# @package _global_
# Paper Fig. "estimate chain": Gaussian field, chain of N = 100, k = 30, T = 50 s at 10 Hz.
defaults:
  - override /network: chain
  - override /sensors: count
network:
  n: 100
sensors:
  count: 30
T: 50.0
rate: 10.0
lam: 1.0e-6
