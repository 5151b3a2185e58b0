"""evaluate --baselines: rows in the same table and entries under the JSON's descriptors."""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from semloc.cli.app import main
from semloc.evaluate.report import cell_rows, report_tables, table_rows

METHOD_KEYS = {"correct", "incorrect", "accuracy", "by_condition", "by_case", "config"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("bl") / "ds"
    assert main(["sim", str(out), "--rooms", "3", "--scans", "2", "--seed", "3"]) == 0
    return out


class _Recorder:
    """Wraps ``run_baselines`` to keep what each call returned and the progress steps it
    reported, so that a test can compare the CLI's own results exactly."""

    def __init__(self, run):
        self.run, self.calls, self.steps = run, [], []

    def __call__(self, *args, on_step=None, **kw):
        def step(what, done, n):
            self.steps.append((what, n))
            if on_step is not None:
                on_step(what, done, n)

        out = self.run(*args, on_step=step, **kw)
        self.calls.append(out)
        return out


@pytest.fixture(scope="module")
def serial_run(dataset, tmp_path_factory):
    """(the --json document, the --out folder, the baselines' results) of `evaluate
    --baselines geometry,oracle` in this process, once for the tests that read it."""
    import semloc.baselines.evaluate as be

    rep = tmp_path_factory.mktemp("bl-rep") / "rep"
    out = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        rec = _Recorder(be.run_baselines)
        mp.setattr(be, "run_baselines", rec)
        with contextlib.redirect_stdout(out):
            code = main(["evaluate", str(dataset), "--baselines", "geometry,oracle",
                         "--workers", "1", "--out", str(rep), "--json"])  # fmt: skip
    assert code == 0 and len(rec.calls) == 1
    return json.loads(out.getvalue()), rep, rec.calls[0]


@pytest.mark.slow
def test_geometry_and_oracle_rows_and_json_keys(serial_run):
    doc, rep, _ = serial_run
    d = doc["descriptors"]
    assert {"bosw", "boswp", "joint", "graph", "default", "geometry", "oracle"} <= d.keys()
    for name in ("default", "geometry", "oracle"):
        assert METHOD_KEYS <= d[name].keys(), name
        assert "recall@1" in d[name]
        n = d[name]["correct"] + d[name]["incorrect"]
        assert n == doc["queries"]
        assert sum(c["correct"] + c["incorrect"] for c in d[name]["cells"].values()) == n
    assert d["geometry"]["config"]["method"] == "geometry (scan context)"
    assert d["geometry"]["baseline"]["bytes_per_place"] == 20 * 60 * 4 + 20 * 4
    assert d["oracle"]["config"] == d["default"]["config"]
    # the ground-truth labels (no simulated mislabelling) do no worse than the labels
    assert d["oracle"]["accuracy"] >= d["default"]["accuracy"] - 0.15
    assert doc["cell_facets"] == ["twins"]  # point-sampled scans: no lighting, viewpoint
    names = [r[0] for r in table_rows(doc)]
    assert names[-2:] == ["geometry", "oracle"]
    head, rows = cell_rows(doc)
    assert head[2:] == list(d) and {r[0] for r in rows} <= {"aliased", "unique"}
    page = (rep / "report.html").read_text()
    assert "Every method by twins" in page and "<td>oracle</td>" in page
    assert "By condition" not in page  # the facets replace it
    assert [k for k, _ in report_tables(doc)] == ["by_case", "by_twins"]


def test_unknown_baseline_is_one_line_and_exit_1(dataset, capsys):
    code = main(["evaluate", str(dataset), "--baselines", "geometry,sift", "--json"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sift" in err[0] and "--baselines" in err[0]


def test_appearance_needs_rgb_images(dataset, capsys):
    pytest.importorskip("cv2")
    code = main(["evaluate", str(dataset), "--baselines", "appearance", "--json"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rgb" in err[0]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Two rendered rooms, each scanned twice (the rescans under another lighting and
    viewpoint)."""
    ds = tmp_path_factory.mktemp("bl-render") / "r"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["sim", str(ds), "--render", "--rooms", "2", "--scans", "2",
                     "--frames", "4", "--seed", "5", "--workers", "1"]) == 0  # fmt: skip
    return ds


@pytest.mark.slow
def test_appearance_on_rendered_scans(rendered, capsys):
    pytest.importorskip("cv2")
    ds = rendered
    capsys.readouterr()
    code = main(["evaluate", str(ds), "--baselines", "appearance,geometry,oracle",
                 "--workers", "1", "--json"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    a = doc["descriptors"]["appearance"]
    assert METHOD_KEYS <= a.keys()
    assert a["config"]["method"] == "appearance"
    info = a["baseline"]
    assert all(w > 10 for w in info["vocabulary_words"]) and info["bytes_per_place"] > 0
    assert set(doc["cell_facets"]) == {"lighting", "viewpoint", "twins"}
    assert "lighting" in next(iter(a["cells"])) or " / " in next(iter(a["cells"]))


@pytest.mark.slow
def test_evaluate_scheduler_runs_the_baselines_on_dask(dataset, serial_run, capsys):
    """`evaluate --scheduler`: the CLI hands one client to the queries and the
    baselines; the per-scan work and the oracle's queries run as Dask tasks and give
    exactly what the serial path gives (each query's outcome, what each baseline
    measured, and the summary)."""
    distributed = pytest.importorskip("distributed", reason="needs semloc[dask]")
    import semloc.baselines.evaluate as be
    from semloc.baselines.evaluate import add_to_summary, map_scans
    from semloc.evaluate.run import dataset_scans

    doc0, _, serial = serial_run
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                 protocol="tcp", host="127.0.0.1",
                                 dashboard_address=None) as cluster,
        pytest.MonkeyPatch.context() as mp,
    ):  # fmt: skip
        rec = _Recorder(be.run_baselines)
        mp.setattr(be, "run_baselines", rec)
        docs = [{k: v for k, v in doc0.items() if k != "files"}]  # no --out here
        capsys.readouterr()
        args = ["evaluate", str(dataset), "--baselines", "geometry,oracle", "--json"]
        assert main([*args, "--scheduler", cluster.scheduler_address]) == 0
        docs.append(json.loads(capsys.readouterr().out))
        with distributed.Client(cluster) as c:
            prefixes = c.run_on_scheduler(
                lambda dask_scheduler: sorted(dask_scheduler.task_prefixes)
            )
            scans = dataset_scans(dataset)
            # tasks in the order they finish, results in the order of the scans
            assert map_scans(str, scans[::-1], client=c) == list(map(str, scans[::-1]))
    assert {"geometry_descriptor", "truth_place", "call_job"} <= set(prefixes)  # the queries
    assert docs[0]["descriptors"]["oracle"] and docs[0] == docs[1]
    (on_dask,) = rec.calls
    assert ("oracle: describe", len(scans)) in rec.steps
    for name in ("geometry", "oracle"):
        assert on_dask[name].outcomes == serial[name].outcomes, name
        assert on_dask[name].info == serial[name].info
    sums = []
    for results in (serial, on_dask):
        doc = {"descriptors": {}}
        add_to_summary(doc, results)
        sums.append(json.dumps(doc, sort_keys=True, default=str))
    assert sums[0] == sums[1]
    assert sum(o.correct for o in serial["oracle"].outcomes) > 0


@pytest.mark.slow
def test_appearance_features_on_dask_give_the_serial_result(rendered):
    pytest.importorskip("cv2")
    distributed = pytest.importorskip("distributed", reason="needs semloc[dask]")
    from semloc.baselines.evaluate import run_appearance
    from semloc.evaluate.run import dataset_scans, scan_facets

    scans = dataset_scans(rendered)
    facets = scan_facets(scans)
    serial = run_appearance(scans, facets)
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                 dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):  # fmt: skip
        on_dask = run_appearance(scans, facets, client=client)
    assert len(serial.outcomes) == len(scans)
    assert on_dask.outcomes == serial.outcomes and on_dask.info == serial.info
