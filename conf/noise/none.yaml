# Noise-free measurements (the paper).
sigma: 0.0
