"""Profiling like the thesis's section 5.3: Nsight Compute (`ncu`) on a CUDA backend's frame
kernels, parsed into tidy tables.

The thesis (Figures 5.5-5.7, chapter 6) asked four questions of its kernel: which floating-point
operations and how many GFLOP/s against the GPU's peak; why warps stall (memory dependency first,
execution dependency second); which arithmetic instructions run (few FP, many integer shifts and
adds); and whether float3 data padded to float4 is fetched anyway. Each question is one tidy table
here, one row per (backend, kernel, item), plus a per-kernel table of occupancy, registers,
throughput against peak, cache hit rates and bytes per ray.

Layout of a profile folder (``rtbench profile --out DIR``)::

    DIR/raw/<backend>/ncu_raw.csv      ncu --page raw (one row per profiled kernel)
    DIR/raw/<backend>/ncu_source.csv   ncu --page source --print-source sass (opcode mix), if any
    DIR/raw/<backend>/target.json      what was rendered: rays, counters, device facts
    DIR/raw/<backend>/heat.npz         per-pixel nodes visited + triangles tested
    DIR/kernels.csv flops.csv stalls.csv instructions.csv bytes_per_ray.csv   the tidy tables

The tidy tables are a pure function of ``raw/`` (``build_tables``), so a profile captured on a GPU
machine is re-parsed anywhere, and the parser is tested on stored ncu output.

One module per concern: ``ncu`` runs Nsight Compute on ``target`` (the profiled program, run as
``python -m rtbench.profile.target``), ``parse`` reads its CSV exports, ``tables`` makes the tidy
tables and frame totals, ``plots`` the figures, ``summary`` the written summary; ``outputs``
writes all of a folder's outputs from raw/. The names below are the package's API.
"""

from .ncu import check_profilable, find_ncu, profile_backend
from .outputs import write_outputs
from .parse import load_raw
from .summary import heat_stats, summary_markdown
from .tables import build_tables, frame_totals, write_tables


def render_frames(*args, **kwargs):
    """rtbench.profile.target.render_frames (imported on use: ncu runs that module as __main__)."""
    from .target import render_frames as run

    return run(*args, **kwargs)

__all__ = ["build_tables", "check_profilable", "find_ncu", "frame_totals", "heat_stats", "load_raw",
           "profile_backend", "render_frames", "summary_markdown", "write_outputs", "write_tables"]
