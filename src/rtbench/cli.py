"""The `rtbench` command: thin verbs that parse, call the library and print.

Each group of verbs lives in a module of rtbench.commands with a ``register(subparsers)``.
Errors of the user's making (RtbenchError) print one line and exit non-zero.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import os
import signal
import sys
import textwrap
import threading

from . import __version__
from .core.errors import RtbenchError

COMMAND_MODULES = [
    "rtbench.commands.core",  # backends, render, compare, fetch-models
    "rtbench.commands.experiments",  # run, report, compare-runs, export
    "rtbench.commands.profile",  # profile
    "rtbench.commands.view",  # view (the live view in the browser)
]

# The scene grammar, exit codes and environment, written once: `rtbench --help` shows them and the
# CLI reference (docs/cli.md) is generated from this parser.
SCENES_HELP = """\
scenes (--scene, and the scenes of experiment files):
  plane:N            the thesis's square plane of N = 2*m^2 triangles (plane:8, plane:2000000)
  sphere             a UV sphere
  MODEL              a pinned model: {models} (rtbench fetch-models)
  grid:MODEL:NxM     N x M copies of a model (or sphere) on a grid, one mesh (grid:cow:4x4)
  soup:N             N long thin random triangles overlapping everywhere (the BVH's worst case)
  PATH               a mesh file: .obj .ply .stl .glb .gltf .off
  SCENE+floor        any of the above standing on a floor plane (cow+floor)
"""

EXIT_HELP = """\
exit codes:
  0    done
  1    a check failed: compare's backend disagrees with the reference; run: a cell below its
       check's threshold; compare-runs: B is slower than A; profile: a backend failed, others ran
  2    bad input or environment (a bad option, a missing file, no such backend, a full disk; one
       line on stderr); run: cells failed
  3    the GPU failed (a kernel launch, a lost device); compare-runs: no cell slower, but B's
       whole run shifted slower beyond the threshold and the commits differ
  130  interrupted (Ctrl-C, SIGTERM); an interrupted run resumes with the same command
  141  the reader of standard output went away (rtbench backends --json | head)
"""

ENV_HELP = """\
environment:
  RTBENCH_MODELS        a folder of models, searched after --models and before the cache
  XDG_CACHE_HOME        the user cache (default ~/.cache); rtbench keeps rtbench/models,
                        rtbench/scenes and rtbench/numba there
  RTBENCH_SCENE_CACHE   the parsed-mesh cache folder (default $XDG_CACHE_HOME/rtbench/scenes),
                        or off (also 0, no, false): parse every mesh file each time
  NUMBA_CACHE_DIR       numba's compiled kernels (default $XDG_CACHE_HOME/rtbench/numba); the
                        other NUMBA_* variables are numba's own (NUMBA_NUM_THREADS: CPU threads)
  CUDA_VISIBLE_DEVICES  the GPUs the CUDA backends see; the first is the one a run records
  RTBENCH_COMMIT        the commit a run records (else git's, else the build's)
  RTBENCH_THESIS        a folder of the thesis's tables (default: the copy inside rtbench)
  RTBENCH_EMBREE_LIB    a libembree4 to load instead of embreex's (the embree backend)
  RTBENCH_WARP_BVH      the warp backend's BVH constructor: sah, median, lbvh or cubql (default:
                        Warp's own for the device)
  RTBENCH_NCU           the ncu executable for profile (else PATH, then $CUDA_HOME/bin)
  CUDA_HOME             the CUDA toolkit (ncu, nvcc)
"""


class HelpFormatter(argparse.HelpFormatter):
    """Prose wrapped to the terminal, tables (indented lines, headings ending in ':') as written,
    and each option's default after its help unless the help already says it or the default is
    no value (None, False)."""

    def _fill_text(self, text, width, indent):
        out, prose = [], []

        def flush():
            if prose:
                out.extend(textwrap.wrap(" ".join(prose), width, initial_indent=indent, subsequent_indent=indent))
                prose.clear()

        for line in text.splitlines():
            if not line.strip() or line[:1].isspace() or line.rstrip().endswith(":"):
                flush()
                out.append(indent + line if line.strip() else "")
            else:
                prose.append(line.strip())
        flush()
        return "\n".join(out)

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default in (None, False, argparse.SUPPRESS)
                or not action.option_strings or action.required):
            return text
        return f"{text} (default: %(default)s)"


def epilog() -> str:
    from .core.scenes.models import MODEL_NAMES

    return "\n".join([SCENES_HELP.format(models=", ".join(MODEL_NAMES)), EXIT_HELP, ENV_HELP])


def build_parser() -> argparse.ArgumentParser:
    """The whole command line (every verb, option, default and help text): what `rtbench` parses
    and what the CLI reference is generated from. Imports no numerical library."""
    p = argparse.ArgumentParser(prog="rtbench", formatter_class=HelpFormatter, epilog=epilog(),
                                description="How much does a GPU speed up ray tracing? Render, check, "
                                            "benchmark and report CPU and GPU ray-tracing backends.")
    p.add_argument("--version", action="version", version=f"rtbench {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMAND_MODULES:
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name == mod:  # a command group not written yet
                continue
            raise
        m.register(sub)
    for verb in sub.choices.values():
        verb.formatter_class = HelpFormatter
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as given (a run records it)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with _prompt_interrupt(10.0 if getattr(args, "command", None) == "run" else 0.8):
            rc = int(args.func(args) or 0)
        sys.stdout.flush()  # inside the try: a reader gone away shows here, not at exit
        return rc
    except BrokenPipeError:  # `rtbench backends --json | head`: the reader left, as with any tool
        _stdout_to_devnull()
        return 141
    except RtbenchError as e:
        print(f"rtbench: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("rtbench: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("rtbench: error: out of host memory", file=sys.stderr)
        return 2
    except OSError as e:  # the machine, not the input: a full disk, a read-only or missing folder
        if _device_error(e):
            return _gpu_failure(e)
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        hint = " (the disk is full)" if e.errno == errno.ENOSPC else ""
        print(f"rtbench: error: {where}{e.strerror or e}{hint}", file=sys.stderr)
        return 2
    except Exception as e:  # a GPU library's error (a failed kernel launch, a lost device): one line
        if not _device_error(e):
            raise
        return _gpu_failure(e)


@contextlib.contextmanager
def _prompt_interrupt(grace: float):
    """Ctrl-C (or SIGTERM) ends the command within ``grace`` seconds at any moment. Python runs its
    handler only between bytecodes, so while the main thread sits in a compiler's C code (numba's
    LLVM passes: 14 s once) or waits on a worker thread, KeyboardInterrupt comes late. The signal's
    wakeup byte reaches a watcher thread at once; it allows the orderly stop (a run writes its
    metadata) ``grace`` seconds, then ends the process with 130."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        old = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (ValueError, OSError):  # not the main interpreter: no watcher
        os.close(r)
        os.close(w)
        yield
        return
    stops = {int(signal.SIGINT), int(getattr(signal, "SIGTERM", 15))}
    finished = threading.Event()

    def watch():
        while True:
            try:
                got = os.read(r, 64)
            except OSError:
                return
            if not got:
                return  # the command ended: its pipe closed
            if stops & set(got):
                if finished.wait(grace):
                    return
                try:
                    sys.stderr.write("rtbench: interrupted\n")
                    sys.stderr.flush()
                finally:
                    os._exit(130)

    t = threading.Thread(target=watch, name="rtbench-interrupt", daemon=True)
    t.start()
    try:
        yield
    finally:
        finished.set()
        signal.set_wakeup_fd(old)
        os.close(w)  # the watcher reads end of file and returns
        t.join(1.0)
        os.close(r)


def _gpu_failure(e: Exception) -> int:
    print(f"rtbench: error: GPU failure ({type(e).__name__}): {(str(e).strip().splitlines() or [''])[0][:300]}",
          file=sys.stderr)
    return 3


def _stdout_to_devnull() -> None:
    """After a broken pipe: what is still buffered goes nowhere, so exit prints no second error."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _device_error(e: Exception) -> bool:
    """Whether ``e`` comes from a module that a backend used in this process declares as its
    device's (Backend.error_modules: cupy, Warp, Dr.Jit): the GPU or its driver failed under us."""
    from rtbench import tracers

    mod = type(e).__module__ or ""
    return any(mod == m or mod.startswith(m + ".") for m in tracers.error_modules())


if __name__ == "__main__":
    sys.exit(main())
