# @package _global_
# Error vs sensor ratio, chain vs grid, three sizes (24 jobs):
#   python -m torchfield -m experiment=paper_sweep [hydra/launcher=local]
# The direct solve is exact and fast up to N = 2500.
defaults:
  - override /solver: direct
hydra:
  sweeper:
    params:
      network: chain,grid
      sensors.ratio: 0.1,0.2,0.3,0.5
      network.n: 100,400,2500
