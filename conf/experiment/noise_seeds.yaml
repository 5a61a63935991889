# @package _global_
# Noisy measurements repeated over 5 seeds; torchfield-collect reports the mean and a 95 %
# confidence interval over seeds for each (network, ratio):
#   python -m torchfield -m experiment=noise_seeds
defaults:
  - override /noise: gaussian
  - override /solver: direct
noise:
  sigma: 0.01
hydra:
  sweeper:
    params:
      network: chain,grid
      sensors.ratio: 0.1,0.3,0.5
      seed: range(5)
