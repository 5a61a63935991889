"""
Real salinity in the North Atlantic
===================================

The paper validates on real ocean salinity at 25 m. torchfield ships three Atlantic boxes
(World Ocean Atlas 2013 at 0 m, Levitus 1982 at 20 m and 30 m, and 25 m as the mean of 20
and 30 m; ``field.meta`` says which). Robots on a 10 x 10 grid over the subtropical box read
the field bilinearly at their positions; 30 of them are read. Salinity sits near 36 psu, far
from zero, so the reconstruction pulls toward the accessible robots' consensus instead of 0.
"""

import os

import matplotlib.pyplot as plt

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side = 6 if QUICK else 10

field = tf.salinity("natl_subtropical", depth=25)
print(field)
print(field.meta["product"])
net = tf.grid(side)
truth = field.at(net.positions)  # psu at every robot
obs = tf.Observer(net, net.ratio(0.3), T=50.0, rate=10.0)
rec = tf.reconstruct(obs, obs.observe(truth), lam=1e-6, prior="consensus")
rmse = (rec.x0 - truth).pow(2).mean().sqrt().item()
print(f"RMSE {rmse:.3f} psu; std of the field at the robots {truth.std().item():.3f} psu")

lon0, lon1, lat0, lat1 = field.extent
pos = net.positions.numpy()
lon, lat = lon0 + pos[:, 0] * (lon1 - lon0), lat0 + pos[:, 1] * (lat1 - lat0)
fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True, layout="constrained")
vmin, vmax = float(truth.min()), float(truth.max())
im = axes[0].imshow(field.values.numpy(), origin="lower", extent=field.extent, vmin=vmin,
                    vmax=vmax, cmap="viridis", aspect="auto")
axes[0].set_title(f"shipped field, {field.meta['depth_m']:g} m")
for ax, values, title in ((axes[1], truth, "at the robots"),
                          (axes[2], rec.x0, f"reconstructed: RMSE {rmse:.3f} psu")):
    ax.tricontourf(lon, lat, values.numpy(), levels=15, vmin=vmin, vmax=vmax, cmap="viridis")
    ax.set_title(title)
read = obs.accessible.numpy()
axes[2].plot(lon[read], lat[read], "w.", ms=4)
for ax in axes:
    ax.set_xlabel("longitude [degrees east]")
axes[0].set_ylabel("latitude [degrees north]")
fig.colorbar(im, ax=axes, shrink=0.8, label="salinity [psu]")
plt.show()
