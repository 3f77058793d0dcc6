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
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lfio.atomic import atomic_path

FORMAT_VERSION = 1
MANIFEST = "session.json"
FRAMES = "frames"
ROLES = ("shot", "dark", "flat", "point")


class SessionError(ValueError):
    """A session directory that is missing, incomplete, corrupt or inconsistent."""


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

    def to_json(self) -> dict:
        d = asdict(self)
        d["shape"] = list(self.shape)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "SensorInfo":
        return cls(shape=tuple(d["shape"]), black_level=float(d.get("black_level", 0.0)),
                   white_level=float(d.get("white_level", 1.0)), bits=int(d.get("bits", 14)),
                   cfa=d.get("cfa", "RGGB"))


@dataclass
class FrameRecord:
    file: str
    role: str
    shot: int | None = None
    repeat: int = 0
    stage: dict | None = None
    light: dict | None = None
    exposure: float = 1.0
    gain: float = 1.0
    sha256: str = ""
    time: str = ""
    frames_averaged: int = 1
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "FrameRecord":
        known = {k: d[k] for k in cls.__dataclass_fields__ if k in d}
        return cls(**known)


class Session:
    """A session directory, for writing (capture) or reading (calibrate, recon, verify)."""

    def __init__(self, root: str | Path, manifest: dict):
        self.root = Path(root)
        self.manifest = manifest

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def create(cls, root: str | Path, sensor: SensorInfo, plan: dict, devices: dict | None = None,
               mask_id: str = "", seed: int | None = None, exist_ok: bool = False) -> "Session":
        from lfcam import __version__

        root = Path(root)
        if (root / MANIFEST).exists() and not exist_ok:
            raise SessionError(f"{root}: a session already exists here (use --resume to continue it)")
        (root / FRAMES).mkdir(parents=True, exist_ok=True)
        manifest = {"format_version": FORMAT_VERSION, "software_version": __version__, "created": now_iso(),
                    "complete": False, "plan": plan, "sensor": sensor.to_json(), "mask_id": mask_id,
                    "devices": devices or {}, "seed": seed, "frames": []}
        s = cls(root, manifest)
        s.write_manifest()
        return s

    @classmethod
    def open(cls, root: str | Path) -> "Session":
        root = Path(root)
        mpath = root / MANIFEST
        if not mpath.is_file():
            raise SessionError(f"{root}: not a session (no {MANIFEST})")
        try:
            manifest = json.loads(mpath.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SessionError(f"{mpath}: corrupt manifest ({e})") from None
        for key in ("format_version", "sensor", "frames"):
            if key not in manifest:
                raise SessionError(f"{mpath}: manifest lacks '{key}'")
        if manifest["format_version"] > FORMAT_VERSION:
            raise SessionError(f"{mpath}: format version {manifest['format_version']} is newer than this lfcam")
        return cls(root, manifest)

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
        capture does in batches): a frame on disk but not yet listed is retaken by ``--resume``.
        """
        import tifffile

        H, W = self.sensor.shape
        if data.shape != (H, W):
            raise SessionError(f"frame {record.file}: shape {list(data.shape)} differs from the sensor {H}x{W}")
        if data.dtype not in (np.uint16, np.float32):
            raise SessionError(f"frame {record.file}: dtype {data.dtype} (expected uint16 or float32)")
        if record.role not in ROLES:
            raise SessionError(f"frame {record.file}: unknown role {record.role!r}")
        path = self.root / record.file
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path, suffix=".tif") as tmp:
            tifffile.imwrite(tmp, data)
        record.sha256 = sha256_file(path)
        record.time = record.time or now_iso()
        self.manifest["frames"] = [f for f in self.manifest["frames"] if f["file"] != record.file]
        self.manifest["frames"].append(record.to_json())
        if write_manifest:
            self.write_manifest()
        return record

    def check_frame(self, record: FrameRecord) -> str | None:
        """The problem with one listed frame (missing, no checksum, checksum mismatch), or None."""
        p = self.root / record.file
        if not p.is_file():
            return f"{record.file}: missing"
        if not record.sha256:
            return f"{record.file}: no checksum in the manifest"
        if sha256_file(p) != record.sha256:
            return f"{record.file}: checksum mismatch"
        return None

    def remove_frame(self, file: str, delete: bool = True) -> None:
        """Unlist ``file`` (and delete it from disk): used by ``--resume`` before retaking a bad frame."""
        self.manifest["frames"] = [f for f in self.manifest["frames"] if f["file"] != file]
        if delete:
            (self.root / file).unlink(missing_ok=True)

    def mark_complete(self) -> None:
        self.manifest["complete"] = True
        self.write_manifest()

    # -- reading --------------------------------------------------------------------------
    def read_frame(self, record: FrameRecord, check: bool = False) -> np.ndarray:
        """The raw frame ``[H, W]`` as float64 DN."""
        import tifffile

        path = self.root / record.file
        if not path.is_file():
            raise SessionError(f"{path}: frame listed in the manifest is missing")
        if check and record.sha256 and sha256_file(path) != record.sha256:
            raise SessionError(f"{path}: checksum mismatch (the frame is corrupt or was modified)")
        try:
            data = tifffile.imread(path)
        except Exception as e:
            raise SessionError(f"{path}: unreadable frame ({e})") from None
        if data.shape != tuple(self.sensor.shape):
            raise SessionError(f"{path}: shape {list(data.shape)} differs from the sensor {list(self.sensor.shape)}")
        return data.astype(np.float64)

    def mean_frame(self, records: list[FrameRecord]) -> np.ndarray:
        if not records:
            raise SessionError(f"{self.root}: no frames to average")
        return np.mean([self.read_frame(r) for r in records], axis=0)

    def dark_level(self) -> np.ndarray | float:
        """Mean dark frame in DN, or the black level when there is no dark frame."""
        darks = self.by_role("dark")
        return self.mean_frame(darks) if darks else self.sensor.black_level

    def normalise(self, dn: np.ndarray) -> np.ndarray:
        s = self.sensor
        return (dn - self.dark_level()) / (s.white_level - s.black_level)

    def shots(self) -> tuple[np.ndarray, list[FrameRecord]]:
        """Normalised shots ``[N, H, W]`` float32 (repeats averaged) and one record per shot, ordered by n."""
        recs = self.by_role("shot")
        if not recs:
            raise SessionError(f"{self.root}: the session has no shot frames")
        idx = sorted({r.shot for r in recs})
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
