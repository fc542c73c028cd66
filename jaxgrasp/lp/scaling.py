"""Diagonal scaling of one lane's LP, shared by the PDHG and the IPM: Ruiz
equilibrations (inf-norm), one Pock-Chambolle step (alpha = 1), and the
power-iteration estimate of ||A~||_2 that sets PDHG's step size."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxgrasp.core.types import LP, Array, pytree_dataclass


@pytree_dataclass
class Scaled:
    """One lane's LP after diagonal scaling, with what is needed to unscale."""

    A: Array  # (m, n) D_r A D_c
    b: Array  # (m,) D_r b
    c: Array  # (n,) D_c c
    lower: Array  # (n,) l / D_c
    upper: Array  # (n,) u / D_c
    row_scale: Array  # (m,) D_r
    col_scale: Array  # (n,) D_c
    step: Array  # () eta = 0.998 / ||A~||_2
    b_norm: Array  # () ||b||_2 of the unscaled LP
    c_norm: Array  # () ||c||_2 of the unscaled LP


def safe_inv_sqrt(v):
    """1 / sqrt(v) where v > 0, else 1 (an empty row or column keeps its scale)."""
    return jnp.where(v > 0, 1.0 / jnp.sqrt(jnp.where(v > 0, v, 1.0)), 1.0)


def prepare(lp: LP, lower, upper, ruiz_iters: int, power_iters: int) -> Scaled:
    """Ruiz + Pock-Chambolle scaling and the power-iteration step size of one lane."""
    A, b, c = lp.A, lp.b, lp.c
    m, n = A.shape
    row = jnp.ones(m, A.dtype)
    col = jnp.ones(n, A.dtype)

    def ruiz(_, scales):
        row, col = scales
        As = jnp.abs(A) * row[:, None] * col[None, :]
        return (row * safe_inv_sqrt(As.max(axis=1)), col * safe_inv_sqrt(As.max(axis=0)))

    row, col = jax.lax.fori_loop(0, ruiz_iters, ruiz, (row, col))
    As = jnp.abs(A) * row[:, None] * col[None, :]
    row = row * safe_inv_sqrt(As.sum(axis=1))
    col = col * safe_inv_sqrt(As.sum(axis=0))
    As = A * row[:, None] * col[None, :]

    v0 = jnp.cos(jnp.arange(n, dtype=A.dtype) * 1.7 + 0.3)  # fixed, generic start

    def power(_, v):
        w = As.T @ (As @ v)
        return w / jnp.maximum(jnp.linalg.norm(w), jnp.finfo(A.dtype).tiny)

    v = jax.lax.fori_loop(0, power_iters, power, v0 / jnp.linalg.norm(v0))
    norm = jnp.sqrt(jnp.linalg.norm(As.T @ (As @ v)))
    step = 0.998 / jnp.maximum(norm, jnp.finfo(A.dtype).eps)
    return Scaled(A=As, b=b * row, c=c * col, lower=lower / col, upper=upper / col,
                  row_scale=row, col_scale=col, step=step,
                  b_norm=jnp.linalg.norm(b), c_norm=jnp.linalg.norm(c))
