"""Parsing ncu's CSV exports: the raw page (one record per profiled kernel, units to base),
metric instances, the SASS source page (opcode mix), the raw/<backend>/ folder."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from pathlib import Path

from ..core.errors import RtbenchError

NAN = float("nan")
_ID_COLUMNS = ("ID", "Process ID", "Process Name", "Host Name", "Kernel Name", "Function Name", "Context",
               "Stream", "Block Size", "Grid Size", "Device", "CC")
_NUMBER = re.compile(r"^[+-]?(\d{1,3}(,\d{3})+|\d+)(\.\d*)?([eE][+-]?\d+)?$")



def _num(s):
    """A float from an ncu cell ('1,234.5', '12', 'n/a' -> nan); None for text."""
    s = (s or "").strip().strip('"')
    if s == "":
        return None
    if s.lower() in ("n/a", "nan", "-"):
        return NAN
    if _NUMBER.match(s):
        return float(s.replace(",", ""))
    lead = s.split(" (", 1)[0]  # an instance export's cell, '158 (0: 158)': its aggregate
    if lead != s and _NUMBER.match(lead):
        return float(lead.replace(",", ""))
    return None


def read_raw_csv(text: str, instances: str | None = None) -> list[dict]:
    """Kernels from ``ncu --csv --page raw``: one dict per profiled kernel with 'id', 'kernel',
    'block', 'grid', 'metrics' {name: float or str} and 'units' {name: unit}. Lines ncu or the
    application print before the table (==PROF==, warnings) are skipped. ``instances``, the same
    page exported with ``--print-metric-instances details``, adds the per-opcode histograms
    (``rec['instances'][name]`` = the raw cell), matched by launch ID; scalars stay from the
    plain export, which does not round them."""
    lines = text.splitlines()
    start = next((i for i, ln in enumerate(lines) if ln.startswith('"ID"')), None)
    if start is None:
        raise RtbenchError("not Nsight Compute raw CSV output (no \"ID\" header row)")
    rows = list(csv.reader(io.StringIO("\n".join(lines[start:]))))
    header = rows[0]
    units = {}
    out = []
    for row in rows[1:]:
        if not row or len(row) < len(header):
            continue
        cells = dict(zip(header, row))
        if cells["ID"] == "":  # the units row
            units = {k: v for k, v in cells.items() if k not in _ID_COLUMNS}
            continue
        if not cells["ID"].strip().isdigit():
            continue
        metrics, raw = {}, {}
        for k, v in cells.items():
            if k in _ID_COLUMNS:
                continue
            raw[k] = v
            n = _num(v)
            metrics[k] = v if n is None else n
        out.append({
            "id": int(cells["ID"]),
            "kernel": cells.get("Kernel Name") or cells.get("Function Name") or "?",
            "block": cells.get("Block Size", ""),
            "grid": cells.get("Grid Size", ""),
            "metrics": metrics,
            "units": units,
            "raw": raw,
            "instances": {k: v for k, v in raw.items() if "(" in v and ":" in v},
        })
    if not out:
        raise RtbenchError("Nsight Compute CSV holds no profiled kernel (did the frame launch any?)")
    if instances:
        try:
            inst = {r["id"]: r for r in read_raw_csv(instances)}
        except RtbenchError:
            inst = {}
        for r in out:
            other = inst.get(r["id"])
            if other is None or other["kernel"] != r["kernel"]:
                continue
            r["instances"] = {k: v for k, v in other["raw"].items() if "(" in v and ":" in v}
    return out


def parse_instances(value) -> dict[str, float]:
    """An instanced metric's cell ('(IMAD: 12; FFMA: 3)' or 'IMAD:12;FFMA:3') -> {instance: value}."""
    if not isinstance(value, str):
        return {}
    pairs = re.findall(r"([A-Za-z_][A-Za-z0-9_.]*)\s*[:=]\s*([+-]?[\d,]*\.?\d+(?:[eE][+-]?\d+)?)", value)
    return {k: float(v.replace(",", "")) for k, v in pairs}


_TIME_NS = {"nsecond": 1.0, "ns": 1.0, "usecond": 1e3, "us": 1e3, "msecond": 1e6, "ms": 1e6, "second": 1e9, "s": 1e9}
_PER_TIME = {"nsecond": 1e9, "usecond": 1e6, "msecond": 1e3, "second": 1.0, "ns": 1e9, "us": 1e6, "ms": 1e3, "s": 1.0}
_PREFIX = {"K": 1e3, "M": 1e6, "G": 1e9, "T": 1e12}


def unit_factor(unit: str) -> float:
    """The factor to ncu's base units (time in ns, bytes, Hz, plain counts) of a unit ncu printed
    with its 'auto' scaling ('usecond', 'Mbyte', 'Ghz', 'cycle/usecond', 'Kinst'); ncu's prefixes
    are decimal. 1 for base units and for anything unknown ('%', 'register/thread')."""
    u = (unit or "").strip()
    if u in _TIME_NS:
        return _TIME_NS[u]
    if "/" in u:  # a rate: scale the numerator's prefix, divide by the denominator's time
        num, den = u.split("/", 1)
        f = unit_factor(num) if num not in _TIME_NS else 1.0
        return f * _PER_TIME.get(den, 1.0)
    if u.lower() in ("hz", "khz", "mhz", "ghz"):
        return {"hz": 1.0, "khz": 1e3, "mhz": 1e6, "ghz": 1e9}[u.lower()]
    if len(u) > 1 and u[0] in _PREFIX and u[1:2].islower():
        return _PREFIX[u[0]]
    return 1.0


def metric(rec: dict, *names, default=NAN) -> float:
    """The first of ``names`` that ``rec`` holds as a number, in ncu's base units."""
    for n in names:
        v = rec["metrics"].get(n)
        if isinstance(v, float) and not math.isnan(v):
            return v * unit_factor(rec.get("units", {}).get(n, ""))
    return default


def short_name(kernel: str) -> str:
    """'render_thesis(const BVHNode *, ...)' -> 'render_thesis'; mangled names stay as they are."""
    k = kernel.strip()
    k = k.split("(", 1)[0].strip() if "(" in k else k
    return k.split()[-1] if k else "?"


# Launched inside a frame but not part of its work: cupy's own elementwise/reduction kernels
# (fills, sums) and the fast backend's launch gate (a spin that hides Python's launch gaps).
HELPER_KERNELS = re.compile(r"^(cupy_.*|gate)$")


def is_frame_kernel(kernel: str) -> bool:
    return not HELPER_KERNELS.match(short_name(kernel))


# ---------------------------------------------------------------------------- opcode mix

_OP_GROUPS = [  # (category, group, predicate on (opcode, modifiers))
    ("fp32 fma", "float", lambda o, m: o == "FFMA"),
    ("fp32 mul", "float", lambda o, m: o == "FMUL"),
    ("fp32 add", "float", lambda o, m: o == "FADD"),
    ("fp32 compare/min/max", "float", lambda o, m: o in ("FSETP", "FSET", "FMNMX", "FSEL", "FCHK")),
    ("fp32 special (rcp/sqrt)", "float", lambda o, m: o in ("MUFU", "FRND", "FSWZADD")),
    ("fp64", "float", lambda o, m: o.startswith("D") and o[1:] in ("ADD", "MUL", "FMA", "SETP", "MNMX")),
    ("fp16", "float", lambda o, m: o.startswith("H") and o[1:] in ("ADD2", "MUL2", "FMA2", "SETP2", "MNMX2")),
    ("int shift", "integer", lambda o, m: o in ("SHF", "SHL", "SHR") or (o == "IMAD" and "SHL" in m)),
    ("int shift+add (LEA)", "integer", lambda o, m: o == "LEA"),
    ("int move", "integer", lambda o, m: o in ("MOV", "MOV32I") or (o == "IMAD" and "MOV" in m)),
    ("int mul/mad", "integer", lambda o, m: o in ("IMAD", "IMUL", "XMAD", "IMADSP", "IDP")),
    ("int add", "integer", lambda o, m: o in ("IADD3", "IADD", "IADD32I", "IABS", "ISCADD")),
    ("int logic", "integer", lambda o, m: o in ("LOP3", "LOP", "LOP32I", "POPC", "FLO", "BREV", "BMSK", "PRMT")),
    ("int compare/select", "integer", lambda o, m: o in ("ISETP", "ICMP", "SEL", "IMNMX", "FSEL")),
    ("conversion", "integer", lambda o, m: o in ("I2F", "F2I", "F2F", "I2I", "I2FP", "F2IP", "FRND")),
    ("load global", "memory", lambda o, m: o in ("LDG", "LD")),
    ("load local (stack)", "memory", lambda o, m: o == "LDL"),
    ("load shared", "memory", lambda o, m: o == "LDS"),
    ("load texture", "memory", lambda o, m: o in ("TEX", "TLD", "TLD4", "TXD", "TXQ", "TMML", "SULD")),
    ("load constant", "memory", lambda o, m: o in ("LDC", "ULDC")),
    ("store", "memory", lambda o, m: o in ("STG", "STL", "STS", "ST", "RED", "ATOM", "ATOMG", "ATOMS", "SUST")),
    ("control", "control", lambda o, m: o in ("BRA", "BRX", "JMP", "JMX", "CALL", "RET", "EXIT", "BSSY",
                                               "BSYNC", "BREAK", "BMOV", "WARPSYNC", "YIELD", "NOP", "KILL",
                                               "BPT", "ACQBULK", "ELECT")),
    ("predicate/vote", "control", lambda o, m: o in ("PLOP3", "P2R", "R2P", "VOTE", "VOTEU", "PSETP")),
]


def classify_opcode(text: str) -> tuple[str, str]:
    """A SASS instruction or opcode ('IMAD.SHL.U32 R2, R0, 0x4, RZ', '@P0 BRA', 'FFMA') ->
    (category, group). Uniform-datapath ops (UIADD3, ...) count as their vector twin."""
    t = text.strip()
    t = re.sub(r"^@!?U?P[T0-9]+\s+", "", t)  # predicate guard
    word = t.split()[0] if t else ""
    parts = word.split(".")
    op, mods = parts[0].upper(), [p.upper() for p in parts[1:]]
    if op.startswith("U") and op not in ("UNKNOWN",) and len(op) > 2:
        twin = op[1:]
        if any(pred(twin, mods) for _, _, pred in _OP_GROUPS):
            op = twin
    for cat, group, pred in _OP_GROUPS:
        if pred(op, mods):
            return cat, group
    return "other", "other"


def read_source_csv(text: str) -> dict[str, dict[str, float]]:
    """``ncu --page source --csv --print-source sass`` -> {kernel: {category: thread instructions}}
    (warp instructions where the thread count is missing). One table per kernel; a kernel's name
    line ('Kernel Name: x' or a lone quoted name) may precede its table."""
    out: dict[str, dict[str, float]] = {}
    kernel = "?"
    header = None
    src_col = cnt_col = None
    for row in csv.reader(io.StringIO(text)):
        if not row or not any(c.strip() for c in row):
            continue
        first = row[0].strip()
        if len(row) <= 2 and not _num(first):
            name = first.split(":", 1)[1].strip() if first.lower().startswith(("kernel", "function")) and ":" in first else first
            if name and not name.startswith("=="):
                kernel = name
            header = None
            continue
        if any(c.strip() == "Source" for c in row):
            header = [c.strip() for c in row]
            src_col = header.index("Source")
            cnt_col = next((header.index(c) for c in ("Thread Instructions Executed", "Predicated-On Thread Instructions Executed",
                                                       "Instructions Executed", "inst_executed") if c in header), None)
            continue
        if header is None or cnt_col is None or len(row) <= max(src_col, cnt_col):
            continue
        n = _num(row[cnt_col])
        if not n:
            continue
        cat, _ = classify_opcode(row[src_col])
        d = out.setdefault(kernel, {})
        d[cat] = d.get(cat, 0.0) + n
    return out


def read_raw_file(raw_dir, name: str) -> str | None:
    """A raw ncu file's text, from NAME or its gzipped NAME.gz (committed runs keep the big
    ones compressed); None when neither is there."""
    import gzip

    p = Path(raw_dir) / name
    if p.exists():
        return p.read_text(encoding="utf-8")
    if p.with_name(name + ".gz").exists():
        return gzip.decompress(p.with_name(name + ".gz").read_bytes()).decode("utf-8")
    return None


def load_raw(raw_dir) -> tuple[list[dict], dict, dict | None]:
    raw = Path(raw_dir)
    recs = read_raw_csv(read_raw_file(raw, "ncu_raw.csv"), read_raw_file(raw, "ncu_instances.csv"))
    meta = json.loads(read_raw_file(raw, "target.json") or "{}")
    src_text = read_raw_file(raw, "ncu_source.csv")
    return recs, meta, (read_source_csv(src_text) if src_text is not None else None)


