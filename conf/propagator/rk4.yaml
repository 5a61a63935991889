# Classical RK4 with substeps sized for tol (any graph, no dense matrices).
name: rk4
tol: 1.0e-11
