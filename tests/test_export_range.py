"""Shader exports never emit a literal beyond float32 (it would be Inf on the GPU)."""

from __future__ import annotations

import numpy as np
import pytest

from shbake.errors import NumericalError
from shbake.export import export
from shbake.io.coeffs import CoeffSet


def _cs(e00: float) -> CoeffSet:
    e = np.zeros((9, 3))
    e[0] = e00
    return CoeffSet(order=3, radiance=e / np.pi, irradiance=e, channels=["R", "G", "B"])


@pytest.mark.parametrize("fmt", ["glsl", "hlsl"])
def test_beyond_float32_is_refused(fmt):
    # E00 · Y00 is the shader's constant term: 1.3e39 · 0.282 = 3.7e38 > 3.4e38
    with pytest.raises(NumericalError, match="beyond float32"):
        export(_cs(1.3e39), fmt)
    assert "shIrradiance" in export(_cs(1.0e39), fmt)  # 2.8e38: still finite


# E00 = 1.3e39: three writes L00 = E00/π = 4.1e38 (beyond); gltf and unreal E00 itself;
# babylon and unity E00/π; json the model's E00.  At E00 = 1e30 all are far inside.
@pytest.mark.parametrize("fmt", ["three", "gltf", "babylon", "unity", "unreal", "json"])
def test_engine_files_beyond_float32_are_refused(fmt):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unity/unreal: unverified-convention warnings
        with pytest.raises(NumericalError, match=f"{fmt}: a value .* beyond float32"):
            export(_cs(1.3e39), fmt)
        export(_cs(1e30), fmt)  # a large but finite probe is written


def test_filament_writes_what_fits_and_refuses_what_does_not():
    # sh.txt holds E_lm/π · k_l (k_0 = Y00 = 0.282): 1.3e39/π · 0.282 = 1.2e38 fits;
    # 1.3e40 gives 1.2e39, which does not
    text = export(_cs(1.3e39), "filament")
    assert "inf" not in text.lower()
    with pytest.raises(NumericalError, match="filament: a value .* beyond float32"):
        export(_cs(1.3e40), "filament")


def test_project_refuses_an_irradiance_map_beyond_float_before_writing_anything(tmp_path):
    """A constant 3e38 map: E = π·3e38 = 9.4e38 is beyond float32; exit 4 and neither the
    irradiance EXR nor coeffs.json is written."""
    import subprocess
    import sys

    from shbake.io.images import write_image

    src = tmp_path / "big.exr"
    write_image(str(src), np.full((16, 32, 3), 3e38, np.float32), envmap="latlong")
    out, irr = tmp_path / "c.json", tmp_path / "irr.exr"
    r = subprocess.run(
        [sys.executable, "-m", "shbake", "project", str(src), "--order", "2",
         "--irradiance-map", str(irr), "-o", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 4, r.stderr
    assert "exceed the float range" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not irr.exists()
    r = subprocess.run(
        [sys.executable, "-m", "shbake", "project", str(src), "--order", "2",
         "--irradiance-map", str(irr), "--half", "-o", str(out)],
        capture_output=True, text=True,
    )  # fmt: skip
    # beyond float too: the advice is not "drop --half", which would fail the same way
    assert r.returncode == 4 and "drop --half" not in r.stderr, r.stderr
    assert not out.exists() and not irr.exists()
