"""The initial detection vocabulary: ScanNet-200's class names (package data), later grown by AVU (paper
3.3.2)."""

from __future__ import annotations

from importlib import resources

VOCABULARY_FILE = "scannet200_classes.txt"


def initial_vocabulary() -> list[str]:
    """ScanNet-200's 200 class names, in file order, one per line of
    ``msgnav_replay/data/scannet200_classes.txt``."""
    text = resources.files("msgnav_replay").joinpath("data", VOCABULARY_FILE).read_text(encoding="utf-8")
    return [line.strip() for line in text.splitlines() if line.strip()]


def extend_vocabulary(vocabulary: list[str], categories: list[str] | tuple[str, ...]) -> list[str]:
    """The categories of ``categories`` not yet in ``vocabulary``, appended in place (order kept); returns
    the added ones."""
    added = []
    for category in categories:
        name = category.strip()
        if name and name not in vocabulary:
            vocabulary.append(name)
            added.append(name)
    return added
