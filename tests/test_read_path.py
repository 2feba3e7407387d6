"""The fast read path: threaded decode, OpenEXR-only headers, one-pass stats, in-place fixes."""

from __future__ import annotations

import multiprocessing as mp
import subprocess
import sys

import numpy as np
import pytest

from shbake.io.images import file_sha256, open_image, read_image, write_image
from shbake.pipeline import project_file
from shbake.source import _fix_block, _Stats


def _planes(rng, h, w, dtype, specials=True):
    planes = [rng.normal(0.5, 1.0, (h, w)).astype(dtype) for _ in range(3)]
    if specials:
        planes[1][h // 2, w // 3] = np.inf
        planes[1][h - 1, 0] = np.nan
        planes[2][0, w - 1] = -np.inf
    return planes


@pytest.mark.parametrize("specials", [False, True])
def test_half_stats_equal_float_stats(rng, specials):
    # half planes are ranked by their bits; the result must be that of the float32 values
    half = _planes(rng, 97, 2048, np.float16, specials)  # several row blocks
    a, b = _Stats(), _Stats()
    assert a.scan(half, 5) == b.scan([p.astype(np.float32) for p in half], 5)
    assert a.__dict__ == b.__dict__
    assert a.negative == sum(int(np.count_nonzero(np.isfinite(p) & (p < 0))) for p in half)
    if specials:
        assert a.nonfinite == 3 and a.first_bad == (5, 2047)


def test_stats_of_extreme_half_values():
    vals = np.array([0.0, -0.0, 6e-8, -6e-8, 1.0, -1.0, 65504, -65504], np.float16)
    for v in vals:
        for u in vals:
            p = np.array([[v, u]], np.float16)
            a, b = _Stats(), _Stats()
            a.scan([p], 0)
            b.scan([p.astype(np.float32)], 0)
            assert (a.peak, a.low, a.negative) == (b.peak, b.low, b.negative)


def test_fix_block_in_place_and_copies_read_only(rng):
    p = _planes(rng, 8, 16, np.float32)[1]
    out = _fix_block([p], "zero", "clamp", 0.0, 0.0)[0]
    assert out is p and np.isfinite(p).all() and (p >= 0).all()
    ro = np.frombuffer(np.full(12, -1.0, np.float32).tobytes(), np.float32).reshape(3, 4)
    fixed = _fix_block([ro], "error", "clamp", 0.0, 0.0)[0]
    assert fixed is not ro and (fixed == 0).all() and (ro == -1).all()


def test_scanline_exr_header_without_openimageio(tmp_path, rng):
    path = str(tmp_path / "h.exr")
    write_image(path, rng.random((16, 32, 3)).astype(np.float32), half=True)
    code = (
        "import sys; from shbake.io.images import open_image\n"
        f"r = open_image({path!r}); print(r.pixel_type, r.width, r.height)\n"
        "r.read_all(); print('OpenImageIO' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["half", "32", "16", "False"]
    with open_image(path) as r:  # the block reader still works without an OpenImageIO header
        rows = np.stack(r.read_rows(3, 9))
    assert np.array_equal(rows, np.stack(read_image(path).planes)[:, 3:9])


def _radiance(path):
    return project_file(path).coeffs.radiance


def test_forked_children_decode_after_the_parent(tmp_path, rng):
    # a pool running at fork time would not exist in the child (hang or crash there):
    # shbake runs OpenEXR's thread pool only during a decode
    import OpenEXR

    path = str(tmp_path / "m.exr")
    write_image(path, rng.random((64, 128, 3)).astype(np.float32), envmap="latlong")
    want = _radiance(path)
    assert OpenEXR.global_thread_count() == 0
    with mp.get_context("fork").Pool(2) as pool:
        got = pool.map_async(_radiance, [path, path]).get(timeout=60)
    for g in got:
        np.testing.assert_array_equal(g, want)


def test_sha256_in_the_coefficients(tmp_path, rng):
    path = str(tmp_path / "s.exr")
    write_image(path, rng.random((32, 64, 3)).astype(np.float32), envmap="latlong")
    assert project_file(path).coeffs.source["sha256"] == file_sha256(path)


def test_read_ahead_in_order_errors_in_order_and_no_read_left_running():
    import threading
    import time

    from shbake.source import _read_ahead

    running = []

    def read(i):
        running.append(i)
        time.sleep(0.002)
        if i == 3:
            raise OSError("block 3")
        running.remove(i)
        return i * i

    got = []
    with pytest.raises(OSError, match="block 3"):
        for i, v in _read_ahead(list(range(6)), read):
            got.append((i, v))
    assert got == [(0, 0), (1, 1), (2, 4)]
    assert running == [3] and not [t for t in threading.enumerate() if t.name == "shbake-read"]
    gen = _read_ahead(list(range(5)), lambda i: i)  # a caller that stops early
    assert next(gen) == (0, 0)
    gen.close()
    assert not [t for t in threading.enumerate() if t.name == "shbake-read"]
    assert list(_read_ahead([7], lambda i: -i)) == [(7, -7)]


def test_streamed_traverse_equals_the_whole_map(tmp_path, rng):
    from shbake.settings import ReadOptions
    from shbake.source import open_envmap, traverse

    path = str(tmp_path / "t.exr")
    img = rng.random((400, 800, 3)).astype(np.float32)
    img[5, 7, 1] = -0.5
    write_image(path, img, envmap="latlong")
    read = ReadOptions(memory_limit=1 << 21)  # blocks of 1 MiB (the least): four spans
    with open_envmap(path, read, stream=True, decode=False) as env:
        got = []
        traverse(env, lambda start, blocks: got.append((start, [p.copy() for p in blocks[0][1]])))
        assert env.stats["negative_values"] == 1
    assert [g[0] for g in got] == sorted(g[0] for g in got) and len(got) > 3
    rows = np.concatenate([np.stack(p) for _, p in got], axis=1)
    assert np.array_equal(rows, np.moveaxis(img, -1, 0))


def test_background_hash_of_small_and_large_files(tmp_path):
    from shbake.io.images import BackgroundSha256

    small, large = tmp_path / "s.bin", tmp_path / "l.bin"
    small.write_bytes(b"x" * 1000)
    large.write_bytes(b"y" * (BackgroundSha256.SYNC_HASH_BYTES + 1))
    for p in (small, large):
        bg = BackgroundSha256(str(p))
        assert (bg._thread is None) == (p == small)
        assert bg.result() == file_sha256(str(p)) == bg.result()
    with pytest.raises(FileNotFoundError):
        BackgroundSha256(str(tmp_path / "missing.bin")).result()


def test_captured_output_of_the_c_library_stays_out_of_stdout(capfd):
    import ctypes

    from shbake.io.images import _captured_fds

    with _captured_fds() as text:
        libc = ctypes.CDLL(None)
        libc.printf(b"from C\n")
        libc.fflush(None)
        print("from python")
        seen = text()
    assert "from C" in seen and "from python" in seen
    out = capfd.readouterr()
    assert "from C" not in out.out and "from python" not in out.out
