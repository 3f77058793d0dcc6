"""The session directory: ``session.json`` (manifest) + ``frames/`` (one TIFF per frame).

Writer: ``capture`` (and ``lfcam simulate``). Readers: ``calibrate``, ``recon``, ``lfcam verify``.

Manifest (JSON)::

    {
      "format_version": 1,
      "software_version": "0.1.0",
      "created": "2026-12-14T05:00:00Z",
      "complete": true,                  # set when the plan has finished
      "plan": {"kind": "shots", ...},    # what was asked for (used by --resume)
      "sensor": {"shape": [H, W], "black_level": 512, "white_level": 16383,
                 "bits": 14, "cfa": "RGGB"},
      "mask_id": "sim-mask-0",
      "devices": {"camera": {...}, "stage": {...}, "light": {...}},
      "seed": 0,                          # simulated sessions
      "frames": [ FrameRecord, ... ]
    }

FrameRecord: ``file`` (relative to the session), ``role`` (``shot``, ``dark``, ``flat``,
``point``), ``shot`` (index n of the stage position, or null), ``repeat``,
``stage`` ({"commanded": µm, "measured": µm} per axis, or null), ``light``
({"view": [u, v] or null, "colour": "R"/"G"/"B"/"W" or null, "state": "off"/"point"/"flat"}),
``exposure`` (s), ``gain``, ``sha256``, ``time`` (ISO 8601 UTC), ``frames_averaged``.

Frames are uint16 TIFFs of raw DN from a sensor, or float32 TIFFs for noiseless simulations
(in DN units too, usually with black 0 and white 1). Every frame is written atomically
(temporary file + rename) before the manifest names it, and the manifest itself is replaced
atomically, so a session interrupted at any point can be verified and resumed.

Normalised measurement: ``I = (DN − dark) / (white − black)`` where ``dark`` is the mean dark
frame in DN (it includes the black level), or ``black`` when the session has no dark frame.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lfio import schema
from lfio.atomic import atomic_path
from lfio.errors import SchemaError, SessionError

FORMAT_VERSION = 1
MANIFEST = "session.json"
FRAMES = "frames"
ROLES = ("shot", "dark", "flat", "point")




ORPHANED = ".orphaned"      # frames/.orphaned/: files that --resume moved aside (never deleted)


def is_unstarted(root: str | Path) -> bool:
    """Whether ``root`` is what a capture killed before its first manifest leaves behind: a folder with
    no ``session.json`` holding only an empty ``frames/`` folder and/or temporaries of the atomic writer
    (:func:`lfio.atomic.is_temp_file`), in ``root`` or ``frames/``. Nothing in it can be lost."""
    from lfio.atomic import is_temp_file

    root = Path(root)
    if root.is_symlink() or not root.is_dir():
        return False
    entries = list(root.iterdir())
    if not entries:
        return False                 # an empty folder is empty already
    for p in entries:
        if p.name == FRAMES and p.is_dir() and not p.is_symlink():
            if not all(is_temp_file(f) for f in p.iterdir()):
                return False
        elif not (is_temp_file(p) and p.name.startswith(f".{MANIFEST}.")):    # the first manifest's
            return False
    return True


def software_version() -> str:
    """lfcam's version from the installed package metadata (lfio does not import the application)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lfcam")
    except PackageNotFoundError:
        return "unknown"


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()) + ""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class SensorInfo:
    shape: tuple[int, int]
    black_level: float = 0.0
    white_level: float = 1.0
    bits: int = 14
    cfa: str = "RGGB"

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["shape"] = list(self.shape)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "SensorInfo":
        return cls(shape=tuple(d["shape"]), black_level=float(d.get("black_level", 0.0)),
                   white_level=float(d.get("white_level", 1.0)), bits=int(d.get("bits", 14)),
                   cfa=d.get("cfa", "RGGB"))


@dataclass
class FrameRecord:
    file: str
    role: str
    shot: int | None = None
    repeat: int = 0
    stage: dict[str, Any] | None = None
    light: dict[str, Any] | None = None
    exposure: float = 1.0
    gain: float = 1.0
    sha256: str = ""
    time: str = ""
    frames_averaged: int = 1
    extra: dict[str, Any] = field(default_factory=dict[str, Any])

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "FrameRecord":
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**known)


class Session:
    """A session directory, for writing (capture) or reading (calibrate, recon, verify)."""

    def __init__(self, root: str | Path, manifest: dict[str, Any], verify: bool = True):
        self.root = Path(root)
        self.manifest = manifest
        # check each frame's sha256 when it is read: a mismatch is refused, or (verify=False,
        # the CLI's --no-verify) warned about once per frame on stderr
        self.verify_frames = verify
        self._warned: set[str] = set()

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | Path, sensor: SensorInfo, plan: dict[str, Any], devices: dict[str, Any] | None = None,
               mask_id: str = "", seed: int | None = None, exist_ok: bool = False) -> "Session":
        root = Path(root)
        if (root / MANIFEST).exists() and not exist_ok:
            raise SessionError(f"{root}: a session already exists here (use --resume to continue it)")
        (root / FRAMES).mkdir(parents=True, exist_ok=True)
        manifest = {"format_version": FORMAT_VERSION, "software_version": software_version(), "created": now_iso(),
                    "complete": False, "plan": plan, "sensor": sensor.to_json(), "mask_id": mask_id,
                    "devices": devices or {}, "seed": seed, "frames": []}
        s = cls(root, manifest)
        s.write_manifest()
        return s

    @classmethod
    def open(cls, root: str | Path, verify: bool = True) -> "Session":
        """Read and validate the manifest (:data:`lfio.schema.MANIFEST`: types, ranges, sizes, frame names).

        ``verify``: check each frame's sha256 when it is read (refuse a mismatch); False warns instead.
        """
        root = Path(root)
        mpath = root / MANIFEST
        if not mpath.is_file():
            raise SessionError(f"{root}: not a session (no {MANIFEST})")
        try:
            schema.check_size(mpath.stat().st_size, schema.MAX_JSON_BYTES, str(mpath))
            manifest = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
            raise SessionError(f"{mpath}: corrupt manifest ({str(e)[:200]})") from None
        if isinstance(manifest, dict) and isinstance(manifest.get("format_version"), int) \
                and manifest["format_version"] > FORMAT_VERSION:
            raise SessionError(f"{mpath}: format version {manifest['format_version']} is newer than this lfcam")
        try:
            manifest = schema.validate_manifest(manifest, str(mpath))
        except SchemaError as e:
            raise SessionError(str(e)) from None
        return cls(root, manifest, verify=verify)

    # -- properties -----------------------------------------------------------------------
    @property
    def sensor(self) -> SensorInfo:
        return SensorInfo.from_json(self.manifest["sensor"])

    @property
    def frames(self) -> list[FrameRecord]:
        return [FrameRecord.from_json(f) for f in self.manifest["frames"]]

    @property
    def complete(self) -> bool:
        return bool(self.manifest.get("complete"))

    def by_role(self, role: str) -> list[FrameRecord]:
        return [f for f in self.frames if f.role == role]

    @property
    def n_shots(self) -> int:
        shots = {f.shot for f in self.by_role("shot")}
        return len(shots)

    # -- writing --------------------------------------------------------------------------
    def write_manifest(self) -> None:
        with atomic_path(self.root / MANIFEST) as tmp:
            tmp.write_text(json.dumps(self.manifest, indent=1))

    def add_frame(self, data: np.ndarray, record: FrameRecord, write_manifest: bool = True) -> FrameRecord:
        """Write ``data [H, W]`` (uint16 DN or float32) atomically as ``record.file``, then list it.

        ``write_manifest=False`` defers the manifest rewrite (call :meth:`write_manifest` later, as
        capture does in batches): a frame on disk but not yet listed is listed by ``--resume`` from the
        record the TIFF carries in its ImageDescription (:meth:`adopt_frame`).
        """
        import tifffile

        H, W = self.sensor.shape
        if data.shape != (H, W):
            raise SessionError(f"frame {record.file}: shape {list(data.shape)} differs from the sensor {H}x{W}")
        if data.dtype not in (np.uint16, np.float32):
            raise SessionError(f"frame {record.file}: dtype {data.dtype} (expected uint16 or float32)")
        if record.role not in ROLES:
            raise SessionError(f"frame {record.file}: unknown role {record.role!r}")
        path = self.frame_path(record.file)
        path.parent.mkdir(parents=True, exist_ok=True)
        record.time = record.time or now_iso()
        # the frame carries its own record (TIFF ImageDescription): if the manifest cannot be written
        # (disk full, file-size limit), --resume lists the frame from it instead of retaking it
        own = dict(record.to_json(), sha256="")
        buf = io.BytesIO()
        tifffile.imwrite(buf, data, description=json.dumps(own), metadata=None)
        blob = buf.getvalue()
        # written from memory in one checked write: tifffile ignores a short write (a full disk or a
        # file-size limit then left a truncated frame that was renamed into place; found by the soak)
        with atomic_path(path, suffix=".tif") as tmp:
            tmp.write_bytes(blob)
        record.sha256 = hashlib.sha256(blob).hexdigest()
        self.manifest["frames"] = [f for f in self.manifest["frames"] if f["file"] != record.file]
        self.manifest["frames"].append(record.to_json())
        if write_manifest:
            self.write_manifest()
        return record

    def frame_path(self, file: str) -> Path:
        """The path of frame ``file`` (``frames/NAME``), refused unless it is a plain file name inside
        ``frames/``: no folder, ``..``, absolute path, symlink leading out of ``frames/``, or folder."""
        if not isinstance(file, str) or not re.fullmatch(schema.FRAME_NAME, file):
            raise SessionError(f"{self.root / MANIFEST}: frame name {file!r} is not a plain file name inside "
                               f"{FRAMES}/ (refused: it could name a file outside the session)")
        path = self.root / file
        fdir = self.root / FRAMES
        if fdir.is_symlink() and not fdir.resolve().is_relative_to(self.root.resolve()):
            raise SessionError(f"{fdir}: a symbolic link that leads out of the session (refused)")
        if path.is_symlink():
            if path.resolve().parent != fdir.resolve():
                raise SessionError(f"{path}: a symbolic link that leads out of {FRAMES}/ (refused)")
        if path.is_dir():
            raise SessionError(f"{path}: a folder where a frame file should be")
        return path

    def adopt_frame(self, file: str) -> FrameRecord | None:
        """List a frame that is on disk but not in the manifest, from the record it carries (see
        :meth:`add_frame`), when it is a complete, readable frame of this sensor; else None.

        A frame reaches its name only by an atomic rename after it was written whole, so such a file
        is a frame whose manifest update was lost (the disk filled up, the process was killed)."""
        import tifffile

        try:
            path = self.frame_path(file)
            if not path.is_file() or path.is_symlink():
                return None
            buf = path.read_bytes()
            with tifffile.TiffFile(io.BytesIO(buf)) as tif:
                page = tif.pages[0]
                own = json.loads(str(getattr(page, "description", None) or "null"))
                if tuple(tif.series[0].shape) != tuple(self.sensor.shape) or \
                        tif.series[0].dtype not in (np.uint16, np.float32):
                    return None
                tif.series[0].asarray()
            own = schema.validate(own, schema.FRAME, f"{path}: own record")
        except (SessionError, SchemaError, OSError, ValueError, TypeError, KeyError, IndexError):
            return None
        except Exception:       # tifffile raises many types on a damaged file
            return None
        if own.get("file") != file:
            return None
        record = FrameRecord.from_json(own)
        record.sha256 = hashlib.sha256(buf).hexdigest()
        record.extra = dict(record.extra, adopted=now_iso())
        self.manifest["frames"] = [f for f in self.manifest["frames"] if f["file"] != file]
        self.manifest["frames"].append(record.to_json())
        return record

    def check_frame(self, record: FrameRecord) -> str | None:
        """The problem with one listed frame (unsafe name, missing, no checksum, checksum mismatch), or None."""
        try:
            p = self.frame_path(record.file)
        except SessionError as e:
            return f"{record.file}: {str(e).split(': ', 1)[-1]}"
        if not p.is_file():
            return f"{record.file}: missing"
        if not record.sha256:
            return f"{record.file}: no checksum in the manifest"
        if sha256_file(p) != record.sha256:
            return f"{record.file}: checksum mismatch"
        return None

    def set_aside(self, file: str) -> Path | None:
        """Move ``frames/NAME`` into ``frames/.orphaned/`` (a new name if taken); never deletes anything.

        What ``--resume`` does with a file it did not write in this run (corrupt, unlisted, not in the
        plan): the user may still want it. Returns the new path, or None when there was no such file."""
        src = self.root / FRAMES / Path(file).name
        if not (src.is_file() or src.is_symlink()):
            return None
        dest_dir = self.root / FRAMES / ORPHANED
        dest_dir.mkdir(exist_ok=True)
        dest = dest_dir / src.name
        k = 1
        while dest.exists() or dest.is_symlink():
            dest = dest_dir / f"{src.name}.{k}"
            k += 1
        os.replace(src, dest)
        return dest

    def remove_frame(self, file: str) -> None:
        """Unlist ``file`` and move it aside into ``frames/.orphaned/`` (used by ``--resume`` before
        retaking a bad frame; nothing is deleted)."""
        self.manifest["frames"] = [f for f in self.manifest["frames"] if f["file"] != file]
        if re.fullmatch(schema.FRAME_NAME, file):
            self.set_aside(file)

    def mark_complete(self) -> None:
        self.manifest["complete"] = True
        self.write_manifest()

    # -- reading --------------------------------------------------------------------------
    def read_frame(self, record: FrameRecord) -> np.ndarray:
        """The raw frame ``[H, W]`` as float64 DN, its sha256 checked against the manifest.

        Refused (:class:`SessionError` naming the frame): an unsafe name (see :meth:`frame_path`), a
        missing file, a checksum mismatch or no checksum (unless the session was opened with
        ``verify=False``: then a warning), a shape other than the sensor's (checked from the TIFF
        header, before the pixels are decoded), a dtype other than uint16 / float32, NaN or infinity.
        """
        import tifffile

        path = self.frame_path(record.file)
        if not path.is_file():
            raise SessionError(f"{path}: frame listed in the manifest is missing")
        H, W = self.sensor.shape
        size = path.stat().st_size
        if size > 8 * H * W + (1 << 20):
            raise SessionError(f"{path}: {size} bytes, far more than a {H}x{W} frame")
        buf = path.read_bytes()
        if not record.sha256 or hashlib.sha256(buf).hexdigest() != record.sha256:
            problem = "no checksum in the manifest" if not record.sha256 else \
                "checksum mismatch (the frame is corrupt or was modified since capture)"
            if self.verify_frames:
                raise SessionError(f"{path}: {problem}; give --no-verify to use it anyway")
            if record.file not in self._warned:
                self._warned.add(record.file)
                print(f"warning: {path}: {problem} (used anyway: --no-verify)", file=sys.stderr)
        try:
            with tifffile.TiffFile(io.BytesIO(buf)) as tif:
                series = tif.series[0]
                if tuple(series.shape) != (H, W):
                    raise SessionError(f"{path}: shape {list(series.shape)} differs from the sensor {[H, W]}")
                data = series.asarray()
        except SessionError:
            raise
        except Exception as e:   # tifffile raises many types on a damaged file
            raise SessionError(f"{path}: unreadable frame ({str(e)[:200]})") from None
        if data.dtype not in (np.uint16, np.float32):
            raise SessionError(f"{path}: pixel type {data.dtype} (expected uint16 or float32)")
        if data.dtype.kind == "f" and not np.isfinite(data).all():
            raise SessionError(f"{path}: the frame contains NaN or infinite values")
        return data.astype(np.float64)

    def mean_frame(self, records: list[FrameRecord]) -> np.ndarray:
        if not records:
            raise SessionError(f"{self.root}: no frames to average")
        return np.asarray(np.mean([self.read_frame(r) for r in records], axis=0))

    def dark_level(self) -> np.ndarray | float:
        """Mean dark frame in DN, or the black level when there is no dark frame."""
        darks = self.by_role("dark")
        return self.mean_frame(darks) if darks else self.sensor.black_level

    def normalise(self, dn: np.ndarray) -> np.ndarray:
        s = self.sensor
        out: np.ndarray = (dn - self.dark_level()) / (s.white_level - s.black_level)
        return out

    def shots(self) -> tuple[np.ndarray, list[FrameRecord]]:
        """Normalised shots ``[N, H, W]`` float32 (repeats averaged) and one record per shot, ordered by n."""
        recs = self.by_role("shot")
        if not recs:
            raise SessionError(f"{self.root}: the session has no shot frames")
        unindexed = [r.file for r in recs if r.shot is None]
        if unindexed:
            raise SessionError(f"{self.root}: shot frame {unindexed[0]} has no shot index n")
        idx = sorted({r.shot for r in recs if r.shot is not None})
        if idx != list(range(len(idx))):
            raise SessionError(f"{self.root}: shot indices {idx} are not 0..N-1 (missing shots?)")
        dark = self.dark_level()
        s = self.sensor
        out, firsts = [], []
        for n in idx:
            rs = [r for r in recs if r.shot == n]
            out.append((self.mean_frame(rs) - dark) / (s.white_level - s.black_level))
            firsts.append(rs[0])
        arr = np.stack(out).astype(np.float32)
        if not np.isfinite(arr).all():
            raise SessionError(f"{self.root}: shots contain NaN or infinite values")
        return arr, firsts

    def orphaned(self) -> list[str]:
        """Names of the files in ``frames/.orphaned/`` (what ``--resume`` moved aside), sorted; not a
        problem of the session, but the user may want them (nothing is ever deleted)."""
        d = self.root / FRAMES / ORPHANED
        if not d.is_dir() or d.is_symlink():
            return []
        return sorted(p.name for p in d.iterdir())

    def verify(self) -> list[str]:
        """Problems found (empty = good): missing or corrupt frames, unlisted files, incompleteness."""
        problems = []
        listed = set()
        for r in self.frames:
            listed.add(r.file)
            problem = self.check_frame(r)
            if problem:
                problems.append(problem)
        fdir = self.root / FRAMES
        if fdir.is_dir():
            for p in sorted(fdir.iterdir()):
                rel = f"{FRAMES}/{p.name}"
                if rel not in listed and not p.name.startswith("."):
                    problems.append(f"{rel}: on disk but not in the manifest")
        if not self.complete:
            problems.append("the session is incomplete (capture was interrupted: use --resume)")
        return problems
