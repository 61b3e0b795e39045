"""A rig's parent table, validated, with the queries the mappers need (depth, ancestry, lowest common ancestor)."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["Hierarchy"]


class Hierarchy:
    """Bone parents of a rig: ``parents[i]`` is bone ``i``'s parent index, -1 for roots.

    ``parents=None`` means the hierarchy is unknown: every bone has depth 0 and no ancestors. Raises ValueError
    for a parent table of the wrong length, an index out of range, a bone that is its own parent, or a cycle.
    """

    def __init__(self, names: Sequence[str], parents: Sequence[int] | None) -> None:
        n = len(names)
        if parents is None:
            self.parents: list[int] | None = None
            self.depth = [0] * n
            return
        parents = [int(p) for p in parents]
        if len(parents) != n:
            raise ValueError(f"{n} bone names but {len(parents)} parents")
        for i, p in enumerate(parents):
            if p != -1 and not 0 <= p < n:
                raise ValueError(f"bone {names[i]!r}: parent index {p} out of range")
            if p == i:
                raise ValueError(f"bone {names[i]!r} is its own parent")
        depth = [-1] * n
        for i in range(n):
            chain: list[int] = []
            j = i
            while j != -1 and depth[j] < 0:
                if len(chain) > n:
                    raise ValueError("bone parents contain a cycle")
                chain.append(j)
                j = parents[j]
                if j in chain:
                    raise ValueError("bone parents contain a cycle")
            base = -1 if j == -1 else depth[j]
            for k in reversed(chain):
                base += 1
                depth[k] = base
        self.parents = parents
        self.depth = depth

    def is_ancestor(self, a: int, b: int) -> bool:
        """True when ``a`` is a strict ancestor of ``b``."""
        if self.parents is None or self.depth[b] <= self.depth[a]:
            return False
        j = self.parents[b]
        while j != -1 and self.depth[j] >= self.depth[a]:
            if j == a:
                return True
            j = self.parents[j]
        return False

    def ancestors(self, b: int) -> list[int]:
        """``b``'s ancestors, nearest first."""
        out: list[int] = []
        if self.parents is None:
            return out
        j = self.parents[b]
        while j != -1:
            out.append(j)
            j = self.parents[j]
        return out

    def lca(self, bones: Sequence[int]) -> int | None:
        """The deepest bone that is (or is an ancestor of) every one of ``bones``; None without a common one."""
        if self.parents is None or not bones:
            return None
        common = [bones[0], *self.ancestors(bones[0])]
        for b in bones[1:]:
            line = {b, *self.ancestors(b)}
            common = [c for c in common if c in line]
            if not common:
                return None
        return common[0]
