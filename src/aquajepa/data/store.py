"""Zarr v3 episode store: one group per episode, a JSON manifest, crash-safe writes.

Layout of a store directory::

    PATH/
      zarr.json          root group; attrs: format, schema_version
      manifest.json      splits, generating config and its hash, package version, episodes
      .lock              the writer lock (flock) and who holds it: pid, host, command
      episodes/<id>/     one finished episode (a Zarr group; see ``schema``)
      .staging/<...>/    episodes being written; never read, removed on the next open for writing

One process writes a store at a time: :meth:`EpisodeStore.create` takes an exclusive ``flock`` on
``.lock`` (released when the store is closed or garbage-collected, and by the kernel when the
process exits or is killed); a second writer gets :class:`StoreBusy` naming the holder.
An episode is written into ``.staging`` and renamed into ``episodes/`` only after every array
and its checksum are on disk, so a killed writer never leaves a visible partial episode.
An episode counts as present only when complete (see :func:`episode_incompleteness`): its group
records a checksum for every array, and every one of those arrays is on disk. A directory in
``episodes/`` that is not complete (left by an older version whose writers could race) is never
read; the next collect or import rewrites it.
Only the process that owns the run (the collector's parent, the importer) writes the manifest,
always through a temporary file and an atomic rename.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import hashlib
import json
import math
import os
import shutil
import socket
import sys
import threading
import uuid
import weakref
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.atomic import atomic_write_json
from aquajepa.data.schema import (
    CONTROL_DT,
    DEFAULT_STAMP_TOLERANCE,
    MODEL_ARRAYS,
    PRIVILEGED_FIELDS,
    SCHEMA_VERSION,
    STREAMS,
    Episode,
    episode_attrs_to_json,
    validate_episode,
)

STORE_FORMAT = "aquajepa-episodes"
SPLITS = ("train", "val", "test")
MANIFEST_NAME = "manifest.json"
LOCK_NAME = ".lock"
TIME_CHUNK_IMAGES = 32   # ticks per chunk for camera/sonar (about 1.2-1.6 MB raw at 96x128)
TIME_CHUNK_VECTORS = 1024  # ticks per chunk for small per-tick vectors (one chunk per episode)


class StoreError(ValueError):
    """The store is missing, inconsistent, or was written by another schema version."""


class SchemaVersionError(StoreError):
    """The store or an episode was written with a schema version this package does not read."""


class EpisodeReadError(StoreError):
    """An episode's arrays could not be read back intact (corrupted, truncated or missing chunks)."""


class StoreBusy(StoreError):
    """Another process is writing the store (it holds ``PATH/.lock``)."""


class IncompleteStoreError(StoreError):
    """Planned episodes of the store are missing or incomplete (the message names them)."""


def episode_incompleteness(episode_dir: Path) -> str | None:
    """Why ``episode_dir`` is not a complete episode, or None when it is.

    Complete: the group's ``zarr.json`` holds the checksums (written last) and every array they
    name, including ``time`` and the model arrays, has its own metadata on disk. A group without
    its arrays (its staging directory removed by a concurrent writer of an older version) is not.
    Damaged chunks are found by the checksums when the arrays are read.
    """
    meta = episode_dir / "zarr.json"
    if not meta.is_file():
        return "not stored"
    try:
        attrs = json.loads(meta.read_text()).get("attributes", {})
    except (OSError, json.JSONDecodeError, AttributeError) as exc:
        return f"unreadable group metadata ({exc})"
    checksums = attrs.get("checksums") if isinstance(attrs, dict) else None
    if not isinstance(checksums, dict):
        return "no checksums (incomplete write)"
    missing = [name for name in ("time", *MODEL_ARRAYS) if name not in checksums]
    missing += [name for name in checksums if not (episode_dir / name / "zarr.json").is_file()]
    if missing:
        shown = ", ".join(missing[:4]) + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
        return f"arrays missing on disk: {shown}"
    return None


def _lock_holder_text() -> str:
    """Who holds the writer lock, for the message a second writer gets: pid, host, command line."""
    argv = sys.argv or [""]
    program = "python -c" if argv[0] in ("-c", "") else Path(argv[0]).name
    command = " ".join([program, *argv[1:]])
    return f"pid {os.getpid()} on {socket.gethostname()}: {command[:200]}"


class _WriterLock:
    """An exclusive ``flock`` on ``ROOT/.lock``, shared by every store object of this process on ROOT."""

    _held: dict[Path, _WriterLock] = {}
    _guard = threading.Lock()

    def __init__(self, key: Path, fd: int):
        self.key, self.fd, self.refs = key, fd, 1

    @classmethod
    def acquire(cls, root: Path) -> _WriterLock:
        key = root.resolve()
        with cls._guard:
            held = cls._held.get(key)
            if held is not None:
                held.refs += 1
                return held
            fd = os.open(key / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "holder unknown"
                os.close(fd)
                raise StoreBusy(f"{root}: being written by another process ({holder}); wait for it to "
                                "finish or use another --out") from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, (_lock_holder_text() + "\n").encode(), 0)
            cls._held[key] = lock = cls(key, fd)
            return lock

    def release(self) -> None:
        with self._guard:
            self.refs -= 1
            if self.refs == 0:
                self._held.pop(self.key, None)
                os.close(self.fd)  # closing the only descriptor drops the flock


def config_hash(config: Mapping[str, Any]) -> str:
    """SHA-256 (hex, first 16 chars) of the canonical JSON of ``config``."""
    canonical = json.dumps(episode_attrs_to_json(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def split_counts(num_episodes: int) -> dict[str, int]:
    """Episodes per split by the 80/10/10 rule (half rounds up): 150 -> 120/15/15.

    With 3 or more episodes val and test get at least one each, so small runs can still select
    checkpoints and report held-out numbers.
    """
    if num_episodes < 0:
        raise ValueError(f"num_episodes must be >= 0, got {num_episodes}")
    held = math.floor(0.1 * num_episodes + 0.5)
    if num_episodes >= 3:
        held = max(held, 1)
    return {"train": num_episodes - 2 * held, "val": held, "test": held}


def assign_splits(episode_ids: Sequence[str], seed: int) -> dict[str, list[str]]:
    """Assign whole episodes to train/val/test by a seeded permutation (counts from ``split_counts``)."""
    ids = list(episode_ids)
    if len(set(ids)) != len(ids):
        raise ValueError("episode ids must be unique")
    order = np.random.default_rng(seed).permutation(len(ids))
    counts = split_counts(len(ids))
    out, start = {}, 0
    for split in SPLITS:
        out[split] = sorted(ids[i] for i in order[start:start + counts[split]])
        start += counts[split]
    return out


def _checksum(arr: np.ndarray) -> str:
    return f"{zlib.crc32(np.ascontiguousarray(arr).view(np.uint8).reshape(-1)):08x}"


def _compressor(dtype: np.dtype):
    from zarr.codecs import BloscCodec

    # Byte shuffle helps multi-byte numbers; for uint8/bool it is a no-op, so skip it.
    shuffle = "shuffle" if np.dtype(dtype).itemsize > 1 else "noshuffle"
    return BloscCodec(cname="zstd", clevel=3, shuffle=shuffle, typesize=np.dtype(dtype).itemsize)


def _time_chunks(arr: np.ndarray) -> tuple[int, ...]:
    along = TIME_CHUNK_IMAGES if arr.ndim >= 3 else TIME_CHUNK_VECTORS
    return (max(1, min(along, arr.shape[0])), *arr.shape[1:])


def _write_json_atomic(path: Path, payload: Mapping[str, Any]) -> None:
    atomic_write_json(path, payload, indent=1, sort_keys=True)


class EpisodeStore:
    """A directory of episodes. Open with :meth:`create` (new or matching config) or :meth:`open`."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.episodes_dir = self.path / "episodes"
        self.staging_dir = self.path / ".staging"
        self._release_lock: Callable[[], None] | None = None

    def _lock_for_writing(self) -> None:
        """Take the store's writer lock until :meth:`close` (or this object is collected)."""
        lock = _WriterLock.acquire(self.path)
        self._release_lock = weakref.finalize(self, lock.release)

    def close(self) -> None:
        """Release the writer lock taken by :meth:`create`, removing an empty staging directory first
        (a no-op for a store opened for reading)."""
        if self._release_lock is not None:
            with contextlib.suppress(OSError):  # only if empty
                self.staging_dir.rmdir()
            self._release_lock()
            self._release_lock = None

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- opening
    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> EpisodeStore:
        """Open an existing store for reading; checks format and schema version."""
        store = cls(path)
        if not (store.path / MANIFEST_NAME).is_file():
            raise StoreError(f"{store.path}: not an aquajepa episode store (no {MANIFEST_NAME})")
        manifest = store.manifest
        if manifest.get("format") != STORE_FORMAT:
            raise StoreError(f"{store.path}: manifest format {manifest.get('format')!r} is not {STORE_FORMAT!r}")
        version = manifest.get("schema_version")
        if version != SCHEMA_VERSION:
            raise SchemaVersionError(f"{store.path}: store has schema version {version}, this aquajepa reads "
                                     f"version {SCHEMA_VERSION}; re-collect or convert the dataset")
        return store

    @classmethod
    def create(cls, path: str | os.PathLike[str], config: Mapping[str, Any],
               splits: Mapping[str, Sequence[str]]) -> EpisodeStore:
        """Create a store, or reopen one made with the same config (same hash) to resume it.

        ``splits`` maps train/val/test to planned episode ids. The returned store holds the writer
        lock (use it as a context manager, or :meth:`close` it); raises :class:`StoreBusy` naming
        the holder when another process is writing the store. Leftover staging directories of an
        interrupted run are removed.
        """
        store = cls(path)
        digest = config_hash(config)
        if not (store.path / MANIFEST_NAME).exists():
            if store.path.exists() and any(p.name != LOCK_NAME for p in store.path.iterdir()):
                raise StoreError(f"{store.path}: exists, is not empty and is not an episode store")
            _check_splits(splits)
        else:
            cls.open(path)  # format and version first: no lock file is left in a folder that is refused
        store.path.mkdir(parents=True, exist_ok=True)
        store._lock_for_writing()
        try:
            store._create_locked(config, digest, splits)
        except BaseException:
            store.close()
            raise
        return store

    def _create_locked(self, config: Mapping[str, Any], digest: str, splits: Mapping[str, Sequence[str]]) -> None:
        from aquajepa import __version__

        if (self.path / MANIFEST_NAME).exists():  # checked again: another creator may have finished first
            self.open(self.path)
            if self.manifest.get("config_hash") != digest:
                raise StoreError(f"{self.path}: existing store was generated with config hash "
                                 f"{self.manifest.get('config_hash')}, this run has {digest}; "
                                 "use another --out or the original settings")
            self.clean_staging()
            return
        import zarr

        self.episodes_dir.mkdir(parents=True, exist_ok=True)
        zarr.open_group(store=str(self.path), mode="a", zarr_format=3).attrs.update(
            {"format": STORE_FORMAT, "schema_version": SCHEMA_VERSION})
        self.write_manifest({
            "format": STORE_FORMAT,
            "schema_version": SCHEMA_VERSION,
            "package_version": __version__,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "config": episode_attrs_to_json(config),
            "config_hash": digest,
            "splits": {s: list(splits.get(s, [])) for s in SPLITS},
            "episodes": {},
            "rejections": [],
        })

    # ---------------------------------------------------------------- manifest
    @property
    def manifest(self) -> dict[str, Any]:
        try:
            return json.loads((self.path / MANIFEST_NAME).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StoreError(f"{self.path / MANIFEST_NAME}: unreadable manifest ({exc})") from exc

    def write_manifest(self, manifest: Mapping[str, Any]) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.path / MANIFEST_NAME, manifest)

    def split_of(self, episode_id: str) -> str | None:
        for split, ids in self.manifest["splits"].items():
            if episode_id in ids:
                return split
        return None

    def extend_splits(self, additions: Mapping[str, Sequence[str]]) -> None:
        """Plan more episodes (e.g. another import run); an id already planned must keep its split."""
        manifest = self.manifest
        merged = {s: list(manifest["splits"].get(s, [])) for s in SPLITS}
        for split, ids in additions.items():
            for eid in ids:
                current = self.split_of(eid)
                if current not in (None, split):
                    raise StoreError(f"{self.path}: episode {eid!r} is already planned in {current}, not {split}")
                if current is None:
                    merged[split].append(eid)
        _check_splits(merged)
        manifest["splits"] = merged
        self.write_manifest(manifest)

    def sync_manifest(self, rejections: Iterable[Mapping[str, Any]] = ()) -> dict[str, Any]:
        """Record every finished episode (and new rejections) in the manifest; returns it."""
        manifest = self.manifest
        episodes = {}
        for eid in self.finished_ids():
            prior = manifest["episodes"].get(eid)
            episodes[eid] = prior if prior else self._summary(eid)
        manifest["episodes"] = episodes
        manifest["rejections"] = list(manifest.get("rejections", [])) + [dict(r) for r in rejections]
        self.write_manifest(manifest)
        return manifest

    def _summary(self, episode_id: str) -> dict[str, Any]:
        attrs = self.episode_attrs(episode_id)
        return {"split": self.split_of(episode_id), "num_ticks": attrs["num_ticks"],
                "duration": attrs["duration"], "source": attrs.get("source", "unknown")}

    # ----------------------------------------------------------------- listing
    def _stored_dirs(self) -> list[Path]:
        if not self.episodes_dir.is_dir():
            return []
        return sorted(p for p in self.episodes_dir.iterdir() if p.is_dir() and not p.name.startswith("."))

    def finished_ids(self) -> list[str]:
        """Ids of complete episodes (see :func:`episode_incompleteness`), sorted."""
        return [p.name for p in self._stored_dirs() if episode_incompleteness(p) is None]

    def broken_episodes(self) -> dict[str, str]:
        """Episode directories that are not complete episodes: id -> what is wrong."""
        found = {p.name: episode_incompleteness(p) for p in self._stored_dirs()}
        return {eid: problem for eid, problem in found.items() if problem is not None}

    def has_episode(self, episode_id: str) -> bool:
        """True when ``episode_id`` is stored complete (a group without its arrays is not)."""
        return episode_incompleteness(self.episodes_dir / episode_id) is None

    def missing_planned(self) -> dict[str, str]:
        """Planned episodes that are not stored complete: id -> "split: what is wrong"."""
        manifest = self.manifest
        return {eid: f"{split}: {problem}" for split in SPLITS for eid in manifest["splits"].get(split, [])
                if (problem := episode_incompleteness(self.episodes_dir / eid)) is not None}

    def require_complete(self) -> None:
        """Raise :class:`IncompleteStoreError` naming every planned episode that is missing or incomplete."""
        missing = self.missing_planned()
        if missing:
            shown = "; ".join(f"{eid} ({why})" for eid, why in list(missing.items())[:5])
            more = f"; and {len(missing) - 5} more" if len(missing) > 5 else ""
            raise IncompleteStoreError(
                f"{self.path}: {len(missing)} planned episode(s) missing or incomplete: {shown}{more}; "
                "rerun the collect (or import) with the same settings to complete the store")

    def episode_ids(self, split: str | None = None) -> list[str]:
        """Finished episodes of ``split`` (all splits when None), in manifest order."""
        manifest = self.manifest
        if split is None:
            planned = [e for s in SPLITS for e in manifest["splits"].get(s, [])]
        elif split in SPLITS:
            planned = list(manifest["splits"].get(split, []))
        else:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        return [e for e in planned if self.has_episode(e)]

    def clean_staging(self) -> list[str]:
        """Remove partial episodes left by an interrupted writer; returns their directory names."""
        if not self.staging_dir.is_dir():
            return []
        removed = sorted(p.name for p in self.staging_dir.iterdir())
        shutil.rmtree(self.staging_dir)
        return removed

    # ----------------------------------------------------------------- writing
    def write_episode(self, episode: Episode) -> Path:
        """Validate (fail-closed) and write ``episode``; visible only once complete.

        Raises :class:`~aquajepa.data.schema.EpisodeRejected` (nothing written) when the episode
        breaks the schema and ``FileExistsError`` if the id is already stored complete; an
        incomplete directory of that id (see :meth:`broken_episodes`) is replaced.
        """
        import zarr

        validate_episode(episode)
        eid = episode.episode_id
        if not eid or "/" in eid or eid.startswith("."):
            raise ValueError(f"invalid episode_id {eid!r}")
        final = self.episodes_dir / eid
        if self.has_episode(eid):
            raise FileExistsError(f"{self.path}: episode {eid!r} already stored")
        self.staging_dir.mkdir(parents=True, exist_ok=True)
        staging = self.staging_dir / f"{eid}.{os.getpid()}.{uuid.uuid4().hex[:8]}"
        try:
            group = zarr.open_group(store=str(staging), mode="w", zarr_format=3)
            checksums = {}
            for name, arr in episode.arrays().items():
                arr = np.ascontiguousarray(arr)
                parent, _, leaf = name.rpartition("/")
                target = group.require_group(parent) if parent else group
                zarr_arr = target.create_array(leaf, shape=arr.shape, dtype=arr.dtype, chunks=_time_chunks(arr),
                                               compressors=[_compressor(arr.dtype)], fill_value=0)
                zarr_arr[...] = arr
                checksums[name] = _checksum(arr)
            attrs = episode_attrs_to_json(episode.attrs)
            attrs.update({
                "schema_version": SCHEMA_VERSION,
                "num_ticks": episode.num_ticks,
                "duration": episode.duration,
                "control_dt": episode.control_dt,
                "stamp_tolerance": episode.stamp_tolerance,
                "image_shape": list(episode.camera.shape[1:3]),
                "sonar_shape": list(episode.sonar.shape[1:3]),
                "has_privileged": episode.privileged is not None,
                "checksums": checksums,
            })
            group.attrs.update(attrs)  # last: a group without checksums is never renamed into place
            problem = episode_incompleteness(staging)
            if problem is not None:  # its staging directory was removed under it
                raise EpisodeReadError(f"episode {eid!r}: staging copy lost while writing ({problem}); "
                                       "is another process writing this store?")
            self.episodes_dir.mkdir(parents=True, exist_ok=True)
            if final.exists():  # an incomplete episode (older version): replaced, never read
                discarded = self.staging_dir / f"{eid}.incomplete.{os.getpid()}.{uuid.uuid4().hex[:8]}"
                os.rename(final, discarded)
                shutil.rmtree(discarded, ignore_errors=True)
            os.rename(staging, final)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return final

    # ----------------------------------------------------------------- reading
    def _group(self, episode_id: str):
        import zarr

        problem = episode_incompleteness(self.episodes_dir / episode_id)
        if problem == "not stored":
            raise StoreError(f"{self.path}: no finished episode {episode_id!r}")
        if problem is not None:
            raise EpisodeReadError(f"episode {episode_id!r} in {self.path} is incomplete: {problem}")
        try:
            return zarr.open_group(store=str(self.episodes_dir / episode_id), mode="r", zarr_format=3)
        except Exception as exc:  # zarr raises several types for broken metadata
            raise EpisodeReadError(f"episode {episode_id!r}: unreadable group metadata ({exc})") from exc

    def episode_attrs(self, episode_id: str) -> dict[str, Any]:
        attrs = dict(self._group(episode_id).attrs)
        version = attrs.get("schema_version")
        if version != SCHEMA_VERSION:
            raise SchemaVersionError(f"episode {episode_id!r} in {self.path} has schema version {version}, "
                                     f"this aquajepa reads version {SCHEMA_VERSION}")
        if "checksums" not in attrs:
            raise EpisodeReadError(f"episode {episode_id!r}: no checksums (incomplete write)")
        return attrs

    def read_arrays(self, episode_id: str, names: Iterable[str], verify: bool = True) -> dict[str, np.ndarray]:
        """Read the named arrays (``camera``, ``stamps/dvl``, ...) of one episode.

        With ``verify`` every array's CRC-32 is compared with the one recorded at write time, so a
        truncated, corrupted or deleted chunk raises :class:`EpisodeReadError` naming the episode.
        """
        attrs = self.episode_attrs(episode_id)
        group = self._group(episode_id)
        out = {}
        for name in names:
            if name not in attrs["checksums"]:
                raise EpisodeReadError(f"episode {episode_id!r}: missing array {name!r}")
            try:
                arr = np.asarray(group[name][...])
            except Exception as exc:
                raise EpisodeReadError(f"episode {episode_id!r}: array {name!r} could not be decoded "
                                       f"({type(exc).__name__}: {exc})") from exc
            if verify and _checksum(arr) != attrs["checksums"][name]:
                raise EpisodeReadError(f"episode {episode_id!r}: array {name!r} fails its checksum "
                                       "(corrupted, truncated or missing chunk)")
            out[name] = arr
        return out

    def read_episode(self, episode_id: str, verify: bool = True) -> Episode:
        """Read one full episode back (bit-identical to what was written)."""
        attrs = self.episode_attrs(episode_id)
        arrays = self.read_arrays(episode_id, attrs["checksums"].keys(), verify=verify)
        privileged = {k: arrays[f"privileged/{k}"] for k in PRIVILEGED_FIELDS if f"privileged/{k}" in arrays}
        reserved = {"schema_version", "num_ticks", "duration", "control_dt", "stamp_tolerance", "image_shape",
                    "sonar_shape", "has_privileged", "checksums"}
        return Episode(
            time=arrays["time"],
            stamps={s: arrays[f"stamps/{s}"] for s in STREAMS if f"stamps/{s}" in arrays},
            **{name: arrays[name] for name in MODEL_ARRAYS},
            privileged=privileged if attrs.get("has_privileged") else None,
            attrs={k: v for k, v in attrs.items() if k not in reserved},
            control_dt=float(attrs.get("control_dt", CONTROL_DT)),
            stamp_tolerance=float(attrs.get("stamp_tolerance", DEFAULT_STAMP_TOLERANCE)),
        )

    # -------------------------------------------------------------- inspection
    def validate(self) -> list[str]:
        """Check every episode and the manifest; returns a list of problems (empty when valid)."""
        problems = []
        manifest = self.manifest
        planned = [e for s in SPLITS for e in manifest["splits"].get(s, [])]
        seen: dict[str, str] = {}
        for split in SPLITS:
            for eid in manifest["splits"].get(split, []):
                if eid in seen:
                    problems.append(f"episode {eid!r} is in both {seen[eid]} and {split}")
                seen[eid] = split
        broken = self.broken_episodes()
        for eid in planned:
            if eid in broken:
                problems.append(f"episode {eid!r} ({seen[eid]}) is incomplete: {broken[eid]}; rerun the collect "
                                "(or import) with the same settings to rewrite it")
            elif not self.has_episode(eid):
                problems.append(f"episode {eid!r} ({seen[eid]}) is planned but not stored")
        for eid in sorted(set(broken) - set(planned)):
            problems.append(f"episode {eid!r} is incomplete and in no split: {broken[eid]}")
        for eid in self.finished_ids():
            if eid not in seen:
                problems.append(f"episode {eid!r} is stored but in no split")
            try:
                validate_episode(self.read_episode(eid))
            except StoreError as exc:
                problems.append(str(exc))
            except ValueError as exc:  # EpisodeRejected
                problems.append(f"episode {eid!r}: {exc}")
        if self.staging_dir.is_dir() and any(self.staging_dir.iterdir()):
            problems.append(f"{self.staging_dir} holds partial episodes of an interrupted run")
        return problems

    def summary(self) -> dict[str, Any]:
        """Counts, durations and per-split statistics (frames, hours, command and velocity stats)."""
        manifest = self.manifest
        out: dict[str, Any] = {"path": str(self.path), "schema_version": manifest["schema_version"],
                               "package_version": manifest.get("package_version"),
                               "config_hash": manifest.get("config_hash"), "splits": {}}
        for split in SPLITS:
            planned = manifest["splits"].get(split, [])
            ids = self.episode_ids(split)
            ticks, durations, cmd_abs, speeds, dvl_valid = 0, [], [], [], []
            for eid in ids:
                attrs = self.episode_attrs(eid)
                arrays = self.read_arrays(eid, ["commands", "proprio", "dvl_valid"], verify=False)
                ticks += attrs["num_ticks"]
                durations.append(attrs["duration"])
                cmd_abs.append(np.abs(arrays["commands"]).mean(axis=0))
                valid = arrays["dvl_valid"]
                dvl_valid.append(valid.mean())
                if valid.any():
                    speeds.append(np.linalg.norm(arrays["proprio"][valid, 0:3], axis=1).mean())
            out["splits"][split] = {
                "episodes": len(ids), "planned": len(planned), "ticks": ticks,
                "duration_s": float(np.sum(durations)) if durations else 0.0,
                "mean_episode_s": float(np.mean(durations)) if durations else 0.0,
                "mean_abs_command": np.mean(cmd_abs, axis=0).round(4).tolist() if cmd_abs else [],
                "mean_dvl_speed": float(np.mean(speeds)) if speeds else 0.0,
                "dvl_valid_fraction": float(np.mean(dvl_valid)) if dvl_valid else 0.0,
            }
        out["rejections"] = len(manifest.get("rejections", []))
        return out


def _check_splits(splits: Mapping[str, Sequence[str]]) -> None:
    unknown = set(splits) - set(SPLITS)
    if unknown:
        raise ValueError(f"unknown split names {sorted(unknown)}; use {SPLITS}")
    seen: dict[str, str] = {}
    for split, ids in splits.items():
        for eid in ids:
            if eid in seen:
                raise ValueError(f"episode {eid!r} assigned to both {seen[eid]} and {split}")
            seen[eid] = split
