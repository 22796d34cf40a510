"""The multi-modal 3D scene graph S = (O, E) with the image index H (paper 3.2, eq. 3-4).

E maps an unordered object pair (a, b), a < b, to the set of frames in which
both were detected with centres within theta; H maps a frame to the pairs it
shows. Frames are kept by id (a reference into the dataset), never copied.
Merging or removing objects rewrites E and H so that no key or value names a
removed id, and H never keeps an empty entry.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ._objects import GraphObject

Pair = tuple[int, int]


def ordered_pair(a: int, b: int) -> Pair:
    """The key of the unordered pair {a, b}: (min, max)."""
    return (a, b) if a < b else (b, a)


@dataclass
class SceneGraph:
    objects: dict[int, GraphObject] = field(default_factory=dict)
    """O: object id -> object."""
    edges: dict[Pair, set[int]] = field(default_factory=dict)
    """E: (a, b) with a < b -> ids of the frames showing both (eq. 4)."""
    frame_pairs: dict[int, set[Pair]] = field(default_factory=dict)
    """H: frame id -> the pairs it shows (eq. 4)."""
    vocabulary: list[str] = field(default_factory=list)
    """The detection vocabulary, grown by AVU."""
    relations: dict[Pair, tuple[int, str, int]] = field(default_factory=dict)
    """Text variant only: (a, b) -> (subject id, relation, object id), e.g. (3, "on", 7)."""
    frame_ids: list[int] = field(default_factory=list)
    """Frames integrated, in replay order."""
    next_object_id: int = 0
    _adjacency: dict[int, set[int]] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._adjacency = {}
        for a, b in list(self.edges) + list(self.relations):
            self._adjacency.setdefault(a, set()).add(b)
            self._adjacency.setdefault(b, set()).add(a)

    def neighbors(self, object_id: int) -> set[int]:
        """Objects sharing an edge (an image edge, or a text relation in the text variant) with
        ``object_id``."""
        return set(self._adjacency.get(object_id, ()))

    def objects_seen_in(self, frame_ids: set[int]) -> list[int]:
        """Objects detected in any of ``frame_ids``, ordered by ``(-|frames(o) ∩ frame_ids|, id)``."""
        counts = {i: len(frame_ids.intersection(o.frame_ids)) for i, o in self.objects.items()}
        return sorted((i for i, n in counts.items() if n), key=lambda i: (-counts[i], i))

    def new_object_id(self) -> int:
        object_id = self.next_object_id
        self.next_object_id += 1
        return object_id

    def add_image_edge(self, a: int, b: int, frame_id: int) -> None:
        """E[(a, b)] <- E[(a, b)] + {frame}; H[frame] <- H[frame] + {(a, b)} (eq. 4)."""
        pair = ordered_pair(a, b)
        self.edges.setdefault(pair, set()).add(frame_id)
        self.frame_pairs.setdefault(frame_id, set()).add(pair)
        self._link(pair)

    def set_relation(self, a: int, b: int, relation: tuple[int, str, int]) -> None:
        pair = ordered_pair(a, b)
        self.relations[pair] = relation
        self._link(pair)

    def _link(self, pair: Pair) -> None:
        self._adjacency.setdefault(pair[0], set()).add(pair[1])
        self._adjacency.setdefault(pair[1], set()).add(pair[0])

    def _unlink(self, pair: Pair) -> None:
        if pair in self.edges or pair in self.relations:
            return
        for one, other in (pair, pair[::-1]):
            linked = self._adjacency.get(one)
            if linked is not None:
                linked.discard(other)
                if not linked:
                    del self._adjacency[one]

    def _drop_pair(self, pair: Pair) -> tuple[set[int], tuple[int, str, int] | None]:
        """Remove a pair from E, H and the relations; returns its frames and relation."""
        frames = self.edges.pop(pair, set())
        for frame_id in frames:
            shown = self.frame_pairs.get(frame_id)
            if shown is not None:
                shown.discard(pair)
                if not shown:
                    del self.frame_pairs[frame_id]
        relation = self.relations.pop(pair, None)
        self._unlink(pair)
        return frames, relation

    def remap_edges(self, keep: int, drop: int) -> list[Pair]:
        """Move every edge of ``drop`` onto ``keep``: E[(keep, x)] gains E[(drop, x)]'s frames, H is
        rewritten,
        the pair (keep, drop) disappears. Returns the pairs of ``keep`` that changed (for relation
        updates)."""
        changed = []
        for other in sorted(self._adjacency.get(drop, set())):
            frames, _ = self._drop_pair(ordered_pair(drop, other))
            if other == keep:
                continue
            for frame_id in frames:
                self.add_image_edge(keep, other, frame_id)
            changed.append(ordered_pair(keep, other))
        return changed

    def remove_object(self, object_id: int) -> None:
        """Delete an object with all its edges, H entries and relations."""
        for other in sorted(self._adjacency.get(object_id, set())):
            self._drop_pair(ordered_pair(object_id, other))
        del self.objects[object_id]

    def check_consistency(self) -> list[str]:
        """Violations of the graph's invariants (empty when sound): E and H mirror each other, every id
        exists."""
        problems = []
        for pair, frames in self.edges.items():
            if pair[0] >= pair[1] or pair[0] not in self.objects or pair[1] not in self.objects:
                problems.append(f"edge {pair} is unordered or names a missing object")
            if not frames:
                problems.append(f"edge {pair} has no frames")
            problems += [
                f"frame {f} of edge {pair} lacks it in H"
                for f in frames
                if pair not in self.frame_pairs.get(f, ())
            ]
        for frame_id, pairs in self.frame_pairs.items():
            if not pairs:
                problems.append(f"H[{frame_id}] is empty")
            problems += [
                f"H[{frame_id}] has {p} but E does not"
                for p in pairs
                if frame_id not in self.edges.get(p, ())
            ]
        for pair in self.relations:
            if pair[0] not in self.objects or pair[1] not in self.objects:
                problems.append(f"relation {pair} names a missing object")
        return problems
