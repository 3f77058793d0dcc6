"""Reading a calibration session: grouping frames, normalising them, refusing bad input.

Every frame is turned into a *normalised response per unit exposure and camera gain*::

    P(x) = (DN(x) − dark_t(x)) / (white − black) / (exposure · gain)

where ``dark_t`` is the master dark for that exposure (see :mod:`calibrate.darkflat`). This is
the unit of ψ in the calibration file (``meta.exposure = 1``): a frame taken at exposure t and
gain g of a light field L is expected to be ``t · g · Σ ψ·L``.

Errors name the session file and the problem in one line (:class:`lfio.session.SessionError`).
"""
from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from lfio.session import FrameRecord, Session, SessionError

COLOURS = ("R", "G", "B")
SATURATED_FRACTION = 1e-3     # above this fraction of saturated good pixels a point/flat frame is refused


def stage_position(rec: FrameRecord) -> tuple[float, ...] | None:
    """The stage position of a frame in µm, the read-back (``measured``) one when recorded."""
    st = rec.stage
    if not st:
        return None
    if isinstance(st, dict) and ("measured" in st or "commanded" in st):
        val = st.get("measured")
        if val is None:
            val = st.get("commanded")
    else:
        val = st
    if val is None:
        return None
    if isinstance(val, dict):
        val = [val[k] for k in sorted(val)]
    if isinstance(val, (int, float)):
        val = [val]
    return tuple(float(v) for v in val)


def commanded_position(rec: FrameRecord) -> tuple[float, ...] | None:
    st = rec.stage
    if isinstance(st, dict) and st.get("commanded") is not None:
        val = st["commanded"]
        if isinstance(val, dict):
            val = [val[k] for k in sorted(val)]
        if isinstance(val, (int, float)):
            val = [val]
        return tuple(float(v) for v in val)
    return stage_position(rec)


def mask_pitch_um(session: Session) -> float | None:
    """µm per mask pixel, from the manifest's ``stage_to_mask`` mapping when recorded."""
    m = session.manifest
    for d in (m.get("stage_to_mask"), (m.get("plan") or {}).get("stage_to_mask"),
              (m.get("devices") or {}).get("stage_to_mask")):
        if isinstance(d, dict) and d.get("mask_pitch_um"):
            return float(d["mask_pitch_um"])
    return None


def light_of(rec: FrameRecord) -> tuple[str, tuple[int, int] | None, str | None, float]:
    """``(state, view, colour, level fraction)`` of a frame's light source record."""
    li = rec.light or {}
    state = li.get("state") or li.get("kind") or "off"
    view = li.get("view")
    view = tuple(int(v) for v in view) if view is not None else None
    level = li.get("level")
    level = 1.0 if level is None else float(level) / 255.0
    return state, view, li.get("colour"), level


@dataclass
class PointKey:
    shot: int
    view: tuple[int, int]
    colour: int


class CalibrationSession:
    """A calibration session checked for the frames calibrate needs, grouped by role."""

    def __init__(self, session: Session, views: tuple[int, int] | None = None):
        self.session = session
        self.root = session.root
        s = session.sensor
        self.shape = tuple(s.shape)
        self.black = float(s.black_level)
        self.white = float(s.white_level)
        self.cfa = s.cfa
        if not self.white > self.black:
            raise SessionError(f"{self.root}/session.json: white level {self.white} is not above the black level {self.black}")
        self.darks = session.by_role("dark")
        self.flats = session.by_role("flat")
        self.points = session.by_role("point")
        where = f"{self.root}/session.json"
        if not self.points:
            raise SessionError(f"{where}: no point-source frames (role 'point'): not a calibration session "
                               f"(capture one with 'lfcam capture --plan calibration')")
        if not self.flats:
            raise SessionError(f"{where}: no flat-field frames (role 'flat'): the LED gains and the absolute "
                               f"scale of psi cannot be solved without them")
        self.groups: dict[tuple[int, tuple[int, int], int], list[FrameRecord]] = defaultdict(list)
        seen_views = set()
        for r in self.points:
            state, view, colour, _ = light_of(r)
            if view is None or colour not in COLOURS:
                raise SessionError(f"{self.root}/{r.file}: point frame without a lit view and colour in its light "
                                   f"record ({r.light})")
            if r.shot is None:
                raise SessionError(f"{self.root}/{r.file}: point frame without a shot (stage position) index")
            self.groups[(int(r.shot), view, COLOURS.index(colour))].append(r)
            seen_views.add(view)
        shots = sorted({k[0] for k in self.groups})
        if shots != list(range(len(shots))):
            raise SessionError(f"{where}: point frames exist for stage positions {shots}, expected 0..N-1")
        self.n_shots = len(shots)
        if views is None:
            views = (max(v[0] for v in seen_views) + 1, max(v[1] for v in seen_views) + 1)
            plan_views = (session.manifest.get("plan") or {}).get("views")
            if plan_views:
                views = tuple(int(v) for v in plan_views)
        self.views = tuple(views)
        U, V = self.views
        # Completeness: every shot × view × colour the CFA records must have a frame.
        colours = self.cfa_colours()
        missing = [(n, (u, v), COLOURS[c]) for n in range(self.n_shots) for u in range(U) for v in range(V)
                   for c in colours if (n, (u, v), c) not in self.groups]
        if missing:
            n, uv, c = missing[0]
            raise SessionError(f"{where}: missing point frames for {len(missing)} shot/view/colour combinations, "
                               f"e.g. shot {n} view {uv} colour {c} (interrupted capture? use --resume)")
        self.colours = colours
        self.flat_by_shot: dict[int, list[FrameRecord]] = defaultdict(list)
        for r in self.flats:
            n = 0 if (r.shot is None and self.n_shots == 1) else r.shot
            if n is None:
                raise SessionError(f"{self.root}/{r.file}: flat frame without a shot index in a session with "
                                   f"{self.n_shots} stage positions")
            self.flat_by_shot[int(n)].append(r)
        lacking = [n for n in range(self.n_shots) if n not in self.flat_by_shot]
        if lacking:
            raise SessionError(f"{where}: no flat-field frame at stage position(s) {lacking}")
        for r in self.darks + self.flats + self.points:
            if not (self.root / r.file).is_file():
                raise SessionError(f"{self.root}/{r.file}: frame listed in the manifest is missing")

    @property
    def repeats(self) -> int:
        return min(len(v) for v in self.groups.values())

    def cfa_colours(self) -> list[int]:
        from optics.cfa import tile as cfa_tile

        try:
            tile = cfa_tile(self.cfa).numpy()
        except ValueError as e:
            raise SessionError(f"{self.root}/session.json: {e}") from None
        return [c for c in range(3) if tile[..., c].any()]

    def shot_positions(self) -> list[tuple[float, ...] | None]:
        """Median measured stage position (µm) of each shot n over its point frames."""
        out = []
        for n in range(self.n_shots):
            ps = [stage_position(r) for k, rs in self.groups.items() if k[0] == n for r in rs]
            ps = [p for p in ps if p is not None]
            out.append(tuple(np.median(np.array(ps), axis=0).tolist()) if ps else None)
        return out


def saturation_fraction(dn: np.ndarray, white: float, good: np.ndarray) -> float:
    return float(((dn >= white - 0.5) & good).sum()) / max(1, int(good.sum()))
