"""Memory estimates before large allocations: torchfield.memory, the app's job estimate and the
lattice builders. Every refusal here is instant and allocates nothing large."""

from __future__ import annotations

import re
import tracemalloc

import pytest
from hydra import compose, initialize_config_dir

import torchfield as tf
from torchfield.app import build as build_mod
from torchfield.app.build import check_job_memory, job_memory
from torchfield.app.config import register, to_config
from torchfield.app.main import config_dir
from torchfield.app.run import run_job
from torchfield.memory import (
    ENV_VAR,
    MemoryLimitError,
    available_bytes,
    check_memory,
    estimate_bytes,
    format_bytes,
    memory_limit,
)

register()
GiB = 1024**3


def _conf(overrides):
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3", job_name="test"):
        return to_config(compose(config_name="config", overrides=list(overrides)))


@pytest.fixture
def limit_4g(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "4G")
    return 4 * GiB


def test_estimate_bytes_is_exact_integer_arithmetic():
    assert estimate_bytes(40000, 40000) == 40000 * 40000 * 8 == 12_800_000_000
    assert estimate_bytes(10**7, 10**7, itemsize=4, copies=2) == 8 * 10**14
    assert estimate_bytes(501, 3, copies=1.5) == 501 * 3 * 8 * 3 // 2
    with pytest.raises(ValueError, match="negative dimension"):
        estimate_bytes(-1, 3)


def test_format_bytes():
    assert format_bytes(512) == "512 B"
    assert format_bytes(12_800_000_000) == "11.9 GiB"
    assert format_bytes(1536) == "1.5 KiB"


@pytest.mark.parametrize("value, want", [
    ("8G", 8 * GiB), ("512M", 512 * 1024**2), ("1.5T", int(1.5 * 1024**4)), ("8000000000", 8_000_000_000),
    ("2GiB", 2 * GiB), ("off", None),
])
def test_limit_from_the_environment(monkeypatch, value, want):
    monkeypatch.setenv(ENV_VAR, value)
    assert memory_limit()[0] == want


def test_limit_as_a_percentage_of_available(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "50%")
    avail = available_bytes()
    lim, source = memory_limit()
    assert avail and abs(lim - avail // 2) < 0.05 * avail  # available memory moves a little
    assert "50%" in source


def test_bad_limit_is_a_clear_error(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "lots")
    with pytest.raises(ValueError, match=rf"{ENV_VAR}='lots': expected bytes"):
        check_memory(1, "x")


def test_default_limit_is_a_fraction_of_meminfo(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    with open("/proc/meminfo") as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable:"))
    lim, source = memory_limit()
    assert abs(lim - 0.8 * kb * 1024) < 0.05 * kb * 1024 and "80%" in source


def test_check_memory_refuses_with_estimate_limit_and_hint(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    check_memory(10, "ten bytes", limit=100)  # fits: nothing happens
    with pytest.raises(MemoryLimitError) as e:
        check_memory(12_800_000_000, "a dense 40000 x 40000 matrix", hint="use solver=cg", limit=4 * GiB)
    msg = str(e.value)
    assert msg.startswith("a dense 40000 x 40000 matrix would need about 11.9 GiB, more than the memory "
                          "limit of 4 GiB (the limit passed in); use solver=cg.")
    assert ENV_VAR in msg
    assert isinstance(e.value, MemoryError) and (e.value.nbytes, e.value.limit) == (12_800_000_000, 4 * GiB)


def test_argument_beats_environment(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "1K")
    check_memory(10_000, "x", limit=20_000)
    with pytest.raises(MemoryLimitError, match=rf"{ENV_VAR}=1K"):
        check_memory(10_000, "x")


# ------------------------------------------------------- the app's cases, refused at once
@pytest.mark.parametrize("overrides, words", [
    (["network=grid", "network.n=null", "network.l1=1000", "network.l2=10000"],
     "the observations: (M+1) x k = 501 x 3000000 samples would need about 33.6 GiB"),
    (["network=chain", "network.n=10000000"],
     "the observations: (M+1) x k = 501 x 3000000 samples would need about 33.6 GiB"),
    (["solver=direct", "network.n=40000"],
     "a direct solve's dense N x N matrix G + lam I and its Cholesky factor (N=40000) would need about 23.8 GiB"),
    (["network=random_geometric", "network.n=100000"], "distance and index matrices would need about 224 GiB"),
    (["propagator=eigh", "network.n=40000"], "propagator=eigh's dense N x N matrices (N=40000)"),
])
def test_jobs_too_large_are_refused_before_anything_is_built(limit_4g, monkeypatch, tmp_path, overrides, words):
    conf = _conf(overrides)
    monkeypatch.setattr(build_mod, "build_network", lambda *a: pytest.fail("the network was built"))
    import torchfield.app.run as run_mod

    monkeypatch.setattr(run_mod, "build_network", lambda *a: pytest.fail("the network was built"))
    tracemalloc.start()
    try:
        with pytest.raises(MemoryLimitError) as e:
            run_job(conf, tmp_path / "run")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert words in str(e.value) and "more than the memory limit of 4 GiB" in str(e.value)
    assert peak < 50 * 1024**2  # no big allocation on the way to the refusal
    err = (tmp_path / "run" / "error.json").read_text()
    assert "MemoryLimitError" in err


def test_the_default_job_fits(limit_4g):
    conf = _conf([])
    check_job_memory(conf)
    est = {what.split(":")[0]: n for what, n, _ in job_memory(conf)}
    assert est["the observations"] == 501 * 30 * 8 * 3


def test_reference_solve_too_large_is_skipped_not_failed(monkeypatch, tmp_path):
    import json

    import torchfield.app.run as run_mod

    monkeypatch.setattr(run_mod, "reference_memory", lambda n, itemsize=8: 10**15)  # 1 PB
    run_job(_conf(["network.n=16", "plot=false", "solver=cg"]), tmp_path / "run")
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["status"] == "finished" and m["dist_to_exact"] is None
    assert m["dist_to_exact_note"].startswith("the direct solve behind dist_to_exact (N=16) would need about 909 TiB")


# ------------------------------------------------------------------- networks.py refusals
@pytest.mark.parametrize("make, words", [
    (lambda: tf.grid(100000).edges, "the edges of grid(100000x100000)"),
    (lambda: tf.torus(50000, 50000).positions, "the positions of torus(50000x50000)"),
    (lambda: tf.chain(10**9).edges, "the edges of chain(1000000000)"),
    (lambda: tf.random_geometric(200000, 0.01), "random_geometric(n=200000)'s pairwise distances"),
    (lambda: tf.grid(30000).laplacian(layout="dense"), "the edges of grid(30000x30000)"),
])
def test_lattice_builders_refuse_what_cannot_fit(limit_4g, make, words):
    tracemalloc.start()
    try:
        with pytest.raises(MemoryLimitError, match=words.replace("(", r"\(").replace(")", r"\)")):
            make()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * 1024**2


def test_dense_laplacian_refused_by_its_own_size(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "1M")
    net = tf.chain(1000)  # edges fit; the dense 1000 x 1000 Laplacian (7.6 MiB) does not
    assert net.edges.shape == (999, 2)
    with pytest.raises(MemoryLimitError, match=r"the dense 1000 x 1000 Laplacian of chain\(1000\)"):
        net.laplacian(layout="dense")
    assert net.laplacian(layout="sparse").shape == (1000, 1000)


# ------------------------------------------------- the library's own routes, refused at once
BYTES = r"\d+(\.\d+)?(e\+\d+)? (B|KiB|MiB|GiB|TiB|PiB)"
N_BIG = 100000 * 100000  # tf.grid(100000) is a 100000 x 100000 lattice: 1e10 robots


@pytest.mark.parametrize("call, nbytes, words", [
    # spectral propagator: eigenvalues (N float64) and exp(-h lam) with its temporary
    (lambda: tf.Observer(tf.grid(100000), list(range(30))), 3 * 8 * N_BIG,
     "the spectral propagator's eigenvalues and decay factors (N=10000000000, G=1)"),
    # M = 1e9: times, weights and one series of k = 1 robot, float64
    (lambda: tf.Observer(tf.grid(5), [0], T=1e6, rate=1e3), 8 * (10**9 + 1) * 3,
     "the sample times, trapezoid weights and one observed series"),
    # grid spectrum (N) and its reciprocals (N)
    (lambda: tf.laplacian_energy(tf.grid(100000)), 2 * 8 * N_BIG, "the Laplacian spectrum of grid(100000x100000)"),
    (lambda: tf.gramian_trace(tf.grid(100000), [0, 1]), 8 * N_BIG, "the Gramian diagonal of grid(100000x100000)"),
    # V, the kernel K, one temporary (N x N each) and K's eigenvectors: 4 N^2 float64
    (lambda: tf.place_sensors(tf.grid(100000), 10), 4 * 8 * N_BIG**2, "sensor placement by dopt"),
    (lambda: tf.place_sensors(tf.chain(50000), 10), 4 * 8 * 50000**2, "sensor placement by dopt"),
])
def test_library_routes_refuse_what_cannot_fit(limit_4g, call, nbytes, words):
    import time

    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(MemoryLimitError) as e:
            call()
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    msg = str(e.value)
    assert e.value.nbytes == nbytes and e.value.limit == 4 * GiB
    assert msg.startswith(words) and "more than the memory limit of 4 GiB" in msg
    assert re.search(rf"would need about {BYTES}", msg), msg
    assert seconds < 1.0 and peak < 10 * 1024**2


def test_observer_estimate_follows_the_propagator(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "100M")
    net = tf.chain(3000)
    with pytest.raises(MemoryLimitError, match=r"propagator=eigh's dense N x N matrices \(N=3000, G=1\)") as e:
        tf.Observer(net, [0], T=1.0, rate=10.0, propagator="eigh")
    assert e.value.nbytes == 3 * 3000 * 3000 * 8  # Laplacian, eigenvectors, workspace
    obs = tf.Observer(net, [0], T=1.0, rate=10.0, propagator="spectral")  # O(N): fits
    assert obs.n == 3000


def test_small_library_jobs_are_not_refused(limit_4g):
    net = tf.grid(10)
    assert tf.Observer(net, net.first(30)).M == 500
    assert tf.place_sensors(tf.chain(30), 3, refine=None).k == 3
    assert tf.laplacian_energy(net) > 0 and float(tf.gramian_trace(net, net.first(3))) > 0


@pytest.mark.parametrize("make, form, want", [
    # dense and modal: G x N x N, three copies (matrix, factor, workspace); grid(4x3): N = 12
    (lambda: tf.Observer(tf.grid(4, 3), [0, 5], T=1.0, propagator="spectral"), "dense", 3 * 12 * 12 * 8),
    (lambda: tf.Observer(tf.grid(4, 3), [0, 5], T=1.0, propagator="spectral"), "modal", 3 * 12 * 12 * 8),
    (lambda: tf.Observer([tf.chain(6), tf.chain(6)], [0], T=1.0, propagator="eigh"), "dense", 3 * 2 * 6 * 6 * 8),
    (lambda: tf.Observer(tf.grid(4, 3), [0, 5], T=1.0, propagator="spectral", dtype=__import__("torch").float32),
     "modal", 3 * 12 * 12 * 4),
    # rows: one l2 x l2 block per column frequency, l1 of them: 4 blocks of 3 x 3
    (lambda: tf.Observer(tf.grid(4, 3), list(range(8)), T=1.0, propagator="spectral"), "rows", 3 * 4 * 3 * 3 * 8),
])
def test_normal_equation_forms_estimate_their_gramian_exactly(monkeypatch, make, form, want):
    obs = make()
    monkeypatch.setenv(ENV_VAR, "1")  # every estimate is refused: the error carries it
    with pytest.raises(MemoryLimitError, match=f"the {form} form of the sampled Gramian") as e:
        obs.normal_equations(form=form)
    assert e.value.nbytes == want
