"""Matmul precision of the numerically sensitive kernels, stated by the kernels themselves.

Why: on NVIDIA GPUs (Ampere and later) JAX computes float32 matrix products in TF32 unless told
otherwise: the operands are rounded to a 10-bit mantissa (about 3 decimal digits) before they
are multiplied. JAX's ``jax_default_matmul_precision`` (flag, environment variable
``JAX_DEFAULT_MATMUL_PRECISION`` or the ``jax.default_matmul_precision`` context) can change
that, but it belongs to the user, and its default is the fast, inexact one. Kernels that solve,
factor or iterate to a tolerance (the interior-point QP, the release SQP, EM and its Cholesky
factors, GMR, the kinematics and the Jacobians built from it) cannot live with 3 digits in
their products: their tolerances are set for float32 (``tol = 1e-5``) and float64. On CPUs
the flag changes nothing; float32 products are always full float32 there.

What: :func:`highest_precision` wraps a kernel so that it runs inside
``jax.default_matmul_precision("highest")``. The scope is read when JAX *traces*: every
``dot_general`` (``@``, ``jnp.dot``, ``jnp.einsum``, ``jnp.linalg`` helpers built on them)
recorded while the kernel is traced carries ``precision=(HIGHEST, HIGHEST)`` in the jaxpr,
whatever precision the caller has set, and whether the caller jits, vmaps, differentiates or
runs the kernel eagerly. A product with an explicit ``precision=`` argument keeps it. The scope
does not reach work that is not traced inside the kernel: host callbacks (Clarabel), and
user-written ``custom_vjp`` backward rules traced after the kernel has returned. Transposed
products (reverse-mode derivatives) inherit the precision of the forward product.

Apply it to the *inner* pure kernel, under ``jax.jit``::

    @jax.jit
    @highest_precision
    def _kernel(...): ...

so that the wrapper runs once per trace and costs nothing per call; placed outside a jitted
function it would enter and leave the scope on every call.

``tests/test_precision.py`` walks the jaxprs of the solver kernels and checks that every
``dot_general`` has HIGHEST for both operands. The measured effect of TF32 on each kernel (its
outputs and its speed) is recorded in ``docs/benchmarks.md`` (``experiments/bench_precision.py``),
not here.

:func:`precision_override` is an escape hatch for that benchmark only: inside it the decorator
uses another precision (``"default"`` gives TF32 on such GPUs again; ``None`` leaves the
caller's setting in force, i.e. the behaviour without this module), so that both can be
compared in one process. Because the scope is read at trace time and the jit caches do not
know about the override, a function traced before the switch would keep its old precision:
``precision_override`` therefore calls ``jax.clear_caches()`` on entry and on exit (everything
compiles again afterwards). Not thread-safe and not for library code.
"""

from __future__ import annotations

import contextlib
import functools

import jax

__all__ = ["dot_precisions", "highest_precision", "precision_override", "kernel_precision"]

_HIGHEST = "highest"
_current: str | None = _HIGHEST  # what the decorator enters; changed by precision_override


def kernel_precision() -> str | None:
    """The precision :func:`highest_precision` enters now: ``"highest"`` unless overridden."""
    return _current


def highest_precision(fn):
    """Decorator: run ``fn`` inside ``jax.default_matmul_precision("highest")``.

    Every matrix product traced while ``fn`` runs gets ``Precision.HIGHEST`` for both operands
    (see the module docstring), so the GPU's default TF32 cannot reach it. Put it under
    ``jax.jit``, directly on the kernel.

    Args:
      fn: the kernel (any callable).

    Returns:
      The wrapped callable (``functools.wraps``: same name, docstring and signature).
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        value = _current
        if value is None:
            return fn(*args, **kwargs)
        with jax.default_matmul_precision(value):
            return fn(*args, **kwargs)

    return wrapper


@contextlib.contextmanager
def precision_override(value: str | None):
    """Make :func:`highest_precision` enter another precision (benchmarks only).

    Clears JAX's caches (``jax.clear_caches()``) on entry and on exit: the precision is read
    when a kernel is traced, and a kernel compiled under the other setting would otherwise be
    reused from the jit cache with its old precision.

    Args:
      value: a value of ``jax.default_matmul_precision`` (``"default"``, ``"high"``,
        ``"highest"``, ``"tensorfloat32"``, ``"bfloat16"``, ``"float32"``, ...), or None to
        enter no scope at all (the caller's setting applies, as without the decorator).

    Raises:
      ValueError: ``value`` is not a precision JAX accepts.
    """
    global _current
    if value is not None:
        try:
            with jax.default_matmul_precision(value):
                pass
        except Exception as err:  # jax raises ValueError for unknown names
            raise ValueError(f"value: not a matmul precision JAX accepts: {value!r}") from err
    old = _current
    jax.clear_caches()
    _current = value
    try:
        yield
    finally:
        _current = old
        jax.clear_caches()


def dot_precisions(closed_jaxpr) -> list:
    """The ``precision`` parameter of every ``dot_general`` in a (closed) jaxpr, nested jaxprs
    (jit, loops, conds, custom derivatives) included: what a kernel's products run at.

    Args:
      closed_jaxpr: ``jax.make_jaxpr(fn)(*args)`` or a ``Jaxpr``.

    Returns:
      A list with one ``(lhs, rhs)`` precision pair (or None) per product.
    """
    from jax.extend import core as jcore

    def subs(value):
        if isinstance(value, jcore.ClosedJaxpr):
            yield value.jaxpr
        elif isinstance(value, jcore.Jaxpr):
            yield value
        elif isinstance(value, list | tuple):
            for v in value:
                yield from subs(v)

    out, seen = [], set()
    todo = list(subs(closed_jaxpr))
    while todo:
        j = todo.pop()
        if id(j) in seen:
            continue
        seen.add(id(j))
        for eqn in j.eqns:
            if eqn.primitive.name == "dot_general":
                out.append(eqn.params.get("precision"))
            for value in eqn.params.values():
                todo.extend(subs(value))
    return out
