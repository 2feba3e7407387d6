"""verify in bounded memory: block-accumulating truths and the streamed verify path.

The block versions of the brute-force truths (shbake.core.reference:
``LatLongRings``, ``LatLongBruteForce``, ``CubeBruteForce``) must equal the
whole-map functions to ~1e-13 relative, whatever the blocks (any size, any
order); ``verify`` on a map read in blocks (a tiny ``memory_limit`` forces it)
must give the whole-map path's figures.  The 16K figures (peak RSS, time) are
in ``benchmarks/bench_huge.py``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from shbake.core.layouts import assemble_cube, latlong_directions, split_cube
from shbake.core.reference import (
    CubeBruteForce,
    LatLongBruteForce,
    LatLongRings,
    brute_force_irradiance_cube,
    brute_force_irradiance_latlong,
    brute_force_irradiance_latlong_rings,
    normal_grid,
)
from shbake.io.images import write_image
from shbake.pipeline import project_file
from shbake.settings import PixelPolicy, ReadOptions
from shbake.source import open_envmap
from shbake.verify import verify

TOL = 1e-13


def rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def sun_map(h: int, w: int, c: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.random((h, w, c)) * np.linspace(1.0, 3.0, c)
    img[h // 3, w // 5] = 5e4  # a sun
    img[h - 2, w // 2] *= 40.0  # a bright texel in the south
    return img


def shuffled_blocks(h: int, size: int, seed: int) -> list[tuple[int, int]]:
    spans = [(y0, min(h, y0 + size)) for y0 in range(0, h, size)]
    np.random.default_rng(seed).shuffle(spans)
    return spans


@pytest.mark.parametrize(
    "w,h,wn,hn,block",
    [
        (64, 32, 64, 32, 5),
        (192, 96, 64, 32, 17),
        (96, 47, 32, 15, 1),  # odd normal height: the equator row has no mirror
        (60, 30, 12, 7, 30),  # one block
        (8, 3, 2, 1, 2),
        (63, 31, 21, 9, 4),  # odd width: no antipodal shortcut, every normal row correlated
        (256, 128, 64, 32, 40),
    ],
)
def test_rings_by_blocks_equal_whole(w, h, wn, hn, block):
    img = sun_map(h, w, 2, w * 1000 + h)
    whole = brute_force_irradiance_latlong_rings(img, wn, hn)
    acc = LatLongRings(w, h, wn, hn)
    for y0, y1 in shuffled_blocks(h, block, w):
        acc.add_rows(y0, img[y0:y1])
    assert rel(acc.result(), whole) <= TOL
    # planes, float32, in raster order: as traverse hands them
    acc.reset(2)
    f32 = img.astype(np.float32)
    for y0 in range(0, h, block):
        acc.add_rows(y0, [f32[y0 : y0 + block, :, 0], f32[y0 : y0 + block, :, 1]])
    assert rel(acc.result(), brute_force_irradiance_latlong_rings(f32, wn, hn)) <= TOL
    # and the direct sum, by blocks too
    nrm, _ = normal_grid(wn, hn)
    direct = brute_force_irradiance_latlong(img, nrm)
    d = LatLongBruteForce(w, h, nrm)
    for y0, y1 in shuffled_blocks(h, block, h):
        d.add_rows(y0, img[y0:y1])
    assert rel(d.result(), direct) <= TOL
    assert rel(acc.result(), direct) <= 1e-10  # as the whole-map rings are


def test_block_chunks_are_bounded(monkeypatch):
    # a block larger than a chunk is transformed a chunk at a time: same result
    import shbake.core.reference as ref

    img = sun_map(64, 128, 3, 5)
    whole = brute_force_irradiance_latlong_rings(img, 64, 32)
    monkeypatch.setattr(ref, "_CHUNK_VALUES", 128 * 3 * 7)  # 7 rows per chunk
    acc = LatLongRings(128, 64, 64, 32)
    acc.add_rows(0, img)
    assert rel(acc.result(), whole) <= TOL
    nrm, _ = normal_grid(16, 8)
    d = LatLongBruteForce(128, 64, nrm)
    d.add_rows(0, img)
    assert rel(d.result(), brute_force_irradiance_latlong(img, nrm)) <= TOL


@pytest.mark.parametrize("layout", ["cube-strip", "cross-h", "cross-v"])
def test_cube_direct_by_blocks_equals_whole(layout):
    s = 12
    rng = np.random.default_rng(3)
    faces = rng.random((6, s, s, 3))
    faces[2, 3, 4] = 1e3
    image = assemble_cube(faces, layout)
    nrm, _ = normal_grid(16, 8)
    whole = brute_force_irradiance_cube(image, layout, nrm)
    f = split_cube(image, layout)
    acc = CubeBruteForce(s, layout, nrm)
    for face in (3, 0, 5, 1, 4, 2):
        for r0, r1 in shuffled_blocks(s, 5, face):
            acc.add_face_rows(face, r0, f[face, r0:r1])
    assert rel(acc.result(), whole) <= TOL
    acc.reset(3)  # the same rows of all six faces at once (a cube strip's blocks)
    acc.add_rows(0, f[:, :7])
    acc.add_rows(7, [f[:, 7:, :, c] for c in range(3)])
    assert rel(acc.result(), whole) <= TOL


def test_rows_are_checked():
    acc = LatLongRings(16, 8, 4, 2)
    acc.add_rows(0, np.ones((4, 16, 1)))
    with pytest.raises(ValueError, match="never added"):
        acc.result()
    with pytest.raises(ValueError, match="already"):
        acc.add_rows(3, np.ones((2, 16, 1)))
    with pytest.raises(ValueError, match="do not fit"):
        acc.add_rows(6, np.ones((4, 16, 1)))
    with pytest.raises(ValueError):
        LatLongRings(16, 8, 5, 2)  # 5 does not divide 16
    d = LatLongBruteForce(16, 8, normal_grid(4, 2)[0])
    with pytest.raises(ValueError, match="no rows"):
        d.result()


# --------------------------------------------------------------------------- verify


def _same_figures(a: dict, b: dict, tol: float = 1e-12) -> None:
    assert a["method"] == b["method"] and a["width"] == b["width"] and a["order"] == b["order"]
    for key in ("mean_irradiance", "min_irradiance_true"):
        assert a[key] == pytest.approx(b[key], rel=tol, abs=0)
    for row in ("coefficients", "truncation_floor"):
        for k, v in a[row].items():
            assert v == pytest.approx(b[row][k], rel=tol, abs=1e-15), (row, k)


@pytest.fixture(scope="module")
def sun_exr(tmp_path_factory):
    """A 1024×512 float RGB lat-long with a sun and a few negative texels (6 MiB decoded)."""
    h, w = 512, 1024
    img = sun_map(h, w, 3, 11).astype(np.float32)
    img[7, 9, 1] = -0.25  # lossy-compression style negatives: kept or clamped by policy
    img[400, 3, 0] = -0.5
    p = str(tmp_path_factory.mktemp("bounded") / "sun.exr")
    write_image(p, img, envmap="latlong")
    return p


@pytest.fixture
def streamed_calls(monkeypatch):
    """The maps verify read in blocks (a spy on its streamed path)."""
    import shbake.verify as v

    calls = []
    real = v._streamed

    def spy(env, *a):
        calls.append((env.width, env.height, env.read.memory_limit))
        return real(env, *a)

    monkeypatch.setattr(v, "_streamed", spy)
    return calls


@pytest.mark.parametrize("negative", ["keep", "clamp"])
def test_verify_streamed_equals_whole(sun_exr, negative, streamed_calls):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # kept negatives are warned about
        cs = project_file(sun_exr, 4, negative=negative).coeffs
    whole = verify(sun_exr, cs)  # 6 MiB decoded: whole under the default 1 GiB
    assert streamed_calls == []
    stream = verify(sun_exr, cs, memory_limit="64K")  # 1-MiB blocks: 6 of them
    assert streamed_calls == [(1024, 512, 64 << 10)]
    assert whole["method"] == "ring-fft"
    _same_figures(stream, whole)
    assert stream["sha256_match"] is True and whole["sha256_match"] is True
    # the coefficients are the floor (no window): both rows equal
    assert stream["coefficients"] == stream["truncation_floor"]
    # the direct way (the normal grid's width does not divide the map's)
    whole_d = verify(sun_exr, cs, (24, 12))
    stream_d = verify(sun_exr, cs, (24, 12), memory_limit="64K")
    assert whole_d["method"] == "direct"
    _same_figures(stream_d, whole_d)


def test_verify_reads_in_blocks_when_the_whole_truth_would_not_fit(sun_exr, streamed_calls):
    from shbake.verify import WHOLE_PATH_FACTOR

    cs = project_file(sun_exr, 2, negative="clamp").coeffs
    decoded = 1024 * 512 * 3 * 4
    budget = WHOLE_PATH_FACTOR * decoded - 1  # the decode fits half of it, the truth not
    env = open_envmap(sun_exr, decode=False, read=None)
    assert env.header.whole_bytes == decoded
    env.close()
    stream = verify(sun_exr, cs, (32, 16), memory_limit=budget)
    assert streamed_calls == [(1024, 512, budget)]
    whole = verify(sun_exr, cs, (32, 16), memory_limit=budget + 1)
    assert len(streamed_calls) == 1
    _same_figures(stream, whole)
    # a map decoded already is verified in memory, whatever the budget
    read, pixels = ReadOptions(memory_limit=1 << 16), PixelPolicy(negative="clamp")
    env = open_envmap(sun_exr, read, pixels, stream=False)
    assert env.planes is not None
    _same_figures(verify(env, cs, (32, 16)), whole)
    assert len(streamed_calls) == 1


def test_verify_streamed_env_and_working_space(sun_exr, streamed_calls):
    cs = project_file(sun_exr, 3, working_space="ACEScg").coeffs
    whole = verify(sun_exr, cs, (32, 16))
    env = open_envmap(sun_exr, decode=False, stream=True)  # an EnvMap streamed by request
    stream = verify(env, cs, (32, 16))
    env.close()
    assert len(streamed_calls) == 1
    _same_figures(stream, whole)
    assert whole["coefficients"]["relative_rms_error"] == pytest.approx(
        whole["truncation_floor"]["relative_rms_error"], rel=1e-9
    )


@pytest.mark.parametrize("layout", ["cube-strip", "cross-h"])
def test_verify_streamed_cube_equals_whole(tmp_path, layout, streamed_calls):
    s = 128 if layout == "cube-strip" else 64
    rng = np.random.default_rng(7)
    faces = rng.random((6, s, s, 3)).astype(np.float32)
    faces[2, 5, 9] = 2e3
    p = str(tmp_path / f"{layout}.exr")
    write_image(p, assemble_cube(faces, layout), envmap="cube" if layout == "cube-strip" else None)
    cs = project_file(p, 3, window="hann", window_width=3).coeffs
    whole = verify(p, cs, (16, 8))
    stream = verify(p, cs, (16, 8), memory_limit="64K")
    assert len(streamed_calls) == 1
    assert whole["method"] == stream["method"] == "direct"
    _same_figures(stream, whole)
    # the window makes the coefficients differ from the floor, the same on both paths
    assert stream["coefficients"] != stream["truncation_floor"]


def test_verify_streamed_nonfinite_clamp_restarts(tmp_path, streamed_calls):
    # NaN/Inf under --nonfinite clamp: the finite range is known at the end only, so the
    # map is traversed twice and the sums restarted
    h, w = 256, 512
    img = sun_map(h, w, 3, 2).astype(np.float32)
    img[10, 20, 0] = np.inf
    img[200, 7, 2] = np.nan
    p = str(tmp_path / "bad.exr")
    write_image(p, img, envmap="latlong")
    cs = project_file(p, 3, nonfinite="clamp").coeffs
    whole = verify(p, cs, (32, 16))
    stream = verify(p, cs, (32, 16), memory_limit="64K")
    assert len(streamed_calls) == 1
    _same_figures(stream, whole)


def test_band_limited_streamed_is_exact(tmp_path):
    # L = 1 + 0.5 z + 0.3 x y is band-limited (l <= 2): streamed, the order-3 irradiance
    # still matches the brute force to the texel quadrature
    w, h = 512, 256
    d = latlong_directions(w, h)
    lum = 1.0 + 0.5 * d[..., 2] + 0.3 * d[..., 0] * d[..., 1]
    path = str(tmp_path / "smooth.exr")
    write_image(path, np.repeat(lum[..., None], 3, axis=-1), envmap="latlong")
    cs = project_file(path, 3).coeffs
    v = verify(path, cs, memory_limit="64K")
    assert v["coefficients"]["relative_rms_error"] < 1e-4
    assert v["mean_irradiance"] == pytest.approx(math.pi, rel=1e-3)


@pytest.mark.parametrize("layout", ["latlong", "cube-strip"])
def test_verify_tells_progress_per_block_of_rows(tmp_path, sun_exr, layout):
    """verify(progress=...) is told the rows done after each block of a map read in
    blocks (strictly increasing, ending at all of them), and the stages of a whole map."""
    if layout == "latlong":
        p, total = sun_exr, 512
    else:
        s = total = 128
        faces = np.random.default_rng(3).random((6, s, s, 3)).astype(np.float32)
        p = str(tmp_path / "strip.exr")
        write_image(p, assemble_cube(faces, "cube-strip"), envmap="cube")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cs = project_file(p, 3).coeffs
    lines = []
    streamed = verify(p, cs, (16, 8), memory_limit="64K", progress=lines.append)
    done = [int(m.split()[1].split("/")[0]) for m in lines]
    assert len(done) >= 2 and done == sorted(set(done)) and done[-1] == total
    assert all(m.startswith("rows ") and m.split()[1].endswith(f"/{total}") for m in lines)
    assert lines[-1].endswith("(100%)")
    lines.clear()
    whole = verify(p, cs, (16, 8), progress=lines.append)
    assert lines[0] == "reading the map" and lines[-1].startswith("brute-force truth at 16×8")
    _same_figures(streamed, whole)


def test_project_verify_reads_a_map_over_the_budget_in_blocks(sun_exr, streamed_calls):
    """project --verify runs verify as `shbake verify` does: under a small --memory-limit
    the map is read in blocks (never decoded whole), with the figures of the whole path."""
    from shbake.outputs import project_outputs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # kept negatives are warned about
        res = project_file(sun_exr, 3, memory_limit="64K")
        out = project_outputs(res, sun_exr, verify=True)
    assert streamed_calls == [(1024, 512, 64 << 10)]
    _same_figures(out.verify, verify(sun_exr, res.coeffs))
    assert res.coeffs.extra["verify"]["coefficients"] == out.verify["coefficients"]
