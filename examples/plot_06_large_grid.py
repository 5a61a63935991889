"""
A hundred thousand robots
=========================

On grids and chains the exact reconstruction runs through the closed-form spectrum of the
lattice (the DCT), so a 320 x 320 grid, 102,400 robots, solves in under a minute on two CPU
cores (the time printed below is this build's) and certifies its distance to the exact
minimiser (``error_bound``). In 50 s the consensus
carries a robot's value only a few hops, so the read robots must be spread out: here every
tenth row of robots is read (10 % of them). The first 10 % alone, the southern rows, would
never see the northern half of the grid.
"""

import os

import matplotlib.pyplot as plt
import torch

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side = 40 if QUICK else 320

net = tf.grid(side)
rows = torch.arange(net.n) // side  # robot i = r * side + c is in row r (SPEC §1)
obs = tf.Observer(net, torch.nonzero(rows % 10 == 5).reshape(-1), T=50.0, rate=10.0)
truth = tf.gaussian_field(net.positions, center=(0.5, 0.6), width=0.2)
rec = tf.reconstruct(obs, obs.observe(truth), lam=1e-6)
err = 100 * rec.relative_error(truth).item()
print(f"N = {net.n}, k = {obs.k}: {rec.route} in {rec.seconds:.1f} s, error {err:.3f} %, "
      f"error bound {rec.error_bound.item():.1e}, converged {rec.converged.item()}")

fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), layout="constrained")
images = (rec.x0, (rec.x0 - truth).abs())
titles = (f"estimate, N = {net.n:,}, k = {obs.k:,}", f"|error|: {err:.2g} % overall")
for ax, img, title in zip(axes, images, titles):
    im = ax.imshow(img.reshape(side, side).numpy(), origin="lower", extent=(0, 1, 0, 1))
    ax.set_title(title)
    fig.colorbar(im, ax=ax, shrink=0.8, label="field value" if ax is axes[0] else "|error|")
for r in range(5, side, 10):
    axes[1].axhline((r + 0.5) / side, color="w", lw=0.6)
axes[1].text(0.02, 0.02, "white lines: rows read", color="w", fontsize=8)
plt.show()
