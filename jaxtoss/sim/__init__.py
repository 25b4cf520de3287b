"""Stage 6, simulation: scenarios of the tray on the conveyor, episodes and their statistics.

Modules, one concept each: ``scenario`` (``Scenario``, ``BeltProfile``: the object, the tray's
start, the belt's speed profile (constant, the paper's sinusoid, pull-back, jump, reversal),
the motion capture; ``sample_episode`` draws an episode's randomness from a JAX key,
``tray_state`` is the tray's exact motion, ``measure`` a noisy frame), ``episodes``
(``Episodes``, the outcome of simulated episodes for every backend, ``EpisodeStatus`` codes
601-699, ``in_tray``, ``summarize`` for the statistics of Sec. 7). Imports only earlier stages.
"""

from jaxtoss.sim import episodes, scenario  # independent of each other
from jaxtoss.sim.episodes import (
    STATUS_PRECEDENCE,
    Episodes,
    EpisodeStatus,
    ReleaseAccuracy,
    Trace,
    as_columns,
    concatenate_episodes,
    in_tray,
    release_accuracy,
    summarize,
    t_interval,
    wilson_interval,
)
from jaxtoss.sim.scenario import (
    BELT_KINDS,
    BeltProfile,
    EpisodeParams,
    Scenario,
    measure,
    sample_episode,
    sample_episodes,
    tray_plane_coordinates,
    tray_state,
)

__all__ = [
    "BELT_KINDS",
    "STATUS_PRECEDENCE",
    "BeltProfile",
    "EpisodeParams",
    "EpisodeStatus",
    "Episodes",
    "ReleaseAccuracy",
    "Scenario",
    "Trace",
    "as_columns",
    "concatenate_episodes",
    "episodes",
    "in_tray",
    "measure",
    "release_accuracy",
    "sample_episode",
    "sample_episodes",
    "scenario",
    "summarize",
    "t_interval",
    "tray_plane_coordinates",
    "tray_state",
    "wilson_interval",
]
