# Truncated Chebyshev expansion of exp(-L/rate) on the sparse Laplacian (any graph, no dense
# matrices); degree chosen for tol relative to ||x0|| at every sample. ~25x fewer sparse
# products than rk4 on the paper's grid.
name: chebyshev
tol: 1.0e-13
