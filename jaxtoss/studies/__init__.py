"""Stage 7, studies: the paper's experiments (Sec. 7) and beyond, as Hydra sweeps.

Modules, in pipeline order: ``definitions`` (``Study``, one setting of one experiment, as
frozen settings served to Hydra as the structured config of the ``study`` group;
``resolve`` gives its ``Setting``; ``missing_capabilities`` says what a study needs that the
simulation front lacks), ``runner`` (``run_study``: one study into a run directory,
``episodes.csv`` and ``summary.json``, skipped when finished), ``sweep`` (``check_sweep``,
``SweepGuard``: a failed job fails the multirun, whatever the launcher reports) and
``collect`` (``gather`` run directories into one table; ``results_page`` sets them beside
the paper's figures). The apps are ``experiments/study.py`` and ``experiments/collect.py``.
Imports the stages before it only.
"""

from jaxtoss.studies import definitions  # noqa: I001 (pipeline order)
from jaxtoss.studies import runner
from jaxtoss.studies import sweep
from jaxtoss.studies import collect
from jaxtoss.studies.definitions import (
    CAPABILITIES,
    STRATEGIES,
    Setting,
    Study,
    StudyError,
    missing_capabilities,
    resolve,
)
from jaxtoss.studies.runner import run_study
from jaxtoss.studies.sweep import SweepGuard, check_sweep
from jaxtoss.studies.collect import gather, results_page

__all__ = [
    "CAPABILITIES",
    "STRATEGIES",
    "Setting",
    "Study",
    "StudyError",
    "SweepGuard",
    "check_sweep",
    "collect",
    "definitions",
    "gather",
    "missing_capabilities",
    "resolve",
    "results_page",
    "run_study",
    "runner",
    "sweep",
]
