"""Generate the inverse-throwing-map training set (Sec. 4.1.2): minimum-speed release velocities.

``n_positions`` relative landing points are sampled in the spherical sector (reach and cone of
``configs/dataset.yaml``) and solved with ``jaxtoss.flight.shooting.min_speed_release`` for each of
``eta.count`` values of eta, ``chunk_size`` points per jitted call. One file per eta value is
written under ``out_dir`` as soon as it is done, so an interrupted run resumes where it stopped
(a chunk file is reused only if it was made with the same configuration). The merged
``dataset.npz`` holds::

    positions (N, 3), eta (E,), velocity (E, N, 3), speed, angle, flight_time (E, N),
    converged (E, N) bool, landing_error (E, N), iterations (E, N), config (YAML text)

Usage: ``python experiments/make_shooting_dataset.py n_positions=20000 eta.count=5``.
"""

from __future__ import annotations

import hashlib
import pathlib
import time

import hydra
import jax
import numpy as np
from omegaconf import DictConfig, OmegaConf

FIELDS = ("velocity", "speed", "angle", "flight_time", "converged", "landing_error", "iterations")


def generate(cfg: DictConfig) -> pathlib.Path:
    if cfg.x64:
        jax.config.update("jax_enable_x64", True)
    from jaxtoss.flight.shooting import min_speed_release, sample_sector

    out = pathlib.Path(hydra.utils.to_absolute_path(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    cfg_text = OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "out_dir"})
    tag = hashlib.sha1(cfg_text.encode()).hexdigest()[:10]
    positions = sample_sector(cfg.n_positions, tuple(cfg.reach), cfg.cone_half_angle,
                              radial=cfg.radial_sampling, seed=cfg.seed)
    dtype = np.float64 if cfg.x64 else np.float32
    etas = np.linspace(cfg.eta.low, cfg.eta.high, cfg.eta.count)
    solve = dict(cfg.shooting)
    n, chunk = len(positions), int(cfg.chunk_size)
    total, t_start, done = len(etas) * n, time.perf_counter(), 0
    for i, eta in enumerate(etas):
        path = out / f"eta_{i:03d}_{tag}.npz"
        if path.exists():
            print(f"[{i + 1}/{len(etas)}] eta={eta:.4f}: reusing {path.name}", flush=True)
            done += n
            continue
        parts = {k: [] for k in FIELDS}
        for s in range(0, n, chunk):
            res = min_speed_release(positions[s:s + chunk].astype(dtype),
                                    np.full(min(chunk, n - s), eta, dtype), **solve)
            for k in FIELDS:
                parts[k].append(np.asarray(getattr(res, k)))
            done += min(chunk, n - s)
            rate = done / (time.perf_counter() - t_start)
            print(f"[{i + 1}/{len(etas)}] eta={eta:.4f} {done}/{total} solutions, "
                  f"{rate:,.0f}/s, eta-to-go {(total - done) / rate:,.0f} s", flush=True)
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        np.savez(path, **arrays)
        print(f"    converged {arrays['converged'].mean():.5f}, max landing error "
              f"{np.nanmax(arrays['landing_error']):.2e} m", flush=True)
    merged = {k: np.stack([np.load(out / f"eta_{i:03d}_{tag}.npz")[k] for i in range(len(etas))])
              for k in FIELDS}
    dataset = out / "dataset.npz"
    np.savez(dataset, positions=positions, eta=etas, config=cfg_text, **merged)
    conv = merged["converged"]
    print(f"wrote {dataset}: {conv.size} solutions, {conv.mean():.5f} converged, "
          f"{time.perf_counter() - t_start:.1f} s")
    return dataset


@hydra.main(config_path="pkg://jaxtoss.configs", config_name="dataset", version_base="1.3")
def main(cfg: DictConfig) -> None:
    generate(cfg)


if __name__ == "__main__":
    main()
