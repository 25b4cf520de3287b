"""One study of the paper's Sec. 7 (or beyond it) per job, as a Hydra app over ``simulate``.

``python experiments/study.py +study=constant_speed backend=kinematic`` runs one study
(``configs/study/*.yaml``, a ``jaxtoss.studies.Study``) into its run directory
(``outputs/studies/<study>/<backend>/<overrides>``: ``episodes.csv``, ``summary.json``);
``-m study.target_speed=0.1,0.2,0.3`` sweeps, with Hydra's basic launcher or
``hydra/launcher=joblib`` / ``submitit_local`` / ``submitit_slurm`` (``configs/hydra/
launcher/``). A finished job is skipped on a re-run (``force=true`` runs it again); a failed
job fails the sweep and is named (``jaxtoss.studies.SweepGuard``). ``experiments/collect.py``
gathers the run directories into ``docs/results.md``.

Several processes of one job (a SLURM job of several tasks through the submitit launcher, or
``JAXTOSS_COORDINATOR``, ``JAXTOSS_NUM_PROCESSES``, ``JAXTOSS_PROCESS_ID`` on one host) run
one study together: ``jax.distributed`` is started, each process runs its slice of the
episodes and writes its shard, and the last one merges them (``jaxtoss.studies.shards``).

Exit status of a single run: 0 done, 1 the run failed, 2 an invalid setting or a study the
backend cannot run (one line says which key, or what is missing).
"""

from __future__ import annotations

import pathlib
import sys

import hydra
import hydra.utils
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from jaxtoss import config, studies


def register() -> None:
    """``Study`` as Hydra's group ``study``, option ``schema``: the base of every
    ``configs/study/*.yaml`` (its scenario and robot settings nest the ``Scenario`` and
    ``KinematicConfig`` twins)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="study", name="schema", node=config.schema(studies.Study))


register()


def _git_state() -> str:
    # _common by path: a submitit job unpickles this app without experiments/ on sys.path.
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from _common import git_state

    return git_state()


#: Compilations shorter than this are not cached (s; the main job's choice).
CACHE_MIN_COMPILE_S = 1.0


def enable_compilation_cache(path) -> None:
    """JAX's persistent compilation cache in ``path`` (None: off), as the main job does: jobs
    of one study share the compiled episode program."""
    if path is None:
        return
    import jax

    path = pathlib.Path(str(path)).expanduser()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)


def _job_failed(hc, e: Exception) -> RuntimeError:
    """The error a failed sweep job raises: it names the job (number and overrides)."""
    return RuntimeError(f"job {hc.job.num} [{' '.join(hc.overrides.task)}] failed: "
                        f"{type(e).__name__}: {e}")


@hydra.main(config_path="../configs", config_name="studies", version_base=None)
def main(cfg: DictConfig) -> str:
    # One of several processes of a job (SLURM tasks, or JAXTOSS_COORDINATOR and friends):
    # jax.distributed first, then this process runs its shard of the study.
    from jaxtoss import parallel

    shard = None
    distributed = parallel.initialize_distributed()
    # One JAX device per core on a CPU (before any JAX operation): a batch's episodes run
    # on every core (jaxtoss.parallel.use_cpu_cores).
    parallel.use_cpu_cores(cfg.get("cpu_devices", "auto"))
    if distributed:
        import jax

        shard = (jax.process_index(), jax.process_count())
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    out = pathlib.Path(hc.runtime.output_dir)
    tag = f"job {hc.job.num}" if multirun else "study"
    extra = {"overrides": list(hc.overrides.task), "git": _git_state()}
    try:
        if "study" not in cfg:
            raise ValueError("study: choose one with +study=<name> (configs/study/: "
                             "constant_speed, perturbed, pull_back, toss_vs_place, "
                             "sensitivity, objects)")
        study = config.build(studies.Study, cfg.study, where="study")
    except ValueError as e:
        studies.runner.mark_failed(out, f"invalid setting: {e}", extra)
        if multirun:
            raise _job_failed(hc, e) from e
        print(f"study.py: {e}", file=sys.stderr)
        sys.exit(2)
    if cfg.x64:
        import jax

        jax.config.update("jax_enable_x64", True)
    enable_compilation_cache(cfg.compilation_cache)
    try:
        simulate = hydra.utils.get_method(str(cfg.simulator))
        record = studies.run_study(
            study, out, backend=str(cfg.backend), method=cfg.method, simulate=simulate,
            batch_size=None if cfg.batch_size is None else int(cfg.batch_size),
            force=bool(cfg.force), progress=lambda line: print(f"[{tag}] {line}", flush=True),
            extra=extra, shard=shard)
    except Exception as e:
        if multirun:
            raise _job_failed(hc, e) from e
        print(f"study.py: {type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(2 if isinstance(e, studies.StudyError) else 1)
    print(f"[{tag}] {out / studies.runner.SUMMARY_FILE}")
    return record["state"]


if __name__ == "__main__":
    main()
