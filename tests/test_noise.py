"""choose_lam (SPEC §7): every rule against an independent dense numpy implementation, the
closed-form curves against direct residuals, the chosen lam against the oracle, bad input."""

import functools
import warnings

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import torch
from conftest import dense_gramian, trapezoid

import torchfield as tf
import torchfield.plan as tfplan
from torchfield.noise import RULES, choose_lam, default_lams

F64 = torch.float64


# ------------------------------------------------------------------ independent dense reference
class DenseReference:
    """G, b and the rules of SPEC §7 from scipy expm sums and dense solves, one field at a time."""

    def __init__(self, net, acc, T, rate):
        self.L = net.dense_laplacian().numpy()
        self.acc = np.asarray(acc)
        self.M = round(T * rate)
        self.rate, self.h = rate, 1.0 / rate
        self.w = trapezoid(self.M, rate)
        self.G = dense_gramian(self.L, self.acc, T, rate)
        self.E = [scipy.linalg.expm(-self.L * m / rate)[self.acc] for m in range(self.M + 1)]
        self.n, self.k = self.L.shape[0], len(self.acc)
        self.n_d = (self.M + 1) * self.k

    def curves(self, y, lams, prior=None):
        """rho, eta, t, and the lam-derivatives of E = eta^2 (E', E'') per lam, by dense solves."""
        p = np.zeros(self.n) if prior is None else prior
        b = sum(self.w[m] * self.E[m].T @ y[m] for m in range(self.M + 1))
        out = {key: [] for key in ("rho", "eta", "t", "E1", "E2", "logdet")}
        for lam in lams:
            A = self.G + lam * np.eye(self.n)
            x = np.linalg.solve(A, b + lam * p)
            r = [self.E[m] @ x - y[m] for m in range(self.M + 1)]
            out["rho"].append(sum(self.w[m] * r[m] @ r[m] for m in range(self.M + 1)))
            d = x - p
            d1 = -np.linalg.solve(A, d)          # d'(lam)
            d2 = -2 * np.linalg.solve(A, d1)     # d''(lam)
            out["eta"].append(np.linalg.norm(d))
            out["E1"].append(2 * d @ d1)
            out["E2"].append(2 * (d1 @ d1 + d @ d2))
            out["t"].append(np.trace(np.linalg.solve(A, self.G)))
            out["logdet"].append(np.linalg.slogdet(np.eye(self.n) + self.G / lam)[1])
        return {key: np.array(v) for key, v in out.items()}

    def rule(self, rule, y, lams, sigma=None, tau=1.0, prior=None):
        """The rule's curve and chosen index on ``lams`` (SPEC §7)."""
        c = self.curves(y, lams, prior)
        rho, eta = c["rho"], c["eta"]
        if rule == "gcv":
            V = self.n_d * rho / (self.n_d - c["t"]) ** 2
            return V, int(np.argmin(V))
        if rule == "discrepancy":
            ok = rho <= tau ** 2 * sigma ** 2 * self.k * self.w.sum()
            return rho, int(np.flatnonzero(ok)[np.argmax(lams[ok])])
        if rule == "evidence":
            q = rho + lams * eta ** 2
            s2 = q / self.n_d if sigma is None else sigma ** 2 * self.h
            lp = -0.5 * (q / s2 + c["logdet"]) - 0.5 * self.n_d * np.log(2 * np.pi * s2)
            return lp, int(np.argmax(lp))
        # L-curve: a = log rho^(1/2), b = log eta against s = log lam. rho' = -lam E' (Hansen),
        # rho'' = -E' - lam E''; F_s = lam F', F_ss = lam F' + lam^2 F''.
        E, E1, E2 = eta ** 2, c["E1"], c["E2"]
        R1, R2 = -lams * E1, -E1 - lams * E2
        Rs, Rss = lams * R1, lams * R1 + lams ** 2 * R2
        Es, Ess = lams * E1, lams * E1 + lams ** 2 * E2
        a_s, a_ss = Rs / (2 * rho), (Rss * rho - Rs ** 2) / (2 * rho ** 2)
        b_s, b_ss = Es / (2 * E), (Ess * E - Es ** 2) / (2 * E ** 2)
        kappa = (a_s * b_ss - a_ss * b_s) / (a_s ** 2 + b_s ** 2) ** 1.5
        return kappa, int(np.argmax(kappa))


@pytest.fixture(scope="module")
def small():
    """A 4 x 3 grid read at 3 scattered robots (modal form), 3 noisy fields, its reference."""
    net = tf.grid(4, 3)
    acc = [0, 5, 10]
    T, rate = 4.0, 10.0
    obs = tf.Observer(net, acc, T=T, rate=rate)
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(3, net.n, generator=gen, dtype=F64)
    sigma = 0.05
    y = obs.observe(x, noise=sigma, generator=gen)
    return net, obs, x, y, sigma, DenseReference(net, acc, T, rate)


LAMS = np.logspace(-8, 1, 46)


@pytest.mark.parametrize("rule", RULES)
def test_each_rule_matches_an_independent_dense_implementation(small, rule):
    _net, obs, _x, y, sigma, ref = small
    c = choose_lam(obs, y, rule=rule, sigma=sigma, lams=LAMS)
    assert c.lam.shape == (3,) and c.curve.shape == (3, len(LAMS)) and not c.refined
    for f in range(3):
        curve, idx = ref.rule(rule, y[f].numpy(), LAMS, sigma=sigma)
        assert int(c.index[f]) == idx, (rule, f)
        assert float(c.lam[f]) == LAMS[idx]
        if rule in ("gcv", "evidence", "lcurve"):
            np.testing.assert_allclose(c.curve[f].numpy(), curve, rtol=1e-6, atol=1e-9 * np.abs(curve).max())


def test_evidence_without_sigma_profiles_it_out(small):
    _net, obs, _x, y, _sigma, ref = small
    c = choose_lam(obs, y, rule="evidence", lams=LAMS)
    for f in range(3):
        curve, idx = ref.rule("evidence", y[f].numpy(), LAMS)
        assert int(c.index[f]) == idx
        np.testing.assert_allclose(c.curve[f].numpy(), curve, rtol=1e-9)
        cv = ref.curves(y[f].numpy(), [LAMS[idx]])
        s2 = (cv["rho"][0] + LAMS[idx] * cv["eta"][0] ** 2) / ref.n_d
        np.testing.assert_allclose(float(c.sigma[f]), np.sqrt(s2 / ref.h), rtol=1e-9)


def test_curves_equal_direct_residuals_with_a_prior(small):
    """rho, eta, t from the eigenbasis equal a dense solve and a direct residual, prior != 0."""
    net, obs, _x, y, _sigma, ref = small
    prior = torch.linspace(-1, 1, net.n, dtype=F64)
    c = choose_lam(obs, y, rule="gcv", lams=LAMS, prior=prior)
    for f in range(3):
        cv = ref.curves(y[f].numpy(), LAMS, prior=prior.numpy())
        np.testing.assert_allclose(c.rho[f].numpy(), cv["rho"], rtol=1e-9)
        np.testing.assert_allclose(c.eta[f].numpy(), cv["eta"], rtol=1e-9)
        np.testing.assert_allclose(c.dof[0].numpy(), cv["t"], rtol=1e-9)
    # and against the observer's own objective at the minimiser (sweeps, not the eigenbasis)
    lam = float(LAMS[20])
    r = tf.reconstruct(obs, y, lam=lam, prior=prior, method="direct")
    J = obs.objective(r.x0, y, lam=0.0)
    np.testing.assert_allclose(c.rho[:, 20].numpy(), 2 * J.numpy(), rtol=1e-9)


def test_curvature_equals_finite_differences_of_the_lcurve(small):
    """The closed-form curvature equals the curvature of the sampled curve (central differences)."""
    _net, obs, _x, y, _sigma, _ref = small
    fine = np.logspace(-6, 0, 1201)
    c = choose_lam(obs, y, rule="lcurve", lams=fine)
    s = np.log(fine)
    a, b = 0.5 * np.log(c.rho[0].numpy()), np.log(c.eta[0].numpy())
    da, db = np.gradient(a, s), np.gradient(b, s)
    dda, ddb = np.gradient(da, s), np.gradient(db, s)
    kfd = (da * ddb - dda * db) / (da ** 2 + db ** 2) ** 1.5
    inner = slice(5, -5)
    err = np.abs(kfd[inner] - c.curve[0].numpy()[inner])
    assert err.max() < 1e-3 * np.abs(c.curve[0].numpy()).max()


@pytest.mark.parametrize("rule", ["gcv", "lcurve", "evidence", "discrepancy"])
def test_refinement_finds_the_continuous_optimum(small, rule):
    """lams=None: the refined lam is the optimum between the grid neighbours (scipy's bounded
    Brent on the dense reference's curve), not a grid point."""
    _net, obs, _x, y, sigma, ref = small
    c = choose_lam(obs, y, rule=rule, sigma=sigma)
    assert c.refined and c.lams.numel() >= 60
    assert float(c.lams[0]) <= 1e-13 * ref.G.max() * 1.01 and float(c.lams[-1]) >= 99 * np.linalg.eigvalsh(ref.G).max()
    f = 0
    i = int(c.index[f])
    lo, hi = np.log(c.lams[max(i - 1, 0)].item()), np.log(c.lams[min(i + 1, len(c.lams) - 1)].item())
    yf = y[f].numpy()
    if rule == "discrepancy":
        target = sigma ** 2 * ref.k * ref.w.sum()
        hi = np.log(c.lams[i + 1].item())
        lo = np.log(c.lams[i].item())
        root = scipy.optimize.brentq(lambda s: ref.curves(yf, [np.exp(s)])["rho"][0] - target, lo, hi,
                                     xtol=1e-12)
        np.testing.assert_allclose(float(c.lam[f]), np.exp(root), rtol=1e-7)
        return
    sign = 1 if rule == "gcv" else -1
    score = lambda s: sign * ref.rule(rule, yf, np.array([np.exp(s)]), sigma=sigma)[0][0]
    opt = scipy.optimize.minimize_scalar(score, bounds=(lo, hi), method="bounded",
                                         options={"xatol": 1e-10})
    assert abs(np.log(float(c.lam[f])) - opt.x) < 1e-4
    assert score(np.log(float(c.lam[f]))) <= score(np.log(c.lams[i].item())) + 1e-12 * abs(score(opt.x))


def test_choice_is_invariant_to_the_data_scale(small):
    """Scaling y by 1e6 leaves the choice unchanged. A refined minimum is located only to
    ~sqrt(rounding of the curve) in log lam (V has ~1e-13 relative rounding here, so ~3e-7):
    1e-5 is that precision with margin; the discrepancy root is located to 1e-12."""
    _net, obs, _x, y, sigma, _ref = small
    for rule in ("gcv", "lcurve", "evidence"):
        a = choose_lam(obs, y, rule=rule)
        b = choose_lam(obs, y * 1e6, rule=rule)
        torch.testing.assert_close(a.lam, b.lam, rtol=1e-5, atol=0)
        if rule == "evidence":
            torch.testing.assert_close(b.sigma, 1e6 * a.sigma, rtol=1e-6, atol=0)
    a = choose_lam(obs, y, rule="discrepancy", sigma=sigma)
    b = choose_lam(obs, y * 1e-6, rule="discrepancy", sigma=sigma * 1e-6)
    torch.testing.assert_close(a.lam, b.lam, rtol=1e-10, atol=0)


def test_batched_topologies_and_per_field_sigma():
    """G topologies x B fields share one call; each field equals its own single-field call."""
    nets = [tf.chain(9), tf.grid(3)]
    obs = tf.Observer(nets, [0, 1], T=3.0, rate=10.0)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(2, 4, 9, generator=gen, dtype=F64)
    sig = torch.tensor([0.01, 0.02, 0.05, 0.1], dtype=F64)
    y = obs.observe(x, noise=0.0) + sig[:, None, None] * torch.randn(2, 4, 31, 2, generator=gen, dtype=F64)
    grid = np.logspace(-9, 1, 51)
    for rule in ("discrepancy", "evidence"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            c = choose_lam(obs, y, rule=rule, sigma=sig, lams=grid)
        assert c.lam.shape == (2, 4) and c.sigma.shape == (2, 4) and c.curve.shape == (2, 4, 51)
        for gi, net in enumerate(nets):
            one = tf.Observer(net, [0, 1], T=3.0, rate=10.0)
            for b in range(4):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    s = choose_lam(one, y[gi, b], rule=rule, sigma=float(sig[b]), lams=grid)
                assert float(c.lam[gi, b]) == float(s.lam)
                torch.testing.assert_close(c.curve[gi, b], s.curve, rtol=1e-10, atol=0)
    # The refined choice per field equals the single-network one: the batch offers each
    # topology the candidates of its own default grid and refines inside it, so both pick the
    # same grid point and refine to the same optimum. Where the curve is flat the optimum is
    # located only to ~sqrt(rounding / curvature) in log lam (~5e-7 here), so the check is on
    # the independent dense curve: equal values to rounding, and the bounded-Brent optimum.
    ref = {gi: DenseReference(net, [0, 1], T=3.0, rate=10.0) for gi, net in enumerate(nets)}
    for rule in ("gcv", "evidence", "discrepancy"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            c = choose_lam(obs, y, rule=rule, sigma=sig)
        for gi, net in enumerate(nets):
            one = tf.Observer(net, [0, 1], T=3.0, rate=10.0)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                s = choose_lam(one, y[gi], rule=rule, sigma=sig)
            assert torch.equal(c.lams[c.index[gi]], s.lams[s.index])  # the same grid point
            if rule == "discrepancy":  # a root of a monotone function: located to 2^-40
                torch.testing.assert_close(c.lam[gi], s.lam, rtol=1e-9, atol=0)
                continue
            for b in range(4):
                yb, sb = y[gi, b].numpy(), float(sig[b])
                curve = lambda t: ref[gi].rule(rule, yb, np.atleast_1d(np.exp(t)), sigma=sb)[0]
                vc, vs = curve(np.log([float(c.lam[gi, b]), float(s.lam[b])]))
                assert abs(vc - vs) <= 1e-12 * abs(vs)
                i, sign = int(s.index[b]), (1 if rule == "gcv" else -1)
                opt = scipy.optimize.minimize_scalar(
                    lambda t: sign * curve(t)[0], method="bounded", options={"xatol": 1e-10},
                    bounds=(np.log(float(s.lams[max(i - 1, 0)])),
                            np.log(float(s.lams[min(i + 1, s.lams.numel() - 1)]))))
                assert abs(np.log(float(c.lam[gi, b])) - opt.x) < 1e-4


def test_reconstruct_with_a_rule_uses_choose_lam(small):
    _net, obs, _x, y, sigma, ref = small
    for rule in ("gcv", "discrepancy", "evidence"):
        c = choose_lam(obs, y, rule=rule, sigma=sigma)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", tf.AccuracyWarning)
            r = tf.reconstruct(obs, y, lam=rule, sigma=sigma)
        assert r.lam_rule == rule and r.lam.shape == (3,)
        torch.testing.assert_close(r.lam, c.lam, rtol=0, atol=0)
        for f in range(3):
            lam = float(c.lam[f])
            b = sum(ref.w[m] * ref.E[m].T @ y[f, m].numpy() for m in range(ref.M + 1))
            xs = np.linalg.solve(ref.G + lam * np.eye(ref.n), b)
            np.testing.assert_allclose(r.x0[f].numpy(), xs, rtol=1e-7, atol=1e-9 * np.abs(xs).max())


# ------------------------------------------------------------------ the chosen lam vs the oracle
def _oracle_case(net, sigma, seeds=16):
    obs = tf.Observer(net, net.first(30), T=50.0, rate=10.0)
    x = tf.gaussian_field(net.positions)
    gen = torch.Generator().manual_seed(int(sigma * 1e4) + net.n)
    y = obs.observe(x.expand(seeds, -1), noise=sigma, generator=gen)
    Gm = obs.gramian()
    b = obs.adjoint(obs.weighted(y[None]))[0]  # (seeds, N)
    fine = torch.logspace(-12, 1, 261, dtype=F64)
    eye = torch.eye(net.n, dtype=F64)
    xs = torch.stack([torch.linalg.solve(Gm + float(l) * eye, b.T).T for l in fine])  # (n, seeds, N)
    errs = (xs - x).norm(dim=-1) / x.norm()  # (n, seeds)

    def err_at(lam):
        sol = torch.stack([torch.linalg.solve(Gm + float(l) * eye, b[i]) for i, l in enumerate(lam)])
        return (sol - x).norm(dim=-1) / x.norm()

    return obs, y, errs.min(0).values, err_at


@pytest.mark.parametrize("topology", ["grid", "chain"])
@pytest.mark.parametrize("sigma", [1e-3, 1e-2])
def test_gcv_and_discrepancy_are_near_the_oracle(topology, sigma):
    """The paper's case (N = 100, k = 30, T = 50 s, 10 Hz, Gaussian field), 32 noise seeds: the
    median of error(chosen lam) / error(oracle lam on a fine grid) is <= 1.3 for GCV and <= 1.8
    for the discrepancy principle (tau = 1). With n_d = 15030 samples and N = 100 unknowns, rho
    fluctuates by ~sqrt(2 n_d) = 173 (units sigma^2 h) while the least-squares residual sits
    only ~N = 100 below the target, so for a sizeable share of draws no lam meets the bound:
    those fields get the GCV choice (unmet="gcv"); the smallest lam (unmet="smallest") would
    give them a catastrophic error."""
    net = tf.grid(10) if topology == "grid" else tf.chain(100)
    obs, y, best, err_at = _oracle_case(net, sigma, seeds=32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        choices = {rule: choose_lam(obs, y, rule=rule, sigma=sigma) for rule in ("gcv", "discrepancy")}
        smallest = choose_lam(obs, y, rule="discrepancy", sigma=sigma, unmet="smallest")
    ratios = {rule: err_at(c.lam) / best for rule, c in choices.items()}
    # the oracle is the minimum over a 20-per-decade grid: a refined lam may beat it, barely
    assert (ratios["gcv"] >= 0.99).all() and (ratios["discrepancy"] >= 0.99).all()
    assert float(ratios["gcv"].median()) <= 1.3, ratios["gcv"]
    assert float(ratios["discrepancy"].median()) <= 1.8, ratios["discrepancy"]
    info = choices["discrepancy"].info
    unmet = info["unmet"]
    assert 0 < info["unsatisfied"] == int(unmet.sum()) < 16  # the tail is real, not the majority
    assert torch.equal(choices["discrepancy"].lam[unmet], choices["gcv"].lam[unmet])
    assert torch.equal(smallest.lam[~unmet], choices["discrepancy"].lam[~unmet])
    assert float((err_at(smallest.lam) / best)[unmet].max()) > 100  # what the fallback avoids


# ------------------------------------------------------------------ bad input
def test_bad_input_raises_clear_errors(small):
    _net, obs, _x, y, _sigma, _ref = small
    with pytest.raises(ValueError, match="unknown rule"):
        choose_lam(obs, y, rule="oracle")
    with pytest.raises(TypeError, match="rule"):
        choose_lam(obs, y, rule=3)
    with pytest.raises(ValueError, match="needs the noise level"):
        choose_lam(obs, y, rule="discrepancy")
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="sigma"):
            choose_lam(obs, y, rule="discrepancy", sigma=bad)
    with pytest.raises(TypeError, match="sigma"):
        choose_lam(obs, y, rule="evidence", sigma="0.1")
    with pytest.raises(ValueError, match="sigma"):
        choose_lam(obs, y, rule="evidence", sigma=torch.tensor([0.1, -0.1, 0.1]))
    with pytest.raises(ValueError, match="sigma"):
        choose_lam(obs, y, rule="evidence", sigma=torch.tensor([0.1, 0.1]))  # batch is 3
    with pytest.raises(ValueError, match="empty"):
        choose_lam(obs, y, lams=[])
    for bad in ([1e-3, 0.0], [1e-3, -1.0], [1e-3, float("nan")]):
        with pytest.raises(ValueError, match="lams"):
            choose_lam(obs, y, lams=bad)
    with pytest.raises(ValueError, match="1-D"):
        choose_lam(obs, y, lams=torch.ones(2, 2))
    with pytest.raises(TypeError, match="lams"):
        choose_lam(obs, y, lams="1e-3")
    with pytest.raises(ValueError, match="tau"):
        choose_lam(obs, y, rule="discrepancy", sigma=0.1, tau=0.0)
    with pytest.raises(TypeError, match="Observer"):
        choose_lam("obs", y)
    with pytest.raises(ValueError, match="y"):
        choose_lam(obs, y[..., :-1])
    with pytest.raises(ValueError, match="prior"):
        choose_lam(obs, torch.zeros_like(y), rule="lcurve")


def test_discrepancy_unreachable_warns_and_falls_back_to_gcv(small):
    """No candidate meets the bound (sigma 1000x too small): every field gets exactly the GCV
    choice (default), the smallest candidate (unmet="smallest"), or a ValueError ("error")."""
    _net, obs, _x, y, sigma, _ref = small
    for lams in (LAMS, None):  # on the grid and refined
        gcv = choose_lam(obs, y, rule="gcv", lams=lams)
        with pytest.warns(RuntimeWarning, match="discrepancy.*GCV choice"):
            c = choose_lam(obs, y, rule="discrepancy", sigma=sigma * 1e-3, lams=lams)
        assert c.info["unsatisfied"] == 3 and c.info["fallback"] == "gcv"
        assert c.info["unmet"].dtype == torch.bool and c.info["unmet"].shape == (3,)
        assert c.info["unmet"].all()
        assert torch.equal(c.lam, gcv.lam) and torch.equal(c.index, gcv.index)
        with pytest.warns(RuntimeWarning, match="smallest candidate"):
            s = choose_lam(obs, y, rule="discrepancy", sigma=sigma * 1e-3, lams=lams, unmet="smallest")
        assert (s.index == 0).all() and s.info["unsatisfied"] == 3
        assert torch.equal(s.lam, s.lams[0].expand(3))
        with pytest.raises(ValueError, match="3/3 field"):
            choose_lam(obs, y, rule="discrepancy", sigma=sigma * 1e-3, lams=lams, unmet="error")


def test_discrepancy_fallback_only_touches_unmet_fields(small):
    """Per-field sigma: the fields that meet the bound keep their discrepancy lam whatever
    ``unmet`` says; the others get the GCV lam of the same batch."""
    _net, obs, _x, y, sigma, _ref = small
    sig = torch.tensor([sigma, sigma * 1e-3, sigma], dtype=F64)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        met = choose_lam(obs, y[[0, 2]], rule="discrepancy", sigma=sigma)
    assert met.info["unsatisfied"] == 0 and not met.info["unmet"].any()
    with pytest.warns(RuntimeWarning, match="1/3 field"):
        c = choose_lam(obs, y, rule="discrepancy", sigma=sig)
    with pytest.warns(RuntimeWarning, match="1/3 field"):
        s = choose_lam(obs, y, rule="discrepancy", sigma=sig, unmet="smallest")
    assert c.info["unmet"].tolist() == [False, True, False]
    assert float(c.lam[1]) == float(choose_lam(obs, y, rule="gcv").lam[1])
    assert float(s.lam[1]) == float(s.lams.min())
    torch.testing.assert_close(c.lam[[0, 2]], s.lam[[0, 2]], rtol=0, atol=0)
    torch.testing.assert_close(c.lam[[0, 2]], met.lam, rtol=1e-12, atol=0)
    with pytest.raises(ValueError, match="1/3 field"):
        choose_lam(obs, y, rule="discrepancy", sigma=sig, unmet="error")
    # "error" is silent where every field meets the bound
    assert torch.equal(choose_lam(obs, y[[0, 2]], rule="discrepancy", sigma=sigma, unmet="error").lam,
                       met.lam)


def test_bad_unmet_raises_a_clear_error(small):
    _net, obs, _x, y, sigma, _ref = small
    for bad in ("oracle", "GCV", ""):
        with pytest.raises(ValueError, match="unmet.*gcv.*smallest.*error"):
            choose_lam(obs, y, rule="discrepancy", sigma=sigma, unmet=bad)
    for bad in (None, 0, True):
        with pytest.raises(TypeError, match="unmet"):
            choose_lam(obs, y, rule="discrepancy", sigma=sigma, unmet=bad)
    with pytest.raises(ValueError, match="unmet"):  # validated whatever the rule
        choose_lam(obs, y, rule="gcv", unmet="largest")


def test_default_grid_spans_the_spectrum():
    g = torch.tensor([[0.0, 1e-9, 2.0]], dtype=F64)
    lams = default_lams(g)
    assert 60 <= lams.numel() <= 100
    step = 10 ** (1 / 5)
    # the smallest lattice range 10^(j/5) that covers [1e-14, 1e2] * ||G|| = [2e-14, 2e2]
    assert float(lams[0]) <= 2e-14 < float(lams[0]) * step
    assert float(lams[-1]) / step < 2e2 <= float(lams[-1])
    j = np.log10(lams.numpy()) * 5
    np.testing.assert_allclose(j, np.round(j), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.diff(np.round(j)), 1)
    # a batch's grid holds each topology's own grid, point for point
    both = default_lams(torch.tensor([[0.0, 2.0], [0.0, 3e4]], dtype=F64))
    for top in (2.0, 3e4):
        own = default_lams(torch.tensor([[0.0, top]], dtype=F64))
        i = int(torch.searchsorted(both, own[0]))
        assert torch.equal(both[i:i + own.numel()], own)


# ------------------------------------------------------------------ the low-rank route
LOWRANK_CASES = {
    "grid-kernel": (lambda: tf.grid(10), list(range(0, 100, 9)), "spectral"),
    "chain-kernel": (lambda: tf.chain(200), [0, 100], "spectral"),
    "rgg-sweep": (lambda: tf.random_geometric(120, 0.18, seed=4), [0, 9, 21, 33], "chebyshev"),
}


@functools.cache  # one observer per case: its forms are built once
def _lowrank_case(name, fields=4, sigma=0.01):
    make, acc, prop = LOWRANK_CASES[name]
    net = make()
    obs = tf.Observer(net, acc, T=30.0, rate=10.0, propagator=prop)
    x = tf.gaussian_field(net.positions) if net.positions is not None else torch.ones(net.n, dtype=F64)
    y = obs.observe(x.expand(fields, -1), noise=sigma, generator=torch.Generator().manual_seed(7))
    return net, obs, y, sigma


@pytest.mark.parametrize("name", sorted(LOWRANK_CASES))
@pytest.mark.parametrize("rule", RULES)
def test_lowrank_route_makes_the_exact_routes_choice(name, rule):
    _net, obs, y, sigma = _lowrank_case(name)
    sig = sigma if rule == "discrepancy" else None
    lams = np.logspace(-6, 0, 31)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # discrepancy unmet: the same fallback
        exact = choose_lam(obs, y, rule=rule, sigma=sig, lams=lams, route="exact")
        low = choose_lam(obs, y, rule=rule, sigma=sig, lams=lams, route="lowrank")
        # refined off the grid: the same optimum to the flatness of the curve
        ex_r = choose_lam(obs, y, rule=rule, sigma=sig, route="exact")
        lo_r = choose_lam(obs, y, rule=rule, sigma=sig, route="lowrank")
    assert low.info["route"] == "lowrank" and low.info["rank"] <= obs.n
    floor = low.info["lam_floor"]
    assert torch.equal(low.index, exact.index)
    trusted = torch.as_tensor(lams) >= float(floor.max())
    # the curves on the trusted candidates, where G_r is within lowrank_tol lam of G
    np.testing.assert_allclose(low.curve[:, trusted].numpy(), exact.curve[:, trusted].numpy(), rtol=2e-2,
                               atol=1e-6 * float(exact.curve[:, trusted].abs().max()))
    assert torch.isnan(low.curve[:, ~trusted]).all()
    np.testing.assert_allclose(lo_r.lam.numpy(), ex_r.lam.numpy(), rtol=2e-2)
    assert (lo_r.lam >= lo_r.info["lam_floor"].max()).all()


def test_lowrank_route_grows_until_the_choice_leaves_the_floor():
    _net, obs, y, _ = _lowrank_case("grid-kernel", sigma=1e-4)  # small noise: a small lam
    from torchfield.noise import lowrank_gram

    c = choose_lam(obs, y, rule="gcv", route="lowrank")
    lr = lowrank_gram(obs.astype(F64))
    assert not c.info["at_floor"].any()
    assert (c.lam > c.info["lam_floor"].max()).all()
    assert float(lr.gap.max()) <= 1e-2 * float(c.lam.min())  # the tolerance at the chosen lam


def test_lowrank_route_warns_when_the_basis_cap_stops_it(monkeypatch):
    from torchfield.normal import lowrank

    net = tf.grid(10)
    obs = tf.Observer(net, list(range(0, 100, 9)), T=30.0, rate=10.0)
    y = obs.observe(tf.gaussian_field(net.positions))  # noiseless: GCV wants lam -> 0
    monkeypatch.setattr(lowrank, "BASIS_BYTES", 2 * 8 * net.n * 24)  # 24 vectors
    with pytest.warns(tf.AccuracyWarning, match="below the smallest lam the rank-24 Gramian resolves"):
        c = choose_lam(obs, y, rule="gcv", route="lowrank")
    assert c.info["at_floor"].all() and c.info["rank"] == 24


def test_routes_auto_policy_and_refusals(monkeypatch):
    from torchfield import noise

    grid_rows = tf.Observer(tf.grid(6), tf.grid(6).first(12), T=2.0)
    scattered = tf.Observer(tf.grid(6), [0, 7, 20], T=2.0)
    assert noise.resolve_route(scattered) == "exact"
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    assert noise.resolve_route(scattered) == "lowrank"
    assert noise.resolve_route(grid_rows) == "exact"  # the rows form holds any N
    with pytest.raises(ValueError, match="unknown route 'fast'"):
        choose_lam(scattered, scattered.observe(torch.ones(36, dtype=F64)), route="fast")
    y = scattered.observe(torch.ones(36, dtype=F64), noise=0.01, generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="lowrank_tol"):
        choose_lam(scattered, y, lowrank_tol=0.0)
    with pytest.raises(ValueError, match="no candidate lam is resolved"):
        choose_lam(scattered, y, lams=[1e-30, 1e-29], route="lowrank")


def test_reconstruct_with_a_rule_beyond_the_matrix_limit(monkeypatch):
    from torchfield import noise

    _net, obs, y, _ = _lowrank_case("grid-kernel")
    ref = tf.reconstruct(obs, y, lam="gcv")
    monkeypatch.setattr(tfplan, "MATRIX_MAX_N", 16)
    # r k >= N here: without room for the modal G (no tridiagonal route), the low-rank one
    monkeypatch.setattr(tfplan, "_fits", lambda nbytes, device=None: False)
    obs2 = tf.Observer(obs.network, obs.accessible, T=30.0, rate=10.0)
    res = tf.reconstruct(obs2, y, lam="gcv")
    assert res.info["route"] == "cg+lowrank/kernel" and res.converged.all()
    x_ref = tf.reconstruct(obs, y, lam=float(res.lam[0]), method="direct").x0[0]
    dist = ((res.x0[0] - x_ref).norm() / x_ref.norm()).item()
    assert dist <= float(res.error_bound[0]) + 1e-14 and float(res.error_bound[0]) < 1e-6
    np.testing.assert_allclose(res.lam.numpy(), ref.lam.numpy(), rtol=2e-2)


def _grid16(sigma, fields=4):
    net = tf.grid(16)
    obs = tf.Observer(net, list(range(0, 256, 23)), T=20.0)
    gen = torch.Generator().manual_seed(1)
    y0 = obs.observe(torch.randn(fields, net.n, generator=gen, dtype=F64))
    return obs, y0 + sigma * torch.randn(y0.shape, generator=gen, dtype=F64)


def test_lowrank_lcurve_finds_the_global_maximum_below_the_floor():
    """The L-curve's curvature has several maxima; the largest may lie below the first floor."""
    obs, y = _grid16(1e-3)
    exact = choose_lam(obs, y, "lcurve", route="exact")
    low = choose_lam(obs, y, "lcurve", route="lowrank")
    np.testing.assert_allclose(low.lam.numpy(), exact.lam.numpy(), rtol=1e-3)


def test_lowrank_discrepancy_grows_where_the_bound_is_met_below_the_floor():
    obs, y = _grid16(0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        exact = choose_lam(obs, y, "discrepancy", sigma=0.297, route="exact")
        low = choose_lam(obs, y, "discrepancy", sigma=0.297, route="lowrank")
        low_err = choose_lam(obs, y, "discrepancy", sigma=0.297, route="lowrank", unmet="error")
    assert not exact.info["unmet"].any() and float(exact.lam.min()) < 1e-6  # one field needs a tiny lam
    assert not low.info["unmet"].any()
    np.testing.assert_allclose(low.lam.numpy(), exact.lam.numpy(), rtol=1e-3)
    assert torch.equal(low_err.lam, low.lam)  # "error" only judges the final answer


def test_lowrank_on_one_topology_of_a_batch():
    obs = tf.Observer([tf.grid(6)] * 2, torch.tensor([[0, 7, 20], [3, 14, 30]]), T=10.0)
    y = obs.observe(torch.randn(2, 36, dtype=F64, generator=torch.Generator().manual_seed(0)),
                    noise=0.01, generator=torch.Generator().manual_seed(1))
    both = choose_lam(obs, y, "gcv", route="lowrank")
    one = choose_lam(obs.select(1), y[1], "gcv", route="lowrank")  # not the batch's basis
    np.testing.assert_allclose(float(one.lam), float(both.lam[1]), rtol=1e-3)


@pytest.mark.parametrize("tau", [1.2, 1.5])
def test_discrepancy_safety_factor_matches_the_dense_reference(small, tau):
    """tau enters squared (rho <= tau^2 sigma^2 k sum w): the choice on a grid and the refined
    root both equal the dense reference's, for tau != 1 (where tau and tau^2 differ)."""
    _net, obs, _x, y, sigma, ref = small
    grid = np.logspace(-8, 1, 46)
    yf = y[0].numpy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        c = choose_lam(obs, y, rule="discrepancy", sigma=sigma, tau=tau, lams=grid)
        r = choose_lam(obs, y, rule="discrepancy", sigma=sigma, tau=tau)
    _, i = ref.rule("discrepancy", yf, grid, sigma=sigma, tau=tau)
    assert int(c.index[0]) == i
    target = tau ** 2 * sigma ** 2 * ref.k * ref.w.sum()
    j = int(r.index[0])
    root = scipy.optimize.brentq(lambda s: ref.curves(yf, [np.exp(s)])["rho"][0] - target,
                                 np.log(r.lams[j].item()), np.log(r.lams[j + 1].item()), xtol=1e-12)
    np.testing.assert_allclose(float(r.lam[0]), np.exp(root), rtol=1e-7)


def test_a_prior_far_from_the_data_and_a_choice_at_the_grid_end_are_named():
    """Salinity-like data (35 +- 0.3) with the zero prior: GCV returns a poor estimate, and
    says why; with the consensus prior it does not warn and the estimate is far better."""
    net = tf.grid(6)
    obs = tf.Observer(net, net.first(10), T=10.0)
    x = 35.0 + 0.3 * tf.gaussian_field(net.positions)
    y = obs.observe(x, noise=0.01, generator=torch.Generator().manual_seed(0))
    with pytest.warns(tf.ModelWarning, match="prior is far from the data"):
        zero = tf.reconstruct(obs, y, lam="gcv")
    with warnings.catch_warnings():
        warnings.simplefilter("error", tf.ModelWarning)
        cons = tf.reconstruct(obs, y, lam="gcv", prior="consensus")
        choose_lam(obs, y - 35.0, rule="gcv")  # centred data: no warning either
    rmse = lambda r: float((r.x0 - x).pow(2).mean().sqrt())
    assert rmse(cons) < 0.5 * rmse(zero)
    # a candidate grid whose smallest value is the rule's choice
    with pytest.warns(tf.ModelWarning, match="smallest candidate"):
        c = choose_lam(obs, y - 35.0, rule="gcv", lams=[1e2, 1e3, 1e4])
    assert float(c.lam) == 1e2


# ------------------------------------------------------------------ candidates as given
def test_python_candidates_are_float64_and_a_bad_one_is_named():
    """``lams=[1e-4]`` is the float64 number 1e-4 (not rounded through float32 to 9.9999997e-05),
    and an inf or NaN candidate is named with its position."""
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=3.0, rate=10.0)
    y = obs.observe(tf.gaussian_field(net.positions), noise=1e-2, generator=torch.Generator().manual_seed(0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # one candidate: the rule has no inside optimum
        for lams in ([1e-4], (1e-4,), np.array([1e-4])):
            c = choose_lam(obs, y, lams=lams)
            assert c.lams.dtype == F64 and c.lams.tolist() == [1e-4] and float(c.lam) == 1e-4
        # a float32 tensor keeps its own (float32) values exactly
        c = choose_lam(obs, y, lams=torch.tensor([1e-4]))
        assert float(c.lam) == float(np.float32(1e-4))
    with pytest.raises(ValueError, match=r"got inf at index 1 \(1 bad value"):
        choose_lam(obs, y, lams=[1e-3, float("inf"), 1e-2])
    with pytest.raises(ValueError, match=r"got nan at index 0"):
        choose_lam(obs, y, lams=[float("nan"), 1e-3])
    with pytest.raises(ValueError, match=r"got -1.0 at index 2"):
        choose_lam(obs, y, lams=[1e-3, 1e-2, -1.0])


# ------------------------------------------------------------------ per-field masks
def _per_field_case():
    net = tf.grid(4)
    obs = tf.Observer(net, net.first(4), T=3.0, rate=10.0)
    gen = torch.Generator().manual_seed(4)
    x = torch.stack([tf.gaussian_field(net.positions), 0.5 * tf.gaussian_field(net.positions) + 0.2,
                     torch.rand(net.n, generator=gen, dtype=F64)])
    y = obs.observe(x, noise=1e-2, generator=gen)
    received = torch.rand(y.shape, generator=gen) > 0.3
    received[2] = torch.rand(y.shape[1:], generator=gen) > 0.8  # one field lost 80 %
    return net, obs, y, received


@pytest.mark.parametrize("rule, sigma", [("gcv", None), ("discrepancy", 1e-2), ("evidence", None),
                                         ("lcurve", None)])
def test_per_field_masks_choose_each_fields_lam_alone(rule, sigma):
    """NaNs that differ per field (one Gramian per field): each field gets exactly the lam a call
    on that field alone (its own mask) gives, on the union of their grids."""
    _, obs, y, received = _per_field_case()
    lost = y.clone()
    lost[~received] = float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = choose_lam(obs, lost, rule=rule, sigma=sigma)
        alone = [choose_lam(obs.masked(received[b]), y[b], rule=rule, sigma=sigma) for b in range(3)]
        # the same by a (B, M+1, k) mask on the observer
        masked = choose_lam(obs.masked(received), y, rule=rule, sigma=sigma)
    assert batch.lam.shape == (3,) and batch.info["masks"] == "per-field"
    assert batch.lam.tolist() == [float(a.lam) for a in alone] == masked.lam.tolist()
    assert len(set(batch.lam.tolist())) == 3  # the fields' own choices differ
    for b, a in enumerate(alone):
        i = int(batch.index[b])
        assert float(batch.lams[i]) == pytest.approx(float(a.lams[int(a.index)]), rel=1e-12)
        own = ~torch.isnan(batch.curve[b])
        np.testing.assert_allclose(batch.curve[b][own].numpy(), a.curve.numpy(), rtol=1e-12)
        np.testing.assert_allclose(batch.dof[b][own].numpy(), a.dof[0].numpy(), rtol=1e-12)
        assert int(batch.info["n_d"][b]) == int(received[b].sum())


def test_per_field_masks_reconstruct_with_a_rule_at_each_fields_own_lam():
    """``reconstruct(lam=rule)`` on per-field NaNs: field b is the dense minimiser of its own
    received samples at its own chosen lam (a float64 numpy solve from scipy's expm)."""
    from dense_reference import minimiser, model

    net, obs, y, received = _per_field_case()
    lost = y.clone()
    lost[~received] = float("nan")
    res = tf.reconstruct(obs, lost, lam="gcv")
    choice = choose_lam(obs, lost, rule="gcv")
    assert res.lam.tolist() == choice.lam.tolist() and res.lam_rule == "gcv"
    assert res.converged.all() and res.x0.shape == (3, net.n)
    L = net.dense_laplacian().numpy()
    for b in range(3):
        R, W = model([L], [0.0], obs.accessible.tolist(), obs.M, 1.0 / obs.rate, received[b].numpy())
        ref = minimiser(R, W, lost[b].numpy(), float(res.lam[b]))
        dist = np.linalg.norm(res.x0[b].numpy() - ref) / np.linalg.norm(ref)
        assert dist <= float(res.error_bound[b]) <= 1e-6
    # the same with sigma per field for the discrepancy principle, and consensus priors
    sig = torch.tensor([1e-2, 1e-2, 2e-2], dtype=F64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = tf.reconstruct(obs, lost, lam="discrepancy", sigma=sig, prior="consensus")
        one = [tf.reconstruct(obs.masked(received[b]), y[b], lam="discrepancy", sigma=float(sig[b]),
                              prior="consensus") for b in range(3)]
    for b in range(3):
        assert float(res.lam[b]) == float(one[b].lam)
        np.testing.assert_allclose(res.x0[b].numpy(), one[b].x0.numpy(), rtol=1e-12, atol=1e-14)
