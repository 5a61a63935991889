"""The baseline selections of placement (``method="first"``, ``"random"``, ``"spread"``).

Baselines (``method=``): ``"first"`` (the paper's labels ``0..k-1``; with ``candidates``,
the lowest labels among them), ``"random"`` (uniform, seeded), ``"spread"``: chains and
rings evenly along the labels (every ``N/k``-th robot, centred); every other network a
well-spread set in the plane: farthest-point sampling on ``positions`` (from the robot
nearest the centroid, or from ``fixed``) followed by Lloyd iterations that move each chosen
robot to the candidate nearest the centroid of its Voronoi cell.
"""

from __future__ import annotations

import numpy as np
import torch

from ..networks import Network


def _spread(net: Network, k: int, cand: list[int], fixed: list[int], iters: int = 20) -> list[int]:
    free = [c for c in cand if c not in set(fixed)]
    m = k - len(fixed)
    if m == 0:
        return list(fixed)
    if net.kind in ("chain", "ring"):
        # evenly along the labels of the free candidates (centred in each of m equal runs)
        pos = np.floor((np.arange(m) + 0.5) * len(free) / m).astype(int)
        return list(fixed) + [free[p] for p in pos]
    X = net.positions.numpy()
    C = X[cand]
    chosen = list(fixed)
    if not chosen:
        chosen = [free[int(np.argmin(((X[free] - X.mean(0)) ** 2).sum(1)))]]
    d = np.min(((X[free][:, None] - X[chosen][None]) ** 2).sum(-1), axis=1)
    while len(chosen) < k:
        j = free[int(np.argmax(d))]
        chosen.append(j)
        d = np.minimum(d, ((X[free] - X[j]) ** 2).sum(1))
    # Lloyd: each free chosen robot moves to the candidate nearest its Voronoi cell's centroid
    nf = len(fixed)
    for _ in range(iters):
        owner = np.argmin(((C[:, None] - X[chosen][None]) ** 2).sum(-1), axis=1)
        new = list(chosen)
        taken = set(chosen[:nf])
        for q in range(nf, len(chosen)):
            cell = C[owner == q]
            target = cell.mean(0) if len(cell) else X[chosen[q]]
            order = np.argsort(((X[free] - target) ** 2).sum(1), kind="stable")
            for o in order:
                if free[o] not in taken:
                    new[q] = free[o]
                    taken.add(free[o])
                    break
        if new == chosen:
            break
        chosen = new
    return chosen


def _baseline(method: str, net: Network, k: int, cand: list[int], fixed: list[int],
              free: list[int], gen: torch.Generator | None) -> list[int]:
    """The set of a baseline ``method``: ``fixed`` and then the lowest free labels (``"first"``),
    uniform draws from ``gen`` (``"random"``) or a well-spread set (``"spread"``)."""
    if method == "first":
        return list(fixed) + free[: k - len(fixed)]
    if method == "random":
        pick = torch.randperm(len(free), generator=gen)[: k - len(fixed)].tolist()
        return list(fixed) + [free[p] for p in pick]
    return _spread(net, k, cand, fixed)
