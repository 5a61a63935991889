"""
Noisy data: lambda from the data, and a band for every robot
============================================================

With measurement noise the paper's lambda = 1e-6 amplifies the noise. ``choose_lam`` picks
lambda from the data alone (here by generalised cross-validation, SPEC §7) and
``posterior`` gives every robot's estimate a standard deviation. About 95 % of the true
values should fall inside the 95 % bands.
"""

import os

import matplotlib.pyplot as plt
import torch

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side, sigma = (6 if QUICK else 10), 0.01

net = tf.grid(side)
obs = tf.Observer(net, net.ratio(0.3), T=50.0, rate=10.0)
truth = tf.gaussian_field(net.positions)
y = obs.observe(truth, noise=sigma, generator=torch.Generator().manual_seed(0))

choice = tf.choose_lam(obs, y, rule="gcv")
lam = float(choice.lam)
post = tf.posterior(obs, y, lam, sigma, noise="iid")
lo, hi = post.interval(0.95)
inside = ((truth >= lo) & (truth <= hi)).double().mean().item()
err = (post.mean - truth).norm() / truth.norm()
print(f"GCV chose lam = {lam:.3g}; error {100 * err:.1f} %; 95 % band holds {100 * inside:.0f} %")

fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained",
                           gridspec_kw={"width_ratios": [1, 2]})
a.loglog(choice.lams, choice.curve, label="GCV function V(lam)")
a.axvline(lam, color="C3", ls="--", label=f"chosen lam = {lam:.2g}")
a.set(xlabel="lam  [s]", ylabel="V(lam)", title="lambda from the data")
a.legend(fontsize=8)

robots = torch.arange(net.n)
b.fill_between(robots, lo, hi, color="C0", alpha=0.3, label="95 % posterior band")
b.plot(robots, post.mean, "C0", lw=1, label="estimate")
b.plot(robots, truth, "k.", ms=3, label="true value")
b.set(xlabel="robot label (southern rows first; the first 30 % are read)", ylabel="field value",
      title=f"sigma = {sigma}: {100 * inside:.0f} % of true values inside their band")
b.legend(fontsize=8)
plt.show()
