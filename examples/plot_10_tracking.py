"""
Tracking a field that changes, window by window
===============================================

A Gaussian bump drifts across a grid. In every window the robots re-sample it and the same
few robots are read for a few seconds. ``tf.track`` runs a Kalman filter and a
Rauch-Tung-Striebel smoother over the windows (SPEC §12), with the change per window ``q`` and
the mean reversion ``a`` chosen by the marginal likelihood and a smooth prior covariance (the
safe choice, docs/tracking.md). Each window's own posterior is shown beside it.
"""

import os

import matplotlib.pyplot as plt
import torch

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side, J, sigma = (6, 8, 0.01) if QUICK else (10, 24, 0.01)

net = tf.grid(side)
obs = tf.Observer(net, net.first(side), T=5.0, rate=10.0)
centres = [(0.2 + 0.6 * j / (J - 1), 0.5) for j in range(J)]
truth = torch.stack([tf.gaussian_field(net.positions, center=c, width=0.2).double() for c in centres])
g = torch.Generator().manual_seed(0)
y = torch.stack([obs.observe(truth[j], noise=sigma, generator=g) for j in range(J)])

C = tf.prior_covariance(net, length=0.25, std=0.5)
tr = tf.track(obs, y, q="evidence", sigma=sigma, prior_cov=C, F="evidence")
alone = torch.stack([tf.posterior(obs, y[j], lam="gcv", sigma=sigma, noise="iid").mean
                     for j in range(J)])
print(tr)
print(f"route: {tr.route} ({tr.route_reason}); q = {tr.q:.3g}, a = {tr.a:.2f}")


def rmse(est):
    return (est - truth).pow(2).mean(-1).sqrt()


fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), layout="constrained")
for est, label in ((alone, "each window alone (GCV)"), (tr.filtered_mean, "filter"),
                   (tr.mean, "smoother")):
    axes[0].plot(rmse(est), marker=".", label=label)
axes[0].set(xlabel="window j", ylabel="RMSE", yscale="log", title="error against window")
axes[0].legend(fontsize=8)
pos = net.positions
for ax, values, title in ((axes[1], truth[-1], "true field, last window"),
                          (axes[2], tr.mean[-1], "smoothed estimate, last window")):
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=values, s=60, vmin=0, vmax=1, cmap="viridis")
    ax.scatter(pos[obs.accessible, 0], pos[obs.accessible, 1], s=90, facecolors="none", edgecolors="r")
    ax.set(title=title, aspect="equal")
fig.colorbar(sc, ax=axes[1:], shrink=0.8)
plt.show()
