"""The CPU run of scripts/gpu_check.py: the same code path a CUDA machine runs, at tiny sizes."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow  # ~40 s on 2 shared cores (its own budget is 40 s)
def test_gpu_check_quick_cpu(tmp_path):
    proc = subprocess.run(
        [sys.executable, "scripts/gpu_check.py", "--device", "cpu", "--quick", "--out", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert (tmp_path / "gpu_check.md").read_text().count("\n| ") > 5
    assert report["tests"]["failures"] == 0 and report["tests"]["errors"] == 0
    rows = report["rows"]
    assert not [r for r in rows if "error" in r]
    grads = [r for r in rows if r["what"] == "gradient"]
    recs = [r for r in rows if r["what"].startswith("reconstruct/")]
    assert grads and recs
    for r in rows:
        assert math.isfinite(r["seconds"]) and r["seconds"] > 0
        assert r["device"] == "cpu"
    routes = {r["route"] for r in recs}
    # whole rows -> the rows form; float32 -> refinement; scattered -> the modal form
    assert {"direct/rows", "direct/rows+refine", "direct/modal", "cg/rows"} <= routes
    with_ref = [r for r in recs if r["dist_to_exact"] is not None]
    assert len(with_ref) == len(recs)  # N <= 4096: every row has the CPU float64 reference
    for r in with_ref:
        assert r["dist_to_exact"] <= r["max_error_bound"], r
        assert r["dist_within_bound"], r
        assert r["device_checks"]["iterations"] == r["device_checks"]["converged"] == "cpu"
    # the certified rows really are near the exact minimiser
    certified = [r for r in with_ref if r["converged"] == r["fields"]]
    assert certified and max(r["dist_to_exact"] for r in certified) < 1e-6
    # skipped rows say why
    assert all(s["reason"] for s in report["skipped"])
