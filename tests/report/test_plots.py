"""casmm.report.plots.save_figure: a figure reaches disk whole or not at all."""

import matplotlib.pyplot as plt
import pytest

from casmm.report.plots import save_figure


def test_save_figure_writes_atomically_and_closes(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    path = save_figure(fig, tmp_path / "f.png", dpi=50)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]


def test_failed_render_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "f.png"
    target.write_bytes(b"old")
    fig, _ = plt.subplots()

    def broken(buf, **kw):
        buf.write(b"half a png")
        raise RuntimeError("renderer died")

    monkeypatch.setattr(fig, "savefig", broken)
    with pytest.raises(RuntimeError, match="renderer died"):
        save_figure(fig, target)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]
    assert not plt.fignum_exists(fig.number)


def test_import_leaves_the_backend_to_the_caller(tmp_path):
    # in a fresh interpreter: importing the module and saving a figure selects no backend and
    # does not import pyplot (a notebook's %matplotlib inline must still be in charge afterwards)
    import subprocess
    import sys

    code = ("import sys, matplotlib\n"
            "from casmm.report.plots import new_figure, save_figure\n"
            "assert 'matplotlib.pyplot' not in sys.modules\n"
            "fig, ax = new_figure(1, 2, figsize=(3, 2))\n"
            "ax[0].plot([0, 1], [1, 0])\n"
            f"save_figure(fig, {str(tmp_path / 'g.png')!r}, dpi=40)\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n"
            "print(type(fig).__name__, type(fig.canvas).__name__)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={
        **__import__("os").environ, "MPLBACKEND": ""})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["Figure", "FigureCanvasAgg"]
    assert (tmp_path / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_join_pyplot_when_the_caller_uses_it():
    # pyplot is imported by this module: figures are pyplot's, so an inline backend shows them
    from casmm.report.plots import new_figure

    fig, _ = new_figure(2, 1)
    try:
        assert plt.fignum_exists(fig.number)
    finally:
        plt.close(fig)
