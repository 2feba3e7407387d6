"""The fast paths of light extraction against slow, independent references.

Every fast route in :mod:`shbake.core.lights` is pinned here to a slow truth
computed another way: components by runs against components texel by texel,
the separable excess SH against the projection of the texels as a map, the
tiled clamped-cosine sums against the direct brute force, and the whole
``--lights auto`` scan against a candidate-by-candidate reference built from
public pieces (extraction, projection, moments of the residual map, the model
error by brute force).
"""

import math

import numpy as np
import pytest
from test_lights import NRM, NW, REC709, SUN_ALPHA, SUN_RGB, add_disk_latlong, ll, scene

from shbake.conventions import order_of
from shbake.core import layouts as L
from shbake.core import lights as LG
from shbake.core.projection import project_cube, project_latlong
from shbake.core.reference import brute_force_irradiance
from shbake.core.truncation import predict_irradiance_error

# --------------------------------------------------------------------------- components


def test_components_by_runs_equal_components_by_texels():
    """8-connected components on the sphere: the run algorithm joins exactly what the
    texel neighbours join (seam, poles, diagonals), on tiny and odd-sized maps too."""
    rng = np.random.default_rng(7)
    tried = 0
    for h, w in [(1, 1), (1, 2), (2, 1), (1, 5), (2, 3), (3, 3), (4, 7), (5, 8), (8, 16),
                 (16, 33), (32, 64), (7, 5)]:  # fmt: skip
        grid = LG._Grid("latlong", (h, w))
        for p in (0.1, 0.3, 0.6, 1.0):
            for _ in range(20):
                idx = np.flatnonzero(rng.random(h * w) < p).astype(np.int64)
                if len(idx):
                    got = LG._label_runs_latlong(grid, idx)
                    np.testing.assert_array_equal(got, LG._label_texels(grid, idx))
                    tried += 1
    assert tried > 800
    # the bright texels of a real scene (a sun and a window)
    img, _, _, ch = scene("sun_window")
    b = LG.find_bright_texels(img, 2.0)
    grid = LG._Grid("latlong", b.shape)
    np.testing.assert_array_equal(
        LG._label_components(grid, b.indices), LG._label_texels(grid, b.indices)
    )


# --------------------------------------------------------------------------- excess SH


def _sparse_map(shape, idx, values):
    img = np.zeros(int(np.prod(shape)) * values.shape[1]).reshape(-1, values.shape[1])
    img[idx] = values
    return img.reshape(tuple(shape) + (values.shape[1],))


@pytest.mark.parametrize("pairs", [LG._PAIRS, 1000])  # 1000: many blocks of segments
def test_basis_sums_are_the_projection_of_the_texels(pairs, monkeypatch):
    """Σ_t v_t ∫_texel Y_k (separable, per row) = the lat-long projection of the map that
    holds v_t at those texels and 0 elsewhere (projection.py's own route); per group too."""
    monkeypatch.setattr(LG, "_PAIRS", pairs)
    rng = np.random.default_rng(3)
    h, w, n = 64, 128, 9
    grid = LG._Grid("latlong", (h, w))
    idx = np.sort(rng.choice(h * w, 900, replace=False))
    vals = rng.normal(size=(len(idx), 3))
    truth = project_latlong(_sparse_map((h, w), idx, vals), n)
    got = grid.basis_sums(idx, vals, n)
    np.testing.assert_allclose(got, truth, rtol=0, atol=1e-14 * np.abs(truth).max())
    # unsorted texels give the same sums
    perm = rng.permutation(len(idx))
    np.testing.assert_allclose(
        grid.basis_sums(idx[perm], vals[perm], n), truth, rtol=0, atol=1e-14 * np.abs(truth).max()
    )
    # grouped: one column per group, each the projection of its own texels
    groups = rng.integers(0, 4, len(idx))
    order = np.argsort(groups, kind="stable")
    cols = grid.basis_sums(idx[order], vals[order, 0], n, groups[order], 5)
    for g in range(5):
        sel = groups == g
        want = project_latlong(_sparse_map((h, w), idx[sel], vals[sel, :1]), n)[:, 0]
        np.testing.assert_allclose(cols[:, g], want, rtol=0, atol=1e-14 * np.abs(truth).max())
    # cube faces: the centre × exact solid angle sum of project_cube, grouped alike
    s = 8
    cgrid = LG._Grid("faces", (6, s, s))
    cidx = np.sort(rng.choice(6 * s * s, 50, replace=False))
    cv = rng.normal(size=len(cidx))
    ctruth = project_cube(_sparse_map((6, s, s), cidx, cv[:, None]), n, "faces")[:, 0]
    np.testing.assert_allclose(cgrid.basis_sums(cidx, cv, n)[:, 0], ctruth, atol=1e-14)
    cg = rng.integers(0, 2, len(cidx))
    two = cgrid.basis_sums(cidx, cv, n, cg, 2)
    np.testing.assert_allclose(two.sum(axis=1), ctruth, atol=1e-14)


# --------------------------------------------------------------------------- clamped sums


def _blob(h, w, centre, radius):
    d = L.latlong_directions(w, h).reshape(-1, 3)
    return np.flatnonzero(d @ centre > math.cos(radius))


@pytest.mark.parametrize(
    "centre, radius",
    [
        (ll(0.0, 0.3), math.radians(20)),  # a broad source on the equator
        (ll(1.45, 2.0), math.radians(15)),  # round the north pole
        (ll(-0.3, math.pi), math.radians(12)),  # across the seam
        (ll(0.5, -1.0), math.radians(3)),  # a few hundred texels: the direct sum
    ],
)
@pytest.mark.parametrize("pairs", [LG._PAIRS, 5000])  # 5000: a few tiles per block
def test_tiled_clamped_sums_equal_the_brute_force(centre, radius, pairs, monkeypatch):
    monkeypatch.setattr(LG, "_PAIRS", pairs)
    rng = np.random.default_rng(11)
    h, w = 512, 1024
    grid = LG._Grid("latlong", (h, w))
    idx = _blob(h, w, centre, radius)
    v = rng.random(len(idx)) * 1e3
    normals = np.concatenate([NRM, [[0, 1, 0], [0, -1, 0]], rng.normal(size=(300, 3))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    truth = brute_force_irradiance(
        v[:, None], grid.directions(idx), grid.solid_angles(idx), normals
    )[:, 0]
    got = grid.clamped_sums(idx, v, normals)
    np.testing.assert_allclose(got, truth, rtol=0, atol=1e-13 * np.abs(truth).max())
    assert (len(idx) >= LG._TILED_MIN_TEXELS) == (radius > math.radians(5))


def test_tiled_clamped_sums_on_cube_faces():
    rng = np.random.default_rng(5)
    s = 64
    grid = LG._Grid("cube-strip", (6, s, s))
    d = grid.directions(np.arange(6 * s * s))
    idx = np.flatnonzero(d @ LG._unit([1.0, 1.0, 0.9]) > math.cos(math.radians(25)))
    assert len(idx) >= LG._TILED_MIN_TEXELS
    v = rng.random(len(idx))
    truth = brute_force_irradiance(v[:, None], d[idx], grid.solid_angles(idx), NRM)[:, 0]
    got = grid.clamped_sums(idx, v, NRM)
    np.testing.assert_allclose(got, truth, rtol=0, atol=1e-13 * truth.max())


# --------------------------------------------------------------------------- the scan


def _reference_candidate(img, coeffs, order, factor, k):
    """One candidate of --lights auto from public pieces, slowly: the extraction at the
    threshold, the projection of its excess as a map, the residual map's own luminance
    moments and the model error by brute force over the removed texels."""
    y_map = img @ REC709
    sa = L.latlong_row_solid_angles(img.shape[1], img.shape[0])[:, None]
    cy = coeffs @ REC709
    t = factor * cy[0] / math.sqrt(4 * math.pi)
    ext = LG.extract_lights(img, t, max_lights=k)
    if len(ext.lights) != k:
        return None
    excess = _sparse_map(img.shape[:2], ext.indices, ext.excess)
    cres = cy - project_latlong(excess, order_of(coeffs)) @ REC709
    y_res = y_map.copy().reshape(-1)
    y_res[ext.indices] = ext.residual @ REC709
    y_res = y_res.reshape(y_map.shape)
    energy = float(np.sum(y_res**2 * sa))
    absp = float(np.sum(np.abs(y_res) * sa))
    trunc = predict_irradiance_error(cres, energy=energy, abs_power=absp)[order]
    trunc *= cres[0] / cy[0]
    delta = LG.light_model_error(ext, NRM) @ REC709
    mean_e = math.pi * cy[0] / math.sqrt(4 * math.pi)
    light = math.sqrt(float(np.sum(NW * delta**2) / np.sum(NW))) / mean_e
    return {"truncation": trunc, "light_error": light, "predicted_error": trunc + light}


@pytest.mark.parametrize("name", ["sun_window", "two_suns"])
def test_the_scan_equals_a_candidate_by_candidate_reference(name):
    img, _, coeffs, _ = scene(name)
    for order in (2, 3, 5):
        got = LG.choose_lights(img, coeffs, order)
        rows = [c for c in got.candidates if c["lights"] > 0]
        assert rows
        for row in rows:
            ref = _reference_candidate(img, coeffs, order, row["factor"], row["lights"])
            # the model error to rounding; the bound to ~1e-10 (its tail subtracts Σ S_l from
            # ∫Y², here summed over the residual map itself: measured 9e-11)
            for key, rel in (
                ("light_error", 1e-12),
                ("truncation", 1e-9),
                ("predicted_error", 1e-9),
            ):
                assert row[key] == pytest.approx(ref[key], rel=rel, abs=1e-15), (row, key)
        # the choice: the lowest score, then no light whose removal does not raise it
        best = min(c["score"] for c in got.candidates)
        if got.lights:
            assert got.predicted_error * LG.stored_numbers(order, 3, len(got.lights)) <= best * (
                1 + 1e-12
            )


def test_every_order_at_once_equals_one_order_at_a_time():
    for name in ("sun_window", "equator"):
        img, _, coeffs, _ = scene(name)
        both = LG.choose_lights_orders(img, coeffs, range(1, 9))
        for n, got in both.items():
            one = LG.choose_lights(img, coeffs, n)
            assert got.lights == one.lights and got.threshold == one.threshold
            assert got.predicted_error == one.predicted_error
            assert got.candidates == one.candidates
            np.testing.assert_array_equal(got.residual_coeffs, one.residual_coeffs)
        two = LG.choose_lights_orders(img, coeffs, [3, 5], count=1, threshold=50.0)
        assert two[3].lights == LG.choose_lights(img, coeffs, 3, count=1, threshold=50.0).lights


def test_a_broad_source_takes_the_tiled_path_and_stays_exact():
    """A sun with a wide, bright halo (thousands of texels above the lowest threshold): the
    scan's light errors are the brute-force model errors of its extractions."""
    img, _, _, _ = scene("equator")
    img = img.copy()
    d = L.latlong_directions(img.shape[1], img.shape[0])
    halo = np.exp(-np.arccos(np.clip(d @ ll(0.2, 1.0), -1, 1)) / math.radians(6))
    img += 60.0 * halo[..., None] * SUN_RGB
    add_disk_latlong(img, ll(0.2, 1.0), SUN_ALPHA, 3e4 * SUN_RGB)
    coeffs = project_latlong(img, 8)
    got = LG.choose_lights(img, coeffs, 3)
    big = max(len(c.members) for c in LG._components(LG.find_bright_texels(img, 4.0), 0.0))
    assert big >= LG._TILED_MIN_TEXELS
    for row in [c for c in got.candidates if c["lights"] > 0][:6]:
        ref = _reference_candidate(img, coeffs, 3, row["factor"], row["lights"])
        assert row["light_error"] == pytest.approx(ref["light_error"], rel=1e-12, abs=1e-15)
        assert row["truncation"] == pytest.approx(ref["truncation"], rel=1e-9, abs=1e-15)
