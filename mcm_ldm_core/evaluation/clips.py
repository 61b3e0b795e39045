"""Where the evaluation's real clips come from: a built data set, or (when none is built, e.g. in CI) the Bandai
Namco archives themselves, converted clip by clip on demand with the data set's own functions and split rules."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from ..data import Dataset, DatasetError, assign_split, convert_clip, default_cache_dir, find_clips
from ..data import clip_labels
from ..windows import style_label


class EvalDataError(RuntimeError):
    """No usable clips: neither a built data set nor the source archives, or a clip that does not convert."""


@dataclass(frozen=True)
class EvalClip:
    """One real clip's identity; ``style`` is the merged style name (``mcm_ldm_core.windows.style_label``)."""

    name: str
    part: int
    content: str
    style: str
    take: int
    split: str  # "train" or "val"


class ClipSource(Protocol):
    clips: list[EvalClip]

    def features(self, clip: EvalClip) -> np.ndarray:
        """The clip's canonical HumanML3D features (T-1, 263) float32 at 20 fps."""
        ...


class DatasetClips:
    """Clips of a built data set (``mcm-ldm data build``)."""

    def __init__(self, dataset: Dataset):
        self.dataset = dataset
        self._records = {r.name: r for r in dataset.clips}
        self.clips = [EvalClip(r.name, r.part, r.content, style_label(r.style), r.take, r.split) for r in dataset.clips]

    def features(self, clip: EvalClip) -> np.ndarray:
        return np.asarray(self.dataset.clip_features(self._records[clip.name]), dtype=np.float32)


class ArchiveClips:
    """Clips of the Bandai Namco archives in ``source`` (extracted once into the user cache), labelled and split
    exactly as ``data.build_dataset`` does; each clip is converted the first time its features are asked for."""

    def __init__(self, source: Path, skeleton: str):
        from retarget.bvh import read_bvh
        from retarget.mapping import detect_mapping

        try:
            paths = find_clips(Path(source), default_cache_dir() / "raw")
            labelled = [(path, clip_labels(path)) for path in paths]
        except DatasetError as error:
            raise EvalDataError(str(error)) from None
        takes: dict[tuple[int, str, str], list[int]] = {}
        for _, (part, content, style, take) in labelled:
            takes.setdefault((part, content, style), []).append(take)
        self.clips, self._paths = [], {}
        for path, (part, content, style, take) in labelled:
            group = sorted(takes[(part, content, style)])
            split = assign_split(part, content, style, group.index(take), len(group))
            self.clips.append(EvalClip(path.stem, part, content, style_label(style), take, split))
            self._paths[path.stem] = path
        first = read_bvh(labelled[0][0])
        self._joint_map = detect_mapping(first.skeleton.names, first.skeleton.parents)
        self._skeleton = skeleton
        self._cache: dict[str, np.ndarray] = {}

    def features(self, clip: EvalClip) -> np.ndarray:
        if clip.name not in self._cache:
            try:
                _, features = convert_clip(self._paths[clip.name], self._joint_map, self._skeleton)
            except (OSError, ValueError) as error:
                raise EvalDataError(f"cannot convert {clip.name}: {error}") from None
            self._cache[clip.name] = features
        return self._cache[clip.name]


def open_clips(data: Path | None, source: Path | None, skeleton: str) -> ClipSource:
    """The built data set at ``data`` when it holds one, else the archives in ``source``; its clips on SMPL-22 in
    the retargeting convention ``skeleton`` (the model's; a data set built with another is an error)."""
    if data is not None and (Path(data) / "index.json").exists():
        try:
            dataset = Dataset.load(data)
        except DatasetError as error:
            raise EvalDataError(str(error)) from None
        if dataset.skeleton != skeleton:
            raise EvalDataError(f"the data set at {data} was built with the {dataset.skeleton!r} skeleton, the model "
                                f"uses {skeleton!r}: rebuild it with `mcm-ldm data build --skeleton {skeleton}`")
        return DatasetClips(dataset)
    if source is not None and Path(source).exists():
        return ArchiveClips(Path(source), skeleton)
    raise EvalDataError(f"no data set at {data} (run `mcm-ldm data build`) and no source archives at {source} "
                        f"(give --source DIR with bandai-namco-*.tar.xz)")  # fmt: skip
