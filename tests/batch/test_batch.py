"""``semloc batch``: the per-scan stages on a Dask cluster, one database writer.

Most tests share one LocalCluster of 2 workers (threads of this process); the killed
worker test starts its own cluster of 2 worker processes, the killed client test runs
``semloc batch`` in a subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed", reason="needs semloc[dask]")

from semloc.batch import (  # noqa: E402
    BatchConfig,
    local_cluster,
    run_batch,
    run_scan,
    scan_cost,
    worker_environment,
)
from semloc.cli.app import main  # noqa: E402
from semloc.database import PlaceDatabase  # noqa: E402
from semloc.database.rows import content_hash  # noqa: E402
from semloc.io.ply import write_ply  # noqa: E402
from semloc.io.scan import ScanInfo, write_scan_info  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SUMMARY_KEYS = {
    "db", "scheduler", "workers", "stages", "scans", "added", "skipped", "failed",
    "failures", "added_scans", "skipped_scans", "in_database", "seconds", "add_seconds",
    "scans_per_minute", "stage_seconds", "task_seconds", "task_cpu_seconds", "per_worker",
}  # fmt: skip
STAGES = {"hash", "segment", "fuse", "describe", "cloud"}


def _write_scans(root: Path, box_room, n: int, spacing: float = 0.06) -> list[Path]:
    """n scan folders (scan.json, labelled cloud.ply), two per place; the first one
    records a map_pose."""
    folders = []
    for k in range(n):
        points, labels = box_room(seed=k, spacing=spacing)
        room = k // 2  # the rooms differ by what their two boxes are
        labels = labels.copy()
        labels[labels == 7] = (7, 6, 10, 14, 19)[room % 5]
        labels[labels == 5] = (5, 8, 11, 3, 4)[room % 5]
        folder = root / f"room{k // 2}-{'ab'[k % 2]}{k}"
        extra = {}
        if k == 0:
            pose = np.eye(4)
            pose[:3, 3] = [1.0, 2.0, 0.0]
            extra["map_pose"] = pose.tolist()
        write_scan_info(ScanInfo(path=folder, name=folder.name, place=f"room{k // 2}",
                                 condition="full", extra=extra))  # fmt: skip
        write_ply(folder / "cloud.ply", points, None, {"label": labels.astype(np.int32)})
        folders.append(folder)
    return folders


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of 2 workers (one thread each) in this process, reachable over TCP."""
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as c:
        yield c


@pytest.fixture(scope="module")
def client(cluster):
    with distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def scan_root(tmp_path_factory, box_room):
    root = tmp_path_factory.mktemp("scans")
    _write_scans(root, box_room, 6)
    return root


@pytest.fixture
def scans(scan_root):
    return sorted(p for p in scan_root.iterdir() if p.is_dir())


def _table(db: Path, sql: str) -> list[tuple]:
    con = sqlite3.connect(db)
    try:
        return sorted(con.execute(sql).fetchall())
    finally:
        con.close()


def _rows(db: Path) -> dict[str, list[tuple]]:
    return {
        "places": _table(
            db, "SELECT scan, place, condition, bosw, boswp, objects, graph FROM places"
        ),
        "clouds": _table(db, "SELECT scan, cloud FROM clouds"),
        "stats": _table(db, "SELECT * FROM stats"),
        "map_poses": _table(db, "SELECT scan, pose FROM map_poses"),
        "hashes": _table(db, "SELECT scan, hash FROM hashes"),
    }


@pytest.mark.slow
def test_two_workers_add_every_scan_as_db_add_does(tmp_path, client, scans, capsys):
    """The same rows, statistics, clouds, map poses and hashes as `db add`, and the same
    decision for every query."""
    batch_db, add_db = tmp_path / "batch.db", tmp_path / "add.db"
    summary = run_batch(scans, batch_db, client=client)
    assert summary.failed == [] and sorted(summary.added) == sorted(map(str, scans))
    assert summary.workers == 2
    per_worker = summary.to_json()["per_worker"]
    assert sum(w["tasks"] for w in per_worker.values()) == len(scans)
    for w in per_worker.values():
        assert w["task_seconds"] > 0 and w["cpu_seconds"] >= w["system_seconds"] >= 0
        assert w["cpu_seconds"] > 0 and w["page_faults"] >= 0
    assert not any((s / "place.json").exists() for s in scans)  # workers write nothing
    assert main(["db", "add", str(add_db), *map(str, scans)]) == 0
    a, b = _rows(batch_db), _rows(add_db)
    assert len(a["places"]) == len(scans) and len(a["map_poses"]) == 1
    assert len(a["clouds"]) == len(scans) and len(a["hashes"]) == len(scans)
    assert a == b
    capsys.readouterr()
    # the dense decision (clouds) for one query, the paper's rule for two more
    for s, preset in ((scans[0], "default"), (scans[3], "paper"), (scans[4], "paper")):
        docs = []
        for db in (batch_db, add_db):
            args = ["db", "query", str(db), str(s), "--exclude-self", "--preset", preset]
            assert main([*args, "--json"]) == 0
            docs.append(json.loads(capsys.readouterr().out))
        # row ids follow the order scans were added in (completion order for a batch):
        # only the order of tied candidates may differ
        for d in docs:
            d["candidates"].sort(key=lambda c: (-c["score"], c["scan"]))
        assert docs[0]["candidates"] and docs[0] == docs[1]


def test_failing_scan_is_listed_and_the_others_are_added(tmp_path, cluster, scans, capsys):
    bad = tmp_path / "broken"
    write_scan_info(ScanInfo(path=bad, name="broken", place="room9"))
    (bad / "cloud.ply").write_bytes(b"ply\nformat nonsense\n")
    db = tmp_path / "p.db"
    args = ["batch", *map(str, scans[:3]), str(bad), "--db", str(db)]
    code = main([*args, "--scheduler", cluster.scheduler_address, "--json"])
    out, err = capsys.readouterr()
    doc = json.loads(out)
    assert code == 1
    assert set(doc) == SUMMARY_KEYS and set(doc["stage_seconds"]) == STAGES
    assert (doc["scans"], doc["added"], doc["failed"], doc["skipped"]) == (4, 3, 1, 0)
    assert doc["failures"][0]["scan"] == str(bad)
    assert "cloud.ply" in doc["failures"][0]["error"]
    assert "\n" not in doc["failures"][0]["error"]
    assert f"failed: {bad}" in err and "Traceback" not in err
    assert f"{bad}: {bad}" not in err  # the scan is named once
    assert doc["in_database"] == 3 and doc["workers"] == 2
    with PlaceDatabase.open(db) as database:
        assert sorted(database.scans()) == sorted(s.name for s in scans[:3])
    # once the scan is repaired, a re-run adds it and skips the others
    write_scan_info(ScanInfo(path=bad, name="broken", place="room9"))
    points = np.random.default_rng(0).uniform(0, 2, (500, 3))
    write_ply(bad / "cloud.ply", points, None, {"label": np.full(500, 5, np.int32)})
    code = main([*args, "--scheduler", cluster.scheduler_address, "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and (doc["added"], doc["skipped"], doc["failed"]) == (1, 3, 0)


def test_changed_scan_is_a_failure_unless_replace(tmp_path, client, box_room, capsys):
    scans = _write_scans(tmp_path / "s", box_room, 2)
    db = tmp_path / "p.db"
    assert len(run_batch(scans, db, client=client).added) == 2
    old = content_hash(scans[1])
    points, labels = box_room(seed=7, spacing=0.06)
    write_ply(scans[1] / "cloud.ply", points, None, {"label": labels.astype(np.int32)})
    assert content_hash(scans[1]) != old
    s = run_batch(scans, db, client=client)
    assert s.skipped == [str(scans[0])] and s.added == []
    assert "other content (use --replace)" in s.failed[0]["error"]
    s = run_batch(scans, db, client=client, replace=True)
    assert s.skipped == [str(scans[0])] and s.added == [str(scans[1])] and not s.failed
    with PlaceDatabase.open(db) as database:
        assert database.content_hashes()[scans[1].name] == content_hash(scans[1])
        assert len(database) == 2 and database.check() == []


@pytest.mark.slow
def test_killed_client_resumes_and_adds_every_scan_once(tmp_path, box_room, client):
    """SIGKILL the client mid-run; the re-run skips what was added and adds the rest."""
    scans = _write_scans(tmp_path / "s", box_room, 10, spacing=0.04)
    db = tmp_path / "p.db"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    cmd = [sys.executable, "-m", "semloc.cli.app", "batch", *map(str, scans), "--db", str(db),
           "--workers", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    done = 0
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if db.exists() and db.stat().st_size:
                try:
                    done = _table(db, "SELECT COUNT(*) FROM places")[0][0]
                except sqlite3.Error:
                    done = 0  # the table is being created
                if done >= 2:
                    break
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        try:  # the cluster's worker processes the client left behind
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert proc.returncode == -signal.SIGKILL
    killed_at = _table(db, "SELECT COUNT(*) FROM places")[0][0]
    assert 2 <= killed_at < len(scans), "the client finished before it was killed"
    s = run_batch(scans, db, client=client)
    assert len(s.skipped) == killed_at and len(s.added) == len(scans) - killed_at
    assert not s.failed
    names = [r[0] for r in _table(db, "SELECT scan FROM places")]
    assert sorted(names) == sorted(p.name for p in scans)  # every scan exactly once
    with PlaceDatabase.open(db) as database:
        assert database.check() == [] and len(database.content_hashes()) == len(scans)


@pytest.mark.slow
def test_killed_worker_loses_no_scan(tmp_path, box_room):
    """Kill a worker process while it runs a scan: the scheduler reruns the scan on
    another worker and every scan ends in the database exactly once."""
    scans = _write_scans(tmp_path / "s", box_room, 6, spacing=0.04)
    db = tmp_path / "p.db"
    killed: list[int] = []
    with local_cluster(2) as cluster, distributed.Client(cluster) as c:

        def on_event(kind, scan):
            if killed or kind != "added":
                return
            busy = [w for w, keys in c.processing().items() if keys]
            if busy:
                pid = c.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)

        s = run_batch(scans, db, client=c, on_event=on_event)
        c.wait_for_workers(2, timeout=60)
        # the worker its nanny restarted starts with the same environment
        env = c.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_", "unset"))
    assert killed, "no worker was busy when the first scan finished"
    assert set(env.values()) == {"unset"} and len(env) == 2
    assert not s.failed and sorted(s.added) == sorted(map(str, scans))
    names = [r[0] for r in _table(db, "SELECT scan FROM places")]
    assert sorted(names) == sorted(p.name for p in scans)


def test_task_writes_nothing_and_hash_covers_inputs_only(tmp_path, box_room):
    (scan,) = _write_scans(tmp_path, box_room, 1)
    before = sorted(p.name for p in scan.iterdir())
    r = run_scan(scan, BatchConfig())
    assert sorted(p.name for p in scan.iterdir()) == before
    assert r.row.content_hash == content_hash(scan) and r.row.map_pose is not None
    assert isinstance(r.row.cloud, bytes)  # encoded on the worker: ~20 KB sent back
    assert set(r.seconds) == STAGES and r.seconds["describe"] > 0
    (scan / "place.json").write_text("{}")  # an output next to a cloud is not an input
    assert content_hash(scan) == r.row.content_hash
    assert content_hash(scan, "fuse+describe") != r.row.content_hash


def test_segment_needs_fuse_and_bad_scheduler_are_one_line(tmp_path, scans, capsys, monkeypatch):
    monkeypatch.setattr("semloc.batch.client.CONNECT_TIMEOUT", 1.0)
    db = tmp_path / "p.db"
    assert main(["batch", str(scans[0]), "--db", str(db), "--segment", "sim"]) == 1
    err = capsys.readouterr().err
    assert "--segment needs --fuse" in err and len(err.strip().splitlines()) == 1
    code = main(["batch", str(scans[0]), "--db", str(db), "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 1 and "--scheduler" in err and len(err.strip().splitlines()) == 1


def test_without_dask_exit_1_names_the_extra(tmp_path, scans, monkeypatch, capsys):
    import builtins

    real = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name.split(".")[0] in ("dask", "distributed"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    assert main(["batch", str(scans[0]), "--db", str(tmp_path / "p.db")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "semloc[dask]" in err
    assert not (tmp_path / "p.db").exists()
    assert main(["evaluate", str(scans[0].parent), "--scheduler", "local"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "semloc[dask]" in err


@pytest.mark.slow
def test_segment_fuse_row_is_what_segment_fuse_db_add_store(tmp_path):
    """--segment sim --fuse in memory gives the row of `semloc segment`, `semloc fuse`
    and `db add` run on a copy of the same rendered scan."""
    import shutil

    from semloc.database.rows import scan_row

    out = tmp_path / "sim"
    args = ["sim", str(out), "--render", "--frames", "3", "--rooms", "1", "--scans", "1"]
    assert main([*args, "--once", "0", "--twins", "0"]) == 0
    (scan,) = [p for p in out.iterdir() if p.is_dir()]
    copy = tmp_path / "copy"
    shutil.copytree(scan, copy)
    config = BatchConfig(segment="sim", fuse=True)
    r = run_scan(scan, config)
    assert not (scan / "semantics").exists() and not (scan / "fused.ply").exists()
    assert r.seconds["segment"] > 0 and r.seconds["fuse"] > 0
    assert main(["segment", str(copy), "--model", "sim"]) == 0
    assert main(["fuse", str(copy)]) == 0
    ref = scan_row(copy)
    a, b = r.row.place, ref.place
    assert a.scan == b.scan and len(a.objects) == len(b.objects) > 0
    np.testing.assert_array_equal(a.bosw, b.bosw)
    np.testing.assert_array_equal(a.boswp, b.boswp)
    np.testing.assert_array_equal(a.objects.centers, b.objects.centers)
    assert isinstance(r.row.cloud, bytes) and r.row.cloud == ref.encoded().cloud
    # segmenting and fusing by hand wrote outputs, not inputs: the content is the same
    assert content_hash(copy, config.stages) == r.row.content_hash


def test_evaluate_on_dask_gives_the_pool_result(tmp_path, cluster, capsys):
    """`semloc evaluate --scheduler ADDRESS`: the leave-one-out queries as Dask tasks,
    the same summary as the queries run in this process."""
    from semloc.bench.synth import synthetic_places
    from semloc.io.place import write_place

    for place in synthetic_places(10, seed=5):
        folder = tmp_path / "scans" / place.scan
        write_scan_info(ScanInfo(path=folder, name=place.scan, place=place.place,
                                 condition=place.condition))  # fmt: skip
        write_place(folder / "place.json", place)
    docs = []
    for extra in (["--workers", "1"], ["--scheduler", cluster.scheduler_address]):
        assert main(["evaluate", str(tmp_path / "scans"), "--json", *extra]) == 0
        docs.append(json.loads(capsys.readouterr().out))
    assert docs[0]["descriptors"] and docs[0] == docs[1]


def test_worker_environment_limits_threads_and_keeps_malloc_adaptive():
    env = worker_environment()
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "1"
    assert env["MALLOC_TRIM_THRESHOLD_"] is None  # removed: Dask would set it
    assert worker_environment(trim_memory=True)["MALLOC_TRIM_THRESHOLD_"] == "65536"


@pytest.mark.slow
def test_local_workers_start_without_malloc_trim_even_when_set_here(monkeypatch):
    """A variable a nanny copied into this process (or a user set) does not reach the
    workers; this process's own environment is the same again afterwards."""
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)

    def probe():
        return os.environ.get("MALLOC_TRIM_THRESHOLD_", "unset"), os.environ["OMP_NUM_THREADS"]

    with local_cluster(1) as cluster, distributed.Client(cluster) as c:
        ((trim, omp),) = c.run(probe).values()
        assert "MALLOC_TRIM_THRESHOLD_" not in os.environ
    assert (trim, omp) == ("unset", "1")
    assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "65536"
    with local_cluster(1, trim_memory=True) as cluster, distributed.Client(cluster) as c:
        ((trim, _),) = c.run(probe).values()
    assert trim == "65536"


def test_scan_cost_orders_by_cloud_and_frames(tmp_path, box_room):
    small, large = _write_scans(tmp_path / "s", box_room, 2)
    points, labels = box_room(seed=1, spacing=0.03)
    write_ply(large / "cloud.ply", points, None, {"label": labels.astype(np.int32)})
    assert scan_cost(large, BatchConfig()) > scan_cost(small, BatchConfig()) > 0
    fused = BatchConfig(fuse=True)
    assert scan_cost(small, fused) == scan_cost(small, BatchConfig())  # no frames
    (small / "rgb").mkdir()
    for k in range(3):
        (small / "rgb" / f"{k:06d}.png").write_bytes(b"x" * 1000)
    assert scan_cost(small, fused) == scan_cost(small, BatchConfig()) + 3000
    assert scan_cost(tmp_path / "missing", fused) == 0


def test_costliest_scans_are_submitted_first(tmp_path, client, box_room):
    scans = _write_scans(tmp_path / "s", box_room, 3)
    points, labels = box_room(seed=4, spacing=0.03)  # the last scan becomes the largest
    write_ply(scans[2] / "cloud.ply", points, None, {"label": labels.astype(np.int32)})
    submitted: list[str] = []

    class Recording:
        def __getattr__(self, name):
            return getattr(client, name)

        def submit(self, fn, scan, *args, **kwargs):
            submitted.append(scan)
            return client.submit(fn, scan, *args, **kwargs)

    s = run_batch(scans, tmp_path / "p.db", client=Recording())
    assert sorted(s.added) == sorted(map(str, scans))
    expected = sorted(scans, key=lambda p: -scan_cost(p, BatchConfig()))
    assert submitted == list(map(str, expected)) and submitted[0] == str(scans[2])
