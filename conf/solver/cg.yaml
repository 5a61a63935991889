# Conjugate gradients on the normal equations. operator auto: products with the closed-form
# Gramian for spectral propagators up to N = 4096, else a forward and an adjoint sweep each.
# tol/max_iter null: the library's defaults (50 eps relative residual, max(1000, 4N)).
method: cg
tol: null
max_iter: null
log_every: 100
operator: auto
