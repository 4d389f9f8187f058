"""Trajectory accuracy with evo: ATE (APE on positions) and RPE (per frame, per distance).

Alignment (the same everywhere in this project, recorded in every result):

``align='none'`` (default)
    No alignment. Every drive starts the estimate at the GT pose of frame 0, so the
    raw error is the honest one and drift is not hidden.
``align='se3'``
    Rigid Umeyama alignment over all poses (evo ``align(correct_scale=False)``,
    ``evo_ape -a``).
``align='sim3'``
    Similarity Umeyama alignment (``evo_ape -as``); only meaningful for monocular peers.

ATE is evo's APE on the translation part (metres). RPE is evo's RPE:

* per frame (delta = 1 frame): translation (m) and rotation (deg) of the relative-pose error;
* per distance (KITTI spirit): for every GT start pose, the pose whose GT path length is
  ``delta`` metres further on (evo ``all_pairs``, pairs picked on the *reference*, 10 %
  tolerance); translational error in % of the actual GT segment length and rotational
  error in deg per 100 m. A distance longer than the GT path is skipped (``None``).

Lower-variance drift measures (:func:`kitti_segments`, :func:`drift_windows`): ATE of a
100-160 m drive is decided by a few early rotation errors; errors of many short pieces of
the drive average over many more independent events.

* KITTI segment errors: for every start frame (every frame, not KITTI's every 10th: the
  cost is trivial here) and every length L, the first frame whose GT path is >= L further
  on; error = relative pose of that segment, estimate vs GT; translation in % of L and
  rotation in deg per 100 m, averaged over all segments of all lengths (the KITTI odometry
  devkit's definition). KITTI's lengths (100..800 m) exceed our drives: we use
  :data:`SEGMENT_LENGTHS_M` = 10 / 20 / 40 / 80 m, each only where it is at most half the
  drive's GT path (so every length has start frames over at least half the drive), and on
  a drive shorter than 20 m the fractions :data:`SEGMENT_FRACTIONS` (1/8, 1/4, 1/2) of its
  path instead; ``lengths_m`` and ``length_rule`` in the result say which.
* ``drift_window``: the estimate split into windows of :data:`DRIFT_WINDOW_FRAMES` frames
  (starts 0, N, 2N, ...), each aligned to the GT pose at its start: what a VO restarted from
  the GT pose every N frames would report **if its frame-to-frame estimates stayed the
  same**. It approximates a restart: a true restart re-initialises the map / reference
  frame, so the first frames after it would be estimated from other references than in the
  open-loop run. End-point error per window (translation in % of the window's GT path,
  summed over windows before dividing, so a window where the car stands still cannot blow
  it up; rotation in deg per 100 m likewise and in deg per window) and the RMSE of the
  restarted positions over every frame of every window.

Lost frames count in every metric: the estimate has a pose for every GT frame; a frame
the pipeline lost has its constant-velocity prediction (``vo/pipeline.py``), and an
estimate that leaves frames out (another tool's TUM file) gets them filled by holding the
last estimate before them (:func:`fill_lost`; ``lost_frames.n_filled`` counts them), so
leaving a frame out can never lower an error.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from evo.core import metrics, sync
from evo.core.trajectory import PoseTrajectory3D
from evo.tools import file_interface

from ..errors import PlvoError

ALIGNMENTS = ("none", "se3", "sim3")
DEFAULT_RPE_DISTANCES = (10.0, 20.0, 50.0)
SEGMENT_LENGTHS_M = (10.0, 20.0, 40.0, 80.0)  # KITTI-style lengths scaled to 100-160 m drives
SEGMENT_MAX_SHARE = 0.5  # a length is used when it is at most this share of the drive's GT path
SEGMENT_FRACTIONS = (0.125, 0.25, 0.5)  # of the path, for drives too short for 10 m segments
SEGMENT_STEP_FRAMES = 1
DRIFT_WINDOW_FRAMES = 10  # 1 s at the suites' 10 Hz, about 10 m at their speeds
SYNC_MAX_DIFF = 1e-3  # seconds; our timestamps are written by us, so they match exactly


class EvalError(PlvoError):
    pass


@dataclass
class Stats:
    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int

    @classmethod
    def of(cls, values: np.ndarray) -> "Stats":
        v = np.asarray(values, dtype=np.float64)
        if v.size == 0:
            raise EvalError("no values to compute statistics of (empty trajectory overlap?)")
        return cls(
            float(np.sqrt(np.mean(v**2))),
            float(np.mean(v)),
            float(np.median(v)),
            float(np.std(v)),
            float(np.min(v)),
            float(np.max(v)),
            int(v.size),
        )

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def to_evo(timestamps: np.ndarray, poses: np.ndarray) -> PoseTrajectory3D:
    """(N,) seconds + (N, 4, 4) T_world_cam -> evo trajectory."""
    poses = np.asarray(poses, dtype=np.float64)
    ts = np.asarray(timestamps, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(ts):
        raise EvalError(f"poses must be (N, 4, 4) with N timestamps, got {poses.shape} and {ts.shape}")
    return PoseTrajectory3D(poses_se3=list(poses), timestamps=ts)


def read_tum(path: str | Path) -> PoseTrajectory3D:
    p = Path(path)
    if not p.is_file():
        raise EvalError(f"{p}: trajectory file not found (expected TUM 't x y z qx qy qz qw' lines)")
    try:
        return file_interface.read_tum_trajectory_file(str(p))
    except Exception as e:  # evo raises its own FileInterfaceException on bad rows
        raise EvalError(f"{p}: not a TUM trajectory ({e})") from e


def associate(
    gt: PoseTrajectory3D, est: PoseTrajectory3D, max_diff: float = SYNC_MAX_DIFF
) -> tuple[PoseTrajectory3D, PoseTrajectory3D]:
    try:
        ref, e = sync.associate_trajectories(gt, est, max_diff=max_diff)
    except Exception as ex:
        raise EvalError(f"cannot associate estimate with GT by timestamp ({ex})") from ex
    return ref, e


def align_est(gt: PoseTrajectory3D, est: PoseTrajectory3D, align: str) -> PoseTrajectory3D:
    if align not in ALIGNMENTS:
        raise EvalError(f"align: expected one of {', '.join(ALIGNMENTS)}, got {align!r}")
    est = copy.deepcopy(est)
    if align != "none":
        try:
            est.align(gt, correct_scale=(align == "sim3"))
        except Exception as e:  # evo GeometryException: e.g. a straight (collinear) path
            raise EvalError(f"align={align!r}: Umeyama alignment failed ({e})") from e
    return est


def ape(gt: PoseTrajectory3D, est: PoseTrajectory3D, align: str = "none") -> dict:
    """ATE = APE on the translation part. Returns stats plus the per-pose time series."""
    ref, e = associate(gt, est)
    e = align_est(ref, e, align)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((ref, e))
    out = Stats.of(m.error).to_dict()
    out["align"] = align
    out["timestamps"] = np.asarray(ref.timestamps, dtype=np.float64)
    out["errors"] = np.asarray(m.error, dtype=np.float64)
    return out


def _path_lengths(positions: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def rpe_frames(gt: PoseTrajectory3D, est: PoseTrajectory3D, delta: int = 1) -> dict:
    """Relative pose error between poses ``delta`` frames apart (no alignment needed)."""
    ref, e = associate(gt, est)
    out: dict = {"delta_frames": int(delta)}
    if ref.num_poses <= delta:
        return {**out, "trans_m": None, "rot_deg": None}
    for key, rel in (
        ("trans_m", metrics.PoseRelation.translation_part),
        ("rot_deg", metrics.PoseRelation.rotation_angle_deg),
    ):
        m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=False)
        m.process_data((ref, e))
        out[key] = Stats.of(m.error).to_dict()
    return out


def rpe_distance(gt: PoseTrajectory3D, est: PoseTrajectory3D, delta_m: float) -> dict | None:
    """KITTI-style drift over ``delta_m`` metres of GT path; None when the path is shorter."""
    ref, e = associate(gt, est)
    lengths = _path_lengths(ref.positions_xyz)
    if lengths[-1] < delta_m:
        return None
    tol = 0.1
    try:
        pairs = metrics.id_pairs_from_delta(ref.poses_se3, delta_m, metrics.Unit.meters, tol, all_pairs=True)
    except Exception:
        return None
    if not pairs:
        return None
    seg = np.array([lengths[j] - lengths[i] for i, j in pairs])
    res = {}
    for key, rel in (("t", metrics.PoseRelation.translation_part), ("r", metrics.PoseRelation.rotation_angle_deg)):
        m = metrics.RPE(
            rel,
            delta=delta_m,
            delta_unit=metrics.Unit.meters,
            rel_delta_tol=tol,
            all_pairs=True,
            pairs_from_reference=True,
        )
        m.process_data((ref, e))
        if len(m.error) != len(seg):  # same pair rule as above; guard against evo changes
            raise EvalError(f"evo RPE returned {len(m.error)} pairs, expected {len(seg)}")
        res[key] = np.asarray(m.error)
    return {
        "delta_m": float(delta_m),
        "n_pairs": int(len(seg)),
        "trans_pct": float(np.mean(res["t"] / seg) * 100.0),
        "rot_deg_per_100m": float(np.mean(res["r"] / seg) * 100.0),
        "trans_m": Stats.of(res["t"]).to_dict(),
    }


def evaluate_trajectory(
    gt: PoseTrajectory3D, est: PoseTrajectory3D, align: str = "none", rpe_distances=DEFAULT_RPE_DISTANCES
) -> dict:
    """All trajectory numbers of one run, JSON-ready (the APE series is returned separately
    under ``ape_series`` as arrays; callers that write JSON drop or convert it). Frames the
    estimate leaves out are held at its last pose first (:func:`fill_lost`)."""
    est, n_filled = fill_lost(gt, est)
    a = ape(gt, est, align)
    ref, e = associate(gt, est)
    length = float(_path_lengths(ref.positions_xyz)[-1])
    series = {"timestamps": a.pop("timestamps"), "errors": a.pop("errors")}
    G, E = np.asarray(ref.poses_se3), np.asarray(e.poses_se3)
    return {
        "align": align,
        "path_length_m": length,
        "n_poses": int(ref.num_poses),
        "lost_frames": {"n_filled": n_filled, "policy": LOST_POLICY},
        "ate": a,
        "rpe_frame": rpe_frames(gt, est, 1),
        "rpe_distance": {f"{d:g}m": rpe_distance(gt, est, d) for d in rpe_distances},
        "segments": kitti_segments(G, E),
        "drift_window": drift_windows(G, E),
        "ape_series": series,
    }


# ----------------------------------------------------------------------------- lost frames

LOST_POLICY = (
    "counted in every metric: a frame the VO lost has its constant-velocity prediction; "
    "a frame missing from the estimate holds the last estimate before it"
)


def fill_lost(
    gt: PoseTrajectory3D, est: PoseTrajectory3D, max_diff: float = SYNC_MAX_DIFF
) -> tuple[PoseTrajectory3D, int]:
    """``est`` with a pose at every GT timestamp: a GT frame without an estimate within
    ``max_diff`` s holds the last estimate before it (before the first estimate: the
    first). Returns the filled trajectory and how many frames were filled (0: ``est``
    as given)."""
    ts_e = np.asarray(est.timestamps, dtype=np.float64)
    if ts_e.size == 0:
        raise EvalError("the estimate has no poses")
    order = np.argsort(ts_e, kind="stable")
    ts_e, poses = ts_e[order], np.asarray(est.poses_se3)[order]
    ts_g = np.asarray(gt.timestamps, dtype=np.float64)
    near = np.clip(np.searchsorted(ts_e, ts_g - max_diff, "left"), 0, len(ts_e) - 1)
    matched = np.abs(ts_e[near] - ts_g) <= max_diff
    if matched.all():
        return est, 0
    held = np.clip(np.searchsorted(ts_e, ts_g, "right") - 1, 0, len(ts_e) - 1)
    pick = np.where(matched, near, held)
    return PoseTrajectory3D(poses_se3=list(poses[pick]), timestamps=ts_g.copy()), int((~matched).sum())


# ----------------------------------------------------------------------------- segment drift


def _relative_errors(G: np.ndarray, E: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (deg) of inv(G_i^-1 G_j) (E_i^-1 E_j) for index arrays
    i, j: the error of the estimate's motion from frame i to j, in frame i's GT-aligned view."""
    dG = np.einsum("nab,nbc->nac", _inv(G[i]), G[j])
    dE = np.einsum("nab,nbc->nac", _inv(E[i]), E[j])
    err = np.einsum("nab,nbc->nac", _inv(dG), dE)
    cos = np.clip((np.trace(err[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return np.linalg.norm(err[:, :3, 3], axis=1), np.degrees(np.arccos(cos))


def _inv(T: np.ndarray) -> np.ndarray:
    """Inverse of each rigid (n, 4, 4) transform."""
    out = np.zeros_like(T)
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nab,nb->na", Rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def segment_lengths(path_m: float) -> tuple[list[float], str]:
    """The segment lengths of a drive with ``path_m`` metres of GT path, and the rule used."""
    fixed = [L for L in SEGMENT_LENGTHS_M if L <= SEGMENT_MAX_SHARE * path_m]
    if fixed:
        named = "/".join(f"{x:g}" for x in SEGMENT_LENGTHS_M)
        return fixed, f"fixed {named} m, each at most {SEGMENT_MAX_SHARE:g} of the path"
    if path_m <= 0:
        return [], "no path"
    return [f * path_m for f in SEGMENT_FRACTIONS], (
        f"fractions {'/'.join(f'{f:g}' for f in SEGMENT_FRACTIONS)} of a path shorter than "
        f"{SEGMENT_LENGTHS_M[0] / SEGMENT_MAX_SHARE:g} m"
    )


def kitti_segments(G: np.ndarray, E: np.ndarray, step: int = SEGMENT_STEP_FRAMES) -> dict | None:
    """KITTI-style segment errors of associated GT / estimated poses (N, 4, 4); None with
    fewer than 2 poses or no path (see the module doc for the lengths)."""
    G, E = np.asarray(G, np.float64), np.asarray(E, np.float64)
    if len(G) < 2:
        return None
    dist = _path_lengths(G[:, :3, 3])
    lengths, rule = segment_lengths(float(dist[-1]))
    per, ts, rs = {}, [], []
    starts = np.arange(0, len(G), max(1, int(step)))
    for L in lengths:
        j = np.searchsorted(dist, dist[starts] + L, "left")
        ok = j < len(G)
        if not ok.any():
            continue
        t, r = _relative_errors(G, E, starts[ok], j[ok])
        ts.append(t / L)
        rs.append(r / L)
        per[f"{L:g}m"] = {
            "n": int(ok.sum()),
            "trans_pct": float(100.0 * np.mean(t / L)),
            "rot_deg_per_100m": float(100.0 * np.mean(r / L)),
        }
    if not ts:
        return None
    t_all, r_all = np.concatenate(ts), np.concatenate(rs)
    return {
        "lengths_m": [float(x) for x in lengths],
        "length_rule": rule,
        "step_frames": int(step),
        "n_segments": int(len(t_all)),
        "trans_pct": float(100.0 * t_all.mean()),
        "rot_deg_per_100m": float(100.0 * r_all.mean()),
        "per_length": per,
    }


def drift_windows(G: np.ndarray, E: np.ndarray, window: int = DRIFT_WINDOW_FRAMES) -> dict | None:
    """Drift of the estimate restarted at the GT pose every ``window`` frames (approximated
    from the open-loop estimate, see the module doc); a drive shorter than one window gets
    one window of its length. None with fewer than 2 poses."""
    G, E = np.asarray(G, np.float64), np.asarray(E, np.float64)
    n = len(G)
    if n < 2:
        return None
    w = min(int(window), n - 1)
    s = np.arange(0, n - w, w)
    t, r = _relative_errors(G, E, s, s + w)
    dist = _path_lengths(G[:, :3, 3])
    path = float(np.sum(dist[s + w] - dist[s]))
    # every frame inside each window, relative to the window's start: the restarted estimate's positions
    k = (s[:, None] + np.arange(1, w + 1)[None, :]).ravel()
    t_all, _ = _relative_errors(G, E, np.repeat(s, w), k)
    return {
        "window_frames": w,
        "n_windows": int(len(s)),
        "path_m": path,
        "trans_pct": float(100.0 * t.sum() / path) if path > 0 else None,
        "rot_deg_per_100m": float(100.0 * r.sum() / path) if path > 0 else None,
        "trans_m": float(t.mean()),
        "rot_deg": float(r.mean()),
        "ate_m": float(np.sqrt(np.mean(t_all**2))),
        "restart": "approximated: windows of the open-loop estimate aligned to GT at their start",
    }
