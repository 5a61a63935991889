# The first k = round(ratio * N) robots (at least 1): the paper's accessible region.
kind: first
ratio: 0.3
count: null
