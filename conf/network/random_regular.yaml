# A uniformly random connected d-regular graph (degree-matched to a torus for d = 4);
# robots where a chain of n would stand.
kind: random_regular
n: 100
degree: 4
seed: ${seed}
