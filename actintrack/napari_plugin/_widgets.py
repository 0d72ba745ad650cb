"""The plugin's dock widgets: run ``process`` on an image layer; review and correct the traces."""

from __future__ import annotations

import math
from pathlib import Path

from magicgui import widgets
from qtpy.QtCore import QObject, Signal

from ._layers import METADATA_KEY, corrections_from_layer, frame_summary, layer_data

__all__ = ["ProcessWidget", "ReviewWidget", "add_results_layers"]

_THRESHOLDS = ("otsu", "isodata", "triangle", "li", "local")


def _results_layers(viewer, folder: str | None = None) -> dict:
    """The layers the plugin made, by role, for one results folder (default: the last one opened)."""
    found = {}
    for layer in viewer.layers:
        info = layer.metadata.get(METADATA_KEY)
        if not info:
            continue
        if folder is None or info["folder"] == folder:
            found.setdefault(info["folder"], {})[info["role"]] = layer
    if not found:
        return {}
    return found[folder] if folder is not None else list(found.values())[-1]


def add_results_layers(viewer, results, with_image: bool = True) -> list:
    """Add (or, when already shown, refresh in place) the layers of a results folder."""
    from napari.layers import Layer

    shown = _results_layers(viewer, str(results.folder))
    added = []
    for data, kwargs, kind in layer_data(results, with_image=with_image and "movie" not in shown):
        role = kwargs["metadata"][METADATA_KEY]["role"]
        if role in shown:
            viewer.layers.remove(shown[role])  # same place, new data: simplest is a fresh layer
        layer = Layer.create(data, kwargs, kind)
        viewer.add_layer(layer)
        added.append(layer)
    return added


class _Progress(QObject):
    """Carries ``progress(done, total)`` from the worker thread to the GUI thread (a queued signal)."""

    step = Signal(int, int)


class ProcessWidget(widgets.Container):
    """*Trace filaments*: ``actintrack process`` on an image layer, with its main parameters.

    The layer's own file is processed when it is a TIFF (the calibration in the
    file is used unless the pixel size or frame interval are given here); a layer
    without a file is first saved as an ImageJ TIFF into the output folder. The
    outputs are the usual ones (frames, centrelines, turns, meta.json); the results
    are then opened as layers.
    """

    def __init__(self, napari_viewer):
        super().__init__(labels=True)
        self.viewer = napari_viewer
        self.image = widgets.ComboBox(label="image", choices=self._image_layers)
        self.out = widgets.FileEdit(label="output folder", mode="d", value="")
        self.pixel_size = widgets.FloatSpinBox(label="pixel size (um, 0: file)", value=0.0, min=0.0, max=100.0,
                                               step=0.001)
        self.frame_interval = widgets.FloatSpinBox(label="frame interval (s, 0: file)", value=0.0, min=0.0,
                                                   max=1e4, step=0.01)
        self.first = widgets.SpinBox(label="first frame", value=0, min=0, max=10 ** 7)
        self.stop = widgets.SpinBox(label="stop frame (0: all)", value=0, min=0, max=10 ** 7)
        self.threshold = widgets.ComboBox(label="threshold", choices=_THRESHOLDS, value="otsu")
        self.blur = widgets.FloatSpinBox(label="blur sigma (px)", value=1.0, min=0.0, max=20.0, step=0.1)
        self.lp = widgets.FloatSpinBox(label="lp (um)", value=17.0, min=0.01, max=1e4)
        self.shear = widgets.FloatSpinBox(label="shear rate (1/s, 0: none)", value=0.0, min=0.0, max=1e5)
        self.run_button = widgets.PushButton(text="Run process")
        self.progress = widgets.ProgressBar(label="frames", value=0, min=0, max=1)
        self.message = widgets.Label(value="")
        self.extend([self.image, self.out, self.pixel_size, self.frame_interval, self.first, self.stop,
                     self.threshold, self.blur, self.lp, self.shear, self.run_button, self.progress, self.message])
        self._signal = _Progress()
        self._signal.step.connect(self._show_progress)
        self.run_button.changed.connect(lambda: self.run(blocking=False))
        napari_viewer.layers.events.inserted.connect(lambda e: self.image.reset_choices())
        napari_viewer.layers.events.removed.connect(lambda e: self.image.reset_choices())
        self.result = None
        self.worker = None

    def _image_layers(self, _widget=None):
        return [(layer.name, layer) for layer in self.viewer.layers if layer._type_string == "image"]

    def _show_progress(self, done: int, total: int) -> None:
        self.progress.max = max(total, 1)
        self.progress.value = done

    def _movie_path(self, layer, out: Path) -> Path:
        source = getattr(layer.source, "path", None)
        if source is not None and Path(source).suffix.lower() in (".tif", ".tiff") and Path(source).is_file():
            return Path(source)
        import numpy as np
        import tifffile

        data = np.asarray(layer.data)
        if data.ndim == 2:
            data = data[None]
        path = out / f"{layer.name or 'image'}.tif"
        size = self.pixel_size.value or float(layer.scale[-1])
        tifffile.imwrite(path, data, imagej=True, resolution=(1 / size, 1 / size),
                         metadata={"axes": "TYX", "unit": "um",
                                   **({"finterval": self.frame_interval.value} if self.frame_interval.value else {})})
        return path

    def arguments(self) -> dict:
        """The keyword arguments of :func:`actintrack.process.process_movie` that the fields stand for."""
        layer = self.image.value
        if layer is None:
            from ..errors import ActintrackError

            raise ActintrackError("no image layer to process")
        out = Path(self.out.value) if str(self.out.value) not in ("", ".") else None
        source = getattr(layer.source, "path", None)
        if out is None:
            base = Path(source).parent if source else Path.cwd()
            out = base / f"{Path(source).stem if source else layer.name}_actintrack"
        out.mkdir(parents=True, exist_ok=True)
        return {"path": self._movie_path(layer, out), "out": out,
                "pixel_size": self.pixel_size.value or None, "frame_interval": self.frame_interval.value or None,
                "frames": (self.first.value, self.stop.value or None), "threshold": self.threshold.value,
                "blur_sigma_px": self.blur.value, "lp_um": self.lp.value,
                "shear_rate_s": self.shear.value or None, "overlay": False, "quiet": True}

    def run(self, blocking: bool = True):
        """Run process; ``blocking=False`` runs it in a worker thread (the button)."""
        from ..process import process_movie

        kwargs = self.arguments()
        path = kwargs.pop("path")
        self.run_button.enabled = False
        self.message.value = f"tracing {path.name} ..."

        def work():
            return process_movie(path, progress=self._signal.step.emit, **kwargs)

        if blocking:
            try:
                return self._finished(work())
            finally:
                self.run_button.enabled = True
        from napari.qt.threading import create_worker

        self.worker = create_worker(work)
        self.worker.returned.connect(self._finished)
        self.worker.errored.connect(self._failed)
        self.worker.finished.connect(lambda: setattr(self.run_button, "enabled", True))
        self.worker.start()
        return self.worker

    def _failed(self, exc) -> None:
        self.message.value = f"failed: {exc}"

    def _finished(self, result):
        from ..corrections import load_results

        self.result = result
        summary = result.summary()
        self.message.value = (f"filament 0 ok in {summary['frames_ok']}/{summary['frames_total']} frames; "
                              f"outputs in {summary['out']}")
        add_results_layers(self.viewer, load_results(result.paths["meta"]))
        return result


class ReviewWidget(widgets.Container):
    """*Review and correct*: the current frame's statuses and observables, and the corrections.

    - the label follows the frame slider: each filament's status and observables;
    - *Set status*: the status of this frame (for the filament chosen) becomes the one chosen;
    - *Delete selected traces*: removes the selected paths of the centrelines layer;
    - moving a path's vertices (the layer's vertex tool) or drawing a new path
      (the path tool, on the frame shown) is picked up when saving;
    - *Save corrections* writes ``<stem>_corrections.csv`` (the rows are appended to
      the file's earlier ones), *Apply* recomputes the observables and turns and
      shows the corrected traces.
    """

    def __init__(self, napari_viewer):
        super().__init__(labels=False)
        self.viewer = napari_viewer
        self.info = widgets.Label(value="open a process output folder")
        self.filament = widgets.SpinBox(label="filament", value=0, min=0, max=10 ** 6)
        self.status = widgets.ComboBox(label="status", choices=["ok", "rejected", "ambiguous", "self_contact",
                                                                "touches_border", "out_of_focus", "merged"],
                                       value="rejected")
        self.set_status_button = widgets.PushButton(text="Set status of this frame")
        self.delete_button = widgets.PushButton(text="Delete selected traces")
        self.save_button = widgets.PushButton(text="Save corrections")
        self.apply_button = widgets.PushButton(text="Apply corrections (recompute)")
        self.extend([self.info, widgets.Container(widgets=[self.filament, self.status], layout="horizontal"),
                     self.set_status_button, self.delete_button, self.save_button, self.apply_button])
        self.set_status_button.changed.connect(lambda: self.set_status())
        self.delete_button.changed.connect(lambda: self.delete_selected())
        self.save_button.changed.connect(lambda: self.save_corrections())
        self.apply_button.changed.connect(lambda: self.apply_corrections())
        napari_viewer.dims.events.current_step.connect(lambda e: self.refresh())
        napari_viewer.layers.events.inserted.connect(lambda e: self.refresh())
        self.refresh()

    # -- what is shown ---------------------------------------------------------
    def _layers(self) -> dict:
        return _results_layers(self.viewer)

    def results(self):
        """The :class:`~actintrack.corrections.Results` of the folder shown (None if none)."""
        from ..corrections import load_results

        layers = self._layers()
        if "centrelines" not in layers:
            return None
        info = layers["centrelines"].metadata[METADATA_KEY]
        cached = getattr(self, "_results", None)
        if cached is None or str(cached.folder) != info["folder"]:
            self._results = load_results(Path(info["folder"]) / f"{info['stem']}_meta.json")
        return self._results

    def current_frame(self) -> int:
        return int(self.viewer.dims.current_step[0]) if self.viewer.dims.ndim >= 3 else 0

    def refresh(self) -> None:
        results = self.results()
        if results is None:
            return
        text = frame_summary(results, self.current_frame())
        edits = self._layers()["centrelines"].metadata[METADATA_KEY]["status_edits"]
        pending = [f"  filament {k}: status -> {s} (not saved)" for (f, k), s in sorted(edits.items())
                   if f == self.current_frame()]
        self.info.value = "\n".join([text, *pending])

    # -- corrections -------------------------------------------------------------
    def set_status(self, status: str | None = None, filament: int | None = None, frame: int | None = None) -> None:
        """Record a status for a frame and filament (default: those chosen in the widget, the frame shown)."""
        layer = self._layers()["centrelines"]
        key = (self.current_frame() if frame is None else int(frame),
               int(self.filament.value if filament is None else filament))
        layer.metadata[METADATA_KEY]["status_edits"][key] = status or self.status.value
        self.refresh()

    def delete_selected(self) -> None:
        layer = self._layers()["centrelines"]
        if layer.selected_data:
            layer.remove_selected()

    def pending(self):
        """The corrections the layer's edits stand for (a DataFrame; nothing is written)."""
        return corrections_from_layer(self.results(), self._layers()["centrelines"])

    def save_corrections(self) -> Path:
        """Write the edits into ``<stem>_corrections.csv`` (after the rows already there)."""
        import pandas as pd

        from ..corrections import read_corrections, write_corrections

        results = self.results()
        found = self.pending()
        target = results.corrections_file
        earlier = read_corrections(target) if target.exists() else found.iloc[:0]
        write_corrections(pd.concat([earlier, found], ignore_index=True), target)
        layer = self._layers()["centrelines"]
        # saved: the layer as it is now is the new reference, so saving again adds nothing
        from ._layers import _baseline

        features = layer.features.copy()
        for i, path in enumerate(layer.data):
            if not math.isfinite(features["frame"].iloc[i]) or features["frame"].iloc[i] < 0:
                features.loc[features.index[i], "frame"] = round(float(path[0][0]))
        layer.metadata[METADATA_KEY]["baseline"] = _baseline(layer.data, features)
        layer.metadata[METADATA_KEY]["status_edits"] = {}
        self.refresh()
        return target

    def apply_corrections(self):
        """Save, apply the corrections file, and show the recomputed traces."""
        from ..corrections import apply_corrections

        path = self.save_corrections()
        fixed = apply_corrections(self.results().folder / f"{self.results().stem}_meta.json", path)
        self._results = fixed
        add_results_layers(self.viewer, fixed)
        self.refresh()
        return fixed
