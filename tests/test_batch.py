"""``shbake batch``, ``shbake.bake`` and ``shbake.bake_many``: naming, resume, failures,
interruption, determinism across jobs=1, jobs=2 and a Dask LocalCluster, manifests."""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ASSETS

from shbake.errors import InputError
from shbake.io.coeffs import read_coeffs

GOOD = {  # input (relative to hdris/) -> output stem
    "sky_latlong.exr": "sky_latlong",
    "a/sky_cube.exr": "a/sky_cube",
    "a/b/sky_cross.exr": "a/b/sky_cross",
    "a/soft_latlong.exr": "a/soft_latlong",
}
CORRUPT = "bad/corrupt.exr"


def run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "shbake", *args], capture_output=True, text=True, cwd=cwd
    )


def make_tree(root, corrupt=True):
    """hdris/ with the bundled assets in a nested tree, plus a truncated EXR."""
    src = root / "hdris"
    for rel in GOOD:
        dst = src / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(os.path.join(ASSETS, os.path.basename(rel)), dst)
    if corrupt:
        (src / "bad").mkdir()
        data = open(os.path.join(ASSETS, "soft_latlong.exr"), "rb").read()
        (src / CORRUPT).write_bytes(data[: len(data) // 3])  # a cut-short download
    return src


def log_records(out, event="job"):
    with open(out / "shbake-batch.jsonl", encoding="utf-8") as f:
        recs = [json.loads(line) for line in f]
    return [r for r in recs if r["event"] == event]


def coeff_bytes(out):
    return {
        os.path.relpath(p, out): open(p, "rb").read()
        for p in sorted(glob.glob(str(out / "**" / "*.coeffs.json"), recursive=True))
    }


def test_cli_batch_names_failures_resume_force_settings(tmp_path):
    src = make_tree(tmp_path)
    out = tmp_path / "baked"
    pattern = str(src / "**" / "*.exr")
    r = run("batch", pattern, "-o", str(out), "--map-size", "32x16", "--jobs", "2")
    assert r.returncode == 3, r.stderr  # the only failure is a bad input file
    for stem in GOOD.values():
        cs = read_coeffs(str(out / f"{stem}.coeffs.json"))
        assert cs.order == 3 and cs.source["file"] == os.path.basename(stem) + ".exr"
        assert os.path.isfile(out / f"{stem}.irradiance.exr")
        text = (out / f"{stem}.coeffs.json").read_text()
        assert str(tmp_path) not in text  # no absolute paths
    assert not os.path.exists(out / "bad" / "corrupt.coeffs.json")
    assert "corrupt.exr" in r.stderr and "4 ok, 0 skipped, 1 failed" in r.stderr
    recs = log_records(out)
    assert sorted(x["status"] for x in recs) == ["failed", "ok", "ok", "ok", "ok"]
    bad = next(x for x in recs if x["status"] == "failed")
    assert bad["input"].endswith(CORRUPT) and bad["exit_code"] == 3
    assert "corrupt.exr" in bad["error"] and ("damaged" in bad["error"] or "cut" in bad["error"])
    ok = next(x for x in recs if x["status"] == "ok")
    assert ok["peak_rss_mib"] > 10 and ok["peak_rss_kind"].startswith("ru_maxrss")
    assert ok["seconds"] > 0 and ok["sha256"] and "T" in ok["time"]
    first = coeff_bytes(out)

    # second run: every good job is skipped, nothing is rewritten
    mtimes = {p: os.stat(out / p).st_mtime_ns for p in first}
    r = run("batch", pattern, "-o", str(out), "--map-size", "32x16", "--jobs", "1")
    assert r.returncode == 3 and "0 ok, 4 skipped, 1 failed" in r.stderr
    assert {p: os.stat(out / p).st_mtime_ns for p in first} == mtimes
    os.remove(src / CORRUPT)
    r = run("batch", pattern, "-o", str(out), "--map-size", "32x16", "-j", "1")
    assert r.returncode == 0 and "nothing to do" in r.stderr and "4 job(s)" in r.stderr
    # a missing irradiance map is redone alone; coeffs.json are byte-identical
    os.remove(out / "a" / "sky_cube.irradiance.exr")
    r = run("batch", pattern, "-o", str(out), "--map-size", "32x16", "-j", "1")
    assert r.returncode == 0 and "1 ok, 3 skipped" in r.stderr, r.stderr
    assert coeff_bytes(out) == first
    # --force redoes everything, with the same bytes
    r = run("batch", pattern, "-o", str(out), "--map-size", "32x16", "-j", "1", "--force")
    assert r.returncode == 0 and "4 ok, 0 skipped" in r.stderr
    assert coeff_bytes(out) == first
    # a changed setting (order) redoes everything; the reason is logged
    r = run(
        "batch",
        pattern,
        "-o",
        str(out),
        "--map-size",
        "32x16",
        "--order",
        "4",
        "-q",
        "-j",
        "1",
    )
    assert r.returncode == 0
    assert all(read_coeffs(str(out / p)).order == 4 for p in first)
    last = log_records(out)[-4:]
    assert all(x["status"] == "ok" and "order 3 -> 4" in x["reason"] for x in last)
    # -q: no progress, no summary; only the warnings that a result is wrong (here ringing)
    lines = r.stderr.splitlines()
    ring = [x["input"] for x in last if x["rings"]]
    assert ring and len(lines) == len(ring), r.stderr
    for line, inp in zip(lines, ring, strict=True):
        assert line.startswith(f"shbake: warning: {inp}: the SH irradiance is negative")
    # a changed input is redone
    shutil.copy(os.path.join(ASSETS, "soft_latlong.exr"), src / "sky_latlong.exr")
    r = run("batch", pattern, "-o", str(out), "--map-size", "32x16", "--order", "4", "-j", "1")
    assert r.returncode == 0 and "1 ok, 3 skipped" in r.stderr
    rec = [x for x in log_records(out)[-4:] if x["input"].endswith("sky_latlong.exr")]
    assert rec[0]["status"] == "ok" and "input changed" in rec[0]["reason"]


def test_kill_midway_leaves_no_partial_output_and_resumes(tmp_path):
    from shbake.io.images import write_image

    src = tmp_path / "in"
    src.mkdir()
    img = np.random.default_rng(7).random((256, 512, 3)).astype(np.float32)
    write_image(str(src / "m00.exr"), img, envmap="latlong")
    for i in range(1, 24):
        shutil.copy(src / "m00.exr", src / f"m{i:02d}.exr")
    out = tmp_path / "out"
    args = [sys.executable, "-m", "shbake", "batch", str(src / "*.exr"), "-o", str(out)]
    args += ["--jobs", "2", "--map-size", "128x64"]
    p = subprocess.Popen(
        args, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    t0 = time.monotonic()
    while time.monotonic() - t0 < 8 and not glob.glob(str(out / "*.coeffs.json")):
        time.sleep(0.01)
    os.killpg(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=30)
    assert p.returncode != 0
    present = glob.glob(str(out / "*.coeffs.json"))
    assert len(present) < 24  # stopped mid-way
    for f in present:
        read_coeffs(f)  # every coeffs.json present is complete and valid
    if p.returncode == 143:  # the handler ran (not killed during start-up)
        assert "interrupted by SIGTERM" in err
        recs = log_records(out)
        st = [x["status"] for x in recs]
        assert "interrupted" in st and len(st) == 24
        idle = sum(1 for x in recs if x["reason"] == "not started")
        assert f"{st.count('interrupted')} interrupted ({idle} of them not started)" in err
        assert log_records(out, "end")[-1]["not_started"] == idle
    # the next run completes, redoing only what was not finished
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert len(glob.glob(str(out / "*.coeffs.json"))) == 24
    assert len(glob.glob(str(out / "*.irradiance.exr"))) == 24
    assert f"{24 - len(present)} ok" in r.stderr or len(present) == 0
    assert not glob.glob(str(out / ".*"))  # no temporary file left behind


def test_jobs_and_dask_give_byte_identical_outputs(tmp_path):
    distributed = pytest.importorskip("distributed")
    import shbake

    src = make_tree(tmp_path, corrupt=False)
    paths = [str(src / rel) for rel in GOOD]
    opts = {"order": 5, "irradiance_map": "32x16"}
    r1 = shbake.bake_many(paths, tmp_path / "j1", jobs=1, **opts)
    r2 = shbake.bake_many(paths, tmp_path / "j2", jobs=2, **opts)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        r3 = shbake.bake_many(paths, tmp_path / "dk", scheduler=cluster.scheduler_address, **opts)
        workers = {x.worker.split("@")[0] for x in r3.results}
    assert [r.exit_code for r in (r1, r2, r3)] == [0, 0, 0]
    assert r3.mode.startswith("dask") and str(os.getpid()) not in workers
    a, b, c = (coeff_bytes(tmp_path / d) for d in ("j1", "j2", "dk"))
    assert len(a) == 4 and a == b == c
    for stem in GOOD.values():
        maps = [open(tmp_path / d / f"{stem}.irradiance.exr", "rb").read() for d in ("j1", "dk")]
        assert maps[0] == maps[1]
    # the same bytes as `shbake project`
    one = tmp_path / "one.json"
    r = run("project", paths[0], "-o", str(one), "--order", "5", "-q")
    assert r.returncode == 0 and one.read_bytes() == a["sky_latlong.coeffs.json"]


def test_manifest_per_job_options(tmp_path):
    src = make_tree(tmp_path, corrupt=False)
    (src / "jobs.jsonl").write_text(
        "\n".join(
            [
                json.dumps({"input": "sky_latlong.exr", "order": 2}),
                json.dumps(
                    {"input": "a/sky_cube.exr", "irradiance_map": "cube:8", "output": "c/q"}
                ),
                "",
                json.dumps({"input": str(src / "a/soft_latlong.exr"), "preview": True}),
                json.dumps({"input": "a/b/sky_cross.exr", "previews": True, "map_size": "8x4"}),
            ]
        )
        + "\n"
    )
    out = tmp_path / "baked"
    r = run(
        "batch", "--manifest", str(src / "jobs.jsonl"), "-o", str(out), "--order", "4", "-j", "1"
    )
    assert r.returncode == 0, r.stderr
    assert read_coeffs(str(out / "sky_latlong.coeffs.json")).order == 2
    assert read_coeffs(str(out / "c" / "q.coeffs.json")).order == 4
    from shbake.io.images import read_image

    cube = read_image(str(out / "c" / "q.irradiance.exr"))
    assert (cube.width, cube.height) == (8, 48)
    assert read_coeffs(str(out / "a" / "soft_latlong.coeffs.json")).order == 4
    assert os.path.getsize(out / "a" / "soft_latlong.preview.png") > 100
    assert os.path.getsize(out / "a" / "b" / "sky_cross.preview.png") > 100
    assert read_image(str(out / "a" / "b" / "sky_cross.irradiance.exr")).width == 8
    assert "4 ok" in r.stderr
    # 'preview' (the earlier key) still works, with a deprecation note in the log (and one
    # note line, which -q silences); 'previews' has none
    notes = {os.path.basename(x["input"]): x["notes"] for x in log_records(out)}
    assert notes["sky_cross.exr"] == [] and notes["sky_latlong.exr"] == []
    (note,) = notes["soft_latlong.exr"]
    assert "line 4" in note and "'preview' is deprecated" in note and "'previews'" in note
    assert "1 manifest line(s) use the key 'preview'" in r.stderr
    # both keys, with different values: a usage error naming the line
    (src / "two.jsonl").write_text('{"input": "sky_latlong.exr", "preview": true, "previews": 0}\n')
    r = run("batch", "--manifest", str(src / "two.jsonl"), "-o", str(tmp_path / "y"))
    assert r.returncode == 2 and "line 1" in r.stderr and "'previews' once" in r.stderr
    assert len(r.stderr.splitlines()) == 1 and not os.path.exists(tmp_path / "y")
    # a bad line is a usage error naming the line; nothing runs
    (src / "bad.jsonl").write_text('{"input": "sky_latlong.exr", "ordr": 3}\n')
    r = run("batch", "--manifest", str(src / "bad.jsonl"), "-o", str(tmp_path / "x"))
    assert r.returncode == 2 and "line 1" in r.stderr and "ordr" in r.stderr


def test_bake_and_bake_many_from_python(tmp_path):
    import shbake

    src = make_tree(tmp_path)
    res = shbake.bake(src / "sky_latlong.exr", tmp_path / "o", order=4, irradiance_map=(16, 8))
    assert isinstance(res, shbake.BakeResult) and res.status == "ok"
    assert res.coeffs.order == 4 and set(res.outputs) == {"coeffs", "irradiance_map"}
    assert res.written[-1] == res.outputs["coeffs"] and set(res.timings) >= {"read", "total"}
    again = shbake.bake(src / "sky_latlong.exr", tmp_path / "o", order=4, irradiance_map=(16, 8))
    assert again.status == "skipped" and again.written == []
    with pytest.raises(InputError, match="corrupt.exr"):
        shbake.bake(src / CORRUPT, tmp_path / "o")
    failed = shbake.bake(src / CORRUPT, tmp_path / "o", check=False)
    assert failed.status == "failed" and failed.exit_code == 3 and not failed.ok
    # bake_many: file:// URLs, input order kept, failures do not raise
    urls = ["file://" + str(src / rel) for rel in [*GOOD, CORRUPT]]
    many = shbake.bake_many(urls, "file://" + str(tmp_path / "m"), jobs=1, log=False)
    assert [x.status for x in many.results] == ["ok"] * 4 + ["failed"]
    assert many.exit_code == 3 and many.counts["failed"] == 1
    assert os.path.isfile(tmp_path / "m" / "a" / "b" / "sky_cross.coeffs.json")
    assert not os.path.exists(tmp_path / "m" / "shbake-batch.jsonl")
    # an fsspec file system (memory://): inputs fetched, outputs uploaded
    import fsspec

    fs = fsspec.filesystem("memory")
    fs.pipe("/shb/in/sky.exr", (src / "sky_latlong.exr").read_bytes())
    m = shbake.bake("memory://shb/in/sky.exr", "memory://shb/out", irradiance_map="16x8")
    assert m.status == "ok" and fs.isfile("/shb/out/sky.coeffs.json")
    assert fs.isfile("/shb/out/sky.irradiance.exr")
    assert (
        shbake.bake("memory://shb/in/sky.exr", "memory://shb/out", irradiance_map="16x8").status
        == "skipped"
    )


def test_exit_code_policy_and_lazy_import():
    from shbake.batch import BakeResult, BatchResult

    def res(status, code=0):
        return BakeResult("x", status, {}, exit_code=code)

    assert BatchResult([res("ok"), res("skipped")]).exit_code == 0
    assert BatchResult([res("ok"), res("failed", 3), res("failed", 3)]).exit_code == 3
    assert BatchResult([res("failed", 4)]).exit_code == 4
    assert BatchResult([res("failed", 3), res("failed", 4)]).exit_code == 1
    assert BatchResult([res("failed", 3)], signum=signal.SIGINT).exit_code == 130
    code = "import sys, shbake; assert 'shbake.batch' not in sys.modules; print(shbake.bake_many)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and "bake_many" in r.stdout, r.stderr


def _ring_counts(recs):
    return sum(1 for x in recs if x["rings"]), sum(1 for x in recs if x["rings"] is not None)


def test_ringing_in_the_log_and_the_summary(tmp_path):
    import shbake
    from shbake.lights import read_lights
    from shbake.render import ringing_report

    src = make_tree(tmp_path, corrupt=False)
    paths = [str(src / "sky_latlong.exr"), str(src / "a" / "soft_latlong.exr")]
    out = tmp_path / "o"
    res = shbake.bake_many(paths, out, jobs=1)
    ring, calm = res.results
    assert ring.rings is True and calm.rings is False and len(res.ringing) == 1
    for r in res.results:  # the report of the coefficients written
        cs = read_coeffs(r.outputs["coeffs"])
        want = ringing_report(cs.irradiance, cs.channels, read_lights(cs))
        assert r.ringing["min"] == pytest.approx(want["min"], rel=1e-9, abs=1e-12)
        assert r.ringing["direction"] == pytest.approx(want["direction"], abs=1e-6)
    assert "1 of 2 ring (negative irradiance" in res.summary()
    recs = log_records(out)
    assert [x["rings"] for x in recs] == [True, False]
    assert recs[0]["min_irradiance"] < 0 < recs[1]["min_irradiance"]
    assert recs[0]["ringing"]["mean"] > 0 and len(recs[0]["ringing"]["direction"]) == 3
    assert log_records(out, "end")[-1]["ringing"] == 1
    # a re-run skips both and still knows which rings (from the coeffs.json on disk)
    again = shbake.bake_many(paths, out, jobs=1)
    assert again.counts["skipped"] == 2 and [r.rings for r in again.results] == [True, False]
    assert "nothing to do" in again.summary() and "1 of 2 ring" in again.summary()
    # the command line prints it in its summary
    r = run("batch", str(src / "**" / "*.exr"), "-o", str(tmp_path / "c"), "-j", "1")
    assert r.returncode == 0, r.stderr
    k, known = _ring_counts(log_records(tmp_path / "c"))
    assert known == 4 and f"{k} of 4 ring" in r.stderr


def test_an_interrupted_batch_says_how_many_were_not_started(tmp_path):
    import shbake
    from shbake.batch import run_jobs

    src = make_tree(tmp_path, corrupt=False)
    paths = [str(src / rel) for rel in GOOD]
    jobs = shbake.batch.plan_jobs(paths, str(tmp_path / "o"))

    def stop_after_first(res):  # the signal arrives between two jobs
        if res.status == "ok":
            os.kill(os.getpid(), signal.SIGINT)

    res = run_jobs(jobs, n_jobs=1, log_path=str(tmp_path / "o" / "log.jsonl"),
                   on_result=stop_after_first)  # fmt: skip
    assert res.signum == signal.SIGINT and res.exit_code == 130
    assert [r.status for r in res.results] == ["ok"] + ["interrupted"] * 3
    assert res.not_started == 3 and all(r.reason == "not started" for r in res.results[1:])
    assert "3 interrupted (3 of them not started)" in res.summary()
    with open(tmp_path / "o" / "log.jsonl", encoding="utf-8") as f:
        end = [json.loads(line) for line in f][-1]
    assert end["event"] == "end" and end["not_started"] == 3 and end["interrupted"] == 3
    # the next run does exactly those
    again = run_jobs(jobs, n_jobs=1)
    assert [r.status for r in again.results] == ["skipped"] + ["ok"] * 3


def test_default_jobs_is_this_process_joined_by_workers_when_worth_it(tmp_path, monkeypatch):
    import shbake
    from shbake.batch import runner
    from shbake.io import images

    src = make_tree(tmp_path, corrupt=False)
    paths = [str(src / rel) for rel in GOOD]
    paths += [str(src / f"copy{i}.exr") for i in range(6)]
    for p in paths[4:]:
        shutil.copy(src / "sky_latlong.exr", p)
    assert shbake.bake_many(paths, tmp_path / "j1", jobs=1).exit_code == 0
    me = str(os.getpid())
    monkeypatch.setattr(runner, "_cpus", lambda: 2)
    start = runner._Warmup.__init__

    def started_at_once(self, *args):  # the pool is up for the next job (not timed)
        start(self, *args)
        self.ready.wait(60)

    monkeypatch.setattr(runner._Warmup, "__init__", started_at_once)
    # the rest is never long enough: all in this process
    monkeypatch.setattr(runner, "POOL_WARMUP_SECONDS", float("inf"))
    here = shbake.bake_many(paths, tmp_path / "here")
    assert here.mode == "in-process (no pool: the rest was too short)"
    assert {r.worker.split("@")[0] for r in here.results} == {me}
    # long enough: a pool of one worker is started after the first job and, once up
    # (here at once), takes jobs from the same queue as this process, which bakes on
    # (with its share of the decode threads, restored after)
    monkeypatch.setattr(runner, "POOL_WARMUP_SECONDS", 0.0)
    res = shbake.bake_many(paths, tmp_path / "auto")
    assert res.exit_code == 0 and res.mode == "in-process, joined by 1 pool worker(s) from job 2"
    pids = [r.worker.split("@")[0] for r in res.results]
    assert pids[0] == me and len(set(pids[1:]) - {me}) == 1
    assert images.DECODE_THREADS is None
    pool = log_records(tmp_path / "auto", "pool")
    assert pool[0]["workers"] == 1 and pool[0]["from_job"] == 2
    assert log_records(tmp_path / "auto", "end")[-1]["mode"] == res.mode
    # a batch of big local inputs starts the pool with its first job
    monkeypatch.setattr(runner, "POOL_WARMUP_SECONDS", float("inf"))
    monkeypatch.setattr(runner, "EAGER_POOL_BYTES", 1)
    eager = shbake.bake_many(paths, tmp_path / "eager")
    assert eager.mode.startswith("in-process, joined by 1 pool worker(s) from job ")
    assert len({r.worker for r in eager.results}) == 2
    outs = [coeff_bytes(tmp_path / d) for d in ("j1", "here", "auto", "eager")]
    assert len(outs[0]) == 10 and all(o == outs[0] for o in outs)


def test_bake_without_an_output_folder_writes_into_the_working_directory(
    tmp_path, monkeypatch, caplog
):
    import logging

    import shbake

    src = make_tree(tmp_path, corrupt=False)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    with caplog.at_level(logging.INFO, logger="shbake.batch"):
        res = shbake.bake(str(src / "a" / "soft_latlong.exr"), irradiance_map="16x8")
    assert res.status == "ok" and res.output_dir == str(work)
    assert res.outputs == {
        "coeffs": str(work / "soft_latlong.coeffs.json"),
        "irradiance_map": str(work / "soft_latlong.irradiance.exr"),
    }
    assert sorted(res.written) == sorted(res.outputs.values())
    assert all(os.path.isfile(p) for p in res.written)
    assert not glob.glob(str(src / "a" / "*.json"))  # nothing next to the input
    assert f"in {work}" in res.summary() and "soft_latlong.coeffs.json" in res.summary()
    assert any(str(work) in m and "ok" in m for m in caplog.messages)
    # a relative folder is taken as given, below the working directory
    rel = shbake.bake(str(src / "a" / "soft_latlong.exr"), "sub")
    assert rel.outputs["coeffs"] == os.path.join("sub", "soft_latlong.coeffs.json")
    assert os.path.isfile(work / "sub" / "soft_latlong.coeffs.json")


def test_a_script_without_a_main_guard_gets_an_error_not_a_hang(tmp_path):
    src = make_tree(tmp_path, corrupt=False)
    script = tmp_path / "unguarded.py"
    script.write_text(
        "import glob, shbake\n"
        f"paths = sorted(glob.glob({str(src / '**' / '*.exr')!r}, recursive=True))\n"
        f"r = shbake.bake_many(paths, {str(tmp_path / 'o')!r}, jobs=2)\n"
        "print(r.summary())\n"
        "raise SystemExit(r.exit_code)\n"
    )
    p = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    # each worker refuses to run the batch again as it imports the script, and the
    # batch fails its jobs (rather than every worker starting a batch of its own)
    assert p.returncode == 1 and "4 failed" in p.stdout, p.stdout
    assert "if __name__ == '__main__':" in p.stderr, p.stderr[-2000:]


# --------------------------------------------------------------------------- warnings


def write_png8(path, lin):
    """An 8-bit sRGB PNG of the linear ``lin`` (clipped at 1), written with OpenImageIO."""
    import colour
    import OpenImageIO as oiio

    code = np.clip(colour.cctf_encoding(np.clip(lin, 0, 1), function="sRGB"), 0, 1) * 255 + 0.5
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(lin.shape[1], lin.shape[0], 3, "uint8"))
    out.write_image(code.astype(np.uint8))
    out.close()


def warning_lines(stderr):
    return [x for x in stderr.splitlines() if x.startswith("shbake: warning: ")]


def test_quiet_batch_still_says_which_results_are_wrong(tmp_path):
    """-q silences the progress, the notes and the summary, never a warning that a result
    is wrong: one line per warning per job, as `shbake project -q` prints for the map."""
    from conftest import sun_sky

    from shbake.io.images import write_image

    src = tmp_path / "hd"
    src.mkdir()
    shutil.copy(os.path.join(ASSETS, "sky_latlong.exr"), src / "ring.exr")  # rings at order 3
    shutil.copy(os.path.join(ASSETS, "soft_latlong.exr"), src / "calm.exr")
    write_png8(src / "ldr.png", sun_sky(128, 64) / 4)  # 8-bit: the sun is clipped
    img = np.ones((32, 64, 3), np.float32)
    img[5, 7:10] = -1e-3  # a DWAB-like speck (3 texels, 9 values): 0.1% of the mean, below the 1%
    write_image(str(src / "speck.exr"), img, envmap="latlong")
    img[5, 7:10] = -0.5  # 50% of the mean: a warning
    write_image(str(src / "neg.exr"), img, envmap="latlong")
    out = tmp_path / "out"
    r = run("batch", str(src / "*"), "-o", str(out), "-q", "--previews")
    assert r.returncode == 0, r.stderr
    recs = {os.path.basename(x["input"]): x for x in log_records(out)}
    lines = r.stderr.splitlines()
    assert lines == warning_lines(r.stderr)  # nothing but warnings
    by = {name: [x for x in lines if f"{src / name}:" in x] for name in recs}
    assert len(lines) == sum(len(v) for v in by.values())  # each names its input
    assert by["calm.exr"] == [] and by["speck.exr"] == []
    # ringing: the minimum as a percentage of the mean; the remedies are in the log
    (ring,) = by["ring.exr"]
    rep = recs["ring.exr"]["ringing"]
    assert rep["min"] < 0 and f"({100 * rep['min'] / rep['mean']:.3g}% of the mean)" in ring
    assert ring.endswith("its measured remedies are in the log")
    assert "--window optimal removes it for" in recs["ring.exr"]["remedies"]
    assert recs["calm.exr"]["remedies"] is None
    # the 8-bit input: once, although the preview reads the map a second time
    assert [x for x in by["ldr.png"] if "8-bit image" in x] == [
        f"shbake: warning: {w}" for w in recs["ldr.png"]["warnings"] if "8-bit" in w
    ]
    assert len([x for x in by["ldr.png"] if "8-bit image" in x]) == 1
    assert "highlight is clipped" in by["ldr.png"][0]
    # negative texels: a warning beyond the threshold, a note (log only) below it
    (neg,) = by["neg.exr"]
    assert "kept 9 negative values down to -0.5" in neg
    assert recs["neg.exr"]["notes"] == []
    (note,) = recs["speck.exr"]["notes"]
    assert "kept 9 negative values down to -0.001" in note and recs["speck.exr"]["warnings"] == []
    # what project -q prints for the same map, the same warnings
    for name in ("ldr.png", "neg.exr"):
        p = run("project", str(src / name), "-o", str(tmp_path / "p.json"), "-q")
        assert warning_lines(p.stderr)[0] == by[name][0], p.stderr
    # a re-run skips them all: they were warned of when baked (and the summary counts ringing)
    again = run("batch", str(src / "*"), "-o", str(out), "-q", "--previews")
    assert again.returncode == 0 and again.stderr == ""
    summary = run("batch", str(src / "*"), "-o", str(out), "--previews").stderr
    assert "nothing to do" in summary and "1 of 5 ring" in summary


def test_a_missed_tolerance_is_a_warning_per_job_also_with_quiet(tmp_path):
    src = make_tree(tmp_path, corrupt=False)
    write_png8(src / "ldr.png", np.full((32, 64, 3), 0.5))
    out = tmp_path / "out"
    r = run("batch", str(src / "**" / "*"), "-o", str(out), "-q", "--order", "auto",
            "--tolerance", "0.05%")  # fmt: skip
    assert r.returncode == 0, r.stderr
    missed = []
    for x in log_records(out):
        cs = read_coeffs(x["outputs"]["coeffs"])
        if not cs.extra["prediction"]["met"]:
            missed.append(x["input"])
    assert len(missed) >= 2  # the synthetic suns need more than 16 orders for 0.05%
    lines = [x for x in warning_lines(r.stderr) if "meets --tolerance" in x]
    assert len(lines) == len(missed)
    for inp in missed:
        (line,) = [x for x in lines if f" {inp}:" in x]
        assert line.startswith(f"shbake: warning: {inp}: no order up to 16 meets --tolerance 0.05%")
    assert len(r.stderr.splitlines()) == len(warning_lines(r.stderr))  # -q: nothing else
    # without -q the same lines, and the summary keeps its counts
    r = run("batch", str(src / "**" / "*"), "-o", str(tmp_path / "o2"), "--order", "auto",
            "--tolerance", "0.05%", "-j", "1")  # fmt: skip
    assert [x for x in warning_lines(r.stderr) if "meets --tolerance" in x] == [
        line.replace(str(out), str(tmp_path / "o2")) for line in lines
    ]
    assert "5 ok, 0 skipped, 0 failed" in r.stderr and "with warnings (in the log)" in r.stderr


# --------------------------------------------------------------------------- previews


def test_previews_are_the_pictures_project_draws(tmp_path):
    """batch --previews and bake(preview=True) write what `project --preview` writes: the
    source panel beside the irradiance, labelled, with quantities and chromaticities."""
    import shbake

    src = make_tree(tmp_path, corrupt=False)
    r = run("batch", str(src / "**" / "*.exr"), "-o", str(tmp_path / "b"), "--previews")
    assert r.returncode == 0, r.stderr
    for rel, stem in GOOD.items():
        want = tmp_path / f"{os.path.basename(stem)}.png"
        p = run("project", str(src / rel), "-o", str(tmp_path / "c.json"), "--preview", str(want))
        assert p.returncode == 0, p.stderr
        assert (tmp_path / "b" / f"{stem}.preview.png").read_bytes() == want.read_bytes()
    one = shbake.bake(src / "a" / "sky_cube.exr", tmp_path / "one", preview=True)
    assert open(one.outputs["preview"], "rb").read() == (tmp_path / "sky_cube.png").read_bytes()


# --------------------------------------------------------------------------- vocabulary


def test_batch_says_previews_and_map_size(tmp_path):
    m = os.path.join(ASSETS, "soft_latlong.exr")
    out = tmp_path / "out"
    # project's --preview FILE habit: one line, exit 2, nothing written, p.png not an input
    for args in (["--preview", "p.png"], ["--preview"]):
        r = run("batch", m, "-o", str(out), *args, cwd=tmp_path)
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert "batch writes one preview per map" in r.stderr and "--previews" in r.stderr
        assert "no such file" not in r.stderr and not out.exists()
    r = run("batch", m, "-o", str(out), "--previews", "--map-size", "16x8", "-q")
    assert r.returncode == 0 and r.stderr == ""
    assert os.path.isfile(out / "soft_latlong.preview.png")
    # the earlier --irradiance-map WxH: accepted, with a warning naming --map-size (also -q)
    r = run("batch", m, "-o", str(tmp_path / "o2"), "--irradiance-map", "24x12", "-q")
    assert r.returncode == 0
    assert r.stderr.splitlines() == [
        "shbake: warning: --irradiance-map is deprecated on batch: write --map-size 24x12 "
        "(on project, --irradiance-map names an EXR file)"
    ]
    from shbake.io.images import read_image

    im = read_image(str(tmp_path / "o2" / "soft_latlong.irradiance.exr"))
    assert (im.width, im.height) == (24, 12)
    # ... a file name there (project's meaning) is a usage error naming --map-size
    r = run("batch", m, "-o", str(tmp_path / "o3"), "--irradiance-map", "irr.exr")
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1
    assert "--map-size WxH|cube:N" in r.stderr and not (tmp_path / "o3").exists()
    r = run("batch", m, "-o", str(tmp_path / "o3"), "--irradiance-map", "8x4", "--map-size", "16x8")
    assert r.returncode == 2 and "give --map-size once" in r.stderr
    # the Python spellings: previews= and map_size= are preview= and irradiance_map=
    import shbake

    res = shbake.bake_many([m], tmp_path / "py", previews=True, map_size="8x4", jobs=1, log=False)
    assert set(res.results[0].outputs) == {"coeffs", "irradiance_map", "preview"}
    assert read_image(res.results[0].outputs["irradiance_map"]).width == 8


# --------------------------------------------------------------------------- the pool's start


def test_a_batch_ending_while_its_pool_starts_prints_no_traceback(tmp_path):
    """The race: a batch that ends while the pool it started in the background is still
    starting its workers (a worker unpickling the pool's queues after this process unlinked
    their semaphores died with a FileNotFoundError traceback, about 4 runs in 5 here)."""
    src = tmp_path / "hd"
    src.mkdir()
    for name in ("sky_latlong.exr", "sky_cube.exr", "sky_cross.exr", "soft_latlong.exr"):
        shutil.copy(os.path.join(ASSETS, name), src / name)
    write_png8(src / "ldr.png", np.full((64, 128, 3), 0.4))
    for k in range(6):
        out = tmp_path / f"o{k}"
        r = run("batch", str(src / "*"), "-o", str(out), "-q")  # default --jobs
        assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.splitlines() == warning_lines(r.stderr)
        assert len(glob.glob(str(out / "*.coeffs.json"))) == 5


def _watch_warmups(monkeypatch, runner):
    made = []
    start = runner._Warmup.__init__

    def init(self, *args, **kw):
        start(self, *args, **kw)
        made.append(self)

    monkeypatch.setattr(runner._Warmup, "__init__", init)
    return made


def test_the_batch_waits_for_workers_being_started_never_for_the_forkserver(tmp_path, monkeypatch):
    import threading

    from shbake.batch import plan_jobs, run_jobs, runner

    src = make_tree(tmp_path, corrupt=False)
    jobs = plan_jobs([str(src / rel) for rel in GOOD], str(tmp_path / "o"))
    monkeypatch.setattr(runner, "_cpus", lambda: 2)
    monkeypatch.setattr(runner, "POOL_WARMUP_SECONDS", 0.0)  # a pool after the first job
    made = _watch_warmups(monkeypatch, runner)
    # 1. the batch ends while the workers are being started: it returns once they are
    # up and the pool is shut down, never with a worker half started
    making = threading.Event()
    real_make = runner._make_pool

    def slow_make(*args):
        making.set()
        time.sleep(0.3)  # workers that take long to start
        return real_make(*args)

    monkeypatch.setattr(runner, "_make_pool", slow_make)

    def end_while_making(res):
        if res.input == jobs[-1].input:
            assert making.wait(60)

    res = run_jobs(jobs, on_result=end_while_making)
    assert res.exit_code == 0 and res.mode.startswith("in-process (no pool: ")
    (warm,) = made
    assert warm.ready.is_set() and warm.stage == "done" and warm.pool is None
    assert not warm.thread.is_alive() and warm.error is None
    # 2. the batch ends while the forkserver starts: it does not wait; no pool is made
    made.clear()
    server = threading.Event()
    monkeypatch.setattr(runner, "_start_forkserver", lambda ctx: server.wait(60))
    monkeypatch.setattr(runner, "_make_pool", lambda *a: pytest.fail("a pool was made"))
    res = run_jobs(jobs, force=True)
    (warm,) = made
    assert res.exit_code == 0 and warm.stage == "server" and not warm.ready.is_set()
    assert res.mode == "in-process (no pool: the batch ended before the pool was up)"
    server.set()
    warm.thread.join(60)
    assert warm.ready.is_set() and warm.pool is None and warm.stage == "done"


# --------------------------------------------------------------------------- interruption


def test_counts_after_an_interruption_agree(tmp_path, monkeypatch, capsys):
    """done = finished jobs; the not started are said as such; ringing is counted over the
    jobs that have a ringing report (ok or skipped), said as 'k of n'."""
    from shbake import outputs
    from shbake.batch import plan_jobs, run_jobs

    src = make_tree(tmp_path, corrupt=False)
    order = ["sky_latlong.exr", "a/sky_cube.exr", "a/b/sky_cross.exr", "a/soft_latlong.exr"]
    jobs = plan_jobs([str(src / rel) for rel in order], str(tmp_path / "o"))
    write = outputs.ProjectOutputs.write
    calls = []

    def interrupted_while_writing(self):  # the second job: its ringing report is made
        calls.append(self.report)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)  # the handler raises in here
        return write(self)

    monkeypatch.setattr(outputs.ProjectOutputs, "write", interrupted_while_writing)
    log = tmp_path / "o" / "log.jsonl"
    res = run_jobs(jobs, n_jobs=1, progress=True, log_path=str(log))
    assert res.signum == signal.SIGINT and res.exit_code == 130
    assert [r.status for r in res.results] == ["ok", "interrupted", "interrupted", "interrupted"]
    assert [r.reason for r in res.results[1:]] == ["stopped while running", "not started",
                                                   "not started"]  # fmt: skip
    assert calls[1]["min"] < 0  # the interrupted job rang, but wrote nothing: not counted
    assert res.results[1].ringing is None and res.results[1].rings is None
    assert len(res.ringing) == 1 and res.ringing_known == 1
    assert "1 ok, 0 skipped, 0 failed, 3 interrupted (2 of them not started), 1 of 1 ring" in (
        res.summary()
    )
    progress = [x for x in capsys.readouterr().err.splitlines() if "done (" in x]
    assert progress[-1].startswith(
        "shbake batch: 1/4 done (1 ok, 0 skipped, 0 failed), 3 interrupted (2 not started) after"
    )
    with open(log, encoding="utf-8") as f:
        recs = [json.loads(line) for line in f]
    end = recs[-1]
    assert (end["ok"], end["interrupted"], end["not_started"]) == (1, 3, 2)
    assert (end["ringing"], end["ringing_of"]) == (1, 1)
    assert [x["rings"] for x in recs if x["event"] == "job"] == [True, None, None, None]
