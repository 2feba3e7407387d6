"""Brute-force truth by ring FFTs, shbake.verify and ``shbake verify``.

Truths: the direct blocked brute-force sum of shbake.core.reference (the
ring FFT must equal it to 1e-10 relative); a band-limited map whose SH
irradiance is exact, so SH and brute force differ only by the texel
quadrature; the clamped-cosine truncation of a small light.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import asset

from shbake.core.layouts import latlong_directions
from shbake.core.reference import (
    brute_force_irradiance_latlong,
    brute_force_irradiance_latlong_rings,
    normal_grid,
    rings_apply,
)
from shbake.io.coeffs import write_coeffs
from shbake.io.images import write_image
from shbake.pipeline import project_file
from shbake.verify import SourceMismatchWarning, format_table, json_safe, verify


def run(*args):
    return subprocess.run([sys.executable, "-m", "shbake", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    "w,h,wn,hn",
    [(64, 32, 64, 32), (192, 96, 64, 32), (96, 47, 32, 15), (60, 30, 12, 7), (8, 3, 2, 1)],
)
def test_rings_equal_direct_brute_force(w, h, wn, hn):
    rng = np.random.default_rng(w * 1000 + h)
    img = rng.random((h, w, 2)) * np.array([1.0, 100.0])
    img[h // 3, w // 5] = 5e4  # a sun
    normals, _ = normal_grid(wn, hn)
    direct = brute_force_irradiance_latlong(img, normals)
    rings = brute_force_irradiance_latlong_rings(img, wn, hn)
    assert rings.shape == direct.shape == (wn * hn, 2)
    assert np.max(np.abs(rings - direct)) <= 1e-10 * np.max(np.abs(direct))


def test_rings_refuse_a_non_divisor():
    assert not rings_apply(100, 64) and rings_apply(128, 64)
    with pytest.raises(ValueError):
        brute_force_irradiance_latlong_rings(np.ones((50, 100, 1)), 64, 32)


def test_band_limited_map_sh_equals_brute_force(tmp_path):
    # L = 1 + 0.5 z + 0.3 x y is band-limited (l <= 2): the order-3 irradiance is
    # exact, so the two differ only by the texel quadrature of the brute force
    w, h = 256, 128
    d = latlong_directions(w, h)
    lum = 1.0 + 0.5 * d[..., 2] + 0.3 * d[..., 0] * d[..., 1]
    path = tmp_path / "smooth.exr"
    write_image(str(path), np.repeat(lum[..., None], 3, axis=-1), envmap="latlong")
    res = project_file(str(path), 3)
    v = verify(str(path), res.coeffs)
    assert v["method"] == "ring-fft" and v["sha256_match"] is True
    assert v["coefficients"] == v["truncation_floor"]
    assert v["coefficients"]["relative_rms_error"] < 2e-4
    assert v["coefficients"]["relative_max_error"] < 5e-4
    # analytic mean irradiance: π · mean radiance = π
    assert v["mean_irradiance"] == pytest.approx(math.pi, rel=1e-3)


def test_sun_map_floor_cube_direct_and_window():
    raw = project_file(asset("sky_latlong.exr"), 4).coeffs
    v = verify(asset("sky_latlong.exr"), raw, (32, 16))
    assert v["method"] == "ring-fft"
    f = v["truncation_floor"]
    assert v["coefficients"] == f and 0.01 < f["relative_rms_error"] < f["relative_max_error"]
    # the same sun map as a cube strip goes the direct way and sees a similar floor
    cube = project_file(asset("sky_cube.exr"), 4).coeffs
    vc = verify(asset("sky_cube.exr"), cube, (32, 16))
    assert vc["method"] == "direct"
    assert vc["truncation_floor"]["relative_rms_error"] == pytest.approx(
        f["relative_rms_error"], rel=0.3
    )
    # a window makes the coefficients worse than the floor, which stays put
    win = project_file(asset("sky_latlong.exr"), 4, window="auto").coeffs
    vw = verify(asset("sky_latlong.exr"), win, (32, 16))
    assert vw["truncation_floor"] == f
    assert vw["coefficients"]["relative_rms_error"] > f["relative_rms_error"]
    assert vw["coefficients"]["min_irradiance"] >= 0 > f["min_irradiance"]
    text = format_table(vw)
    assert "truncation floor" in text and "auto hann" in text and len(text.splitlines()) == 4


def test_source_mismatch_warns_and_json_is_safe():
    cs = project_file(asset("soft_latlong.exr"), 3).coeffs
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        v = verify(asset("sky_latlong.exr"), cs, (16, 8))
    assert v["sha256_match"] is False
    assert any(issubclass(w.category, SourceMismatchWarning) for w in caught)
    d = json_safe({**v, "x": math.inf}, timings=False)
    assert d["x"] is None and "seconds" not in d
    json.dumps(d, allow_nan=False)


def test_cli_verify_json_and_max_error(tmp_path):
    c = tmp_path / "c.json"
    write_coeffs(project_file(asset("sky_latlong.exr"), 3).coeffs, str(c))
    out = tmp_path / "v.json"
    r = run("verify", asset("sky_latlong.exr"), str(c), "--normals", "32x16", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "truncation floor" in r.stdout and r.stderr == ""
    d = json.loads(out.read_text())
    assert d["normals"] == [32, 16] and d["order"] == 3 and d["method"] == "ring-fft"
    rms = d["coefficients"]["relative_rms_error"]
    r = run("verify", asset("sky_latlong.exr"), str(c), "--normals", "32x16", "--max-error",
            f"{100 * rms / 2}%")  # fmt: skip
    assert r.returncode == 4 and r.stderr.count("\n") == 1 and "exceeds" in r.stderr
    r = run("verify", asset("sky_latlong.exr"), str(c), "--normals", "32by16")
    assert r.returncode == 2 and r.stderr.startswith("shbake: error:")


@pytest.mark.parametrize("tty", [True, False])
def test_progress_redraws_one_line_on_a_terminal_only(capsys, monkeypatch, tty):
    """cli.common.Progress: on a terminal each line redraws the last (\\r, erase line) and
    done() clears it; off a terminal a terminal-only progress prints nothing at all."""
    from shbake.cli.common import Progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: tty)
    show = Progress("m.exr", redraw=lambda m: True, terminal_only=True)
    show("rows 64/128 (50%)")
    show("rows 128/128 (100%)")
    show.done()
    err = capsys.readouterr().err
    if tty:
        assert err == ("\r\033[Km.exr: rows 64/128 (50%)\r\033[Km.exr: rows 128/128 (100%)\r\033[K")
    else:
        assert err == ""
    # stage lines that do not redraw are printed as lines either way
    line = Progress("m.exr", redraw=lambda m: m.startswith("timing"))
    line("writing the report")
    assert capsys.readouterr().err == "m.exr: writing the report\n"


def test_verify_reads_a_map_as_the_layout_it_was_projected_as(tmp_path):
    """A 1200×500 map projected with --layout latlong (its shape alone names no layout):
    verify reads it as lat-long from the file's record, with no --layout."""
    p = tmp_path / "n.exr"
    img = np.random.default_rng(1).random((500, 1200, 3)).astype(np.float32)
    write_image(str(p), img)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the aspect warning
        cs = project_file(str(p), 3, layout="latlong").coeffs
        v = verify(str(p), cs, (24, 12))
    assert v["layout"] == "latlong" and (v["width"], v["height"]) == (1200, 500)
    assert v["sha256_match"] is True
    # the recorded coefficients are the floor (no window): the two rows agree
    assert v["coefficients"]["relative_rms_error"] == v["truncation_floor"]["relative_rms_error"]
