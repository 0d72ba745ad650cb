"""The napari reader: a ``process`` output folder, or its ``<stem>_meta.json``."""

from __future__ import annotations

from pathlib import Path

__all__ = ["napari_get_reader", "read_results"]


def _meta_of(path: Path) -> Path | None:
    if path.is_file():
        return path if path.name.endswith("_meta.json") else None
    if path.is_dir():
        found = [p for p in path.glob("*_meta.json") if not p.name.startswith(".")]
        return found[0] if len(found) == 1 else None
    return None


def napari_get_reader(path):
    """The reader for ``path`` when it is a process output folder (or its meta.json), else None."""
    if isinstance(path, (list, tuple)):
        if len(path) != 1:
            return None
        path = path[0]
    meta = _meta_of(Path(path))
    if meta is None:
        return None
    import json

    try:
        if json.loads(meta.read_text(encoding="utf-8")).get("command") != "process":
            return None
    except (OSError, ValueError):
        return None
    return read_results


def read_results(path) -> list:
    """The layers of a process output folder (see :func:`actintrack.napari_plugin._layers.layer_data`).

    The movie is left out, with a warning, when it is no longer where meta.json says.
    """
    from ..corrections import load_results
    from ..errors import ActintrackError
    from ._layers import layer_data

    if isinstance(path, (list, tuple)):
        path = path[0]
    results = load_results(path)
    try:
        return layer_data(results)
    except ActintrackError as exc:
        from napari.utils.notifications import show_warning

        show_warning(f"actintrack: the movie cannot be shown ({exc}); showing the traces only")
        return layer_data(results, with_image=False)
