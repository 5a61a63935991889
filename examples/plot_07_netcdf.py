"""
Results in NetCDF, for xarray, ncview and Panoply
=================================================

``to_xarray`` lays a reconstruction out on the dimensions ``field x robot``, with each
robot's latitude and longitude when the field came from a gridded file, the true, estimated
and posterior-std salinity and the robots that were read. ``write_netcdf`` writes it as
CF-1.8 NetCDF. Here noisy salinity is reconstructed with lambda chosen by GCV, written, read
back with xarray, and mapped.
"""

import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import torch
import xarray as xr

import torchfield as tf
from torchfield.export import write_netcdf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side, sigma = (6 if QUICK else 10), 0.01

field = tf.salinity("natl_subtropical", depth=25)
net = tf.grid(side)
obs = tf.Observer(net, net.ratio(0.3), T=50.0, rate=10.0)
truth = field.at(net.positions)
y = obs.observe(truth, noise=sigma, generator=torch.Generator().manual_seed(0))
rec = tf.reconstruct(obs, y, lam="gcv", prior="consensus")
post = tf.posterior(obs, y, float(rec.lam), sigma, prior="consensus")

path = write_netcdf(Path(tempfile.mkdtemp()) / "estimate.nc", rec, obs, posterior=post,
                    field=field, attrs={"run_id": "gallery-example"})
with xr.open_dataset(path) as ds:
    ds.load()
print(ds)

fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True, layout="constrained")
for ax, name in zip(axes, ("salinity_estimate", "salinity_std")):
    da = ds[name].isel(field=0)
    sc = ax.scatter(ds["lon"], ds["lat"], c=da, s=40, cmap="viridis")
    read = ds["accessible"] == 1
    ax.scatter(ds["lon"][read], ds["lat"][read], s=60, facecolors="none", edgecolors="r")
    ax.set_title(f"{da.attrs['long_name']}", fontsize=9)
    ax.set_xlabel(f"longitude [{ds['lon'].attrs['units']}]")
    fig.colorbar(sc, ax=ax, shrink=0.8, label="psu")
axes[0].set_ylabel(f"latitude [{ds['lat'].attrs['units']}]")
fig.suptitle(f"{path.name}: {ds.attrs['Conventions']}, lam = {float(ds['lam'][0]):.2g} "
             f"({ds.attrs['lam_rule']}), red circles: robots read")
plt.show()
