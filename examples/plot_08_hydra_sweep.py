"""
A Hydra sweep and its collected table
=====================================

The ``torchfield`` application runs one reconstruction per job and sweeps any of its
settings with Hydra's ``-m``. ``torchfield-collect`` then reads the sweep folder and writes
one table: ``jobs.csv`` (a row per job) and ``groups.csv`` (means and intervals per group).
Here chain and grid are swept over the sensor ratio, as in the paper's Fig. 4.
"""

import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

QUICK = os.environ.get("TORCHFIELD_EXAMPLES_QUICK", "") not in ("", "0")
n, ratios = (36, "0.2,0.5") if QUICK else (100, "0.1,0.2,0.3,0.5")

sweep = Path(tempfile.mkdtemp()) / "sweep"
command = [sys.executable, "-m", "torchfield", "-m", "network=chain,grid", f"network.n={n}",
           f"sensors.ratio={ratios}", "solver=direct", "plot=false", f"hydra.sweep.dir={sweep}"]
print(" ".join(command[1:]))
subprocess.run(command, check=True, capture_output=True, text=True)
collect = [sys.executable, "-m", "torchfield.app.collect", str(sweep), "--no-plot"]
print(subprocess.run(collect, check=True, capture_output=True, text=True).stdout)

with open(sweep / "jobs.csv", newline="") as f:
    jobs = [row for row in csv.DictReader(f) if row["status"] == "finished"]
fig, ax = plt.subplots(figsize=(6, 4), layout="constrained")
for network in ("chain", "grid"):
    rows = sorted((float(r["ratio"]), float(r["rel_error"])) for r in jobs if r["network"] == network)
    ax.plot(*zip(*rows), "o-", label=f"{network}, N = {n}")
    for ratio, err in rows:
        print(f"{network:5} ratio {ratio:.2f}: relative error {err:.3g}")
ax.set(xlabel="sensor ratio k / N", ylabel="relative error", yscale="log",
       title="torchfield -m ...; torchfield-collect")
ax.legend()
plt.show()
