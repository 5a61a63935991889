"""
Which robots to read
====================

The paper reads the first robots, which bunch up along one edge. ``place_sensors`` chooses
the k robots that optimise a criterion of the Gramian ``G + lam I`` (SPEC §8): D-optimality
(its log-determinant) or A-optimality (its inverse's trace, the mean posterior variance).
Each set below reconstructs the same five Gaussian bumps, one batch, from noisy data with
lambda chosen by GCV; the bars compare the mean errors. At the full size (10 x 10 robots,
k = 10) the first-k set does worst and the A-optimal set, which targets the mean squared
error, best.
"""

import os

import matplotlib.pyplot as plt
import torch

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side, k = (6, 5) if QUICK else (10, 10)

net = tf.grid(side)
centres = [(0.5, 0.5), (0.3, 0.7), (0.7, 0.3), (0.2, 0.2), (0.8, 0.8)]
truth = torch.stack([tf.gaussian_field(net.positions, center=c) for c in centres])  # (5, N)
sets = {"first k": net.first(k), "random": net.random(k, seed=1),
        "D-optimal": tf.place_sensors(net, k, criterion="dopt").accessible,
        "A-optimal": tf.place_sensors(net, k, criterion="aopt").accessible}

fig, axes = plt.subplots(1, 5, figsize=(13, 3), layout="constrained")
pos, errors = net.positions.numpy(), {}
for ax, (label, acc) in zip(axes, sets.items()):
    obs = tf.Observer(net, acc, T=50.0, rate=10.0)
    y = obs.observe(truth, noise=0.01, generator=torch.Generator().manual_seed(0))
    rec = tf.reconstruct(obs, y, lam="gcv")
    errors[label] = 100 * rec.relative_error(truth).mean().item()
    ax.plot(pos[:, 0], pos[:, 1], ".", color="0.7", ms=4)
    ax.plot(pos[acc, 0], pos[acc, 1], "o", color="C3", ms=6)
    ax.set_title(f"{label}\nlog det {tf.placement_criterion(net, acc, 'dopt'):.0f}", fontsize=9)
    ax.set(aspect="equal", xticks=[], yticks=[])
    print(f"{label:9}: robots {sorted(acc.tolist())}, mean error {errors[label]:.1f} %")
axes[-1].bar(list(errors), list(errors.values()), color=["0.6", "0.6", "C0", "C1"])
axes[-1].set(ylabel="mean relative error [%]", title="five bumps, sigma = 0.01")
axes[-1].tick_params(axis="x", labelrotation=45, labelsize=8)
plt.show()
