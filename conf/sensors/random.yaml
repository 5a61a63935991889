# k = round(ratio * N) robots drawn uniformly with a seed.
kind: random
ratio: 0.3
count: null
seed: ${seed}
