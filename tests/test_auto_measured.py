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


def test_a_bound_that_holds_is_used_as_it_is():
    res = project_file(asset("soft_latlong.exr"), "auto", tolerance=0.01)
    pred = res.coeffs.extra["prediction"]
    assert pred["chosen_by"] == "bound" and pred["met"] and "measured" not in pred
