"""run, report, compare-runs, export, compact."""

from __future__ import annotations

import sys
from pathlib import Path

from ..core import limits
from .core import JSON_HELP, models_folder
from .output import emit

# where a user's runs and reports go by default: a folder git ignores (.gitignore)
RUNS = "runs"


def cmd_run(args):
    from .. import outputs, runner

    if args.dry_run:
        return _dry_run(args)
    out = args.out or str(Path(RUNS) / "-".join(Path(e).stem for e in args.experiments))
    s = runner.run(args.experiments, out, backends=args.backends, quick=args.quick, repeats=args.repeats,
                   models_dir=args.models, argv=["rtbench", *getattr(args, "argv", sys.argv[1:])], builder=args.builder,
                   scheduler=args.scheduler, workers=args.workers, rounds=args.rounds)
    outputs.make(out)  # the runner only measures: the tables and figures, from the cells
    emit(args, {"out": out, **s},
         f"{out}: {s['ran']} cells measured, {s['kept']} kept from before, {len(s['failures'])} failed, "
         f"{len(s['check_failures'])} below their checks' thresholds")
    runner.check(s)
    return 0


def _dry_run(args):
    """The cells the run would measure, per experiment and backend, and the frames they take."""
    from collections import Counter

    from .. import runner

    usable, skipped, cells, notes = runner.prepare_run(args.experiments, args.backends, args.quick, args.repeats,
                                                       args.models, args.builder, args.rounds)
    count = Counter((c.experiment, c.backend) for c in cells)
    frames = Counter()
    for c in cells:
        frames[(c.experiment, c.backend)] += c.warmup + c.repeats
    lines = [f"skipped backend {n}: {why}" for n, why in skipped.items()] + [f"note: {n}" for n in notes]
    lines += [f"{e:<20} {b:<12} {n:>4} cells {frames[(e, b)]:>6} frames" for (e, b), n in count.items()]
    lines.append(f"{len(cells)} cells, {sum(frames.values())} frames, "
                 f"{sum(c.cost for c in cells) / 1e6:.0f} M pixel-frames")
    emit(args, {"skipped": skipped, "notes": list(notes),
                "groups": [{"experiment": e, "backend": b, "cells": n, "frames": frames[(e, b)]}
                           for (e, b), n in count.items()],
                "cells": len(cells), "frames": sum(frames.values()), "pixel_frames": sum(c.cost for c in cells)},
         "\n".join(lines))
    return 0


def cmd_report(args):
    from .. import report

    html, pdf = args.html, args.pdf
    if not html and not pdf:
        html = pdf = True
    paths = [str(p) for p in report.write_report(args.run, args.out_dir, html=html, pdf=pdf)]
    emit(args, {"run": args.run, "written": paths}, "\n".join(paths))
    return 0


def cmd_compare_runs(args):
    import json

    from .. import compare_runs

    c = compare_runs.compare_runs(args.a, args.b, threshold=args.threshold, alpha=args.alpha,
                                  drift=not args.no_drift)
    if args.json:
        print(json.dumps(c.to_json(), indent=2))
    else:
        print(c.format())
    if args.csv:
        from ..results import write_csv

        write_csv(args.csv, c.table)
    return c.exit_code


def cmd_export(args):
    from .. import api

    text = api.export(args.run, args.format, out_dir=args.out if args.format == "asv" else None)
    if args.format == "asv":  # a folder, written: the text lists its files
        sys.stdout.write(text)
        return 0
    if args.out:
        from ..results import atomic_write

        try:
            atomic_write(args.out, text)
        except OSError as e:
            from ..core.errors import RtbenchError

            raise RtbenchError(f"{args.out}: cannot write ({e.strerror})") from None
        print(args.out)
    else:
        sys.stdout.write(text)
    return 0


def cmd_compact(args):
    from .. import results

    for run in args.runs:
        d = results.compact_run(run, drop_images=args.drop_images)
        print(f"{run}: {d['cells']} cells into {d['file']}; {d['bytes_before'] / 1e6:.2f} MB -> "
              f"{d['bytes_after'] / 1e6:.2f} MB")
    return 0


def _ratio(s):
    try:
        v = float(s)
    except ValueError:
        from ..core.errors import RtbenchError

        raise RtbenchError(f"expected a number, got '{s}'") from None
    return v


def experiments_help() -> str:
    """The experiments that ship with rtbench, one a line with its title (read from the TOML files,
    importing nothing numerical)."""
    import re
    import textwrap
    import tomllib
    from importlib import resources

    from .. import experiments

    lines = ["experiments (EXPERIMENT; or a path to an experiment .toml file of one's own):"]
    for name in experiments.names():
        try:
            title = tomllib.loads((resources.files(experiments.__name__) / f"{name}.toml").read_text(encoding="utf-8-sig")).get("title", "")
        except (OSError, ValueError):
            title = ""
        title = re.sub(r"^Issue \d+: ", "", str(title))
        title = title[:1].upper() + title[1:]
        lines += textwrap.wrap(title, 96, initial_indent=f"  {name:<19}", subsequent_indent=" " * 21) or [f"  {name}"]
    return "\n".join(lines)


def register(sub):
    p = sub.add_parser("run", help="run experiments into a results folder", epilog=experiments_help(),
                       description="Measure the cells of one or more experiments into a results folder "
                                   "(cells.jsonl, metadata.json, tables and figures). Re-running the same "
                                   "command resumes: cells already measured are kept.")
    p.add_argument("experiments", nargs="+", metavar="EXPERIMENT", help="the experiments to run (listed below)")
    p.add_argument("--backends", default=None, help="comma-separated (default: every backend available here)")
    p.add_argument("--out", default=None, help="results folder (default runs/EXPERIMENTS); re-running resumes")
    p.add_argument("--quick", action="store_true", help="the small variant of each experiment (CI, CPU-only machines)")
    p.add_argument("--repeats", type=limits.arg("repeats"), default=None, help="timed frames per cell (default: the experiment's)")
    p.add_argument("--rounds", type=limits.arg("rounds"), default=1,
                   help="measure every timed cell K times, all cells then all again (between-round spread "
                        "for compare-runs; a resumed run can add rounds)")
    p.add_argument("--models", type=models_folder, default=None,
                   help="folder holding the models (else $RTBENCH_MODELS, else the cache)")
    p.add_argument("--builder", default="binned", help="BVH builder: binned or thesis")
    p.add_argument("--dry-run", action="store_true", help="list the cells per experiment and backend, run nothing")
    p.add_argument("--scheduler", default=None,
                   help="run the cells on Dask: 'local' (a cluster here, a worker per GPU) or a scheduler address "
                        "(default: in this process)")
    p.add_argument("--workers", type=limits.arg("workers"), default=None,
                   help="workers of a local Dask cluster (default: one per GPU, else one)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="HTML and PDF report of a results folder")
    p.add_argument("run", help="results/NAME")
    p.add_argument("--html", action="store_true", help="only the HTML (default: both)")
    p.add_argument("--pdf", action="store_true", help="only the PDF (default: both)")
    p.add_argument("--out-dir", default=RUNS, help="where NAME.html and NAME.pdf go (default runs/)")
    p.add_argument("--json", action="store_true", help=JSON_HELP)
    p.set_defaults(func=cmd_report)

    from ..compare_rule import ALPHA, THRESHOLD

    p = sub.add_parser("compare-runs", help="per cell ratio of run B to run A, with significance and drift",
                       description="Per cell the frame-time ratio of run B to run A, whether it is significant, "
                                   "and whether the whole run moved (drift). Exits 1 when B is slower, 3 when "
                                   "only the whole run shifted (exit codes: rtbench --help).")
    p.add_argument("a", help="results/A (the baseline)")
    p.add_argument("b", help="results/B")
    p.add_argument("--threshold", type=_ratio, default=THRESHOLD,
                   help=f"B/A frame-time ratio counted as slower when significant (default {THRESHOLD})")
    p.add_argument("--alpha", type=_ratio, default=ALPHA,
                   help=f"significance level (default {ALPHA}): Welch's t on rounds, else Mann-Whitney U on frames")
    p.add_argument("--no-drift", action="store_true",
                   help="test the raw ratios even when every cell of a device kind moved together")
    p.add_argument("--json", action="store_true", help="the comparison as JSON (rule, warnings, drift, cells)")
    p.add_argument("--csv", default=None, help="also write the table to this CSV (default: no CSV)")
    p.set_defaults(func=cmd_compare_runs)

    p = sub.add_parser("export", help="a run for other tools: pyperf, pytest-benchmark, asv, CSV or JSON")
    p.add_argument("run", help="results/NAME")
    p.add_argument("--format", choices=["pyperf", "pytest-benchmark", "asv", "csv", "json"], default="json",
                   help="pyperf: pyperf's JSON (python -m pyperf compare_to a.json b.json); pytest-benchmark: "
                        "its JSON (pytest-benchmark compare, github-action-benchmark, Bencher); asv: asv's results "
                        "folder (asv publish), written into --out; csv: samples; json: metadata, samples, summary, "
                        "machine state, tables (default). Warm-up frames are kept and marked where the format "
                        "has a place (pyperf's warmups, pytest-benchmark's extra_info.warmup_values)")
    p.add_argument("--out", default=None,
                   help="write to this file (default: standard output); for asv the results folder (needed)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("compact", help="pack a finished run's cells/*.json into one compressed RUN/cells.npz "
                                       "(reports, compare-runs, export and load_run read it as before)")
    p.add_argument("runs", nargs="+", metavar="run", help="results/NAME")
    p.add_argument("--drop-images", action="store_true",
                   help="also remove the measured images (renders/, effects/), which no table needs")
    p.set_defaults(func=cmd_compact)
