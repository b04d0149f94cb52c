"""Where test models live: lookup by name, and a pinned download into the user cache.

The meshes are not ours to commit (see ../shared/models/README.md). They are found in, in order:
``--models DIR``, ``$RTBENCH_MODELS``, then the user cache (``$XDG_CACHE_HOME/rtbench/models``).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

from ..errors import RtbenchError

BASE_URL = (
    "https://raw.githubusercontent.com/alecjacobson/common-3d-test-models/"
    "8a4f8642acaf43f9cd7b67858a1502e1055ef202/data/"
)

# SHA-256 pins of alecjacobson/common-3d-test-models at the commit above.
PINS = {
    "cow.obj": "69afce548640bc2beb0c44894d1a24d5766cc9cd3fd74f3ec55b4e229104b23f",
    "homer.obj": "b20b1391fd62964f65703d748514d86d747d1202d38e55e0f1addac7a5a10e8b",
    "spot.obj": "0738b5e8608fed74e5e8c7aa8dd0af97b4b74f9f6cbf7aac84cd7e40b2e44a75",
    "stanford-bunny.obj": "1eb35d1e21ce99e5ce911353b6be278990713448dd9e8f5c9387f9de39b32205",
    "teapot.obj": "1b5396fedd74b577e32cef41146582c2f2e1a050d5b4915193c0ac1ad4187ed4",
}

MODEL_NAMES = tuple(p[: -len(".obj")] for p in PINS)


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rtbench" / "models"


def search_dirs(models_dir: str | os.PathLike | None = None) -> list[Path]:
    dirs = []
    if models_dir:
        dirs.append(Path(models_dir))
    env = os.environ.get("RTBENCH_MODELS")
    if env:
        dirs.append(Path(env))
    dirs.append(cache_dir())
    return dirs


def find_model(name: str, models_dir: str | os.PathLike | None = None) -> Path:
    """Path of a model by name ('cow' or 'cow.obj'); a clear error says how to get it."""
    fname = name if name.endswith(".obj") else name + ".obj"
    for d in search_dirs(models_dir):
        p = d / fname
        if p.is_file():
            return p
    where = ", ".join(str(d) for d in search_dirs(models_dir))
    raise RtbenchError(
        f"model '{name}' not found in {where}; run 'rtbench fetch-models' "
        "or point --models / RTBENCH_MODELS at a folder holding it"
    )


def available_models(models_dir: str | os.PathLike | None = None) -> list[str]:
    found = []
    for stem in MODEL_NAMES:
        try:
            find_model(stem, models_dir)
            found.append(stem)
        except RtbenchError:
            pass
    return found


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fetch_models(dest: Path | None = None, names=None, opener=None) -> list[Path]:
    """Download the pinned models into ``dest`` (the cache by default), refusing a changed file.
    Without ``dest`` a model already found with its pin ($RTBENCH_MODELS, the cache) is kept where
    it is: an offline machine with the models at hand needs no network."""
    if names:
        known = {f[:-4] for f in PINS}
        unknown = [n for n in names if n not in known and n not in PINS]
        if unknown:
            raise RtbenchError(f"unknown model '{unknown[0]}'; valid: {', '.join(sorted(known))}")
    look = [Path(dest)] if dest else search_dirs()
    dest = Path(dest) if dest else cache_dir()
    made: list[Path] = []  # folders this call creates (innermost first): removed again if left empty
    out = []
    try:
        for fname, pin in PINS.items():
            if names and fname[:-4] not in names and fname not in names:
                continue
            have = next((d / fname for d in look if (d / fname).is_file() and sha256(d / fname) == pin), None)
            if have is not None:
                out.append(have)
                continue
            out.append(_download(fname, pin, dest, opener, made))
    finally:
        for d in made:
            try:
                d.rmdir()  # only if still empty
            except OSError:
                break
    return out


def _download(fname: str, pin: str, dest: Path, opener, made: list) -> Path:
    if opener is None:
        import urllib.request  # here: it costs `rtbench --help` a tenth of a second

        opener = urllib.request.urlopen
    url = BASE_URL + fname
    try:
        with opener(url, timeout=60) as r:
            data = r.read()
    except Exception as e:  # network errors come in many types
        why = getattr(e, "reason", None) or e
        raise RtbenchError(f"could not download {fname} from {url} ({why}); or put the files "
                           f"({', '.join(PINS)}) in a folder and set RTBENCH_MODELS or pass --models") from None
    got = hashlib.sha256(data).hexdigest()
    if got != pin:
        raise RtbenchError(f"{fname}: SHA-256 {got} does not match the pin {pin}; refused")
    missing = [p for p in [dest, *dest.parents] if not p.exists()]
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RtbenchError(f"{dest}: cannot create the models folder ({e.strerror})") from None
    made += [p for p in missing if p not in made]
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=dest, prefix=f".{fname}.")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, dest / fname)
    except OSError as e:
        if tmp and os.path.exists(tmp):
            os.unlink(tmp)
        raise RtbenchError(f"{dest / fname}: could not write ({e.strerror})") from None
    return dest / fname
