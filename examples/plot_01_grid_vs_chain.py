"""
The paper's case: a grid beats a chain
======================================

A hundred robots on a 10 x 10 lattice carry a Gaussian bump. The first 30 robots (the three
southern rows) are read at 10 Hz for 50 s while every robot averages with its neighbours.
The same sites are connected as a grid and as a chain (serpentine order), and the initial
field is reconstructed with the paper's Tikhonov weight, lambda = 1e-6.
"""

import os

import matplotlib.pyplot as plt

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side, T = (6, 20.0) if QUICK else (10, 50.0)

grid, chain = tf.grid(side), tf.chain(side * side)
truth = tf.gaussian_field(grid.positions)  # both networks sit on the same sites
pos = grid.positions.numpy()

fig, axes = plt.subplots(1, 3, figsize=(12, 4), sharey=True, layout="constrained")
levels = [i / 10 for i in range(-2, 13)]
cs = axes[0].tricontourf(pos[:, 0], pos[:, 1], truth.numpy(), levels=levels, extend="both")
axes[0].set_title("true field at t = 0")
for ax, net in zip(axes[1:], (grid, chain)):
    obs = tf.Observer(net, net.ratio(0.3), T=T, rate=10.0)
    rec = tf.reconstruct(obs, obs.observe(truth), lam=1e-6)
    err = 100 * rec.relative_error(truth).item()
    ax.tricontourf(pos[:, 0], pos[:, 1], rec.x0.numpy(), levels=levels, extend="both")
    read = pos[obs.accessible.numpy()]
    ax.plot(read[:, 0], read[:, 1], "w.", ms=4, label="read")
    ax.set_title(f"{net.name}: error {err:.1f} %")
    print(f"{net.name}: relative error {err:.2f} %, route {rec.route}, "
          f"certified to {rec.error_bound.item():.1e}")
axes[1].legend(loc="upper right")
for ax in axes:
    ax.set_aspect("equal")
    ax.set_xlabel("x")
axes[0].set_ylabel("y")
fig.colorbar(cs, ax=axes, shrink=0.8, label="field value")
plt.show()

# %%
# The chain's information has to travel along one line of robots: the far end of the
# chain is seen only through many slow modes, and the reconstruction there falls back to
# the prior (zero). The grid's robots are at most a few hops from a read one.
