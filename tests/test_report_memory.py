"""shbake report in bounded memory: a map read a block of rows at a time gives the same report.

A lat-long map whose whole study would exceed the memory limit is never decoded
(shbake.report's ``_Streamed``): its levels are projected and downsampled block by
block (``downsample_latlong_rows``), the truth summed block by block, the lights'
bright texels found in a second pass.  Here a tiny ``memory_limit`` forces that
path on small generated maps, and every figure must equal the whole-map study's to
rounding (1e-12 relative); the downsampled levels must equal an independent
projection of an independent downsample.  The 16K figures (peak RSS, time) are a
benchmark: ``benchmarks/bench_huge.py``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import sun_sky

import shbake.report as report_mod
from shbake.core.layouts import latlong_row_solid_angles
from shbake.core.lobe import radiance_to_irradiance
from shbake.core.projection import project_latlong
from shbake.core.resample import downsample_latlong, downsample_latlong_rows
from shbake.errors import NumericalError, UsageError
from shbake.io.images import read_image, write_image
from shbake.report import CELL_FIGURES, study, write_report
from shbake.source import EnvMap

TOL = 1e-12
#: Error figures are fractions of the mean irradiance: an absolute 1e-14 of it is rounding
#: (the truth's blocks round differently, ~1e-15 of E, and an error of 1e-4 magnifies it).
ABS = 1e-14
#: The lights' predicted bound takes the residual's ∫Y² as the map's minus the removed
#: texels': a cancellation that magnifies the rounding of the moments (measured 4e-12).
LIGHT_BOUND_TOL = 1e-10
#: per_normal_max_relative_error divides by the local E_true, ~1% of the mean in the dark
#: directions: the same rounding, a hundred times larger relative to it.
PER_NORMAL_TOL = 1e-10


def _tol(k: str, light: bool = False) -> float:
    """The relative tolerance of figure ``k`` (of an SH + lights cell when ``light``)."""
    if k == "per_normal_max_relative_error":
        return PER_NORMAL_TOL
    if light and k.startswith("predicted"):
        return LIGHT_BOUND_TOL
    return TOL


ORDERS = list(range(1, 10))
GRID = (32, 16)


def close(a, b, tol=TOL) -> bool:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    scale = max(float(np.max(np.abs(b))), 1e-300)
    return bool(np.max(np.abs(a - b)) <= tol * scale)


# --------------------------------------------------------------------------- the downsample


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64])
@pytest.mark.parametrize("block", [2, 6, 16, 64])
def test_downsample_rows_equal_the_whole_plane_bit_for_bit(dtype, block, rng):
    h, w = 64, 96
    p = (rng.random((h, w)) * 4 - 0.5).astype(dtype)
    om = latlong_row_solid_angles(w, h)
    got = np.concatenate(
        [downsample_latlong_rows(p[y : y + block], om[y : y + block]) for y in range(0, h, block)]
    )
    assert got.dtype == np.float64 and got.shape == (h // 2, w // 2)
    assert np.array_equal(got, downsample_latlong(p))


def test_downsample_rows_keep_the_power_and_are_the_solid_angle_mean(rng):
    h, w = 32, 64
    p = rng.random((h, w)) * 10
    p[5, 7] = 1e5  # a sun in one texel keeps its power
    om = latlong_row_solid_angles(w, h)
    om2 = latlong_row_solid_angles(w // 2, h // 2)
    q = downsample_latlong_rows(p[8:16], om[8:16])  # rows 4..7 of the coarse map
    # each coarse texel: Σ L ΔΩ over its four fine texels / its own (coarse grid) solid angle
    for i in range(4):
        for j in (0, 3, 31):
            fine = p[8 + 2 * i : 10 + 2 * i, 2 * j : 2 * j + 2] * om[8 + 2 * i : 10 + 2 * i, None]
            assert q[i, j] == pytest.approx(fine.sum() / om2[4 + i], rel=1e-13)
    whole = downsample_latlong_rows(p, om)
    assert (whole * om2[:, None]).sum() == pytest.approx((p * om[:, None]).sum(), rel=1e-13)


def test_downsample_rows_refuse_what_does_not_fit():
    om = latlong_row_solid_angles(8, 4)
    with pytest.raises(ValueError, match="even"):
        downsample_latlong_rows(np.ones((3, 8)), om[:3])
    with pytest.raises(ValueError, match="even"):
        downsample_latlong_rows(np.ones((2, 7)), om[:2])
    with pytest.raises(ValueError, match="solid angles"):
        downsample_latlong_rows(np.ones((2, 8)), om)


# --------------------------------------------------------------------------- the study


def _sky(w: int, h: int) -> np.ndarray:
    img = sun_sky(w, h, radius_deg=3.0, ratio=10.0)
    img[h - 3, 5, 1] = -0.05  # a few negative texels (lossy compression): kept and counted
    img[2, w // 3, 0] = -0.02
    return img.astype(np.float32)


@pytest.fixture(scope="module")
def sky512(tmp_path_factory):
    """A 512×256 float RGB sky with a sun (1.5 MiB decoded)."""
    p = str(tmp_path_factory.mktemp("memory") / "sky512.exr")
    write_image(p, _sky(512, 256), envmap="latlong")
    return p


@pytest.fixture(scope="module")
def whole(sky512):
    return study(sky512, orders=ORDERS, normals=GRID, repeats=1)


@pytest.fixture(scope="module")
def all_streamed(sky512):
    """64K: 1-MiB blocks (2 of them) and every level streamed."""
    return study(sky512, orders=ORDERS, normals=GRID, repeats=1, memory_limit="64K")


@pytest.fixture(scope="module")
def held(sky512):
    """2M: the 512 and 256 levels streamed, 128×64 held whole (1/8 of 2 MiB) and 64×32 from it."""
    return study(sky512, orders=ORDERS, normals=GRID, repeats=2, memory_limit="2M")


def _same_report(a, b, tol=TOL) -> None:
    assert [(x["width"], x["height"]) for x in a.levels] == [
        (x["width"], x["height"]) for x in b.levels
    ]
    assert a.truth["method"] == b.truth["method"]
    assert close(a.truth_values, b.truth_values, tol)
    assert len(a.cells) == len(b.cells)
    for x, y in zip(a.cells, b.cells, strict=True):
        assert (x.order, x.level, x.alias_of) == (y.order, y.level, y.alias_of)
        for k in CELL_FIGURES:
            want = getattr(y, k)
            assert getattr(x, k) == pytest.approx(want, rel=_tol(k), abs=ABS), (x.label, k)
    for key, e in b.irradiance_coeffs.items():
        assert close(a.irradiance_coeffs[key], e, tol), key
    assert len(a.light_cells) == len(b.light_cells)
    for x, y in zip(a.light_cells, b.light_cells, strict=True):
        assert (x.order, x.lights, x.stored_numbers) == (y.order, y.lights, y.stored_numbers)
        for k in CELL_FIGURES:
            want = getattr(y, k)
            assert getattr(x, k) == pytest.approx(want, rel=_tol(k, True), abs=ABS), (x.label, k)
        assert x.predicted_without_lights == pytest.approx(
            y.predicted_without_lights, rel=LIGHT_BOUND_TOL
        )
        assert x.threshold == pytest.approx(y.threshold, rel=tol)
        for la, lb in zip(x.light_records, y.light_records, strict=True):
            assert la.keys() == lb.keys()
            for k, v in lb.items():
                if isinstance(v, str):
                    assert la[k] == v
                else:
                    assert np.allclose(la[k], v, rtol=TOL, atol=0), (x.label, k)
    for n, e in b.light_values.items():
        assert close(a.light_values[n], e, tol), n
    assert [(m["name"], m["lights"], m["stored_numbers"]) for m in a.models] == [
        (m["name"], m["lights"], m["stored_numbers"]) for m in b.models
    ]
    for x, y in zip(a.models, b.models, strict=True):
        for k in ("relative_rms_error", "relative_max_error", "per_normal_max_relative_error"):
            assert x[k] == pytest.approx(y[k], rel=_tol(k), abs=ABS), (x["label"], k)
    assert close(a.source_panel, b.source_panel, tol)
    assert a.source["negative_texels"] == b.source["negative_texels"] == 2
    for k in ("width", "height", "channels", "pixel_type", "file_size", "compression"):
        assert a.source[k] == b.source[k]


def test_the_whole_map_is_studied_whole_under_the_default_limit(whole):
    assert whole.reading["mode"] == "whole"
    assert not any(lv["streamed"] for lv in whole.levels)
    assert len(whole.levels) == 4  # 512, 256, 128, 64 wide
    assert any(c.lights for c in whole.light_cells)  # the sun: the light rows are compared


@pytest.mark.parametrize("which", ["all_streamed", "held"])
def test_read_in_blocks_equals_the_whole_map_study(which, whole, request):
    rep = request.getfixturevalue(which)
    assert rep.reading["mode"] == "blocks"
    assert rep.reading["block_rows"] < 256  # more than one block
    _same_report(rep, whole)


def test_which_levels_are_streamed_and_held(all_streamed, held):
    assert [lv["streamed"] for lv in all_streamed.levels] == [True] * 4
    assert all_streamed.reading["held_levels"] == []
    assert [lv["streamed"] for lv in held.levels] == [True, True, False, False]
    assert held.reading["streamed_levels"] == ["512×256", "256×128"]
    assert held.reading["held_levels"] == ["128×64", "64×32"]
    # blocks hold whole coarse rows of every streamed step (4 = 2² full-map rows)
    assert held.reading["block_rows"] % 4 == 0 and all_streamed.reading["block_rows"] % 8 == 0


def test_downsampled_levels_are_an_independent_projection_of_the_downsample(sky512, held):
    planes = read_image(sky512).planes
    for k in range(1, 4):
        planes = [downsample_latlong(p) for p in planes]
        for n in (2, 5):
            e_lm = radiance_to_irradiance(project_latlong(planes, n))
            assert close(held.irradiance_coeffs[(n, k)], e_lm, 1e-13), (n, k)


def test_times_add_up_in_blocks(held):
    for c in held.cells:
        assert c.time_s == pytest.approx(c.decode_s + c.downsample_s + c.project_s)
        assert (c.downsample_s == 0) == (c.level == 0)
        assert len(c.round_times_s) == 2
    for c in held.light_cells:
        assert c.time_s == pytest.approx(c.decode_s + c.project_s + c.extract_s)
        assert c.extract_s >= held.reading["bright_pass_s"] > 0
    steps = [lv["downsample_step_s"] for lv in held.levels]
    assert steps[0] == 0 and all(s > 0 for s in steps[1:])


def test_the_map_is_never_decoded_whole(sky512, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("decoded whole")

    monkeypatch.setattr(EnvMap, "load", refuse)
    monkeypatch.setattr(report_mod, "read_image", refuse)
    rep = study(sky512, orders=[1, 3], normals=GRID, repeats=1, memory_limit="64K")
    assert rep.reading["mode"] == "blocks"


def test_the_report_says_it_was_read_in_blocks(all_streamed, whole, tmp_path):
    paths = write_report(all_streamed, str(tmp_path / "blocks"))
    data = json.loads(open(paths["json"], encoding="utf-8").read())
    assert data["reading"]["mode"] == "blocks"
    assert data["reading"]["memory_limit"] == 64 << 10
    assert [lv["streamed"] for lv in data["levels"]] == [True] * 4
    for key in ("index", "html"):
        text = open(paths[key], encoding="utf-8").read()
        assert "read a block of rows at a time" in text
    plain = write_report(whole, str(tmp_path / "whole"))
    assert "read a block of rows at a time" not in open(plain["index"], encoding="utf-8").read()
    assert json.loads(open(plain["json"], encoding="utf-8").read())["reading"]["mode"] == "whole"


@pytest.mark.parametrize("limit,mode", [("8M", "blocks"), ("16M", "whole")])
def test_blocks_when_the_whole_study_would_not_fit(sky512, limit, mode):
    # 1.5 MiB decoded: under half of either limit (project would decode it), but its whole
    # study (WHOLE_PATH_FACTOR = 8 × the decode, 12 MiB) fits 16M only
    rep = study(sky512, orders=[2], normals=GRID, repeats=1, memory_limit=limit, lights=False)
    assert rep.reading["mode"] == mode


def test_nonfinite_texels_are_refused_in_blocks(tmp_path):
    img = _sky(256, 128)
    img[100, 3, 2] = np.nan
    p = str(tmp_path / "nan.exr")
    write_image(p, img, envmap="latlong")
    for limit in (None, "64K"):
        with pytest.raises(NumericalError, match="NaN or Inf"):
            study(p, orders=[1], normals=GRID, repeats=1, memory_limit=limit)


def test_a_bad_memory_limit_is_a_usage_error(sky512):
    with pytest.raises(UsageError, match="memory limit"):
        study(sky512, orders=[1], normals=GRID, repeats=1, memory_limit="lots")


def test_cube_maps_over_the_limit_are_studied_whole_and_say_so(tmp_path):
    from shbake.core.layouts import assemble_cube, cube_face_directions

    s = 32
    d = cube_face_directions(s, "cube-strip")
    up = np.maximum(d[..., 1], 0.0)
    faces = np.stack([0.5 + up, 0.4 + 0.5 * up, 0.3 + 0.2 * up], axis=-1)  # (6, s, s, 3)
    p = str(tmp_path / "strip.exr")
    write_image(p, assemble_cube(faces.astype(np.float32), "cube-strip"), envmap="cube")
    rep = study(p, orders=[1, 2], normals=(16, 8), repeats=1, memory_limit="64K")
    assert rep.reading["mode"] == "whole" and rep.reading["over_memory_limit"]
    assert any("decoded whole" in n for n in rep.notes)
    assert math.isfinite(rep.cell(2).relative_rms_error)
