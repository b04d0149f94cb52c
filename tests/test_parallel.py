"""rtbench.core.parallel: numba's parallel kernels launched from several threads at once don't abort
the process, on the one threading layer that every numba install has (workqueue)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import numba, numpy as np
    from rtbench import tracers
    from concurrent.futures import ThreadPoolExecutor
    from rtbench.core.camera import frame
    from rtbench.core.scenes import sphere
    s = sphere()
    out = {}
    for name in ("embree", "numba"):
        if tracers.availability(name) is not None:
            continue
        b = tracers.get(name)
        p = b.prepare(s)
        cam = frame(s, 64, 48)
        ref = b.render(p, cam, 64, 48).image
        with ThreadPoolExecutor(4) as pool:  # the host pipeline's kernels and numba's own, at once
            imgs = list(pool.map(lambda _: b.render(p, cam, 64, 48).image, range(16)))
        assert all(np.array_equal(i, ref) for i in imgs), name
        out[name] = len(imgs)
    print(numba.threading_layer(), sorted(out))
""")


def test_kernels_from_many_threads_on_workqueue():
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue")
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split()[0] == "workqueue" and "numba" in r.stdout
