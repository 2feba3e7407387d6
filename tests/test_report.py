"""shbake report: the speed-against-error study, its files and its command."""

import json
import math
import os

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import asset

from shbake.core.basis import sh_eval
from shbake.core.layouts import latlong_directions, latlong_row_solid_angles
from shbake.core.lights import choose_lights, lights_irradiance
from shbake.core.lobe import radiance_to_irradiance
from shbake.core.models import MODELS
from shbake.core.projection import project_latlong
from shbake.core.reference import brute_force_irradiance, normal_grid, relative_rms_error
from shbake.errors import OutputError
from shbake.io.images import read_image
from shbake.report import (
    ERROR_MEASURE,
    FILES,
    TIME_NOISE,
    check_output_folder,
    luminance_weights,
    pareto_front,
    study,
    write_report,
)

ORDERS = list(range(1, 10))
GRID = (32, 16)


@pytest.fixture(scope="module")
def sky():
    return study(asset("sky_latlong.exr"), orders=ORDERS, normals=GRID, repeats=1)


@pytest.fixture(scope="module")
def soft():
    return study(asset("soft_latlong.exr"), orders=ORDERS, normals=GRID, repeats=1, min_height=16)


@pytest.fixture(scope="module")
def sky3():
    """Three rounds: the fronts use the measured spread, not the one-round floor."""
    return study(asset("sky_latlong.exr"), orders=[1, 2, 3, 5], normals=GRID, repeats=3)


@pytest.fixture(scope="module")
def written(sky, tmp_path_factory):
    folder = tmp_path_factory.mktemp("rep") / "nested" / "report"  # created if missing
    return write_report(sky, str(folder))


def test_table_has_every_order_and_resolution(sky, soft):
    assert [(lv["width"], lv["height"]) for lv in sky.levels] == [(256, 128), (128, 64), (64, 32)]
    assert [(lv["width"], lv["height"]) for lv in soft.levels] == [(64, 32), (32, 16)]
    for rep in (sky, soft):
        got = {(c.order, c.level) for c in rep.cells}
        assert got == {(n, k) for n in ORDERS for k in range(len(rep.levels))}
        for c in rep.cells:
            assert c.time_s == pytest.approx(c.decode_s + c.downsample_s + c.project_s)
            assert (c.downsample_s == 0) == (c.level == 0)


def test_orders_4_6_8_are_3_5_7(sky):
    for n, base in ((4, 3), (6, 5), (8, 7)):
        for k in range(len(sky.levels)):
            a, b = sky.cell(n, k), sky.cell(base, k)
            assert a.alias_of == base and b.alias_of is None
            assert a.relative_rms_error == b.relative_rms_error
            assert a.time_s == b.time_s and not a.pareto


def test_errors_fall_with_order_for_the_smooth_map(soft):
    errs = [soft.cell(n, 0).relative_rms_error for n in (1, 2, 3, 5, 7, 9)]
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs
    # a coarser level falls to the floor its downsampling leaves, and stays there
    errs = [soft.cell(n, 1).relative_rms_error for n in (1, 2, 3, 5, 7, 9)]
    assert all(b < a * (1 + 1e-3) for a, b in zip(errs, errs[1:], strict=False)), errs
    assert soft.cell(3).relative_rms_error < 0.01  # a smooth sky is order 3


def _independent_error(planes, order, truth_lum, lum, normals, weights):
    """Project, convolve, evaluate at the normals and measure, with nothing from shbake.report."""
    e_lm = radiance_to_irradiance(project_latlong(planes, order))
    e = (sh_eval(normals, order) @ e_lm) @ lum
    mean = np.sum(weights * truth_lum) / np.sum(weights)
    return math.sqrt(np.sum(weights * (e - truth_lum) ** 2) / np.sum(weights)) / mean


def test_measured_error_agrees_with_an_independent_brute_force(sky):
    img = read_image(asset("sky_latlong.exr"))
    h, w = img.height, img.width
    lum = np.asarray(sky.luminance["weights"])
    pix = sum(c * p.astype(np.float64) for c, p in zip(lum, img.planes, strict=True))
    nw, nh = GRID
    normals = latlong_directions(nw, nh).reshape(-1, 3)
    weights = np.repeat(latlong_row_solid_angles(nw, nh), nw)
    # direct sum over every texel, on luminance (the report sums RGB by ring FFTs)
    truth = brute_force_irradiance(
        pix[..., None], latlong_directions(w, h), latlong_row_solid_angles(w, h)[:, None], normals
    )[:, 0]
    got = _independent_error(img.planes, 3, truth, lum, normals, weights)
    assert sky.cell(3, 0).relative_rms_error == pytest.approx(got, rel=1e-9)
    # a downsampled cell: 2×2 means weighted by the row solid angles, done here by hand
    om = latlong_row_solid_angles(w, h)
    half = []
    for p in img.planes:
        q = p.astype(np.float64).reshape(h // 2, 2, w // 2, 2) * om.reshape(h // 2, 2, 1, 1)
        half.append(q.sum(axis=(1, 3)) / (2 * om.reshape(h // 2, 2).sum(axis=1))[:, None])
    got = _independent_error(half, 5, truth, lum, normals, weights)
    assert sky.cell(5, 1).relative_rms_error == pytest.approx(got, rel=1e-9)


def test_prediction_is_never_below_the_measured_error(sky, soft):
    for rep in (sky, soft):
        for c in rep.cells:
            assert c.predicted >= c.relative_rms_error, (c.order, c.level)
            assert c.prediction_holds
        # at full resolution it is predict_irradiance_error itself
        for n in ORDERS:
            assert rep.cell(n, 0).predicted == pytest.approx(rep.cell(n, 0).predicted_truncation)


def _noise(a, b, repeats):
    """The documented time noise of two cells, computed here from their per-round totals."""
    if repeats < 3:
        return TIME_NOISE["floor_fewer_than_3_rounds"] * max(a.time_s, b.time_s)
    d = np.subtract(a.round_times_s, b.round_times_s)
    mad = 1.4826 * np.median(np.abs(d - np.median(d)))
    return max(mad, TIME_NOISE["floor"] * max(a.time_s, b.time_s))


def test_pareto_front_is_non_dominated(sky, soft, sky3):
    for rep in (sky, soft, sky3):
        canon = [c for c in rep.cells if c.alias_of is None]
        for group, flag in ((canon, "pareto"), (rep.measured_cells(), "pareto_all")):
            front = sorted((c for c in group if getattr(c, flag)), key=lambda c: c.time_s)
            assert front
            # the most accurate cell is on it
            best = min(group, key=lambda c: (c.relative_rms_error, c.time_s))
            assert getattr(best, flag)
            # along the front, each step is slower beyond the noise and buys less error
            for a in front:
                for b in front:
                    if a.relative_rms_error < b.relative_rms_error:
                        assert b.time_s < a.time_s - _noise(a, b, rep.repeats), (a.label, b.label)
            # every other cell has a front cell at least as accurate and no slower beyond noise
            for c in group:
                if not getattr(c, flag):
                    assert any(
                        f.relative_rms_error <= c.relative_rms_error
                        and f.time_s <= c.time_s + _noise(c, f, rep.repeats)
                        for f in front
                    ), (c.label, c.level, flag)
    # the classic front without noise, and noise-equal times
    assert pareto_front([(1, 3), (2, 2), (3, 1), (3, 3), (2, 2.5)]) == [
        True,
        True,
        True,
        False,
        False,
    ]
    pts = [(1.0, 0.5), (1.02, 0.1), (2.0, 0.05), (2.01, 0.05)]
    assert pareto_front(pts) == [True, True, True, False]
    # 1.0 and 1.02 are equally fast within 0.05: the lower error wins, no staircase step
    assert pareto_front(pts, lambda i, j: 0.05) == [False, True, True, False]
    # a dominated point with a noisy time does not knock a front point off
    pts = [(13.1, 1.0), (15.4, 0.21), (17.2, 0.22)]
    noisy = lambda i, j: 5.0 if 2 in (i, j) else 0.4  # noqa: E731
    assert pareto_front(pts, noisy) == [True, True, False]


def test_time_noise_is_recorded_per_cell(sky3):
    for c in sky3.measured_cells():
        assert len(c.round_times_s) == sky3.repeats == 3
        assert min(c.round_times_s) <= c.time_s * 1.5 and c.time_spread_s >= 0


def test_pngs_are_images_of_a_sensible_size(written):
    import OpenImageIO as oiio

    for key in ("pareto", "models", "strip"):
        inp = oiio.ImageInput.open(written[key])
        assert inp is not None, written[key]
        spec = inp.spec()
        pixels = inp.read_image()
        inp.close()
        assert 400 <= spec.width <= 3000 and 250 <= spec.height <= 2000, (key, spec.width)
        assert spec.nchannels in (3, 4)
        assert float(np.std(pixels)) > 0.01  # not blank
        assert os.path.getsize(written[key]) < 400_000


def test_report_json_parses_and_names_the_error_measure(written, sky):
    with open(written["json"], encoding="utf-8") as f:
        data = json.load(f)
    assert data["schema"] == "shbake.report/1"
    assert data["error_measure"]["name"] == "relative_rms_error" == ERROR_MEASURE["name"]
    assert "per_normal_max_relative_error" in data["error_measure"]["also_reported"]
    assert len(data["cells"]) == len(sky.cells)
    assert {"platform", "cpu_count", "processor"} <= set(data["machine"])
    assert {"numpy", "OpenEXR", "OpenImageIO", "colour", "shbake"} <= set(data["versions"])
    assert "normalised primary matrix" in data["luminance"]["method"]
    # the weights are colour-science's Y row of the normalised primary matrix
    import colour

    c = np.asarray(data["luminance"]["primaries"] + data["luminance"]["whitepoint"])
    npm = colour.normalised_primary_matrix(c[:6].reshape(3, 2), c[6:8])
    assert np.allclose(data["luminance"]["weights"], npm[1], atol=1e-4)
    assert data["pareto"] and all(c["prediction_holds"] for c in data["cells"])
    cell = next(c for c in data["cells"] if c["order"] == 4 and c["level"] == 0)
    assert cell["alias_of"] == 3 and cell["resolution"] == "256×128"


def test_index_md_references_the_pictures(written):
    with open(written["index"], encoding="utf-8") as f:
        text = f.read()
    for name in ("pareto.png", "models.png", "strip.png", "report.json", "index.html"):
        assert f"]({name})" in text, name
    assert "relative RMS irradiance error" in text and "order 4 (= 3)" in text
    assert "never used to choose" in text and "normalised primary matrix" in text
    assert "order 3 + 1 light" in text and "Stored numbers against error" in text
    assert not any(
        n.endswith(".tmp") or n.startswith(".")
        for n in os.listdir(os.path.dirname(written["index"]))
    )


def test_pages_speak_percent_and_name_no_functions(written):
    import re

    for key in ("index", "html"):
        with open(written[key], encoding="utf-8") as f:
            text = f.read()
        if key == "html":
            text = re.sub(r"<style>.*?</style>|<[^>]+>", " ", text, flags=re.S)
        text = text.replace("sky_latlong", "")
        # no snake_case identifiers (functions, JSON keys, modules) in what a person reads
        assert re.findall(r"\b[a-z]+(?:_[a-z0-9]+)+\b", text) == [], key
        assert "shbake.core" not in text and "()" not in text
        assert "1.30e-02" not in text and "%" in text


def test_percentages_in_the_tables(sky):
    from shbake.report import _cells_table, _pct, _table_rows

    assert _pct(0.013) == "1.30%" and _pct(0.52) == "52.0%" and _pct(0.00095) == "0.0950%"
    assert _pct(12.345) == "1,234%" and _pct(float("inf")) == "∞" and _pct(None) == "—"
    table = _cells_table(sky)
    rms = table.headers.index("RMS (steer)")
    for row, c in zip(table.rows, _table_rows(sky), strict=True):
        assert row[rms].endswith("%")
        assert float(row[rms][:-1].replace(",", "")) == pytest.approx(
            100 * c.relative_rms_error, rel=5e-3
        )


def test_luminance_weights_come_from_colour():
    rec709 = luminance_weights(["R", "G", "B"], None)
    assert rec709["weights"] == pytest.approx([0.2126, 0.7152, 0.0722], abs=2e-4)
    assert "Rec. 709" in rec709["method"]
    # ACEScg primaries (AP1, white ~D60) give other weights
    ap1 = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)
    w = luminance_weights(["R", "G", "B"], ap1)["weights"]
    assert w == pytest.approx([0.2722, 0.6741, 0.0537], abs=2e-3) and sum(w) == pytest.approx(1)
    assert luminance_weights(["Y"], None)["weights"] == [1.0]


def test_output_path_that_is_a_file_is_refused(sky, tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        write_report(sky, str(f))
    with pytest.raises(OutputError, match="not a folder"):
        check_output_folder(str(f / "below" / "it"))
    check_output_folder(str(tmp_path / "new" / "nested"))  # can be created: fine
    assert not (tmp_path / "new").exists()  # and nothing was created by checking
    assert list(tmp_path.iterdir()) == [f]  # nor left by the trial file


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
def test_a_folder_no_file_can_be_created_in_is_refused_even_as_root():
    # os.access says yes to root on /proc; creating a file there fails, as the report would
    with pytest.raises(OutputError, match="/proc is not writable"):
        check_output_folder("/proc/no-such-folder/report")


def test_command_checks_the_folder_before_the_study(tmp_path, monkeypatch, capsys):
    import shbake.report
    from shbake.cli import main

    def no_study(*args, **kwargs):
        raise AssertionError("the study ran before the output folder was checked")

    monkeypatch.setattr(shbake.report, "study", no_study)
    f = tmp_path / "taken"
    f.write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["report", asset("soft_latlong.exr"), "-o", str(f), "-q"])
    assert e.value.code == 5
    assert "not a folder" in capsys.readouterr().err


def test_cube_maps_are_studied_with_downsampled_faces():
    rep = study(asset("sky_cube.exr"), orders=[1, 3, 4], normals=(16, 8), repeats=1)
    assert [lv["width"] for lv in rep.levels] == [64, 32, 16]
    assert rep.cell(3, 0).resolution == "6×64²"
    assert all(c.prediction_holds for c in rep.cells)
    assert rep.cell(4, 2).relative_rms_error == rep.cell(3, 2).relative_rms_error


def test_command(tmp_path):
    from shbake.cli.report import report

    out = tmp_path / "r"
    args = [asset("soft_latlong.exr"), "-o", str(out), "--repeats", "1", "--normals", "16x8"]
    res = CliRunner().invoke(report, [*args, "--orders", "1-3,5", "--min-height", "16"])
    assert res.exit_code == 0, res.output
    data = json.loads((out / "report.json").read_text())
    assert data["orders"] == [1, 2, 3, 5] and data["normals"] == {"width": 16, "height": 8}
    assert sorted(os.listdir(out)) == sorted(FILES.values())
    assert "% of the mean" in res.output  # the front, in percent
    assert "order 1: RMS" in res.output and "order 5: RMS" in res.output  # progress per order
    bad = CliRunner().invoke(report, [*args, "--normals", "64"])
    assert bad.exit_code == 2 and "WxH" in bad.output


def test_light_cells_are_residual_sh_plus_disks_against_the_same_truth(sky):
    img = read_image(asset("sky_latlong.exr"))
    lum = np.asarray(sky.luminance["weights"])
    nrm, wts = normal_grid(*GRID)
    truth = sky.truth_values
    c16 = project_latlong(img.planes, 16)
    measured = sorted({c.order for c in sky.cells if c.alias_of is None})
    assert [c.order for c in sky.light_cells] == measured
    for c in sky.light_cells:
        assert c.kind == "sh+lights" and c.level == 0 and c.alias_of is None
        choice = choose_lights(img.planes, c16, c.order, luminance=lum)
        n = c.order
        e = reconstruct(choice.residual_coeffs[: n * n], nrm) + lights_irradiance(
            choice.lights, nrm, channels=3
        )
        assert c.lights == len(choice.lights)
        assert c.relative_rms_error == pytest.approx(relative_rms_error(e, truth, wts, lum), 1e-9)
        assert c.stored_numbers == 3 * n * n + 7 * c.lights
        assert c.time_s == pytest.approx(c.decode_s + c.project_s + c.extract_s)
        assert c.extract_s > 0 and c.downsample_s == 0
        assert len(c.light_records) == c.lights
        assert c.label == f"order {n} + {c.lights} light" + ("" if c.lights == 1 else "s")
    # the sky has a sun: from order 3 on a light is worth its numbers, and the error falls
    for n in (5, 9):
        plain, lit = sky.cell(n, 0), sky.light_cell(n)
        assert lit.lights >= 1 and lit.relative_rms_error < 0.5 * plain.relative_rms_error
    # plain SH rows keep their meaning: no light in them, n² C numbers
    for c in sky.cells:
        assert c.kind == "sh" and c.lights == 0 and c.stored_numbers == 3 * c.order**2


def reconstruct(radiance, nrm):
    from shbake.core.models import reconstruct_directions

    return reconstruct_directions(radiance_to_irradiance(radiance), nrm)


def test_light_cells_in_the_json_the_fronts_and_the_tables(written, sky):
    with open(written["json"], encoding="utf-8") as f:
        data = json.load(f)
    assert len(data["light_cells"]) == len(sky.light_cells)
    assert {"stored_numbers", "lights", "kind", "round_times_s"} <= set(data["cells"][0])
    assert all(c["kind"] == "sh" for c in data["cells"])  # the old key keeps its meaning
    assert all(c["kind"] == "sh+lights" for c in data["light_cells"])
    front = {(c["order"], c["level"], c["kind"]) for c in data["pareto_all"]}
    assert front == {(c.order, c.level, c.kind) for c in sky.front_cells()}
    assert {(c["order"], c["level"]) for c in data["pareto"]} == {
        (c.order, c.level) for c in sky.pareto_cells()
    }
    assert data["time_noise"]["floor"] == TIME_NOISE["floor"]
    # on this sunny sky, the most accurate cell is one with a light
    assert sky.front_cells()[-1].kind == "sh+lights"


def test_models_compare_stored_numbers_against_error(sky):
    rows = {(m["name"], m["lights"], m.get("order")): m for m in sky.models}
    names = [m["name"] for m in sky.models if m["kind"] == "model" and m["lights"] == 0]
    assert names == ["l1", "hazel", "zh3-hallucinated", "zh3"]
    assert {m["order"] for m in sky.models if m["kind"] == "sh"} == set(range(3, 10))
    assert {m["order"] for m in sky.models if m["kind"] == "sh+lights"} == {3, 5, 7, 9}
    assert any(m["kind"] == "model" and m["lights"] for m in sky.models)
    # L1 is the order-2 SH irradiance: the same error as the order-2 cell
    l1 = rows[("l1", 0, None)]
    assert l1["stored_numbers"] == 12
    assert l1["relative_rms_error"] == pytest.approx(sky.cell(2, 0).relative_rms_error, 1e-9)
    # Hazel measured independently, from the model table and a projection of our own
    img = read_image(asset("sky_latlong.exr"))
    lum = np.asarray(sky.luminance["weights"])
    nrm, wts = normal_grid(*GRID)
    c16 = project_latlong(img.planes, 16)
    m = MODELS["hazel"]
    e = m.evaluate(m.fit(c16, lum), nrm)
    hazel = rows[("hazel", 0, None)]
    assert hazel["relative_rms_error"] == pytest.approx(
        relative_rms_error(e, sky.truth_values, wts, lum), 1e-9
    )
    assert hazel["min_irradiance"] >= 0  # Hazel's model never goes negative
    assert rows[("zh3", 0, None)]["stored_numbers"] == 15
    for m in sky.models:
        assert m["relative_rms_error"] > 0 and m["stored_numbers"] > 0
        if m["lights"]:
            base = rows[(m["name"], 0, m.get("order"))]
            assert m["stored_numbers"] == base["stored_numbers"] + 7 * m["lights"]


def test_log_ticks_are_readable_at_any_range():
    from shbake.report import _log_limits, _log_ticks

    for lo, hi in [(7.0, 7.3), (7.0, 13.0), (9.0, 110.0), (2.5, 3000.0), (1e-3, 60.0), (50, 51)]:
        a, b = _log_limits(lo, hi)
        assert a < lo and b > hi and b / a >= 2.0
        ticks = _log_ticks(a, b)
        assert 3 <= len(ticks) <= 8, (lo, hi, ticks)
        assert all(a <= t <= b for t in ticks)
        assert all(len(f"{t:g}") <= 6 for t in ticks)  # short labels: 7, 7.5, 0.001, 3000


def test_labels_do_not_cover_the_markers():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.transforms import Bbox

    from shbake.report import _place_labels

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    rng = np.random.default_rng(3)
    pts = [(float(x), float(y)) for x, y in rng.uniform(1, 10, size=(25, 2))]
    ax.scatter(*zip(*pts, strict=True), s=40)
    ax.set_xlim(0, 11)
    ax.set_ylim(0, 11)
    _place_labels(fig, ax, [(x, y, "label", "k") for x, y in pts[:8]], pts, radius_px=6.0)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [t.get_window_extent(r) for t in ax.texts]
    assert len(boxes) == 8
    marks = [Bbox.from_bounds(*(ax.transData.transform(p) - 5), 10, 10) for p in pts]
    covered = sum(b.overlaps(m) for b in boxes for m in marks)
    crossed = sum(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1 :])
    assert covered == 0 and crossed == 0
    plt.close(fig)


def test_progress_reports_every_order(tmp_path):
    said = []
    study(
        asset("soft_latlong.exr"), orders=[1, 3], normals=(16, 8), repeats=2, progress=said.append
    )
    assert sum(m.startswith("timing round") for m in said) == 2
    assert any(m.startswith("order 1: RMS") for m in said)
    assert any(m.startswith("order 3: RMS") and "%" in m for m in said)
