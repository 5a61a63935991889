# Cholesky of G + lam I (dense: moderate N only); the exact minimiser x*.
method: direct
