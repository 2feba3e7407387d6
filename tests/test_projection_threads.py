"""Projections run their BLAS products in one thread and give the caller's setting back.

No timings here (the machine is shared): only which thread count is in force
while a projector computes, that it is restored afterwards, also when several
threads project at once, and that the coefficients do not depend on it.
"""

import threading

import numpy as np
import pytest

import shbake.core.projection as P
from shbake.core import layouts as L

threadpoolctl = pytest.importorskip("threadpoolctl")


def _blas_threads():
    return [d["num_threads"] for d in threadpoolctl.threadpool_info() if d["user_api"] == "blas"]


@pytest.fixture
def two_blas_threads(monkeypatch):
    """BLAS at two threads for the test (the state the library must leave alone)."""
    if not _blas_threads():
        pytest.skip("no BLAS library that threadpoolctl can see")
    monkeypatch.setattr(P, "BLAS_ONE_THREAD", False)  # whatever the environment says
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        if set(_blas_threads()) != {2}:
            pytest.skip("BLAS cannot be set to two threads here")
        yield


def _maps():
    rng = np.random.default_rng(3)
    ll = rng.uniform(0, 4, size=(64, 128, 3)).astype(np.float32)
    cube = rng.uniform(0, 4, size=(6 * 24, 24, 2)).astype(np.float32)
    return ll, cube


def test_one_blas_thread_nests_and_restores(two_blas_threads):
    with P.one_blas_thread():
        assert set(_blas_threads()) == {1}
        with P.one_blas_thread():
            assert set(_blas_threads()) == {1}
        assert set(_blas_threads()) == {1}  # the inner exit keeps the outer's limit
    assert set(_blas_threads()) == {2}


def test_one_blas_thread_restores_after_an_error(two_blas_threads):
    with pytest.raises(ValueError), P.one_blas_thread():
        raise ValueError("boom")
    assert set(_blas_threads()) == {2}
    with pytest.raises(ValueError, match="never added"):
        p = P.LatLongProjector(8, 4, 3)
        p.add_rows(0, np.ones((2, 8, 1)))
        p.result()
    assert set(_blas_threads()) == {2}


def test_products_run_with_one_thread(two_blas_threads, monkeypatch):
    # record the BLAS setting from inside the computing methods (they call these helpers,
    # and np.matmul for the block products)
    seen = []
    matmul, aux, face_planes = np.matmul, P._aux_to_world, P._face_planes

    def spy(f):
        def g(*a, **k):
            seen.append(tuple(_blas_threads()))
            return f(*a, **k)

        return g

    monkeypatch.setattr(np, "matmul", spy(matmul))
    monkeypatch.setattr(P, "_aux_to_world", spy(aux))
    monkeypatch.setattr(P, "_face_planes", spy(face_planes))
    ll, cube = _maps()
    for n in (3, 9, 16):
        P.project_latlong(ll, n)
        proj = P.LatLongProjector(128, 64, n)
        proj.reset(3)
        proj.add_rows(0, ll[:40])
        proj.add_rows(40, ll[40:])
        proj.result()
        faces = L.split_cube(cube, "cube-strip")  # (6, s, s, C)
        cp = P.CubeProjector(24, n)
        cp.add_rows(0, faces[:, :10])
        cp.add_rows(10, faces[:, 10:])
        cp.result()
        cp = P.CubeProjector(24, n)
        for f in range(6):
            cp.add_face_rows(f, 0, faces[f])
        cp.result()
    assert seen and all(set(s) == {1} for s in seen), seen
    assert set(_blas_threads()) == {2}


def test_concurrent_projections_share_the_limit_and_restore_it(two_blas_threads):
    ll, cube = _maps()
    want = {n: (P.project_latlong(ll, n), P.project_cube(cube, n)) for n in (4, 9, 16)}
    errors, results = [], []
    start = threading.Barrier(4)

    def work(seed):
        try:
            start.wait()
            for i in range(6):
                n = (4, 9, 16)[(seed + i) % 3]
                results.append((n, P.project_latlong(ll, n), P.project_cube(cube, n)))
        except Exception as e:  # pragma: no cover - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(results) == 24
    for n, a, b in results:  # bit for bit: the thread count does not change the products
        assert np.array_equal(a, want[n][0]) and np.array_equal(b, want[n][1])
    assert set(_blas_threads()) == {2}
    assert P._blas_users == 0 and P._blas_limiter is None


def test_coefficients_do_not_depend_on_the_callers_blas_threads():
    ll, cube = _maps()
    with threadpoolctl.threadpool_limits(1, user_api="blas"):
        one = [P.project_latlong(ll, 12), P.project_cube(cube, 12)]
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        two = [P.project_latlong(ll, 12), P.project_cube(cube, 12)]
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a, b)


def test_streamed_rows_equal_the_whole_map():
    # the pipeline feeds blocks of rows (BLAS may round a product of a few rows differently
    # from one of many: equal to rounding, not always bit for bit)
    rng = np.random.default_rng(8)
    img = rng.uniform(0, 4, size=(96, 192, 3)).astype(np.float32)
    planes = [np.ascontiguousarray(img[..., c]) for c in range(3)]
    for n in (3, 8, 9, 16):
        whole = P.project_latlong(planes, n)
        p = P.LatLongProjector(192, 96, n)
        p.reset(3)
        for r0 in range(0, 96, 13):
            p.add_rows(r0, [q[r0 : r0 + 13] for q in planes])
        assert np.max(np.abs(p.result() - whole)) <= 1e-14 * np.abs(whole).max(), n


# ------------------------------------------------------------------ the projection's own threads


def test_run_blocks_covers_every_block_once_and_raises_a_block_error(monkeypatch):
    monkeypatch.setattr(P, "THREADS", 3)
    seen, states = [], []

    def state():
        states.append(threading.current_thread().name)
        return []

    P._run_blocks(50, lambda i, s: seen.append(i), state, macs=1 << 30)
    assert sorted(seen) == list(range(50))
    assert len(states) <= 3  # one state per thread that took a block

    def work(i, s):
        if i == 7:
            raise ZeroDivisionError("block 7")

    with pytest.raises(ZeroDivisionError, match="block 7"):
        P._run_blocks(40, work, list, macs=1 << 30)


def test_helpers_take_blocks_and_the_caller_waits_for_blocks_in_progress(monkeypatch):
    monkeypatch.setattr(P, "THREADS", 2)
    taken = threading.Event()
    done = []

    def work(i, s):
        if threading.current_thread().name == "shbake-project":
            taken.set()
            threading.Event().wait(0.05)  # a slow helper block: the caller must wait for it
        else:
            assert taken.wait(30), "no helper took a block"
        done.append(i)

    P._run_blocks(8, work, list, macs=1 << 30)
    assert sorted(done) == list(range(8))


def test_small_or_memory_bound_calls_stay_on_the_caller(monkeypatch):
    monkeypatch.setattr(P, "THREADS", None)
    assert P._thread_count(P._PARALLEL_MIN_MACS - 1, True) == 1
    assert P._thread_count(1 << 40, False) == 1
    assert 1 <= P._thread_count(1 << 40, True) <= P.MAX_THREADS
    monkeypatch.setattr(P, "_idle_cores", lambda: 0)  # a loaded machine: no helper
    assert P._thread_count(1 << 40, True) == 1


def test_helpers_start_again_in_a_forked_child(monkeypatch):
    # the helpers of the parent do not exist in a forked child; a projection there starts
    # its own (and gives the parent's coefficients)
    import multiprocessing as mp

    monkeypatch.setattr(P, "THREADS", 2)
    ll, _ = _maps()
    big = np.tile(ll, (4, 16, 1))  # (256, 2048, 3)
    want = P.project_latlong(big, 12)
    assert P._pool_size >= 1
    with mp.get_context("fork").Pool(1) as pool:
        got = pool.apply_async(_project_in_child, (big,)).get(timeout=60)
    assert np.array_equal(got, want)


def _project_in_child(img):
    P.THREADS = 2
    return P.project_latlong(img, 12)


def test_blas_started_with_one_thread_skips_the_limit(two_blas_threads, monkeypatch):
    # (`shbake project` starts BLAS with one thread; then there is nothing to limit)
    monkeypatch.setattr(P, "BLAS_ONE_THREAD", True)
    with P.one_blas_thread():
        assert set(_blas_threads()) == {2}
    assert P._blas_users == 0


def test_the_project_command_starts_blas_with_one_thread(tmp_path):
    import os
    import subprocess
    import sys

    code = (
        "import os, sys\n"
        "from shbake.cli import _start_blas_single_threaded\n"
        "_start_blas_single_threaded(sys.argv[1:])\n"
        "import shbake.core.projection as P\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'), P._blas_one_thread())\n"
    )
    env = {k: v for k, v in os.environ.items() if not k.endswith("NUM_THREADS")}
    run = [sys.executable, "-c", code]
    out = subprocess.run(run + ["project", "x.exr"], env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["1", "True"], out.stderr
    out = subprocess.run(run + ["verify", "x.exr"], env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["None", "False"], out.stderr
    env["OPENBLAS_NUM_THREADS"] = "2"  # the user's choice stands, and is limited per call
    out = subprocess.run(run + ["project", "x.exr"], env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["2", "False"], out.stderr


def test_the_command_line_and_the_projection_read_the_same_variables():
    import shbake.cli

    assert shbake.cli.BLAS_THREAD_VARIABLES == P.BLAS_THREAD_VARIABLES
