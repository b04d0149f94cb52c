"""Experiment sweeps on Dask distributed: each experiment cell one task.

The seam for the runner is ``run_cells(cells, execute_cell, on_result, client=None)``: without a
client the cells run here, one after the other; with one, each cell is a Dask task and
``on_result`` is still called here, in this process, as each cell finishes, so the runner's
progress lines, its per-cell records (resume) and its run folder work the same either way.
``execute_cell`` must be a module-level function (workers import it by name) and cells and
results plain picklable data.

Where the client comes from (``cluster``):
  - ``scheduler="tcp://host:8786"``: a running cluster: ``dask scheduler`` on one machine, and
    on each machine with rtbench and the models installed ``dask worker tcp://host:8786
    --nthreads 1`` (for GPUs one per GPU: ``dask cuda worker tcp://host:8786`` with dask-cuda,
    or ``CUDA_VISIBLE_DEVICES=i dask worker ... --nthreads 1`` for each GPU i);
  - GPU sweeps on a GPU host: dask-cuda's LocalCUDACluster, one worker per GPU; without
    dask-cuda the same thing from plain Dask parts (one nanny per GPU, each with its own
    CUDA_VISIBLE_DEVICES);
  - otherwise a LocalCluster of worker processes, one thread each.

Cells that run at the same time share the host: on a CPU cluster their timings disturb each
other (use it to get through a sweep, not for CPU timings); one worker per GPU keeps GPU
kernels apart.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from pathlib import Path

from .core.errors import RtbenchError

INSTALL_HINT = "pip install 'rtbench[dist]'"


def unavailable() -> str | None:
    """None when Dask distributed can be used here, else why not."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return f"needs dask[distributed] ({INSTALL_HINT})"
    return None


def _require():
    why = unavailable()
    if why:
        raise RtbenchError(f"Dask sweeps: {why}")


def _gpu_cluster(n_gpus: int):
    """One single-threaded worker per GPU, each seeing only its own GPU (as device 0)."""
    try:
        from dask_cuda import LocalCUDACluster

        return LocalCUDACluster(n_workers=n_gpus, threads_per_worker=1, dashboard_address=":0"), "dask-cuda"
    except ImportError:
        pass
    import logging

    from distributed import Nanny, Scheduler, SpecCluster

    # Loopback only, as LocalCluster does: a cluster on this host needs no network.
    workers = {
        f"gpu-{i}": {"cls": Nanny, "options": {"nthreads": 1, "env": {"CUDA_VISIBLE_DEVICES": str(i)},
                                               "resources": {"GPU": 1}, "host": "127.0.0.1",
                                               "silence_logs": logging.WARNING}}
        for i in range(n_gpus)
    }
    scheduler = {"cls": Scheduler, "options": {"dashboard_address": ":0", "host": "127.0.0.1"}}
    return SpecCluster(workers=workers, scheduler=scheduler, silence_logs=logging.WARNING), "spec"


def _retry_bare_assert(make, tries: int, pause: float):
    """``make()``, tried again (after ``pause`` s) when distributed fails with a bare
    AssertionError, at most ``tries`` times; the last one's error is raised. distributed does so
    now and then on a loaded machine, nothing wrong (both places, seen in CI): its handshake with a
    healthy scheduler, and the 10 s it waits for the thread of a local cluster's event loop."""
    for i in range(tries):
        try:
            return make()
        except AssertionError:
            if i + 1 == tries:
                raise
            time.sleep(pause)


def start_local(make, tries: int = 3):
    """``make()``, a local cluster started (its bare AssertionError retried), or one line why not."""
    try:
        return _retry_bare_assert(make, tries, 1.0)
    except AssertionError:
        raise RtbenchError(f"could not start a local Dask cluster: its event loop did not start within "
                           f"distributed's 10 s, {tries} tries (is the machine overloaded?)") from None


def _connect(client_cls, scheduler: str, timeout: float):
    """A client of the scheduler at ``scheduler`` (the handshake's bare AssertionError tried three
    times; no answer or a malformed address once), or one line why not."""
    try:
        return _retry_bare_assert(lambda: client_cls(scheduler, timeout=timeout), 3, 0.5)
    except (AssertionError, OSError, TimeoutError, ValueError) as err:
        why = (str(err).splitlines() or [type(err).__name__])[0]
    raise RtbenchError(f"cannot reach the Dask scheduler at {scheduler}: {why} "
                       "(expected tcp://HOST:PORT of a running 'dask scheduler')") from None


@contextlib.contextmanager
def cluster(scheduler: str | None = None, workers: int | None = None, gpus: bool = False,
            connect_timeout: float = 10.0):
    """A ``distributed.Client`` for a sweep, and its cluster closed afterwards (not a cluster
    we only connected to). Yields ``(client, info)``; ``info`` says what it is."""
    _require()
    from distributed import Client, LocalCluster

    if scheduler:
        client = _connect(Client, scheduler, connect_timeout)
        try:
            try:  # a scheduler with no workers would leave the sweep waiting for ever
                client.wait_for_workers(1, timeout=max(connect_timeout, 2) * 3)
            except TimeoutError:
                raise RtbenchError(f"the Dask scheduler at {scheduler} has no workers "
                                   "(start 'dask worker ADDRESS' where rtbench is installed)") from None
            yield client, {"cluster": "remote", "scheduler": scheduler, "workers": _n_workers(client)}
        finally:
            client.close()
        return
    import dask

    from .multigpu import gpu_count

    n_gpu = gpu_count() if gpus else 0
    if workers is not None and workers < 1:
        raise RtbenchError(f"--workers must be at least 1, got {workers}")
    # A worker gets one cell at a time (none queued behind it): a cell that crashes its worker
    # takes no other cell with it, and a free worker always finds the next cell.
    with dask.config.set({"distributed.scheduler.worker-saturation": 1.0}):
        if n_gpu:
            n = min(workers or n_gpu, n_gpu)
            cl, how = start_local(lambda: _gpu_cluster(n))
            info = {"cluster": how, "workers": n, "gpus": n}
        else:
            n = workers or max(1, (os.cpu_count() or 1))
            cl = start_local(lambda: LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                                  dashboard_address=":0", host="127.0.0.1"))
            info = {"cluster": "local", "workers": n}
    try:
        with Client(cl) as client:
            client.wait_for_workers(n, timeout=120)
            info["scheduler"] = cl.scheduler_address
            yield client, info
    finally:
        cl.close()


def _n_workers(client) -> int:
    return len(client.scheduler_info().get("workers", {}))


def cell_key(index: int, cell) -> str:
    """A readable, unique task name (shown on the Dask dashboard)."""
    digest = hashlib.sha1(repr(cell).encode()).hexdigest()[:10]
    return f"rtbench-cell-{index}-{digest}"


def run_cells(cells, execute_cell, on_result, client=None, progress=None, on_lost=None):
    """Run ``execute_cell(cell)`` for every cell; ``on_result(index, cell, result)`` here, in
    this process, as each finishes (in cell order without a client, in finishing order with
    one). Returns the results in cell order.

    A cell that raises stops the sweep the same way in both modes: the other tasks are
    cancelled and its exception is raised here (the cells already reported stay reported, so
    a resumed run starts after them). ``progress(done, total)`` after each cell, if given.
    A cell whose worker process died on every try (Dask retries it elsewhere) stops the sweep
    with an RtbenchError, or goes to ``on_lost(index, cell, error)`` and the sweep goes on.
    """
    cells = list(cells)
    results = [None] * len(cells)
    total = len(cells)
    if client is None:
        for i, cell in enumerate(cells):
            results[i] = execute_cell(cell)
            on_result(i, cell, results[i])
            if progress:
                progress(i + 1, total)
        return results
    from distributed import KilledWorker, as_completed

    futures = [client.submit(execute_cell, cell, key=cell_key(i, cell), pure=False) for i, cell in enumerate(cells)]
    index = {f.key: i for i, f in enumerate(futures)}
    done = 0
    try:
        for fut in as_completed(futures):
            i = index[fut.key]
            if fut.status == "cancelled":
                raise RtbenchError(f"cell {i} was cancelled (the cluster closed?)")
            try:
                results[i] = fut.result()  # a failed cell re-raises its own exception here
            except KilledWorker as e:
                # The worker process died (a crash, out of memory) on every try: say which cell.
                err = RtbenchError(f"cell {i} ({cells[i]!r:.80}): its worker died on each try ({e})")
                if on_lost is None:
                    raise err from None
                on_lost(i, cells[i], err)
                continue
            finally:
                fut.release()
            on_result(i, cells[i], results[i])
            done += 1
            if progress:
                progress(done, total)
    except BaseException:
        client.cancel([f for f in futures if not f.done()])
        raise
    return results


# ---------------------------------------------------------------- the runner's cells on Dask

# Per worker process: one CellRunner (rtbench.cells, the runner's own cell loop body), which keeps
# the last scene, its BVH and the backends, so consecutive cells of one scene (the runner submits
# them grouped) load and prepare it once, as a one-process run does.
_worker: dict = {}


def runner_cell(payload: dict) -> dict:
    """Worker side of one runner cell: rtbench.cells.CellRunner.measure, as in one process.

    Files the kind writes (renders) go to a scratch folder and come back as bytes, so they land
    in the run folder of the submitting machine whichever host ran the cell. A failed cell comes
    back as ``{"error": one line}``, as in the one-process run.
    """
    import tempfile

    from .cells import Cell, CellRunner

    cell = Cell(**payload["cell"])
    key = (str(payload.get("models_dir")), payload.get("builder", "binned"))
    if _worker.get("key") != key:
        if "runner" in _worker:
            _worker["runner"].close()
        _worker.update(key=key, runner=CellRunner(payload.get("models_dir"), payload.get("builder", "binned")))
    cr = _worker["runner"]
    with tempfile.TemporaryDirectory(prefix="rtbench-cell-") as tmp:
        rec = cr.measure(cell, Path(tmp))
        if "error" in rec:
            return rec
        rec["files"] = {str(f.relative_to(tmp)): f.read_bytes() for f in Path(tmp).rglob("*") if f.is_file()}
    rec["worker"] = {"host": _hostname(), "pid": os.getpid(), "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES")}
    rec["backend_info"] = cr.backend_info.get(cell.backend, {})
    return rec


def _hostname() -> str:
    import socket

    return socket.gethostname()


def run_runner_cells(todo, out, progress, models_dir=None, builder="binned", scheduler="local",
                     workers=None, client=None):
    """The runner's cells ``todo`` (rtbench.cells.Cell) as Dask tasks; each result written into ``out``
    here as it arrives (cells/KEY.json, the unit of resume, and any renders) and the runner's
    ``progress`` stepped. Returns ``(failures, info)``: failures as the runner records them, and
    which cluster ran the cells and each backend's describe() from a worker (for metadata.json).

    ``scheduler``: "local" starts a cluster here (one worker per GPU for GPU backends), an
    address connects to a running one; ``client``: use that client instead (tests).
    """
    from rtbench import tracers
    from . import results
    from .cells import write_record

    out = Path(out)
    # Submitted grouped by scene, then backend, as the one-process runner runs them: a worker
    # that takes consecutive cells of one scene loads and prepares it once.
    # With rounds, a round's cells all go before the next round's (the round-major order kept).
    first = {}
    for c in todo:
        first.setdefault(c.scene, len(first))
    todo = sorted(todo, key=lambda c: (getattr(c, "round", 0), first[c.scene], tracers.names().index(c.backend)))
    gpu = any(tracers.declared(c.backend, "kind") == "gpu" for c in todo)
    failures = []
    backend_info = {}

    def on_result(i, c, r):
        if "backend_info" in r:
            backend_info[c.backend] = r.pop("backend_info")
        if "error" in r:
            failures.append({"cell": c.label, "error": r["error"]})
        else:
            for rel, data in r.pop("files", {}).items():
                results.atomic_write(out / rel, data)
            write_record(out, c, r)
        progress.step(c)
        progress.show(c.label)

    payloads = [{"cell": dict(c.__dict__), "models_dir": None if models_dir is None else str(models_dir),
                 "builder": builder} for c in todo]

    def on_payload(i, _payload, r):
        on_result(i, todo[i], r)

    def on_lost(i, _payload, err):
        on_result(i, todo[i], {"error": str(err)})

    if client is not None:
        run_cells(payloads, runner_cell, on_payload, client=client, on_lost=on_lost)
        return failures, {"cluster": "given", "workers": _n_workers(client), "backend_info": backend_info}
    addr = None if scheduler in (None, "", "local") else scheduler
    with cluster(scheduler=addr, workers=workers, gpus=gpu) as (cl, info):
        progress.show(f"Dask: {info['workers']} worker(s) on {info['cluster']} cluster {info.get('scheduler', '')}")
        run_cells(payloads, runner_cell, on_payload, client=cl, on_lost=on_lost)
    return failures, {**info, "backend_info": backend_info}


# A small self-contained cell: render one frame, report what makes it comparable (the tests,
# or a quick check that a cluster's workers render what this machine renders).
def render_cell(cell: dict) -> dict:
    """``{"scene", "backend", "width", "height", "builder"?, "repeats"?}`` -> the frame's
    SHA-256, counters and median frame time, plus where it ran."""
    import socket
    import statistics

    from rtbench import tracers
    from .core.bvh import build
    from .core.camera import frame
    from .core.scenes import load_scene

    scene = load_scene(cell["scene"], cell.get("models"))
    b = tracers.get(cell["backend"])
    try:
        prep = b.prepare(scene, bvh=None if b.own_bvh else build(scene, cell.get("builder", "binned")))
        w, h = int(cell["width"]), int(cell["height"])
        cam = frame(scene, w, h)
        b.render(prep, cam, w, h)  # warm-up (JIT, module load)
        ms, fr = [], None
        for _ in range(int(cell.get("repeats", 1))):
            fr = b.render(prep, cam, w, h)
            ms.append(fr.timings["frame_ms"])
    finally:
        b.close()
    return {
        "scene": scene.name, "backend": b.name, "width": w, "height": h,
        "triangles": scene.n_triangles, "rays": fr.rays,
        "image_sha256": hashlib.sha256(fr.image.tobytes()).hexdigest(),
        "counters": dict(fr.counters), "frame_ms": statistics.median(ms),
        "host": socket.gethostname(), "pid": os.getpid(),
        "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES"), "finished": time.time(),
    }
