# The library chooses (the default): a direct solve where G has a closed form (grids read
# on whole rows at any N that fits; spectral propagators up to N = 8192), else CG with
# matrix-free sweeps. Needed by the lam rules (lam=gcv, ...).
method: auto
