# @package _global_
# Paper Figs. "bound 100", "performance" and the metrics-vs-error study.
# For the N = 10000 bounds: experiment=paper_observability observability.n=10000
# observability.figures=[trace_bounds]
mode: observability
observability:
  n: 100
  figures: [trace_bounds, energy, metrics_vs_error]
T: 50.0
rate: 10.0
lam: 1.0e-6
