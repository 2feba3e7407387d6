"""Disk lights: exact cap irradiance and SH, records, extraction on the sphere, the chooser."""

import math
from functools import lru_cache

import numpy as np
import pytest

from shbake.core import layouts as L
from shbake.core import lights as LG
from shbake.core.basis import sh_eval
from shbake.core.lobe import cosine_lobe_factors, expand_bands, radiance_to_irradiance
from shbake.core.projection import project_cube, project_latlong
from shbake.core.reference import (
    brute_force_irradiance,
    brute_force_irradiance_cube,
    brute_force_irradiance_latlong,
    brute_force_irradiance_latlong_rings,
    normal_grid,
    relative_rms_error,
)
from shbake.core.rotation import axis_angle_to_matrix, rotate_coeffs

NRM, NW = normal_grid(64, 32)
W, H = 512, 256  # lat-long test maps: texel 0.7°, a 0.5° sun covers a few texels
S = 64  # cube test faces
REC709 = np.array([0.2126, 0.7152, 0.0722])
SKY_RGB = np.array([0.55, 0.75, 1.0])
SUN_RGB = np.array([1.0, 0.95, 0.85])
SUN_ALPHA = math.radians(0.5)


# --------------------------------------------------------------------------- helpers


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def ll(lat, lon):
    """World direction of a latitude / longitude (conventions' lat-long frame)."""
    return np.array([math.sin(lon) * math.cos(lat), math.sin(lat), math.cos(lon) * math.cos(lat)])


def angle(a, b):
    return math.acos(min(1.0, max(-1.0, float(np.dot(unit(a), unit(b))))))


def sky_value(d):
    """A smooth sky: a bright-ish upper hemisphere, a dim ground, a slight tilt."""
    y = d[..., 1]
    t = np.where(y > 0, 0.4 + 0.6 * y, 0.15 + 0.05 * y)
    return t[..., None] * SKY_RGB * (1 + 0.1 * d[..., 0, None])


def latlong_sky(w=W, h=H):
    return sky_value(L.latlong_directions(w, h))


def add_disk_latlong(img, centre, alpha, radiance, sub=16):
    """Add a uniform disk, each texel by its exact-area covered fraction (16×16 equal-area)."""
    h, w = img.shape[:2]
    c = unit(centre)
    d = L.latlong_directions(w, h)
    near = np.argwhere(d @ c > math.cos(alpha + 3 * math.pi / h))
    le, lo = L.latlong_lat_edges(h), L.latlong_lon_edges(w)
    f = (np.arange(sub) + 0.5) / sub
    for y, x in near:
        s0, s1 = math.sin(le[y + 1]), math.sin(le[y])
        sl = s0 + (s1 - s0) * f  # uniform in sin(lat) and lon: equal solid angles
        lon = lo[x + 1] + (lo[x] - lo[x + 1]) * f
        cl = np.sqrt(1 - sl**2)
        v = np.stack(
            [
                np.sin(lon)[None, :] * cl[:, None],
                np.broadcast_to(sl[:, None], (sub, sub)),
                np.cos(lon)[None, :] * cl[:, None],
            ],
            -1,
        )
        img[y, x] += np.mean(v @ c >= math.cos(alpha)) * np.asarray(radiance)
    return img


def cube_sky(s=S, layout="faces"):
    return sky_value(L.cube_face_directions(s, layout))


def add_disk_cube(faces, layout, centre, alpha, radiance, sub=16):
    s = faces.shape[1]
    c = unit(centre)
    d = L.cube_face_directions(s, layout)
    mats = L.cube_face_matrices(layout)
    near = np.argwhere(d @ c > math.cos(alpha + 2 * math.pi / s))
    f = (np.arange(sub) + 0.5) / sub
    for fi, r, cc in near:
        u, v = 2 * (cc + f) / s - 1, 2 * (r + f) / s - 1
        p = np.stack(
            [
                np.broadcast_to(u[None, :], (sub, sub)),
                np.broadcast_to(v[:, None], (sub, sub)),
                np.ones((sub, sub)),
            ],
            -1,
        )
        wt = np.linalg.norm(p, axis=-1) ** -3  # solid angle per unit face area
        dirs = p @ mats[fi].T
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        faces[fi, r, cc] += np.sum(wt * (dirs @ c >= math.cos(alpha))) / wt.sum() * radiance
    return faces


@lru_cache(maxsize=4)
def gauss(nodes):
    return np.polynomial.legendre.leggauss(nodes)


def quad_cap_irradiance(g, alpha, nodes=200):
    """∫_cap max(0, n·ω) dω by quadrature in the cap's own frame, for cos β = g.

    Rings of polar angle θ about the cap centre: ``n·ω = a + b cos φ`` with
    ``a = g cos θ``, ``b = sin β sin θ``; the ring integral of the clamp is
    elementary.  θ by Gauss–Legendre on the pieces between the tangency
    angles, with θ = θ0 + Δ(1 - cos πu)/2 so the √ behaviour at the ends is
    smooth in u.
    """
    sb = math.sqrt(max(0.0, 1 - g * g))
    ts = math.atan2(abs(g), sb)
    br = sorted({0.0, alpha} | {x for x in (ts, math.pi - ts) if 0 < x < alpha})
    x, w = gauss(nodes)
    u = 0.5 * (x + 1)
    tot = 0.0
    for t0, t1 in zip(br[:-1], br[1:], strict=True):
        th = t0 + (t1 - t0) * 0.5 * (1 - np.cos(np.pi * u))
        dth = (t1 - t0) * 0.25 * np.pi * np.sin(np.pi * u)
        a, b = g * np.cos(th), sb * np.sin(th)
        val = np.where(a >= b, 2 * np.pi * a, 0.0)
        mid = np.abs(a) < b
        r = np.sqrt(np.maximum((b[mid] - np.abs(a[mid])) * (b[mid] + np.abs(a[mid])), 0.0))
        val[mid] = 2 * (a[mid] * np.arctan2(r, -a[mid]) + r)
        tot += float(np.sum(w * val * np.sin(th) * dth))
    return tot


def irradiance_sh(coeffs, n, normals=NRM):
    return sh_eval(normals, n) @ radiance_to_irradiance(coeffs[: n * n])


def integral(planes, layout="latlong"):
    """∫ map dω per channel with the layouts' exact solid angles."""
    if layout == "latlong":
        h, w = planes[0].shape
        sa = L.latlong_row_solid_angles(w, h)[:, None]
    else:
        sa = L.cube_texel_solid_angles(planes[0].shape[1])[None]
    return np.array([float(np.sum(np.asarray(p, dtype=np.float64) * sa)) for p in planes])


def channel_planes(img):
    return [img[..., c] for c in range(img.shape[-1])]


# --------------------------------------------------------------------------- caps


@pytest.mark.parametrize("deg", [0.05, 0.5, 5.0, 20.0, 60.0, 90.0, 120.0])
def test_cap_irradiance_matches_quadrature(deg):
    alpha = math.radians(deg)
    scale = math.pi * math.sin(min(alpha, math.pi / 2)) ** 2
    span = min(alpha, math.pi / 2 - 1e-9)
    # grazing: around and on both tangencies, and the middle of the straddling band
    offs = [-1.5, -1.0001, -1.0, -0.9999, -0.7, -0.3, -1e-6, 0.0, 0.3, 0.7, 0.9999, 1.0, 1.0001]
    d = unit([0.2, -0.5, 0.8])
    e1 = unit(np.cross(d, [1.0, 0, 0]))
    worst = 0.0
    for off in offs:
        beta = min(max(math.pi / 2 + off * span, 0.0), math.pi)
        n = math.cos(beta) * d + math.sin(beta) * e1
        got = float(LG.cap_irradiance(n, d, alpha))
        ref = quad_cap_irradiance(math.cos(beta), alpha)
        assert abs(ref - quad_cap_irradiance(math.cos(beta), alpha, 300)) <= 1e-13 * scale
        worst = max(worst, abs(got - ref) / scale)
    assert worst <= 1e-9  # observed ≤ 6e-14


def test_cap_irradiance_regimes():
    rng = np.random.default_rng(7)
    d = unit([0.3, 0.9, -0.2])
    for deg in (0.05, 0.5, 5.0, 20.0, 60.0):
        a = math.radians(deg)
        n = rng.normal(size=(4000, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        e = LG.cap_irradiance(n, d, a)
        g = n @ d
        above, below = g >= math.sin(a), g <= -math.sin(a)
        top = math.pi * math.sin(a) ** 2
        np.testing.assert_allclose(e[above], top * g[above], rtol=1e-15, atol=1e-15 * top)
        assert np.all(e[below] == 0.0)
        assert np.all(e >= 0) and np.all(e <= math.pi * math.sin(a) ** 2 * (1 + 1e-15))
        # E(n) - E(-n) = ∫_cap n·ω = π sin²α cos β, in every regime
        diff = e - LG.cap_irradiance(-n, d, a)
        np.testing.assert_allclose(diff, top * g, rtol=0, atol=1e-12 * top)
    # shapes, the whole sphere, a point, bad input
    assert LG.cap_irradiance(np.zeros((2, 5, 3)) + d, d, 0.1).shape == (2, 5)
    np.testing.assert_allclose(LG.cap_irradiance(n[:10], d, math.pi), math.pi, rtol=1e-15)
    assert np.all(LG.cap_irradiance(n[:10], d, 0.0) == 0.0)
    with pytest.raises(ValueError, match="angular radius"):
        LG.cap_irradiance(n, d, -0.1)
    with pytest.raises(ValueError, match="zero vector"):
        LG.cap_irradiance(n, [0, 0, 0], 0.1)


def test_cap_zonal_exact_l00_and_small_caps():
    for deg in (0.05, 0.5, 20.0, 60.0, 90.0, 150.0):
        a = math.radians(deg)
        lam = LG.cap_zonal(a, 12)
        omega = 4 * math.pi * math.sin(a / 2) ** 2
        assert abs(lam[0] / omega - 1) <= 4e-16
        np.testing.assert_allclose(
            LG.cap_sh([0.6, 0.0, 0.8], a, 4)[0], omega * 0.5 / math.sqrt(math.pi), rtol=1e-15
        )
    # tiny cap, by Taylor at t = 1 (P_l'(1) = l(l+1)/2, P_l''(1) = (l-1)l(l+1)(l+2)/8):
    # ∫_{1-h}^1 P_l = h - l(l+1) h²/4 + (l-1)l(l+1)(l+2) h³/48 + O(h⁴), h = 1 - cos α
    a = math.radians(0.05)
    h = 2 * math.sin(a / 2) ** 2
    lam = LG.cap_zonal(a, 16)
    l = np.arange(16)  # noqa: E741
    series = h - l * (l + 1) * h * h / 4 + (l - 1) * l * (l + 1) * (l + 2) * h**3 / 48
    np.testing.assert_allclose(lam, 2 * math.pi * series, rtol=1e-14)
    # large cap: the P_{l-1} - P_{l+1} identity is well conditioned there
    a = math.radians(60)
    p = LG._legendre_p(np.array(math.cos(a)), 17)
    ident = [2 * math.pi * (1 - math.cos(a))] + [
        2 * math.pi * (p[l - 1] - p[l + 1]) / (2 * l + 1) for l in range(1, 16)
    ]
    np.testing.assert_allclose(LG.cap_zonal(a, 16), ident, rtol=0, atol=1e-14)


def test_cap_sh_against_quadrature():
    d = unit([-0.4, 0.3, 0.85])
    e1 = unit(np.cross(d, [0, 1.0, 0]))
    e2 = np.cross(d, e1)
    for deg in (0.5, 20.0, 60.0):
        a = math.radians(deg)
        x, w = np.polynomial.legendre.leggauss(40)
        th = 0.5 * a * (x + 1)
        phi = 2 * math.pi * np.arange(64) / 64  # trapezoid: exact for trig degree < 64
        om = (
            np.cos(th)[:, None, None] * d
            + (np.sin(th)[:, None] * np.cos(phi)[None, :])[..., None] * e1
            + (np.sin(th)[:, None] * np.sin(phi)[None, :])[..., None] * e2
        )
        wt = (0.5 * a * w * np.sin(th))[:, None] * (2 * math.pi / 64)
        ref = np.einsum("ij,ijk->k", wt, sh_eval(om, 8))
        got = LG.cap_sh(d, a, 8)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13 * abs(ref[0]))


def test_cap_sh_irradiance_converges_to_closed_form():
    d = unit([0.3, 0.8, -0.52])
    g = NRM @ d
    for deg, at16, at800 in ((0.5, 5e-3, 1e-5), (5.0, 3e-3, 1e-6), (20.0, 4e-4, 1e-7)):
        a = math.radians(deg)
        exact = LG.cap_irradiance(NRM, d, a)
        scale = math.pi * math.sin(a) ** 2
        rms = []
        for n in (1, 3, 5, 7, 9, 11, 13, 15):  # odd orders: the even top bands have A_l = 0
            e = sh_eval(NRM, n) @ (expand_bands(cosine_lobe_factors(n)) * LG.cap_sh(d, a, n))
            rms.append(math.sqrt(np.sum(NW * (e - exact) ** 2) / np.sum(NW)) / scale)
        assert all(b < a_ for a_, b in zip(rms, rms[1:], strict=False))
        assert rms[-1] < at16
        # the zonal series to high order (Funk–Hecke, addition theorem) converges pointwise
        worst = []
        for big in (50, 200, 800):
            lam = LG.cap_zonal(a, big)
            band = cosine_lobe_factors(big) * lam * (2 * np.arange(big) + 1) / (4 * math.pi)
            e = band @ LG._legendre_p(g, big)
            worst.append(np.max(np.abs(e - exact)) / scale)
        assert worst[0] > worst[1] > worst[2] and worst[2] < at800


# --------------------------------------------------------------------------- records


def test_disk_light_record_roundtrip():
    li = LG.DiskLight([0, 2.0, 0], 0.01, [1e5, 9e4, 8e4])
    assert li.direction == (0.0, 1.0, 0.0)
    rec = li.record()
    assert list(rec) == [
        "type",
        "direction",
        "angular_radius",
        "radiance",
        "irradiance",
        "solid_angle",
    ]
    assert all(type(x) is float for x in rec["direction"] + rec["radiance"] + rec["irradiance"])
    assert rec["solid_angle"] == pytest.approx(2 * math.pi * (1 - math.cos(0.01)), rel=1e-12)
    assert rec["irradiance"][0] == pytest.approx(math.pi * math.sin(0.01) ** 2 * 1e5, rel=1e-15)
    assert LG.DiskLight.from_record(rec, channels=3) == li
    # the derived fields are optional
    assert LG.DiskLight.from_record({k: rec[k] for k in list(rec)[:4]}) == li
    # power = Ω radiance; irradiance facing the light = lights_irradiance there
    assert li.power[1] == pytest.approx(li.solid_angle * 9e4, rel=1e-15)
    e = LG.lights_irradiance([li], np.array([li.direction]))
    np.testing.assert_allclose(e[0], li.irradiance, rtol=1e-15)


def _good():
    return LG.DiskLight([0.6, 0.8, 0], 0.02, [3.0, 2.0, 1.0]).record()


@pytest.mark.parametrize(
    "change, match",
    [
        ({"type": "sphere"}, "type must be 'disk'"),
        ({"direction": [1, 1, 0]}, "unit vector"),
        ({"direction": [1, 0]}, "3 components"),
        ({"direction": [1, "a", 0]}, "direction"),
        ({"direction": [float("nan"), 0, 1]}, "finite"),
        ({"angular_radius": 0.0}, "angular_radius"),
        ({"angular_radius": 4.0}, "angular_radius"),
        ({"angular_radius": "0.1"}, "must be a number"),
        ({"radiance": []}, "radiance"),
        ({"radiance": [1, 2, float("inf")]}, "finite"),
        ({"irradiance": [1.0, 2.0, 3.0]}, "π sin²α"),
        ({"irradiance": [1.0, 2.0]}, "channels"),
        ({"solid_angle": 1.0}, "2π"),
        ({"colour": "red"}, "unknown light field"),
    ],
)
def test_from_record_refuses(change, match):
    rec = _good()
    rec.update(change)
    with pytest.raises(ValueError, match=match):
        LG.DiskLight.from_record(rec)


def test_from_record_refuses_missing_and_channels():
    rec = _good()
    del rec["radiance"]
    with pytest.raises(ValueError, match="missing 'radiance'"):
        LG.DiskLight.from_record(rec)
    with pytest.raises(ValueError, match="expected 1"):
        LG.DiskLight.from_record(_good(), channels=1)
    with pytest.raises(ValueError, match="JSON object"):
        LG.DiskLight.from_record([1, 2])


def test_rotate_lights_matches_rotated_coefficients():
    lights = [
        LG.DiskLight(unit([0.3, 0.7, -0.2]), math.radians(5), [2.0, 1.0, 0.5]),
        LG.DiskLight(unit([-0.5, 0.1, 0.9]), math.radians(12), [0.3, 0.4, 0.5]),
    ]
    n = 6
    r = axis_angle_to_matrix(unit([1, 2, 3]), 0.7)
    for m, mirror in ((r, False), (r @ np.diag([1.0, -1.0, 1.0]), True)):
        turned = LG.rotate_lights(lights, m)
        for a, b in zip(lights, turned, strict=True):
            np.testing.assert_allclose(b.direction, m @ np.asarray(a.direction), atol=1e-15)
            assert b.angular_radius == a.angular_radius and b.radiance == a.radiance
        np.testing.assert_allclose(
            LG.lights_sh(turned, n),
            rotate_coeffs(LG.lights_sh(lights, n), m, allow_mirror=mirror),
            atol=1e-13,
        )
        # irradiance turns with the environment: E'(R n) = E(n)
        np.testing.assert_allclose(
            LG.lights_irradiance(turned, NRM @ m.T), LG.lights_irradiance(lights, NRM), atol=1e-13
        )
    with pytest.raises(ValueError, match="not orthogonal"):
        LG.rotate_lights(lights, np.diag([1.0, 2.0, 1.0]))


def test_lights_irradiance_and_sh_shapes():
    assert LG.lights_irradiance([], NRM).shape == (len(NRM), 1)
    assert LG.lights_irradiance([], NRM, channels=3).shape == (len(NRM), 3)
    assert LG.lights_sh([], 3, channels=3).shape == (9, 3)
    li = LG.DiskLight([0, 1, 0], 0.1, [1.0, 2.0])
    assert LG.lights_irradiance([li, li], NRM).shape == (len(NRM), 2)
    with pytest.raises(ValueError, match="channel"):
        LG.lights_irradiance([li, LG.DiskLight([0, 1, 0], 0.1, [1.0])], NRM)
    assert LG.stored_numbers(3, 3, 2) == 27 + 14


# --------------------------------------------------------------------------- lat-long scenes


def _window_mask():
    d = L.latlong_directions(W, H)
    lat, lon = np.arcsin(d[..., 1]), np.arctan2(d[..., 0], d[..., 2])
    return (np.abs(lat - 0.2) < math.radians(10)) & (np.abs(lon + 2.0) < math.radians(6))


# name: (suns [(direction, radiance)], window?, max order-3 error with lights)
SCENES = {
    "equator": ([(ll(0.0, 0.3), 1e5)], False, 1e-3),
    "lat45": ([(ll(math.pi / 4, 1.0), 1e4)], False, 4e-3),
    "pole": ([(np.array([0.0, 1.0, 0.0]), 1e5)], False, 1e-3),
    "seam": ([(ll(0.2, math.pi), 1e6)], False, 1e-3),
    "two_suns": ([(ll(0.5, 0.3), 1e5), (ll(0.3, -2.0), 3e4)], False, 1e-3),
    "sun_window": ([(ll(0.6, 0.4), 1e5)], True, 1e-2),
}
_CACHE = {}


def scene(name):
    if name not in _CACHE:
        suns, window, _ = SCENES[name]
        img = latlong_sky()
        for c, r in suns:
            add_disk_latlong(img, c, SUN_ALPHA, r * SUN_RGB)
        if window:
            img[_window_mask()] += 40 * np.array([1.0, 0.9, 0.8])
        truth = brute_force_irradiance_latlong_rings(img, 64, 32)
        coeffs = project_latlong(img, 8)
        _CACHE[name] = (img, truth, coeffs, LG.choose_lights(img, coeffs, 3))
    return _CACHE[name]


@pytest.mark.parametrize("name", list(SCENES))
def test_latlong_scene(name):
    suns, window, bound = SCENES[name]
    img, truth, coeffs, ch = scene(name)
    ext = ch.extraction
    assert len(ch.lights) == len(suns) + (1 if window else 0)
    # each sun found, to a fraction of a texel (π/H); largest power first
    texel = math.pi / H
    for (c, _), li in zip(sorted(suns, key=lambda s: -s[1]), ch.lights, strict=False):
        assert angle(li.direction, c) < 0.2 * texel  # observed ≤ 0.04 texel
        assert 0.4 * SUN_ALPHA < li.angular_radius < 2.5 * SUN_ALPHA
    powers = [f["luminance_power"] for f in ch.facts]
    assert powers == sorted(powers, reverse=True)
    assert all(0 < f["power_share"] < 1 and 0 < f["irradiance_share"] < 1 for f in ch.facts)
    # power conserved: ∫ residual + Σ light power = ∫ map
    res = ext.residual_planes(img)
    total = integral(channel_planes(img))
    kept = integral(res) + np.sum([li.power for li in ch.lights], axis=0)
    assert np.max(np.abs(kept - total) / total) <= 1e-12
    # residual coefficients are the projection of the residual map
    rc = project_latlong(res, 8)
    np.testing.assert_allclose(ch.residual_coeffs, rc, rtol=0, atol=1e-12 * np.abs(rc).max())
    # the model: residual SH at order 3 + exact lights, against brute force of the map
    e_lights = irradiance_sh(rc, 3) + LG.lights_irradiance(ch.lights, NRM)
    plain = relative_rms_error(irradiance_sh(coeffs, 3), truth, NW)
    with_lights = relative_rms_error(e_lights, truth, NW)
    assert plain > 0.04
    assert with_lights < bound and with_lights < plain / 10
    assert with_lights <= 1.25 * ch.predicted_error  # the prediction is an upper bound
    assert ch.predicted_error < ch.predicted_error_without_lights
    assert e_lights.min() >= 0.0


def test_orders_one_to_five_improve():
    img, truth, coeffs, ch = scene("equator")
    for n in range(1, 6):
        plain = relative_rms_error(irradiance_sh(coeffs, n), truth, NW)
        model = irradiance_sh(ch.residual_coeffs, n) + LG.lights_irradiance(ch.lights, NRM)
        assert relative_rms_error(model, truth, NW) < plain / 10


def test_clipped_sun_with_halo_is_one_light():
    """A camera-clipped, flat-topped sun inside a bright aureole is one light."""
    img = latlong_sky()
    sd = ll(0.3, 1.2)
    d = L.latlong_directions(W, H)
    ang = np.arccos(np.clip(d @ sd, -1, 1))
    img += (2e3 * np.exp(-ang / math.radians(1.5)))[..., None] * SUN_RGB
    add_disk_latlong(img, sd, SUN_ALPHA, 1e5 * SUN_RGB)
    img = np.minimum(img, 300.0)
    assert np.sum(img[..., 1] >= 300.0) > 20  # a plateau of clipped texels
    coeffs = project_latlong(img, 8)
    ch = LG.choose_lights(img, coeffs, 3)
    assert len(ch.lights) == 1
    assert angle(ch.lights[0].direction, sd) < 0.1 * math.pi / H
    truth = brute_force_irradiance_latlong_rings(img, 64, 32)
    model = irradiance_sh(ch.residual_coeffs, 3) + LG.lights_irradiance(ch.lights, NRM)
    err = relative_rms_error(model, truth, NW)
    assert err < 1e-2 and err < relative_rms_error(irradiance_sh(coeffs, 3), truth, NW) / 10
    # fixed threshold, one light: the same component
    ext = LG.extract_lights(img, 100.0, max_lights=8)
    assert len(ext.lights) == 1


def test_no_compact_source_keeps_no_light():
    d = L.latlong_directions(W, H)
    constant = np.full((H, W, 3), 0.7)
    gradient = latlong_sky()
    lobe = ((1 + d @ unit([0.2, 0.7, 0.3])) ** 4)[..., None] * np.array([1.0, 0.9, 0.8])
    for img in (constant, gradient, lobe):
        coeffs = project_latlong(img, 8)
        ch = LG.choose_lights(img, coeffs, 3)
        assert ch.lights == () and ch.threshold is None
        assert ch.predicted_error == ch.predicted_error_without_lights
        np.testing.assert_array_equal(ch.residual_coeffs, coeffs)
    # the constant and the gradient have no texel above 4× the mean: nothing to evaluate
    assert len(LG.choose_lights(constant, project_latlong(constant, 4), 3).candidates) == 1
    # the lobe peaks at 5× its mean; a light there would indeed make order 3 worse
    coeffs = project_latlong(lobe, 8)
    mean = coeffs[0] @ REC709 / math.sqrt(4 * math.pi)
    forced = LG.choose_lights(lobe, coeffs, 3, count=1, threshold=4 * mean)
    assert len(forced.lights) == 1
    truth = brute_force_irradiance_latlong_rings(lobe, 64, 32)
    plain = relative_rms_error(irradiance_sh(coeffs, 3), truth, NW)
    model = irradiance_sh(forced.residual_coeffs, 3) + LG.lights_irradiance(forced.lights, NRM)
    assert relative_rms_error(model, truth, NW) > plain


def test_residual_texels_keep_chroma_and_sign():
    img, _, _, _ = scene("sun_window")
    img = img.copy()
    img[100:104, 10:14] = [-0.5, 200.0, 3.0]  # a bright texel with a negative channel
    t = 30.0
    ext = LG.extract_lights(img, t)
    y = img.reshape(-1, 3)[ext.indices] @ REC709
    assert np.all(y > t)
    np.testing.assert_allclose(ext.residual @ REC709, t, rtol=1e-14)
    # residual = L·T/Y: same chroma, never a sign the map did not have, |residual| ≤ |L|
    orig = img.reshape(-1, 3)[ext.indices]
    np.testing.assert_allclose(ext.residual, orig * (t / y)[:, None], rtol=1e-15)
    np.testing.assert_allclose(ext.residual + ext.excess, orig, rtol=1e-15, atol=1e-12)
    res = np.stack(ext.residual_planes(img), -1)
    assert np.all((res >= 0) | (img < 0))
    # the other texels are untouched
    mask = np.ones(H * W, bool)
    mask[ext.indices] = False
    np.testing.assert_array_equal(res.reshape(-1, 3)[mask], img.reshape(-1, 3)[mask])


def test_extraction_inputs_agree():
    """float32 planes (screened in float32), float64 arrays and a reused pass agree."""
    img, _, _, _ = scene("two_suns")
    img32 = img.astype(np.float32)
    t = 40.0
    a = LG.extract_lights(channel_planes(img32), t)
    b = LG.extract_lights(img32.astype(np.float64), t)
    c = LG.extract_lights(img32, t)  # interleaved float32
    low = LG.find_bright_texels(img32, 5.0)
    e = LG.extract_lights(None, t, bright=low)
    for other in (b, c, e):
        np.testing.assert_array_equal(a.indices, other.indices)
        np.testing.assert_allclose(a.excess, other.excess, rtol=1e-15)
        assert len(a.lights) == len(other.lights) == 2
        for x, y in zip(a.lights, other.lights, strict=True):
            np.testing.assert_allclose(x.direction, y.direction, atol=1e-15)
            np.testing.assert_allclose(x.radiance, y.radiance, rtol=1e-14)
    assert a.facts[0]["power_share"] == pytest.approx(b.facts[0]["power_share"], rel=1e-6)
    # max_lights keeps the largest; the other sun stays in the residual
    one = LG.extract_lights(img32.astype(np.float64), t, max_lights=1)
    assert len(one.lights) == 1 and one.lights[0] == b.lights[0]
    assert len(one.indices) == np.sum(b.owner == 0)
    # a single channel map works with weight 1
    mono = LG.extract_lights(img[..., 1], t)
    assert len(mono.lights) == 2 and mono.channels == 1


def test_components_wrap_the_seam_and_the_poles():
    def lights_of(cells):
        img = np.full((H, W), 1.0)
        for y, x in cells:
            img[y, x] = 1e4
        return LG.extract_lights(img, 100.0).lights

    assert len(lights_of([(100, 0), (100, W - 1)])) == 1  # across the seam
    assert len(lights_of([(101, 0), (100, W - 1)])) == 1  # diagonally across the seam
    assert len(lights_of([(0, 5), (0, 5 + W // 2)])) == 1  # across the north pole
    assert len(lights_of([(H - 1, 7), (H - 1, 8 + W // 2)])) == 1  # south pole, diagonal
    assert len(lights_of([(0, 5), (0, 5 + W // 4)])) == 2
    assert len(lights_of([(100, 5), (102, 5)])) == 2
    # a one-texel light: the disk of that texel's solid angle, same power
    (li,) = lights_of([(60, 60)])
    sa = L.latlong_row_solid_angles(W, H)[60]
    assert li.solid_angle == pytest.approx(sa, rel=1e-12)
    assert li.radiance[0] == pytest.approx(1e4 - 100.0, rel=1e-12)
    np.testing.assert_allclose(li.direction, L.latlong_directions(W, H)[60, 60], atol=1e-15)


def test_light_model_error_is_exact():
    img, _, _, ch = scene("sun_window")
    ext = ch.extraction
    err = LG.light_model_error(ext, NRM)
    # = E_disks - (E_map - E_residual), both by brute force over every texel
    full = brute_force_irradiance_latlong(img, NRM)
    rest = brute_force_irradiance_latlong(np.stack(ext.residual_planes(img), -1), NRM)
    disks = LG.lights_irradiance(ext.lights, NRM)
    np.testing.assert_allclose(err, disks - (full - rest), rtol=0, atol=1e-9 * full.max())
    # the disks have their texels' first moment: in luminance the error vanishes at every
    # normal that sees all of the sun and of its disk
    sun = ext.lights[0]
    sel = ext.owner == 0
    spread = max(angle(w, sun.direction) for w in ext.directions[sel])
    lim = math.sin(max(spread, sun.angular_radius) + math.pi / H)
    sees = NRM @ np.asarray(sun.direction) > lim
    e0 = LG.light_model_error(ext, NRM[sees], lights=[0]) @ REC709
    assert np.max(np.abs(e0)) <= 1e-12 * sun.irradiance[1]


# --------------------------------------------------------------------------- cube maps


def test_cube_neighbours_are_adjacent():
    s = 6
    for layout in ("faces", "cube-strip"):
        grid = LG._Grid(layout, (6, s, s))
        idx = np.arange(6 * s * s)
        nb = grid.neighbours(idx)
        dirs = grid.directions(idx)
        far = np.arccos(np.clip(np.einsum("ki,kji->kj", dirs, dirs[nb]), -1, 1))
        assert far.max() < 2.2 * (math.pi / 2) / s and far.min() > 0
        assert np.all(nb != idx[:, None])
        # inside a face, the usual grid
        f, r, c = 2, 3, 4
        k = f * s * s + r * s + c
        want = [f * s * s + (r + dy) * s + c + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
        assert sorted(nb[k]) == sorted(w for w in want if w != k)


@pytest.mark.parametrize("layout", ["faces", "cube-strip"])
def test_cube_sun_across_a_face_edge_is_one_light(layout):
    faces = cube_sky(S, layout)
    sd = unit([1.0, 0.3, 1.0])  # on the edge between +X and +Z
    add_disk_cube(faces, layout, sd, SUN_ALPHA, 1e5 * SUN_RGB)
    hit = {int(f) for f in np.argwhere(faces[..., 1] > 100)[:, 0]}
    assert len(hit) == 2  # the sun really lies on two faces
    image = faces if layout == "faces" else L.assemble_cube(faces, layout)
    coeffs = project_cube(image, 8, layout)
    ch = LG.choose_lights(faces, coeffs, 3, layout=layout)
    assert len(ch.lights) == 1
    texel = (math.pi / 2) / S
    assert angle(ch.lights[0].direction, sd) < 0.2 * texel
    ext = ch.extraction
    res = ext.residual_planes(faces)
    total = integral(channel_planes(faces), "cube")
    kept = integral(res, "cube") + np.asarray(ch.lights[0].power)
    assert np.max(np.abs(kept - total) / total) <= 1e-12
    res_img = np.stack(res, -1)
    rc = project_cube(res_img if layout == "faces" else L.assemble_cube(res_img, layout), 8, layout)
    np.testing.assert_allclose(ch.residual_coeffs, rc, rtol=0, atol=1e-12 * np.abs(rc).max())
    truth = brute_force_irradiance_cube(faces, layout, NRM)
    model = irradiance_sh(rc, 3) + LG.lights_irradiance(ch.lights, NRM)
    plain = relative_rms_error(irradiance_sh(coeffs, 3), truth, NW)
    err = relative_rms_error(model, truth, NW)
    assert plain > 0.05 and err < 1e-3 and err <= 1.25 * ch.predicted_error
    assert model.min() >= 0


def test_cube_sun_on_a_corner_is_one_light():
    faces = cube_sky(S)
    sd = unit([1.0, 1.0, 1.0])
    add_disk_cube(faces, "faces", sd, SUN_ALPHA, 1e5 * SUN_RGB)
    assert len({int(f) for f in np.argwhere(faces[..., 1] > 100)[:, 0]}) == 3
    ext = LG.extract_lights(faces, 50.0, layout="faces")
    assert len(ext.lights) == 1
    assert angle(ext.lights[0].direction, sd) < 0.2 * (math.pi / 2) / S
    # the light model error is exact against the texels for cube maps too
    err = LG.light_model_error(ext, NRM)
    sel = brute_force_irradiance(
        ext.excess,
        L.cube_face_directions(S, "faces").reshape(-1, 3)[ext.indices],
        L.cube_texel_solid_angles(S).reshape(-1)[ext.indices % (S * S)],
        NRM,
    )
    np.testing.assert_allclose(err, LG.lights_irradiance(ext.lights, NRM) - sel, atol=1e-9)


def test_cube_band_across_four_faces_is_one_component():
    faces = np.ones((6, S, S, 1))
    d = L.cube_face_directions(S, "faces")
    faces[np.abs(d[..., 1]) < 0.02, 0] = 1e3  # the equator: +X, +Z, -X, -Z
    ext = LG.extract_lights(faces, 10.0, layout="faces")
    assert len(ext.lights) == 1 and ext.facts[0]["texel_count"] == np.sum(faces > 10)


# --------------------------------------------------------------------------- the chooser


def test_choose_modes():
    img, _, coeffs, auto = scene("two_suns")
    mean = coeffs[0] @ REC709 / math.sqrt(4 * math.pi)
    # the scan does at least as well as a fixed 10× the mean
    fixed10 = LG.choose_lights(img, coeffs, 3, threshold=10 * mean)
    assert auto.predicted_error * LG.stored_numbers(3, 3, len(auto.lights)) <= (
        fixed10.predicted_error * LG.stored_numbers(3, 3, len(fixed10.lights))
    )
    assert {c["factor"] for c in auto.candidates if c["factor"]} == set(
        LG.DEFAULT_THRESHOLD_FACTORS
    )
    # a given number of lights and threshold
    one = LG.choose_lights(img, coeffs, 3, count=1, threshold=50.0)
    assert len(one.lights) == 1 and one.threshold == 50.0
    assert one.lights[0] == LG.extract_lights(img, 50.0, max_lights=1).lights[0]
    assert one.predicted_error > auto.predicted_error  # the second sun is missing
    # a given count, threshold scanned; zero lights
    assert len(LG.choose_lights(img, coeffs, 3, count=2).lights) == 2
    none = LG.choose_lights(img, coeffs, 3, count=0)
    assert none.lights == () and none.predicted_error == none.predicted_error_without_lights
    # every kept light pays for its 7 numbers
    best = min(c["score"] for c in auto.candidates)
    assert auto.predicted_error * LG.stored_numbers(3, 3, 2) == pytest.approx(best)
    with pytest.raises(ValueError, match="order"):
        LG.choose_lights(img, coeffs[:4], 3)
