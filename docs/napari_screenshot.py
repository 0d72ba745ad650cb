"""Make docs/napari_viewer.png: a sample movie's results in napari with the plugin's widgets.

Run on a machine with a display (or under ``xvfb-run -a``), with the ``napari`` extra::

    xvfb-run -a python docs/napari_screenshot.py

It processes ``sample_data/c_buckle.tif`` into a temporary folder, opens the folder
with the plugin's reader, docks the two widgets, moves to the frame of largest bending energy (the C)
and saves a screenshot of the whole window.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "xcb")

REPO = Path(__file__).resolve().parents[1]


def main(out: Path = REPO / "docs" / "napari_viewer.png") -> Path:
    import napari
    from npe2 import PluginManager, PluginManifest
    from qtpy.QtWidgets import QApplication

    from actintrack.napari_plugin._widgets import ProcessWidget, ReviewWidget
    from actintrack.process import process_movie

    manager = PluginManager.instance()
    if "actintrack" not in manager._manifests:  # not installed: register the manifest of this checkout
        manager.register(PluginManifest.from_file(REPO / "actintrack" / "napari_plugin" / "napari.yaml"))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "c_buckle_actintrack"
        result = process_movie(REPO / "sample_data" / "c_buckle.tif", out=folder, overlay=False, quiet=True)
        ok = result.frames[(result.frames["filament"] == 0) & (result.frames["status"] == "ok")]
        frame = int(ok.loc[ok["energy"].idxmax(), "frame"])  # the most bent frame: the C
        viewer = napari.Viewer(show=True)
        viewer.window._qt_window.resize(1400, 860)
        viewer.open(str(folder), plugin="actintrack")
        review = ReviewWidget(viewer)
        viewer.window.add_dock_widget(ProcessWidget(viewer), name="Trace filaments", area="right")
        viewer.window.add_dock_widget(review, name="Review and correct", area="right", tabify=True)
        viewer.dims.set_current_step(0, frame)
        for _ in range(5):
            QApplication.processEvents()
        viewer.reset_view()
        review.refresh()
        for _ in range(5):
            QApplication.processEvents()
        viewer.screenshot(str(out), canvas_only=False, flash=False)
        viewer.close()
    return out


if __name__ == "__main__":
    print(main(*(Path(a) for a in sys.argv[1:])))
