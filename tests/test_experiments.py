"""experiments: every shipped file passes the validator; a bad experiment file is one line naming
the file and the key, before anything runs."""

from __future__ import annotations

import pytest

from rtbench import experiments
from rtbench import cli
from rtbench.core.errors import RtbenchError

GOOD = 'kind = "fps"\nscenes = ["sphere"]\nresolutions = ["64x48"]\n'


@pytest.mark.parametrize("name", experiments.names())
def test_shipped_experiments_are_valid(name):
    for quick in (False, True):
        for spec in experiments.expand([name], quick):
            assert spec["name"]


BAD = {
    "scenes-not-a-list": ('kind = "fps"\nscenes = "cow"\nresolutions = ["64x48"]\n', "'scenes' must be a non-empty list"),
    "empty-scenes": ('kind = "fps"\nscenes = []\nresolutions = ["64x48"]\n', "'scenes' must be a non-empty list"),
    "unknown-scene": ('kind = "fps"\nscenes = ["nosuch"]\nresolutions = ["64x48"]\n', "unknown scene 'nosuch'"),
    "bad-plane": ('kind = "fps"\nscenes = ["plane:7"]\nresolutions = ["64x48"]\n', "2*m^2"),
    "zero-resolution": ('kind = "fps"\nscenes = ["sphere"]\nresolutions = ["0x48"]\n', "must be positive"),
    "not-wxh": ('kind = "fps"\nscenes = ["sphere"]\nresolutions = ["64*48"]\n', "is not WxH"),
    "huge-resolution": ('kind = "fps"\nscenes = ["sphere"]\nresolutions = ["100000x100000"]\n', "larger than"),
    "repeats-text": (GOOD + 'repeats = "x"\n', "'repeats' must be a whole number in 1..10000"),
    "repeats-zero": (GOOD + "repeats = 0\n", "'repeats' must be a whole number in 1..10000"),
    "repeats-bool": (GOOD + "repeats = true\n", "'repeats' must be a whole number"),
    "warmup-float": (GOOD + "warmup = 1e9\n", "'warmup' must be a whole number in 0..1000"),
    "typo-key": (GOOD + "repeat = 3\n", "unknown key 'repeat'"),
    "typo-in-quick": (GOOD + "[quick]\nrepeat = 3\n", "[quick] unknown key 'repeat'"),
    "unknown-backend": (GOOD + 'backends = ["nosuch"]\n', "unknown backend 'nosuch'"),
    "bad-block": (GOOD + 'blocks = ["64x64"]\n', "not a CUDA block"),
    "missing-resolutions": ('kind = "fps"\nscenes = ["sphere"]\n', "'resolutions' is missing"),
    "no-kind": ('scenes = ["sphere"]\nresolutions = ["64x48"]\n', "'kind' is missing"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_experiment_file_is_one_line(tmp_path, capsys, case):
    text, words = BAD[case]
    f = tmp_path / "mine.toml"
    f.write_text(text, encoding="utf-8")
    with pytest.raises(RtbenchError, match=None) as e:
        experiments.load(str(f))
    msg = str(e.value)
    assert msg.startswith(f"{f}: ") and words in msg and "\n" not in msg, msg
    out = tmp_path / "run"
    assert cli.main(["run", str(f), "--backends", "numba", "--out", str(out)]) != 0
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not (out / "samples.csv").exists()


def test_a_good_file_of_ones_own_plans(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text(GOOD + 'renders = ["64x48"]\nrepeats = 2\n[quick]\nrepeats = 1\n', encoding="utf-8")
    (spec,) = experiments.expand([str(f)], quick=True)
    assert spec["repeats"] == 1 and spec["name"] == "mine"
