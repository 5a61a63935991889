# n robots uniform on the unit square, joined within radius; redrawn until connected.
kind: random_geometric
n: 100
radius: 0.2
seed: ${seed}
