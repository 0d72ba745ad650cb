"""Skeleton graph of one object (tips, junctions, pixel chains) and its clean-up (spurs, close junctions, small loops)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..shape import arclength, contour_length


_OFFSETS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass
class _Edge:
    a: int
    b: int
    points: np.ndarray  # (M, 2) rc from node a to node b

    @property
    def length(self) -> float:
        return contour_length(self.points) if len(self.points) > 1 else 0.0


@dataclass
class SkeletonGraph:
    """Multigraph of a skeleton (pixels, ``(row, col)``).

    Attributes
    ----------
    nodes : list of (2,) arrays
        Node positions; ``kinds[i]`` is ``"tip"`` or ``"junction"``.
    kinds : list of str
    edges : list
        Edges with ``a``, ``b`` (node indices) and ``points`` (ordered from
        ``a`` to ``b``, both nodes' positions included). A loop has ``a == b``.
    """

    nodes: list
    kinds: list
    edges: list
    radius: dict = field(default_factory=dict)
    pruned: list = field(default_factory=list)  # (junction position, length) of removed spurs

    def degree(self, node: int) -> int:
        return sum((e.a == node) + (e.b == node) for e in self.edges)

    def degrees(self) -> np.ndarray:
        deg = np.zeros(len(self.nodes), dtype=int)
        for e in self.edges:
            deg[e.a] += 1
            deg[e.b] += 1
        return deg

    @property
    def total_length(self) -> float:
        return float(sum(e.length for e in self.edges))


def _pixel_neighbours(skel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton pixels (raster order) and their neighbour indices, -1 for none.

    ``skel`` must have an empty one-pixel frame. Diagonal links bridged by a
    shared 4-neighbour are dropped.
    """
    rc = np.argwhere(skel)
    index = np.full(skel.shape, -1, dtype=np.int64)
    index[rc[:, 0], rc[:, 1]] = np.arange(len(rc))
    nbrs = np.full((len(rc), 8), -1, dtype=np.int64)
    r, c = rc[:, 0], rc[:, 1]
    for k, (dr, dc) in enumerate(_OFFSETS):
        j = index[r + dr, c + dc]
        if dr and dc:
            bridged = skel[r + dr, c] | skel[r, c + dc]
            j = np.where(bridged, -1, j)
        nbrs[:, k] = j
    return rc, nbrs


def skeleton_graph(skeleton: np.ndarray, offset_rc=(0, 0)) -> SkeletonGraph:
    """Build the graph of a (cropped) skeleton.

    Parameters
    ----------
    skeleton : 2D bool array
        One object's skeleton (any frame; it is padded internally).
    offset_rc : (int, int)
        Added to every coordinate (the crop's origin in the frame).
    """
    skeleton = np.asarray(skeleton, dtype=bool)
    skel = np.zeros((skeleton.shape[0] + 2, skeleton.shape[1] + 2), dtype=bool)  # an empty frame around it
    skel[1:-1, 1:-1] = skeleton
    rc, nbrs = _pixel_neighbours(skel)
    coords = rc.astype(float) - 1.0 + np.asarray(offset_rc, dtype=float)
    n_pix = len(rc)
    if n_pix == 0:
        return SkeletonGraph([], [], [])
    deg = (nbrs >= 0).sum(axis=1)
    is_junction = deg >= 3
    nb = nbrs.tolist()

    nodes: list = []
    kinds: list = []
    # junction clusters
    cluster = np.full(n_pix, -1, dtype=np.int64)
    for start in np.flatnonzero(is_junction):
        if cluster[start] >= 0:
            continue
        node = len(nodes)
        stack, members = [start], []
        cluster[start] = node
        while stack:
            p = stack.pop()
            members.append(p)
            for q in nb[p]:
                if q >= 0 and is_junction[q] and cluster[q] < 0:
                    cluster[q] = node
                    stack.append(q)
        nodes.append(coords[members].mean(axis=0))
        kinds.append("junction")

    visited = is_junction.copy()
    edges: list = []

    def chain_from(start: int) -> list:
        chain = [start]
        visited[start] = True
        prev, cur = -1, start
        while True:
            nxt = -1
            for q in nb[cur]:
                if q >= 0 and q != prev and not visited[q] and not is_junction[q]:
                    nxt = q
                    break
            if nxt < 0:
                return chain
            visited[nxt] = True
            chain.append(nxt)
            prev, cur = cur, nxt

    def attach(end: int, exclude: int = -1) -> int:
        """Node index a chain end attaches to (a junction, else a new tip)."""
        for q in nb[end]:
            if q >= 0 and is_junction[q] and cluster[q] != exclude:
                return int(cluster[q])
        return -1

    # chains start at pixels with at most one non-junction neighbour
    valid = nbrs >= 0
    non_j_nbrs = (valid & ~is_junction[np.where(valid, nbrs, 0)]).sum(axis=1)
    starts = np.flatnonzero(~is_junction & (non_j_nbrs <= 1)).tolist()
    for start in starts:
        if visited[start]:
            continue
        chain = chain_from(start)
        first, last = chain[0], chain[-1]
        a = attach(first)
        if len(chain) == 1:
            b = attach(first, exclude=a) if a >= 0 else -1
        else:
            b = attach(last)
        pts = coords[chain]
        if a < 0:
            a = len(nodes)
            nodes.append(coords[first].copy())
            kinds.append("tip")
        else:
            pts = np.vstack([nodes[a], pts])
        if b < 0:
            if len(chain) == 1 and kinds[a] == "tip":
                b = a  # an isolated pixel: a zero-length edge on one tip
            elif len(chain) == 1:
                b = len(nodes)
                nodes.append(coords[first].copy())
                kinds.append("tip")
            else:
                b = len(nodes)
                nodes.append(coords[last].copy())
                kinds.append("tip")
        else:
            pts = np.vstack([pts, nodes[b]])
        edges.append(_Edge(a, b, pts))
    # what is left are closed chains without any node: rings
    for p in np.flatnonzero(~visited):
        if visited[p]:
            continue
        chain = chain_from(int(p))
        node = len(nodes)
        nodes.append(coords[chain[0]].copy())
        kinds.append("ring")
        pts = np.vstack([coords[chain], coords[chain[0]]])
        edges.append(_Edge(node, node, pts))
    return SkeletonGraph(nodes, kinds, edges)


# ==========================================================================
# 2. clean-up
# ==========================================================================


def _merge_degree_two(graph: SkeletonGraph) -> bool:
    """Join the two edges of every junction left with degree 2; True if any."""
    changed = False
    while True:
        deg = graph.degrees()
        candidates = [i for i, k in enumerate(graph.kinds) if k == "junction" and deg[i] == 2]
        done = True
        for node in candidates:
            incident = [k for k, e in enumerate(graph.edges) if e.a == node or e.b == node]
            if len(incident) == 1:  # a loop through the node: it becomes a ring
                e = graph.edges[incident[0]]
                graph.kinds[node] = "ring"
                continue
            e1, e2 = (graph.edges[k] for k in incident)
            p1 = e1.points if e1.b == node else e1.points[::-1]
            p2 = e2.points if e2.a == node else e2.points[::-1]
            a = e1.a if e1.b == node else e1.b
            b = e2.b if e2.a == node else e2.a
            merged = _Edge(a, b, np.vstack([p1, p2[1:]]))
            graph.edges = [e for k, e in enumerate(graph.edges) if k not in incident] + [merged]
            graph.kinds[node] = "removed"
            changed = True
            done = False
            break
        if done:
            return changed


def _contract_edge(graph: SkeletonGraph, k: int) -> None:
    """Merge the two junctions of edge ``k`` into one node at its midpoint.

    The other edges keep their old end points and gain the new node in
    front, and the node remembers how far its old junctions lie from it
    (directions are measured beyond that).
    """
    e = graph.edges.pop(k)
    keep, gone = e.a, e.b
    s = arclength(e.points)
    half = 0.5 * s[-1]
    centre = np.array([np.interp(half, s, e.points[:, 0]), np.interp(half, s, e.points[:, 1])])
    radius = max(graph.radius.get(keep, 0.0), graph.radius.get(gone, 0.0)) + half
    graph.nodes[keep] = centre
    graph.radius[keep] = radius
    graph.kinds[gone] = "removed"
    for other in graph.edges:
        if other.a in (keep, gone):
            other.a = keep
            other.points = np.vstack([centre, other.points])
        if other.b in (keep, gone):
            other.b = keep
            other.points = np.vstack([other.points, centre])


def prune_graph(graph: SkeletonGraph, spur_length_px: float = 8.0, junction_merge_px: float = 10.0,
                min_loop_px: float = 12.0) -> SkeletonGraph:
    """Clean a skeleton graph in place (and return it).

    Contract short junction-junction edges, drop short loops, prune spurs
    (shortest first, never the last edge), merge degree-2 junctions.
    """
    for _ in range(1000):
        changed = False
        # short edges between two distinct junctions
        for k, e in enumerate(graph.edges):
            if (e.a != e.b and graph.kinds[e.a] == "junction" and graph.kinds[e.b] == "junction"
                    and e.length < junction_merge_px):
                _contract_edge(graph, k)
                changed = True
                break
        if changed:
            _merge_degree_two(graph)
            continue
        # short loops (holes in the mask)
        for k, e in enumerate(graph.edges):
            if e.a == e.b and graph.kinds[e.a] == "junction" and e.length < min_loop_px:
                graph.edges.pop(k)
                changed = True
                break
        if changed:
            _merge_degree_two(graph)
            continue
        # spurs
        if len(graph.edges) > 1:
            deg = graph.degrees()
            spurs = []
            for k, e in enumerate(graph.edges):
                if e.a == e.b:
                    continue
                tip_a = graph.kinds[e.a] == "tip" and deg[e.a] == 1
                tip_b = graph.kinds[e.b] == "tip" and deg[e.b] == 1
                if tip_a != tip_b and e.length < spur_length_px:
                    junction = e.b if tip_a else e.a
                    if deg[junction] >= 3:
                        spurs.append((e.length, k, e.a if tip_a else e.b))
            if spurs:
                length, k, tip = min(spurs)
                e = graph.edges[k]
                graph.pruned.append((np.asarray(graph.nodes[e.b if e.a == tip else e.a], dtype=float), length))
                graph.edges.pop(k)
                graph.kinds[tip] = "removed"
                _merge_degree_two(graph)
                continue
        break
    return graph
