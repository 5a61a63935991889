"""The CPU run of scripts/gpu_check.py: the same code path a CUDA machine runs, at tiny sizes."""

import itertools
import json
from pathlib import Path

import pytest
from conftest import python_script, run_in_process

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow  # ~40-80 s on 2 shared cores
def test_gpu_check_quick_cpu(tmp_path, capfd):
    # --no-budget: every row runs in full whatever the load on the machine, so the rows (and
    # the assertions on them) do not depend on the wall clock. The spectral propagator covers
    # every route the CPU run has (rows, modal, refinement); chebyshev adds the matrix-free CG,
    # whose unbounded solves would take minutes here. `python scripts/gpu_check.py ...`, run in
    # this process (its `pytest -m gpu` step is still a subprocess).
    script = str(ROOT / "scripts" / "gpu_check.py")
    proc = run_in_process(
        capfd, python_script(script),
        [script, "--device", "cpu", "--quick", "--no-budget",
         "--props", "spectral", "--batches", "1", "--out", str(tmp_path)],
        cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert report["tests"]["failures"] == 0 and report["tests"]["errors"] == 0
    assert report["args"]["budget"] is None and report["args"]["row_budget"] is None  # no budget
    rows = report["rows"]
    assert not [r for r in rows if "error" in r]
    # nothing skipped: exactly one row per configuration and measurement
    assert report["skipped"] == []
    want = {(n, acc, "spectral", dt, 1, what) for n, acc, dt, what in itertools.product(
        (36, 100), ("rows", "scattered"), ("float32", "float64"),
        ("gradient", "reconstruct/auto", "reconstruct/cg"))}
    got = [(r["n"], r["accessible"], r["propagator"], r["dtype"], r["B"], r["what"]) for r in rows]
    assert sorted(got) == sorted(want)
    for r in rows:
        assert r["device"] == "cpu"
        assert r["repeats"] == 1  # the one timed call after the first, never cut by a clock
        assert r["k"] == r["side"] * max(1, round(r["side"] / 10))  # k ~ 0.1 N, whole rows
    # one table line per row, with its time
    table, extra = (tmp_path / "gpu_check.md").read_text().split("Routes beyond the core table")
    lines = [ln for ln in table.splitlines() if ln.startswith("| ") and not ln.startswith("| N ")]
    # the routes beyond the core table: each ran, agrees with the CPU float64 call, is certified
    routes_run = {r["what"]: r for r in report["routes"]}
    assert set(routes_run) == {"lost samples (30 %)", "switching schedule", "prior covariance",
                               "rows form, streamed", "lam by GCV, kernel-SVD",
                               "lam by GCV, band", "placement on a schedule"}
    for what, r in routes_run.items():
        assert "error" not in r and r["diff_to_cpu"] <= 1e-12, (what, r)
        assert r.get("converged", True) is True and what in extra
    assert routes_run["rows form, streamed"]["route"] == "direct/rows"
    assert routes_run["lam by GCV, kernel-SVD"]["route"] == "kernel-svd"
    assert routes_run["lam by GCV, band"]["route"] == "band"
    assert len(lines) == len(rows) and all(" ms |" in ln or " s |" in ln for ln in lines)
    recs = [r for r in rows if r["what"].startswith("reconstruct/")]
    routes = {r["route"] for r in recs}
    # whole rows -> the rows form; float32 -> refinement; scattered -> the modal form
    assert {"direct/rows", "direct/rows+refine", "direct/modal", "cg/rows"} <= routes
    assert {r["route"] for r in recs if r["accessible"] == "scattered"} <= {
        "direct/modal", "direct/modal+refine", "cg/modal", "cg/modal+refine"}
    assert all(r["route"].endswith("+refine") == (r["dtype"] == "float32") for r in recs)
    for r in recs:
        assert r["dist_to_exact"] is not None  # N <= 4096: every row has the CPU float64 reference
        assert r["dist_to_exact"] <= r["max_error_bound"], r
        assert r["dist_within_bound"], r
        assert r["converged"] == r["fields"] == 1 and not r["bounded"], r
        assert r["device_checks"]["iterations"] == r["device_checks"]["converged"] == "cpu"
    # the certified rows really are near the exact minimiser
    assert max(r["dist_to_exact"] for r in recs) < 1e-6
