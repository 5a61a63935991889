# k = round(ratio * N) robots chosen by an experimental-design criterion (SPEC §8):
# dopt (log det), aopt (total posterior variance), eopt (smallest eigenvalue), trace (tr W_O).
kind: placed
ratio: 0.3
criterion: dopt
