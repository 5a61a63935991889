# torch.optim.Adam on the adjoint gradient; lr null = 1 % of the data's scale.
method: adam
tol: 1.0e-8
max_iter: 5000
lr: null
log_every: 500
operator: auto
