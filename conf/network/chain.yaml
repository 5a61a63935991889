# The path graph on n robots, laid on the sqrt(n) x sqrt(n) lattice in serpentine order.
kind: chain
n: 100
