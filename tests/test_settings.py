"""The settings schema: one table, round trips, validation, and the sections every command keeps.

Truths: the settings section a bake writes (read back from the file), the
bytes of files written before and after a command, batch's own skip log.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import asset
from hypothesis import given, settings
from hypothesis import strategies as st

from shbake.conventions import DEFAULT_TOLERANCE, LAYOUTS, WINDOW_CHOICES
from shbake.errors import InputError, UsageError
from shbake.io.coeffs import SECTIONS, read_coeffs
from shbake.settings import OPTIONS, BakeSettings, MapSize, parse_map_size, split_options


def _settings_strategy():
    window = st.sampled_from(WINDOW_CHOICES)
    return st.builds(
        lambda order, res, io, ws, win, width, layout, layer, part, level, nf, neg, tol: {
            "order": order,
            "resolution": res,
            "irradiance_only": io,
            "working_space": ws,
            "window": win,
            "window_width": width if win in ("hann", "lanczos", "gauss") else None,
            "layout": layout,
            "layer": layer,
            "part": part,
            "level": level,
            "nonfinite": nf,
            "negative": neg,
            # a tolerance that does nothing is refused: only with an automatic mode
            "tolerance": tol if "auto" in (order, res) else None,
        },
        st.one_of(st.integers(1, 16), st.just("auto")),
        st.sampled_from(["full", "auto"]),
        st.booleans(),
        st.sampled_from([None, "ACEScg", "sRGB"]),
        window,
        st.floats(0.5, 40, allow_nan=False),
        st.sampled_from(LAYOUTS),
        st.sampled_from([None, "diffuse", "a.b"]),
        st.one_of(st.none(), st.integers(0, 5), st.sampled_from(["beauty", "3"])),
        st.one_of(st.none(), st.integers(0, 6)),
        st.sampled_from(["error", "zero", "clamp"]),
        st.sampled_from(["keep", "clamp"]),
        st.one_of(st.none(), st.floats(1e-4, 0.5, allow_nan=False)),
    )


@given(_settings_strategy())
@settings(max_examples=300, deadline=None)
def test_record_round_trip(options):
    s = BakeSettings.from_mapping(options)
    # through JSON, as a coeffs.json holds it
    rec = json.loads(json.dumps(s.record()))
    assert BakeSettings.from_record(rec) == s.recorded(s.read.layout)
    assert BakeSettings.from_mapping(s.as_mapping()) == s
    # canonical values: the tolerance exists exactly when an automatic mode uses it
    auto = s.order == "auto" or s.resolution == "auto"
    assert (s.tolerance is not None) == auto
    if auto and options["tolerance"] is None:
        assert s.tolerance == DEFAULT_TOLERANCE
    assert s.read.level != 0 and (s.read.part is None or s.read.part != "3")


def test_every_option_is_one_row_with_a_parser_and_help():
    names = [o.name for o in OPTIONS]
    assert len(names) == len(set(names))
    for o in OPTIONS:
        assert o.help and o.group in ("bake", "read", "pixels", "output")
        assert o.parse(o.default) == o.default or o.default is None
    fields = set(BakeSettings().as_mapping())
    assert fields == {o.name for o in OPTIONS if o.group != "output"}


@pytest.mark.parametrize(
    "options, message",
    [
        ({"order": 0}, "--order"),
        ({"order": 17}, "--order"),
        ({"order": True}, "--order"),
        ({"tolerance": -1}, "--tolerance"),
        ({"window": "hann"}, "needs --window-width"),
        ({"window_width": 3}, "--window-width needs"),
        ({"layout": "sphere"}, "--layout"),
        ({"nonfinite": "ignore"}, "--nonfinite"),
        ({"colour": 1}, "unknown option"),
        ({"memory_limit": "lots"}, "--memory-limit"),
        ({"level": -1}, "--level"),
        ({"order": "auto", "tolerance": 1}, "did you mean 1%"),
        ({"order": "auto", "tolerance": "20"}, "did you mean 20%"),
        # a percentage is not a bare number: no "did you mean 150%?", the reason instead
        (
            {"order": "auto", "tolerance": "150%"},
            r"--tolerance: a tolerance of 150% is 1 or more of the mean and must be below 100%$",
        ),
        ({"order": "auto", "tolerance": " 100% "}, "a tolerance of 100% is 1 or more"),
        ({"order": 3, "tolerance": 0.01}, "would do nothing"),
        ({"lights": 2, "light_threshold": -1}, "--light-threshold"),
    ],
)
def test_validation_names_the_option(options, message):
    with pytest.raises(UsageError, match=message):
        BakeSettings.from_mapping(options, "job 7")
    with pytest.raises(UsageError, match="job 7"):
        BakeSettings.from_mapping(options, "job 7")


def test_from_record_rejects_a_bad_section_as_bad_input():
    with pytest.raises(InputError, match="c.json: settings: --order"):
        BakeSettings.from_record({"order": "many"}, "c.json")
    with pytest.raises(InputError):
        BakeSettings.from_record({"future_option": 1}, "c.json")
    # a newer version's key is ignored when reading leniently (verify, render)
    s = BakeSettings.from_record({"order": 4, "future_option": 1}, "c.json", strict=False)
    assert s.order == 4


def test_map_sizes_parse_one_way():
    assert parse_map_size("64x32") == MapSize(64, 32)
    assert parse_map_size("64×32") == parse_map_size([64, 32]) == MapSize(64, 32)
    assert parse_map_size("cube:16") == parse_map_size({"cube": 16}) == MapSize(cube=16)
    assert parse_map_size(None) is None and parse_map_size("none") is None
    for bad in ("64", "cube:", "0x3", {"w": 1}):
        with pytest.raises(ValueError):
            parse_map_size(bad)
    s, o = split_options({"order": 4, "irradiance-map": "8x4", "half": True})
    assert s.order == 4 and o.irradiance_map == MapSize(8, 4) and o.half


def test_project_records_exactly_its_settings(tmp_path):
    from shbake.pipeline import project_file

    s = BakeSettings.from_mapping(
        {"order": 5, "window": "gauss", "window_width": 4, "negative": "clamp", "level": 0}
    )
    res = project_file(asset("sky_latlong.exr"), s)
    assert res.coeffs.settings == s.record("latlong")
    assert BakeSettings.from_record(res.coeffs.settings) == s.recorded("latlong")
    # the keyword form is the same bake
    res2 = project_file(
        asset("sky_latlong.exr"), 5, window="gauss", window_width=4, negative="clamp"
    )
    assert res2.coeffs.settings == res.coeffs.settings
    assert (res2.coeffs.radiance == res.coeffs.radiance).all()


def _run(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "shbake", *args], capture_output=True, text=True, **kw
    )


def test_every_section_survives_rotate_render_export_and_batch(tmp_path):
    """A file holding every section a command writes goes through the other commands intact."""
    src = asset("sky_latlong.exr")
    c = tmp_path / "c.json"
    r = _run(
        "project", src, "-o", str(c), "--order", "auto", "--resolution", "auto",
        "--window", "auto", "--verify", "-q",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    d = json.loads(c.read_text())
    d["from_the_future"] = {"kept": True}  # a newer version's section
    c.write_text(json.dumps(d))
    written = set(d) & set(SECTIONS)
    assert {"prediction", "resolution", "verify", "window", "stats"} <= written
    rot = tmp_path / "r.json"
    r = _run("rotate", str(c), "--yaw", "90", "-o", str(rot))
    assert r.returncode == 0, r.stderr
    assert "from_the_future" in r.stderr  # said, not silently kept or dropped
    d2 = json.loads(rot.read_text())
    assert set(d2) == set(d) | {"rotation"}
    for k in written | {"from_the_future"}:
        if k == "ringing":  # the minimum's direction turns with the coefficients (yaw 90°)
            x, y, z = d[k]["direction"]
            np.testing.assert_allclose(d2[k]["direction"], [z, y, -x], atol=1e-15)
            assert {**d2[k], "direction": None} == {**d[k], "direction": None}
            continue
        assert d2[k] == d[k], k
    # and again, composing: every section still there
    r = _run("rotate", str(rot), "--yaw", "-90", "-o", str(tmp_path / "r2.json"))
    assert r.returncode == 0 and set(json.loads((tmp_path / "r2.json").read_text())) == set(d2)
    r = _run("render-irradiance", str(rot), "-o", str(tmp_path / "e.exr"), "--width", "16")
    assert r.returncode == 0 and "unknown" not in r.stderr, r.stderr
    r = _run("export", str(rot), "--format", "three", "-o", str(tmp_path / "p.json"))
    assert r.returncode == 0 and "unknown" not in r.stderr, r.stderr
    cs = read_coeffs(str(rot))
    assert cs.extra["from_the_future"] == {"kept": True}


def test_batch_skips_exactly_when_input_and_settings_are_unchanged(tmp_path):
    import shutil

    from shbake.batch import bake

    hdr = tmp_path / "in"
    hdr.mkdir()
    shutil.copy(asset("sky_latlong.exr"), hdr / "sky.exr")
    out = tmp_path / "out"
    first = bake(str(hdr / "sky.exr"), str(out), order=4, window="auto")
    assert first.status == "ok"
    same = bake(str(hdr / "sky.exr"), str(out), order=4, window="auto")
    assert same.status == "skipped"
    # settings given differently but equal after parsing: still skipped
    same2 = bake(str(hdr / "sky.exr"), str(out), order="4", window="auto", window_width=None,
                 memory_limit="512M", layout=None)  # fmt: skip
    assert same2.status == "skipped", same2.reason
    # a requested layout equal to the detected one: skipped; another: redone
    assert bake(str(hdr / "sky.exr"), str(out), order=4, window="auto",
                layout="latlong").status == "skipped"  # fmt: skip
    for change in ({"order": 5}, {"window": "none"}, {"negative": "clamp"}, {"tolerance": 0.02,
                   "order": "auto"}):  # fmt: skip
        opts = {"order": 4, "window": "auto", **change}
        res = bake(str(hdr / "sky.exr"), str(out), **opts)
        assert res.status == "ok" and "settings changed" in res.reason, (change, res.reason)
        back = bake(str(hdr / "sky.exr"), str(out), order=4, window="auto")
        assert back.status == "ok"
    # the input changes: redone
    shutil.copy(asset("soft_latlong.exr"), hdr / "sky.exr")
    res = bake(str(hdr / "sky.exr"), str(out), order=4, window="auto")
    assert res.status == "ok" and "input changed" in res.reason


@pytest.mark.parametrize(
    "value, says",
    [("150%", "a tolerance of 150% is 1 or more of the mean and must be below 100%"),
     ("1", "did you mean 1%?"), ("1.5", "did you mean 1.5%?")],
)  # fmt: skip
def test_a_tolerance_of_one_or_more_says_why_in_its_own_form(value, says):
    """The command line parses the value twice (click, then the settings): the message is the
    one of the form given, and 'did you mean' only where a % was missing."""
    r = subprocess.run(
        [sys.executable, "-m", "shbake", "project", asset("sky_latlong.exr"), "--order", "auto",
         "--tolerance", value, "-q"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and says in r.stderr, r.stderr
    assert ("did you mean" in r.stderr) == (not value.endswith("%"))


def test_fractions_below_one_are_kept_as_given():
    from shbake.settings import parse_fraction

    assert parse_fraction("1.5%") == pytest.approx(0.015)
    assert parse_fraction("99.9%") == pytest.approx(0.999)
    assert parse_fraction(0.5) == 0.5
    s = BakeSettings.from_mapping({"order": "auto", "tolerance": "1.5%"})
    assert s.tolerance == pytest.approx(0.015)  # parsed twice (1.5% -> 0.015 -> 0.015)
    assert BakeSettings.from_mapping({"order": "auto", "tolerance": s.tolerance}) == s


def test_order_help_says_what_auto_does():
    """'auto' goes past order 9 where the bound (known to order 9) is loose: the help says so."""
    from shbake.pipeline import AUTO_MAX_ORDER, AUTO_PROJECT_ORDER

    text = next(o for o in OPTIONS if o.name == "order").help
    assert f"orders 1..{AUTO_MAX_ORDER}" in text and f"up to {AUTO_PROJECT_ORDER}" in text
    assert "measured against brute force" in text and "(1..9)" not in text
