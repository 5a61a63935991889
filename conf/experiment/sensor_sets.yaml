# @package _global_
# Which robots to read (SPEC §8): the first k, k at random, and k placed by the D-optimal
# criterion, on the paper's chain and grid (N = 100, k = 30; 6 jobs):
#   python -m torchfield -m experiment=sensor_sets
# then `torchfield-collect <sweep folder>` for the error of each set.
defaults:
  - override /solver: direct
hydra:
  sweeper:
    params:
      network: chain,grid
      sensors: first,random,placed
