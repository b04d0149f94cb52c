"""Sweeps on Dask: a local cluster of two worker processes gives the same results as one process,
failures and resume behave as in a one-process run, and a running cluster can be joined by
address. One cluster for the whole module (each start costs a second or two)."""

from __future__ import annotations

import io
import os

import pytest

pytest.importorskip("distributed")

import pandas as pd  # noqa: E402

from rtbench import distributed as dist  # noqa: E402
from rtbench.core.errors import RtbenchError  # noqa: E402

# Worker processes can hang where one process cannot: each test fails on its own after this.
pytestmark = pytest.mark.timeout(300)

# What must not depend on where a cell ran (the timing columns do).
SAME = ["experiment", "backend", "scene", "triangles", "width", "height", "block", "repeat", "rays",
        "nodes_visited", "tris_tested", "hits", "shadow_rays"]


@pytest.fixture(scope="module")
def client(models_dir):
    with dist.cluster(workers=2) as (c, info):
        assert info["cluster"] == "local" and info["workers"] == 2
        yield c


def test_run_cells_without_a_client_runs_in_order():
    seen, prog = [], []
    out = dist.run_cells([3, 1, 2], abs, lambda i, c, r: seen.append((i, c, r)), progress=lambda d, t: prog.append((d, t)))
    assert out == [3, 1, 2] and seen == [(0, 3, 3), (1, 1, 1), (2, 2, 2)] and prog[-1] == (3, 3)


def test_two_workers_same_frames_as_one_process(client, models_dir):
    cells = [{"scene": s, "backend": b, "width": 48, "height": 32, "models": str(models_dir)}
             for s in ("sphere", "cow", "plane:8") for b in ("numba", "embree")]
    one = dist.run_cells(cells, dist.render_cell, lambda *a: None)
    seen = []
    many = dist.run_cells(cells, dist.render_cell, lambda i, c, r: seen.append(i), client=client)
    assert sorted(seen) == list(range(len(cells)))
    for a, b in zip(one, many):
        assert (a["image_sha256"], a["counters"], a["rays"]) == (b["image_sha256"], b["counters"], b["rays"])
    assert len({r["pid"] for r in many}) == 2  # both workers took cells


def test_a_failing_cell_stops_the_sweep_with_its_own_error(client):
    cells = [{"scene": "plane:4", "backend": "numba", "width": 8, "height": 8}]
    with pytest.raises(RtbenchError, match="plane:4"):
        dist.run_cells(cells, dist.render_cell, lambda *a: None)
    with pytest.raises(RtbenchError, match="plane:4"):
        dist.run_cells(cells, dist.render_cell, lambda *a: None, client=client)


def test_join_a_running_cluster_by_address(client):
    addr = client.scheduler.address
    with dist.cluster(scheduler=addr) as (c, info):
        assert info == {"cluster": "remote", "scheduler": addr, "workers": 2}
        assert dist.run_cells([-1, 2], abs, lambda *a: None, client=c) == [1, 2]


@pytest.mark.parametrize("addr", ["tcp://127.0.0.1:9", "nonsense"])
def test_unreachable_scheduler_is_one_line(addr):
    with pytest.raises(RtbenchError, match="cannot reach the Dask scheduler"):
        with dist.cluster(scheduler=addr, connect_timeout=1):
            pass


def test_a_scheduler_without_workers_is_refused():
    from distributed import LocalCluster

    with dist.start_local(lambda: LocalCluster(n_workers=0, processes=False, dashboard_address=":0")) as empty:
        with pytest.raises(RtbenchError, match="has no workers"):
            with dist.cluster(scheduler=empty.scheduler_address, connect_timeout=1):
                pass


def test_a_local_cluster_whose_loop_is_slow_to_start_is_tried_again(monkeypatch):
    monkeypatch.setattr(dist.time, "sleep", lambda s: None)
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise AssertionError  # what distributed's LoopRunner raises after its 10 s
        return "cluster"

    assert dist.start_local(flaky) == "cluster" and len(calls) == 3

    def never():
        raise AssertionError

    with pytest.raises(RtbenchError, match="could not start a local Dask cluster.*3 tries"):
        dist.start_local(never)


def test_quick_experiment_same_table_as_one_process(client, models_dir, tmp_path, monkeypatch):
    runner = pytest.importorskip("rtbench.runner")
    from rtbench import results

    # The quick a2-objects, its small resolutions only (keeps CI time down).
    plan = runner.plan
    monkeypatch.setattr(runner, "plan", lambda *a, **k: (
        [c for c in plan(*a, **k)[0] if c.width * c.height <= 640 * 480], plan(*a, **k)[1]))
    one, many = tmp_path / "one", tmp_path / "many"
    runner.run(["a2-objects"], one, backends="numba", quick=True, repeats=1, models_dir=models_dir, argv=["t"],
               stream=io.StringIO())
    results.write_tables(one)
    cells, _ = runner.plan(["a2-objects"], ["numba"], quick=True, repeats=1, models_dir=models_dir)
    (many / "cells").mkdir(parents=True)
    prog = runner.Progress(cells, io.StringIO())
    failures, info = dist.run_runner_cells(cells, many, prog, models_dir=models_dir, client=client)
    assert failures == [] and info["workers"] == 2
    assert "numba" in info["backend_info"]["numba"]  # describe() from a worker, for metadata.json
    results.write_tables(many)
    a, b = pd.read_csv(one / "samples.csv"), pd.read_csv(many / "samples.csv")
    assert len(a) == len(cells) == 4 and a[SAME].equals(b[SAME])
    # Renders made on the workers land in the run folder, the same bytes.
    ra = sorted(p.name for p in (one / "renders").iterdir())
    assert ra and ra == sorted(p.name for p in (many / "renders").iterdir())
    assert all((one / "renders" / n).read_bytes() == (many / "renders" / n).read_bytes() for n in ra)
    # Resume: a one-process run into the Dask run's folder finds every cell done.
    (many / "metadata.json").write_bytes((one / "metadata.json").read_bytes())
    s = runner.run(["a2-objects"], many, backends="numba", quick=True, repeats=1, models_dir=models_dir,
                   argv=["t"], stream=io.StringIO())
    assert s["kept"] == len(cells) and s["ran"] == 0


def test_runner_cell_failure_is_recorded_not_raised(client, tmp_path):
    runner = pytest.importorskip("rtbench.runner")

    cells = [runner.Cell("t", "fps", "numba", "plane:4", 8, 8, repeats=1, warmup=0),
             runner.Cell("t", "fps", "numba", "plane:8", 8, 8, repeats=1, warmup=0)]
    (tmp_path / "cells").mkdir()
    prog = runner.Progress(cells, io.StringIO())
    failures, _ = dist.run_runner_cells(cells, tmp_path, prog, client=client)
    assert [f["cell"] for f in failures] == [cells[0].label] and "plane:4" in failures[0]["error"]
    assert [p.name for p in (tmp_path / "cells").iterdir()] == [f"{cells[1].key}.json"]
    assert prog.done == 2


def test_one_worker_per_gpu_without_dask_cuda(monkeypatch):
    """The fallback GPU cluster (plain Dask parts): one single-threaded worker per GPU, each
    seeing only its own GPU. Started on CPU here: only the environment is checked."""
    import os
    import sys

    from distributed import Client

    monkeypatch.setitem(sys.modules, "dask_cuda", None)  # as if dask-cuda were not installed
    cl, how = dist.start_local(lambda: dist._gpu_cluster(2))
    try:
        assert how == "spec"
        with Client(cl) as c:
            c.wait_for_workers(2, timeout=60)
            seen = c.run(lambda: os.environ.get("CUDA_VISIBLE_DEVICES"))
            assert sorted(seen.values()) == ["0", "1"]
            assert all(w["nthreads"] == 1 for w in c.scheduler_info()["workers"].values())
    finally:
        cl.close()


def _die_on_minus_one(x):
    if x == -1:
        os._exit(3)  # a crash that takes the worker process with it
    return x


def test_a_cell_whose_worker_dies_is_named_not_a_traceback():
    """Dask retries a cell whose worker died; when it dies on each try the sweep says which cell
    (or, with on_lost, records it and goes on)."""
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        with dist.cluster(workers=1) as (c, _):
            lost = []
            out = dist.run_cells([1, -1, 2], _die_on_minus_one, lambda *a: None, client=c,
                                 on_lost=lambda i, cell, e: lost.append((i, str(e))))
            assert out == [1, None, 2] and [i for i, _ in lost] == [1] and "worker died" in lost[0][1]
            with pytest.raises(RtbenchError, match="cell 0 .*worker died"):
                dist.run_cells([-1], _die_on_minus_one, lambda *a: None, client=c)


def test_rtbench_run_scheduler_address(models_dir, tmp_path, monkeypatch, request):
    """`rtbench run --scheduler ADDRESS` (runner.run's hook into run_runner_cells): the cells run
    on the cluster, resume works, and the run's metadata says where they ran."""
    import inspect
    import json

    runner = pytest.importorskip("rtbench.runner")
    if "scheduler" not in inspect.signature(runner.run).parameters:
        pytest.skip("runner.run has no scheduler= yet (the hook is the lead's to add)")
    from rtbench import cli

    client = request.getfixturevalue("client")
    plan = runner.plan
    monkeypatch.setattr(runner, "plan", lambda *a, **k: (
        [c for c in plan(*a, **k)[0] if c.width * c.height <= 320 * 240], plan(*a, **k)[1]))
    argv = ["run", "a2-objects", "--quick", "--repeats", "1", "--backends", "numba", "--models", str(models_dir),
            "--out", str(tmp_path / "r"), "--scheduler", client.scheduler.address]
    assert cli.main(argv) == 0
    meta = json.loads((tmp_path / "r" / "metadata.json").read_text())
    assert meta["dask"]["cluster"] == "remote" and meta["dask"]["workers"] == 2
    assert len(list((tmp_path / "r" / "cells").glob("*.json"))) == 2
    assert cli.main(argv) == 0  # resumes: every cell kept


def test_connect_retries_a_handshake_assertion_only():
    """distributed's handshake now and then raises a bare AssertionError against a healthy
    scheduler: _connect tries it three times; an unreachable address is not retried."""
    calls = []

    def flaky(addr, timeout):
        calls.append(addr)
        if len(calls) < 3:
            raise AssertionError()
        return "client"

    assert dist._connect(flaky, "tcp://x:1", 1) == "client" and len(calls) == 3

    def refused(addr, timeout):
        calls.append(addr)
        raise OSError("connection refused")

    calls.clear()
    with pytest.raises(RtbenchError, match="cannot reach the Dask scheduler at tcp://x:1: connection refused"):
        dist._connect(refused, "tcp://x:1", 1)
    assert len(calls) == 1

    def always(addr, timeout):
        raise AssertionError()

    with pytest.raises(RtbenchError, match="AssertionError"):
        dist._connect(always, "tcp://x:1", 1)
