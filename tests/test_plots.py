"""3D renders: the interactive-view decision under each environment, the PNG path that
scripts and papermill take, and the trame view of an interactive JupyterLab kernel (shown
without a browser: pyvista's show is recorded)."""

from __future__ import annotations

import os
import sys
import types

import numpy as np
import pytest

from labkit import plots
from labkit.errors import ConfigError

ENV = ("LABKIT_INTERACTIVE", "CI", "JPY_SESSION_NAME")


@pytest.fixture
def env(monkeypatch):
    """A clean environment; ``env(kernel=True)`` simulates a JupyterLab kernel."""
    for var in ENV:
        monkeypatch.delenv(var, raising=False)

    def set_up(kernel: bool = False, **variables):
        if kernel:
            monkeypatch.setitem(sys.modules, "ipykernel", types.ModuleType("ipykernel"))
            monkeypatch.setenv("JPY_SESSION_NAME", "/home/me/notebooks/01_figure_scan.ipynb")
        else:
            monkeypatch.delitem(sys.modules, "ipykernel", raising=False)
        for k, v in variables.items():
            monkeypatch.setenv(k, v)

    return set_up


def test_interactive_only_in_a_jupyterlab_kernel(env, monkeypatch):
    pytest.importorskip("trame")
    env()  # a script or pytest
    assert plots.interactive_3d() is False
    env(kernel=True, PYVISTA_OFF_SCREEN="true", MPLBACKEND="Agg")  # make lab exports both
    assert plots.interactive_3d() is True
    monkeypatch.delenv("JPY_SESSION_NAME")  # papermill / nbclient: a kernel, no session
    assert plots.interactive_3d() is False
    env(kernel=True, CI="true")
    assert plots.interactive_3d() is False
    env(kernel=True, LABKIT_INTERACTIVE="0")
    assert plots.interactive_3d() is False
    env(kernel=False, LABKIT_INTERACTIVE="1", CI="true")  # the override wins over everything
    assert plots.interactive_3d() is True
    assert plots.interactive_3d(False) is False  # and the argument over the override
    env(LABKIT_INTERACTIVE="maybe")
    with pytest.raises(ConfigError, match="LABKIT_INTERACTIVE='maybe'"):
        plots.interactive_3d()


def test_interactive_without_trame_falls_back_or_says_how(env, monkeypatch):
    monkeypatch.setattr(plots, "_trame_available", lambda: False)
    env(kernel=True)
    assert plots.interactive_3d() is False
    env(kernel=True, LABKIT_INTERACTIVE="1")
    with pytest.raises(ConfigError, match=r"\[lab\]"):
        plots.interactive_3d()


@pytest.fixture
def shows(monkeypatch):
    """Records pyvista's Plotter.show and IPython's display instead of starting trame."""
    pv = pytest.importorskip("pyvista")
    calls = {"show": [], "display": []}

    def show(self, **kwargs):
        calls["show"].append((self, kwargs))
        return "trame-widget"

    monkeypatch.setattr(pv.Plotter, "show", show)
    display = pytest.importorskip("IPython.display")
    monkeypatch.setattr(display, "display", lambda obj: calls["display"].append(obj))
    return calls


def _cloud():
    rng = np.random.default_rng(0)
    return rng.uniform(-1, 1, (500, 3))


def _mesh():
    o3d = pytest.importorskip("open3d")
    return o3d.geometry.TriangleMesh.create_sphere(0.5, resolution=8)


@pytest.mark.parametrize("what", ["cloud", "mesh"])
def test_scripts_and_papermill_get_the_png_only(what, env, shows, tmp_path):
    env()
    path = tmp_path / f"{what}.png"
    if what == "cloud":
        out = plots.render_point_cloud(_cloud(), path, window_size=(160, 120))
    else:
        out = plots.render_mesh(_mesh(), path, window_size=(160, 120))
    assert out == path and path.stat().st_size > 0
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert shows == {"show": [], "display": []}


@pytest.mark.parametrize("what", ["cloud", "mesh"])
def test_jupyterlab_gets_the_trame_view_and_the_png(what, env, shows, tmp_path):
    pytest.importorskip("trame")
    env(kernel=True)
    path = tmp_path / f"{what}.png"
    if what == "cloud":
        out = plots.render_point_cloud(_cloud(), path, window_size=(160, 120), title="t")
    else:
        out = plots.render_mesh(_mesh(), path, window_size=(160, 120))
    assert out == path and path.stat().st_size > 0  # the notebooks' Image(filename=...)
    (plotter, kwargs), = shows["show"]
    assert kwargs["jupyter_backend"] == "trame" and kwargs["return_viewer"] is True
    assert plotter.notebook is True and plotter.mesh is not None
    assert shows["display"] == ["trame-widget"]


def test_a_real_kernel_gets_a_trame_widget_and_the_png(tmp_path, monkeypatch):
    """End to end in a real Jupyter kernel (no browser): with the view forced on, the cell's
    output holds pyvista's trame widget and the PNG is written."""
    pytest.importorskip("trame_pyvista")
    import nbformat
    from nbclient import NotebookClient

    from labkit.runner.reproduce import kernel_name

    png = tmp_path / "cloud.png"
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell(
            "import numpy as np, open3d as o3d\n"
            "from labkit import plots\n"
            "pts = np.random.default_rng(0).random((500, 3))\n"
            "pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))\n"
            f"print(plots.interactive_3d(), plots.render_point_cloud(pcd, {str(png)!r}))\n"
        )
    ]
    monkeypatch.setenv("LABKIT_INTERACTIVE", "1")
    NotebookClient(nb, kernel_name=kernel_name(), timeout=300).execute()
    outputs = nb.cells[0].outputs
    kinds = [k for o in outputs for k in o.get("data", {})]
    assert "application/vnd.jupyter.widget-view+json" in kinds
    assert any(f"True {png}" in o.get("text", "") for o in outputs)
    assert png.is_file() and png.stat().st_size > 1000


def test_headless_plots_ask_vtk_for_egl_and_keep_a_users_choice(monkeypatch):
    from labkit import plots

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    plots._headless_render_window()
    assert os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkEGLRenderWindow"
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    plots._headless_render_window()
    assert os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkOSOpenGLRenderWindow"
