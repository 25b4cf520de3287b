"""``controller_step`` as one cheap call per control tick, for a 200 Hz loop driven from Python.

A robot's control loop calls the controller once per tick from Python. Jitted as it is,
``controller_step`` takes and returns pytrees: its state has 27 leaves and its command 10,
and a jitted call pays for every leaf it returns (~5 us each on the dev CPU) and, less, for
every leaf it takes. The tick's own work is tens of microseconds; its dispatch was most of
the ~0.7 ms of a call (``docs/benchmarks.md``).

``ControllerTick`` compiles the same step (the same function: no second implementation) with
the state as a few flat buffers (``jaxtoss._packing.Packing``: one per dtype, donated to the
next call) and the command as one float vector, so that a call returns four arrays. The robot
and the cell (``DualArm``, ``ControllerSetup``) and the settings are fixed when it is made;
the plan, the target's estimate and an optional periodic model of the belt are passed every
tick, as to ``controller_step``.

    tick = ControllerTick(robot, setup, cfg)
    state = tick.init(plan, q)                       # packed ControllerState
    for each tick:
        state, out = tick(state, q, dq, estimate, plan, t)
        command = tick.command(out)                  # Command of numpy arrays (host)

``tick.state(state)`` unpacks the state (a ``ControllerState``) when it is wanted, e.g. for a
log; ``tick.pack(controller_state)`` packs one, e.g. to start from a given phase. Results
equal ``controller_step``'s (``tests/test_tick.py``).

References:
  M. Bombile, A. Billard, Sec. 6 (the controller: ``jaxtoss.motion.controller``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxtoss._packing import Packing
from jaxtoss.motion.controller import (
    Command,
    ControllerSetup,
    ControllerState,
    MotionPlan,
    controller_step,
    init_controller,
)
from jaxtoss.motion.controller_config import ControllerConfig
from jaxtoss.motion.estimation import TargetEstimate
from jaxtoss.robot import DualArm

__all__ = ["ControllerTick"]

#: The command's fields in the output vector, with their sizes (``Command``'s order).
_COMMAND_SIZES = (("dq", 14), ("release", 1), ("grasped", 1), ("phase", 1), ("status", 1),
                  ("beta", 1), ("alpha", 1), ("release_due", 1), ("object_position", 3),
                  ("object_velocity", 3))
_COMMAND_DTYPES = {"release": bool, "grasped": bool, "phase": np.int32, "status": np.int32}


def _command_vector(cmd: Command, dtype):
    """(27,) the command as one vector of ``dtype`` (flags and codes as exact small values)."""
    return jnp.concatenate([jnp.ravel(getattr(cmd, name)).astype(dtype)
                            for name, _ in _COMMAND_SIZES])


class ControllerTick:
    """``controller_step`` for one robot and cell, compiled with packed state and command.

    Single instance (one robot's loop); for batches of episodes use ``controller_step`` under
    ``jax.vmap`` (``jaxtoss.sim``), where the dispatch is paid once per batch.

    Args:
      robot: the dual arm.
      setup: ``ControllerSetup`` of the cell.
      cfg: ``ControllerConfig``.
    """

    def __init__(self, robot: DualArm, setup: ControllerSetup,
                 cfg: ControllerConfig = ControllerConfig()):
        self.robot, self.setup, self.cfg = robot, setup, cfg
        self.dtype = jnp.asarray(setup.q_standby).dtype
        self._packing = None
        self._init = jax.jit(self._init_kernel, static_argnums=0)
        self._step = jax.jit(self._step_kernel, static_argnums=0, donate_argnums=1)
        self._unpack = jax.jit(lambda packing, buffers: packing.unpack(buffers),
                               static_argnums=0)
        self._pack = jax.jit(lambda packing, state: packing.pack(state), static_argnums=0)

    # ---- kernels (inside jit) --------------------------------------------------------------
    def _init_kernel(self, packing, plan, q):
        return packing.pack(init_controller(plan, q))

    def _step_kernel(self, packing, buffers, q, dq, estimate, plan, time, robot, setup,
                     periodic):
        state = packing.unpack(buffers)
        state, cmd = controller_step(state, q, dq, estimate, plan, time, robot, setup,
                                     self.cfg, periodic=periodic)
        return packing.pack(state), _command_vector(cmd, q.dtype)

    # ---- the loop's calls ------------------------------------------------------------------
    def _layout(self, plan: MotionPlan) -> Packing:
        example = jax.eval_shape(init_controller, plan, self.setup.q_standby)
        packing = Packing(example)
        if self._packing is None:
            self._packing = packing
        elif packing != self._packing:
            raise ValueError("ControllerTick: this plan's arrays have other shapes or dtypes "
                             "than the first plan's (a stroke of another length, or another "
                             "precision); make a new ControllerTick for it")
        return packing

    def init(self, plan: MotionPlan, q) -> tuple:
        """The packed ``init_controller(plan, q)``: a tuple of 1-D buffers.

        Args:
          plan: ``MotionPlan`` (``motion_plan``); later plans must have its shapes.
          q: (14,) joint positions, left arm first.
        """
        q = jnp.asarray(self._joints(q, "q"))
        return self._init(self._layout(plan), plan, q)

    def __call__(self, state: tuple, q, dq, estimate: TargetEstimate, plan: MotionPlan, time,
                 periodic=None):
        """One control tick: ``controller_step`` on the packed state.

        Args:
          state: the packed state of ``init`` or of the previous call (donated: do not use
            it again).
          q, dq: (14,) measured joint positions and velocities (numpy or JAX).
          estimate: the target's ``TargetEstimate`` at ``time``.
          plan: the latest ``MotionPlan`` (of the first plan's shapes).
          time: () current time (s).
          periodic: an optional ``jaxtoss.motion.periodic.PeriodicModel`` (see
            ``controller_step``).

        Returns:
          ``(state, out)``: the packed new state and (27,) the command as one vector
          (``command`` reads it).
        """
        self._check_init()
        return self._step(self._packing, state, self._joints(q, "q"), self._joints(dq, "dq"),
                          estimate, plan, np.asarray(time, self.dtype), self.robot,
                          self.setup, periodic)

    def _check_init(self):
        if self._packing is None:
            raise ValueError("ControllerTick: call init(plan, q) first")

    def _joints(self, x, name):
        # numpy in, no jnp call: a jnp conversion on the host is a dispatch of its own
        # (~70 us on the dev CPU), more than the packed tick's whole call overhead.
        x = x if isinstance(x, jax.Array) and x.dtype == self.dtype else np.asarray(
            x, self.dtype)
        if x.shape != (14,):
            raise ValueError(f"ControllerTick: {name} must have shape (14,), got {x.shape}")
        return x

    def pack(self, state: ControllerState) -> tuple:
        """A ``ControllerState`` (of the first plan's shapes) as the packed state a tick
        takes, e.g. to start the loop from a given phase."""
        self._check_init()
        return self._pack(self._packing, state)

    def state(self, state: tuple) -> ControllerState:
        """The ``ControllerState`` of a packed state (not consumed)."""
        self._check_init()
        return self._unpack(self._packing, state)

    @staticmethod
    def command(out) -> Command:
        """The ``Command`` of a call's output vector, as numpy arrays (host side)."""
        v = np.asarray(out)
        if v.shape != (27,):
            raise ValueError(f"ControllerTick.command: expected the (27,) output of a tick, "
                             f"got shape {v.shape}")
        fields, i = {}, 0
        for name, n in _COMMAND_SIZES:
            part = v[i:i + n] if n > 1 else v[i]
            kind = _COMMAND_DTYPES.get(name)
            fields[name] = np.asarray(part).astype(kind) if kind is not None else part
            i += n
        return Command(**fields)
