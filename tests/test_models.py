"""Model lookup order, the pinned download and its refusal of changed files."""

import hashlib
import io
from pathlib import Path

import pytest

from rtbench.core.scenes import models
from rtbench.core.errors import RtbenchError


def test_lookup_order(tmp_path, monkeypatch):
    a, b, cache = tmp_path / "a", tmp_path / "b", tmp_path / "xdg"
    for d in (a, b, cache / "rtbench" / "models"):
        d.mkdir(parents=True)
        (d / "cow.obj").write_text("x")
    monkeypatch.setenv("XDG_CACHE_HOME", str(cache))
    monkeypatch.setenv("RTBENCH_MODELS", str(b))
    assert models.find_model("cow", a) == a / "cow.obj"  # --models first
    assert models.find_model("cow.obj") == b / "cow.obj"  # then $RTBENCH_MODELS
    monkeypatch.delenv("RTBENCH_MODELS")
    assert models.find_model("cow") == cache / "rtbench" / "models" / "cow.obj"  # then the cache


def test_missing_model_says_how(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("RTBENCH_MODELS", raising=False)
    with pytest.raises(RtbenchError, match="fetch-models"):
        models.find_model("cow")
    assert models.available_models() == []


def test_pins_match_shared_sums(models_dir):
    sums = Path(models_dir) / "SHA256SUMS"
    if not sums.is_file():
        pytest.skip("no SHA256SUMS beside the models")
    pinned = dict(reversed(line.split()) for line in sums.read_text().splitlines() if line.strip())
    assert pinned == models.PINS


def test_shared_models_match_pins(models_dir):
    for fname, pin in models.PINS.items():
        p = Path(models_dir) / fname
        if p.is_file():
            assert models.sha256(p) == pin, fname


class FakeResponse(io.BytesIO):
    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()


def test_fetch_accepts_pinned_and_refuses_changed(tmp_path, monkeypatch, models_dir):
    real = (Path(models_dir) / "cow.obj").read_bytes()
    assert hashlib.sha256(real).hexdigest() == models.PINS["cow.obj"]
    urls = []

    def good(url, timeout):
        urls.append(url)
        return FakeResponse(real)

    out = models.fetch_models(tmp_path / "ok", ["cow"], opener=good)
    assert out == [tmp_path / "ok" / "cow.obj"] and out[0].read_bytes() == real
    assert urls == [models.BASE_URL + "cow.obj"]
    # already there and intact: no second download
    models.fetch_models(tmp_path / "ok", ["cow"], opener=lambda *a, **k: pytest.fail("downloaded again"))

    def tampered(url, timeout):
        return FakeResponse(real + b"\n# changed\n")

    with pytest.raises(RtbenchError, match="does not match the pin"):
        models.fetch_models(tmp_path / "bad", ["cow"], opener=tampered)
    assert not (tmp_path / "bad").exists(), "a refused file is never written (nor its folder made)"


def test_fetch_network_error(tmp_path):
    def down(url, timeout):
        raise OSError("network unreachable")

    with pytest.raises(RtbenchError, match="could not download cow.obj"):
        models.fetch_models(tmp_path, ["cow"], opener=down)


def test_fetch_keeps_models_already_at_hand(tmp_path, monkeypatch, models_dir):
    """Without --dest, a pinned model in $RTBENCH_MODELS is used where it is: no download, so the
    README's main command runs offline when the models are there."""
    monkeypatch.setenv("RTBENCH_MODELS", str(models_dir))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    out = models.fetch_models(None, ["cow"], opener=lambda *a, **k: pytest.fail("downloaded"))
    assert out == [Path(models_dir) / "cow.obj"]
    # a changed copy there does not count: the pinned one is fetched into the cache
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "cow.obj").write_bytes(b"v 0 0 0\n")
    monkeypatch.setenv("RTBENCH_MODELS", str(bad))
    real = (Path(models_dir) / "cow.obj").read_bytes()
    out = models.fetch_models(None, ["cow"], opener=lambda url, timeout: FakeResponse(real))
    assert out == [tmp_path / "cache" / "rtbench" / "models" / "cow.obj"]


def test_fetch_offline_says_what_it_tried_and_the_way_forward(tmp_path, monkeypatch):
    """Issue 14.2: offline, the one line names the URL tried and the other way (a folder and
    RTBENCH_MODELS / --models), and no empty cache folder is left behind."""
    import urllib.error

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv("RTBENCH_MODELS", raising=False)

    def offline(url, timeout):
        raise urllib.error.URLError(OSError(-3, "Temporary failure in name resolution"))

    with pytest.raises(RtbenchError) as e:
        models.fetch_models(None, ["cow"], opener=offline)
    msg = str(e.value)
    assert models.BASE_URL + "cow.obj" in msg and "name resolution" in msg, msg
    assert "RTBENCH_MODELS" in msg and "--models" in msg, msg
    assert not (tmp_path / "cache").exists(), "no empty cache folder left behind"
    # an explicit --dest that did not exist is not left behind either; one that did is kept
    with pytest.raises(RtbenchError):
        models.fetch_models(tmp_path / "new" / "dest", ["cow"], opener=offline)
    assert not (tmp_path / "new").exists()
    (tmp_path / "kept").mkdir()
    with pytest.raises(RtbenchError):
        models.fetch_models(tmp_path / "kept", ["cow"], opener=offline)
    assert (tmp_path / "kept").is_dir()
