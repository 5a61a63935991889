# i.i.d. Gaussian measurement noise, seeded by `seed`; sweep seed=range(5) for intervals.
sigma: 0.01
