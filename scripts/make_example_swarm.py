"""Make the synthetic example swarm log shipped in torchfield/data/example_swarm/.

SYNTHETIC: 60 robots uniform in a 400 m x 300 m area, linked within 92 m with gain 0.15 1/s;
the field a smooth temperature bump (degC) on that area; 8 robots read at 5 Hz for 30 s with
noise sigma = 0.01 degC; 7 % of the samples lost at random (rows left out of samples.csv).

    python scripts/make_example_swarm.py [OUT]     # default torchfield/data/example_swarm
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

import torchfield as tf

N, WIDTH, HEIGHT, RADIUS, GAIN = 60, 400.0, 300.0, 92.0, 0.15
K, RATE, T, SIGMA, LOSS = 8, 5.0, 30.0, 0.01, 0.07


def make(seed: int = 7) -> tf.SwarmLog:
    rng = np.random.default_rng(seed)
    while True:  # a connected swarm
        pos = rng.uniform(0, 1, (N, 2)) * [WIDTH, HEIGHT]
        d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
        i, j = np.nonzero(np.triu(d <= RADIUS, 1))
        net = tf.from_edges(np.stack([i, j], 1), N, np.full(len(i), GAIN), positions=pos)
        if net.is_connected:
            break
    truth = 14.0 + 2.0 * tf.gaussian_field(net.positions, center=(0.35, 0.6), width=0.25,
                                           domain=(0, WIDTH, 0, HEIGHT))
    acc = np.sort(rng.choice(N, K, replace=False))
    obs = tf.Observer(net, acc, T=T, rate=RATE)
    y = obs.observe(truth, noise=SIGMA, generator=torch.Generator().manual_seed(seed)).numpy()
    kept = rng.random(y.shape) >= LOSS
    m, a = np.nonzero(kept)
    times = [m[a == c] / RATE for c in range(K)]
    values = [y[m[a == c], c] for c in range(K)]
    return tf.SwarmLog.from_arrays(
        np.round(pos, 2), np.stack([i, j], 1), times, values, weights=np.full(len(i), GAIN),
        accessible=acc, robots=[f"r{r:02d}" for r in range(N)], quantity="water temperature",
        units="degC", rate=RATE,
        provenance="SYNTHETIC example made by scripts/make_example_swarm.py (seed 7): a smooth "
                   "bump 14 + 2 exp(-|p - c|^2 / (2 (0.25 * 400 m)^2)) degC, c = (140 m, 180 m); "
                   "noise 0.01 degC; 7 % of samples lost",
        meta={"synthetic": True, "truth_degC": [round(float(v), 6) for v in truth]})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", type=Path,
                    default=Path(__file__).resolve().parents[1] / "torchfield" / "data" / "example_swarm",
                    help="the folder to write (default: the shipped example, torchfield/data/example_swarm)")
    args = ap.parse_args(argv)
    make().write(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
