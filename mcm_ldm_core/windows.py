"""Training windows: fixed-length crops of normalised feature rows, label vocabularies, balanced sampling, pairing
(the training stages' batches; the evaluation's clips, pairs and classifier windows read the same labels and crops).

Every network sees windows of ``window`` feature rows (config). A clip with at least ``window`` rows gives random
crops; a shorter clip is padded by repeating its last row (many part-1 clips are short, and they are kept).

Labels: the two parts of the data set name some styles differently; :data:`STYLE_ALIASES` merges the obvious
ones, every other style and every content keeps its name (``walk`` and ``run`` are shared by both parts).

Unlabelled motion clips (other rigs' motion, ``ClipRecord.labelled`` False) may be among the clips: their style
and content ids are -1, each is a group of its own (one motion each), and they are never drawn for pairing or for
style batches, only by `ClipWindows.balanced_clips` (the VAE's batches, the denoiser's self-reconstruction rows).

Sampling is balanced over (part, content, style) groups: a group is drawn with probability proportional to
``size ** GROUP_WEIGHT_POWER``, then a clip uniformly inside it. With the power 0.5 the one-take groups of part 1
(about 150 groups of 1 clip) are drawn about a quarter of the time instead of 6 % (proportional to clips) or
two thirds (uniform over groups), so small groups are seen without repeating their few clips endlessly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .data import ClipRecord, Dataset

STYLE_ALIASES = {  # part-1 name -> the part-2 name of the same style
    "old": "elderly",
    "tired": "exhausted",
    "masculinity": "masculine",
}
NEUTRAL_STYLE = "normal"  # the style of pairing's content clips
GROUP_WEIGHT_POWER = 0.5  # group probability ~ size ** power (0: uniform over groups, 1: uniform over clips)

GroupKey = tuple[int, str, str]  # (part, content, merged style)


def style_label(style: str) -> str:
    """The merged style name of a clip's style label."""
    return STYLE_ALIASES.get(style, style)


def group_key(clip: ClipRecord) -> GroupKey:
    """(part, content, merged style); an unlabelled clip's own group: (0, family/name, "")."""
    if not clip.labelled:
        return (0, f"{clip.family}/{clip.name}", "")
    return (clip.part, clip.content, style_label(clip.style))


@dataclass(frozen=True)
class Labels:
    """Sorted style and content vocabularies (merged names); ids index these lists."""

    styles: tuple[str, ...]
    contents: tuple[str, ...]

    @classmethod
    def of(cls, clips: Sequence[ClipRecord]) -> Labels:
        """The vocabularies of the labelled clips among ``clips``."""
        labelled = [c for c in clips if c.labelled]
        styles = sorted({style_label(c.style) for c in labelled})
        return cls(tuple(styles), tuple(sorted({c.content for c in labelled})))

    def style_id(self, clip: ClipRecord) -> int:
        return self.styles.index(style_label(clip.style)) if clip.labelled else -1

    def content_id(self, clip: ClipRecord) -> int:
        return self.contents.index(clip.content) if clip.labelled else -1


def crop(rows: np.ndarray, start: int, window: int) -> np.ndarray:
    """``window`` rows from ``start``; past the end the last row repeats. (R, D) -> (window, D)."""
    out = rows[start : start + window]
    if len(out) < window:
        out = np.concatenate([out, np.repeat(rows[-1:], window - len(out), axis=0)])
    return out


def tile_starts(num_rows: int, window: int) -> list[int]:
    """Starts of windows covering a clip of ``num_rows`` rows: non-overlapping from 0, the last one flush with the
    end (a clip shorter than a window gives one padded window)."""
    if num_rows <= window:
        return [0]
    starts = list(range(0, num_rows - window + 1, window))
    if starts[-1] != num_rows - window:
        starts.append(num_rows - window)
    return starts


class ClipWindows:
    """The normalised features of a list of clips, with their labels, groups and window sampling.

    All sampling draws from the ``np.random.Generator`` passed in, so a saved generator state replays it.
    """

    def __init__(self, clips: Sequence[ClipRecord], features: Sequence[np.ndarray], window: int, labels: Labels):
        if not clips:
            raise ValueError("ClipWindows needs at least one clip")
        self.clips = list(clips)
        self.features = [np.ascontiguousarray(f, dtype=np.float32) for f in features]
        self.window = window
        self.labels = labels
        self.style_ids = np.array([labels.style_id(c) for c in self.clips], dtype=np.int64)  # -1: unlabelled
        self.content_ids = np.array([labels.content_id(c) for c in self.clips], dtype=np.int64)

        groups: dict[GroupKey, list[int]] = {}
        for i, clip in enumerate(self.clips):
            groups.setdefault(group_key(clip), []).append(i)
        self.groups = {key: np.array(members) for key, members in sorted(groups.items())}
        self._group_keys = list(self.groups)
        self._group_p = _group_probabilities([len(self.groups[k]) for k in self._group_keys])
        self._labelled_keys = [k for k in self._group_keys if k[2]]
        self._labelled_p = _group_probabilities([len(self.groups[k]) for k in self._labelled_keys])

        # Pairing targets: groups (p, C, S) whose content C also exists in the neutral style in part p.
        self._pair_keys = [k for k in self._group_keys if (k[0], k[1], NEUTRAL_STYLE) in self.groups]
        self._pair_p = _group_probabilities([len(self.groups[k]) for k in self._pair_keys])

        # Style batches: for each style, its (part, content) cells.
        self.cells_of_style: dict[int, list[GroupKey]] = {}
        for key in self._group_keys:
            if key[2]:  # labelled
                self.cells_of_style.setdefault(labels.styles.index(key[2]), []).append(key)
        self.clips_of_style = {s: np.flatnonzero(self.style_ids == s) for s in self.cells_of_style}

    @classmethod
    def from_dataset(cls, dataset: Dataset, clips: Sequence[ClipRecord], window: int, labels: Labels) -> ClipWindows:
        """Normalise the clips' features with the data set's normaliser."""
        feats = [dataset.normalizer.normalize(dataset.clip_features(c)).astype(np.float32) for c in clips]
        return cls(clips, feats, window, labels)

    def __len__(self) -> int:
        return len(self.clips)

    # -- windows -------------------------------------------------------------------------------------------------

    def random_window(self, clip_index: int, rng: np.random.Generator) -> np.ndarray:
        """A random crop of one clip: (window, 263)."""
        rows = self.features[clip_index]
        start = int(rng.integers(0, max(len(rows) - self.window, 0) + 1))
        return crop(rows, start, self.window)

    def random_windows(self, clip_indices: Sequence[int] | np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One random crop per clip index: (B, window, 263)."""
        return np.stack([self.random_window(int(i), rng) for i in clip_indices])

    def tiles(self, clip_index: int) -> np.ndarray:
        """The windows covering a clip (:func:`tile_starts`): (K, window, 263)."""
        rows = self.features[clip_index]
        return np.stack([crop(rows, s, self.window) for s in tile_starts(len(rows), self.window)])

    # -- clip choices --------------------------------------------------------------------------------------------

    def _clip_of(self, key: GroupKey, rng: np.random.Generator, avoid: int | None = None) -> int:
        """A random clip of a group, other than ``avoid`` when the group has another one."""
        members = self.groups[key]
        if avoid is not None and len(members) > 1:
            members = members[members != avoid]
        return int(rng.choice(members))

    def balanced_clips(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` clip indices, groups drawn by :data:`GROUP_WEIGHT_POWER`, then a clip uniformly in the group."""
        picks = rng.choice(len(self._group_keys), size=n, p=self._group_p)
        return np.array([self._clip_of(self._group_keys[g], rng) for g in picks], dtype=np.int64)

    @property
    def can_pair(self) -> bool:
        return bool(self._pair_keys)

    def paired_clips(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``n`` (content, style, target) clip index triples paired through the labels.

        Target: a clip of a group (p, C, S) (balanced, among groups whose content C exists in part p in the
        neutral style); content: a clip of (p, C, normal), another take than the target when there is one;
        style: a clip of style S of any content and part, other than the target when there is one.
        """
        if not self.can_pair:
            raise ValueError("no (content, style) group has a neutral-style clip of the same content to pair with")
        picks = rng.choice(len(self._pair_keys), size=n, p=self._pair_p)
        content, style, target = (np.empty(n, dtype=np.int64) for _ in range(3))
        for row, g in enumerate(picks):
            part, name, style_name = self._pair_keys[g]
            target[row] = self._clip_of((part, name, style_name), rng)
            content[row] = self._clip_of((part, name, NEUTRAL_STYLE), rng, avoid=int(target[row]))
            same_style = self.clips_of_style[self.labels.styles.index(style_name)]
            if len(same_style) > 1:
                same_style = same_style[same_style != target[row]]
            style[row] = int(rng.choice(same_style))
        return content, style, target

    def style_batch_clips(self, rng: np.random.Generator, batch_size: int, clips_per_style: int) -> np.ndarray:
        """Clip indices for a contrastive style batch: several styles, each with clips of different contents.

        ``batch_size // clips_per_style`` distinct styles (at least 2, at most all), drawn uniformly over styles;
        each gets an equal share of the batch, its clips from distinct (part, content) cells as far as the style
        has them (then cells repeat), so that same-style pairs differ in content and same-content pairs differ in
        style. Any remainder of the batch is filled with balanced labelled clips.
        """
        styles = sorted(self.cells_of_style)
        num_styles = min(len(styles), max(2, batch_size // clips_per_style))
        per_style = batch_size // num_styles
        chosen = rng.choice(styles, size=num_styles, replace=False)
        picks: list[int] = []
        for s in chosen:
            cells = self.cells_of_style[int(s)]
            order = np.concatenate([rng.permutation(len(cells)) for _ in range(-(-per_style // len(cells)))])
            picks += [self._clip_of(cells[c], rng) for c in order[:per_style]]
        rest = batch_size - len(picks)
        if rest > 0:
            groups = rng.choice(len(self._labelled_keys), size=rest, p=self._labelled_p)
            picks += [self._clip_of(self._labelled_keys[g], rng) for g in groups]
        return np.array(picks, dtype=np.int64)


def _group_probabilities(sizes: Sequence[int]) -> np.ndarray:
    weights = np.asarray(sizes, dtype=np.float64) ** GROUP_WEIGHT_POWER
    return weights / weights.sum() if len(weights) else weights
