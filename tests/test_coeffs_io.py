"""coeffs.json: exact round trip, determinism, validation."""

import json

import numpy as np
import pytest

from shbake.errors import InputError
from shbake.io.coeffs import CoeffSet, coeffs_to_json, read_coeffs, write_coeffs


def make(order=3, c=3):
    rng = np.random.default_rng(1)
    r = rng.normal(size=(order * order, c))
    return CoeffSet(
        order,
        r,
        r * 2,
        ["R", "G", "B"][:c] if c == 3 else ["Y"],
        source={"file": "x.exr"},
        settings={"order": order},
    )


def test_round_trip_is_bit_exact(tmp_path):
    cs = make(6)
    cs.radiance[3, 1] = 1 / 3
    cs.radiance[4, 2] = 5e-324
    p = tmp_path / "c.json"
    write_coeffs(cs, str(p))
    back = read_coeffs(str(p))
    assert np.array_equal(back.radiance, cs.radiance)
    assert np.array_equal(back.irradiance, cs.irradiance)
    assert back.order == 6 and back.channels == ["R", "G", "B"]


def test_same_input_gives_same_bytes():
    assert coeffs_to_json(make()) == coeffs_to_json(make())


def _write(tmp_path, d):
    p = tmp_path / "c.json"
    p.write_text(json.dumps(d) if not isinstance(d, str) else d)
    return str(p)


def good_dict():
    return json.loads(coeffs_to_json(make()))


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda d: "not json {", "not valid JSON"),
        (lambda d: "", "empty"),
        (lambda d: [1, 2], "JSON object"),
        (lambda d: {**d, "schema": "shbake.coeffs/9"}, "version"),
        (lambda d: {**d, "schema": "other"}, "not a shbake"),
        (lambda d: {**d, "order": 2}, "4 rows"),
        (lambda d: {**d, "order": 0}, "outside"),
        (lambda d: {**d, "order": 99}, "outside"),
        (lambda d: {**d, "order": "3"}, "integer"),
        (lambda d: {k: v for k, v in d.items() if k != "radiance"}, "missing"),
        (lambda d: {**d, "radiance": [["a", 1, 2]] + d["radiance"][1:]}, "non-number"),
        (lambda d: {**d, "radiance": [[1, 2]] + d["radiance"][1:]}, "3 numbers"),
    ],
)
def test_bad_files_are_refused_with_a_clear_message(tmp_path, mutate, match):
    with pytest.raises(InputError, match=match) as e:
        read_coeffs(_write(tmp_path, mutate(good_dict())))
    assert "c.json" in str(e.value)
    assert "\n" not in str(e.value)


def test_non_finite_values_are_refused(tmp_path):
    d = good_dict()
    raw = json.dumps(d).replace(repr(d["radiance"][0][0]), "Infinity", 1)
    with pytest.raises(InputError, match="finite"):
        read_coeffs(_write(tmp_path, raw))


def test_unknown_sections_are_kept_and_written_back(tmp_path):
    # a newer version's section is read, listed and written again unchanged
    from shbake.io.coeffs import coeffs_to_json, unknown_sections

    d = {**good_dict(), "colour_of_the_sky": "blue"}
    cs = read_coeffs(_write(tmp_path, d))
    assert cs.order == 3 and unknown_sections(cs) == ["colour_of_the_sky"]
    assert json.loads(coeffs_to_json(cs))["colour_of_the_sky"] == "blue"


def test_known_sections_are_checked(tmp_path):
    for name in ("window", "stats", "prediction", "resolution", "verify"):
        with pytest.raises(InputError, match=f"'{name}' section must be an object"):
            read_coeffs(_write(tmp_path, {**good_dict(), name: [1, 2]}))


def test_missing_file_message(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_coeffs(str(tmp_path / "nope.json"))


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-m", "shbake", *args], capture_output=True, text=True, check=False
    )


def test_other_tools_files_given_for_a_coeffs_json_say_what_they_are(tmp_path):
    """A cmgen sh.txt, an unknown JSON and plain text given to render-irradiance: one line,
    exit 3, saying what the file looks like and where to go (shbake import)."""
    c = tmp_path / "c.json"
    write_coeffs(make(3), str(c))
    sh = tmp_path / "sh.txt"
    assert _cli("export", str(c), "-f", "filament", "-o", str(sh), "-q").returncode == 0
    other = tmp_path / "o.json"
    other.write_text('{"foo": 1, "bar": [1, 2]}')
    text = tmp_path / "t.txt"
    text.write_text("hello\n")
    want = {
        sh: "sh.txt: not a shbake coefficients file: looks like a Filament cmgen sh.txt; "
        "convert it with `shbake import FILE -o coeffs.json`",
        other: "o.json: not a shbake coefficients file: a JSON object with keys 'foo', 'bar', "
        'no "schema": "shbake.coeffs/1"',
        text: "t.txt: not valid JSON (Expecting value at line 1, column 1)",
    }
    for path, says in want.items():
        r = _cli("render-irradiance", str(path), "-o", str(tmp_path / "r.exr"))
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 3 and len(lines) == 1 and says in lines[0], r.stderr
        assert not (tmp_path / "r.exr").exists()
