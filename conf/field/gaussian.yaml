# The paper's test bump exp(-|p - center|^2 / (2 width^2)) on the unit square.
kind: gaussian
center: [0.5, 0.5]
width: 0.15
amplitude: 1.0
