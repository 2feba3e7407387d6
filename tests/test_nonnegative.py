"""Tests of the closest non-negative irradiance (``--window optimal``).

Truths used: the convex-projection optimality condition checked against
explicit non-negative functions of the span (squares and clamped-free
linear functions, built from the conventions table, not from the fit);
an independent solver (scipy SLSQP) on a dense constraint grid; dense
Fibonacci grids for non-negativity; the brute-force irradiance of
:mod:`shbake.core.reference` for the error figures.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from shbake.core.basis import sh_eval
from shbake.core.lobe import cosine_lobe_factors, expand_bands, radiance_to_irradiance
from shbake.core.models import reconstruct_directions
from shbake.core.projection import project_latlong
from shbake.core.reference import (
    brute_force_irradiance_latlong_rings,
    normal_grid,
    relative_rms_error,
)
from shbake.core.windows import (
    OPTIMAL_METHOD,
    WINDOW_CHOICES,
    apply_window,
    auto_window,
    factors_of_record,
    fibonacci_sphere,
    optimal_nonnegative,
    resolve_window,
)
from tests.conftest import Y00, sun_sky, unit


def delta_irradiance(s, order, power=1.0):
    """Irradiance coefficients of a delta light ``power`` at ``s`` (it rings)."""
    return radiance_to_irradiance(power * sh_eval(unit(s), order)[:, None])


# --------------------------------------------------------------- non-negative functions of the span


def coeffs_linear(alpha, v, order):
    """``alpha + v·n`` (non-negative when ``alpha ≥ |v|``): conventions table, band 0 and 1."""
    c = np.zeros(order * order)
    c[0] = alpha / Y00  # 1 = Y00 / Y00
    k1 = 0.5 * math.sqrt(3.0 / math.pi)  # Y1-1 = -k1 y, Y10 = k1 z, Y11 = -k1 x
    c[1], c[2], c[3] = -v[1] / k1, v[2] / k1, -v[0] / k1
    return c


def coeffs_square(v, order):
    """``(v·n)² = |v|²/3 + (2/3)|v|² P2(v̂·n)``, ``P2(v̂·n) = (4π/5) Σ_m Y2m(v̂) Y2m(n)``."""
    c = np.zeros(order * order)
    r2 = float(np.dot(v, v))
    c[0] = r2 / 3.0 / Y00
    c[4:9] = (2.0 / 3.0) * r2 * (4.0 * math.pi / 5.0) * sh_eval(unit(v), 3)[4:9]
    return c


def random_nonnegative(rng, order, count):
    out = []
    for _ in range(count):
        v = rng.normal(size=3)
        c = coeffs_linear(np.linalg.norm(v) * (1.0 + rng.uniform(0, 0.5)), v, order)
        c += rng.uniform(0, 3) * coeffs_square(rng.normal(size=3), order)
        out.append(c)
    return np.array(out)


# --------------------------------------------------------------- optimality


@pytest.mark.parametrize("order", [3, 5])
def test_certificate_and_projection_inequality(order):
    e = delta_irradiance([0.3, 0.8, -0.5], order, 5.0) * np.array([1.0, 0.7])
    x, info = optimal_nonnegative(e)
    free = expand_bands(cosine_lobe_factors(order)) != 0
    grid = fibonacci_sphere(60000)
    mean = e[0] * Y00
    for ch in range(2):
        assert info["iterations"][ch] >= 1
        sup, lam = info["support"][ch], info["multipliers"][ch]
        assert len(sup) >= 1 and np.all(lam > 0)
        # KKT: stationarity x - e = Σ λ_j Y_f(n_j) (the free bands only) ...
        g = sh_eval(sup, order)
        g[:, ~free] = 0.0
        np.testing.assert_allclose(x[:, ch] - e[:, ch], g.T @ lam, rtol=0, atol=1e-12 * mean[ch])
        # ... complementary slackness: active normals sit on the margin ...
        at = sh_eval(sup, order) @ x[:, ch]
        np.testing.assert_allclose(at, info["margin"] * mean[ch], rtol=0, atol=1e-11 * mean[ch])
        # ... and primal feasibility over the whole sphere (dense grid, and certified)
        assert (sh_eval(grid, order) @ x[:, ch]).min() >= -1e-9 * mean[ch]
        assert info["certified_minimum"][ch] >= -1e-9 * mean[ch]
    # bands with A_l = 0 stay exactly 0
    assert np.all(x[~free] == 0.0)
    # the projection inequality (y - x)·(x - e) ≥ 0 for non-negative y of the span,
    # built independently of the fit (x is the projection onto E ≥ δ, so allow δ·Σλ)
    ys = random_nonnegative(np.random.default_rng(1), order, 200)
    for ch in range(2):
        slack = info["margin"] * mean[ch] * info["multipliers"][ch].sum()
        vi = (ys - x[:, ch]) @ (x[:, ch] - e[:, ch])
        assert vi.min() >= -slack - 1e-12


def test_agrees_with_slsqp_on_a_dense_grid():
    # independent solver: SLSQP of min |x - e|² s.t. Y(n_j)·x ≥ 0 on 2000 normals,
    # a relaxation of the whole-sphere problem: its optimum can only be lower
    order = 3
    e = delta_irradiance([0.1, -0.6, 0.8], order, 4.0)[:, 0]
    x, info = optimal_nonnegative(e)
    g = sh_eval(fibonacci_sphere(2000), order)
    res = minimize(
        lambda z: float(np.sum((z - e) ** 2)),
        e.copy(),
        jac=lambda z: 2.0 * (z - e),
        constraints=[{"type": "ineq", "fun": lambda z: g @ z, "jac": lambda z: g}],
        method="SLSQP",
        options={"ftol": 1e-15, "maxiter": 500},
    )
    assert res.success
    obj_ours = float(np.sum((x - e) ** 2))
    assert res.fun <= obj_ours * (1 + 1e-6)  # relaxation
    assert obj_ours <= res.fun * (1 + 2e-3)  # and hardly lower: the grid is fine
    np.testing.assert_allclose(x, res.x, rtol=0, atol=2e-3 * abs(e[0]))
    assert len(info["iterations"]) == 1 and info["iterations"][0] >= 1


def test_no_change_when_already_nonnegative():
    # a smooth positive environment: its irradiance is non-negative, returned bit for bit
    lrad = np.zeros((9, 3))
    lrad[0] = [3.0, 2.0, 1.0]
    lrad[2] = [0.4, 0.2, 0.1]
    lrad[4] = [0.3, 0.1, 0.05]
    e = radiance_to_irradiance(lrad)
    x, info = optimal_nonnegative(e)
    assert np.array_equal(x, e)
    assert info["iterations"] == [0, 0, 0]
    assert info["rms_change"] == [0.0, 0.0, 0.0] and info["band0_change"] == [0.0, 0.0, 0.0]
    one, _ = optimal_nonnegative(e[:, 1])
    assert one.shape == (9,) and np.array_equal(one, e[:, 1])


def test_channels_are_independent_and_lift_fallback():
    e = delta_irradiance([0.0, 1.0, 0.0], 5, 2.0)
    positive = radiance_to_irradiance(np.eye(25)[:, :1] * 5.0)  # a constant environment
    both = np.concatenate([e, positive], axis=1)
    x, info = optimal_nonnegative(both)
    alone, _ = optimal_nonnegative(e)
    np.testing.assert_array_equal(x[:, :1], alone)
    assert np.array_equal(x[:, 1], positive[:, 0]) and info["iterations"][1] == 0
    # iteration limit: band 0 is raised by the remaining deficit, still certified
    lim, li = optimal_nonnegative(e, max_iterations=1)
    mean = e[0, 0] * Y00
    assert 0 < li["lifted"][0] < 0.01 * mean and li["certified_minimum"][0] >= -1e-9 * mean
    assert li["iterations"] == [1]
    assert (sh_eval(fibonacci_sphere(20000), 5) @ lim[:, 0]).min() >= -1e-9 * mean


# --------------------------------------------------------------- the window record


def test_resolve_window_optimal_record_and_apply_window():
    assert "optimal" in WINDOW_CHOICES
    img = sun_sky(128, 64)
    lrad = project_latlong(img, 4)
    rec = resolve_window("optimal", None, lrad)
    json.dumps(rec)  # plain JSON
    assert rec["kind"] == "optimal"
    assert rec["method"] == OPTIMAL_METHOD == "closest non-negative (QP)"
    assert "factors" not in rec and rec["parameter"] is None and rec["auto"] is False
    for key in ("iterations", "certified_minimum", "band0_change", "rms_change", "lifted"):
        assert len(rec[key]) == 3
    assert all(i >= 1 for i in rec["iterations"])
    fit = apply_window(rec, lrad)
    ref, info = optimal_nonnegative(radiance_to_irradiance(lrad))
    np.testing.assert_array_equal(fit, ref)
    assert rec["certified_minimum"] == info["certified_minimum"]
    fit[0, 0] = -1.0  # a copy: the remembered fit is not touched
    np.testing.assert_array_equal(apply_window(rec, lrad), ref)
    # the band-0 move and the RMS change are those of the coefficients
    e = radiance_to_irradiance(lrad)
    np.testing.assert_allclose(rec["band0_change"], (ref[0] - e[0]) / e[0], rtol=1e-12)
    rms = np.linalg.norm(ref - e, axis=0) / math.sqrt(4 * math.pi) / (e[0] * Y00)
    np.testing.assert_allclose(rec["rms_change"], rms, rtol=1e-12)
    # the radiance keeps no window: factors are ones
    np.testing.assert_array_equal(factors_of_record(rec, 4), np.ones(4))
    # every other kind: apply_window is h_l A_l L_lm with the record's factors
    hann = resolve_window("hann", 5.0, lrad)
    np.testing.assert_array_equal(
        apply_window(hann, lrad), radiance_to_irradiance(lrad, np.asarray(hann["factors"]))
    )
    np.testing.assert_array_equal(apply_window(None, lrad), radiance_to_irradiance(lrad))
    assert set(hann) == {"kind", "parameter", "factors", "auto", "definition"}


# --------------------------------------------------------------- error against brute force


def _errors(img, order):
    normals, weights = normal_grid(64, 32)
    truth = brute_force_irradiance_latlong_rings(img, 64, 32)
    lrad = project_latlong(img, order)
    e = radiance_to_irradiance(lrad)
    opt, _ = optimal_nonnegative(e)
    h, _ = auto_window(lrad, "hann")

    def err(c):
        return relative_rms_error(reconstruct_directions(c, normals), truth, weights)

    return err(e), err(opt), err(radiance_to_irradiance(lrad, h))


@pytest.mark.parametrize(
    "sky,order,floor,opt,hann",
    # measured: Rec. 709 luminance relative RMS error, 64×32 normals, 256×128 map
    [
        ({}, 3, 0.11397, 0.11737, 0.24414),
        ({}, 5, 0.05645, 0.05670, 0.07066),
        ({"ratio": 30.0, "ground": 0.02}, 5, 0.06691, 0.07718, 0.76051),
    ],
)
def test_optimal_costs_far_less_than_auto_hann(sky, order, floor, opt, hann):
    f, o, hn = _errors(sun_sky(**sky), order)
    np.testing.assert_allclose([f, o, hn], [floor, opt, hann], rtol=2e-3)
    assert f < o < hn
    # non-negativity costs the fit a few % (at most 20 %) over the truncation floor,
    # and less than a tenth of what the weakest non-negative hann window costs
    assert o < 1.2 * f
    assert o - f < 0.1 * (hn - f)


# --------------------------------------------------------------- without scipy


def test_numpy_nnls_equals_scipy_nnls():
    """Lawson–Hanson in numpy against scipy's on random and nearly rank-deficient problems:
    the same fitted ``A x`` (unique, even where ``x`` is not) and residual, and the KKT
    conditions (``x ≥ 0``, gradient ``≤ 0`` at the bound, ``= 0`` off it)."""
    from scipy.optimize import nnls as scipy_nnls

    from shbake.core.windows import nnls

    rng = np.random.default_rng(2)
    for it in range(300):
        m, n = int(rng.integers(1, 25)), int(rng.integers(1, 50))
        a = rng.normal(size=(m, n))
        if it % 3 == 0:  # nearly parallel columns
            a = a[:, :1] + 1e-3 * a
        b = rng.normal(size=m) * 10.0 ** rng.uniform(-3, 3)
        x, r = nnls(a, b, 1000)
        xs, rs = scipy_nnls(a, b, maxiter=1000)
        scale = np.abs(b).max()
        np.testing.assert_allclose(a @ x, a @ xs, rtol=0, atol=1e-12 * scale)
        assert r == pytest.approx(rs, rel=1e-10, abs=1e-12 * scale)
        assert np.all(x >= 0)
        g = a.T @ (b - a @ x)
        assert np.all(g <= 1e-10 * scale * np.abs(a).sum())
        assert np.all(np.abs(g[x > 0]) <= 1e-10 * scale * np.abs(a).sum())
    assert nnls(np.ones((2, 1)), np.array([-1.0, -2.0]))[0][0] == 0.0


def test_the_numpy_solver_fits_as_scipy_does():
    """--window optimal keeps scipy's NNLS (its bytes unchanged); the numpy one gives the
    same closest non-negative fit to the method's precision (the certified minimum and
    the 2δ margin), and the ringing advice's figure to far better than its 3 digits."""
    from shbake.core.ringing import ADVICE_FIT, window_costs

    img = sun_sky()
    for order in (3, 5):
        e = radiance_to_irradiance(project_latlong(img, order))
        fs, info_s = optimal_nonnegative(e)
        fn, info_n = optimal_nonnegative(e, solver="numpy")
        mean = e[0] * Y00
        assert np.all(np.linalg.norm(fn - fs, axis=0) / math.sqrt(4 * math.pi) < 1e-6 * mean)
        assert min(info_n["certified_minimum"]) >= -1e-9 * mean.max()
        assert "scipy.optimize.nnls" in info_s["solver"]
        assert "shbake.core.windows.nnls" in info_n["solver"]
    lrad = project_latlong(img, 3)
    cur = radiance_to_irradiance(lrad)
    assert ADVICE_FIT["solver"] == "numpy"
    ours = window_costs(lrad, ["R", "G", "B"], cur)["optimal"]["delta"]
    fit, _ = optimal_nonnegative(cur, **dict(ADVICE_FIT, solver="scipy"))
    lum = np.array([0.2126, 0.7152, 0.0722])
    theirs = np.linalg.norm((fit - cur) @ lum) / math.sqrt(4 * math.pi) / ((cur[0] @ lum) * Y00)
    assert ours == pytest.approx(theirs, rel=1e-6)


def test_the_ringing_advice_does_not_import_scipy():
    import subprocess
    import sys

    from tests.conftest import asset

    code = (
        "import sys\n"
        "from shbake.pipeline import project_file\n"
        "from shbake.render import remedies_for, ringing_report\n"
        f"res = project_file({asset('sky_latlong.exr')!r}, 3)\n"
        "cs = res.coeffs\n"
        "report = ringing_report(cs.irradiance, cs.channels)\n"
        "text = remedies_for(cs, report, res.advice['lights'])\n"
        "assert '--window optimal' in text and '--lights auto' in text, text\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_lattice_prechecks_skip_only_searches_not_needed(monkeypatch):
    """The lattice pre-checks reject only what the refined search would reject: with and
    without them, the same auto window and the same closest non-negative fit (and record)
    to the last bit."""
    import shbake.core.windows as W

    rng = np.random.default_rng(4)
    cases = [project_latlong(sun_sky(), n) for n in (3, 5, 9)]
    cases += [project_latlong(sun_sky(ratio=30.0, ground=0.02), 5)]
    for _ in range(4):
        c = rng.normal(size=(16, 3)) * 0.4
        c[0] = 2.0
        cases.append(c)
    for kind in ("hann", "lanczos", "gauss"):
        for c in cases:
            fast = auto_window(c, kind)
            monkeypatch.setattr(W, "_LATTICE_PRECHECK", False)
            slow = auto_window(c, kind)
            monkeypatch.setattr(W, "_LATTICE_PRECHECK", True)
            np.testing.assert_array_equal(fast[0], slow[0])
            assert fast[1] == slow[1]
    for c in cases[:4]:
        e = radiance_to_irradiance(c)
        for kw in ({}, {"tolerance": 1e-4, "margin": 1e-4, "grid": 1024, "lowest": 64}):
            fast, info = optimal_nonnegative(e, **kw)
            monkeypatch.setattr(W, "_LATTICE_PRECHECK", False)
            slow, info_slow = optimal_nonnegative(e, **kw)
            monkeypatch.setattr(W, "_LATTICE_PRECHECK", True)
            np.testing.assert_array_equal(fast, slow)
            assert info["certified_minimum"] == info_slow["certified_minimum"]
            assert info["iterations"] == info_slow["iterations"]


def test_cross3_is_numpy_cross():
    from shbake.core.windows import cross3

    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    np.testing.assert_array_equal(cross3(a, b), np.cross(a, b))
    np.testing.assert_array_equal(cross3(a, b[0]), np.cross(a, b[0]))
