"""Bone-name normalisation shared by the JointMap type, preset matching and name matching.

Namespaces (everything up to the last ``:`` or ``|``: ``Armature:Hips``, ``mixamorig1:Hips``) are dropped, and a
name is split into lower-case word tokens (:func:`tokenize`): at ``_ . - : |`` and spaces, at camelCase and digit
boundaries, and run-together words such as ``leftupleg`` are split into known words (:data:`VOCAB`).
"""

from __future__ import annotations

import functools
import re

__all__ = ["VOCAB", "namespace_of", "strip_namespace", "tokenize"]

_NAMESPACE_RE = re.compile(r"^.*[:|]")
DUP_SUFFIX_RE = re.compile(r"\.\d{3,}$")
"""Blender's duplicate suffix (``Hips.001``): a dot and three or more digits at the end."""
NON_ALNUM_RE = re.compile(r"[^0-9a-z]+")
"""Runs of anything but lower-case letters and digits (separators, once a name is case-folded)."""
_SPLIT_RE = re.compile(r"[^A-Za-z0-9]+")
_CAMEL_RE = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")

VOCAB = frozenset(
    "left right up upper lower low lo fore arm leg thigh shin calf knee foot ankle toe toes base ball hand wrist "
    "elbow shoulder clavicle collar bone spine chest neck head hip hips pelvis end top twist roll back torso".split()
)
"""Words for splitting run-together lower-case tokens (``leftupleg`` -> left up leg)."""

SEGMENT_MIN_LENGTH = 4
"""Tokens shorter than this are never split into words (``lleg`` may be, ``leg``/``arm`` are words themselves)."""

MAX_WORD_LENGTH = 9
"""The longest word the splitter looks for (the longest in :data:`VOCAB` is 8 letters: ``shoulder``)."""


def strip_namespace(name: str) -> str:
    """``'Armature:Hips'`` -> ``'Hips'``, ``'a|b|Hips'`` -> ``'Hips'`` (up to the last ``:`` or ``|``)."""
    stripped = _NAMESPACE_RE.sub("", name)
    return stripped or name


def namespace_of(name: str) -> str:
    """The namespace that :func:`strip_namespace` drops (``'mixamorig1:'``), ``''`` when none."""
    return name[: len(name) - len(strip_namespace(name))]


@functools.lru_cache(maxsize=4096)
def _segment(token: str) -> tuple[str, ...]:
    """Split a lower-case token into vocabulary words (and a leading / trailing side letter: ``thighl``,
    ``lthigh``) when it is made of them exactly, else keep it whole."""
    if token in VOCAB or len(token) < SEGMENT_MIN_LENGTH or not token.isalpha():
        return (token,)
    words = _split_words(token)
    if words is not None:
        return words
    if token[-1] in "lr":
        words = _split_words(token[:-1])
        if words is not None:
            return (*words, token[-1])
    if token[0] in "lr":
        words = _split_words(token[1:])
        if words is not None:
            return (token[0], *words)
    return (token,)


def _split_words(token: str) -> tuple[str, ...] | None:
    """The split of ``token`` into the fewest :data:`VOCAB` words, or None when it is not made of them exactly."""
    if token in VOCAB:
        return (token,)
    n = len(token)
    best: list[tuple[str, ...] | None] = [None] * (n + 1)
    best[0] = ()
    for end in range(1, n + 1):
        for start in range(max(0, end - MAX_WORD_LENGTH), end):
            prev = best[start]
            word = token[start:end]
            if prev is not None and word in VOCAB:
                cand = prev + (word,)
                if best[end] is None or len(cand) < len(best[end]):  # type: ignore[arg-type]
                    best[end] = cand
    return best[n] or None


def tokenize(name: str) -> tuple[str, ...]:
    """Lower-case word tokens of a bone name, namespace dropped.

    ``'mixamorig:LeftUpLeg'`` -> ``('left', 'up', 'leg')``, ``'DEF-thigh.L.001'`` -> ``('def', 'thigh', 'l', '001')``,
    ``'Bip01 L Thigh'`` -> ``('bip', '01', 'l', 'thigh')``.
    """
    out: list[str] = []
    for chunk in _SPLIT_RE.split(strip_namespace(name)):
        for piece in _CAMEL_RE.findall(chunk):
            out.extend(_segment(piece.lower()))
    return tuple(out)
