# @package _global_
# Paper Fig. "estimate grid_saline": Atlantic salinity at 25 m, 10 x 10 grid, k = 30.
# The field sits near 36 psu, far from the paper's zero prior: the consensus prior
# (the accessible mean at t = T) keeps lam from pulling the estimate towards 0.
defaults:
  - override /network: grid
  - override /sensors: count
  - override /field: salinity
network:
  n: 100
sensors:
  count: 30
field:
  box: natl_subtropical
  depth: 25.0
prior: consensus
T: 50.0
rate: 10.0
lam: 1.0e-6
