# Watts-Strogatz rewiring of a base lattice (ring or torus of n robots) with probability p.
kind: watts_strogatz
n: 100
base: torus
p: 0.1
seed: ${seed}
