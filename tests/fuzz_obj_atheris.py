"""Coverage-guided fuzzing of the OBJ loader with atheris (libFuzzer over Python bytecode): the
same oracle as test_fuzz_obj.py's hypothesis tests (a valid Scene or a one-line RtbenchError
naming the file; no other exception, no hang), steered by the coverage of the loader
(rtbench.core.scenes and its OBJ reader, rtbench.core.scenes.formats.obj).

    python tests/fuzz_obj_atheris.py -atheris_runs=200000 -max_len=4096 [CORPUS_DIR]

Without a corpus folder it starts from a few seeds (a small mesh, polygons, the cow's first lines).
A finding is written as crash-* (-artifact_prefix=DIR/ to put it elsewhere); the exit status is
non-zero. tests/test_fuzz_obj.py runs a short bout of it in CI where atheris is installed.
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
import tempfile
from pathlib import Path

import atheris
import numpy  # noqa: F401  (libraries imported before the instrumented block stay uninstrumented:
import urllib.request  # noqa: F401  a faster start, the coverage kept to the loader's own code)

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

with atheris.instrument_imports():
    import rtbench.core.scenes.formats.obj  # noqa: F401  (imported lazily by load_obj: instrument it too)
    import rtbench.core.scenes  # noqa: F401

from test_fuzz_obj import SMALL, check  # noqa: E402  (the oracle, shared)

SEEDS = [SMALL, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
         b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2//1 3\n"]


def one_input(data: bytes) -> None:
    check(data)


def main() -> None:
    args = list(sys.argv)
    if not any(not a.startswith("-") for a in args[1:]):  # no corpus given: seeds in a scratch folder
        corpus = Path(tempfile.mkdtemp(prefix="rtbench-atheris-"))
        for i, s in enumerate(SEEDS):
            (corpus / f"seed{i}.obj").write_bytes(s)
        models = os.environ.get("RTBENCH_MODELS")
        cow = Path(models) / "cow.obj" if models else None
        if cow is not None and cow.is_file():
            (corpus / "cow-head.obj").write_bytes(b"".join(cow.read_bytes().splitlines(True)[:400]))
        args.append(str(corpus))
    # atheris's -timeout is an interval timer that stays armed after "Done"; Python's shutdown then
    # puts SIGALRM back to its default action, so a tick in that window killed a finished bout
    # (exit -14 in CI, where the bout took as long as the timer's period). Stop the timer first.
    atexit.register(signal.setitimer, signal.ITIMER_REAL, 0)
    atheris.Setup(args, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
