"""``track``: every window at once, filtered and smoothed (SPEC §12)."""

from __future__ import annotations

import torch

from .evidence import choose_by_evidence
from .information import check_general_memory
from .model import check_model
from .online import FAST_REASON, ROUTES, Engine, cast_track, model_reason
from .result import Track
from .windows import data_terms, split_windows, window_information

__all__ = ["track"]

_F64 = torch.float64


def _plan(model, observers, windows, route):
    """``(route, reason)`` from the model, the observers and the received samples alone."""
    why = model_reason(model)
    if route == "general":
        return "general", "route='general' asked"
    if why is not None:
        if route == "fast":
            raise ValueError(f"route='fast' needs F = a I: {why}")
        return "general", why
    ref = None
    for j, (o, w) in enumerate(zip(observers, windows)):
        got = ~torch.isnan(w[0])
        if not bool(got.any()):
            continue  # a pure prediction: any basis serves
        if ref is None:
            ref = (o, got, j)
            continue
        if o is not ref[0]:
            why = f"windows {ref[2]} and {j} have their own observers (another H^T H)"
        elif not torch.equal(got, ref[1]):
            why = (f"windows {ref[2]} and {j} lost different samples (another H^T H, no shared "
                   "eigenbasis)")
        else:
            continue
        if route == "fast":
            raise ValueError(f"route='fast' needs one H^T H for every window: {why}")
        return "general", why
    return "fast", FAST_REASON


def track(obs, y, q, sigma, prior=None, prior_std=None, prior_cov=None, F=None, smooth: bool = True,
          route: str = "auto") -> Track:
    """Track a field that changes from window to window: filter and smoother (SPEC §12).

    Parameters
    ----------
    obs : Observer, or a list of J Observers
        One observer for every window, or one per window (moving robots, other sensors, their own
        schedules or masks), all on the same N robots.
    y : (J, M+1, k), (B, J, M+1, k) for B independent histories, or a list of J windows
        ((M_j+1, k_j) or (B, M_j+1, k_j)); NaN = a lost sample. A window with no received sample
        is a pure prediction; a window shorter than its observer's M+1 samples ended early.
    q : float >= 0 or ``"evidence"``
        The variance of the field's change per window: ``Q = q I`` (field units^2) with
        ``prior_std``, ``Q = q C`` (dimensionless) with ``prior_cov``.
    sigma : float > 0 or ``"evidence"``
        The noise standard deviation per received sample (field units), i.i.d. (the posterior's
        ``noise="iid"`` model).
    prior : None/"zero" or a field (N,): the prior mean p (the field the dynamics revert to).
    prior_std, prior_cov : ``P_0 = prior_std^2 I``, or ``P_0 = prior_cov`` (N, N) SPD (e.g.
        :func:`torchfield.prior_covariance`). Exactly one.
    F : None (``F = I``, the random walk), a number a (``x_{j+1} - p = a (x_j - p) + eps_j``, mean
        reversion towards p), an (N, N) matrix, or ``"evidence"`` (a in [0, 1] chosen with q).
    smooth : also run the Rauch-Tung-Striebel smoother (default); else ``mean``/``std`` are the
        filter's.
    route : ``"auto"`` (default), ``"fast"`` or ``"general"`` (:attr:`Track.route` says which ran
        and why).

    Returns
    -------
    Track : smoothed and filtered means and stds (J, N) (or (B, J, N)), the log-likelihood, the
    values of q, sigma and a, the route.

    Cost: fast route (one observer, the same received samples in every window, F = a I; P0, Q
    multiples of I or of one ``prior_cov``): one eigendecomposition of ``H^T H`` (whitened by
    ``prior_cov``'s Cholesky factor), O(N^3), and O(N^2) per window to map the estimates to the
    robots, memory N^2 + O(N J). General route: O(N^3) per window, memory ``3 J N^2`` float64
    (checked before anything is allocated). ``"evidence"``: the likelihood at ~50-300 parameter
    values, O(N J) each on the fast route. On a batch of histories every history's values are
    chosen by its own evidence (as :func:`torchfield.choose_lam` chooses lam per field).

    Raises
    ------
    ValueError
        J = 0; windows of different k for one observer; a list of observers whose length is not
        J or whose N differ; q < 0; sigma <= 0; F of the wrong shape or not finite; prior_cov not
        symmetric positive definite; ``route='fast'`` where it does not apply.
    TypeError
        On arguments of the wrong type.
    MemoryLimitError
        If the general route's covariances would not fit.

    Examples
    --------
    >>> import torch, torchfield as tf
    >>> obs = tf.Observer(tf.chain(8), [0, 7], T=2.0, rate=5.0)
    >>> x = torch.linspace(0, 1, 8, dtype=torch.float64)
    >>> y = torch.stack([obs.observe(x + 0.05 * j) for j in range(4)])   # (J, M+1, k)
    >>> tr = tf.track(obs, y, q=0.01, sigma=0.01, prior_std=1.0)
    >>> tr.mean.shape, tr.route
    (torch.Size([4, 8]), 'fast')
    """
    if route not in ROUTES:
        raise ValueError(f"unknown route {route!r}; choose from {list(ROUTES)}")
    observers, windows, batched = split_windows(obs, y)
    J, n = len(windows), observers[0].n
    model = check_model(n, q, sigma, prior, prior_std, prior_cov, F)
    B = windows[0].shape[0]
    if batched and B > 1 and (model.free or any(not bool((torch.isnan(w) == torch.isnan(w[:1])).all())
                                                 for w in windows)):
        # histories that lost different samples (each its own H^T H), or values chosen by the
        # evidence (each history's own, whatever samples the others lost): one by one
        return _one_by_one(observers, windows, q, sigma, prior, prior_std, prior_cov, F, smooth, route)
    plan, reason = _plan(model, observers, windows, route)
    if plan == "general":
        check_general_memory(n, J)  # before any Gramian is formed
    cache: dict = {}
    # H^T y of the windows that share an observer in a few batched adjoint calls
    rhs: list = [None] * J
    groups: dict = {}
    for j, o in enumerate(observers):
        groups.setdefault(id(o), (o, []))[1].append(j)
    for o, idx in groups.values():
        for j, b in data_terms(o, {j: windows[j] for j in idx}).items():
            rhs[j] = b
    infos = [window_information(o, w, cache, b=b) for o, w, b in zip(observers, windows, rhs)]
    values: dict = {}
    if model.free:
        model, values = choose_by_evidence(model, infos, windows, fast=plan == "fast")
    engine = Engine(model, plan, reason)
    for j, info in enumerate(infos):
        engine.step(info, j)
    dtype = observers[0].dtype
    return cast_track(engine.track(smooth, batched, values), dtype)


def _one_by_one(observers, windows, q, sigma, prior, prior_std, prior_cov, F, smooth, route) -> Track:
    """A batch whose histories lost different samples: one track per history, stacked."""
    B = windows[0].shape[0]
    parts = [track(observers, [w[b] for w in windows], q, sigma, prior, prior_std, prior_cov, F,
                   smooth, route) for b in range(B)]
    st = lambda name: torch.stack([getattr(t, name) for t in parts])  # noqa: E731
    num = lambda name: torch.tensor([getattr(t, name) if getattr(t, name) is not None  # noqa: E731
                                     else float("nan") for t in parts], dtype=_F64)
    q_, s_, a_ = num("q"), num("sigma"), num("a")
    one = lambda t: float(t[0]) if bool((t == t[0]).all()) else t  # noqa: E731
    routes = {t.route for t in parts}
    info = {"memory": sum(t.info["memory"] for t in parts), "smoothed": bool(smooth),
            "window_log_likelihood": torch.stack([t.info["window_log_likelihood"] for t in parts]),
            "received": [t.info["received"] for t in parts], "chosen": parts[0].info["chosen"]}
    return Track(mean=st("mean"), std=st("std"), filtered_mean=st("filtered_mean"),
                 filtered_std=st("filtered_std"),
                 log_likelihood=torch.tensor([t.log_likelihood for t in parts], dtype=_F64),
                 q=one(q_), sigma=one(s_), a=None if parts[0].a is None else one(a_),
                 route=routes.pop() if len(routes) == 1 else "general",
                 route_reason="the histories of the batch were tracked one by one (different lost "
                              "samples, or values chosen by each history's evidence): "
                              + parts[0].route_reason, info=info)
