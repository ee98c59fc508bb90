"""Shards and manifest of a babbling data set.

A babbling folder holds fixed-size shards plus one ``manifest.json``::

    out_dir/
      manifest.json
      shard_00000.npz      samples [0, shard_size)
      shard_00001.npz      samples [shard_size, 2 shard_size)
      ...

Each shard is a plain ``.npz`` (loadable with ``allow_pickle=False``) with one array per field, ``sample_index``
(int64, the global index of every sample, so duplicates are detectable) and ``__meta__``: a JSON string holding
the dataset name, the fingerprint of the generating configuration, the sample range and the rejected-draw counts
of that shard. A shard is written to ``*.tmp`` first and renamed, so a shard file is either complete or absent;
an interrupted run leaves at most stray ``*.tmp`` files, which the next run deletes.

Sample ``i`` is drawn with its own random generator seeded by ``(seed, i)`` (:func:`sample_rng`), so the content
of a shard depends only on the configuration and the shard index, never on the number of workers or on the order
in which shards were written. That is what makes resumption safe: a re-run only generates the shards that are
missing and the result is identical to an uninterrupted run.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from vmtorch.utils.config import plain

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "Field",
    "ShardError",
    "ManifestError",
    "sample_rng",
    "fingerprint",
    "shard_path",
    "shard_ranges",
    "write_shard",
    "read_shard",
    "read_shard_meta",
    "valid_shard",
    "write_manifest",
    "read_manifest",
    "load_arrays",
]

FORMAT = "vmtorch-babbling"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
_SHARD_RE = re.compile(r"^shard_(\d{5})\.npz$")


class ShardError(RuntimeError):
    """A shard file is missing, partial, corrupt or holds other samples than expected."""


class ManifestError(RuntimeError):
    """A manifest is missing, incomplete, of another format/version or disagrees with the shards."""


@dataclass(frozen=True)
class Field:
    """One per-sample array of a data set.

    Attributes:
        shape: per-sample shape, e.g. ``(4,)``.
        unit: physical unit (``rad``, ``m``, ``px``, ``1`` for flags/counts, ``px^2``...).
        description: what the numbers are, including their order (e.g. ``neck_pitch, ...``).
        dtype: numpy dtype name of the stored array.
        allow_nan: NaN is allowed (only where documented, e.g. pixels of a camera that did not see the ball);
            inf never is.
    """

    shape: tuple[int, ...]
    unit: str
    description: str
    dtype: str = "float32"
    allow_nan: bool = False

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["shape"] = list(self.shape)
        return d


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """Random generator of sample ``index`` of a data set seeded with ``seed`` (independent streams).

    ``SeedSequence([seed, index])`` gives statistically independent streams for different indices, so the
    samples do not depend on how the work is split between workers.
    """
    if int(seed) < 0 or int(index) < 0:
        raise ValueError(f"seed and index must be non-negative, got seed={seed}, index={index}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def fingerprint(description: Mapping[str, Any]) -> str:
    """SHA-256 (16 hex digits) of a JSON-able description of everything that determines the samples."""
    text = json.dumps(plain(description), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def shard_path(folder: str | Path, shard_id: int) -> Path:
    return Path(folder) / f"shard_{int(shard_id):05d}.npz"


def shard_ranges(n_samples: int, shard_size: int) -> list[tuple[int, int]]:
    """``[(start, count), ...]`` of the shards of a data set: all full except possibly the last."""
    if int(n_samples) < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    if int(shard_size) < 1:
        raise ValueError(f"shard_size must be >= 1, got {shard_size}")
    return [(s, min(shard_size, n_samples - s)) for s in range(0, n_samples, shard_size)]


def _check_arrays(arrays: Mapping[str, np.ndarray], fields: Mapping[str, Field], count: int, where: str) -> None:
    missing = set(fields) - set(arrays)
    if missing:
        raise ShardError(f"{where}: missing fields {sorted(missing)}")
    for name, spec in fields.items():
        a = np.asarray(arrays[name])
        if a.shape != (count, *spec.shape):
            raise ShardError(f"{where}: field {name!r} has shape {a.shape}, expected {(count, *spec.shape)}")
        if np.issubdtype(a.dtype, np.floating):
            bad = np.isinf(a) if spec.allow_nan else ~np.isfinite(a)
            if bad.any():
                rows = np.unique(np.nonzero(bad.reshape(count, -1))[0])[:5].tolist()
                raise ShardError(f"{where}: field {name!r} has non-finite values (samples {rows}...)")


def write_shard(
    folder: str | Path,
    shard_id: int,
    arrays: Mapping[str, np.ndarray],
    fields: Mapping[str, Field],
    meta: Mapping[str, Any],
) -> Path:
    """Validate and atomically write one shard (``*.tmp`` then rename).

    Args:
        arrays: field name -> (count, *field.shape) array, plus ``sample_index`` (count,).
        meta: JSON-able; must contain ``start`` and ``count``.
    """
    count = int(meta["count"])
    where = f"shard {shard_id}"
    _check_arrays(arrays, fields, count, where)
    index = np.asarray(arrays["sample_index"], dtype=np.int64)
    expected = np.arange(int(meta["start"]), int(meta["start"]) + count)
    if not np.array_equal(index, expected):
        raise ShardError(f"{where}: sample_index is not the contiguous range starting at {meta['start']}")
    out = {name: np.asarray(arrays[name], dtype=spec.dtype) for name, spec in fields.items()}
    out["sample_index"] = index
    out["__meta__"] = np.array(json.dumps(plain(meta), sort_keys=True))
    path = shard_path(folder, shard_id)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **out)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def read_shard_meta(path: str | Path) -> dict[str, Any]:
    """The ``__meta__`` dict of a shard (raises :class:`ShardError` if the file is unreadable)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["__meta__"]))
    except Exception as err:  # zipfile.BadZipFile, truncated file, no __meta__ ...
        raise ShardError(f"{path} is not a readable shard ({type(err).__name__}: {err})") from err


def read_shard(path: str | Path, fields: Mapping[str, Field]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Load one shard and validate it against ``fields``; returns ``(arrays, meta)``."""
    path = Path(path)
    if not path.is_file():
        raise ShardError(f"shard file missing: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
    except Exception as err:
        raise ShardError(f"{path} is not a readable shard ({type(err).__name__}: {err})") from err
    if "sample_index" not in arrays:
        raise ShardError(f"{path}: no sample_index array")
    _check_arrays(arrays, fields, int(meta["count"]), str(path))
    return arrays, meta


def valid_shard(path: Path, expected: Mapping[str, Any]) -> bool:
    """True if ``path`` is a complete shard whose meta has the ``expected`` key/values (used by resumption)."""
    if not path.is_file():
        return False
    try:
        meta = read_shard_meta(path)
    except ShardError:
        return False
    return all(meta.get(k) == v for k, v in expected.items())


def write_manifest(folder: str | Path, manifest: Mapping[str, Any]) -> Path:
    """Atomically write ``manifest.json``."""
    path = Path(folder) / MANIFEST
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(plain(manifest), indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


def read_manifest(folder: str | Path, require_complete: bool = True) -> dict[str, Any]:
    """Read and check the manifest of a babbling folder.

    Raises:
        ManifestError: folder or manifest missing, other format or version, or (``require_complete``) the run
            that wrote it did not finish.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ManifestError(f"babbling folder not found: {folder}")
    path = folder / MANIFEST
    if not path.is_file():
        raise ManifestError(f"{folder} has no {MANIFEST}: not a babbling folder, or generation never started")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ManifestError(f"{path} is not valid JSON: {err}") from err
    if manifest.get("format") != FORMAT:
        raise ManifestError(f"{path} is not a {FORMAT} manifest (format={manifest.get('format')!r})")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ManifestError(
            f"{path} has format_version {manifest.get('format_version')}, this vmtorch reads {FORMAT_VERSION}"
        )
    if require_complete and manifest.get("status") != "complete":
        done = sum(1 for s in manifest.get("shards", []) if s.get("done"))
        raise ManifestError(
            f"{folder} is a partial babbling folder (status={manifest.get('status')!r}, {done} of "
            f"{manifest.get('n_shards')} shards done): re-run scripts/babble.py with the same out_dir to resume"
        )
    return manifest


def fields_from_manifest(manifest: Mapping[str, Any]) -> dict[str, Field]:
    return {
        name: Field(
            shape=tuple(d["shape"]),
            unit=d["unit"],
            description=d["description"],
            dtype=d["dtype"],
            allow_nan=bool(d.get("allow_nan", False)),
        )
        for name, d in manifest["fields"].items()
    }


def load_arrays(folder: str | Path, names: Sequence[str] | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Load a complete babbling folder into memory, validating manifest and shards against each other.

    Args:
        names: fields to return (default all).
    Returns:
        ``(arrays, manifest)`` with arrays[name] of shape (n_samples, *shape), rows in sample-index order, plus
        ``arrays["sample_index"]`` (n_samples,).
    Raises:
        ManifestError / ShardError with a message naming the problem (missing/partial shard, shard of another
        data set, duplicate or missing sample indices, wrong shapes, non-finite values).
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    fields = fields_from_manifest(manifest)
    names = list(fields) if names is None else list(names)
    unknown = [n for n in names if n not in fields]
    if unknown:
        raise KeyError(f"{folder}: unknown fields {unknown}; the data set {manifest['dataset']!r} has {list(fields)}")
    n = int(manifest["n_samples"])
    ranges = shard_ranges(n, int(manifest["shard_size"]))
    if len(manifest["shards"]) != len(ranges):
        raise ManifestError(f"{folder}: manifest lists {len(manifest['shards'])} shards, expected {len(ranges)}")
    on_disk = sorted(p.name for p in folder.iterdir() if _SHARD_RE.match(p.name))
    extra = set(on_disk) - {s["file"] for s in manifest["shards"]}
    if extra:
        raise ManifestError(f"{folder}: shard files not in the manifest: {sorted(extra)[:5]}")
    parts: dict[str, list[np.ndarray]] = {k: [] for k in [*names, "sample_index"]}
    seen = np.zeros(n, dtype=np.int64)
    for entry, (start, count) in zip(manifest["shards"], ranges):
        path = folder / entry["file"]
        if not path.is_file():
            raise ShardError(f"{folder}: shard {entry['file']} listed in the manifest is missing")
        arrays, meta = read_shard(path, fields)
        if meta.get("fingerprint") != manifest["fingerprint"] or meta.get("dataset") != manifest["dataset"]:
            raise ManifestError(f"{path} belongs to another data set/configuration than {folder / MANIFEST}")
        if (meta["start"], meta["count"]) != (start, count):
            raise ManifestError(
                f"{path} holds samples [{meta['start']}, +{meta['count']}), expected [{start}, +{count})"
            )
        idx = arrays["sample_index"]
        if idx.min() < 0 or idx.max() >= n:
            raise ShardError(f"{path}: sample_index outside [0, {n})")
        np.add.at(seen, idx, 1)
        for k in parts:
            parts[k].append(arrays[k])
    if (seen != 1).any():
        dup = np.nonzero(seen > 1)[0][:5].tolist()
        miss = np.nonzero(seen == 0)[0][:5].tolist()
        raise ShardError(f"{folder}: sample indices not unique/complete (duplicates {dup}, missing {miss})")
    return {k: np.concatenate(v, axis=0) for k, v in parts.items()}, manifest
