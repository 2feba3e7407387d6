"""--order auto measures when its bound cannot promise the tolerance.

Truth: shbake verify (brute force) of the chosen coefficients.
"""

from __future__ import annotations

import pytest
from conftest import asset

from shbake.errors import ToleranceError, UsageError
from shbake.pipeline import project_file
from shbake.verify import verify

SKY = asset("sky_latlong.exr")  # 256 wide: the ring FFT truth applies


def test_measured_choice_is_the_smallest_order_within():
    # the bound reaches 2.99% at order 9; 2.5% needs the measure (order 11 measures 2.2%)
    res = project_file(SKY, "auto", tolerance=0.025)
    pred = res.coeffs.extra["prediction"]
    assert pred["chosen_by"].startswith("measured")  # the sun's bound is loose here
    n = res.coeffs.order
    measured = {int(k): v for k, v in pred["measured"].items()}
    assert measured[n] <= 0.025 and all(measured[k] > 0.025 for k in measured if k < n)
    assert n > 9  # beyond what the bound alone may choose
    # the recorded figure is the brute-force error of the file's own coefficients
    v = verify(SKY, res.coeffs)["coefficients"]["relative_rms_error"]
    assert abs(v - measured[n]) < 1e-9 * max(v, 1e-12) + 1e-12
    assert pred["met"] is True
    # the summary names the measured figure (it once looked up a bound, known to order 9 only)
    line = res.summary(SKY)
    assert f"order {n} (auto: measured error {100 * measured[n]:.3g}%, within 2.5%)" in line


def test_cli_auto_beyond_the_bound_exits_0_with_the_miss_a_warning(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "c.json"
    r = subprocess.run(
        [sys.executable, "-m", "shbake", "project", SKY, "--order", "auto", "-q", "-o", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "internal error" not in r.stderr and "shbake: warning:" in r.stderr  # -q keeps it
    assert json.loads(out.read_text())["order"] == 16


def test_a_real_miss_warns_and_strict_exits_6():
    with pytest.warns(UserWarning, match="no order up to 16 meets --tolerance"):
        res = project_file(SKY, "auto", tolerance=1e-5)
    assert res.coeffs.order == 16 and res.coeffs.extra["prediction"]["met"] is False
    with pytest.raises(ToleranceError) as e:
        project_file(SKY, "auto", tolerance=1e-5, strict=True)
    assert e.value.exit_code == 6
    with pytest.raises(UsageError, match="--strict applies to --order auto"):
        project_file(SKY, 3, strict=True)


def test_an_order_below_the_bounds_choice_is_taken_when_measured_within():
    """The bound picks an order whose predecessor's bound is above the tolerance: every
    order is measured and the smallest within is written, never above the bound's pick."""
    res = project_file(asset("soft_latlong.exr"), "auto", tolerance=0.01)
    pred = res.coeffs.extra["prediction"]
    bound = {int(k): v for k, v in pred["predicted"].items()}
    by_bound = min(k for k, v in bound.items() if v <= 0.01)
    measured = {int(k): v for k, v in pred["measured"].items()}
    n = res.coeffs.order
    assert pred["chosen_by"].startswith("measured") and pred["met"]
    assert n <= by_bound and measured[n] <= 0.01
    assert all(measured[k] > 0.01 for k in measured if k < n)
    # a map no wider than MEASURE_WIDTH is its own truth
    assert pred["truth"] == {"width": res.width, "height": res.height, "method": "ring-fft"}
    # the measured figure is what verify finds for the written coefficients
    v = verify(asset("soft_latlong.exr"), res.coeffs)["coefficients"]["relative_rms_error"]
    assert abs(v - measured[n]) < 1e-9


def test_order_1_by_the_bound_is_not_measured():
    res = project_file(asset("soft_latlong.exr"), "auto", tolerance=0.9)
    pred = res.coeffs.extra["prediction"]
    assert res.coeffs.order == 1 and pred["chosen_by"] == "bound" and "measured" not in pred


def test_a_map_read_in_blocks_is_measured_alike(tmp_path):
    """--order auto on a 1024×512 map read in blocks keeps its 512×256 level as it streams:
    the measured errors are those of the map read whole, bit for bit."""
    import numpy as np
    from conftest import sun_sky

    from shbake.io.images import write_image

    p = str(tmp_path / "sun.exr")
    write_image(p, sun_sky(1024, 512, radius_deg=1.0, ratio=20.0).astype(np.float32))
    whole = project_file(p, "auto", tolerance=0.005).coeffs.extra["prediction"]
    blocks = project_file(p, "auto", tolerance=0.005, memory_limit="1M").coeffs.extra["prediction"]
    assert whole["truth"] == blocks["truth"] == {"width": 512, "height": 256, "method": "ring-fft"}
    assert whole["measured"] == blocks["measured"]
    assert whole["chosen_order"] == blocks["chosen_order"]


@pytest.mark.parametrize("radius_deg", [0.6, 3.0])
def test_the_measure_on_a_downsample_agrees_with_the_full_truth(radius_deg):
    """measured_order_errors on a 1024×512 sunny sky, its truth on the 512×256 energy-exact
    downsample, against the errors from the brute-force truth of the full map: the same to
    2e-4 of the mean at every order (a sun 0.6° across is under one texel of 512×256)."""
    from conftest import sun_sky

    from shbake.core.basis import sh_eval
    from shbake.core.lobe import radiance_to_irradiance
    from shbake.core.projection import project_latlong
    from shbake.core.reference import map_irradiance, normal_grid, relative_rms_error
    from shbake.core.selection import measured_order_errors

    img = sun_sky(1024, 512, radius_deg=radius_deg, ratio=20.0)
    planes = [img[..., c] for c in range(3)]
    rad = project_latlong(img, 16)
    lum = (0.2126, 0.7152, 0.0722)
    got, rec = measured_order_errors(rad, planes, lum)
    assert (rec["width"], rec["height"], rec["method"]) == (512, 256, "ring-fft")
    nrm, wts = normal_grid(64, 32)
    truth = map_irradiance(img, "latlong", 64, 32)[0].reshape(len(nrm), -1)
    y, e_lm = sh_eval(nrm, 16), radiance_to_irradiance(rad)
    for k in range(1, 17):
        full = relative_rms_error(y[:, : k * k] @ e_lm[: k * k], truth, wts, lum)
        assert abs(got[k] - full) <= 2e-4, (k, got[k], full)
    # a map no wider than the limit is measured on itself: exactly the full figures
    small = img[::4, ::4]
    rad_s = project_latlong(small, 5)
    got_s, rec_s = measured_order_errors(rad_s, [small[..., c] for c in range(3)], lum)
    assert (rec_s["width"], rec_s["height"]) == (256, 128)
    truth_s = map_irradiance(small, "latlong", 64, 32)[0].reshape(len(nrm), -1)
    e_s = radiance_to_irradiance(rad_s)
    for k in range(1, 6):
        want = relative_rms_error(y[:, : k * k] @ e_s[: k * k], truth_s, wts, lum)
        assert got_s[k] == pytest.approx(want, rel=1e-12)
