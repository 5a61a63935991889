"""Constraints on the chosen robots: cost and budget, minimum distance, regions (SPEC §8).

A constrained placement chooses a k-set ``S`` (``fixed`` included, only ``candidates``) with

- ``sum_{i in S} cost_i <= budget`` (``cost=`` (N,) non-negative, in any unit; ``budget=``
  in the same unit; without ``cost`` every robot costs 1);
- every two chosen robots at least ``min_distance`` apart: Euclidean distance between
  ``net.positions`` (unit square) with ``distance="euclidean"`` (a distance within
  ``RADIUS_RTOL * min_distance`` of it counts as far enough, the proximity rule's tolerance:
  :func:`~torchfield.networks.within_radius`), or graph hops (shortest path in the unweighted
  communication graph) with ``distance="hops"``;
- ``regions=[(robots, count), ...]``: disjoint sets of robots, exactly ``count`` chosen in each
  (the robots outside every region fill the remaining ``k - sum(count)`` places).

Feasibility is checked before the search, and an infeasible constraint raises
:class:`InfeasibleConstraintError` naming it: a budget below the cheapest admissible k-set; a
region asking for more robots than it has, or fewer than its fixed robots; a minimum distance
that no k-set meets. For the distance that is decided by a greedy packing (a feasible set
proves feasibility) against an upper bound on the number of robots that can be pairwise far
enough apart (Euclidean: the occupied cells of side ``min_distance / sqrt(2)`` (less the
tolerance), any two robots in one cell being closer; hops: a greedy clique cover), and by
exhaustive branch and bound when neither settles it and at most 48 candidates are left. All constraints together must then
admit one k-set: greedy completions first, then a depth-first search of at most
:data:`SEARCH_NODES` nodes. A search that ends without a set and without exhausting the tree
says so: the error then states that such a set may still exist.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InfeasibleConstraintError
from ..networks import RADIUS_RTOL, within_radius
from ..validate import index_list

__all__ = ["InfeasibleConstraintError"]

#: Nodes the depth-first completion search visits at most before it gives up (heuristic).
SEARCH_NODES = 20000


def _hop_distances(net) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path

    e = net.edges.numpy()
    n = net.n
    A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return shortest_path(A, unweighted=True, directed=False)


class Constraints:
    """Validated constraints of one placement problem (internal; built by ``place_sensors``).

    Attributes: ``n``, ``k``, ``cand`` (sorted list), ``fixed``, ``cost`` (N,) or None,
    ``budget``, ``conflict`` (N, N) bool or None (pairs closer than ``min_distance``),
    ``region_of`` (N,) int (-1 outside every region), ``quota`` (count per region and, last,
    for the robots outside every region), ``witness`` (a k-set meeting them all, or None when
    no constraint is active).
    """

    def __init__(self, net, k: int, cand: list[int], fixed: list[int], cost=None, budget=None,
                 min_distance=None, distance: str = "euclidean", regions=None):
        n = net.n
        self.n, self.k, self.cand, self.fixed = n, k, list(cand), list(fixed)
        self.min_distance, self.distance = min_distance, distance
        # -------------------------------------------------------------- cost and budget
        if cost is not None and budget is None:
            raise ValueError("cost= needs budget=: the most the chosen robots may cost together")
        if budget is not None:
            if isinstance(budget, bool) or not isinstance(budget, (int, float, np.integer, np.floating)):
                raise TypeError(f"budget must be a number, got {budget!r}")
            budget = float(budget)
            if not (math.isfinite(budget) and budget >= 0):
                raise ValueError(f"budget must be a finite number >= 0, got {budget}")
            c = np.ones(n) if cost is None else np.asarray(cost, dtype=float).reshape(-1)
            if c.shape != (n,):
                raise ValueError(f"cost must give one number per robot, shape ({n},), got {c.shape}")
            if not (np.isfinite(c).all() and (c >= 0).all()):
                raise ValueError("cost must be finite and >= 0 for every robot")
            self.cost = c
        else:
            self.cost = None
        self.budget = budget
        # -------------------------------------------------------------- distance
        self.conflict = None
        if min_distance is not None:
            if distance not in ("euclidean", "hops"):
                raise ValueError(f"unknown distance {distance!r}; choose 'euclidean' or 'hops'")
            if isinstance(min_distance, bool) or not isinstance(
                    min_distance, (int, float, np.integer, np.floating)):
                raise TypeError(f"min_distance must be a number, got {min_distance!r}")
            d = float(min_distance)
            if not (math.isfinite(d) and d > 0):
                raise ValueError(f"min_distance must be a finite number > 0, got {min_distance}")
            self.min_distance = d
            if distance == "euclidean":
                X = net.positions.numpy().astype(float)
                D = np.sqrt(((X[:, None] - X[None]) ** 2).sum(-1))
                self._positions = X
                # the proximity rule's tolerance: robots meant to be exactly d apart (a lattice
                # at spacing d, rounded) are far enough apart
                conf = within_radius(D, d, strict=True)
            else:
                D = _hop_distances(net)
                self._positions = None
                conf = D < d
            np.fill_diagonal(conf, False)
            self.conflict = conf
        # -------------------------------------------------------------- regions
        self.region_of = np.full(n, -1)
        self.quota: list[int] = []
        self.regions = None
        if regions is not None:
            if not isinstance(regions, (list, tuple)) or not regions:
                raise ValueError("regions must be a non-empty list of (robots, count) pairs")
            parsed = []
            for r, item in enumerate(regions):
                if not (isinstance(item, (list, tuple)) and len(item) == 2):
                    raise ValueError(f"regions[{r}] must be a (robots, count) pair, got {item!r}")
                members, count = item
                if isinstance(members, (bool, int, float, np.integer, np.floating)):
                    raise ValueError(f"regions[{r}] must be a (robots, count) pair with robots a list "  # noqa: TRY004
                                     f"of indices, got {item!r}")
                if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
                    raise ValueError(f"regions[{r}]: count must be an integer >= 0, got {count!r}")
                members = index_list(members, n, f"regions[{r}] robots")
                if (self.region_of[members] >= 0).any():
                    raise ValueError(f"regions[{r}] overlaps an earlier region: regions must be disjoint")
                self.region_of[members] = r
                parsed.append((members, int(count)))
            self.regions = parsed
            self.quota = [c for _, c in parsed] + [k - sum(c for _, c in parsed)]
        self.witness = None  # a k-set meeting every constraint, found by the check
        self.active = (self.cost is not None or self.conflict is not None
                       or self.regions is not None)
        if self.active:
            self._check_feasible()

    # ------------------------------------------------------------------ helpers
    def _block(self, j: int) -> int:
        r = self.region_of[j]
        return len(self.quota) - 1 if r < 0 else int(r)

    def _block_counts(self, S) -> list[int]:
        cnt = [0] * len(self.quota)
        for j in S:
            cnt[self._block(j)] += 1
        return cnt

    # ------------------------------------------------------------------ feasibility
    def _check_feasible(self):
        k, fixed, cand = self.k, self.fixed, self.cand
        if self.regions is not None:
            cand_set = set(cand)
            rest_cands = [c for c in cand if self.region_of[c] < 0]
            if self.quota[-1] < 0:
                raise InfeasibleConstraintError(
                    f"regions: the counts add up to {sum(self.quota[:-1])}, more than k={k}", "regions")
            for b, q in enumerate(self.quota):
                if b < len(self.regions):
                    have = sum(1 for m in self.regions[b][0] if m in cand_set)
                    name = f"regions[{b}]"
                else:
                    have = len(rest_cands)
                    name = "the robots outside every region"
                nfix = sum(1 for f in fixed if self._block(f) == b)
                if have < q:
                    raise InfeasibleConstraintError(
                        f"regions: {name} must give {q} robots but has only {have} candidates"
                        + (" (with regions covering every candidate the counts must add up to k)"
                           if b == len(self.regions) else ""), "regions")
                if nfix > q:
                    raise InfeasibleConstraintError(
                        f"regions: {name} holds {nfix} fixed robots, more than its count {q}",
                        "regions")
        if self.cost is not None:
            fcost = float(self.cost[fixed].sum()) if fixed else 0.0
            free = [c for c in cand if c not in set(fixed)]
            if self.regions is None:
                cheapest = fcost + float(np.sort(self.cost[free])[: k - len(fixed)].sum())
            else:
                cheapest = fcost
                cnt = self._block_counts(fixed)
                for b, q in enumerate(self.quota):
                    pool = np.sort([self.cost[c] for c in free if self._block(c) == b])
                    cheapest += float(pool[: q - cnt[b]].sum())
            if cheapest > self.budget * (1 + 1e-12):
                raise InfeasibleConstraintError(
                    f"budget={self.budget:g} is below the cost of the cheapest admissible set of "
                    f"k={k} robots ({cheapest:g}, fixed robots included)", "budget")
        if self.conflict is not None:
            self._check_distance()
        # all together: one completion must exist. Greedy first (label order, then fewest
        # conflicts first), then a bounded depth-first search; the set found is kept as a
        # witness, so that completions of its subsets never fail (see complete).
        found = self.complete(list(fixed))
        if found is None:
            found = self.complete(list(fixed), self._search_order())
        exhaustive = False
        if found is None:
            found, exhaustive = self._search(list(fixed), self._search_order())
        if found is None:
            what = "the constraints together (" + ", ".join(self.names()) + ")"
            if exhaustive:
                raise InfeasibleConstraintError(
                    f"{what} admit no set of k={k} robots (exhaustive search); relax one of them",
                    "together")
            raise InfeasibleConstraintError(
                f"{what}: the search for a set of k={k} robots meeting them all gave up after "
                f"{SEARCH_NODES} steps without one; the search is heuristic, so such a set may "
                "still exist: relax one of them, or fix some robots (fixed=) to guide it",
                "together")
        self.witness = list(found)

    def names(self) -> list[str]:
        out = []
        if self.cost is not None:
            out.append(f"budget={self.budget:g}")
        if self.conflict is not None:
            out.append(f"min_distance={self.min_distance:g} ({self.distance})")
        if self.regions is not None:
            out.append(f"regions (counts {self.quota[:-1]})")
        return out

    def _check_distance(self):
        k, fixed = self.k, self.fixed
        C = self.conflict
        what = f"min_distance={self.min_distance:g} ({self.distance})"
        for a in range(len(fixed)):
            for b in range(a + 1, len(fixed)):
                if C[fixed[a], fixed[b]]:
                    raise InfeasibleConstraintError(
                        f"{what}: fixed robots {fixed[a]} and {fixed[b]} are closer than that",
                        "min_distance")
        blocked = C[fixed].any(0) if fixed else np.zeros(self.n, dtype=bool)
        free = [c for c in self.cand if c not in set(fixed) and not blocked[c]]
        need = k - len(fixed)
        # lower side: greedy packings (label order, fewest conflicts first)
        sub = C[np.ix_(free, free)]
        for order in (np.arange(len(free)), np.argsort(sub.sum(1), kind="stable")):
            if self._greedy_pack(sub, order, need) >= need:
                return
        # upper side
        upper = self._packing_upper(free, sub)
        if upper < need:
            raise InfeasibleConstraintError(
                f"{what}: no set of k={k} robots is that far apart pairwise: at most "
                f"{len(fixed) + upper} can be (fixed included)", "min_distance")
        if len(free) <= 48 and self._max_pack(sub, need) < need:
            raise InfeasibleConstraintError(
                f"{what}: no set of k={k} robots is that far apart pairwise (exhaustive search)",
                "min_distance")

    @staticmethod
    def _greedy_pack(sub, order, need) -> int:
        taken = np.zeros(len(sub), dtype=bool)
        blocked = np.zeros(len(sub), dtype=bool)
        count = 0
        for o in order:
            if not blocked[o]:
                taken[o] = True
                blocked |= sub[o]
                blocked[o] = True
                count += 1
                if count >= need:
                    break
        return count

    def _packing_upper(self, free, sub) -> int:
        if not free:
            return 0
        if self._positions is not None:
            # two robots in one half-open cell are < d (1 - 2 RADIUS_RTOL) apart: in conflict
            s = self.min_distance * (1.0 - 2.0 * RADIUS_RTOL) / math.sqrt(2.0)
            cells = np.floor(self._positions[free] / s).astype(np.int64)
            return len({tuple(c) for c in cells})
        # greedy clique cover of the conflict graph
        left = np.ones(len(free), dtype=bool)
        cliques = 0
        for v in range(len(free)):
            if not left[v]:
                continue
            clique = [v]
            left[v] = False
            for u in np.flatnonzero(left & sub[v]):
                if all(sub[u, w] for w in clique):
                    clique.append(u)
                    left[u] = False
            cliques += 1
        return cliques

    @staticmethod
    def _max_pack(sub, need) -> int:
        """Largest independent set (capped at ``need``) by branch and bound, small graphs only."""
        m = len(sub)
        best = [0]

        def rec(avail: np.ndarray, size: int):
            best[0] = max(best[0], size)
            if best[0] >= need:
                return
            idx = np.flatnonzero(avail)
            if size + len(idx) <= best[0]:
                return
            v = idx[0]
            a2 = avail.copy()
            a2[v] = False
            rec(a2 & ~sub[v], size + 1)
            if best[0] >= need:
                return
            rec(a2, size)

        rec(np.ones(m, dtype=bool), 0)
        return best[0]

    # ------------------------------------------------------------------ construction
    def _search_order(self) -> list[int]:
        """Candidates, fewest conflicts first (then cheapest, then by label): the order in which
        a packing of far-apart robots is most likely to be found early."""
        conf = (self.conflict[np.ix_(self.cand, self.cand)].sum(1) if self.conflict is not None
                else np.zeros(len(self.cand)))
        cost = self.cost if self.cost is not None else np.zeros(self.n)
        return [c for _, _, c in sorted(zip(conf.tolist(), [cost[c] for c in self.cand], self.cand))]

    def _search(self, S: list[int], order: list[int], nodes: int | None = None):
        """Depth-first search for a k-set that contains ``S`` and meets every constraint, robots
        of ``order`` tried first; at most ``nodes`` nodes (default :data:`SEARCH_NODES`).
        Returns ``(set or None, exhaustive)``: ``exhaustive`` is True when the whole tree was
        searched, so that None proves that no such set exists."""
        k, n = self.k, self.n
        quota = np.asarray(self.quota if self.quota else [k])
        blk = (np.array([self._block(j) for j in range(n)]) if self.quota
               else np.zeros(n, dtype=np.int64))
        cost = self.cost
        limit = self.budget * (1 + 1e-12) if cost is not None else math.inf
        conflict = self.conflict
        inside = set(S)
        pool = np.array([j for j in order if j not in inside], dtype=np.int64)
        left = [SEARCH_NODES if nodes is None else int(nodes)]
        cnt0 = np.bincount(blk[S], minlength=len(quota)) if S else np.zeros(len(quota), np.int64)
        blocked0 = (conflict[S].any(0) if (conflict is not None and S)
                    else np.zeros(n, dtype=bool))
        spent0 = float(cost[S].sum()) if cost is not None and S else 0.0
        if (cnt0 > quota).any() or (S and blocked0[S].any()) or spent0 > limit:
            return None, True

        def rec(start, chosen, blocked, cnt, spent):
            if len(chosen) == k:
                return chosen
            left[0] -= 1
            if left[0] < 0:
                return None
            rest = pool[start:]
            ok = ~blocked[rest] & (cnt[blk[rest]] < quota[blk[rest]])
            if cost is not None:
                ok &= spent + cost[rest] <= limit
            need = quota - cnt
            if (np.bincount(blk[rest[ok]], minlength=len(quota)) < need).any():
                return None  # some block cannot be filled from what is left
            if cost is not None and (
                    spent + float(np.sort(cost[rest[ok]])[: k - len(chosen)].sum()) > limit):
                return None  # even the cheapest robots left overrun the budget
            for off in np.flatnonzero(ok):
                j = int(rest[off])
                b = blk[j]
                cnt[b] += 1
                got = rec(start + off + 1, chosen + [j],
                          blocked | conflict[j] if conflict is not None else blocked, cnt,
                          spent + (float(cost[j]) if cost is not None else 0.0))
                cnt[b] -= 1
                if got is not None or left[0] < 0:
                    return got
            return None

        found = rec(0, list(S), blocked0, cnt0.copy(), spent0)
        return found, found is None and left[0] >= 0

    def complete(self, S: list[int], order=None) -> list[int] | None:
        """Extend ``S`` to a k-set meeting every constraint, preferring robots early in ``order``
        (default: cheapest first, then by label); None if this greedy completion fails and
        ``S`` is not part of the witness set that the feasibility check found."""
        found = self._greedy_complete(S, order)
        if found is None and self.witness is not None and set(S) <= set(self.witness):
            return list(S) + [w for w in self.witness if w not in set(S)]
        return found

    def _greedy_complete(self, S: list[int], order=None) -> list[int] | None:
        S = list(S)
        if order is None:
            order = (sorted(self.cand, key=lambda c: (self.cost[c], c)) if self.cost is not None
                     else list(self.cand))
        inside = set(S)
        cnt = self._block_counts(S) if self.quota else [len(S)]
        quota = self.quota if self.quota else [self.k]
        if any(c > q for c, q in zip(cnt, quota)):
            return None
        blocked = (self.conflict[S].any(0) if (self.conflict is not None and S)
                   else np.zeros(self.n, dtype=bool))
        if self.conflict is not None and S and blocked[S].any():
            return None
        spent = float(self.cost[S].sum()) if self.cost is not None and S else 0.0
        for j in order:
            if len(S) == self.k:
                break
            if j in inside or blocked[j]:
                continue
            b = self._block(j) if self.quota else 0
            if cnt[b] >= quota[b]:
                continue
            if self.cost is not None and spent + self.cost[j] > self.budget * (1 + 1e-12):
                continue
            S.append(j)
            inside.add(j)
            cnt[b] += 1
            if self.cost is not None:
                spent += float(self.cost[j])
            if self.conflict is not None:
                blocked = blocked | self.conflict[j]
        if len(S) != self.k:
            return None
        return S

    def admissible(self, S: list[int], j: int) -> bool:
        """Can ``S + {j}`` still be completed to a feasible k-set?"""
        if self.conflict is not None and S and self.conflict[j, S].any():
            return False
        if self.quota:
            b = self._block(j)
            if self._block_counts(S)[b] >= self.quota[b]:
                return False
        if self.cost is not None and float(self.cost[S + [j]].sum()) > self.budget * (1 + 1e-12):
            return False
        return self.complete(S + [j]) is not None

    def swap_mask(self, S: list[int], i: int, others: list[int]) -> np.ndarray:
        """Which ``j`` of ``others`` keep ``S - {i} + {j}`` feasible: (len(others),) bool."""
        o = np.asarray(others, dtype=np.int64)
        ok = np.ones(len(o), dtype=bool)
        rest = [s for s in S if s != i]
        if self.cost is not None:
            base = float(self.cost[rest].sum()) if rest else 0.0
            ok &= base + self.cost[o] <= self.budget * (1 + 1e-12)
        if self.conflict is not None and rest:
            ok &= ~self.conflict[np.ix_(o, rest)].any(1)
        if self.quota:
            bi = self._block(i)
            ok &= np.array([self._block(j) == bi for j in o], dtype=bool)
        return ok

    def satisfied(self, S) -> bool:
        S = list(S)
        if len(S) != self.k or len(set(S)) != self.k:
            return False
        if self.cost is not None and float(self.cost[S].sum()) > self.budget * (1 + 1e-12):
            return False
        if self.conflict is not None and self.conflict[np.ix_(S, S)].any():
            return False
        return not (self.quota and self._block_counts(S) != list(self.quota))
