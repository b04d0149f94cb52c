"""Validated scenes kept in the user cache, read back as memory maps (issue 18).

An entry is a folder ``<cache>/<sha256 of the file>-<rtbench version>-f<FORMAT>/`` holding
``vertices.npy`` (float32 (V, 3)), ``faces.npy`` (int32 (F, 3)) and ``meta.json`` (shapes and
the SHA-256 of each array file). It is written into a temporary folder beside it and renamed into
place, so a reader sees a whole entry or none. On reading, every file's size, header and digest
is checked against meta.json; an entry that fails any check is removed and the scene rebuilt
from its file, never trusted. The cache is an optimisation only: a cache that cannot be written
(read-only, full disk) leaves loading as it was.

A file's digest is remembered per path with its stat (digest_of), so an unchanged file is not
hashed again.

Where: ``$RTBENCH_SCENE_CACHE`` (``off`` turns it off), else ``$XDG_CACHE_HOME/rtbench/scenes``,
else ``~/.cache/rtbench/scenes``. Files smaller than MIN_BYTES are parsed each time (quicker than
a cache entry).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

FORMAT = 2  # bump when an entry's layout, the meaning of its arrays or what a loader accepts changes
# (2: a truncated OFF or ASCII PLY file, once loaded as part of its mesh, and a .gltf that is not
# JSON, once loaded as its folder's model.gltf, are refused)
MIN_BYTES = 1 << 20


def cache_dir() -> Path | None:
    env = os.environ.get("RTBENCH_SCENE_CACHE")
    if env:
        return None if env.lower() in ("off", "0", "no", "false") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rtbench" / "scenes"


def version() -> str:
    try:
        from importlib.metadata import version as v

        return v("rtbench")
    except Exception:  # not installed (a source tree on sys.path): the package's own number
        return "src"


def file_digest(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def _stat_key(path) -> list:
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev]


def _index_path(path) -> Path | None:
    d = cache_dir()
    if d is None:
        return None
    real = os.path.realpath(path)
    return d / "paths" / (hashlib.sha256(real.encode("utf-8", "surrogateescape")).hexdigest()[:32] + ".json")


def digest_of(path) -> str:
    """The file's SHA-256, remembered per path with its size, mtime, ctime and inode (as git's
    index does): a file unchanged since it was last hashed is not read again (an 80 MB file
    costs 0.1-0.3 s to hash). Any change of those (a write always moves ctime) hashes it anew."""
    ip = _index_path(path)
    key = _stat_key(path)
    if ip is not None:
        try:
            rec = json.loads(ip.read_text(encoding="utf-8"))
            if rec.get("stat") == key and isinstance(rec.get("sha256"), str) and len(rec["sha256"]) == 64:
                return rec["sha256"]
        except (OSError, ValueError):
            pass
    digest = file_digest(path)
    if ip is not None and _stat_key(path) == key:  # not changed while it was read
        try:
            ip.parent.mkdir(parents=True, exist_ok=True)
            tmp = ip.with_name(f".{ip.name}.{os.getpid()}.tmp")
            rec = {"path": os.path.realpath(path), "stat": key, "sha256": digest}
            tmp.write_text(json.dumps(rec), encoding="utf-8")
            os.replace(tmp, ip)
        except OSError:
            pass
    return digest


def entry_path(digest: str) -> Path | None:
    d = cache_dir()
    return None if d is None else d / f"{digest}-{version()}-f{FORMAT}"


def _array_digest(a: np.ndarray) -> str:
    return hashlib.sha256(memoryview(np.ascontiguousarray(a)).cast("B")).hexdigest()


def load(digest: str):
    """(vertices, faces) of the entry for a file of this digest, as read-only-safe copy-on-write
    memory maps; None when there is none or it fails a check (then it is removed)."""
    e = entry_path(digest)
    if e is None or not e.is_dir():
        return None
    try:
        meta = json.loads((e / "meta.json").read_text(encoding="utf-8"))
        out = []
        for name, dtype in (("vertices", np.float32), ("faces", np.int32)):
            a = np.load(e / f"{name}.npy", mmap_mode="c", allow_pickle=False)
            want = meta[name]
            if a.dtype != dtype or a.ndim != 2 or a.shape[1] != 3 or list(a.shape) != want["shape"]:
                raise ValueError(f"{name}: {a.dtype} {a.shape}")
            if _array_digest(a) != want["sha256"]:
                raise ValueError(f"{name}: digest")
            out.append(np.asarray(a))
        v, f = out
        if f.size and (int(f.min()) < 0 or int(f.max()) >= v.shape[0]):  # cannot happen past the digest
            raise ValueError("faces out of range")
        return v, f
    except Exception:  # noqa: BLE001  any fault at all: not trusted, rebuilt
        remove(e)
        return None


def remove(e: Path) -> None:
    try:
        gone = e.with_name(f".gone-{e.name}-{os.getpid()}")
        os.replace(e, gone)  # atomic: no reader sees half a removal
        shutil.rmtree(gone, ignore_errors=True)
    except OSError:
        shutil.rmtree(e, ignore_errors=True)


def store(digest: str, vertices: np.ndarray, faces: np.ndarray, source: str = "") -> Path | None:
    """Write an entry (atomically); None when the cache is off or cannot be written."""
    e = entry_path(digest)
    if e is None:
        return None
    tmp = None
    try:
        e.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=e.parent, prefix=".tmp-"))
        meta = {"format": FORMAT, "rtbench": version(), "file_sha256": digest, "source": source}
        for name, a, dtype in (("vertices", vertices, np.float32), ("faces", faces, np.int32)):
            a = np.ascontiguousarray(a, dtype=dtype)
            with open(tmp / f"{name}.npy", "wb") as fh:  # no fsync: a torn entry fails its digest
                np.save(fh, a, allow_pickle=False)
            meta[name] = {"shape": list(a.shape), "sha256": _array_digest(a)}
        (tmp / "meta.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
        os.chmod(tmp, 0o755)
        try:
            os.rename(tmp, e)
        except OSError:  # another process stored it first (or a stale entry is there): keep theirs
            if not e.is_dir():
                raise
            shutil.rmtree(tmp, ignore_errors=True)
        return e
    except OSError:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        return None
