"""One schema layer: the types, ranges, required keys and size limits of every file lfcam reads,
and of every command-line value.

Why a small validator of our own, not pydantic or jsonschema: the schemas here are a few dozen
keys of plain JSON; what they need beyond types is *limits checked before anything allocates or
loops* (a sensor of 8 × 10⁹ pixels, a plan of 10⁹ dark frames, a ψ header claiming 10¹² values)
and one message naming the file, the key and what was expected. That is ~200 lines with the
standard library alone, imports in under a millisecond (the CLI's start-up matters), and adds no
dependency whose own error messages and version changes we would have to translate.

Specs are small objects with ``check(value, key) -> value``: :class:`Int`, :class:`Float`,
:class:`Str`, :class:`Bool`, :class:`List`, :class:`Obj`, :class:`Opt` (null allowed), :class:`Any`.
:func:`validate` runs one on a parsed JSON value and raises :class:`lfio.errors.SchemaError`::

    session.json: frames[3].exposure: expected a number > 0 and <= 3600, got 0

The argparse ``type=`` helpers at the end (:func:`positive_float`, :func:`count`, :func:`grid`,
:func:`hw_size`, :func:`point`, :func:`device`) apply the same specs to options, so that
``--exposure 0``, ``--views 0x0``, ``--positions nan,nan`` or ``--device tpu9`` are refused when
the command line is parsed.
"""
from __future__ import annotations

import argparse
import math
import re
import typing as t

from lfio.errors import SchemaError

# -- limits: every dimension and count that sizes an allocation or a loop --------------------------
MAX_SIDE = 16384            # sensor / image rows or columns (px)
MAX_PIXELS = 1 << 27        # pixels of one frame (134 Mpx)
MAX_VIEWS = 32              # views per angular axis (U or V)
MAX_SHOTS = 64              # mask positions N
MAX_REPEATS = 1000          # repeats, frames per shot, dark frames per exposure
MAX_FRAMES = 100_000        # frames in one session or plan
MAX_LF_VALUES = 1 << 31     # U·V·H·W·3 of one light field (8 GB as float32)
MAX_EXPOSURE_S = 3600.0
MAX_GAIN = 1e6
MAX_SEED = 2**32 - 1
MAX_JSON_BYTES = 256 << 20  # a manifest of MAX_FRAMES records is ~70 MB
MAX_META_BYTES = 16 << 20   # the JSON meta inside an .npz


def _show(value: t.Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class Spec:
    """A check of one value; ``expect`` says what is wanted, in words."""

    expect = "a value"

    def check(self, value: t.Any, key: str) -> t.Any:
        return value

    def fail(self, value: t.Any, key: str) -> t.NoReturn:
        raise SchemaError(f"{key}: expected {self.expect}, got {_show(value)}")


class Any(Spec):
    pass


class Bool(Spec):
    expect = "true or false"

    def check(self, value: t.Any, key: str) -> t.Any:
        if not isinstance(value, bool):
            self.fail(value, key)
        return value


def _range_words(lo: float | None, hi: float | None, lo_open: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"<= {hi:g}")
    return " and ".join(parts)


class Int(Spec):
    def __init__(self, lo: int | None = 0, hi: int | None = None, choices: tuple[int, ...] | None = None) -> None:
        self.lo, self.hi, self.choices = lo, hi, choices
        self.expect = (f"one of {', '.join(map(str, choices))}" if choices else
                       f"an integer {_range_words(lo, hi, False)}".rstrip())

    def check(self, value: t.Any, key: str) -> t.Any:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(value, key)
        if self.choices is not None and value not in self.choices:
            self.fail(value, key)
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            self.fail(value, key)
        return value


class Float(Spec):
    """A finite number (an integer is accepted and returned as float) within the bounds."""

    def __init__(self, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> None:
        self.lo, self.hi, self.lo_open = lo, hi, lo_open
        self.expect = f"a finite number {_range_words(lo, hi, lo_open)}".rstrip()

    def check(self, value: t.Any, key: str) -> t.Any:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(value, key)
        try:
            value = float(value)
        except OverflowError:
            self.fail(value, key)
        if not math.isfinite(value):
            self.fail(value, key)
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            self.fail(value, key)
        if self.hi is not None and value > self.hi:
            self.fail(value, key)
        return value


class Str(Spec):
    def __init__(self, choices: tuple[str, ...] | None = None, max_len: int = 4096, pattern: str | None = None,
                 expect: str | None = None) -> None:
        self.choices, self.max_len = choices, max_len
        self.pattern = re.compile(pattern) if pattern else None
        self.expect = expect or (f"one of {', '.join(repr(c) for c in choices)}" if choices else
                                 f"a string of at most {max_len} characters")

    def check(self, value: t.Any, key: str) -> t.Any:
        if not isinstance(value, str) or len(value) > self.max_len:
            self.fail(value, key)
        if self.choices is not None and value not in self.choices:
            self.fail(value, key)
        if self.pattern is not None and not self.pattern.fullmatch(value):
            self.fail(value, key)
        return value


class Opt(Spec):
    """``spec`` or null."""

    def __init__(self, spec: Spec) -> None:
        self.spec = spec
        self.expect = f"{spec.expect}, or null"

    def check(self, value: t.Any, key: str) -> t.Any:
        return None if value is None else self.spec.check(value, key)


class List(Spec):
    def __init__(self, item: Spec, max_len: int, min_len: int = 0, length: int | None = None) -> None:
        self.item = item
        self.min_len, self.max_len = (length, length) if length is not None else (min_len, max_len)
        n = f"{length}" if length is not None else f"{self.min_len} to {self.max_len}"
        self.expect = f"a list of {n} items"

    def check(self, value: t.Any, key: str) -> t.Any:
        if not isinstance(value, list):
            self.fail(value, key)
        if not self.min_len <= len(value) <= self.max_len:
            raise SchemaError(f"{key}: expected {self.expect}, got {len(value)}")
        return [self.item.check(v, f"{key}[{i}]") for i, v in enumerate(value)]


class Obj(Spec):
    """A JSON object: ``fields`` checked where present, ``required`` keys present; other keys kept."""

    def __init__(self, fields: dict[str, Spec], required: tuple[str, ...] = (), max_keys: int = 1000) -> None:
        self.fields, self.required, self.max_keys = fields, required, max_keys
        self.expect = "an object" + (f" with keys {', '.join(required)}" if required else "")

    def check(self, value: t.Any, key: str) -> t.Any:
        if not isinstance(value, dict) or len(value) > self.max_keys:
            self.fail(value, key)
        for k in self.required:
            if k not in value:
                raise SchemaError(f"{key + '.' if key else ''}{k}: missing (required)")
        out = dict(value)
        for k, spec in self.fields.items():
            if k in value:
                out[k] = spec.check(value[k], f"{key}.{k}" if key else k)
        return out


def validate(value: t.Any, spec: Spec, where: str, key: str = "") -> t.Any:
    """``value`` checked against ``spec``; a failure names ``where`` (the file) and the key (under
    ``key``, e.g. ``meta`` for the JSON inside an .npz)."""
    try:
        return spec.check(value, key)
    except SchemaError as e:
        msg = str(e)
        raise SchemaError(f"{where}: {msg[2:] if msg.startswith(': ') else msg}") from None


def check_size(n_bytes: int, limit: int, where: str) -> None:
    if n_bytes > limit:
        raise SchemaError(f"{where}: {n_bytes} bytes, more than the {limit} this kind of file may have")


# -- shapes: checked before anything of that shape is allocated ------------------------------------
def check_hw(h: int, w: int, where: str) -> None:
    """A sensor or image size ``h × w`` within :data:`MAX_SIDE` and :data:`MAX_PIXELS`."""
    for name, n in (("height", h), ("width", w)):
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_SIDE:
            raise SchemaError(f"{where}: {name} {n} px: expected 1 to {MAX_SIDE}")
    if h * w > MAX_PIXELS:
        raise SchemaError(f"{where}: {h}x{w} = {h * w} pixels, more than {MAX_PIXELS}")


def check_views(u: int, v: int, where: str) -> None:
    for n in (u, v):
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VIEWS:
            raise SchemaError(f"{where}: {u}x{v} views: expected 1 to {MAX_VIEWS} per axis")


def check_lf_shape(shape: t.Iterable[int], where: str) -> None:
    """A light field ``[U, V, H, W, 3]`` within the limits (its values not yet read)."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != 5 or shape[-1] != 3:
        raise SchemaError(f"{where}: expected shape [U, V, H, W, 3], got {list(shape)}")
    check_views(shape[0], shape[1], where)
    check_hw(shape[2], shape[3], where)
    if math.prod(shape) > MAX_LF_VALUES:
        raise SchemaError(f"{where}: light field {list(shape)} has {math.prod(shape)} values, more than {MAX_LF_VALUES}")


def check_psi_shape(shape: t.Iterable[int], where: str) -> None:
    """ψ ``[N, U, V, H, W, 3]`` within the limits."""
    shape = tuple(int(s) for s in shape)
    if len(shape) != 6 or shape[-1] != 3:
        raise SchemaError(f"{where}: psi shape {list(shape)}: expected [N, U, V, H, W, 3]")
    if not 1 <= shape[0] <= MAX_SHOTS:
        raise SchemaError(f"{where}: psi has N = {shape[0]} shots: expected 1 to {MAX_SHOTS}")
    check_views(shape[1], shape[2], where)
    check_hw(shape[3], shape[4], where)
    if math.prod(shape) > MAX_SHOTS * MAX_LF_VALUES // 8:
        raise SchemaError(f"{where}: psi {list(shape)} has {math.prod(shape)} values: too large")


# -- the session manifest ---------------------------------------------------------------------------
ROLES = ("shot", "dark", "flat", "point")
# a frame is a plain file name inside frames/: no folder, no '..', not hidden, no odd characters
FRAME_NAME = r"frames/[A-Za-z0-9_][A-Za-z0-9_.\-]{0,200}"
SHA256 = r"(|[0-9a-f]{64})"
_finite = Float()
_pos_s = Float(0.0, MAX_EXPOSURE_S, lo_open=True)

# a CFA spec (optics.cfa): a Bayer phase, "mono", or a periodic tile written out ("periodic:4x4:0.5,...")
CFA_SPEC = Str(max_len=2048)

SENSOR = Obj({"shape": List(Int(1, MAX_SIDE), 2, length=2), "black_level": Float(0.0),
              "white_level": Float(0.0, lo_open=True), "bits": Int(1, 32), "cfa": CFA_SPEC},
             required=("shape",))

PLAN = Obj({"kind": Str(max_len=64), "n_shots": Int(0, MAX_SHOTS),
            "positions_um": List(List(_finite, 2, length=2), MAX_SHOTS),
            "n_frames": Int(0, MAX_FRAMES), "exposure": _pos_s, "flat_exposure": _pos_s,
            "frames_per_shot": Int(1, MAX_REPEATS), "repeats": Int(1, MAX_REPEATS), "darks": Int(0, MAX_REPEATS),
            "views": List(Int(1, MAX_VIEWS), 2, length=2), "level": Int(0, 255)},
           required=("kind",))

FRAME = Obj({"file": Str(pattern=FRAME_NAME, max_len=210,
                         expect="a plain file name inside frames/ (no folder, '..' or absolute path)"),
             "role": Str(ROLES), "shot": Opt(Int(0, MAX_SHOTS - 1)), "repeat": Int(0, MAX_FRAMES),
             "stage": Opt(Obj({"commanded": Opt(List(_finite, 8)), "measured": Opt(List(_finite, 8)),
                               "mask_px": Opt(List(_finite, 8))})),
             "light": Opt(Obj({"view": Opt(List(Int(0, MAX_VIEWS - 1), 2, length=2)),
                               "colour": Opt(Str(max_len=8)), "state": Str(max_len=16)})),
             "exposure": _pos_s, "gain": Float(0.0, MAX_GAIN, lo_open=True), "sha256": Str(pattern=SHA256),
             "time": Str(max_len=64), "frames_averaged": Int(1, MAX_FRAMES), "extra": Obj({})},
            required=("file", "role"))

MANIFEST = Obj({"format_version": Int(0, 1_000_000), "complete": Bool(), "plan": PLAN, "sensor": SENSOR,
                "mask_id": Opt(Str(max_len=256)), "devices": Obj({}), "seed": Opt(Int(None, None)),
                "frames": List(FRAME, MAX_FRAMES)},
               required=("format_version", "sensor", "frames", "plan"))


def plan_frame_count(kind: str, n_shots: int, *, views: tuple[int, int] = (1, 1), per_position: int = 1,
                     darks: int = 0, exposures: int = 1) -> int:
    """Frames a plan will hold, computed from its parameters before any list is built."""
    if kind == "calibration":
        U, V = views
        return darks * exposures + n_shots * per_position * (1 + U * V * 3)
    return darks * exposures + n_shots * per_position


def check_plan_size(n_frames: int, where: str = "plan") -> None:
    if n_frames > MAX_FRAMES:
        raise SchemaError(f"{where}: {n_frames} frames, more than the {MAX_FRAMES} a session may hold")


def validate_manifest(manifest: t.Any, where: str) -> dict[str, t.Any]:
    m: dict[str, t.Any] = validate(manifest, MANIFEST, where)
    shape = m["sensor"]["shape"]
    check_hw(shape[0], shape[1], f"{where}: sensor.shape")
    s = m["sensor"]
    if s.get("white_level", 1.0) <= s.get("black_level", 0.0):
        raise SchemaError(f"{where}: sensor.white_level {s.get('white_level', 1.0)}: expected a value above "
                          f"sensor.black_level {s.get('black_level', 0.0)}")
    p = m["plan"]
    if "positions_um" in p:
        views = tuple(p.get("views", (1, 1)))
        per = p.get("repeats", 1) if p["kind"] == "calibration" else p.get("frames_per_shot", 1)
        check_plan_size(plan_frame_count(p["kind"], len(p["positions_um"]), views=views, per_position=per,
                                         darks=p.get("darks", 0), exposures=2), f"{where}: plan")
    files = [f["file"] for f in m["frames"]]
    if len(set(files)) != len(files):
        dup = next(f for i, f in enumerate(files) if f in files[:i])
        raise SchemaError(f"{where}: frames: {dup} is listed twice")
    return m


# -- the calibration meta and the light field meta --------------------------------------------------
CALIBRATION_META = Obj({"format_version": Int(0, 1_000_000), "model": Opt(Obj({})), "sensor": Opt(SENSOR),
                        "cfa": CFA_SPEC, "mask_id": Opt(Str(max_len=256)),
                        "stage_positions": Opt(List(Any(), MAX_SHOTS)),
                        "exposure": _pos_s, "gain": Float(0.0, MAX_GAIN, lo_open=True)})

LIGHTFIELD_META = Obj({"format_version": Int(0, 1_000_000)})

# -- the model config (recon.unrolled.ModelConfig, the JSON beside the weights) ---------------------
MODEL_CONFIG = Obj({"data_step": Str(("closed-form", "gradient")), "iterations": Int(1, 256),
                    "prior": Str(max_len=64), "features": Int(1, 4096), "layers": Int(1, 256),
                    "views": List(Int(1, MAX_VIEWS), 2, length=2), "colours": Int(1, 4),
                    "mu_init": Float(0.0, lo_open=True), "prox_delta_init": _finite, "step_init": _finite,
                    "consistency_steps": Int(0, 1000), "self_ensemble": Int(choices=(1, 2, 4, 8)), "extra": Obj({})},
                   required=("views",))
MODEL_FILE = Obj({"format_version": Int(0, 1_000_000), "config": MODEL_CONFIG, "card": Obj({})},
                 required=("config",))


# -- command-line values: argparse type= helpers built on the same specs -----------------------------
def _arg(spec: Spec, parse: t.Callable[[str], t.Any], what: str) -> t.Callable[[str], t.Any]:
    def convert(text: str) -> t.Any:
        try:
            value = parse(text)
        except (ValueError, OverflowError):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        try:
            return spec.check(value, "")
        except SchemaError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    convert.__name__ = what
    return convert


def _int(text: str) -> int:
    return int(text.strip())


def positive_float(what: str = "a positive number", hi: float | None = None) -> t.Callable[[str], t.Any]:
    """``type=`` for a finite number > 0 (``hi``: an upper bound)."""
    return _arg(Float(0.0, hi, lo_open=True), float, what)


def nonneg_float(what: str = "a number >= 0", hi: float | None = None) -> t.Callable[[str], t.Any]:
    return _arg(Float(0.0, hi), float, what)


def finite_float(what: str = "a finite number") -> t.Callable[[str], t.Any]:
    return _arg(Float(), float, what)


def count(lo: int, hi: int, what: str | None = None) -> t.Callable[[str], t.Any]:
    """``type=`` for an integer in ``[lo, hi]``."""
    return _arg(Int(lo, hi), _int, what or f"an integer from {lo} to {hi}")


def seed() -> t.Callable[[str], t.Any]:
    return count(0, MAX_SEED, "a seed from 0 to 2^32 - 1")


def _pair(text: str, sep: str, conv: t.Callable[[str], t.Any]) -> tuple[t.Any, ...]:
    parts = text.lower().split(sep)
    if len(parts) != 2:
        raise ValueError(text)
    return tuple(conv(p) for p in parts)


def grid(max_side: int = MAX_VIEWS, what: str = "views") -> t.Callable[[str], t.Any]:
    """``type=`` for ``UxV`` with 1 <= U, V <= ``max_side``; returns ``(U, V)``."""
    spec = List(Int(1, max_side), 2, length=2)
    f = _arg(spec, lambda t: list(_pair(t, "x", _int)), f"{what} UxV with each from 1 to {max_side}, e.g. 5x5")
    return lambda t: tuple(f(t))


def hw_size(what: str = "a size HxW") -> t.Callable[[str], t.Any]:
    """``type=`` for ``HxW`` pixels within :data:`MAX_SIDE` and :data:`MAX_PIXELS`; returns ``(H, W)``."""
    f = _arg(List(Int(1, MAX_SIDE), 2, length=2), lambda t: list(_pair(t, "x", _int)),
             f"{what} with H, W from 1 to {MAX_SIDE}, e.g. 120x160")

    def convert(text: str) -> tuple[int, int]:
        h, w = f(text)
        if h * w > MAX_PIXELS:
            raise argparse.ArgumentTypeError(f"expected {what} of at most {MAX_PIXELS} pixels, got {text!r}")
        return h, w
    return convert


def point(what: str = "two finite numbers ROW,COL, e.g. 500,500") -> t.Callable[[str], t.Any]:
    """``type=`` for ``A,B`` (finite numbers); returns ``(A, B)``."""
    f = _arg(List(Float(), 2, length=2), lambda t: list(_pair(t, ",", float)), what)
    return lambda t: tuple(f(t))


DEVICE = r"cpu|cuda(:\d{1,2})?"


def device(text: str) -> str:
    """``type=`` for a torch device: ``cpu``, ``cuda`` or ``cuda:N``."""
    if not re.fullmatch(DEVICE, text):
        raise argparse.ArgumentTypeError(f"expected cpu, cuda or cuda:N, got {text!r}")
    return text


# -- array headers of an .npz, read without loading the arrays ---------------------------------------
def npz_headers(path: t.Any) -> dict[str, t.Any]:
    """``{name: (shape, dtype)}`` of every array in the ``.npz`` at ``path``, from the .npy headers only
    (nothing is allocated for the data). Raises ``ValueError`` / ``zipfile.BadZipFile`` on damage."""
    import zipfile

    import numpy as np

    out = {}
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist()[:64]:
            if not info.filename.endswith(".npy"):
                continue
            with zf.open(info) as f:
                version = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, _, dtype = read(f)
            out[info.filename[:-4]] = (tuple(shape), dtype)
    return out


def check_meta_header(headers: dict[str, t.Any], where: str) -> None:
    """The JSON ``meta`` string of an .npz is a 0-d unicode array of at most :data:`MAX_META_BYTES`."""
    if "meta" not in headers:
        return
    shape, dtype = headers["meta"]
    if shape != () or dtype.kind != "U" or dtype.itemsize > MAX_META_BYTES:
        raise SchemaError(f"{where}: meta: expected a JSON string of at most {MAX_META_BYTES} bytes, "
                          f"got a {dtype} array of shape {list(shape)}")
