# torch.optim.LBFGS with a strong-Wolfe line search on the adjoint gradient.
method: lbfgs
tol: 1.0e-10
max_iter: 1000
history_size: 20
log_every: 1
operator: auto
