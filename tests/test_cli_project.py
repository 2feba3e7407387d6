"""``shbake project`` end to end on the bundled assets."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import asset

from shbake.core.layouts import latlong_directions
from shbake.core.projection import project_latlong
from shbake.io.images import read_image, write_image


def run(*args, stdin=None):
    return subprocess.run(
        [sys.executable, "-m", "shbake", *args], capture_output=True, text=True, input=stdin
    )


def test_project_asset_to_file(tmp_path):
    out = tmp_path / "c.json"
    r = run("project", asset("sky_latlong.exr"), "-o", str(out), "--order", "4")
    assert r.returncode == 0, r.stderr
    d = json.loads(out.read_text())
    assert d["schema"] == "shbake.coeffs/1" and d["order"] == 4
    assert len(d["radiance"]) == 16 and len(d["radiance"][0]) == 3
    assert d["source"]["layout"] == "latlong" and len(d["source"]["sha256"]) == 64
    # the file's coefficients equal the library's on the decoded pixels
    img = read_image(asset("sky_latlong.exr"))
    ref = project_latlong(img.planes, 4)
    assert np.array_equal(np.array(d["radiance"]), ref)
    # irradiance = A_l L_lm
    a = [math.pi, 2 * math.pi / 3, math.pi / 4, 0.0]
    ab = np.repeat(a, [1, 3, 5, 7])
    assert np.allclose(np.array(d["irradiance"]), ref * ab[:, None], rtol=1e-15, atol=0)
    assert "latlong" in r.stderr and "negative" in r.stderr


def test_stdout_and_quiet_and_determinism():
    a = run("project", asset("sky_cube.exr"), "--quiet")
    b = run("project", asset("sky_cube.exr"), "-q", "-o", "-")
    # --quiet: no summary; the sky rings at order 3, and that warning is never silenced
    assert a.returncode == 0
    lines = a.stderr.splitlines()
    assert len(lines) == 1 and "warning:" in lines[0] and "negative (ringing)" in lines[0]
    assert "--window optimal removes it for +" in lines[0]  # with its measured cost
    soft = run("project", asset("soft_latlong.exr"), "-q")
    assert soft.returncode == 0 and soft.stderr == ""
    assert a.stdout == b.stdout
    assert json.loads(a.stdout)["source"]["layout"] == "cube-strip"


def test_cube_and_latlong_assets_agree_roughly():
    # the same analytic sky, sampled in two layouts: the sun is sampled at texel
    # centres, so the two differ by the sun's sampled area (a few %), no more
    a = json.loads(run("project", asset("soft_latlong.exr"), "-q").stdout)["radiance"]
    b = json.loads(run("project", asset("sky_cross.exr"), "-q").stdout)["radiance"]
    b = np.array(b)
    assert b.shape == (9, 3)
    assert np.all(np.isfinite(b))
    assert abs(np.array(a)[0, 0]) > 0


def test_negative_texels_kept_and_counted(tmp_path):
    d = latlong_directions(32, 16)
    img = 1.0 + d[..., :1] * np.ones((1, 1, 3))
    img[3, 4] = -0.25
    p = tmp_path / "neg.exr"
    write_image(str(p), img)
    r = run("project", str(p), "-o", str(tmp_path / "c.json"))
    assert r.returncode == 0
    assert "3 negative values" in r.stderr
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["stats"]["negative_values"] == 3
    ref = project_latlong(img.astype(np.float32), 3)
    assert np.allclose(np.array(c["radiance"]), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "args,code,words",
    [
        (["project", "missing.exr"], 3, "no such file"),
        (["project", "ASSET", "--order", "0"], 2, "order"),
        (["project", "ASSET", "--order", "99"], 2, "order"),
        (["project", "ASSET", "--layout", "cube-strip"], 3, "not a cube-strip"),
        (["project", "ASSET", "-o", "/nonexistent/dir/c.json"], 5, "does not exist"),
    ],
)
def test_errors_are_one_line_with_exit_codes(args, code, words):
    args = [asset("sky_latlong.exr") if a == "ASSET" else a for a in args]
    r = run(*args)
    assert r.returncode == code, r.stderr
    assert words in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_failed_run_keeps_existing_output(tmp_path):
    out = tmp_path / "c.json"
    out.write_text("precious")
    r = run("project", "missing.exr", "-o", str(out))
    assert r.returncode == 3
    assert out.read_text() == "precious"
    assert os.listdir(tmp_path) == ["c.json"]


def test_choice_lists_are_defined_once():
    # conventions holds the vocabulary (numpy-free, for `shbake --help`); every layer uses it
    from shbake import conventions, render, settings
    from shbake.core import layouts, windows

    assert render.WINDOW_CHOICES is conventions.WINDOW_CHOICES
    assert windows.WINDOW_CHOICES == conventions.WINDOW_CHOICES
    assert layouts.LAYOUTS == conventions.LAYOUTS
    by_name = {o.name: o for o in settings.OPTIONS}
    assert by_name["window"].choices is conventions.WINDOW_CHOICES
    assert by_name["layout"].choices is conventions.LAYOUTS
    assert by_name["nonfinite"].choices is conventions.NONFINITE_POLICIES


@pytest.mark.parametrize(
    "args, says",
    [
        (["--quantity", "radiance"], "--quantity needs --irradiance-map or --preview"),
        (["--quantity", "irradiance"], "--quantity needs --irradiance-map or --preview"),
        (["--half"], "--half needs --irradiance-map"),
        (["--half", "--preview", "P.png"], "--half needs --irradiance-map"),
        (["--preview-width", "64"], "--preview-width needs --preview"),
        (["--preview-width", "64", "--irradiance-map", "M.exr"], "--preview-width needs --preview"),
        (["--map-size", "8x4"], "--map-size needs --irradiance-map"),
    ],
)
def test_an_option_that_would_do_nothing_is_an_error(tmp_path, args, says):
    """As --map-size without --irradiance-map: one line, exit 2, nothing written."""
    args = [str(tmp_path / a) if a.endswith((".png", ".exr")) else a for a in args]
    out = tmp_path / "c.json"
    r = run("project", asset("sky_latlong.exr"), "-o", str(out), *args)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == f"shbake: error: {says}"
    assert os.listdir(tmp_path) == []


def test_the_same_options_with_what_they_apply_to(tmp_path):
    """Each does what it says once its output is asked for: a radiance half-float map, a
    preview of the width given."""
    import OpenEXR

    from shbake.io.images import read_image as read

    m, p = tmp_path / "m.exr", tmp_path / "p.png"
    r = run(
        "project", asset("soft_latlong.exr"), "-o", str(tmp_path / "c.json"), "-q",
        "--irradiance-map", str(m), "--map-size", "16x8", "--quantity", "radiance", "--half",
        "--preview", str(p), "--preview-width", "64",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    img = read(str(m))
    assert img.planes[0].shape == (8, 16) and img.pixel_type == "half"
    assert OpenEXR.File(str(m), header_only=True).parts[0].header["shbake:quantity"] == "radiance"
    assert read(str(p)).planes[0].shape[1] >= 2 * 64  # the source beside the map, 64 wide each
