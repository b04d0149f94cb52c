"""Plot helpers: atomic PNGs, resolution order, a failing figure is a warning."""

from __future__ import annotations

from PIL import Image

from rtbench import plots


def test_save_writes_a_png_and_res_key_orders_resolutions(tmp_path):
    fig, ax = plots.plt.subplots()
    ax.plot([1, 2], [3, 4])
    p = plots.save(fig, tmp_path / "a" / "f.png")
    assert Image.open(p).format == "PNG" and not list((tmp_path / "a").glob("*.tmp"))
    assert sorted(["640x480", "32x24", "1024x768"], key=plots.res_key) == ["32x24", "640x480", "1024x768"]


def test_draw_each_leaves_out_none_and_warns_on_failure(tmp_path, capsys):
    def broken():
        raise ValueError("Data cannot be log-scaled")

    fig, _ = plots.plt.subplots()
    got = plots.draw_each({"ok": lambda: plots.save(fig, tmp_path / "ok.png"), "none": lambda: None, "bad": broken})
    assert list(got) == ["ok"]
    assert "bad not drawn: ValueError: Data cannot be log-scaled" in capsys.readouterr().err
