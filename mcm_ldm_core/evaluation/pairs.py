"""Evaluation pairs (DESIGN.md §6): content = a validation clip of content C in the neutral style; style = a
validation clip of a style S other than neutral, of any content; target labels (C, S), with a real (C, S) clip as
the reference. Drawn with a fixed seed: the content clips cycle through every neutral validation clip (reshuffled
each round), the styles cycle through every style (reshuffled each round), each style clip is drawn uniformly
among that style's validation clips."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..windows import NEUTRAL_STYLE
from .clips import EvalClip


@dataclass(frozen=True)
class Pair:
    index: int
    content: EvalClip  # (C, neutral), validation
    style: EvalClip  # (any content, S != neutral), validation
    reference: EvalClip  # a real (C, S) clip: validation when there is one, else training

    @property
    def target(self) -> tuple[str, str]:
        """The labels a transfer of this pair should carry: (content C, style S)."""
        return self.content.content, self.style.style


def _cycle(items: Sequence, count: int, rng: np.random.Generator) -> list:
    """``count`` items: every item once per round, each round in a new random order."""
    out: list = []
    while len(out) < count:
        out += [items[i] for i in rng.permutation(len(items))]
    return out[:count]


def make_pairs(clips: Sequence[EvalClip], count: int, contents: Sequence[str], styles: Sequence[str],
               seed: int = 0, split: str = "val") -> list[Pair]:  # fmt: skip
    """``count`` pairs of ``split`` clips whose labels are in the classifiers' ``contents`` and ``styles``; the
    reference of a pair is a clip of its target from the same split when there is one, else from another."""
    if count < 1:
        raise ValueError(f"the number of pairs must be at least 1, got {count}")
    usable = [c for c in clips if c.content in contents and c.style in styles]
    val = [c for c in usable if c.split == split]
    neutral = [c for c in val if c.style == NEUTRAL_STYLE]
    by_style: dict[str, list[EvalClip]] = {}
    for clip in val:
        if clip.style != NEUTRAL_STYLE:
            by_style.setdefault(clip.style, []).append(clip)
    if not neutral or not by_style:
        raise ValueError(f"the {split} clips need both neutral-style clips and clips of other styles to pair")
    same_split: dict[tuple[str, str], list[EvalClip]] = {}
    any_split: dict[tuple[str, str], list[EvalClip]] = {}
    for clip in usable:
        any_split.setdefault((clip.content, clip.style), []).append(clip)
        if clip.split == split:
            same_split.setdefault((clip.content, clip.style), []).append(clip)
    rng = np.random.default_rng(seed)
    pairs = []
    contents_drawn, styles_drawn = _cycle(neutral, count, rng), _cycle(sorted(by_style), count, rng)
    for index, (content, style_name) in enumerate(zip(contents_drawn, styles_drawn)):
        style_clips = by_style[style_name]
        style = style_clips[int(rng.integers(len(style_clips)))]
        cell = (content.content, style_name)
        references = same_split.get(cell) or any_split.get(cell)
        if not references:
            raise ValueError(f"no real clip of ({content.content}, {style_name}) to compare with")
        pairs.append(Pair(index, content, style, references[int(rng.integers(len(references)))]))
    return pairs


def reference_clips(clips: Sequence[EvalClip], pairs: Sequence[Pair], per_cell: int, seed: int = 0,
                    split: str = "train") -> list[EvalClip]:  # fmt: skip
    """The real distribution FMD compares with: up to ``per_cell`` clips of ``split`` (the split the pairs do not
    come from) of every (C, S) target of the pairs (drawn with ``seed``): the kinds of motion the pairs ask for."""
    rng = np.random.default_rng(seed)
    targets = sorted({p.target for p in pairs})
    out = []
    for content, style in targets:
        cell = [c for c in clips if c.split == split and (c.content, c.style) == (content, style)]
        out += [cell[i] for i in sorted(rng.permutation(len(cell))[:per_cell])]
    return out
