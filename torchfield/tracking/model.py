"""The state-space model of a field that changes window by window, validated (SPEC §12).

``x_0 ~ N(p, P_0)`` with ``P_0 = tau^2 I`` (``prior_std=tau``) or ``C`` (``prior_cov=C``);
``x_{j+1} - p = F (x_j - p) + eps_j``, ``eps_j ~ N(0, Q)`` with ``Q = q I`` (``prior_std``) or
``Q = q C`` (``prior_cov``), ``F = a I`` (a number; ``a = 1`` the random walk, the default) or
an (N, N) matrix; every received sample carries i.i.d. noise ``N(0, sigma^2)``.

Everything here is checked from the arguments alone, before any Gramian is formed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..layout import _as_real, check_number

__all__ = ["EVIDENCE", "Model", "check_model"]

#: The word that asks for a parameter to be chosen by the marginal likelihood (SPEC §12).
EVIDENCE = "evidence"
_F64 = torch.float64


@dataclass
class Model:
    """The validated model of SPEC §12 (float64, CPU; anomaly coordinates ``x - p``).

    ``q``, ``sigma``, ``a`` hold numbers, or None where they are to be chosen (``free``).
    ``F`` is None for ``F = a I``, else the (N, N) matrix. ``C`` is the prior covariance (None
    for ``P_0 = tau^2 I``, ``Q = q I``)."""

    n: int
    prior: torch.Tensor  # (N,) the prior mean p
    tau: float | None  # prior_std, or None with prior_cov
    C: torch.Tensor | None  # prior_cov (N, N), or None
    q: float | None
    sigma: float | None
    a: float | None  # F = a I; None with a matrix F or when chosen
    F: torch.Tensor | None
    free: tuple = ()  # names chosen by the evidence: subset of ("q", "sigma", "a")

    @property
    def isotropic(self) -> bool:
        """``F = a I`` and ``P_0``, ``Q`` multiples of I (or of one C): the exact fast case of
        SPEC §12 (with C after whitening by its Cholesky factor)."""
        return self.F is None

    @property
    def L(self) -> torch.Tensor | None:
        """The Cholesky factor of the prior covariance C (None without C), cached."""
        if self.C is None:
            return None
        if self.__dict__.get("_L") is None:
            self.__dict__["_L"] = torch.linalg.cholesky(self.C)
        return self.__dict__["_L"]

    @property
    def v0(self) -> float:
        """The prior variance per mode in the fast route's coordinates: tau^2, or 1 with C."""
        return 1.0 if self.C is not None else self.tau ** 2

    @property
    def scale(self) -> float:
        """The prior variance per robot (field units^2): ``tau^2`` or ``mean diag C``."""
        return self.tau ** 2 if self.C is None else float(self.C.diagonal().mean())

    def with_values(self, **values) -> Model:
        """A copy with chosen values filled in (and nothing left free)."""
        fields = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        new = Model(**{**fields, **values})
        new.free = ()
        if "_L" in self.__dict__:
            new.__dict__["_L"] = self.__dict__["_L"]
        return new

    def P0(self) -> torch.Tensor:
        """``P_0`` (N, N)."""
        if self.C is not None:
            return self.C
        return self.tau ** 2 * torch.eye(self.n, dtype=_F64)

    def Q(self) -> torch.Tensor:
        """``Q = q I`` or ``q C`` (N, N)."""
        base = self.C if self.C is not None else torch.eye(self.n, dtype=_F64)
        return self.q * base

    def Fmat(self) -> torch.Tensor:
        """``F`` (N, N)."""
        return self.F if self.F is not None else self.a * torch.eye(self.n, dtype=_F64)

    def describe(self) -> str:
        f = "a matrix" if self.F is not None else f"{self.a:g} I"
        p0 = "prior_cov" if self.C is not None else f"({self.tau:g})^2 I"
        qq = f"{self.q:g} " + ("C" if self.C is not None else "I")
        return f"F = {f}, P0 = {p0}, Q = {qq}, sigma = {self.sigma:g}"


def _free_or_number(value, what: str, strict: bool, unit: str = ""):
    if isinstance(value, str):
        if value != EVIDENCE:
            raise ValueError(f"{what} must be a number or {EVIDENCE!r} (chosen by the marginal "
                             f"likelihood), got {value!r}")
        return None
    if value is None:
        raise ValueError(f"{what} is required: a number or {EVIDENCE!r}")
    return check_number(value, what, strict=strict, unit=unit)


def check_model(n: int, q, sigma, prior=None, prior_std=None, prior_cov=None, F=None,
                allow_free: bool = True) -> Model:
    """Validate the model's arguments for N robots (SPEC §12); nothing large is allocated but
    ``prior_cov``'s Cholesky factor (to prove it positive definite).

    Raises
    ------
    ValueError
        ``q < 0``, ``sigma <= 0``, neither or both of ``prior_std`` / ``prior_cov``, ``prior_cov``
        not (N, N), not finite, not symmetric or not positive definite, ``F`` of the wrong shape
        or not finite, a prior mean that is not (N,), or ``"evidence"`` where it is not allowed.
    TypeError
        On arguments of the wrong type.
    """
    qv = _free_or_number(q, "q (the variance of the field's change per window)", strict=False)
    sv = _free_or_number(sigma, "sigma (the noise standard deviation per sample)", strict=True)
    if (prior_std is None) == (prior_cov is None):
        raise ValueError("give one of prior_std (P0 = prior_std^2 I, Q = q I) or prior_cov "
                         "(P0 = prior_cov, Q = q prior_cov), the prior spread of the first window's field")
    tau, C = None, None
    if prior_std is not None:
        tau = check_number(prior_std, "prior_std (the prior standard deviation per robot)")
    else:
        C = _as_real(prior_cov, "prior_cov", _F64, "cpu")
        if C.shape != (n, n):
            raise ValueError(f"prior_cov must be (N, N) = ({n}, {n}), got {tuple(C.shape)}")
        if not bool(torch.isfinite(C).all()):
            raise ValueError("prior_cov contains NaN or inf values")
        asym = float((C - C.T).abs().max())
        if asym > 1e-10 * max(float(C.abs().max()), 1e-300):
            raise ValueError(f"prior_cov must be symmetric (largest |C - C^T| = {asym:.3g})")
        C = 0.5 * (C + C.T)
        _, info = torch.linalg.cholesky_ex(C)
        if int(info):
            raise ValueError("prior_cov must be positive definite (its Cholesky factorisation "
                             f"fails at row {int(info)}); add a small multiple of I")
    a, Fm = None, None
    free = []
    if F is None:
        a = 1.0
    elif isinstance(F, str):
        if F != EVIDENCE:
            raise ValueError(f"F must be None (the random walk), a number a (F = a I), an (N, N) "
                             f"matrix or {EVIDENCE!r}, got {F!r}")
        free.append("a")
    elif isinstance(F, (int, float)) and not isinstance(F, bool) or (
            isinstance(F, torch.Tensor) and F.numel() == 1 and F.dim() == 0):
        a = float(F)
        if not math.isfinite(a):
            raise ValueError(f"F = a I needs a finite a, got {a}")
    else:
        Fm = _as_real(F, "F", _F64, "cpu")
        if Fm.shape != (n, n):
            raise ValueError(f"F must be a number a (F = a I) or an (N, N) = ({n}, {n}) matrix, "
                             f"got shape {tuple(Fm.shape)}")
        if not bool(torch.isfinite(Fm).all()):
            raise ValueError("F contains NaN or inf values")
    if qv is None:
        free.insert(0, "q")
    if sv is None:
        free.insert(1 if qv is None else 0, "sigma")
    if free and not allow_free:
        raise ValueError(f"{', '.join(free)} = {EVIDENCE!r} needs every window at once: choose it with "
                         "tf.track on the windows so far, then give the Tracker the number")
    if prior is None or (isinstance(prior, str) and prior == "zero"):
        p = torch.zeros(n, dtype=_F64)
    elif isinstance(prior, str):
        raise ValueError(f"prior must be None/'zero' or a field (N,), got {prior!r}")
    else:
        p = _as_real(prior, "prior", _F64, "cpu")
        if p.dim() == 0:
            p = p.expand(n).clone()
        if p.shape != (n,):
            raise ValueError(f"prior must be a field of N = {n} values, got shape {tuple(p.shape)}")
        if not bool(torch.isfinite(p).all()):
            raise ValueError("prior contains NaN or inf values")
    return Model(n=n, prior=p, tau=tau, C=C, q=qv, sigma=sv, a=a, F=Fm, free=tuple(free))
