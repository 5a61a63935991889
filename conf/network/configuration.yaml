# The degree sequence of another network (like: grid or chain, of n robots), wired at random
# (configuration model, simple and connected); robots keep that network's positions.
kind: configuration
n: 100
like: grid
seed: ${seed}
