# Truncated Chebyshev expansion of exp(-L/rate) on the sparse Laplacian (any graph, no dense
# matrices); degree chosen so that truncation is within tol relative to ||x0|| at every
# sample. On the paper's grid: degree 11, 11 sparse products per sample against rk4's 472.
name: chebyshev
tol: 1.0e-13
allow_slow: false  # true: run work estimated above 10 s instead of refusing it
