"""
Link weights known only roughly: calibration and the observability radius
=========================================================================

A real swarm never knows its link weights exactly. ``tf.calibrate`` fits them to measured
series (here from a few known training fields, with noise), each with a standard deviation
from the Gauss-Newton Hessian; ``tf.observability_radius`` says how large a change of the
weights would make the network unobservable from the read robots (docs/structure.md).
"""

import os

import matplotlib.pyplot as plt
import torch

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side, fields, sigma = (3 if QUICK else 5), (4 if QUICK else 8), 1e-4

gen = torch.Generator().manual_seed(0)
nominal = tf.grid(side)
true_w = nominal.weights * (1 + 0.2 * (torch.rand(nominal.num_edges, generator=gen, dtype=torch.float64) - 0.5))
net = tf.with_weights(nominal, true_w)  # the swarm as it is
acc = nominal.first(side)
obs = tf.Observer(net, acc, T=5.0)
x0 = torch.rand(fields, net.n, generator=gen, dtype=torch.float64)
y = obs.observe(x0, noise=sigma, generator=gen)

cal = tf.calibrate(nominal, acc, y, x0=x0, T=5.0, sigma=sigma)  # start from the nominal weights
err = (cal.weights - true_w).abs()
print(f"calibrated {nominal.num_edges} links: converged {cal.converged}, largest error "
      f"{float(err.max()):.1e} (largest std {float(cal.std.max()):.1e})")

radius = tf.observability_radius(net, acc, restarts=4 if QUICK else 24)
print(f"observability radius {radius.radius:.3f} (certified lower bound {radius.lower_bound:.2e})")

fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
e = torch.arange(nominal.num_edges)
a.errorbar(e, cal.weights - true_w, yerr=2 * cal.std, fmt="o", ms=3, label="fitted - true, +-2 std")
a.plot(e, nominal.weights - true_w, "x", color="C3", ms=4, label="nominal - true")
a.axhline(0, color="k", lw=0.5)
a.set(xlabel="link (order of net.edges)", ylabel="weight error  [1/s]", title="calibration")
a.legend(fontsize=8)
b.bar(e, radius.delta.abs(), color="C2")
b.set(xlabel="link", ylabel="|delta|  [1/s]",
      title=f"the smallest change that hides a mode: ||delta|| = {radius.radius:.3f}")
plt.show()
