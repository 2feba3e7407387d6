"""shbake.render and ``shbake render-irradiance`` / ``project --irradiance-map``.

Truths: a constant environment has E = π c; a delta light's irradiance is
the zonal clamped-cosine series ``Σ A_l (2l+1)/(4π) P_l(n·s) Φ`` (numpy's
Legendre series) and within its known truncation of ``Φ max(0, n·s)``;
the written EXR is the float32 / float16 cast of the in-memory rendering.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import OpenEXR
import pytest
from conftest import asset
from numpy.polynomial import legendre as npl

from shbake.conventions import REC709_LUMINANCE
from shbake.core.basis import sh_eval
from shbake.core.layouts import latlong_directions, latlong_row_solid_angles
from shbake.core.lobe import apply_band_factors, cosine_lobe_factors, radiance_to_irradiance
from shbake.core.reference import brute_force_irradiance_latlong, normal_grid
from shbake.core.windows import window_factors
from shbake.errors import NumericalError, UsageError
from shbake.io.coeffs import CoeffSet
from shbake.io.images import read_image, write_image
from shbake.pipeline import project_file
from shbake.render import (
    QUANTITIES,
    quantity_coeffs,
    render_map,
    resolve_window,
    ringing_report,
    ringing_warning,
    write_map,
)


def run(*args, stdin=None):
    return subprocess.run(
        [sys.executable, "-m", "shbake", *args], capture_output=True, text=True, input=stdin
    )


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def coeffset(radiance, channels=("R", "G", "B"), **extra) -> CoeffSet:
    n = math.isqrt(radiance.shape[0])
    return CoeffSet(
        order=n,
        radiance=radiance,
        irradiance=radiance_to_irradiance(radiance),
        channels=list(channels),
        source={"chromaticities": [0.64, 0.33, 0.3, 0.6, 0.15, 0.06, 0.3127, 0.329]},
        extra=dict(extra),
    )


def exr_header(path):
    return OpenEXR.File(path, header_only=True).parts[0].header


def test_constant_environment_is_pi_c(tmp_path):
    c = np.array([0.5, 1.0, 2.0])
    src = tmp_path / "const.exr"
    write_image(str(src), np.broadcast_to(c, (32, 64, 3)).copy(), envmap="latlong")
    res = project_file(str(src), 4)
    for quantity, factor in (("irradiance", math.pi), ("lambertian", 1.0), ("radiance", 1.0)):
        out = tmp_path / f"{quantity}.exr"
        pix, env = write_map(str(out), res.coeffs, quantity=quantity, width=32, height=16)
        assert env == "latlong" and pix.shape == (16, 32, 3)
        np.testing.assert_allclose(pix, np.broadcast_to(factor * c, pix.shape), rtol=1e-12)
        back = read_image(str(out)).pixels()
        np.testing.assert_allclose(back, factor * c * np.ones((16, 32, 1)), rtol=1e-6)
    cube, env = render_map(res.coeffs, cube=8)
    assert env == "cube" and cube.shape == (48, 8, 3)
    np.testing.assert_allclose(cube, np.broadcast_to(math.pi * c, cube.shape), rtol=1e-12)


@pytest.mark.parametrize("order", [3, 6])
def test_delta_light_matches_clamped_cosine_series(order):
    s = unit([0.3, 0.7, -0.4])
    phi = 2.0
    cs = coeffset(phi * sh_eval(s, order)[:, None] * np.ones(3))
    pix, _ = render_map(cs, width=64, height=32)
    n = latlong_directions(64, 32)
    t = n @ s
    bands = cosine_lobe_factors(order) * (2 * np.arange(order) + 1) / (4 * math.pi)
    series = phi * npl.legval(t, bands)
    np.testing.assert_allclose(pix[..., 1], series, rtol=0, atol=1e-12)
    # and within the series' own truncation of the exact phi·max(0, n·s)
    tt = np.linspace(-1, 1, 20001)
    bound = phi * np.max(np.abs(npl.legval(tt, bands) - np.maximum(tt, 0)))
    assert np.max(np.abs(pix[..., 1] - phi * np.maximum(t, 0))) <= bound + 1e-12


def test_small_light_map_matches_brute_force_within_truncation():
    # one bright texel (a light of ~2e-4 sr) in a black 128x64 map
    w, h = 128, 64
    img = np.zeros((h, w, 1))
    img[20, 40, 0] = 1000.0
    order = 5
    from shbake.core.projection import project_latlong

    cs = coeffset(project_latlong(img, order), channels=("Y",))
    normals, _ = normal_grid(32, 16)
    truth = brute_force_irradiance_latlong(img, normals)[:, 0]
    got = render_map(cs, width=32, height=16)[0].reshape(-1)
    phi = 1000.0 * latlong_row_solid_angles(w, h)[20]
    tt = np.linspace(-1, 1, 20001)
    bands = cosine_lobe_factors(order) * (2 * np.arange(order) + 1) / (4 * math.pi)
    bound = phi * np.max(np.abs(npl.legval(tt, bands) - np.maximum(tt, 0)))
    err = np.max(np.abs(got - truth))
    assert 0.3 * bound < err < 1.05 * bound


def test_written_exr_is_the_cast_and_has_attributes(tmp_path):
    cs = read_coeffs_from_project()
    for half, dtype in ((False, np.float32), (True, np.float16)):
        out = tmp_path / f"m{int(half)}.exr"
        pix, _ = write_map(str(out), cs, width=40, height=20, half=half)
        img = read_image(str(out))
        assert img.pixel_type == ("half" if half else "float")
        back = np.stack(img.planes, axis=-1)
        assert back.dtype == dtype
        assert np.array_equal(back, pix.astype(dtype))
        hd = exr_header(str(out))
        assert "LATLONG" in str(hd["envmap"]).upper()
        np.testing.assert_allclose(hd["chromaticities"], cs.source["chromaticities"], atol=1e-7)
        assert hd["shbake:quantity"] == "irradiance"
        assert hd["shbake:order"] == str(cs.order)
        assert hd["shbake:source_sha256"] == cs.source["sha256"]
    out = tmp_path / "cube.exr"
    pix, env = write_map(str(out), cs, cube=6, quantity="lambertian")
    hd = exr_header(str(out))
    assert env == "cube" and "CUBE" in str(hd["envmap"]).upper()
    assert hd["shbake:quantity"] == "lambertian"
    assert read_image(str(out)).envmap == "cube"
    assert pix.shape == (36, 6, 3)


def read_coeffs_from_project(order=3, **kw):
    return project_file(asset("sky_latlong.exr"), order, **kw).coeffs


def test_half_overflow_is_refused_without_a_file(tmp_path):
    rad = np.zeros((9, 3))
    rad[0] = 1e6  # E = π · 1e6 · Y00 ≈ 8.9e5 > 65504
    cs = coeffset(rad)
    out = tmp_path / "big.exr"
    with pytest.raises(NumericalError, match="half"):
        write_map(str(out), cs, width=8, height=4, half=True)
    assert not out.exists() and os.listdir(tmp_path) == []


def test_auto_window_on_sun_map_removes_ringing_keeps_mean():
    raw = read_coeffs_from_project(4)
    win = read_coeffs_from_project(4, window="auto")
    rep_raw = ringing_report(raw.irradiance, raw.channels)
    rep_win = ringing_report(win.irradiance, win.channels)
    assert rep_raw["min"] < 0 and rep_win["min"] >= 0
    assert win.extra["window"]["auto"] and win.extra["window"]["kind"] == "hann"
    assert len(win.extra["window"]["factors"]) == 4 and win.extra["window"]["factors"][0] == 1
    np.testing.assert_array_equal(win.radiance, raw.radiance)  # radiance stays raw
    w, h = 128, 64
    a, _ = render_map(raw, width=w, height=h)
    b, _ = render_map(win, width=w, height=h)
    sa = latlong_row_solid_angles(w, h)[:, None]
    lum = np.array(REC709_LUMINANCE)
    assert (b @ lum).min() >= -1e-9
    ma, mb = np.sum((a @ lum) * sa), np.sum((b @ lum) * sa)
    assert abs(mb / ma - 1) < 0.01
    # rendering the raw file with --window auto gives the windowed file's map
    c, _ = render_map(raw, width=w, height=h, window="auto")
    np.testing.assert_allclose(c, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
    # the warning names the direction, in our frame
    text = ringing_warning(rep_raw, "x.json")
    d = np.array(rep_raw["direction"])
    assert f"{math.degrees(math.asin(d[1])):.1f}°" in text and "(x, y, z)" in text
    assert ringing_warning(rep_win) is None


def test_windows_and_quantities():
    cs = read_coeffs_from_project(5)
    rec = resolve_window("hann", 6.0, cs.radiance)
    assert rec["kind"] == "hann" and rec["parameter"] == 6.0 and not rec["auto"]
    h = window_factors("hann", 5, 6.0)
    np.testing.assert_allclose(rec["factors"], h)
    e = quantity_coeffs(cs, "irradiance", ("hann", 6.0))
    np.testing.assert_allclose(e, radiance_to_irradiance(cs.radiance, h), rtol=1e-15)
    r = quantity_coeffs(cs, "radiance", rec)
    np.testing.assert_allclose(r, apply_band_factors(cs.radiance, h), rtol=1e-15)
    np.testing.assert_allclose(quantity_coeffs(cs, "lambertian"), cs.irradiance / math.pi)
    with pytest.raises(UsageError, match="window-width"):
        resolve_window("gauss", None, cs.radiance)
    with pytest.raises(UsageError):
        quantity_coeffs(cs, "radiosity")
    assert set(QUANTITIES) == {"irradiance", "lambertian", "radiance"}


def test_cli_render_stdin_cube_and_window(tmp_path):
    cjson = tmp_path / "c.json"
    r = run("project", asset("sky_latlong.exr"), "-q", "-o", str(cjson), "--order", "4")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "irr.exr"
    r = run(
        "render-irradiance", "-", "-o", str(out), "--cube", "8", "--half", stdin=cjson.read_text()
    )
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    # project warned of this ringing (its file records it): render-irradiance notes it once
    assert len(lines) == 2 and lines[0].startswith("stdin: the irradiance rings as recorded")
    assert "8×48 cube irradiance (half)" in lines[1]
    img = read_image(str(out))
    assert (img.width, img.height, img.pixel_type, img.envmap) == (8, 48, "half", "cube")
    r = run("render-irradiance", str(cjson), "-o", str(out), "--width", "32", "--window", "auto")
    assert r.returncode == 0 and "warning" not in r.stderr and "auto hann" in r.stderr
    assert read_image(str(out)).width == 32 and read_image(str(out)).height == 16


def test_cli_errors_are_one_line_and_leave_no_file(tmp_path):
    cjson = tmp_path / "c.json"
    cjson.write_text(
        json.dumps(
            {
                "schema": "shbake.coeffs/1",
                "order": 1,
                "channels": ["Y"],
                "conventions": {"basis": "real-orthonormal-condon-shortley"},
                "radiance": [[1e6]],
                "irradiance": [[1e6 * math.pi]],
            }
        )
    )
    cases = [
        (("render-irradiance", str(tmp_path / "missing.json"), "-o", "x.exr"), 3),
        (("render-irradiance", str(cjson), "-o", str(tmp_path / "x.png")), 2),
        (
            (
                "render-irradiance",
                str(cjson),
                "-o",
                str(tmp_path / "x.exr"),
                "--cube",
                "4",
                "--width",
                "8",
            ),
            2,
        ),  # fmt: skip
        (("render-irradiance", str(cjson), "-o", str(tmp_path / "x.exr"), "--half"), 4),
        (("render-irradiance", str(cjson), "-o", str(tmp_path / "x.exr"), "--window", "hann"), 2),
        (("render-irradiance", str(cjson), "-o", str(tmp_path / "no" / "x.exr")), 5),
    ]
    for args, code in cases:
        r = run(*args)
        assert r.returncode == code, (args, r.stderr)
        assert r.stderr.count("\n") == 1 and r.stderr.startswith("shbake: error: ")
    assert sorted(os.listdir(tmp_path)) == ["c.json"]


def test_cli_project_irradiance_map_and_preview(tmp_path):
    c = tmp_path / "c.json"
    m = tmp_path / "irr.exr"
    p = tmp_path / "irr.png"
    r = run(
        "project", asset("sky_cube.exr"), "-o", str(c), "--irradiance-map", str(m),
        "--preview", str(p), "--preview-width", "64", "--window", "auto", "--verify",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "min irradiance" in r.stderr and "warning" not in r.stderr
    d = json.loads(c.read_text())
    assert d["window"]["auto"] is True and d["window"]["kind"] == "hann"
    assert d["verify"]["sha256_match"] is True and "seconds" not in d["verify"]
    assert "truncation floor" in r.stderr
    img = read_image(str(m))  # cube input: a 32² cube strip by default
    assert (img.width, img.height, img.envmap) == (32, 192, "cube")
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(p))
    spec = buf.spec()
    # two 64×32 panels side by side, plus the label band, caption and legend below them
    assert (spec.width, spec.nchannels) == (2 * 64 + 2, 3) and spec.height > 32
    assert str(spec.format) == "uint8"
    px = buf.get_pixels(oiio.UINT8)
    assert px.std() > 5  # a picture, not a constant


def test_a_pipe_warns_of_ringing_once(tmp_path):
    """project | rotate | render-irradiance: the warning once, from project; the file's
    ringing section records the minimum, turned with the coefficients; a quantity or a
    file that differs from what was recorded is warned of again."""
    r = run("project", asset("sky_latlong.exr"), "--order", "3", "-o", "-")
    assert r.returncode == 0 and r.stderr.count("shbake: warning:") == 1, r.stderr
    rec = json.loads(r.stdout)["ringing"]
    assert rec["rings"] and rec["quantity"] == "irradiance" and rec["minimum"] < 0
    r2 = run("rotate", "-", "--yaw", "40", "-o", "-", stdin=r.stdout)
    assert r2.returncode == 0, r2.stderr
    turned = json.loads(r2.stdout)["ringing"]
    yaw = math.radians(40.0)  # active rotation about +y: d -> R d (conventions.rotation)
    x, y, z = rec["direction"]
    want = [math.cos(yaw) * x + math.sin(yaw) * z, y, -math.sin(yaw) * x + math.cos(yaw) * z]
    np.testing.assert_allclose(turned["direction"], want, atol=1e-12)
    assert turned["minimum"] == rec["minimum"]
    out = tmp_path / "irr.exr"
    r3 = run("render-irradiance", "-", "--map-size", "32x16", "-o", str(out), stdin=r2.stdout)
    assert r3.returncode == 0 and "shbake: warning" not in r3.stderr, r3.stderr
    assert "rings as recorded" in r3.stderr
    # the rotated coefficients' own minimum is the recorded one, found where it was turned to
    cs = json.loads(r2.stdout)
    cs["ringing"]["minimum"] *= 0.5  # a file whose record does not match: warned again
    r4 = run("render-irradiance", "-", "--map-size", "32x16", "-o", str(out), stdin=json.dumps(cs))
    assert r4.returncode == 0 and r4.stderr.count("shbake: warning:") == 1, r4.stderr
    r5 = run(
        "render-irradiance", "-", "--quantity", "radiance", "--map-size", "32x16", "-o", str(out),
        stdin=r2.stdout,
    )  # fmt: skip
    assert r5.returncode == 0 and "the SH radiance is negative" in r5.stderr, r5.stderr
    # no remedy is named unless its cost was measured (none is, for radiance)
    assert "--window" not in r5.stderr.split("warning:")[1].splitlines()[0]


def test_the_ringing_record_gives_back_the_report_it_was_made_from():
    """ringing_from_record(ringing_record(report)) is the report (what batch reads for a
    skipped job instead of searching the minimum again); no section gives None."""
    from shbake.lights import read_lights
    from shbake.pipeline import project_file
    from shbake.render import ringing_from_record, ringing_record, ringing_report

    cs = project_file(asset("sky_latlong.exr"), 3).coeffs
    rep = ringing_report(cs.irradiance, cs.channels, read_lights(cs))
    cs.extra["ringing"] = json.loads(json.dumps(ringing_record(rep)))  # as a file holds it
    assert ringing_from_record(cs) == rep
    del cs.extra["ringing"]
    assert ringing_from_record(cs) is None
    cs.extra["ringing"] = {"rings": True}  # incomplete: search again
    assert ringing_from_record(cs) is None
