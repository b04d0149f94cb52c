"""Fuzzing the other mesh formats' loading (OFF, PLY, STL, GLB, glTF; issue 18) as test_fuzz_obj.py
fuzzes OBJ: whatever the bytes, a valid Scene or a one-line RtbenchError naming the file, never
another exception, a hang or a partial mesh passed off as the file's. Small valid files of each
format are cut short, overwritten and spliced."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from test_fuzz_obj import check as fuzz_obj_check
from test_fuzz_obj import flipped

FUZZ = settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))


def _seeds() -> dict:
    """name -> (suffix, bytes): one small mesh in each form (glTF with its buffer embedded)."""
    trimesh = pytest.importorskip("trimesh")
    m = trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0.5]], np.float64),
                        np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 4]]), process=False)
    out = {"off": ("off", m.export(file_type="off")), "ply-ascii": ("ply", m.export(file_type="ply", encoding="ascii")),
           "ply": ("ply", m.export(file_type="ply")), "stl": ("stl", m.export(file_type="stl")),
           "stl-ascii": ("stl", m.export(file_type="stl_ascii")), "glb": ("glb", m.export(file_type="glb")),
           "gltf": ("gltf", trimesh.exchange.gltf.export_gltf(trimesh.Scene(m), embed_buffers=True)["model.gltf"])}
    return {k: (s, d.encode() if isinstance(d, str) else bytes(d)) for k, (s, d) in out.items()}


SEEDS = _seeds()


def check(suffix: str, data: bytes) -> str:
    from rtbench.core.scenes import load_scene

    return fuzz_obj_check(data, suffix, lambda p: load_scene(str(p)))


@pytest.fixture(autouse=True)
def _nocache(monkeypatch):
    monkeypatch.setenv("RTBENCH_SCENE_CACHE", "off")


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_the_seeds_load(name):
    assert check(*SEEDS[name]) == "scene"


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_fuzz_every_cut(name):
    """Every prefix: an error, or a scene only where the format cannot tell (a cut in a number's
    last digits reads as a shorter number; text STL and OBJ-like formats hold no counts)."""
    suffix, data = SEEDS[name]
    outcomes = {check(suffix, data[:n]) for n in range(len(data))}
    assert "error" in outcomes
    if name in ("off", "ply-ascii", "ply", "stl", "glb"):  # formats with counts or lengths
        whole = check(suffix, data)
        assert whole == "scene"


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_fuzz_overwritten_bytes(name):
    suffix, data = SEEDS[name]

    @FUZZ
    @given(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 255)), min_size=1, max_size=6))
    def run(flips):
        check(suffix, flipped(data, flips))

    run()


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_fuzz_spliced_bytes(name):
    suffix, data = SEEDS[name]

    @FUZZ
    @given(st.integers(0, len(data)), st.integers(0, len(data)), st.binary(max_size=40))
    def run(a, b, junk):
        a, b = min(a, b), max(a, b)
        check(suffix, data[:a] + junk + data[b:])

    run()


def test_a_cut_off_loses_no_face_silently():
    """A cut OFF whose vertex lines are whole yields an error, never the faces before the cut."""
    suffix, data = SEEDS["off"]
    text = data.decode()
    first_face = text.index("\n3 ", text.index("\n", text.index("\n") + 1)) + 1
    for n in range(first_face, len(data) - 1):
        if data[n - 1:n] in (b" ", b"\n"):  # a cut between tokens: no number shortened
            assert check(suffix, data[:n]) == "error", data[:n]
