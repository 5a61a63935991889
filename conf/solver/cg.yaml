# Conjugate gradients on the normal equations, products by the adjoint sweep.
# tol/max_iter null: the library's defaults (50 eps relative residual, max(500, 4N)).
method: cg
tol: null
max_iter: null
log_every: 100
