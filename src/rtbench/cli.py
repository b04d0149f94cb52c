"""The `rtbench` command: thin verbs that parse, call the library and print.

Each group of verbs lives in a module of rtbench.commands with a ``register(subparsers)``.
Errors of the user's making (RtbenchError) print one line and exit non-zero.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys

from . import __version__
from .core.errors import RtbenchError

COMMAND_MODULES = [
    "rtbench.commands.core",  # backends, render, compare, fetch-models
    "rtbench.commands.experiments",  # run, report, compare-runs
    "rtbench.commands.profile",  # profile
    "rtbench.commands.view",  # view (the live view in the browser)
]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rtbench", description="GPU ray-tracing benchmark harness")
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
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # the command as given (a run records it)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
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
