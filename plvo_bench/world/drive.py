"""Ego drive planner: a smooth, collision-free trajectory along the world's lane route.

``plan_drive(world, drive, camera, seed)``:

1. Take ``world.routes[0]`` (a closed ring is unrolled a few times), round its corners
   with 6 m fillets, resample every 5 cm and smooth with a 1.5 m Gaussian, giving a C2-ish
   path whose heading and curvature vary continuously.
2. *Turn events* are the stretches where the curvature exceeds 1/250 m^-1 (intersection
   turns in the grid layout, lane changes in the corridor).
3. Full stops go 3 m before the first turns (a stop line), extra stops half-way between
   later events. A speed limit is built along the path: the cruise speed modulated by a
   seeded slow sinusoid (+-15 %), a lateral-acceleration cap sqrt(3 m/s^2 / curvature)
   and 0 at stops; a backward pass (braking 2.5 m/s^2) and a forward pass (accelerating
   2 m/s^2) make it feasible and smooth.
4. Time is integrated along the path; at each stop the vehicle holds for
   ``stop_duration_s + 1/fps`` so at least ``stop_duration_s`` separates the first and the
   last stationary frame.
5. The sampled window (``start_frame + frames`` frames at ``fps``) is centred on the
   first ``drive.turns`` turns (each counted once 70 % of its
   heading change is done) and ``drive.stops`` stops; the first ``start_frame`` frames
   are dropped. Too few frames for the requested events raise :class:`ScenarioError`.

Poses are left-camera ``T_world_left`` in the OpenCV frame at ``mount_height_m`` above the
road, looking along the direction of travel, pitched down by ``pitch_deg`` (positive =
down). Drive timestamps start at ``start_frame / fps``; the same clock drives the actors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..conventions import look_at
from ..errors import ScenarioError
from ..scenario import CameraSpec, DriveSpec
from .types import Drive, World

FILLET_M = 6.0
DS = 0.05
SMOOTH_M = 1.5
KAPPA_EVENT = 1.0 / 250.0
A_LAT, A_DEC, A_ACC = 3.0, 2.5, 2.0
STOP_BEFORE_TURN_M = 3.0


def _fillet(P: np.ndarray, radius: float) -> np.ndarray:
    """Replace sharp corners (> 20 deg) of a 2D polyline by circular arcs."""
    out = [P[0]]
    for k in range(1, len(P) - 1):
        a, b, c = P[k - 1], P[k], P[k + 1]
        d1 = (b - a) / np.linalg.norm(b - a)
        d2 = (c - b) / np.linalg.norm(c - b)
        ang = np.arccos(np.clip(d1 @ d2, -1.0, 1.0))
        if ang < np.radians(20.0):
            out.append(b)
            continue
        r = min(radius, 0.45 * min(np.linalg.norm(b - a), np.linalg.norm(c - b)) / np.tan(ang / 2))
        tlen = r * np.tan(ang / 2)
        p0 = b - d1 * tlen  # the arc's start (it ends at b + d2 * tlen)
        turn = np.sign(d1[0] * d2[1] - d1[1] * d2[0])
        centre = p0 + r * turn * np.array([-d1[1], d1[0]])
        a0 = np.arctan2(p0[1] - centre[1], p0[0] - centre[0])
        for u in np.linspace(0.0, 1.0, 24):
            th = a0 + turn * ang * u
            out.append(centre + r * np.array([np.cos(th), np.sin(th)]))
    out.append(P[-1])
    return np.array(out)


def _resample(P: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    keep = np.r_[True, seg > 1e-9]
    P = P[keep]
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
    s = np.arange(0.0, cum[-1], ds)
    return s, np.column_stack([np.interp(s, cum, P[:, 0]), np.interp(s, cum, P[:, 1])])


def _path(route: np.ndarray, min_len: float):
    P = np.asarray(route, float)[:, :2]
    closed = len(P) > 2 and np.allclose(P[0], P[-1])
    if closed:
        loop_len = float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())
        reps = int(np.ceil(min_len / loop_len)) + 1
        P = np.vstack([P[:-1]] * reps + [P[:1]])
    s, xy = _resample(_fillet(P, FILLET_M), DS)
    sig = SMOOTH_M / DS
    xy = np.column_stack(
        [gaussian_filter1d(xy[:, 0], sig, mode="nearest"), gaussian_filter1d(xy[:, 1], sig, mode="nearest")]
    )
    # Re-parametrise by arc length after smoothing (smoothing shortens arcs slightly).
    s, xy = _resample(xy, DS)
    d = np.gradient(xy, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.gradient(heading) / DS
    return s, xy, heading, kappa


def _events(kappa: np.ndarray, heading: np.ndarray) -> list[tuple[int, int]]:
    on = np.abs(kappa) > KAPPA_EVENT
    edges = np.flatnonzero(np.diff(on.astype(np.int8)))
    starts = list(edges[~on[edges]] + 1) if len(edges) else []
    ev = []
    for i0 in starts:
        rest = np.flatnonzero(~on[i0:])
        i1 = i0 + (int(rest[0]) if len(rest) else len(on) - i0) - 1
        if ev and i0 - ev[-1][1] < int(2.0 / DS):  # S-bends: merge both halves
            ev[-1] = (ev[-1][0], i1)
        else:
            ev.append((i0, i1))
    return ev


def _speed_profile(s, kappa, stops_idx, cruise, rng):
    lam = float(rng.uniform(40.0, 80.0))
    phi = float(rng.uniform(0.0, 2 * np.pi))
    v = cruise * (1.0 + 0.15 * np.sin(2 * np.pi * s / lam + phi))
    v = np.minimum(v, np.sqrt(A_LAT / np.maximum(np.abs(kappa), 1e-9)))
    v[stops_idx] = 0.0
    for i in range(len(v) - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * A_DEC * DS))
    for i in range(1, len(v)):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * A_ACC * DS))
    return v


def _times(v: np.ndarray, stops_idx: list[int], hold: float):
    vm = 0.5 * (v[1:] + v[:-1])
    dt = np.where(vm > 1e-9, DS / np.maximum(vm, 1e-9), 0.0)
    t = np.r_[0.0, np.cumsum(dt)]
    # Duplicate each stop sample: (t_stop, s_stop) and (t_stop + hold, s_stop).
    idx = np.arange(len(v), dtype=float)
    for i in sorted(stops_idx, reverse=True):
        t = np.r_[t[: i + 1], t[i:] + hold]
        idx = np.r_[idx[: i + 1], idx[i:]]
        v = np.r_[v[: i + 1], v[i:]]
    return t, idx, v


def plan_drive(world: World, drive: DriveSpec, camera: CameraSpec, seed: int) -> Drive:
    if not world.routes:
        raise ScenarioError("<world>", "routes", "at least one drivable route (build_world fills it)")
    rng = np.random.default_rng(int(seed))
    n_total = drive.start_frame + drive.frames
    T = (n_total - 1) / drive.fps
    hold = drive.stop_duration_s + 1.0 / drive.fps
    s, xy, heading, kappa = _path(world.routes[0], min_len=drive.speed_mps * 1.3 * T + 200.0)
    events = _events(kappa, heading)
    # Stops: before the first turns, then half-way between later events (or at the end).
    stop_s = [s[e[0]] - STOP_BEFORE_TURN_M for e in events[: drive.stops]]
    base = s[events[max(0, min(len(events), drive.turns) - 1)][1]] if events else 0.0
    while len(stop_s) < drive.stops:
        base += 25.0
        stop_s.append(base)
    stop_s = sorted(max(5.0, x) for x in stop_s)
    stops_idx = sorted({int(round(x / DS)) for x in stop_s if x / DS < len(s) - 1})
    v = _speed_profile(s, kappa, stops_idx, drive.speed_mps, rng)
    t_grid, i_grid, v_grid = _times(v, stops_idx, hold)
    t_of = lambda i: float(np.interp(i, np.arange(len(s)), t_grid[np.r_[True, np.diff(i_grid) > 0]]))  # noqa: E731
    # Required events in time: turns (start..end) and stop holds.
    req = []
    for e in events[: drive.turns]:
        # A turn counts once 70 % of its absolute heading change is done (>= 63 deg of a
        # 90 deg corner); the rest may run past the window's end.
        acc = np.cumsum(np.abs(kappa[e[0] : e[1] + 1]))
        i70 = e[0] + int(np.searchsorted(acc, 0.7 * acc[-1]))
        req.append((t_of(e[0]), t_of(i70)))
    for i in stops_idx[: drive.stops]:
        t0 = float(t_grid[np.flatnonzero(i_grid == i)[0]])
        req.append((t0, t0 + hold))
    if len(events) < drive.turns or len(stops_idx) < drive.stops:
        raise ScenarioError("<drive>", "drive.turns", f"at most {len(events)} turns on this route", drive.turns)
    if req:
        e0, e1 = min(r[0] for r in req), max(r[1] for r in req)
        if e1 - e0 > T:
            raise ScenarioError(
                "<drive>",
                "drive.frames",
                f"at least {int(np.ceil((e1 - e0) * drive.fps)) + 1} frames at {drive.fps} fps "
                f"to fit {drive.turns} turn(s) and {drive.stops} stop(s)",
                drive.frames,
            )
        t_a = float(np.clip(0.5 * (e0 + e1) - 0.5 * T, 0.0, max(0.0, t_grid[-1] - T)))
    else:
        t_a = float(rng.uniform(0.0, 5.0))
    frames = np.arange(drive.start_frame, n_total)
    motion = DriveMotion(t_a, t_grid, i_grid, v_grid, xy, heading, float(np.radians(camera.pitch_deg)), camera)
    timestamps = frames / drive.fps
    speed = motion.speed_at(timestamps)
    return Drive(
        timestamps=timestamps,
        T_world_left=motion.poses_at(timestamps),
        speed_mps=np.where(speed < 1e-9, 0.0, speed),
        motion=motion,
    )


@dataclass(frozen=True)
class DriveMotion:
    """The planned drive as a function of continuous time: the left-camera pose at any ``t``.

    Frame poses are this function at the frame timestamps, so a pose between frames (inside
    an exposure, at a rolling-shutter row's time) is exact in the planner's own model: the
    same 5 cm arc-length grid, the same time integration, the same interpolation. Outside the
    planned time grid the vehicle holds its first / last pose (``np.interp`` clamps).
    """

    t_offset: float  # planner time of drive timestamp 0
    t_grid: np.ndarray = field(repr=False)
    i_grid: np.ndarray = field(repr=False)
    v_grid: np.ndarray = field(repr=False)
    xy: np.ndarray = field(repr=False)
    heading: np.ndarray = field(repr=False)
    pitch_rad: float = 0.0
    camera: CameraSpec = field(default_factory=CameraSpec, repr=False)

    def speed_at(self, t: np.ndarray | float) -> np.ndarray:
        return np.interp(self.t_offset + np.asarray(t, float), self.t_grid, self.v_grid)

    def poses_at(self, t: np.ndarray | float) -> np.ndarray:
        """(N, 4, 4) ``T_world_left`` at drive times ``t`` (a scalar gives one (4, 4) pose)."""
        ts = np.atleast_1d(np.asarray(t, float))
        fi = np.interp(self.t_offset + ts, self.t_grid, self.i_grid)
        grid = np.arange(len(self.xy))
        px, py = np.interp(fi, grid, self.xy[:, 0]), np.interp(fi, grid, self.xy[:, 1])
        psi = np.interp(fi, grid, self.heading)
        p = self.pitch_rad
        poses = np.empty((len(ts), 4, 4))
        for k, (x, y, h) in enumerate(zip(px, py, psi)):
            eye = np.array([x, y, self.camera.mount_height_m])
            fwd = np.array([np.cos(h) * np.cos(p), np.sin(h) * np.cos(p), -np.sin(p)])
            poses[k] = look_at(eye, eye + fwd)
        return poses if np.ndim(t) else poses[0]

    def pose_at(self, t: float) -> np.ndarray:
        return self.poses_at(float(t))
