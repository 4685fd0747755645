"""Products with the constraint matrix G of  G z <= h, exploiting the layout the MPC builds.

Most of an interior point iteration is spent forming G^T diag(w) G (m n^2 for a dense G). The
flexible MPC's G has two kinds of structure, described statically by a `Layout`:

* mirrored: every constraint is two-sided, lo <= A z <= hi, stacked as G = [A; -A] (m = 2k rows);
  all products then come from A alone (half the work);
* blocks: the rows of A (or of G when not mirrored) come in consecutive groups whose non-zeros lie
  in a column range, e.g. the x-axis rows touch only the x half of z (`flexjax.mpc.qp_layout`):
  G^T diag(w) G is then a sum of small diagonal blocks plus the coupled rows' full block.

`Rows(G, layout)` computes G x, G^T v and G^T diag(w) G from that structure; `Rows.conforms()` says
(per instance, traced) whether G really has it, so a solver can report BAD_INPUT instead of solving
a different problem.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

HIGHEST = jax.lax.Precision.HIGHEST


def mm(A, B):
    return jnp.matmul(A, B, precision=HIGHEST)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Static structure of G (hashable).

    Attributes:
        mirrored: G = [A; -A].
        blocks: ((rows, col_start, col_stop), ...) covering the rows of A (of G if not mirrored) in
            order; the rows of a block are zero outside [col_start, col_stop). Empty: one dense block.
    """

    mirrored: bool = False
    blocks: tuple = ()

    def __post_init__(self):
        for b in self.blocks:
            if len(b) != 3 or b[0] < 0 or not (0 <= b[1] <= b[2]):
                raise ValueError(f"layout block {b!r} is not (rows >= 0, col_start <= col_stop)")


class Rows:
    """G (m, n) with its `Layout`: products at the cost of the structure, not of the dense matrix."""

    def __init__(self, G, layout: Layout = Layout()):
        self.G, self.layout = G, layout
        m, n = G.shape
        self.k = m // 2 if layout.mirrored else m
        if layout.mirrored and m % 2:
            raise ValueError(f"mirrored constraints need an even number of rows, got {m}")
        self.B = G[: self.k]  # A when mirrored, else G
        blocks = layout.blocks or ((self.k, 0, n),)
        if sum(b[0] for b in blocks) != self.k or max(b[2] for b in blocks) > n:
            raise ValueError(f"layout blocks {blocks} do not cover the {self.k} rows x {n} columns of "
                             f"{'A' if layout.mirrored else 'G'}")
        # (row slice, column slice, the block itself), sliced once, outside any solver loop
        self.blocks, starts = [], 0
        for rows, c0, c1 in blocks:
            r, c = slice(starts, starts + rows), slice(c0, c1)
            self.blocks.append((r, c, self.B[r, c]))
            starts += rows
        self._full = len(self.blocks) == 1 and (c0, c1) == (0, n)  # one dense block: plain products

    def conforms(self):
        """() bool: G has the layout (mirrored halves; zeros outside each block's columns)."""
        ok = jnp.array(True)
        if self.layout.mirrored:
            ok = ok & jnp.all(self.G[self.k:] == -self.B)
        n = self.G.shape[1]
        for r, c, _ in self.blocks:
            if c.start > 0 or c.stop < n:
                outside = jnp.ones((n,), bool).at[c].set(False)
                ok = ok & jnp.all(jnp.where(outside[None, :], self.B[r] == 0, True))
        return ok

    def _base_mv(self, x, elem=lambda B: B):
        """elem(B) x over the blocks (elem: an elementwise map of the matrix, e.g. abs)."""
        if self._full:
            return mm(elem(self.B), x)
        return jnp.concatenate([mm(elem(Bb), x[c]) for _, c, Bb in self.blocks])

    def _base_rmv(self, v, elem=lambda B: B):
        """elem(B)^T v over the blocks."""
        if self._full:
            return mm(elem(self.B).T, v)
        n = self.G.shape[1]
        return sum(jnp.pad(mm(elem(Bb).T, v[r]), (c.start, n - c.stop)) for r, c, Bb in self.blocks)

    def _base_gram(self, w):
        if self._full:
            return mm(self.B.T * w[None, :], self.B)
        n = self.G.shape[1]
        return sum(jnp.pad(mm(Bb.T * w[r][None, :], Bb), ((c.start, n - c.stop),) * 2)
                   for r, c, Bb in self.blocks)

    def mv(self, x):
        """G x (m,)."""
        a = self._base_mv(x)
        return jnp.concatenate([a, -a]) if self.layout.mirrored else a

    def rmv(self, v):
        """G^T v (n,)."""
        return self._base_rmv(v[: self.k] - v[self.k:] if self.layout.mirrored else v)

    def abs_mv(self, x):
        """|G| x (m,) (elementwise |G|)."""
        a = self._base_mv(x, jnp.abs)
        return jnp.concatenate([a, a]) if self.layout.mirrored else a

    def abs_rmv(self, v):
        """|G|^T v (n,) (elementwise |G|)."""
        return self._base_rmv(v[: self.k] + v[self.k:] if self.layout.mirrored else v, jnp.abs)

    def gram(self, w):
        """G^T diag(w) G (n, n)."""
        return self._base_gram(w[: self.k] + w[self.k:] if self.layout.mirrored else w)

    def opposite(self, v):
        """(m,): v of each row's other side ([v_lo; v_hi] for v = [v_hi; v_lo]) when mirrored, else 0."""
        return jnp.concatenate([v[self.k:], v[: self.k]]) if self.layout.mirrored else jnp.zeros_like(v)
