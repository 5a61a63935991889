# @package _global_
# Noisy measurements repeated over 5 seeds; torchfield-collect reports the mean and a 95 %
# confidence interval over seeds for each (network, ratio):
#   python -m torchfield -m experiment=noise_seeds
defaults:
  - override /noise: gaussian
  - override /solver: direct
noise:
  sigma: 0.01
# With noise the paper's lam = 1e-6 amplifies it (errors > 100 %); 1e-3 is near the best
# for the grid at these ratios (sweep lam=1e-6,1e-4,1e-3,1e-2 to see the trade-off).
lam: 1.0e-3
hydra:
  sweeper:
    params:
      network: chain,grid
      sensors.ratio: 0.1,0.3,0.5
      seed: range(5)
