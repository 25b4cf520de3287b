"""Many release solves (Algorithm 1) through a fixed set of slots, refilled as members finish.

A vmapped ``lax.while_loop`` runs every member as many SQP iterations as the slowest: on the
conveyor region the median solve stops after 5 iterations, the mean after 12 and a few run
the full budget of 60 (``docs/release.md``), so a plain ``vmap`` spends most of its time on
members already done. ``solve_queue`` instead keeps ``slots`` solves in flight: it advances
every slot by ``segment`` iterations of the SQP body (``release_sqp.sqp_parts``; a finished
slot's state is held), then writes the finished slots' states to the output and refills those
slots with the next points, all inside one jitted ``lax.while_loop``. Every point runs the
same iterations it would run alone (its own ``cond``), so the states equal the vmapped ones up
to the rounding of batched kernels (``tests/test_release.py``); what changes is the work: about
the mean iteration count plus half a segment per point, instead of the maximum, and one
``finish`` (kinematics and checks of the returned state) per slot and segment.

Shapes: ``n`` points, ``b = min(slots, n)`` slots; one compilation per ``(n, slots, segment)``
and settings.

References:
  M. Bombile, A. Billard, Algorithm 1 (the solve of each slot).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxtoss._precision import highest_precision
from jaxtoss.planning.release_sqp import (
    Guard,
    ReleaseState,
    guard,
    guarded_state,
    skipped_state,
    sqp_parts,
)

__all__ = ["SEGMENT", "SLOTS", "solve_queue"]


class _Slots(NamedTuple):
    index: jax.Array  # (b,) int32 point held by each slot; n: idle
    guard: Guard  # (b, ...) the slot's checked inputs
    carry: object  # (b, ...) release_sqp._Carry


SLOTS = 8192
"""Default solves in flight (a GPU saturates near 1e4 vmapped solves, docs/benchmarks.md)."""
SEGMENT = 4
"""Default SQP iterations between refills."""


@functools.partial(jax.jit, static_argnames=("cfg", "backend", "slots", "segment"))
@highest_precision
def solve_queue(robot, tmap, target, eta, q0, r_des, box_width, cfg, backend, slots: int,
                segment: int) -> ReleaseState:
    """Solves of ``target`` (n, 3), ``eta`` (n,) from ``q0`` ((14,) or (n, 14)) in a queue.

    Args:
      robot, tmap, r_des, box_width, cfg, backend: as ``release_sqp.guarded_kernel``.
      slots: solves in flight (static; at most n are used).
      segment: SQP iterations between refills (static, >= 1).

    Returns:
      ``ReleaseState`` with leading dimension n, in the order of ``target``.
    """
    n = target.shape[0]
    b = min(int(slots), n)
    q_all = jnp.broadcast_to(q0, (n, q0.shape[-1]))

    def parts(g: Guard):
        return sqp_parts(robot, tmap, g.target, g.eta, g.r_des, g.box_width, cfg, backend)

    def load(i):
        """Slot contents for point ``i`` (``i == n``: idle, done at once)."""
        j = jnp.minimum(i, n - 1)
        g = guard(robot, tmap, target[j], eta[j], q_all[j], r_des, box_width, cfg)
        c = parts(g).init(g.q0)
        return g, c._replace(done=c.done | ~g.run | (i >= n))

    def advance(g, c):
        p = parts(g)
        return jax.lax.cond(p.cond(c), p.body, lambda c: c, c)

    def result(g, c):
        out = parts(g).finish(c)
        return guarded_state(g, jax.tree.map(lambda a, s: jnp.where(g.run, a, s), out,
                                             skipped_state(out, g.q0)))

    def active(s: _Slots):
        return jax.vmap(lambda g, c: parts(g).cond(c))(s.guard, s.carry) & (s.index < n)

    def step(state):
        s, nxt, out = state
        carry = jax.lax.fori_loop(0, segment, lambda _, c: jax.vmap(advance)(s.guard, c),
                                  s.carry)
        s = s._replace(carry=carry)
        fin = ~active(s) & (s.index < n)
        res = jax.vmap(result)(s.guard, s.carry)
        put = jnp.where(fin, s.index, n)  # n: dropped
        out = jax.tree.map(lambda o, r: o.at[put].set(r, mode="drop"), out, res)
        rank = jnp.cumsum(fin, dtype=jnp.int32) - 1
        new_index = jnp.where(fin, jnp.minimum(nxt + rank, n), s.index).astype(jnp.int32)
        g_new, c_new = jax.vmap(load)(new_index)
        pick = functools.partial(jax.tree.map,
                                 lambda a, b_: jnp.where(fin.reshape((-1,) + (1,) * (a.ndim - 1)),
                                                         a, b_))
        s = _Slots(new_index, pick(g_new, s.guard), pick(c_new, s.carry))
        return s, nxt + jnp.sum(fin, dtype=jnp.int32), out

    def more(state):
        return jnp.any(state[0].index < n)

    index = jnp.arange(b, dtype=jnp.int32)
    g0, c0 = jax.vmap(load)(index)
    like = jax.eval_shape(lambda g, c: jax.vmap(result)(g, c), g0, c0)
    out = jax.tree.map(lambda a: jnp.zeros((n,) + a.shape[1:], a.dtype), like)
    _, _, out = jax.lax.while_loop(more, step, (_Slots(index, g0, c0), jnp.int32(b), out))
    return out
