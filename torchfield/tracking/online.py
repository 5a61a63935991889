"""Online tracking: :class:`Tracker`, one window at a time (SPEC §12).

The Tracker is the one filter both paths run: :func:`torchfield.track` feeds it every window and
then smooths, so the online estimates are the offline filter's. It starts on the fast route
(one eigenbasis, :mod:`torchfield.tracking.fast`) where the model allows it and moves to the
general route (:mod:`torchfield.tracking.information`) at the first window whose ``H^T H``
differs from the basis's (another observer, other lost samples), converting its state exactly
(``P = V diag(v) V^T``).
"""

from __future__ import annotations

import torch

from ..memory import format_bytes
from ..observer import Observer
from .fast import Basis, fast_filter_step, fast_smooth, make_basis
from .information import check_general_memory, dense_filter_step, dense_predict, dense_smooth
from .model import Model, check_model
from .result import Track
from .windows import data_terms, split_windows, window_information

__all__ = ["ROUTES", "Tracker"]

#: The routes a track can be asked to take: ``auto`` (fast where it applies, else general).
ROUTES = ("auto", "fast", "general")
_F64 = torch.float64

FAST_REASON = ("one observer and the same received samples in every window, F = a I, P0 and Q "
               "multiples of I (or of one prior_cov C, whitened by its Cholesky factor): one "
               "eigendecomposition of H^T H, N scalar recursions per window")


def model_reason(model: Model) -> str | None:
    """Why the model alone rules the fast route out (None when it does not)."""
    if model.F is not None:
        return "F is a matrix: no shared eigenbasis (dense covariances)"
    return None


class Engine:
    """The filter's state and history; :class:`Tracker` and :func:`~torchfield.track` drive it."""

    def __init__(self, model: Model, route: str = "auto", reason: str | None = None):
        self.model = model
        why = model_reason(model)
        if route == "fast" and why is not None:
            raise ValueError(f"route='fast' needs F = a I: {why}")
        self.route_asked = route
        self.mode = "general" if (route == "general" or why is not None) else "fast"
        self.reason = reason or (why if why else FAST_REASON if self.mode == "fast"
                                 else "route='general' asked")
        self.basis = None
        self.hist: list[dict] = []  # per window: kind, predicted, filtered, log-likelihood
        self.B: int | None = None
        self.received: list[int] = []

    # ---------------------------------------------------------------- one window
    def _predicted(self, B):
        m, n = self.model, self.model.n
        if not self.hist:
            if self.mode == "fast":
                return torch.zeros(B, n, dtype=_F64), torch.full((n,), m.v0, dtype=_F64)
            return torch.zeros(B, n, dtype=_F64), m.P0().clone()
        last = self.hist[-1]
        if self.mode == "fast":
            return m.a * last["mf"], m.a * m.a * last["vf"] + m.q
        mf, Pf = self._dense(last, "f")
        return dense_predict(mf, Pf, m.Fmat(), m.Q())

    def _dense(self, h, which):
        """A history entry's mean and covariance in robot anomaly coordinates (dense)."""
        mean, var = h["m" + which], h["v" + which]
        if h["kind"] == "general":
            return mean, var
        b = self._basis()
        return b.to_robots(mean), b.covariance(var)

    def _basis(self) -> Basis:
        """The shared basis; before any data, the prior's own (any basis serves then: the
        anomaly is zero and the variance the same in every mode)."""
        if self.basis is not None:
            return self.basis
        n, L = self.model.n, self.model.L
        return Basis(U=L, d=torch.zeros(n, dtype=_F64),
                     key=None, p=self.model.prior, Sp=torch.zeros(n, dtype=_F64), pSp=0.0)

    def step(self, info, window: int | None = None):
        B = info.b.shape[0]
        if self.B is None:
            self.B = B
        elif B != self.B:
            raise ValueError(f"window {len(self.hist)} holds {B} histories, earlier windows {self.B}")
        j = len(self.hist) if window is None else window
        mp, vp = self._predicted(B)
        if self.mode == "fast" and info.n > 0:
            if self.basis is None:
                self.basis = make_basis(info, self.model.prior, self.model.L)
            elif info.key != self.basis.key:
                why = (f"window {j} has another H^T H than window 0's basis (another observer or "
                       "other received samples): dense covariances from there on")
                if self.route_asked == "fast":
                    raise ValueError(f"route='fast' needs one H^T H for every window: {why}")
                mp, vp = self.basis.to_robots(mp), self.basis.covariance(vp)
                self.mode, self.reason = "general", why
        if self.mode == "general":
            check_general_memory(self.model.n, j + 1)
            mf, vf, ll = dense_filter_step(mp, vp, info, self.model.sigma, self.model.prior)
        else:
            mf, vf, ll = fast_filter_step(mp, vp, info, self.basis, self.model.sigma)
        self.hist.append({"kind": self.mode, "mp": mp, "vp": vp, "mf": mf, "vf": vf, "ll": ll})
        self.received.append(info.n)
        return ll

    # ---------------------------------------------------------------- outputs
    def current(self):
        """The filtered mean and std of the last window in robot coordinates, (B, N) each."""
        h = self.hist[-1]
        p = self.model.prior
        if h["kind"] == "general":
            return p + h["mf"], h["vf"].diagonal().clamp_min(0.0).sqrt().expand_as(h["mf"])
        b = self._basis()
        return b.to_robots_mean(h["mf"]), b.to_robots_var(h["vf"])[0].clamp_min(0.0).sqrt().expand_as(h["mf"])

    def log_likelihood(self) -> torch.Tensor:
        return torch.stack([h["ll"] for h in self.hist]).sum(0) if self.hist else torch.zeros(1)

    def track(self, smooth: bool = True, batched: bool = False, values: dict | None = None) -> Track:
        """The :class:`Track` of every window so far (filtered, and smoothed when asked)."""
        if not self.hist:
            raise ValueError("no window yet: call update(y_j) first (J = 0)")
        m, p = self.model, self.model.prior
        J, B, n = len(self.hist), self.B, m.n
        all_fast = all(h["kind"] == "fast" for h in self.hist)
        if all_fast:
            zf = torch.stack([h["mf"] for h in self.hist])  # (J, B, N)
            vf = torch.stack([h["vf"] for h in self.hist])  # (J, N)
            basis = self._basis()
            var = basis.to_robots_var
            # window by window, the very products :meth:`current` makes: the online and offline
            # filters give the same numbers, not numbers equal to rounding
            f_mean = p + torch.stack([basis.to_robots(h["mf"]) for h in self.hist])
            f_std = torch.cat([var(h["vf"][None]) for h in self.hist]).clamp_min(0.0).sqrt()
            if smooth:
                zp = torch.stack([h["mp"] for h in self.hist])
                vp = torch.stack([h["vp"] for h in self.hist])
                zs, vs = fast_smooth(zf, vf, zp, vp, m.a)
            else:
                zs, vs = zf, vf
            s_mean = p + basis.to_robots(zs)
            s_std = var(vs).clamp_min(0.0).sqrt()
            cov = lambda j: basis.covariance(vs[j])  # noqa: E731
            memory = basis.nbytes + 4 * J * n * (B + 1) * 8
        else:
            dense = [(self._dense(h, "f"), self._dense(h, "p")) for h in self.hist]
            mf = [d[0][0] for d in dense]
            Pf = [d[0][1] for d in dense]
            f_mean = p + torch.stack(mf)
            f_std = torch.stack([P.diagonal() for P in Pf]).clamp_min(0.0).sqrt()
            if smooth:
                mp = [d[1][0] for d in dense]
                Pp = [d[1][1] for d in dense]
                ms, vs, covs = dense_smooth(mf, Pf, mp, Pp, m.Fmat())
            else:
                ms, vs, covs = torch.stack(mf), torch.stack([P.diagonal() for P in Pf]), Pf
            s_mean = p + ms
            s_std = vs.clamp_min(0.0).sqrt()
            cov = lambda j: covs[j]  # noqa: E731
            memory = 3 * J * n * n * 8
        # (J, B, N) -> (B, J, N); std (J, N) shared by the histories
        f_mean, s_mean = f_mean.transpose(0, 1), s_mean.transpose(0, 1)
        lls = torch.stack([h["ll"] for h in self.hist], -1)  # (B, J)
        ll = lls.sum(-1)
        if batched:
            f_std, s_std = f_std.expand(B, J, n), s_std.expand(B, J, n)
            loglik = ll
        else:
            f_mean, s_mean, lls, loglik = f_mean[0], s_mean[0], lls[0], float(ll[0])
        values = dict(values or {})
        info = {"memory": memory, "memory_text": format_bytes(memory), "smoothed": bool(smooth),
                "window_log_likelihood": lls, "received": list(self.received),
                "chosen": values.pop("chosen", ()), **values}
        return Track(mean=s_mean, std=s_std, filtered_mean=f_mean, filtered_std=f_std,
                     log_likelihood=loglik, q=m.q, sigma=m.sigma, a=m.a,
                     route="fast" if all_fast else "general", route_reason=self.reason,
                     info=info, _ctx={"covariance": cov})


class Tracker:
    """Track a changing field online: one :meth:`update` per window (SPEC §12).

    ``"evidence"`` is not accepted here (it needs every window): choose the values with
    :func:`torchfield.track` on the windows so far.

    Parameters
    ----------
    obs : Observer
        The observer of the windows (an :meth:`update` may pass another one for its window).
    q : float >= 0
        The variance of the field's change per window (field units^2 with ``prior_std``; the
        multiplier of C in ``Q = q C`` with ``prior_cov``).
    sigma : float > 0
        The noise standard deviation per received sample (field units).
    prior : None, "zero" or a field (N,)
        The prior mean p.
    prior_std, prior_cov : float or (N, N)
        ``P_0 = prior_std^2 I`` (and ``Q = q I``), or ``P_0 = C`` (and ``Q = q C``).
    F : None, float or (N, N)
        None: the random walk; a number a: ``x_{j+1} - p = a (x_j - p) + eps``; or a matrix.
    route : str
        ``"auto"`` (fast while every window shares one ``H^T H``, then general), ``"fast"``
        (refuse a window that breaks it) or ``"general"``.


    Examples
    --------
    >>> import torch, torchfield as tf
    >>> obs = tf.Observer(tf.chain(6), [0], T=2.0, rate=5.0)
    >>> tr = tf.Tracker(obs, q=0.01, sigma=0.05, prior_std=1.0)
    >>> x = torch.linspace(0, 1, 6, dtype=torch.float64)
    >>> mean, std = tr.update(obs.observe(x))
    >>> mean.shape, bool((std < 1).all()), tr.J
    (torch.Size([6]), True, 1)
    """

    def __init__(self, obs: Observer, q, sigma, prior=None, prior_std=None, prior_cov=None, F=None,
                 route: str = "auto"):
        if not isinstance(obs, Observer):
            raise TypeError(f"obs must be a torchfield Observer, got {type(obs).__name__}")
        if route not in ROUTES:
            raise ValueError(f"unknown route {route!r}; choose from {list(ROUTES)}")
        self.obs = obs
        model = check_model(obs.n, q, sigma, prior, prior_std, prior_cov, F, allow_free=False)
        self._engine = Engine(model, route)
        self._cache: dict = {}
        self._batched: bool | None = None

    @property
    def J(self) -> int:
        """Windows received so far."""
        return len(self._engine.hist)

    @property
    def route(self) -> str:
        """The route the last window took (``"fast"`` or ``"general"``)."""
        return self._engine.mode

    @property
    def log_likelihood(self):
        """log p(y_0 … y_j) so far (float, or (B,) for a batch)."""
        ll = self._engine.log_likelihood()
        return ll if self._batched else float(ll[0])

    def update(self, y_j, obs: Observer | None = None):
        """Take window j's samples ``y_j`` ((M+1, k), or (B, M+1, k) for B histories; NaN = lost)
        and return the current estimate ``(mean, std)`` of x_j, (N,) or (B, N) each (field units).

        ``obs``: this window's observer (default: the Tracker's), on the same N robots."""
        o = self.obs if obs is None else obs
        if not isinstance(o, Observer):
            raise TypeError(f"obs must be a torchfield Observer, got {type(o).__name__}")
        if o.n != self.obs.n:
            raise ValueError(f"the window's observer has N = {o.n} robots, the Tracker's N = {self.obs.n}")
        _, wins, batched = split_windows(o, [y_j])
        if self._batched is not None and batched != self._batched:
            raise ValueError("every window must be (M+1, k), or every one (B, M+1, k)")
        self._batched = batched
        j = len(self._engine.hist)
        b = data_terms(o, {j: wins[0]})[j]  # in window j's slot, as tf.track forms it
        info = window_information(o, wins[0], self._cache, b=b)
        self._engine.step(info)
        mean, std = self._engine.current()
        dt = self.obs.dtype
        if not batched:
            mean, std = mean[0], std[0]
        return mean.to(dt), std.to(dt)

    def smooth(self) -> Track:
        """The :class:`Track` of every window so far: filtered, and smoothed (RTS)."""
        return cast_track(self._engine.track(True, bool(self._batched)), self.obs.dtype)


def cast_track(tr: Track, dtype) -> Track:
    """The track's estimates in the observer's dtype (computed in float64)."""
    if dtype == _F64:
        return tr
    for name in ("mean", "std", "filtered_mean", "filtered_std"):
        setattr(tr, name, getattr(tr, name).to(dtype))
    return tr
