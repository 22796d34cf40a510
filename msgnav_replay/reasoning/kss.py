"""Key Subgraph Selection (paper section 3.3.1, Algorithm 1): Compress, Focus, Prune.

- **Compress**: the scene graph becomes an adjacency list of ``id: category [room] -> neighbour ids``
  (:func:`compress_graph`), the text of the ``kss_select`` prompt.
- **Focus**: one VLM call picks the top-k related objects ``O_rel`` (done by the decision step).
- **Prune**: Algorithm 1, greedy dynamic allocation (:func:`key_subgraph`): the edges touching ``O_rel``
  are the uncovered relations ``U``; their images are ``I_total``; repeatedly the image covering the most
  uncovered edges, ``argmax_I |H[I] ∩ U|``, is chosen and the edges it covers are assigned to it.

:func:`full_graph` is the counterpart without KSS (``--no-kss``, and the baseline of the token comparison):
the whole graph, every object and every image; :func:`covered_graph` keeps every object but shows each edge
once, through the same greedy cover without a cap.

In the ``text`` variant of the graph (paper Table 4, the traditional graph) the edges are text relations
(``SceneGraph.relations``) and there are no images: neighbours come from the relations, and the key
subgraph carries the relations touching ``O_rel`` as words instead of images.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..graph import SceneGraph

Edge = tuple[int, int]
Relation = tuple[int, str, int]
"""(subject id, relation word, object id), e.g. (3, "on", 7): a text edge of the ``text`` variant."""


@dataclass(frozen=True)
class KeyImage:
    """One chosen image and the key edges assigned to it (``E^k[H[I*] ∩ U] <- I*``)."""

    frame_id: int
    covered_edges: tuple[Edge, ...]
    """Edges first covered by this image, sorted."""


@dataclass(frozen=True)
class KeySubgraph:
    """``S^k = (O^k, E^k)``: key objects and, per chosen image, the edges it covers."""

    related_ids: tuple[int, ...]
    """``O_rel`` as given (ids not in the graph dropped, order kept)."""
    object_ids: tuple[int, ...]
    """``O^k``: ``O_rel`` followed by their neighbours (sorted)."""
    images: tuple[KeyImage, ...]
    """Chosen images in the order the greedy picked them."""
    uncovered_edges: tuple[Edge, ...] = ()
    """Edges touching ``O_rel`` left uncovered because the image cap was reached."""
    candidate_images: int = 0
    """``|I_total|``: images that show at least one edge touching ``O_rel``."""
    max_images: int | None = None
    """The cap in force (None = no cap)."""
    dropped_related_ids: tuple[int, ...] = field(default=())
    """Ids of ``O_rel`` that are not objects of the graph."""
    relations: tuple[Relation, ...] = ()
    """Text relations of the key edges (``text`` variant; empty otherwise), by object pair."""

    @property
    def frame_ids(self) -> tuple[int, ...]:
        return tuple(image.frame_id for image in self.images)

    @property
    def edges(self) -> dict[Edge, int]:
        """``E^k``: key edge -> the image assigned to it."""
        return {edge: image.frame_id for image in self.images for edge in image.covered_edges}


def compress_graph(graph: SceneGraph) -> list[dict]:
    """Compress: ``o_i -> {id, category, room, neighbours}`` with neighbours
    ``{ID_j | (ID_i, ID_j) in dom(E)}`` (or a text relation), sorted by id (the ``kss_select`` template's
    ``objects``)."""
    neighbours = _adjacency([*graph.edges, *graph.relations])
    return [
        {
            "id": object_id,
            "category": graph.objects[object_id].category,
            "room": graph.objects[object_id].room,
            "neighbors": sorted(neighbours.get(object_id, ())),
        }
        for object_id in sorted(graph.objects)
    ]


def key_subgraph(
    graph: SceneGraph, related_ids: Iterable[int], max_images: int | None, *, self_edges: bool = False
) -> KeySubgraph:
    """Prune (Algorithm 1): key objects ``O^k = O_rel ∪ {o : (o, o_r) in dom(E), o_r in O_rel}``,
    uncovered edges ``U = {(o, o_r) in dom(E) : o_r in O_rel}``, images ``I_total = ∪ E[e], e in U``,
    then greedy ``I* = argmax_{I in I_total} |H[I] ∩ U|`` until ``U`` is empty or ``max_images`` are chosen.

    Ties go to the smallest frame id; images that would cover nothing are never chosen. ``self_edges``
    (the public code's (a, a) edge per detection, ``kss.self_edges``): ``U`` also holds ``(o, o)`` for each
    ``o`` in ``O_rel``, shown by every frame that detected ``o``, so each focus object gets one of its
    images; those pairs are no edges of the result (its images and uncovered edges are the graph's pairs).
    """
    related: list[int] = []
    dropped: list[int] = []
    for object_id in related_ids:
        object_id = int(object_id)
        if object_id in related:
            continue
        (related if object_id in graph.objects else dropped).append(object_id)
    related_set = set(related)
    uncovered = {edge for edge in graph.edges if edge[0] in related_set or edge[1] in related_set}
    related_pairs = sorted(pair for pair in graph.relations if related_set.intersection(pair))
    neighbours = {a if b in related_set else b for a, b in uncovered.union(related_pairs)} - related_set
    candidate_frames = sorted({frame_id for edge in uncovered for frame_id in graph.edges[edge]})
    frame_pairs = graph.frame_pairs
    if self_edges:
        frame_pairs, shown_alone = with_self_pairs(graph, related)
        uncovered |= {(o, o) for o in related if graph.objects[o].frame_ids}
        candidate_frames = sorted({*candidate_frames, *shown_alone})
    images, left = greedy_image_cover(frame_pairs, uncovered, candidate_frames, max_images)
    if self_edges:
        images = tuple(
            KeyImage(image.frame_id, tuple(e for e in image.covered_edges if e[0] != e[1]))
            for image in images
        )
        left = {e for e in left if e[0] != e[1]}
    return KeySubgraph(
        related_ids=tuple(related),
        object_ids=tuple(related) + tuple(sorted(neighbours)),
        images=images,
        uncovered_edges=tuple(sorted(left)),
        candidate_images=len(candidate_frames),
        max_images=max_images,
        dropped_related_ids=tuple(dropped),
        relations=tuple(graph.relations[pair] for pair in related_pairs),
    )


def with_self_pairs(graph: SceneGraph, object_ids: Iterable[int]) -> tuple[dict[int, set[Edge]], set[int]]:
    """``H'[f] = H[f] ∪ {(o, o) : o in object_ids, f in frames(o)}`` and the frames of those objects."""
    frame_pairs = {frame_id: set(pairs) for frame_id, pairs in graph.frame_pairs.items()}
    frames: set[int] = set()
    for object_id in object_ids:
        for frame_id in graph.objects[object_id].frame_ids:
            frame_pairs.setdefault(frame_id, set()).add((object_id, object_id))
            frames.add(frame_id)
    return frame_pairs, frames


def full_graph(graph: SceneGraph) -> KeySubgraph:
    """No KSS, no pruning: the whole M3DSG, every object (by id) and every image of ``H`` (by frame id) with
    all the pairs it shows. The ``--no-kss`` prompt (``KSSConfig.no_kss_images = "all"``, the paper's
    ablation) and the baseline of the token comparison."""
    all_ids = tuple(sorted(graph.objects))
    images = tuple(
        KeyImage(frame_id=frame_id, covered_edges=tuple(sorted(graph.frame_pairs[frame_id])))
        for frame_id in sorted(graph.frame_pairs)
        if graph.frame_pairs[frame_id]
    )
    return KeySubgraph(
        related_ids=all_ids,
        object_ids=all_ids,
        images=images,
        candidate_images=len(images),
        relations=all_relations(graph),
    )


def covered_graph(graph: SceneGraph, max_images: int | None = None) -> KeySubgraph:
    """No focus, pruning only: every object (by id) and a greedy cover of every edge (``no_kss_images =
    "cover"``): each relation shown once, in far fewer images than :func:`full_graph`."""
    edges = set(graph.edges)
    candidate_frames = sorted({frame_id for edge in edges for frame_id in graph.edges[edge]})
    images, left = greedy_image_cover(graph.frame_pairs, edges, candidate_frames, max_images)
    all_ids = tuple(sorted(graph.objects))
    return KeySubgraph(
        related_ids=all_ids,
        object_ids=all_ids,
        images=images,
        uncovered_edges=tuple(sorted(left)),
        candidate_images=len(candidate_frames),
        max_images=max_images,
        relations=all_relations(graph),
    )


def all_relations(graph: SceneGraph) -> tuple[Relation, ...]:
    """Every text relation of the graph, by object pair (empty unless the variant is ``text``)."""
    return tuple(graph.relations[pair] for pair in sorted(graph.relations))


def greedy_image_cover(
    frame_pairs: dict[int, set[Edge]],
    uncovered: set[Edge],
    candidate_frames: Iterable[int],
    max_images: int | None,
) -> tuple[tuple[KeyImage, ...], set[Edge]]:
    """Greedy set cover: pick ``I* = argmax_I |H[I] ∩ U|`` (smallest frame id on ties), assign
    ``H[I*] ∩ U`` to it, ``U <- U \\ H[I*]``; stop when ``U`` is empty, no image covers anything, or
    ``max_images`` images are chosen. Returns the chosen images and the edges left uncovered.

    Lazy evaluation: gains only shrink as ``U`` shrinks, so a heap of stale gains is an upper bound and an
    entry whose recomputed gain equals its key is the exact argmax (ties resolved by the heap's frame id).
    """
    remaining = set(uncovered)
    heap = [(-len(frame_pairs.get(frame_id, set()) & remaining), frame_id) for frame_id in candidate_frames]
    heapq.heapify(heap)
    chosen: list[KeyImage] = []
    while remaining and heap and (max_images is None or len(chosen) < max_images):
        stale_gain, frame_id = heapq.heappop(heap)
        covered = frame_pairs.get(frame_id, set()) & remaining
        if not covered:
            continue
        if len(covered) < -stale_gain:
            heapq.heappush(heap, (-len(covered), frame_id))
            continue
        chosen.append(KeyImage(frame_id=frame_id, covered_edges=tuple(sorted(covered))))
        remaining -= covered
    return tuple(chosen), remaining


def _adjacency(edges: Iterable[Edge]) -> dict[int, set[int]]:
    """Undirected adjacency of ``dom(E)``."""
    neighbours: dict[int, set[int]] = {}
    for a, b in edges:
        neighbours.setdefault(a, set()).add(b)
        neighbours.setdefault(b, set()).add(a)
    return neighbours
