"""Centrelines of filaments from a segmented frame, to sub-pixel accuracy.

For each object of :class:`actintrack.segment.Segmentation` (pixels, points
``(row, col)``, pixel centres at integer indices): the skeleton becomes a
graph of tips, junctions and pixel chains (:mod:`.graph`), junction branches
are paired by straightness into strands and one trail is chosen and judged
(:mod:`.paths`; with a :class:`Prior`, by the prior's length and shape), the
trail is refined on the raw frame by Gaussian profile fits, penalised
smoothing and end fits (:mod:`.refine`, numba kernels in :mod:`.kernels`),
and the frame's objects are traced and checked against their light and shape
(:mod:`.detect`: unexplained ridge points, ends pointing into the body, bends
tighter than a filament makes). Parameters and records live in
:mod:`.params`. A frame the stage cannot explain gets a status
(:data:`STATUSES`), never an invented shape. The full description of the
rules is in docs/topology.md.
"""

from __future__ import annotations

from .detect import detect_filaments, end_touches_body, trace_object, trim_end_hooks, unexplained_ridge
from .graph import SkeletonGraph, prune_graph, skeleton_graph
# private names re-exported for the equivalence tests (tests/test_speed_equivalence.py)
from .kernels import _banded_criterion_kernel, _lambda_search_kernel  # noqa: F401
from .params import STATUSES, CenterlineParams, Detection, Prior
from .paths import PathChoice, resolve_path  # noqa: F401
from .refine import (  # noqa: F401
    _difference_penalty_banded, _gather_strips, _gaussian_fits, _mean_shift, _median_of, _noise_model,
    _running_median, _tangents_normals, _uniform, fit_end, refine_centerline, smooth_points)

__all__ = [
    "CenterlineParams",
    "Prior",
    "Detection",
    "SkeletonGraph",
    "skeleton_graph",
    "prune_graph",
    "resolve_path",
    "smooth_points",
    "refine_centerline",
    "fit_end",
    "trim_end_hooks",
    "end_touches_body",
    "unexplained_ridge",
    "trace_object",
    "detect_filaments",
    "STATUSES",
]
