"""
Why the topology matters: trace, resolved modes and energy
==========================================================

The trace of the observability Gramian, ``tr W_O``, is bounded for every choice of k read
robots by Theorem 1 (the sums of the k smallest and largest modal weights, SPEC §4). But
the trace alone misleads: a chain keeps its values local and so has the *larger* trace,
while it reconstructs far worse. What tells the topologies apart is how many modes the read
robots resolve, the eigenvalues of ``G`` above lambda (``G_effective_rank``), and, against
noise, the Laplacian energy ``H`` (SPEC §5): about N^2 / 12 on a chain, N log N on a grid.
"""

import os

import matplotlib.pyplot as plt
import torch

import torchfield as tf

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
side = 6 if QUICK else 10
n, ks = side * side, torch.arange(1, side * side + 1)
some = ks[:: max(1, n // 12)]

fig, (a, b, c) = plt.subplots(1, 3, figsize=(13, 3.8), layout="constrained")
for net, colour in ((tf.grid(side), "C0"), (tf.chain(n), "C1")):
    lower, upper = tf.trace_bounds(net, ks, T=50.0)
    first = torch.stack([tf.gramian_trace(net, net.first(int(k)), T=50.0) for k in ks])
    a.fill_between(ks, lower, upper, color=colour, alpha=0.2, label=f"{net.name}: Theorem 1")
    a.plot(ks, first, color=colour, label=f"{net.name}: first k robots")
    rank = [tf.observability_metrics(tf.Observer(net, net.first(int(k)), T=50.0, rate=10.0))
            ["G_effective_rank"] for k in some]
    b.plot(some, rank, "o-", color=colour, label=net.name)
    print(f"{net.name}: modes resolved by the first k = {', '.join(map(str, rank))}")
a.set(xlabel="k, robots read", ylabel="tr W_O(0, 50 s)  [s]", yscale="log", title="trace")
a.legend(fontsize=7)
b.plot(some, some, "k:", lw=1, label="k")
b.set(xlabel="k, robots read", ylabel="eigenvalues of G above lambda", title="modes resolved")
b.legend(fontsize=8)

sides = [4, 8, 16] if QUICK else [4, 8, 16, 32, 64, 128]
for make, label in ((tf.grid, "grid"), (lambda s: tf.chain(s * s), "chain")):
    H = [tf.laplacian_energy(make(s)) for s in sides]
    c.loglog([s * s for s in sides], H, "o-", label=label)
c.set_xticks([s * s for s in sides], labels=[str(s * s) for s in sides], minor=False)
c.xaxis.set_minor_formatter("")
c.set(xlabel="N robots", ylabel="Laplacian energy H  [s]", title="noise let through")
c.legend()
plt.show()
