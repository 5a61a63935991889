"""
Your own swarm's log: from files on disk to a map and a NetCDF file
===================================================================

A swarm log is a folder of CSV files -- ``robots.csv`` (positions in metres or degrees),
``links.csv`` (link weights in 1/s), ``samples.csv`` (``time,robot,value``, one row per
sample received) and ``swarm.json`` (the quantity, its units, the nominal rate) -- or the
same in one CF-1.8 timeSeries NetCDF file. The log here is **synthetic**, shipped with
torchfield and made by ``scripts/make_example_swarm.py``: 60 robots in a 400 m x 300 m area,
8 read at 5 Hz for 30 s, 7 % of the samples lost. lambda is chosen by GCV and the noise level
sigma by the evidence; there is no ground truth to compare with, so the map shows the
estimate and its posterior standard deviation.
"""

import tempfile
from pathlib import Path

import torchfield as tf
from torchfield.plots import estimate_map_figure

log = tf.read_swarm(tf.swarmlog.EXAMPLE)       # or tf.read_swarm("path/to/your/log")
print(log)
obs, y = log.observer(), log.y                  # the 5 Hz grid; a lost sample is a NaN of y
post = tf.posterior(obs, y, lam="gcv", sigma=None, prior="consensus")  # sigma by the evidence
out = Path(tempfile.mkdtemp())
log.write_estimate(out / "estimate.nc", post, post)
print(f"lam = {float(post.lam):.3g} s, sigma = {float(post.sigma):.3g} {log.units}; wrote {out}")
fig = estimate_map_figure(log.positions, post.mean, post.std, accessible=log.accessible,
                          quantity=log.quantity, units=log.units)
