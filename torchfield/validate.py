"""Checks of user-given arguments, below every module that takes them (a leaf: it imports
nothing of the package), so that one rule and one message serve every entry point: numbers,
the Tikhonov weight lam, the number of accessible robots k, lists of robot indices,
matrices, and keywords renamed in the public API."""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
import torch

__all__ = ["check_covariance", "check_k", "check_lam", "index_list", "positive_number",
           "renamed_keyword"]

_F64 = torch.float64
_Fn = TypeVar("_Fn", bound=Callable[..., Any])


def positive_number(x, what: str) -> float:
    """``x`` as a float, refused unless it is a finite real number > 0 (``what`` names it)."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{what} must be a number, got {x!r}")
    x = float(x)
    if not (x > 0 and math.isfinite(x)):
        raise ValueError(f"{what} must be a finite number > 0, got {x}")
    return x


def check_lam(lam, what: str = "regularisation lam") -> float:
    """A Tikhonov weight: a finite real number >= 0 (a Python or numpy number, or a one-element
    real tensor; booleans and strings refused)."""
    scalar = isinstance(lam, (int, float, np.integer, np.floating)) or (
        isinstance(lam, torch.Tensor) and lam.numel() == 1 and not lam.dtype.is_complex
        and lam.dtype != torch.bool)
    if isinstance(lam, bool) or not scalar:
        raise TypeError(f"{what} must be a number >= 0, got {lam!r}")
    lam = float(lam)
    if not (lam >= 0 and math.isfinite(lam)):
        raise ValueError(f"{what} must be a finite number >= 0, got {lam}")
    return lam


def check_k(k, n: int) -> int:
    """A number of accessible robots: an integer (Python or numpy; not a float, not a bool)
    with ``1 <= k <= n``."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise TypeError(f"number of accessible robots k must be an integer, got {k!r}")
    k = int(k)
    if not 1 <= k <= n:
        raise ValueError(f"number of accessible robots k must satisfy 1 <= k <= N={n}, got {k}")
    return k


def index_list(x, n: int, what: str) -> list[int]:
    """Robot indices ``x`` (a sequence or 1-D tensor of integers, each in ``0..n-1``, no
    repeats) as a list; ``what`` names them in every refusal."""
    t = torch.as_tensor(x) if not isinstance(x, torch.Tensor) else x
    if t.dtype == torch.bool:
        raise TypeError(f"{what} must be a list of robot indices, not a boolean mask")
    if (t.is_floating_point() or t.is_complex()) and not (
            torch.isfinite(t).all() and torch.equal(t, t.round())):
        raise TypeError(f"{what} must be integer robot indices, got {x!r}")
    if t.dim() > 1:
        raise ValueError(f"{what} must be a 1-D list of robot indices, got shape {tuple(t.shape)}")
    vals = [int(v) for v in t.reshape(-1).tolist()]
    bad = [v for v in vals if not 0 <= v < n]
    if bad:
        raise ValueError(f"{what} has out-of-range robot indices {bad[:10]} (robots are 0..{n - 1})")
    if len(set(vals)) != len(vals):
        dup = sorted({v for v in vals if vals.count(v) > 1})
        raise ValueError(f"{what} has duplicate robot indices {dup[:10]}")
    return vals


def check_covariance(C, n: int, what: str = "prior_cov") -> torch.Tensor:
    """A user's covariance matrix as a float64 CPU tensor (N, N): finite, symmetric (to 1e-10
    relative; the symmetric part is returned) and positive definite (a Cholesky factorisation
    succeeds), each refusal naming ``what``."""
    if isinstance(C, torch.Tensor):
        t = C.detach().to("cpu", _F64)
    else:
        try:
            t = torch.as_tensor(np.asarray(C, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{what} must be an (N, N) array of numbers, got {type(C).__name__}") from exc
    if t.shape != (n, n):
        raise ValueError(f"{what} must have shape (N, N) = ({n}, {n}), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{what} has non-finite entries")
    scale = float(t.abs().max())
    if scale == 0.0:
        raise ValueError(f"{what} is zero: it must be positive definite")
    if float((t - t.T).abs().max()) > 1e-10 * scale:
        raise ValueError(f"{what} must be symmetric (|C - C^T| <= 1e-10 max|C|)")
    t = 0.5 * (t + t.T)
    _, info = torch.linalg.cholesky_ex(t)
    if int(info) != 0:
        raise ValueError(f"{what} must be positive definite (its Cholesky factorisation failed); "
                         "add a small multiple of the identity (a jitter)")
    return t


def renamed_keyword(old: str, new: str) -> Callable[[_Fn], _Fn]:
    """Decorator: the keyword ``old=`` still reaches the parameter ``new``, with a
    ``DeprecationWarning`` naming both; passing both is a ``TypeError``. Positional calls and
    ``new=`` are untouched, and the signature shown (``inspect.signature``) is the function's."""

    def decorate(f: _Fn) -> _Fn:
        @functools.wraps(f)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if old in kwargs:
                if new in kwargs:
                    raise TypeError(f"{f.__name__}() got both {old}= and {new}=; pass only {new}=")
                warnings.warn(f"{old}= is deprecated; use {new}=", DeprecationWarning, stacklevel=2)
                kwargs[new] = kwargs.pop(old)
            return f(*args, **kwargs)

        return cast(_Fn, wrapper)

    return decorate
