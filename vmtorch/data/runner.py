"""Run a babbling generator into a shard folder: workers, seeding, resumption, manifest.

``babble(cfg)`` is the plain function behind ``scripts/babble.py``. The generators themselves (what one sample
is) live in :mod:`vmtorch.data.babbling`; this module only organises the work:

* sample ``i`` uses ``sample_rng(seed, i)`` and shard ``k`` holds samples ``[k S, (k + 1) S)`` (``S`` =
  ``shard_size``), so the arrays do not depend on ``workers``;
* a draw the generator rejects (target not visible, fixation failed, ...) is retried with the same per-sample
  stream and counted by reason, per shard and in the manifest; exactly ``n_samples`` valid samples are written;
* ``workers > 1`` starts a ``multiprocessing`` *spawn* pool; every worker builds its own generator (its own
  pybullet DIRECT client) once and then writes whole shards;
* re-running with the same ``out_dir`` and configuration only generates the shards that are missing (an
  interruption leaves complete shards plus at most a ``*.tmp`` file, deleted on resume); a folder written with
  another configuration is refused (``overwrite=true`` to replace it).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from vmtorch.data.shards import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST,
    ManifestError,
    fingerprint,
    read_manifest,
    sample_rng,
    shard_path,
    shard_ranges,
    valid_shard,
    write_manifest,
    write_shard,
)
from vmtorch.utils.config import plain

__all__ = ["BabblingError", "Rejected", "babble", "generate_shard", "describe_run"]


class BabblingError(RuntimeError):
    """Babbling cannot produce the requested data (bad configuration, no valid draw, generator bug)."""


class Rejected(Exception):
    """Raised by a generator's ``draw`` for an invalid draw; ``reason`` is a short snake_case label."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _check_sample(sample: Mapping[str, np.ndarray], fields: Mapping[str, Any], index: int, name: str) -> None:
    if set(sample) != set(fields):
        raise BabblingError(
            f"{name} generator returned fields {sorted(sample)} for sample {index}, declared {sorted(fields)}"
        )
    for key, spec in fields.items():
        a = np.asarray(sample[key])
        if a.shape != tuple(spec.shape):
            raise BabblingError(f"{name} sample {index}: field {key!r} has shape {a.shape}, declared {spec.shape}")
        if np.issubdtype(a.dtype, np.floating):
            bad = np.isinf(a) if spec.allow_nan else ~np.isfinite(a)
            if bad.any():
                raise BabblingError(f"{name} sample {index}: field {key!r} is not finite: {a}")


def generate_shard(
    gen: Any,
    folder: Path,
    shard_id: int,
    start: int,
    count: int,
    seed: int,
    fp: str,
    max_draws: int,
    on_sample: Any = None,
) -> dict[str, Any]:
    """Draw samples ``[start, start + count)`` with ``gen`` and write shard ``shard_id``; returns its meta."""
    fields = gen.fields
    rejected: Counter[str] = Counter()
    t0 = time.perf_counter()
    rngs = {i: sample_rng(seed, i) for i in range(start, start + count)}  # one stream per sample
    draws = dict.fromkeys(rngs, 0)
    samples: dict[int, Mapping[str, np.ndarray]] = {}
    pending = list(rngs)
    while pending:
        # Phase 1: one cheap proposal per pending sample (redrawn from the sample's own stream when rejected).
        proposals = []
        for i in pending:
            while True:
                if draws[i] >= max_draws:
                    raise BabblingError(
                        f"{gen.name}: sample {i} found no valid draw in max_draws_per_sample={max_draws} attempts "
                        f"(rejections so far in this shard: {dict(rejected)}); check the dataset configuration"
                    )
                draws[i] += 1
                try:
                    proposals.append(gen.propose(rngs[i]))
                    break
                except Rejected as rej:
                    rejected[rej.reason] += 1
        # Phase 2: the expensive part for the whole batch; rejected samples go back to phase 1.
        results = gen.complete(proposals)
        if len(results) != len(proposals):
            raise BabblingError(f"{gen.name}.complete returned {len(results)} results for {len(proposals)} proposals")
        still = []
        for i, res in zip(pending, results):
            if isinstance(res, Rejected):
                rejected[res.reason] += 1
                still.append(i)
            else:
                _check_sample(res, fields, i, gen.name)
                samples[i] = res
                if on_sample is not None:
                    on_sample()
        pending = still
    rows = {k: [np.asarray(samples[i][k]) for i in range(start, start + count)] for k in fields}
    arrays = {k: np.stack(v) for k, v in rows.items()}
    arrays["sample_index"] = np.arange(start, start + count, dtype=np.int64)
    meta = {
        "dataset": gen.name,
        "fingerprint": fp,
        "shard": shard_id,
        "start": start,
        "count": count,
        "draws": count + sum(rejected.values()),
        "rejected": dict(sorted(rejected.items())),
        "seconds": time.perf_counter() - t0,
    }
    write_shard(folder, shard_id, arrays, fields, meta)
    return meta


# --- worker processes ----------------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _exit_with_parent(parent: int) -> None:
    """Daemon thread of a worker: exit as soon as the parent run is gone (e.g. killed), instead of finishing work
    nobody will record (the next run redoes that shard)."""
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _init_worker(name: str, gen_cfg: dict, camera_cfg: dict, job: dict) -> None:
    import torch

    from vmtorch.data.babbling import make_generator

    _exit_with_parent(job["parent"])
    torch.set_num_threads(1)
    _WORKER["gen"] = make_generator(name, gen_cfg, camera_cfg)
    _WORKER["job"] = job


def _worker_shard(task: tuple[int, int, int]) -> dict[str, Any]:
    shard_id, start, count = task
    job = _WORKER["job"]
    return generate_shard(
        _WORKER["gen"], Path(job["folder"]), shard_id, start, count, job["seed"], job["fingerprint"], job["max_draws"]
    )


# --- the run ---------------------------------------------------------------------------------------------------


def describe_run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Everything that determines the samples (hashed into the fingerprint), from the composed config."""
    from vmtorch.data.babbling import generator_class

    ds = dict(cfg["dataset"])
    name = ds.pop("name")
    ds.pop("datamodule", None)  # how the data are loaded later does not change them
    cls = generator_class(name)
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "dataset": name,
        "seed": int(cfg["seed"]),
        "shard_size": int(cfg["shard_size"]),
        "setup": cls.describe(ds, dict(cfg.get("camera") or {})),  # generator config (with defaults), robot, camera
    }


def _resolve(cfg: Any) -> dict[str, Any]:
    cfg = plain(cfg)
    for key in ("dataset", "n_samples", "seed", "out_dir"):
        if key not in cfg or cfg[key] is None:
            raise BabblingError(f"babbling config needs {key!r}")
    if not isinstance(cfg["dataset"], Mapping) or "name" not in cfg["dataset"]:
        raise BabblingError("cfg.dataset must be a mapping with a 'name' (one of configs/dataset/*.yaml)")
    cfg.setdefault("workers", 1)
    cfg.setdefault("shard_size", 100)
    cfg.setdefault("max_draws_per_sample", 200)
    cfg.setdefault("overwrite", False)
    cfg.setdefault("max_new_shards", None)
    cfg.setdefault("progress", True)
    cfg.setdefault("camera", {})
    for key in ("n_samples", "shard_size", "workers", "max_draws_per_sample"):
        if int(cfg[key]) != cfg[key] or int(cfg[key]) < 1:
            raise BabblingError(f"{key} must be a positive integer, got {cfg[key]!r}")
    if int(cfg["seed"]) != cfg["seed"] or cfg["seed"] < 0:
        raise BabblingError(f"seed must be a non-negative integer, got {cfg['seed']!r}")
    return cfg


def babble(cfg: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Generate (or resume) a babbling data set.

    Args:
        cfg: composed ``configs/babble.yaml`` (or a plain dict with the same keys): ``dataset`` (a
            ``configs/dataset/*.yaml`` node with ``name``), ``camera`` (``left``/``right`` intrinsics),
            ``n_samples``, ``seed``, ``workers``, ``shard_size``, ``out_dir``, ``overwrite``, ``max_new_shards``
            (stop after writing that many shards, leaving a resumable partial folder), ``max_draws_per_sample``,
            ``progress``.
    Returns:
        ``(metrics, objects)``: metrics are flat numbers for ``metrics.json`` (``samples_per_s_rate`` counts only
        the samples generated by this call); objects hold ``manifest`` and ``out_dir``.
    """
    from vmtorch.data.babbling import generator_class

    cfg = _resolve(cfg)
    name = cfg["dataset"]["name"]
    generator_class(name)  # unknown names fail before anything touches the disk
    desc = describe_run(cfg)
    fp = fingerprint(desc)
    n = int(cfg["n_samples"])
    shard_size = int(cfg["shard_size"])
    folder = Path(cfg["out_dir"]).expanduser().resolve()
    ranges = shard_ranges(n, shard_size)

    if folder.exists() and not folder.is_dir():
        raise BabblingError(f"out_dir {folder} exists and is not a folder")
    folder.mkdir(parents=True, exist_ok=True)
    with _FolderLock(folder):
        return _babble_locked(cfg, name, desc, fp, n, shard_size, folder, ranges)


def _babble_locked(cfg, name, desc, fp, n, shard_size, folder, ranges):
    """The body of :func:`babble`, run while holding the folder lock."""
    from tqdm.auto import tqdm

    from vmtorch.data.babbling import generator_class, make_generator
    from vmtorch.data.shards import read_shard_meta

    _prepare_folder(folder, name, fp, n, bool(cfg["overwrite"]), desc)
    base = {
        **desc,
        "fingerprint": fp,
        "n_samples": n,
        "n_shards": len(ranges),
        "description": (generator_class(name).__doc__ or "").strip().splitlines()[0],
        "fields": {k: f.to_dict() for k, f in generator_class(name).fields.items()},
        "default_io": {"inputs": list(generator_class(name).default_io[0]),
                       "targets": list(generator_class(name).default_io[1])},  # fmt: skip
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    expected = lambda k, s, c: {"dataset": name, "fingerprint": fp, "shard": k, "start": s, "count": c}  # noqa: E731
    done = {k for k, (s, c) in enumerate(ranges) if valid_shard(shard_path(folder, k), expected(k, s, c))}
    todo = [(k, s, c) for k, (s, c) in enumerate(ranges) if k not in done]
    if cfg["max_new_shards"] is not None:
        todo = todo[: int(cfg["max_new_shards"])]
    metas: dict[int, dict] = {}
    for k in done:
        metas[k] = read_shard_meta(shard_path(folder, k))
    _write_progress(folder, base, ranges, metas, status="incomplete")

    t0 = time.perf_counter()
    n_new = sum(c for _, _, c in todo)
    bar = tqdm(total=n_new, desc=f"babble {name}", unit="sample", disable=not cfg["progress"] or n_new == 0)
    workers = min(int(cfg["workers"]), max(len(todo), 1))
    try:
        if todo and workers == 1:
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(1)  # small batched ops: intra-op threads only add overhead (as in the workers)
            gen = make_generator(name, cfg["dataset"], cfg["camera"])
            try:
                for k, s, c in todo:
                    metas[k] = generate_shard(
                        gen, folder, k, s, c, int(cfg["seed"]), fp, int(cfg["max_draws_per_sample"]), bar.update
                    )
                    _write_progress(folder, base, ranges, metas, status="incomplete")
            finally:
                gen.close()
                torch.set_num_threads(threads)
        elif todo:
            job = {"folder": str(folder), "seed": int(cfg["seed"]), "fingerprint": fp,
                   "max_draws": int(cfg["max_draws_per_sample"]), "parent": os.getpid()}  # fmt: skip
            ctx = mp.get_context("spawn")
            init = (name, cfg["dataset"], cfg["camera"], job)
            with ctx.Pool(workers, initializer=_init_worker, initargs=init) as pool:
                for meta in pool.imap_unordered(_worker_shard, todo):
                    metas[meta["shard"]] = meta
                    bar.update(meta["count"])
                    _write_progress(folder, base, ranges, metas, status="incomplete")
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    complete = len(metas) == len(ranges)
    manifest = _write_progress(folder, base, ranges, metas, status="complete" if complete else "incomplete")
    metrics: dict[str, Any] = {
        "n_samples": n,
        "n_samples_written": sum(m["count"] for m in metas.values()),
        "n_samples_new": n_new,
        "n_draws": manifest["draws"],
        "n_rejected": sum(manifest["rejected"].values()),
        "rejected_rate": sum(manifest["rejected"].values()) / max(manifest["draws"], 1),
        "complete": complete,
        "generation_s": elapsed,
        "workers": workers,
    }
    for reason, c in manifest["rejected"].items():
        metrics[f"rejected_{reason}"] = c
    if n_new > 0:
        # wall-clock throughput of this call (including worker start-up and simulator set-up) and the pure
        # sampling rate of one worker (sum of the per-shard generation times)
        metrics["samples_per_s_rate"] = n_new / elapsed
        shard_s = sum(metas[k]["seconds"] for k, _, _ in todo)
        metrics["shard_generation_s"] = shard_s
        metrics["samples_per_worker_s_rate"] = n_new / max(shard_s, 1e-9)
    return metrics, {"manifest": manifest, "out_dir": folder}


class _FolderLock:
    """``out_dir/.babble.lock`` holding the PID of the run writing the folder: a second concurrent run on the same
    folder is refused (a lock left by a killed run, whose PID is gone, is taken over)."""

    def __init__(self, folder: Path):
        self.path = folder / ".babble.lock"

    def __enter__(self):
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                try:
                    pid = int(self.path.read_text().strip() or -1)
                except (OSError, ValueError):
                    pid = -1
                if pid > 0 and _alive(pid):
                    raise BabblingError(
                        f"{self.path.parent} is being written by another babbling run (pid {pid}); wait for it or "
                        f"remove {self.path} if that process is not babbling"
                    ) from None
                self.path.unlink(missing_ok=True)  # stale lock of a killed run
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(str(os.getpid()))
            return self
        raise BabblingError(f"could not take the lock {self.path}")

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _differences(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between an old manifest and a new run description (first 8)."""
    out: list[str] = []
    for k, v in new.items():
        if isinstance(v, Mapping) and isinstance(old.get(k), Mapping):
            out += _differences(old[k], v, f"{prefix}{k}.")
        elif plain(old.get(k)) != plain(v):
            out.append(f"{prefix}{k}")
    return out[:8]


def _prepare_folder(folder: Path, name: str, fp: str, n: int, overwrite: bool, desc: Mapping[str, Any]) -> None:
    """Create ``folder`` or check that it holds the same data set (resumption); delete stray ``*.tmp`` files."""
    shards = sorted(folder.glob("shard_*.npz"))
    has_manifest = (folder / MANIFEST).is_file()
    if overwrite:
        for p in [*shards, *folder.glob("*.tmp"), folder / MANIFEST]:
            if p.exists():
                p.unlink()
        return
    if has_manifest:
        try:
            old = read_manifest(folder, require_complete=False)
        except ManifestError as err:
            raise BabblingError(f"out_dir {folder} holds an unreadable manifest ({err}); use overwrite=true") from err
        if old.get("dataset") != name or old.get("fingerprint") != fp:
            diff = _differences(old, desc)
            raise BabblingError(
                f"out_dir {folder} holds babbling data of another configuration (dataset {old.get('dataset')!r}, "
                f"seed {old.get('seed')} vs {name!r}, seed {desc['seed']}; differing: {', '.join(diff) or '?'}); "
                "choose another out_dir or pass overwrite=true"
            )
        if int(old.get("n_samples", -1)) != n:
            raise BabblingError(
                f"out_dir {folder} was started with n_samples={old.get('n_samples')}, now n_samples={n}; "
                "choose another out_dir or pass overwrite=true"
            )
    elif shards:
        raise BabblingError(f"out_dir {folder} has shard files but no {MANIFEST}; refusing to mix; use overwrite=true")
    for p in folder.glob("*.tmp"):  # half-written shard of an interrupted run
        p.unlink()


def _write_progress(folder: Path, base: dict, ranges: list, metas: Mapping[int, dict], status: str) -> dict:
    shards = []
    rejected: Counter[str] = Counter()
    draws = 0
    for k, (s, c) in enumerate(ranges):
        m = metas.get(k)
        entry = {"file": shard_path(folder, k).name, "start": s, "count": c, "done": m is not None}
        if m is not None:
            entry["rejected"] = m["rejected"]
            entry["draws"] = m["draws"]
            rejected.update(m["rejected"])
            draws += m["draws"]
        shards.append(entry)
    manifest = {
        **base,
        "status": status,
        "shards": shards,
        "n_samples_done": sum(metas[k]["count"] for k in metas),
        "draws": draws,
        "rejected": dict(sorted(rejected.items())),
        "rejected_reasons": "draws rejected by the generator and redrawn (never dropped silently), by reason",
    }
    write_manifest(folder, manifest)
    return manifest
