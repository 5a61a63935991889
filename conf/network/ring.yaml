# The cycle graph on n >= 3 robots, laid like a chain.
kind: ring
n: 100
