"""Model mismatch: reconstruction with the nominal link weights when the data come from other
ones, beside the first-order prediction from the derivative of the series along the weight
change (docs/structure.md, SPEC §10)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..linkgrad import _divided_plan
from ..networks import Network, from_edges
from ..observer import Observer, as_accessible
from ..sampling import sample_count
from ..solvers import reconstruct
from ..validate import renamed_keyword
from .model import _Model, laplacian_from_weights, with_weights

__all__ = ["Mismatch", "model_mismatch", "series_derivative"]

_F64 = torch.float64


@renamed_keyword("net", "network")
def series_derivative(network: Network, accessible, x0, delta, T: float = 50.0, rate: float = 10.0):
    """The first-order change of the series ``y_m = C exp(-L(w) t_m) x0`` along a weight change
    ``delta`` (E,): ``sum_e delta_e dy_m/dw_e = C V (F(t_m) o (V^T L(delta) V)) V^T x0``
    (Daleckii-Krein, :mod:`torchfield.linkgrad`). ``x0`` (N,) or (B, N); returns (M+1, k) or
    (B, M+1, k)."""
    M = sample_count(T, rate)
    acc = as_accessible(accessible, network.n)
    x = torch.as_tensor(np.asarray(x0, dtype=np.float64))
    one = x.dim() == 1
    if x.dim() not in (1, 2) or x.shape[-1] != network.n:
        raise ValueError(f"x0 must be (N,) or (B, N) with N = {network.n}, got shape {tuple(x.shape)}")
    x = x.reshape(-1, network.n)
    d = torch.as_tensor(np.asarray(delta, dtype=np.float64))
    if d.shape != (network.num_edges,):
        raise ValueError(f"delta must have one entry per edge, shape ({network.num_edges},), got {tuple(d.shape)}")
    mod = _Model(network.n, network.edges, network.weights.to(_F64), acc, M, 1.0 / rate)
    n = network.n
    Lm = mod.V.T @ laplacian_from_weights(n, network.edges, d) @ mod.V
    s = x @ mod.V  # (B, N)
    # (F(t) o Lm) s = e^{-lam t} o (K s) - K (e^{-lam t} o s), K = Lm / (lam_i - lam_j), for the
    # separated pairs; the close pairs and the diagonal by the stable kernel.
    factors, inv_d, io, jo, _ = _divided_plan(mod.lam, mod.t)
    E, Ed, Fc = factors[:, :n], factors[:, n:2 * n], factors[:, 2 * n:]
    K = Lm * inv_d
    K[io, jo] = 0.0
    K.fill_diagonal_(0.0)
    U = E[None] * (s @ K.T)[:, None, :] - (E[None] * s[:, None, :]) @ K.T  # (B, M+1, N)
    U += Ed[None] * (torch.diagonal(Lm) * s)[:, None, :]
    if len(io):
        U.index_add_(2, io, Fc[None] * (Lm[io, jo] * s[:, jo])[:, None, :])
    out = U @ mod.Vc.T
    return out[0] if one else out


@dataclass
class Mismatch:
    """The result of :func:`model_mismatch`: one row per (perturbation, cut) setting.

    ``rows``: dicts with ``perturbation`` (relative weight change, every link by +-p),
    ``cut`` (links set to 0), ``error`` (mean over trials of ``||x_hat - x0|| / ||x0||``, x_hat
    reconstructed with the nominal weights), ``predicted`` (the same from the first-order
    model ``x_hat ~ x*_nominal + dx*/dw delta``), ``baseline`` (the error with exact weights).
    """

    network: str
    rows: list
    info: dict = field(default_factory=dict)

    def table(self) -> str:
        head = "| perturbation | links cut | error | first-order prediction | exact-weights error |\n"
        head += "|---:|---:|---:|---:|---:|\n"
        return head + "".join(
            f"| {r['perturbation'] * 100:.1f} % | {r['cut']} | {r['error']:.3e} | {r['predicted']:.3e} "
            f"| {r['baseline']:.3e} |\n" for r in self.rows)


@renamed_keyword("net", "network")
def model_mismatch(network: Network, accessible, x0, perturbations=(0.001, 0.01, 0.03, 0.1, 0.3),
                   cuts=(1, 3), T: float = 50.0, rate: float = 10.0, lam: float = 1e-6,
                   trials: int = 3, seed: int = 0) -> Mismatch:
    """Reconstruct with the nominal weights ``network.weights`` when the data came from other ones.

    For each relative perturbation ``p``: the true weights are ``w_e (1 + p s_e)`` with random
    signs ``s_e`` (seeded); for each entry of ``cuts``: that many links, drawn at random, are set
    to 0 (robots cut off from every sensor then hold no information in the data). The data are
    noiseless (SPEC §2) from the true weights; ``x_hat = reconstruct(nominal, y, lam)`` (SPEC §3).
    The first-order prediction is ``x*_nominal + x*(dy)``, ``dy`` the derivative of the series
    along the weight change (:func:`series_derivative`), ``x*`` linear in the data.
    ``x0`` is one field (N,). Dense (moderate N). Each cut leaves at least one link (at most
    E - 1 links cut); perturbations lie in [0, 1], so that every weight stays >= 0.
    """
    x = torch.as_tensor(np.asarray(x0, dtype=np.float64))
    if x.shape != (network.n,):
        raise ValueError(f"x0 must be one field of shape ({network.n},), got {tuple(x.shape)}")
    E = network.num_edges
    for c in cuts:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)) or c < 0:
            raise ValueError(f"cuts must be counts of links (integers >= 0), got {c!r}")
        if c >= E:
            raise ValueError(f"cuts: {c} links cut of {network.name}'s {E}; at most {E - 1} (with every "
                             "link cut the data come from robots that do not communicate)")
    for p in perturbations:
        if isinstance(p, (bool, str)) or not (0.0 <= float(p) <= 1.0):
            raise ValueError(f"perturbations must be relative weight changes in [0, 1] (a link "
                             f"of weight w becomes w (1 +- p) >= 0), got {p!r}")
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    nominal = network if not network.is_lattice else from_edges(
        network.edges, network.n, network.weights, network.positions, network.name)
    obs = Observer(nominal, accessible, T=T, rate=rate)
    xn = x.norm()
    base = reconstruct(obs, obs.observe(x), lam=lam).x0
    baseline = float((base - x).norm() / xn)
    g = torch.Generator().manual_seed(int(seed))
    w = nominal.weights

    def run(w_true):
        y = Observer(with_weights(nominal, w_true), accessible, T=T, rate=rate).observe(x)
        xh = reconstruct(obs, y, lam=lam, unobservable="prior").x0
        dy = series_derivative(nominal, accessible, x, w_true - w, T, rate)
        pred = base + reconstruct(obs, dy, lam=lam).x0
        return float((xh - x).norm() / xn), float((pred - x).norm() / xn)

    rows = []
    settings = [(float(p), 0) for p in perturbations] + [(0.0, int(c)) for c in cuts]
    for p, c in settings:
        errs, preds = [], []
        for _ in range(trials):
            if c == 0:
                sgn = torch.randint(0, 2, (E,), generator=g).to(_F64) * 2 - 1
                w_true = w * (1 + p * sgn)
            else:
                w_true = w.clone()
                w_true[torch.randperm(E, generator=g)[:c]] = 0.0
            a, b = run(w_true)
            errs.append(a)
            preds.append(b)
        rows.append({"perturbation": p, "cut": c, "error": float(np.mean(errs)),
                     "predicted": float(np.mean(preds)), "baseline": baseline})
    return Mismatch(network.name, rows, {"lam": lam, "T": T, "rate": rate, "trials": trials, "seed": seed})
