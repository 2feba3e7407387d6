"""``shbake import``: the exact inverse of each export, and files the engines write themselves.

* Round trips ``export → import`` for three, gltf, filament and babylon at
  several orders (the formats hold l <= 2: the bands they hold are compared)
  and, with ``frame=``, in several frames (mirrors included): 1e-12.
* cmgen's three ``sh.txt`` variants (radiance, ``-i`` irradiance,
  ``--sh-shader`` pre-scaled), written as ``outputSh`` prints them.
* Files written by three.js (``LightProbe.toJSON``, ``scene.toJSON`` with
  probes from ``fromArray`` and from ``LightProbeGenerator``) and by Babylon.js
  (``ConvertCubeMapToSphericalPolynomial``: its SphericalHarmonics and
  SphericalPolynomial objects, a ``.env`` manifest read back by ``GetEnvInfo``)
  are imported and compared with the engine's own evaluation
  (``getIrradianceAt``, Babylon's shader expression) at many normals; a glTF
  with intensity and rotation is compared with Babylon's glTF loader.
  Without Node or the npm packages of tests/js those tests skip.
* Bad files: one line ``FILE: ...`` and exit 3; bad options exit 2.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import warnings

import numpy as np
import pytest

from shbake.cli import main
from shbake.core.frames import frame_matrix
from shbake.core.lobe import cosine_lobe_factors, expand_bands
from shbake.core.models import reconstruct_directions
from shbake.errors import InputError, UsageError
from shbake.export import export
from shbake.export._common import in_frame, radiance_from_irradiance, sign_no_cs
from shbake.importers import (
    ImportNoteWarning,
    describe_foreign,
    import_bytes,
    import_file,
)
from shbake.io.coeffs import read_coeffs, write_coeffs
from tests.conftest import node_script, random_dirs
from tests.test_export import make_cs, quiet, rel

FORMATS = ("three", "gltf", "filament", "babylon")


def held(cs, order=None):
    """The bands a 9-coefficient format holds of ``cs``."""
    k = min(cs.order, 3) ** 2 if order is None else order * order
    return np.asarray(cs.irradiance)[:k], np.asarray(cs.radiance)[:k]


def imp(text, name, **kw):
    data = text if isinstance(text, bytes) else text.encode()
    with warnings.catch_warnings():
        warnings.simplefilter("error", ImportNoteWarning)
        return import_bytes(data, name, **kw)


# ------------------------------------------------------------------ round trips


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("order", [1, 2, 3, 5])
def test_round_trip(fmt, order):
    cs = make_cs(order, seed=10 * order + len(fmt))
    got = imp(quiet(export, cs, fmt), f"probe.{fmt}")
    e, lm = held(cs)
    assert got.order == min(order, 3)  # zero-padded bands come back as the order they were
    err_e, err_l = rel(got.irradiance, e), rel(got.radiance, lm)
    print(f"{fmt} order {order}: irradiance {err_e:.2g}, radiance {err_l:.2g} (max relative)")
    assert err_e < 1e-12 and err_l < 1e-12
    assert np.allclose(
        got.irradiance,
        expand_bands(cosine_lobe_factors(got.order))[:, None] * got.radiance,
        rtol=0,
        atol=1e-13,
    )
    src = got.source
    assert src["format"] == fmt and src["frame"] == {"three": "three", "babylon": "three"}.get(
        fmt, fmt
    )
    assert len(src["sha256"]) == 64 and src["file"] == f"probe.{fmt}" and src["import"]
    assert got.channels == ["R", "G", "B"] and got.settings == {}


def _gltf_doc(e_engine):
    return {
        "asset": {"version": "2.0"},
        "extensionsUsed": ["EXT_lights_image_based"],
        "extensions": {
            "EXT_lights_image_based": {
                "lights": [
                    {
                        "irradianceCoefficients": e_engine.tolist(),
                        "specularImageSize": 1,
                        "specularImages": [[0, 0, 0, 0, 0, 0]],
                    }
                ]
            }
        },
        "scenes": [{"extensions": {"EXT_lights_image_based": {"light": 0}}}],
        "scene": 0,
    }


def _three_doc(e_engine):
    sh = sign_no_cs(radiance_from_irradiance(e_engine))
    return {
        "metadata": {"type": "Object"},
        "object": {"type": "LightProbe", "sh": sh.ravel().tolist()},
    }


def _babylon_doc(e_engine):
    return {"harmonics": (e_engine / math.pi).tolist()}


@pytest.mark.parametrize("frame", ["shbake", "three", "blender", "skylibs", "pbrt-v3", "unreal"])
@pytest.mark.parametrize("build", [_gltf_doc, _three_doc, _babylon_doc])
def test_frame_option(frame, build):
    # A file whose coefficients are in `frame` (made with the exports' own in_frame), read with
    # frame=...: the inverse rotation, mirrors included.
    cs = make_cs(3, seed=3)
    doc = build(in_frame(np.asarray(cs.irradiance), frame))
    got = imp(json.dumps(doc), "f.json", frame=frame.upper().replace("-", "_"))
    assert rel(got.irradiance, cs.irradiance) < 1e-12
    assert got.source["frame"] == frame and got.source["frame_from"] == "--from-frame"
    assert np.array_equal(got.source["frame_matrix"], frame_matrix(frame))


def test_frame_given_for_a_shbake_file_warns():
    text = quiet(export, make_cs(3), "three")
    with pytest.warns(ImportNoteWarning, match="shbake wrote this file in the 'three' frame"):
        import_bytes(text.encode(), "p.json", frame="shbake")


# ------------------------------------------------------------------ glTF specifics


def _glb(doc: dict) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<II", len(js), 0x4E4F534A) + js
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def test_gltf_glb_intensity_rotation_and_scene_light():
    from shbake.core.rotation import quaternion_to_matrix, rotate_coeffs

    cs = make_cs(3, seed=8)
    doc = json.loads(quiet(export, cs, "gltf"))
    lights = doc["extensions"]["EXT_lights_image_based"]["lights"]
    base = np.array(lights[0]["irradianceCoefficients"])
    lights.insert(0, dict(lights[0], irradianceCoefficients=(2 * base).tolist()))
    doc["scenes"][0]["extensions"]["EXT_lights_image_based"]["light"] = 1
    q = np.array([0.1, -0.7, 0.3, 0.6])
    q /= np.linalg.norm(q)
    lights[1].update(intensity=1.5, rotation=q.tolist())
    want = rotate_coeffs(1.5 * base, quaternion_to_matrix([q[3], *q[:3]]))
    m = frame_matrix("gltf")
    with pytest.warns(ImportNoteWarning, match="EXT_lights_image_based light 0"):
        a = import_bytes(json.dumps(doc).encode(), "a.gltf")
    with pytest.warns(ImportNoteWarning):
        b = import_bytes(_glb(doc), "a.glb")
    assert np.array_equal(a.irradiance, b.irradiance)
    assert rel(rotate_coeffs(a.irradiance, m, allow_mirror=True), want) < 1e-12
    assert a.source["light"] == 1 and a.source["intensity"] == 1.5
    assert a.source["rotation"] == q.tolist()


# ------------------------------------------------------------------ Filament cmgen


def cmgen_sh_txt(sh: np.ndarray, flags: str) -> str:
    """cmgen's ``outputSh``: ``(r, g, b); // Llm<flags>``, std::fixed, setprecision 15, setw 18."""
    lines = []
    n = math.isqrt(sh.shape[0])
    for l in range(n):  # noqa: E741
        for m in range(-l, l + 1):
            r, g, b = sh[l * l + l + m]
            lines.append(f"({r:18.15f}, {g:18.15f}, {b:18.15f}); // L{l}{m}{flags}")
    return "\n".join(lines) + "\n"


def test_cmgen_radiance_and_irradiance_variants():
    cs = make_cs(5, seed=12)
    lm = np.asarray(cs.radiance)
    a = expand_bands(cosine_lobe_factors(5))[:, None]
    # cmgen --sh=5: radiance L_lm (CubemapSH::computeSH, irradiance=false)
    got = imp(cmgen_sh_txt(lm, ""), "sh.txt")
    assert got.order == 5 and got.source["variant"] == "radiance"
    assert np.abs(got.radiance - lm).max() < 1e-14
    assert np.abs(got.irradiance - a * lm).max() < 1e-14
    # cmgen --sh=5 -i: A_l L_lm / π (computeSH, irradiance=true); band 3 is 0 (A_3 = 0)
    got = imp(cmgen_sh_txt(a * lm / math.pi, ", irradiance"), "sh.txt")
    assert got.source["variant"] == "irradiance" and got.order == 5
    assert np.abs(got.irradiance - a * lm).max() < 1e-14
    keep = a[:, 0] != 0
    assert np.abs(got.radiance[keep] - lm[keep]).max() < 1e-13
    assert not np.any(got.radiance[9:16])  # radiance of band 3 is unknown: 0
    # --sh-shader: pre-scaled base (the export), read with the export's SUN comment skipped
    text = quiet(export, make_cs(3, seed=2), "filament")
    assert imp("// a comment\n\n" + text, "sh.txt").source["variant"] == "pre-scaled"


def test_cmgen_refusals():
    lm = make_cs(4, seed=1).radiance
    bad = cmgen_sh_txt(lm / math.pi, ", irradiance")  # band 3 not zero: not an irradiance
    with pytest.raises(InputError, match=r"sh.txt: irradiance band 3 is not zero"):
        imp(bad, "sh.txt")
    lines = cmgen_sh_txt(lm[:9], "").splitlines()
    for text, words in [
        ("\n".join(lines[:8]) + "\n", "8 SH lines"),
        (
            "\n".join(lines[:3] + [lines[4]] + lines[3:4] + lines[5:]),
            "line 4 is L2-2, expected L11",
        ),
        (lines[0].split("//")[0] + "\n", "line 1 has no '// L00' comment"),
        ("\n".join(lines[:1] + [lines[1] + ", irradiance"] + lines[2:]), "one quantity"),
        ("(1, 2); // L00\n", "line 1 is not a cmgen SH line"),
        ("(nan, 1, 2); // L00\n", "non-finite"),
        (cmgen_sh_txt(lm, ", irradiance, pre-scaled base"), "16 pre-scaled lines"),
    ]:
        with pytest.raises(InputError, match=words.replace("(", r"\(")):
            imp(text, "sh.txt")


# ------------------------------------------------------------------ three.js and Babylon details


def test_three_probes_sum_and_other_lights_are_reported():
    cs1, cs2 = make_cs(3, seed=1), make_cs(3, seed=2)
    p1 = json.loads(quiet(export, cs1, "three"))["object"]
    p2 = dict(json.loads(quiet(export, cs2, "three"))["object"], intensity=0.5)
    hidden = dict(p2, visible=False)
    scene = {
        "metadata": {"version": 4.7, "type": "Object", "generator": "Object3D.toJSON"},
        "object": {
            "type": "Scene",
            "children": [
                p1,
                {"type": "Group", "children": [p2, hidden]},
                {"type": "DirectionalLight", "name": "sun"},
            ],
        },
    }
    with pytest.warns(ImportNoteWarning, match="three.js DirectionalLight sun"):
        got = import_bytes(json.dumps(scene).encode(), "scene.json")
    want = np.asarray(cs1.irradiance) + 0.5 * np.asarray(cs2.irradiance)
    assert rel(got.irradiance, want) < 1e-12
    assert got.source["probes"] == 2 and got.source["intensity"] == [1, 0.5]
    assert got.source["not_imported"] == ["three.js DirectionalLight sun"]
    # SphericalHarmonics3.toArray() alone: only with --format three
    arr = json.dumps(p1["sh"])
    with pytest.raises(InputError, match="give --format three"):
        imp(arr, "a.json")
    assert rel(imp(arr, "a.json", fmt="three").irradiance, cs1.irradiance) < 1e-12


def test_babylon_forms():
    cs = make_cs(3, seed=6)
    data = json.loads(export(cs, "babylon"))
    e = np.asarray(cs.irradiance)
    poly = imp(json.dumps({"polynomial": data["polynomial"]}), "p.json")
    assert poly.source["from"] == "polynomial" and rel(poly.irradiance, e) < 1e-12
    rows = json.dumps(data["harmonics"])
    with pytest.raises(InputError, match="give --format babylon"):
        imp(rows, "r.json")
    assert rel(imp(rows, "r.json", fmt="babylon").irradiance, e) < 1e-12
    obj = {
        k: {"_x": r[0], "_y": r[1], "_z": r[2]}
        for k, r in zip(
            ("l00", "l1_1", "l10", "l11", "l2_2", "l2_1", "l20", "l21", "l22"),
            data["harmonics"],
            strict=True,
        )
    }
    assert rel(imp(json.dumps(dict(obj, preScaled=False)), "h.json").irradiance, e) < 1e-12
    env = (
        b"\x86\x16\x87\x96\xf6\xd6\x96\x36"
        + json.dumps({"version": 2, "irradiance": data["polynomial"]}).encode()
        + b"\x00payload"
    )
    got = imp(env, "x.env")
    assert got.source["from"] == ".env irradiance" and rel(got.irradiance, e) < 1e-12
    data["polynomial"]["x"] = [v * 1.01 for v in data["polynomial"]["x"]]
    with pytest.warns(ImportNoteWarning, match="'polynomial' does not match 'harmonics'"):
        import_bytes(json.dumps(data).encode(), "b.json")


# ------------------------------------------------------------------ engines under Node


def at(cs, normals, frame):
    """Our irradiance at the engine-frame normals ``n`` (our direction ``Mᵀ n``)."""
    return reconstruct_directions(cs.irradiance, np.asarray(normals) @ frame_matrix(frame))


def test_three_js_files(tmp_path, rng):
    d = random_dirs(rng, 2000)
    n3 = d @ frame_matrix("three").T
    probes = [
        {
            "sh": (
                rng.normal(size=27) * 0.2 + np.tile([1.0, 1.1, 1.2], 9) * (np.arange(27) < 3)
            ).tolist(),
            "intensity": 1.7,
        },
        {"sh": (rng.normal(size=27) * 0.1).tolist(), "intensity": 0.4},
    ]
    s = 8
    faces = [rng.integers(0, 256, size=s * s * 4).tolist() for _ in range(6)]
    out = node_script(
        "write_three_probe.mjs",
        {
            "probes": probes,
            "cube": {"size": s, "faces": faces},
            "hidden": {"sh": [5.0] * 27},
            "lights": True,
            "normals": n3.tolist(),
        },
        "three",
    )
    (tmp_path / "probe.json").write_text(json.dumps(out["probe"]))
    (tmp_path / "scene.json").write_text(json.dumps(out["scene"]))
    (tmp_path / "sh.json").write_text(json.dumps(out["array"]))
    one = import_file(str(tmp_path / "probe.json"))
    err1 = rel(at(one, n3, "three"), out["irradiance_probe"])
    with pytest.warns(ImportNoteWarning, match="DirectionalLight.*AmbientLight"):
        scene = import_file(str(tmp_path / "scene.json"))
    err2 = rel(at(scene, n3, "three"), out["irradiance_scene"])
    arr = import_file(str(tmp_path / "sh.json"), fmt="three")
    print(
        f"three.js LightProbe.toJSON vs getIrradianceAt: {err1:.2g}; scene.toJSON (2 probes, "
        f"LightProbeGenerator, hidden probe, lights) vs WebGLLights probe sum: {err2:.2g}"
    )
    assert err1 < 1e-5 and err2 < 1e-5  # three's 6-digit constants (A_l Y_lm) in getIrradianceAt
    assert scene.source["probes"] == 3 and len(scene.source["not_imported"]) == 2
    assert rel(arr.irradiance * 1.7, one.irradiance) < 1e-12  # toArray holds no intensity


def test_babylon_files(tmp_path, rng):
    d = random_dirs(rng, 2000)
    nb = d @ frame_matrix("three").T
    s = 8
    faces = [(rng.random(s * s * 4) * 3.0).tolist() for _ in range(6)]
    out = node_script(
        "write_babylon_sh.mjs",
        {"cube": {"size": s, "faces": faces}, "normals": nb.tolist()},
        "@babylonjs/core",
    )
    files = {
        "harmonics.json": json.dumps(out["harmonics"]).encode(),
        "prescaled.json": json.dumps(out["prescaled"]).encode(),
        "polynomial.json": json.dumps(out["polynomial"]).encode(),
        "probe.env": base64.b64decode(out["env"]),
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "rows.json").write_text(json.dumps(out["rows"]))
    errs = {}
    for name, render in [
        ("harmonics.json", "render_harmonics"),
        ("prescaled.json", "render_harmonics"),
        ("rows.json", "render_harmonics"),
        ("polynomial.json", "render_env"),
        ("probe.env", "render_env"),
    ]:
        fmt = "babylon" if name == "rows.json" else None
        cs = import_file(str(tmp_path / name), fmt=fmt)
        assert cs.source["format"] == "babylon"
        errs[name] = rel(at(cs, nb, "three") / math.pi, out[render])
    print("Babylon files vs Babylon's shader expression:", {k: f"{v:.2g}" for k, v in errs.items()})
    for name in ("harmonics.json", "prescaled.json", "rows.json"):
        assert errs[name] < 1e-12
    # A polynomial is rendered through FromPolynomial's 6-digit constants; ours are exact.
    assert errs["polynomial.json"] < 1e-5 and errs["probe.env"] < 1e-5


def test_gltf_read_by_babylon_loader(rng):
    # Babylon's glTF loader (the extension's reference) in its default left-handed scene: the
    # shader evaluates the SH at reflectionMatrix * normalW, normalW being the glTF normal through
    # the loader's __root__ node; the import's environment, in glTF's frame, evaluated at normalW
    # must match: the rotation is applied in the same sense, the intensity once.
    cs = make_cs(3, seed=44)
    doc = json.loads(quiet(export, cs, "gltf"))
    doc["nodes"] = [{"name": "content"}]  # the loader makes its __root__ node for nodes only
    doc["scenes"][0]["nodes"] = [0]
    light = doc["extensions"]["EXT_lights_image_based"]["lights"][0]
    axis = np.array([0.3, 0.8, -0.5]) / np.linalg.norm([0.3, 0.8, -0.5])
    light.update(intensity=2.0, rotation=[*(math.sin(0.35) * axis), math.cos(0.35)])
    text = json.dumps(doc)
    n = random_dirs(rng, 1000)
    out = node_script(
        "read_gltf_ibl.mjs",
        {"gltf": text, "normals": n.tolist()},
        "@babylonjs/core",
        "@babylonjs/loaders",
    )
    got = imp(text, "ibl.gltf")
    world = np.array(out["world_normals"])
    err = rel(at(got, world, "gltf") / math.pi, out["diffuse"])
    print(f"Babylon glTF loader (rotation, intensity 2) vs import: {err:.2g}; level {out['level']}")
    assert err < 1e-6  # Babylon's matrices are float32
    assert out["level"] == 2.0  # Babylon's shader multiplies by the level once more


# ------------------------------------------------------------------ the command


def run(capfd, *args):
    capfd.readouterr()
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out, err = capfd.readouterr()
    return e.value.code, out, err


def one_line(res, code, *words):
    rc, out, err = res
    assert rc == code, (rc, out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("shbake: error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def test_cli_import(tmp_path, capfd):
    cs = make_cs(4, seed=9)
    src = tmp_path / "probe.json"
    src.write_text(quiet(export, cs, "three"))
    out = tmp_path / "c.json"
    rc, stdout, err = run(capfd, "import", src, "-o", out)
    assert rc == 0 and stdout == "", err
    assert "imported probe.json as three (frame three): order 3" in err
    back = read_coeffs(str(out))
    assert rel(back.irradiance, cs.irradiance[:9]) < 1e-12
    assert back.source["format"] == "three" and back.source["file"] == "probe.json"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # atomic, no temporary
    # --from-frame names the frame the file is in; --frame, its earlier spelling, still works
    made = {}
    for spelling in ("--from-frame", "--frame"):
        rc, stdout, _ = run(capfd, "import", src, "--format", "THREE", spelling, "Three", "-q")
        assert rc == 0
        made[spelling] = json.loads(stdout)
        assert made[spelling]["source"]["frame"] == "three"
        assert made[spelling]["source"]["frame_from"] != "format default"
    assert made["--from-frame"] == made["--frame"]
    rc, stdout, _ = run(capfd, "import", src, "--from-frame", "shbake", "-q")  # another frame
    assert rc == 0 and json.loads(stdout)["irradiance"] != made["--frame"]["irradiance"]
    # the imported file works with the other commands
    rc, stdout, err = run(capfd, "export", out, "-f", "gltf", "-o", tmp_path / "p.gltf")
    assert rc == 0, err
    assert rel(import_file(str(tmp_path / "p.gltf")).irradiance, cs.irradiance[:9]) < 1e-12


def test_cli_errors(tmp_path, capfd):
    good = tmp_path / "probe.json"
    good.write_text(quiet(export, make_cs(3), "three"))
    coeffs = tmp_path / "coeffs.json"
    write_coeffs(make_cs(3), str(coeffs))
    probe = json.loads(good.read_text())

    def file(name, content):
        p = tmp_path / name
        (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
        return p

    cases = [
        (tmp_path / "missing.json", "missing.json: no such file"),
        (file("empty.json", ""), "empty.json: the file is empty"),
        (file("bin.dat", b"\x00\xff\x10binary"), "bin.dat: not a text file"),
        (file("junk.json", "{not json"), "junk.json: not valid JSON"),
        (file("other.json", '{"hello": 1}'), "other.json: not a file shbake imports"),
        (coeffs, "coeffs.json: already a shbake coeffs.json"),
        (
            file(
                "mesh.json",
                json.dumps({"metadata": {"type": "Object"}, "object": {"type": "Mesh"}}),
            ),
            "mesh.json: a three.js Mesh (Object JSON) without a LightProbe",
        ),
        (
            file("bad_sh.json", json.dumps(dict(probe, object=dict(probe["object"], sh=[1] * 26)))),
            "bad_sh.json: LightProbe 0 'sh' must be 27 numbers, got 26 numbers",
        ),
        (
            file("nan.json", good.read_text().replace('"intensity": 1', '"intensity": NaN')),
            "nan.json: holds NaN",
        ),
        (
            file("no_ibl.gltf", json.dumps({"asset": {"version": "2.0"}})),
            "no_ibl.gltf: a glTF asset without an EXT_lights_image_based light",
        ),
        (file("other.gltf", '{"hello": 1}'), "other.gltf: not a glTF asset"),
        (
            file("rows.gltf", json.dumps(_gltf_doc(np.zeros((5, 3))))),
            "rows.gltf: light 0 'irradianceCoefficients' has 5 rows",
        ),
        (
            file("cut.glb", b"glTF" + struct.pack("<III", 2, 100, 50) + b"JSON"),
            "cut.glb: a binary glTF (.glb) cut short",
        ),
        (file("sh.txt", "hello\n"), "sh.txt: line 1 is not a cmgen SH line"),
        (
            file("unity.json", quiet(export, make_cs(3), "unity")),
            "unity.json: shbake's `export --format unity` output",
        ),
        (file("bad.env", b"\x86\x16\x87\x96\xf6\xd6\x96\x36{}"), "bad.env: a Babylon .env file"),
    ]
    for path, words in cases:
        one_line(run(capfd, "import", path, "-o", tmp_path / "out.json"), 3, words)
    assert not (tmp_path / "out.json").exists()
    one_line(run(capfd, "import", good, "--format", "gltf"), 3, "probe.json: not a glTF asset")
    one_line(run(capfd, "import", good, "--format", "filament"), 3, "a JSON file, not a cmgen")
    one_line(run(capfd, "import", good, "--from-frame", "nowhere"), 2, "'--from-frame'", "'three'")
    one_line(run(capfd, "import", good, "--frame", "nowhere"), 2, "'nowhere' is not one of")
    one_line(
        run(capfd, "import", good, "--from-frame", "three", "--frame", "gltf"),
        2,
        "give --from-frame once (--frame is its earlier spelling)",
    )
    one_line(run(capfd, "import", good, "--format", "unity"), 2, "--format")
    one_line(run(capfd, "import", good, "-o", tmp_path / "no" / "x.json"), 5)


def test_cli_stdin_and_quaternion(tmp_path, capfd, monkeypatch):
    import io

    doc = json.loads(quiet(export, make_cs(3, seed=5), "gltf"))
    doc["extensions"]["EXT_lights_image_based"]["lights"][0]["rotation"] = [0, 0.6, 0, 0.7]
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(doc)))
    rc, stdout, err = run(capfd, "import", "-")
    assert rc == 0 and "'rotation' is not a unit quaternion" in err
    assert json.loads(stdout)["source"]["file"] == "stdin"


def test_cmgen_progress_lines():
    sh = make_cs(3, seed=3).radiance
    log = "Decoding image...\nConverting equirectangular image... \nSpherical harmonics...\n"
    got = imp(log + cmgen_sh_txt(sh, ""), "sh.txt")
    assert np.abs(got.radiance - sh).max() < 1e-14
    with pytest.warns(ImportNoteWarning, match="--no-mirror"):
        import_bytes(("Skipped mirroring.\n" + cmgen_sh_txt(sh, "")).encode(), "sh.txt")


def test_library_errors():
    with pytest.raises(UsageError, match="unknown import format"):
        import_bytes(b"{}", "x", fmt="godot")
    with pytest.raises(UsageError, match="--from-frame"):
        import_bytes(b"{}", "x", frame="nowhere")


# ------------------------------------------------------------------ describe_foreign


def test_describe_foreign():
    cs = make_cs(3)
    hint = "convert it with `shbake import FILE -o coeffs.json`"
    three = json.loads(quiet(export, cs, "three"))
    assert describe_foreign(three) == f"looks like a three.js LightProbe; {hint}"
    assert describe_foreign(json.loads(export(cs, "gltf"))).startswith("looks like a glTF asset")
    assert describe_foreign(json.loads(export(cs, "babylon"))).endswith(hint)
    assert "cannot be imported" in describe_foreign(json.loads(quiet(export, cs, "unity")))
    assert "without a LightProbe" in describe_foreign({"metadata": {}, "object": {"type": "Mesh"}})
    scene = {
        "metadata": {"type": "Object"},
        "object": {"type": "Scene", "children": [three["object"]]},
    }
    assert (
        describe_foreign(scene)
        == f"looks like a three.js Scene (Object JSON) with 1 LightProbe; {hint}"
    )
    assert describe_foreign({"schema": "shbake.coeffs/2"}) is None
    for junk in [
        {},
        {"a": 1},
        [],
        [1, 2],
        "text",
        3,
        None,
        {"asset": 1},
        {"object": {"children": 5}},
        {"metadata": {}, "object": {"type": "Group", "children": [1, None, {"visible": 0}]}},
        {"harmonics": 3},
        {"irradiance": {"x": 1}},
        {"generator": 5},
    ]:
        desc = describe_foreign(junk)
        assert desc is None or desc.startswith("looks like ")
