"""``shbake export``: each format's conversion re-implemented from the engine's own formulas.

The engines' evaluation code is transcribed here (three.js ``getIrradianceAt``
with its 6-digit constants, Filament's pre-scaled polynomial, Babylon's basis
and ``updateFromHarmonics``) and compared with shbake's irradiance
``E(d) = Σ E_lm Y_lm(d)`` at the same texel directions, after the documented
frame change.  tests/test_export_engines.py runs the real engines.
"""

from __future__ import annotations

import io
import json
import math
import re
import warnings
import zlib

import numpy as np
import pytest

from shbake.cli import main
from shbake.core.frames import frame_matrix
from shbake.core.lobe import radiance_to_irradiance
from shbake.core.models import reconstruct_directions
from shbake.errors import UsageError
from shbake.export import (
    FORMATS,
    ExportWarning,
    UnverifiedConventionWarning,
    babylon,
    engines,
    export,
    filament,
    gltf,
    shaders,
    three,
)
from shbake.io.coeffs import CoeffSet, write_coeffs
from tests.conftest import random_dirs


def make_cs(order: int, seed: int = 7, channels=("R", "G", "B")) -> CoeffSet:
    rng = np.random.default_rng(seed)
    rad = rng.normal(size=(order * order, len(channels))) * 0.3
    rad[0] = 2.0 + rng.random(len(channels))  # a positive environment, mostly
    return CoeffSet(
        order=order,
        radiance=rad,
        irradiance=radiance_to_irradiance(rad),
        channels=list(channels),
    )


def truth(cs, dirs, bands=3):
    e = np.asarray(cs.irradiance)[: bands * bands]
    return reconstruct_directions(e, dirs)


def rel(a, b) -> float:
    """Largest difference of ``a`` from ``b``, relative to the largest ``|b|``."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def quiet(f, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExportWarning)
        return f(*a, **k)


# ------------------------------------------------------------------ three.js


def three_get_irradiance_at(sh, n):
    """three.js src/math/SphericalHarmonics3.js getIrradianceAt, constants as written there."""
    x, y, z = n[:, 0:1], n[:, 1:2], n[:, 2:3]
    c = sh
    return (
        c[0] * 0.886227
        + c[1] * 2.0 * 0.511664 * y
        + c[2] * 2.0 * 0.511664 * z
        + c[3] * 2.0 * 0.511664 * x
        + c[4] * 2.0 * 0.429043 * x * y
        + c[5] * 2.0 * 0.429043 * y * z
        + c[6] * (0.743125 * z * z - 0.247708)
        + c[7] * 2.0 * 0.429043 * x * z
        + c[8] * 0.429043 * (x * x - y * y)
    )


def test_three_matches_getIrradianceAt(rng):
    cs = make_cs(3)
    d = random_dirs(rng, 500)
    data = json.loads(export(cs, "three"))
    assert data["object"]["type"] == "LightProbe" and data["metadata"]["type"] == "Object"
    sh = np.array(data["object"]["sh"]).reshape(9, 3)
    got = three_get_irradiance_at(sh, d @ frame_matrix("three").T)
    assert rel(got, truth(cs, d)) < 1e-5
    # Deterministic: same input, same bytes (uuid from the coefficients).
    assert export(cs, "three") == export(cs, "three")


def test_three_image_centre_is_plus_x():
    # A light at our +z (the image centre) must be at three's +x.
    m = frame_matrix("three")
    assert np.allclose(m @ [0, 0, 1], [1, 0, 0])


# ------------------------------------------------------------------ Filament


def filament_shader(sh, n):
    x, y, z = n[:, 0:1], n[:, 1:2], n[:, 2:3]
    return (
        sh[0]
        + sh[1] * y
        + sh[2] * z
        + sh[3] * x
        + sh[4] * y * x
        + sh[5] * y * z
        + sh[6] * (3 * z * z - 1)
        + sh[7] * z * x
        + sh[8] * (x * x - y * y)
    )


def parse_sh_txt(text):
    rows = []
    for line in text.splitlines():
        m = re.match(r"\(\s*([-\d.e]+),\s*([-\d.e]+),\s*([-\d.e]+)\);\s*// L\d-?\d", line)
        assert m, line
        rows.append([float(v) for v in m.groups()])
    return np.array(rows)


def test_filament_sh_txt(rng):
    cs = make_cs(3)
    d = random_dirs(rng, 500)
    text = export(cs, "filament")
    assert text.splitlines()[0].endswith("// L00, irradiance, pre-scaled base")
    sh = parse_sh_txt(text)
    assert sh.shape == (9, 3)
    assert rel(filament_shader(sh, d), truth(cs, d) / math.pi) < 1e-6
    # IndirectLight::Builder::radiance constants applied to L give the same values.
    k = np.array(
        [
            0.282095,
            -0.325735,
            0.325735,
            -0.325735,
            0.273137,
            -0.273137,
            0.078848,
            -0.273137,
            0.136569,
        ]
    )
    assert np.abs(k[:, None] * cs.radiance[:9] - sh).max() < 2e-5 * np.abs(sh).max()


# ------------------------------------------------------------------ Babylon


def test_babylon_harmonics_and_polynomial(rng):
    cs = make_cs(3)
    d = random_dirs(rng, 400)
    data = json.loads(export(cs, "babylon"))
    h = np.array(data["harmonics"])
    db = d @ frame_matrix("three").T
    from shbake.core.basis import sh_eval

    assert rel(sh_eval(db, 3) @ h, truth(cs, d) / math.pi) < 1e-12
    # Babylon's updateFromHarmonics with its own 6-digit constants.
    p = data["polynomial"]
    f = 1.0 / math.pi
    assert np.allclose(p["x"], -1.02333 * h[3] * f, rtol=2e-5, atol=1e-12)
    assert np.allclose(p["zz"], (0.886227 * h[0] + 0.495417 * h[6]) * f, rtol=2e-5, atol=1e-12)
    assert np.allclose(p["xy"], 0.858086 * h[4] * f, rtol=2e-5, atol=1e-12)


# ------------------------------------------------------------------ glTF


def png_pixels(uri):
    import base64

    raw = base64.b64decode(uri.split(",", 1)[1])
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(raw[16:20], "big"), int.from_bytes(raw[20:24], "big")
    i = raw.index(b"IDAT")
    n = int.from_bytes(raw[i - 4 : i], "big")
    data = zlib.decompress(raw[i + 4 : i + 4 + n])
    return w, h, data


def test_gltf_asset(rng):
    cs = make_cs(3)
    doc = json.loads(export(cs, "gltf"))
    assert doc["asset"]["version"] == "2.0"
    assert doc["extensionsUsed"] == ["EXT_lights_image_based"]
    assert doc["scenes"][doc["scene"]]["extensions"]["EXT_lights_image_based"]["light"] == 0
    light = doc["extensions"]["EXT_lights_image_based"]["lights"][0]
    assert light["intensity"] == 1.0
    e = np.array(light["irradianceCoefficients"])
    assert e.shape == (9, 3)
    d = random_dirs(rng, 300)
    from shbake.core.basis import sh_eval

    assert rel(sh_eval(d @ frame_matrix("gltf").T, 3) @ e, truth(cs, d)) < 1e-12
    assert light["specularImageSize"] == 2 and len(light["specularImages"]) == 1
    for idx in light["specularImages"][0]:
        w, h, data = png_pixels(doc["images"][idx]["uri"])
        assert (w, h) == (2, 2) and len(data) == 2 * (1 + 2 * 4)


def test_rgbd_round_trip():
    c = np.array([[0.01, 0.5, 3.0], [100.0, 20.0, 1.0]])
    px = gltf.rgbd_encode(c).astype(float) / 255.0
    back = px[:, :3] ** 2.2 / px[:, 3:]
    assert np.allclose(back, c, rtol=0.05, atol=0.01)


# ------------------------------------------------------------------ shaders


def eval_shader(text, dirs, lang):
    """Translate the emitted GLSL/HLSL body to numpy and evaluate it."""
    vec = "vec3" if lang == "glsl" else "float3"
    x, y, z = dirs[:, 0:1], dirs[:, 1:2], dirs[:, 2:3]
    env = {"x": x, "y": y, "z": z}
    num = r"[-+\d.e]+"
    lit = rf"{vec}\(({num}), ({num}), ({num})\)"
    total = None
    for line in text.splitlines():
        m = re.fullmatch(rf"\s*{vec} e = {lit};", line)
        if m:
            total = np.array([float(v) for v in m.groups()]) + 0.0 * x
            continue
        m = re.fullmatch(rf"\s*e \+= {lit} \* \(([xyz *]+)\);", line)
        if m:
            rgb = np.array([float(v) for v in m.groups()[:3]])
            total = total + rgb * eval(m.group(4), {}, env)  # noqa: S307 - only x, y, z and *
    return total


@pytest.mark.parametrize("order,bands", [(3, 3), (4, 3), (5, 5), (6, 5)])
@pytest.mark.parametrize("lang", ["glsl", "hlsl"])
def test_shader_expression_matches(order, bands, lang, rng):
    cs = make_cs(order, seed=order)
    d = random_dirs(rng, 400)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ExportWarning)  # no band with content is dropped
        text = export(cs, lang)
    assert f"{'vec3' if lang == 'glsl' else 'float3'} shIrradiance(" in text
    assert rel(eval_shader(text, d, lang), truth(cs, d, bands)) < 1e-6


def test_shader_frame_and_high_order_warning(rng):
    cs = make_cs(7, seed=11)
    with pytest.warns(ExportWarning, match="bands 6 dropped"):
        text = export(cs, "glsl", frame="three")
    d = random_dirs(rng, 300)
    got = eval_shader(text, d @ frame_matrix("three").T, "glsl")
    assert rel(got, truth(cs, d, 5)) < 1e-6


def test_shader_low_order_note(rng):
    cs = make_cs(2)
    with pytest.warns(ExportWarning, match="zero"):
        text = export(cs, "hlsl")
    d = random_dirs(rng, 100)
    assert rel(eval_shader(text, d, "hlsl"), truth(cs, d, 2)) < 1e-6


def test_band_polynomials_exact(rng):
    from shbake.core.basis import sh_eval

    d = random_dirs(rng, 200)
    for l in (0, 1, 2, 4):  # noqa: E741
        mons, coef = shaders.band_polynomials(l)
        a = np.stack([d[:, 0] ** i * d[:, 1] ** j * d[:, 2] ** k for i, j, k in mons], axis=1)
        assert np.abs(a @ coef.T - sh_eval(d, l + 1)[:, l * l :]).max() < 1e-13


# ------------------------------------------------------------------ bands, channels, errors


def test_high_order_warns_and_drops(rng):
    cs = make_cs(5)
    for fmt in ("three", "gltf", "filament", "babylon"):
        with pytest.warns(ExportWarning, match="dropping bands 3..4"):
            export(cs, fmt)
    d = random_dirs(rng, 200)
    sh = np.array(json.loads(quiet(export, cs, "three"))["object"]["sh"]).reshape(9, 3)
    assert rel(three_get_irradiance_at(sh, d @ frame_matrix("three").T), truth(cs, d, 3)) < 1e-5


def test_low_order_zero_padded(rng):
    cs = make_cs(2)
    with pytest.warns(ExportWarning, match="zero-padded"):
        sh = parse_sh_txt(export(cs, "filament"))
    assert np.all(sh[4:] == 0.0)
    d = random_dirs(rng, 100)
    assert rel(filament_shader(sh, d), truth(cs, d, 2) / math.pi) < 1e-6


def test_single_channel_replicated():
    cs = make_cs(3, channels=("Y",))
    with pytest.warns(ExportWarning, match="replicated"):
        sh = filament.filament_coefficients(cs)
    assert np.all(sh[:, 0] == sh[:, 1]) and np.all(sh[:, 1] == sh[:, 2])
    with pytest.raises(UsageError):
        export(make_cs(3, channels=("A", "B")), "three")


def test_unverified_formats_warn_godot_refused(rng):
    cs = make_cs(3)
    with pytest.warns(UnverifiedConventionWarning):
        u = json.loads(export(cs, "unity"))
    sh = np.array(u["sh"])
    assert sh.shape == (3, 9) and u["verified"] is False
    from shbake.core.basis import sh_eval

    d = random_dirs(rng, 100)
    du = d @ engines.UNITY_FRAME.T
    assert rel(sh_eval(du, 3) @ sh.T, truth(cs, d) / math.pi) < 1e-12
    with pytest.warns(UnverifiedConventionWarning):
        r = json.loads(export(cs, "unreal"))
    assert len(r["R"]["V"]) == 9
    with pytest.raises(UsageError, match="not supported"):
        export(cs, "godot")
    with pytest.raises(UsageError):
        export(cs, "nope")
    with pytest.raises(UsageError, match="--to-frame applies"):
        export(cs, "three", frame="three")
    assert set(FORMATS) >= {"three", "gltf", "filament", "babylon", "glsl", "hlsl"}


def test_module_functions_agree():
    cs = make_cs(3)
    assert np.allclose(
        three.three_coefficients(cs).reshape(-1), json.loads(export(cs, "three"))["object"]["sh"]
    )
    assert np.allclose(
        babylon.babylon_harmonics(cs), json.loads(export(cs, "babylon"))["harmonics"]
    )


# ------------------------------------------------------------------ CLI


def run(argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code


def test_cli(tmp_path, monkeypatch, capsys):
    cs = make_cs(5)
    path = tmp_path / "c.json"
    write_coeffs(cs, str(path))
    out = tmp_path / "probe.json"
    assert run(["export", str(path), "--format", "three", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning: three: holds bands l <= 2 only" in err
    assert json.loads(out.read_text())["object"]["type"] == "LightProbe"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left
    monkeypatch.setattr("sys.stdin", io.StringIO(path.read_text()))
    assert run(["export", "-", "-f", "glsl", "-q"]) == 0
    assert "vec3 shIrradiance(vec3 n)" in capsys.readouterr().out
    assert run(["export", str(path), "-f", "godot", "-o", str(tmp_path / "g")]) == 2
    assert "not supported" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()
    assert run(["export", str(path), "-f", "glsl", "--frame", "nowhere"]) == 2
    assert run(["export", str(path), "-f", "bogus"]) == 2
    assert run(["export", str(path) + ".missing", "-f", "three"]) == 3
    assert run(["export", str(path), "-f", "three", "-o", str(tmp_path / "no" / "x")]) == 5


@pytest.mark.parametrize(
    "name, fmt",
    [("probe.gltf", "gltf"), ("sh.txt", "filament"), ("p.GLSL", "glsl"), ("p.frag", "glsl"),
     ("p.hlsl", "hlsl"), ("p.fx", "hlsl")],
)  # fmt: skip
def test_cli_infers_the_format_from_the_suffix(tmp_path, capsys, name, fmt):
    """export -o probe.gltf writes what --format gltf writes, byte for byte."""
    path = tmp_path / "c.json"
    write_coeffs(make_cs(3), str(path))
    assert run(["export", str(path), "-o", str(tmp_path / name), "-q"]) == 0
    assert run(["export", str(path), "-f", fmt, "-o", str(tmp_path / "x"), "-q"]) == 0
    assert (tmp_path / name).read_bytes() == (tmp_path / "x").read_bytes()


@pytest.mark.parametrize(
    "name, says",
    [("p.json", "may be three, babylon, unity, unreal, json"), ("p.glb", "binary glTF"),
     ("-", "stdout has no suffix"), ("p.xyz", "names no format")],
)  # fmt: skip
def test_cli_a_suffix_that_names_no_format_is_a_usage_error(tmp_path, capsys, name, says):
    path = tmp_path / "c.json"
    write_coeffs(make_cs(3), str(path))
    out = name if name == "-" else str(tmp_path / name)
    assert run(["export", str(path), "-o", out]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / name).exists()


def test_cli_to_frame_is_one_spelling_with_the_earlier_one_kept(tmp_path, capsys):
    """export --to-frame (the frame of the shader's normals) is rotate's spelling; --frame still
    works, the same bytes; help and error name the same formats, the library's."""
    from shbake.cli.export import FRAME_FORMATS
    from shbake.cli.export import export as command
    from shbake.export import SHADER_FORMATS

    path = tmp_path / "c.json"
    cs = make_cs(5)
    write_coeffs(cs, str(path))
    texts = {}
    for fmt in FRAME_FORMATS:
        for spelling in ("--to-frame", "--frame"):
            out = tmp_path / f"{fmt}{spelling}.txt"
            args = ["export", str(path), "-f", fmt, spelling, "Pbrt_V3", "-o", str(out), "-q"]
            assert run(args) == 0, capsys.readouterr().err
            texts[fmt, spelling] = out.read_text()
        assert texts[fmt, "--to-frame"] == texts[fmt, "--frame"]
        assert texts[fmt, "--to-frame"] == quiet(export, cs, fmt, frame="pbrt-v3")
        assert texts[fmt, "--to-frame"] != quiet(export, cs, fmt)  # the frame did something
    assert FRAME_FORMATS == SHADER_FORMATS
    capsys.readouterr()
    assert run(["export", str(path), "-f", "three", "--to-frame", "three"]) == 2
    err = capsys.readouterr().err.strip()
    said = "glsl, hlsl, json only"
    assert len(err.splitlines()) == 1 and f"--to-frame applies to {said}" in err
    help_text = next(p.help for p in command.params if p.name == "to_frame")
    assert f"({said};" in help_text and "glsl/hlsl only" not in help_text
    assert run(["export", str(path), "-f", "glsl", "--to-frame", "three", "--frame", "gltf"]) == 2
    assert "give --to-frame once" in capsys.readouterr().err


@pytest.mark.parametrize(
    "name, fmt, says",
    [("probe.gltf", "three", "the suffix says gltf, --format three writes three.js JSON"),
     ("p.json", "glsl", "the suffix says JSON, --format glsl writes GLSL"),
     ("sh.txt", "babylon", "the suffix says filament, --format babylon writes Babylon.js JSON"),
     ("p.glb", "gltf", "the suffix says binary glTF"),
     ("p.json", "three", None), ("p.gltf", "gltf", None), ("p.frag", "glsl", None),
     ("p.dat", "hlsl", None)],
)  # fmt: skip
def test_cli_warns_once_when_the_suffix_names_another_format(tmp_path, capsys, name, fmt, says):
    """What --format asks is written all the same, with one warning naming both."""
    path = tmp_path / "c.json"
    cs = make_cs(3)
    write_coeffs(cs, str(path))
    out = tmp_path / name
    capsys.readouterr()
    assert run(["export", str(path), "-f", fmt, "-o", str(out), "-q"]) == 0
    warned = [w for w in capsys.readouterr().err.splitlines() if "the suffix says" in w]
    if says is None:
        assert warned == []
    else:
        assert len(warned) == 1 and warned[0].startswith(f"shbake: warning: {out}: {says}")
    assert out.read_text() == quiet(export, cs, fmt)
