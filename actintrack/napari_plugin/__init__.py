"""napari plugin of actintrack (npe2 manifest ``napari.yaml``).

- Reader: open a ``process`` output folder (or its ``<stem>_meta.json``) as the
  movie (lazy dask array, calibrated in um), the centrelines (paths coloured by
  status, hand-corrected ones magenta), their ends, the centre-of-mass tracks and
  a status marker per frame and filament.
- Widgets: *Trace filaments* runs ``process`` on an image layer;
  *Review and correct* shows the current frame's statuses and observables, sets a
  frame's status, deletes traces, saves ``<stem>_corrections.csv`` and applies it.

Install with ``pip install 'actintrack[napari]'``; the package name is
``actintrack.napari_plugin`` so that it never shadows ``napari`` itself.
"""

from ._layers import CORRECTED_COLOUR, STATUS_COLOURS, corrections_from_layer, frame_summary, layer_data
from ._reader import napari_get_reader, read_results

__all__ = ["napari_get_reader", "read_results", "layer_data", "corrections_from_layer", "frame_summary",
           "STATUS_COLOURS", "CORRECTED_COLOUR"]
