# The periodic grid; shape from n, l1, l2 as for the grid (sides >= 3).
kind: torus
n: 100
l1: null
l2: null
