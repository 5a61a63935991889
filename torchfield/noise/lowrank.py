""":func:`~torchfield.noise.choose_lam` on the kernel-SVD and rank-r Gramians: only candidates
the Gramian resolves are trusted, and its rank grows while a field's choice sits at that floor."""

from __future__ import annotations

import warnings

from ..errors import AccuracyWarning, ModelWarning
from ..normal.lowrank import LowRankBasis
from .choice import LamChoice
from .data import _data
from .grid import default_lams
from .routes import _gram
from .select import select_lam


def _choose_lowrank(obs, y, prior, rule, sigma, grid, tau, unmet, tol, route="lowrank") -> LamChoice:
    """choose_lam on the rank-r (or kernel-SVD) Gramian: the curves are trusted where
    ``gap <= tol lam``; the rank (the time terms) grows, the gap shrinking 10 to 1000 times per
    round, while a field's choice sits at that floor."""
    lr = _gram(obs, route, tol=tol)
    b, r0sq, _, lead = _data(obs, y, prior, LowRankBasis(lr))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)  # the last round's are re-emitted below
        while True:
            caught[:] = [w for w in caught if not issubclass(w.category, RuntimeWarning)]
            # The complement lumped into one coordinate (G_r is 0 there): r + 1 per field.
            g, beta = lr.eigenvalues(), lr.coordinates(b)
            floor = lr.gap / tol
            cand = default_lams(g) if grid is None else grid
            if not bool((cand.max() >= floor).all()):  # nothing resolved yet
                choice = None
            else:
                # unmet="gcv" in the rounds: "error" is for the final answer only.
                choice = select_lam(obs, "lowrank", g, beta, r0sq, lead, rule, sigma, grid, tau,
                                    unmet="gcv", lam_floor=floor)
                more = bool(choice.info["at_floor"].any())
                if more or rule == "lcurve":
                    # The rule's choice on every candidate (G_r's curves below the floor are a
                    # guide, not a certificate: far below it they are meaningless).
                    with warnings.catch_warnings():  # a guide for the rank, not an answer
                        warnings.simplefilter("ignore", ModelWarning)
                        guess = select_lam(obs, "lowrank", g, beta, r0sq, lead, rule, sigma, grid,
                                           tau, unmet="gcv").lam.reshape(lr.topologies, -1).amin(-1).to(lr.gap)
                if rule == "lcurve":  # curvature has several maxima: the global one may lie below
                    more = more or bool((guess < floor).any())
                if not more:
                    break
            if lr.maxed:
                break
            # Aim below the guess so that one more round usually suffices: a gap 10 to 1000
            # times smaller per round.
            lr.grow(target_gap=(0.5 * tol * guess).clamp(lr.gap / 1000, lr.gap / 10)
                    if choice is not None else lr.gap / 10)
    if choice is None:
        raise ValueError(f"no candidate lam is resolved by the {lr.name} (it resolves "
                         f"lam >= {float(floor.max()):.3g} at lowrank_tol = {tol:g}): give larger "
                         "lams, or raise lowrank_tol")
    for w in caught:  # the last round's discrepancy warnings (and any other warning) once
        if unmet == "gcv" or not issubclass(w.category, RuntimeWarning):
            warnings.warn(w.message, w.category, stacklevel=3)
    if unmet != "gcv":  # the user's fallback for unmet fields ("error" raises here); the last
        # round's selection (with "gcv") is the answer otherwise
        choice = select_lam(obs, "lowrank", g, beta, r0sq, lead, rule, sigma, grid, tau,
                            unmet=unmet, lam_floor=floor)
    at = choice.info["at_floor"]
    if rule == "lcurve" and bool((guess < floor).any()):
        warnings.warn(f"choose_lam: the L-curve of the {lr.name} ({lr.limit}) "
                      f"has its largest curvature below the smallest lam it resolves "
                      f"({float(floor.min()):.3g}); the choice is the best resolved candidate, and "
                      "the exact route may choose a smaller lam", AccuracyWarning, stacklevel=3)
    if bool(at.any()):
        warnings.warn(f"choose_lam: for {int(at.sum())}/{at.numel()} field(s) the {rule} choice "
                      f"may lie below the smallest lam the {lr.name} resolves "
                      f"({float(floor.min()):.3g}; {lr.limit}): the rule's optimum may be "
                      "smaller. Raise lowrank_tol, or use the exact route on a smaller network",
                      AccuracyWarning, stacklevel=3)
    choice.info.update(route=lr.route, rank=lr.rank, gap=lr.gap.clone(), lowrank_tol=tol,
                       products=lr.products)
    if lr.route == "kernel-svd":
        choice.info.update(time_terms=lr.J, time_terms_max=lr.r, product_error=lr.product_error)
    return choice
