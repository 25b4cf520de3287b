"""One status convention for every stage of the pipeline (``docs/conventions.md``).

Every result that can fail carries a ``status``: a () int32 array inside jit, a member of the
stage's ``enum.IntEnum`` outside. In every enum the member ``OK`` is 0, and each stage owns a
block of the other codes, so a bare integer from a jitted kernel names its cause without the
enum it came from:

=====================  =======  =====================================================
enum                   codes    stage
=====================  =======  =====================================================
``ReleaseStatus``      101-199  feasible release state (``jaxtoss.planning.release``)
``InterceptStatus``    201-299  interception (``jaxtoss.planning.interception``)
``PlanStatus``         301-399  the planner (``jaxtoss.planning.planner``)
``EstimatorStatus``    401-499  target estimation (``jaxtoss.motion``)
``ControllerStatus``   501-599  the dual-arm controller (``jaxtoss.motion``)
``EpisodeStatus``      601-699  simulated episodes (``jaxtoss.sim``)
``QPStatus``           701-799  the QP solvers (``jaxtoss.planning.qp``)
=====================  =======  =====================================================

``status_message(code)`` explains any of them in words; ``status_name(code)`` gives the
member's name. An enum joins by decorating it with ``register(messages)``.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping

import numpy as np

__all__ = ["OK", "register", "status_enum", "status_message", "status_name"]

#: The code of success in every status enum.
OK = 0

_MEMBERS: dict[int, enum.IntEnum] = {}
_MESSAGES: dict[int, str] = {OK: "ok"}


def register(messages: Mapping[str, str]) -> Callable[[type], type]:
    """Class decorator: add a status enum (and a message per member name) to the registry.

    Args:
      messages: member name -> one-line explanation; every member but ``OK`` needs one.

    Raises:
      ValueError: ``OK`` is not 0, a code is taken by another enum, or a message is missing.
    """

    def deco(cls):
        if cls["OK"] != OK:
            raise ValueError(f"{cls.__name__}.OK must be {OK}")
        for member in cls:
            code = int(member)
            if code == OK:
                continue
            if code in _MEMBERS and _MEMBERS[code] is not member:
                raise ValueError(f"status code {code} of {cls.__name__}.{member.name} is "
                                 f"taken by {_MEMBERS[code]!r}")
            if member.name not in messages:
                raise ValueError(f"no message for {cls.__name__}.{member.name}")
            _MEMBERS[code] = member
            _MESSAGES[code] = messages[member.name]
        return cls

    return deco


def _code(status) -> int:
    arr = np.asarray(status)
    if arr.shape != ():
        raise ValueError(f"status: expected one code, got shape {arr.shape} (index it first)")
    return int(arr)


def status_enum(status) -> enum.IntEnum | int:
    """The enum member of a status code (``OK``, 0, has no single enum: returns 0)."""
    code = _code(status)
    if code == OK:
        return OK
    if code not in _MEMBERS:
        raise ValueError(f"unknown status code {code}")
    return _MEMBERS[code]


def status_name(status) -> str:
    """``"OK"`` or the member name (e.g. ``"NO_FEASIBLE_VELOCITY"``) of a status code."""
    member = status_enum(status)
    return "OK" if member == OK else member.name


def status_message(status) -> str:
    """One line that explains a status code of any stage (an enum member or an int array).

    Raises:
      ValueError: an unknown code, or more than one code.
    """
    code = _code(status)
    if code not in _MESSAGES:
        raise ValueError(f"unknown status code {code}")
    return _MESSAGES[code]
