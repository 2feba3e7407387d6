"""Projection against independent truths: analytic integrals and brute-force sums."""

import math

import numpy as np
import pytest
from conftest import random_dirs

from shbake.conventions import flat_index
from shbake.core import layouts as L
from shbake.core.basis import sh_eval
from shbake.core.projection import (
    LatLongProjector,
    latlong_row_weights,
    project_cube,
    project_latlong,
)

SQRT_4PI = math.sqrt(4 * math.pi)


def smooth_coeffs(order=6):
    """A sky-like band-limited function: L00 = 1, higher bands decaying."""
    rng = np.random.default_rng(7)
    c = np.zeros((order * order, 3))
    c[0] = 1.0
    for l in range(1, order):
        s = slice(l * l, (l + 1) * (l + 1))
        c[s] = rng.normal(size=(2 * l + 1, 3)) * 0.3 / l**2
    return c


@pytest.mark.parametrize("w,h", [(64, 32), (2, 1), (1, 2), (1, 1), (5, 3), (1024, 512)])
def test_constant_map_gives_only_l00(w, h):
    c = project_latlong(np.ones((h, w, 1)), 5)
    assert abs(c[0, 0] - SQRT_4PI) < 1e-12
    assert np.max(np.abs(c[1:])) < 1e-12


@pytest.mark.parametrize("layout", ["cube-strip", "cross-h", "cross-v"])
def test_constant_cube_gives_only_l00(layout):
    s = 16
    h, w = L.layout_shape(layout, s)
    img = np.ones((h, w, 2))
    if layout != "cube-strip":
        img = L.assemble_cube(np.ones((6, s, s, 2)), layout)
    c = project_cube(img, 4, layout)
    assert np.max(np.abs(c[0] - SQRT_4PI)) < 1e-12
    assert np.max(np.abs(c[1:])) < 1e-12


def test_z_map_gives_only_l10():
    # L = z: ∫ z Y10 dω = 0.5 sqrt(3/π) · 4π/3.  The map is z sampled at texel centres, so
    # it is z only up to O(h²): odd bands l = 3, 5 pick up ~1e-10 relative, nothing else
    # is above rounding.
    d = L.latlong_directions(512, 256)
    c = project_latlong(d[..., 2:3], 6)[:, 0]
    k = flat_index(1, 0)
    assert c[k] == pytest.approx(0.5 * math.sqrt(3 / math.pi) * 4 * math.pi / 3, rel=1e-4)
    others = np.delete(c, k)
    assert np.max(np.abs(others)) < 1e-9 * c[k]
    even = np.concatenate([c[0:1], c[4:9], c[16:25]])
    assert np.max(np.abs(even)) < 1e-15


def test_exact_texel_integrals_match_brute_force():
    # a map constant per texel: the projection must equal Σ value · ∫_texel Y dω, computed
    # here independently by a fine midpoint rule on a subdivided grid
    rng = np.random.default_rng(3)
    w, h, order, sub = 8, 4, 5, 48
    img = rng.uniform(-1, 2, size=(h, w, 1))
    fine = np.repeat(np.repeat(img, sub, 0), sub, 1)
    dirs = L.latlong_directions(w * sub, h * sub)
    dw = L.latlong_solid_angles(w * sub, h * sub)
    truth = (sh_eval(dirs, order) * (dw * fine[..., 0])[..., None]).reshape(-1, 25).sum(0)
    got = project_latlong(img, order)[:, 0]
    # the midpoint rule on the fine grid is itself O((1/sub)²) from the exact integral
    assert np.max(np.abs(got - truth)) < 2e-4 * np.abs(truth).max()


def test_row_weights_are_exact_integrals():
    # ∫ over the whole sphere of Y_l0 in the aux frame: only l = 0 is non-zero
    rw = latlong_row_weights(7, 6)
    col = rw[:, :, 0].sum(0) * 2 * math.pi
    assert col[0] == pytest.approx(SQRT_4PI)
    assert np.max(np.abs(col[1:])) < 1e-13
    # one row by an independent high-order quadrature of K_l0 P_l(sin lat) cos lat
    e = L.latlong_lat_edges(7)
    t, wq = np.polynomial.legendre.leggauss(60)
    lat = 0.5 * (e[2] + e[3]) + 0.5 * (e[2] - e[3]) * t
    p = np.polynomial.legendre.legval(np.sin(lat), [0, 0, 0, 1])  # P_3
    k30 = math.sqrt(7 / (4 * math.pi))
    truth = 0.5 * (e[2] - e[3]) * np.sum(wq * k30 * p * np.cos(lat))
    assert rw[2, 3, 0] == pytest.approx(truth, rel=1e-13)


def _latlong_error(h, c):
    d = L.latlong_directions(2 * h, h)
    img = sh_eval(d, 6) @ c
    return np.max(np.abs(project_latlong(img, 6) - c)) / c[0].max()


def _cube_error(s, layout, c):
    d = L.cube_face_directions(s, layout)
    img = L.assemble_cube(sh_eval(d, 6) @ c, layout)
    return np.max(np.abs(project_cube(img, 6, layout) - c)) / c[0].max()


def test_band_limited_function_latlong_h2_and_1e5():
    c = smooth_coeffs()
    e1, e2 = _latlong_error(256, c), _latlong_error(512, c)
    assert 3.6 < e1 / e2 < 4.4  # O(h²)
    assert e2 < 1e-5


@pytest.mark.parametrize("layout", ["cube-strip", "cross-h", "cross-v"])
def test_band_limited_function_cube_h2_and_1e5(layout):
    c = smooth_coeffs()
    e1, e2 = _cube_error(128, layout, c), _cube_error(256, layout, c)
    assert 3.6 < e1 / e2 < 4.4
    assert e2 < 1e-5


def test_faces_layout_equals_cross():
    c = smooth_coeffs()
    s = 32
    d = L.cube_face_directions(s, "faces")
    faces = sh_eval(d, 6) @ c
    cross = L.assemble_cube(faces, "cross-h")
    assert np.allclose(
        project_cube(faces, 6, "faces"), project_cube(cross, 6, "cross-h"), rtol=0, atol=1e-13
    )


def test_layouts_agree_on_a_smooth_map():
    c = smooth_coeffs()
    ll = project_latlong(sh_eval(L.latlong_directions(1024, 512), 6) @ c, 6)
    st = project_cube(
        L.assemble_cube(sh_eval(L.cube_face_directions(256, "cube-strip"), 6) @ c, "cube-strip"),
        6,
        "cube-strip",
    )
    assert np.max(np.abs(ll - st)) < 1e-5


def test_block_by_block_equals_whole_and_any_dtype():
    rng = np.random.default_rng(5)
    img = rng.uniform(0, 10, size=(64, 128, 3)).astype(np.float32)
    whole = project_latlong(img, 6)
    p = LatLongProjector(128, 64, 6)
    p.reset(3)
    for r0 in (40, 0, 17):  # any order of blocks
        r1 = {40: 64, 0: 17, 17: 40}[r0]
        p.add_rows(r0, img[r0:r1])
    assert np.max(np.abs(p.result() - whole)) <= 1e-13 * np.abs(whole).max()
    planes = [np.ascontiguousarray(img[..., i]) for i in range(3)]
    assert np.array_equal(project_latlong(planes, 6), whole)
    half = project_latlong(img.astype(np.float16), 3)
    ref = project_latlong(img.astype(np.float16).astype(np.float64), 3)
    assert np.max(np.abs(half - ref)) < 1e-13 * np.abs(ref).max()


def test_missing_rows_are_an_error():
    p = LatLongProjector(8, 4, 3)
    p.add_rows(0, np.ones((2, 8, 1)))
    with pytest.raises(ValueError, match="never added"):
        p.result()


def test_float64_accumulation_with_a_bright_texel():
    # a 10^5 sun in one texel of a dim float32 map: float64 sums keep the dim part
    h, w = 256, 512
    img = np.full((h, w, 1), 0.01, dtype=np.float32)
    img[40, 100] = 1e5
    c = project_latlong(img, 3)[:, 0]
    dw = L.latlong_row_solid_angles(w, h)[40]
    d = L.latlong_directions(w, h)[40, 100]
    approx_sun = (
        (1e5 - float(np.float32(0.01))) * dw * sh_eval(d, 3)
    )  # point-sampled, differs at O(texel²)
    base = float(np.float32(0.01)) * SQRT_4PI
    assert c[0] == pytest.approx(base + approx_sun[0], rel=1e-12)
    assert np.allclose(c[1:], approx_sun[1:], rtol=2e-3)


def test_rotation_of_the_aux_frame_is_consistent(rng):
    # a map given by a single lobe around a random direction is recovered at any order
    s = random_dirs(rng, 1)[0]
    d = L.latlong_directions(512, 256)
    img = (sh_eval(d, 4) @ sh_eval(s, 4))[..., None]
    c = project_latlong(img, 4)[:, 0]
    assert np.allclose(c, sh_eval(s, 4), atol=2e-4 * np.abs(c).max())


# --------------------------------------------------------------------------- cube kernels


def _dense_cube(faces, order, layout):
    """Σ F · ΔΩ · Y(centre) over every texel, evaluated directly: the definition."""
    s = faces.shape[1]
    y = sh_eval(L.cube_face_directions(s, layout), order)  # (6, s, s, n²)
    w = L.cube_texel_solid_angles(s)
    return np.einsum("frck,frcC,rc->kC", y, faces.astype(np.float64), w)


def _uncached(monkeypatch):
    import shbake.core.projection as P

    monkeypatch.setattr(P, "_CUBE_KERNEL_CACHE_BYTES", 0)
    P._cube_tables.cache_clear()


@pytest.mark.parametrize("cached", [True, False])
@pytest.mark.parametrize("s", [1, 2, 3, 8, 17])
def test_cube_equals_dense_sum(s, cached, monkeypatch):
    if not cached:
        _uncached(monkeypatch)
    rng = np.random.default_rng(s)
    faces = rng.uniform(-1, 2, size=(6, s, s, 2)).astype(np.float32)
    for layout in ("cube-strip", "faces"):
        for order in range(1, 10):
            truth = _dense_cube(faces, order, layout)
            img = faces if layout == "faces" else L.assemble_cube(faces, layout)
            got = project_cube(img, order, layout)
            assert np.max(np.abs(got - truth)) <= 1e-14 * np.abs(truth).max(), (layout, order)


@pytest.mark.parametrize("s", [16, 17])
def test_cube_rows_in_any_blocks_equal_whole_faces(s, monkeypatch):
    from shbake.core.projection import CubeProjector

    rng = np.random.default_rng(9)
    faces = rng.uniform(0, 3, size=(6, s, s, 3)).astype(np.float32)
    whole = project_cube(faces, 7, "faces")
    for cached in (True, False):
        if not cached:
            _uncached(monkeypatch)
        p = CubeProjector(s, 7, "faces")
        p.reset(3)
        cuts = [0, 5, s // 2 + 1, s - 2, s]  # blocks across the middle row, in any order
        for f in (3, 0, 5, 1, 4, 2):
            for a, b in reversed(list(zip(cuts[:-1], cuts[1:], strict=True))):
                p.add_face_rows(f, a, faces[f, a:b])
        assert np.max(np.abs(p.result() - whole)) <= 1e-14 * np.abs(whole).max()


def test_cube_solid_angle_rows_match_layouts():
    from shbake.core.projection import _cube_solid_angles

    for s in (1, 5, 64):
        full = L.cube_texel_solid_angles(s)
        for r0, r1, c0 in ((0, s, 0), (s // 3, s // 2 + 1, s // 2)):
            got = _cube_solid_angles(s, r0, r1, c0)
            np.testing.assert_allclose(got, full[r0:r1, c0:], rtol=0, atol=1e-15)


def test_cube_memory_is_o_s_n_at_4096():
    # no full-face table: the projector holds per-row sums and one block of weights
    import tracemalloc

    from shbake.core.projection import CubeProjector, _cube_tables

    s = 4096
    rows = [np.ones((64, s), np.float32) * c for c in (1.0, 0.5, 0.25)]
    tracemalloc.start()
    try:
        p = CubeProjector(s, 6)
        p.add_face_rows(2, s // 2 - 32, rows)  # rows on both sides of the middle
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert _cube_tables(s, 6).kernel is None
    # per-row sums (s · 6 · C · (2n-1) float64 = 6.5 MiB) plus a few MiB of block
    assert peak < 24 << 20, peak / 2**20


@pytest.mark.parametrize("cached", [True, False])
def test_cube_rows_of_all_faces_equal_whole_faces(cached, monkeypatch):
    from shbake.core.projection import CubeProjector

    if not cached:
        _uncached(monkeypatch)
    s = 13
    rng = np.random.default_rng(11)
    faces = rng.uniform(0, 3, size=(6, s, s, 2)).astype(np.float32)
    whole = project_cube(faces, 6, "faces")
    p = CubeProjector(s, 6, "faces")
    for a, b in ((9, 13), (0, 4), (4, 9)):  # across the middle row, in any order
        p.add_rows(a, faces[:, a:b])
    assert np.max(np.abs(p.result() - whole)) <= 1e-14 * np.abs(whole).max()


# ------------------------------------------------------------------ lat-long layouts, any order


def _texel_integrals(w, h, texels, order, nodes=12):
    """``∫_texel Y_k dω`` of texels ``[(row, col)]`` by a ``nodes²`` Gauss–Legendre rule in
    (lat, lon) with the ``cos lat`` Jacobian: independent of the projection's closed-form
    column integrals and row quadrature, exact to rounding for these texel sizes."""
    t, wq = np.polynomial.legendre.leggauss(nodes)
    lat_e, lon_e = L.latlong_lat_edges(h), L.latlong_lon_edges(w)
    out = []
    for r, c in texels:
        la0, la1, lo0, lo1 = lat_e[r + 1], lat_e[r], lon_e[c + 1], lon_e[c]
        lat = 0.5 * (la0 + la1) + 0.5 * (la1 - la0) * t
        lon = 0.5 * (lo0 + lo1) + 0.5 * (lo1 - lo0) * t
        la, lo = np.meshgrid(lat, lon, indexing="ij")
        d = np.stack([np.sin(lo) * np.cos(la), np.sin(la), np.cos(lo) * np.cos(la)], axis=-1)
        wgt = np.outer(wq, wq) * np.cos(la) * 0.25 * (la1 - la0) * (lo1 - lo0)
        out.append(np.einsum("ijk,ij->k", sh_eval(d, order), wgt))
    return np.array(out)


def _sparse_map(rng, w, h, count=12):
    """A constant background plus ``count`` random texels, and its exact projection."""
    img = np.full((h, w, 2), 0.75)
    rows, cols = rng.integers(0, h, count), rng.integers(0, w, count)
    vals = rng.uniform(-2, 40, size=(count, 2))
    img[rows, cols] += vals

    def truth(order):
        t = _texel_integrals(w, h, list(zip(rows, cols, strict=True)), order).T @ vals
        t[0] += 0.75 * SQRT_4PI
        return t

    return img, truth


@pytest.mark.parametrize(
    "w,h,chunk_values",
    [(64, 32, None), (37, 19, 64), (40, 20, 48), (2050, 1025, None)],
)
def test_latlong_every_order_equals_texel_integrals(w, h, chunk_values, monkeypatch):
    # both layouts (the first release's for orders <= 8 on maps up to 1024 wide, the
    # chunked, padded one otherwise), chunks of every size, padded columns, against
    # exact texel integrals: orders 1-16
    import shbake.core.projection as P

    if chunk_values is not None:
        monkeypatch.setattr(P, "_CHUNK_VALUES", chunk_values)
        P._latlong_tables.cache_clear()
    img, truth = _sparse_map(np.random.default_rng(w), w, h)
    for order in (1, 2, 3, 5, 8, 9, 12, 16):
        t = P._latlong_tables(w, h, order)
        assert t.stable == (order <= 8 and w <= 1024)
        if chunk_values is not None and not t.stable:
            assert len(t.spans) > 1 and t.spans[-1][1] == w
        want = truth(order)
        got = P.project_latlong(img, order)
        assert np.max(np.abs(got - want)) <= 1e-13 * np.abs(want).max(), (w, order)
    P._latlong_tables.cache_clear()


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_latlong_blocks_on_any_threads_equal_one_thread(threads, monkeypatch):
    # the blocks of one call run on helper threads; every block is the same product on
    # whichever thread, so the coefficients are equal bit for bit
    import shbake.core.projection as P

    rng = np.random.default_rng(4)
    planes = [rng.uniform(0, 5, size=(96, 2048)).astype(np.float32) for _ in range(3)]
    monkeypatch.setattr(P, "THREADS", 1)
    want = {n: P.project_latlong(planes, n) for n in (3, 9, 16)}
    monkeypatch.setattr(P, "THREADS", threads)
    names = set()
    matmul = np.matmul

    def spy(*a, **k):  # slow blocks: the helpers start before the caller has taken them all
        import threading
        import time

        names.add(threading.current_thread().name)
        time.sleep(0.002)
        return matmul(*a, **k)

    monkeypatch.setattr(np, "matmul", spy)
    for n, w in want.items():
        assert np.array_equal(P.project_latlong(planes, n), w), n
    if threads > 1:  # (a loaded machine may leave them no block; then none ran)
        assert names <= {"MainThread", "shbake-project"}


def test_clear_caches_forgets_every_table():
    import shbake.core.projection as P

    img = np.ones((8, 16, 1))
    P.project_latlong(img, 9)
    P.project_cube(np.ones((6 * 4, 4, 1)), 3)
    P.clear_caches()
    tables = [getattr(P, name) for name in dir(P) if hasattr(getattr(P, name), "cache_info")]
    assert tables and all(t.cache_info().currsize == 0 for t in tables)


def test_prepare_latlong_builds_the_tables_the_projection_uses():
    import shbake.core.projection as P

    P.clear_caches()
    P.prepare_latlong(64, 32, 12)
    assert P._latlong_tables.cache_info().currsize == 1
    assert P._aux_to_world.cache_info().currsize == 1
    img = np.random.default_rng(2).random((32, 64, 3))
    hits = P._latlong_tables.cache_info().hits
    got = P.project_latlong(img, 12)
    assert P._latlong_tables.cache_info().hits == hits + 1
    P.clear_caches()
    assert np.array_equal(got, P.project_latlong(img, 12))
