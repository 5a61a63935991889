"""The windows of a track and what each one tells about its field (SPEC §12, "Noise").

Window j's received samples ``y_j`` (NaN = lost) under its observer give, for the i.i.d. noise
model of the posterior (``noise="iid"``, SPEC §7), the information ``H_j^T H_j`` (an unweighted
sum over the received samples, not the trapezoid-weighted Gramian) and ``H_j^T y_j``, plus the
two scalars the marginal likelihood needs: ``y_j^T y_j`` and the number of received samples.
``H_j^T H_j`` is formed from the observer's own Gramian (``obs.gramian()``, trapezoid weights
``w_m``) and its end-sample rows: ``sum_m Phi_m^T Phi_m = (G + (h/2) E E^T) / h`` with
``E = [Phi_0^T, Phi_M^T]`` over the received end samples (the same identity as the posterior's
iid downdate); for small problems, directly from the reads of the unit fields. On a grid read
on whole rows with nothing lost it is never formed at all: the rows form holds it as one
``l2 x l2`` block per column frequency (:class:`~torchfield.normal.forms.RowsForm` with unit
weights), so its eigendecomposition costs ``O(l1 l2^3)``, not ``O(N^3)`` (SPEC §4, §12).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..layout import _as_real
from ..memory import check_memory, estimate_bytes
from ..normal.forms import BlockForm, RowsForm
from ..observer import Observer
from ..posterior import _end_sample_rows

__all__ = ["Information", "data_terms", "information_form", "information_gramian",
           "split_windows", "window_information"]

_F64 = torch.float64
#: Up to this many elements N (M+1) k, H^T H comes from the reads of the N unit fields.
DIRECT_ELEMENTS = 1 << 22


@dataclass
class Information:
    """What window j tells about its field x_j (float64, CPU; SPEC §12).

    ``n``: received samples; ``S`` (N, N) ``H^T H``, or a block form of it (``form``, a
    :class:`~torchfield.normal.forms.BlockForm` with its eigenbasis; ``S`` None then until
    :meth:`matrix` forms it); both None when n = 0; ``b`` (B, N) ``H^T y``; ``yy`` (B,)
    ``y^T y``; ``key``: equal keys mean the same ``H`` (the same observer and the same received
    samples)."""

    n: int
    S: torch.Tensor | None
    b: torch.Tensor
    yy: torch.Tensor
    key: tuple | None
    form: BlockForm | None = None

    def matrix(self) -> torch.Tensor:
        """``H^T H`` (N, N) float64, formed from the block form where only that is held."""
        if self.S is None and self.form is not None:
            n = self.form.n
            check_memory(estimate_bytes(n, n, copies=3), f"H^T H of a window as a matrix (N = {n})",
                         hint="fewer robots, or one observer with the same received samples in "
                              "every window (the fast route keeps H^T H in blocks)")
            eye = torch.eye(n, dtype=self.form.dtype, device=self.form.device)[None]
            S = self.form.gram(eye)[0].to(_F64).cpu()
            self.S = 0.5 * (S + S.T)
        return self.S

    def product(self, v: torch.Tensor) -> torch.Tensor:
        """``H^T H v`` for v (..., N) float64, in whichever form is held."""
        if self.S is not None:
            return v @ self.S
        f = self.form
        out = f.gram(v.reshape(1, -1, v.shape[-1]).to(f.dtype).to(f.device))[0]
        return out.to(_F64).cpu().reshape(v.shape)


def information_form(obs: Observer) -> BlockForm | None:
    """``H^T H`` of a window with nothing lost in block form, where its observer's plan takes
    the rows form (a grid read on whole rows, uniform times, no schedule); else None."""
    if obs.plan.form("auto") != "rows":
        return None
    l1, l2 = obs.network.shape
    check_memory(estimate_bytes(l1, l2, l2, copies=4),
                 f"the {l1} blocks of H^T H and their eigenvectors (N = {obs.n})", hint="fewer robots")
    return RowsForm(obs, 0.0, list(obs.plan.rows), unit=True)


def split_windows(obs, y):
    """``(observers, windows, batched)``: J observers (one per window) and J windows (B, M_j+1, k_j)
    float64 with NaN for lost samples, validated against their observers.

    ``obs``: one Observer or a list of J. ``y``: (J, M+1, k), (B, J, M+1, k) or a list of J windows
    ((M_j+1, k_j) or (B, M_j+1, k_j)). A window shorter than its observer's M+1 samples ends early:
    its missing tail counts as lost."""
    if isinstance(y, (list, tuple)):
        wins = [_as_real(w, f"window {j} of y", _F64, "cpu") for j, w in enumerate(y)]
        if not wins:
            raise ValueError("y holds no window (J = 0): give at least one window of samples")
        dims = {w.dim() for w in wins}
        if not dims <= {2, 3} or len(dims) > 1:
            raise ValueError("every window must be (M+1, k), or (B, M+1, k) for a batch of "
                             f"histories, all alike; got {[tuple(w.shape) for w in wins]}")
        batched = dims == {3}
        if not batched:
            wins = [w[None] for w in wins]
        if len({w.shape[0] for w in wins}) > 1:
            raise ValueError(f"windows hold different batch sizes B: {[w.shape[0] for w in wins]}")
    else:
        t = _as_real(y, "y", _F64, "cpu")
        if t.dim() not in (3, 4):
            raise ValueError("y must be (J, M+1, k), (B, J, M+1, k) for B histories, or a list of J "
                             f"windows; got shape {tuple(t.shape)}")
        batched = t.dim() == 4
        if not batched:
            t = t[None]
        if t.shape[1] == 0:
            raise ValueError("y holds no window (J = 0): give at least one window of samples")
        wins = [t[:, j] for j in range(t.shape[1])]
    J = len(wins)
    if isinstance(obs, Observer):
        observers = [obs] * J
        single = True
    elif isinstance(obs, (list, tuple)):
        observers, single = list(obs), False
        if not all(isinstance(o, Observer) for o in observers):
            raise TypeError("obs must be an Observer or a list of Observers (one per window)")
        if len(observers) != J:
            raise ValueError(f"obs is a list of {len(observers)} observers for J = {J} windows: "
                             "give one observer per window (or one Observer for all)")
        ns = sorted({o.n for o in observers})
        if len(ns) > 1:
            raise ValueError(f"the observers of the windows track fields of different sizes N = {ns}: "
                             "every window must observe the same N robots")
    else:
        raise TypeError(f"obs must be an Observer or a list of J Observers, got {type(obs).__name__}")
    for j, o in enumerate(observers):
        if o.batched:
            raise ValueError(f"the observer of window {j} holds a batch of {o.topologies} topologies: track "
                             "one network (or schedule) per window")
        w = wins[j]
        if w.shape[-1] != o.k:
            who = "the observer" if single else "its observer"
            raise ValueError(f"window {j} has k = {w.shape[-1]} samples per time step, {who} reads "
                             f"k = {o.k} robots" + (": windows of one observer all read its k robots; "
                                                    "give a list of observers for windows of other "
                                                    "sensors" if single else ""))
        if w.shape[-2] > o.M + 1:
            raise ValueError(f"window {j} has {w.shape[-2]} samples in time, more than the "
                             f"M + 1 = {o.M + 1} of its observer (T = {o.T:g} s at {o.rate:g} Hz)")
        if w.shape[-2] < o.M + 1:  # the window ended early: the rest is lost
            pad = torch.full((w.shape[0], o.M + 1 - w.shape[-2], o.k), float("nan"), dtype=_F64)
            wins[j] = torch.cat([w, pad], -2)
        if bool(torch.isinf(wins[j]).any()):
            raise ValueError(f"window {j} contains inf values (NaN marks a lost sample)")
    return observers, wins, batched


def information_gramian(obs: Observer, mask: torch.Tensor | None, direct_elements: int = DIRECT_ELEMENTS
                        ) -> torch.Tensor:
    """``H^T H = sum over received (m, a) of Phi_m^T e_a e_a^T Phi_m`` (N, N) float64 (SPEC §12).

    ``obs`` in float64; ``mask`` (M+1, k) bool (True = received) or None (all received)."""
    n, M, k = obs.n, obs.M, obs.k
    check_memory(estimate_bytes(n, n, copies=3), f"H^T H of a window (N = {n})",
                 hint="fewer robots (the tracking filter holds N x N matrices)")
    # per-robot times: the union grid already says which samples exist; the NaNs of a window
    # drop more of them through ``mask`` below (an observer of those times cannot be masked)
    o = obs if mask is None or bool(mask.all()) or obs.sampling.irregular else obs.masked(mask)
    if obs.sampling.irregular:
        check_memory(estimate_bytes(n, M + 1, k), f"the reads of the unit fields at the window's "
                     f"{M + 1} sample times (N = {n})", hint="fewer robots or samples")
    if n * (M + 1) * k <= direct_elements or obs.sampling.irregular:
        eye = torch.eye(n, dtype=obs.dtype, device=obs.device)[None]
        Y = o.forward(eye)[0]  # (N, M+1, k): row i = the reads of the unit field e_i
        if obs.sampling.irregular:  # only the samples each robot has
            Y = Y * obs.mask[0, 0].to(Y.dtype).to(Y.device)
        if mask is not None:
            Y = Y * mask.to(Y.dtype).to(Y.device)
        Yf = Y.reshape(n, -1).to(_F64)
        S = Yf @ Yf.T
    else:
        h = 1.0 / obs.rate
        Gm = o.gramian().to(_F64)  # trapezoid-weighted, lost samples left out
        E = _end_sample_rows(o)[0]  # (2k, N): the received end samples' rows
        S = (Gm + (0.5 * h) * (E.T @ E)) / h
    return (0.5 * (S + S.T)).cpu()


#: Windows of at least this many samples B (M+1) k get an adjoint call each (already a
#: matrix product of its own); smaller ones share a call of up to RHS_WINDOWS windows.
RHS_SMALL = 1 << 12
RHS_WINDOWS = 16


def rhs_slots(B: int, M: int, k: int) -> int:
    """How many windows one adjoint call holds: a function of the shapes alone (measured on a
    30 x 30 grid, k = 90, M = 500: one window 17 ms alone, 8 ms a window in a call of 16, but
    an online update pays for all 16 slots)."""
    size = B * (M + 1) * k
    return 1 if size >= RHS_SMALL else max(1, min(RHS_WINDOWS, (RHS_SMALL * RHS_WINDOWS) // size))


def data_terms(obs: Observer, windows: dict) -> dict:
    """``H^T y`` (B, N) float64 of windows ``{j: (B, M+1, k)}`` of one observer, NaN = lost
    (unweighted sums, SPEC §12), a few adjoint calls for all of them.

    Window j always sits in slot ``j % P`` of a call of P slots (:func:`rhs_slots`; the other
    slots zero), whether it comes with every window (:func:`~torchfield.track`) or alone
    (:meth:`~torchfield.Tracker.update`): the same products in the same places, so the online and
    offline filters see the same numbers, not numbers equal to rounding."""
    if not windows:
        return {}
    o64 = obs.astype(_F64)
    B = next(iter(windows.values())).shape[0]
    P = rhs_slots(B, obs.M, obs.k)
    chunks: dict = {}
    for j in windows:
        chunks.setdefault(j // P, []).append(j)
    out = {}
    for js in chunks.values():
        part = torch.zeros(P, B, obs.M + 1, obs.k, dtype=_F64)
        for j in js:
            w = windows[j]
            part[j % P] = torch.where(torch.isnan(w), torch.zeros((), dtype=_F64), w)
        b = o64.adjoint(part.reshape(P * B, obs.M + 1, obs.k).to(o64.device)[None])[0]
        b = b.to(_F64).cpu().reshape(P, B, -1)
        for j in js:
            out[j] = b[j % P].clone()
    return out


def window_information(obs: Observer, y: torch.Tensor, cache: dict | None = None,
                       direct_elements: int = DIRECT_ELEMENTS, b: torch.Tensor | None = None
                       ) -> Information:
    """The information of one window ``y`` (B, M+1, k) float64 (NaN = lost) under ``obs``.

    ``cache`` maps a key (observer, received samples) to ``(observer, S)``: windows that share
    them share one ``H^T H``. ``b``: the window's ``H^T y`` when already formed
    (:func:`data_terms`)."""
    got = ~torch.isnan(y)
    if y.shape[0] > 1 and not bool((got == got[:1]).all()):
        raise ValueError("the histories of a batch lost different samples in one window: their "
                         "filters differ (each its own H^T H); track them one by one")
    mask = got[0]
    n_got = int(mask.sum())
    B = y.shape[0]
    y0 = torch.where(got, y, torch.zeros((), dtype=_F64))
    if n_got == 0:
        return Information(0, None, torch.zeros(B, obs.n, dtype=_F64), torch.zeros(B, dtype=_F64), None)
    full = bool(mask.all())
    key = (id(obs), None if full else hash(mask.numpy().tobytes()))
    o64 = obs.astype(_F64)
    S = None
    if cache is not None and key in cache:
        keep, Sc, mc = cache[key]
        if keep is obs and (mc is None or torch.equal(mc, mask)):
            S = Sc
    if S is None:
        S = information_form(o64) if full else None
        if S is None:
            S = information_gramian(o64, None if full else mask, direct_elements)
        if cache is not None:
            cache[key] = (obs, S, None if full else mask.clone())
    if b is None:  # sum_m Phi_m^T C^T y_m, unweighted
        b = data_terms(obs, {0: y})[0]
    yy = (y0 * y0).sum((-2, -1))
    if isinstance(S, BlockForm):
        return Information(n_got, None, b, yy, key, form=S)
    return Information(n_got, S, b, yy, key)
