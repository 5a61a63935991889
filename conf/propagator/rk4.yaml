# Classical RK4 with substeps sized for tol (any graph, no dense matrices).
name: rk4
tol: 1.0e-11
allow_slow: false  # true: run work estimated above 10 s instead of refusing it
