import os
import runpy
import subprocess
import sys

# The suite runs tiny dense problems on 2 shared cores. numpy's and scipy's OpenBLAS start one
# thread per core unless told otherwise, and on a loaded machine their spinning threads made the
# dense scipy references 30-100x slower (a test of 2.4 s took 229 s; tests/test_solvers.py ~10
# minutes instead of 1). OpenBLAS reads these once, when numpy/scipy are first imported, which is
# here (below): one BLAS thread, unless the caller chose a count. Child processes inherit it.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np
import pytest
import scipy.linalg
import torch


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    np.random.seed(0)


def dense_series(L, acc, x0, T, rate):
    """Independent reference: y_m = C expm(-L t_m) x0 with scipy, (B, M+1, k)."""
    L = np.asarray(L, dtype=float)
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    M = round(T * rate)
    out = np.empty((x0.shape[0], M + 1, len(acc)))
    for m in range(M + 1):
        E = scipy.linalg.expm(-L * m / rate)
        out[:, m] = (x0 @ E.T)[:, acc]
    return out


def trapezoid(M, rate):
    w = np.full(M + 1, 1.0 / rate)
    w[0] = w[-1] = 0.5 / rate
    return w


def dense_gramian(L, acc, T, rate):
    """Independent sampled Gramian: sum_m w_m E_m^T C^T C E_m with scipy expm."""
    L = np.asarray(L, dtype=float)
    M = round(T * rate)
    w = trapezoid(M, rate)
    G = np.zeros_like(L)
    for m in range(M + 1):
        E = scipy.linalg.expm(-L * m / rate)[acc]
        G += w[m] * E.T @ E
    return G


requires_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


# The suite runs tiny problems on 2 shared cores: intra-op threads only add synchronisation
# (sparse CSR products were seen 100x slower with 2 threads on a loaded machine). To check that
# results do not hang on the thread count, run with TORCHFIELD_TEST_THREADS=2 (and OMP_NUM_THREADS).
torch.set_num_threads(int(os.environ.get("TORCHFIELD_TEST_THREADS", "1")))



def mp_minimiser(L, acc, T, rate, y, lam, prior=None, dps=60):
    """The 60-digit minimiser of J (torchfield.reference, mpmath): an independent algorithm in
    independent arithmetic."""
    from torchfield.reference import exact_minimiser

    return exact_minimiser(L, acc, T, rate, y, lam, prior=prior, dps=dps)


# ------------------------------------------------------------ a command run in this process
def _logging_state():
    import logging

    loggers = [logging.getLogger(), *(lg for lg in list(logging.Logger.manager.loggerDict.values())
                                      if isinstance(lg, logging.Logger))]
    return {lg: (lg.handlers[:], lg.level, lg.propagate, lg.disabled) for lg in loggers}


def _restore_logging(saved):
    kept = {id(h) for handlers, *_ in saved.values() for h in handlers}
    for lg, (handlers, *_) in _logging_state().items():
        for h in handlers:
            if id(h) not in kept:  # configured by the command (Hydra's console and log file)
                lg.removeHandler(h)
                h.close()
    for lg, (handlers, level, propagate, disabled) in saved.items():
        lg.handlers = handlers
        lg.setLevel(level)  # (clears the loggers' level caches)
        lg.propagate, lg.disabled = propagate, disabled


def run_in_process(capfd, target, argv, cwd=None, env=None):
    """What ``subprocess.run([sys.executable, ...], capture_output=True, text=True)`` returns,
    for a command run in this process instead (no new interpreter importing torch again):
    ``target()`` with ``sys.argv = argv``, in the folder ``cwd``, with ``env`` as the whole
    environment (as a child process gets it). The exit status is the interpreter's: SystemExit's
    code (None: 0; an int: itself; anything else is printed to stderr: 1), an uncaught exception
    prints its traceback: 1. stdout and stderr are what reached the file descriptors 1 and 2
    (``capfd``), from the command and from the processes it starts. What the command changes in
    the process is put back: the environment, argv, sys.path, the folder, the SIGTERM handler,
    the warning filters, torch's thread count and the logging configuration (Hydra's job logging
    replaces the root logger's handlers)."""
    import signal
    import traceback
    import warnings

    saved_env, saved_argv, saved_cwd, saved_path = dict(os.environ), sys.argv[:], os.getcwd(), sys.path[:]
    saved_term = signal.getsignal(signal.SIGTERM)
    saved_logging = _logging_state()
    saved_threads = torch.get_num_threads()
    capfd.readouterr()  # what was written before is not this command's
    code = 0
    try:
        with warnings.catch_warnings():
            if env is not None:
                os.environ.clear()
                os.environ.update(env)
            # The warning filters a new interpreter starts with (pytest's show every warning)
            warnings.resetwarnings()
            for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                             ResourceWarning):
                warnings.simplefilter("ignore", category)
            warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
            options = [o for o in os.environ.get("PYTHONWARNINGS", "").split(",") if o]
            if hasattr(warnings, "_processoptions"):  # what the interpreter does with them
                warnings._processoptions(options)
            elif "ignore" in options:
                warnings.simplefilter("ignore")
            sys.argv = list(argv)
            if cwd is not None:
                os.chdir(cwd)
            try:
                target()
            except SystemExit as e:
                code = e.code
            except KeyboardInterrupt:
                raise
            except BaseException:  # noqa: BLE001 -- the interpreter prints it and exits with 1
                traceback.print_exc()
                code = 1
            if code is None:
                code = 0
            elif not isinstance(code, int):
                sys.stderr.write(f"{code}\n")
                code = 1
            sys.stdout.flush()
            sys.stderr.flush()
    finally:
        os.environ.clear()
        os.environ.update(saved_env)
        sys.argv, sys.path[:] = saved_argv, saved_path
        os.chdir(saved_cwd)
        signal.signal(signal.SIGTERM, saved_term)
        _restore_logging(saved_logging)
        if torch.get_num_threads() != saved_threads:
            torch.set_num_threads(saved_threads)
    out = capfd.readouterr()
    return subprocess.CompletedProcess(list(argv), code, out.out, out.err)


def python_m(module):
    """The ``target`` of run_in_process for ``python -m MODULE``: the module run as ``-m`` runs
    it (as ``__main__``), with the working folder first on sys.path."""
    def run():
        sys.path.insert(0, os.getcwd())
        runpy.run_module(module, run_name="__main__", alter_sys=True)

    return run


def python_script(path):
    """The ``target`` of run_in_process for ``python PATH``: the script run as ``__main__``, with
    its folder first on sys.path."""
    def run():
        sys.path.insert(0, os.path.dirname(os.path.abspath(path)))
        runpy.run_path(str(path), run_name="__main__")

    return run


@pytest.fixture
def two_threads():
    """torch at 2 intra-op threads for the test (the suite runs at 1), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)
