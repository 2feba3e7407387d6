"""project --order auto, --resolution auto, --irradiance-only, end to end."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import asset, write_mip

from shbake.core import layouts as L
from shbake.core.models import reconstruct_directions
from shbake.core.reference import brute_force_irradiance_latlong, normal_grid, relative_rms_error
from shbake.core.selection import irradiance_difference
from shbake.io.images import read_image, write_image
from shbake.pipeline import project_file

LUM = np.array([0.2126, 0.7152, 0.0722])


def run(*args):
    return subprocess.run([sys.executable, "-m", "shbake", *args], capture_output=True, text=True)


def brute_error(path, cs):
    img = read_image(path).pixels()
    normals, w = normal_grid(64, 32)
    truth = brute_force_irradiance_latlong(img, normals) @ LUM
    e = reconstruct_directions(cs.irradiance, normals) @ LUM
    return relative_rms_error(e, truth, w)


@pytest.mark.parametrize(
    "name,tol", [("sky_latlong.exr", 0.1), ("sky_latlong.exr", 0.05), ("soft_latlong.exr", 0.01)]
)
def test_auto_order_meets_the_tolerance(name, tol):
    res = project_file(asset(name), "auto", tolerance=tol)
    cs = res.coeffs
    pred = cs.extra["prediction"]
    assert pred["met"] and pred["chosen_order"] == cs.order
    assert cs.order not in (4, 6, 8)
    assert cs.radiance.shape == (cs.order**2, 3)
    measured = brute_error(asset(name), cs)
    assert measured <= pred["predicted"][str(cs.order)] <= tol
    if cs.order > 1:  # the smallest order the bound allows
        assert pred["predicted"][str(cs.order - 1)] > tol
    assert cs.settings["order"] == "auto" and cs.settings["tolerance"] == tol


def test_auto_order_cli_is_deterministic_and_says_what_it_chose(tmp_path):
    a = run("project", asset("sky_latlong.exr"), "--order", "auto", "--tolerance", "5%")
    b = run("project", asset("sky_latlong.exr"), "--order", "auto", "--tolerance", "0.05", "-q")
    assert a.returncode == 0 and b.returncode == 0
    assert a.stdout == b.stdout
    d = json.loads(a.stdout)
    # the bound picks an order whose predecessor it cannot promise: the choice is measured
    got = d["prediction"]["measured"][str(d["order"])]
    assert f"order {d['order']} (auto: measured error {100 * got:.3g}%, within 5%)" in a.stderr
    bad = run("project", asset("sky_latlong.exr"), "--order", "seven")
    assert bad.returncode == 2 and "auto" in bad.stderr


def test_irradiance_only_skips_bands_that_change_nothing():
    full = project_file(asset("sky_latlong.exr"), 6).coeffs
    lean = project_file(asset("sky_latlong.exr"), 6, irradiance_only=True).coeffs
    assert lean.order == 5 and lean.settings["order"] == 6
    assert np.allclose(lean.radiance, full.radiance[:25], rtol=1e-13, atol=1e-13)
    # the irradiance is the same everywhere: band 5 has A_5 = 0
    assert np.all(full.irradiance[25:] == 0)
    normals, _ = normal_grid(32, 16)
    assert np.allclose(
        reconstruct_directions(lean.irradiance, normals),
        reconstruct_directions(full.irradiance, normals),
        rtol=1e-12,
        atol=1e-12,
    )
    three = project_file(asset("sky_latlong.exr"), 3, irradiance_only=True).coeffs
    assert three.order == 3


def test_resolution_auto_on_a_smooth_map(tmp_path):
    w, h = 512, 256
    d = L.latlong_directions(w, h)
    img = 0.3 + np.clip(d[..., 1:2], 0, 1) * np.array([0.4, 0.6, 1.0]) + 0.1 * d[..., 0:1] ** 2
    p = tmp_path / "smooth.exr"
    write_image(str(p), img, envmap="latlong")
    full = project_file(str(p), 3).coeffs
    auto = project_file(str(p), 3, resolution="auto", tolerance=0.002).coeffs
    rs = auto.extra["resolution"]
    assert rs["level"] >= 1 and rs["height"] == h >> rs["level"]
    assert irradiance_difference(auto.radiance, full.radiance, LUM) <= 0.002
    assert auto.radiance[0, 0] == pytest.approx(full.radiance[0, 0], rel=1e-12)  # energy exact
    assert auto.source["width"] == w  # the source is still the file


def test_resolution_auto_reads_a_coarser_mip_level_without_decoding_level_0(tmp_path, monkeypatch):
    from shbake.core.resample import downsample_latlong
    from shbake.io import images

    w, h = 1024, 512
    d = L.latlong_directions(w, h)
    img = 0.3 + np.clip(d[..., 1:2], 0, 1) * np.array([0.4, 0.6, 1.0]) + 0.1 * d[..., 0:1] ** 2
    levels = [img]
    while levels[-1].shape[0] > 1:
        planes = [downsample_latlong(levels[-1][..., c]) for c in range(3)]
        levels.append(np.stack(planes, -1))
    levels.append(levels[-1].mean(axis=(0, 1), keepdims=True))  # OpenEXR's last level: 1×1
    p = str(tmp_path / "mip.exr")
    write_mip(p, levels, tile=32)
    decoded = []
    real = images.ImageReader.read_all

    def spy(self):
        decoded.append(self.level)
        return real(self)

    monkeypatch.setattr(images.ImageReader, "read_all", spy)
    auto = project_file(p, 3, resolution="auto", tolerance=0.002).coeffs
    rs = auto.extra["resolution"]
    assert rs["source"] == "file mip level" and rs["level"] >= 1
    assert 0 not in decoded
    decoded.clear()
    full = project_file(p, 3).coeffs
    assert decoded == [0]
    assert irradiance_difference(auto.radiance, full.radiance, LUM) <= 0.002
    # a budget no level meets falls back to the energy-exact pyramid of level 0
    tight = project_file(p, 3, resolution="auto", tolerance=1e-9).coeffs
    assert tight.extra["resolution"].get("source") != "file mip level"
    assert tight.extra["resolution"]["level"] == 0
