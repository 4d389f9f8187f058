"""ORB-SLAM3 (stereo) as an external peer method, through the optional ``pyorbslam3`` wheel.

``pyorbslam3`` is GPL-3.0: it stays an optional extra (``pip install 'plvo-bench[orbslam3]'``),
is imported only inside the child process below, and is never vendored.

Why a subprocess per sequence:
* a second ``Slam`` in the same process silently keeps the first one's camera settings
  (measured: all frames "OK", ATE 1.1 m instead of cm) and its memory is never freed;
* ORB-SLAM3 ends the whole process on a bad settings file instead of raising.
Parent and child talk through files in ``out_dir``: ``orbslam3_job.json`` (in),
``orbslam3_track.npz`` + ``orbslam3_done.json`` (out), ``orbslam3.log`` (ORB-SLAM's chatter).

ORB-SLAM3's world is the first left camera (OpenCV axes, metres); we map it to our world by
left-multiplying the GT start pose ``poses_left[0]``. Frames without a valid pose get a
constant-velocity pose and status ``fallback``. When ORB-SLAM3 starts a new map after losing
track, the new map's first pose is the identity; we re-anchor that map at our predicted pose,
so later frames continue the trajectory instead of jumping back to the start.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata as md
import importlib.util
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from ..conventions import StereoRig, invert
from ..dataset.reader import Sequence
from ..errors import PlvoError
from .geometry import nearest_pose
from .orb_vocab import vocab_info
from .types import FrameRecord, VOResult

INSTALL_HINT = (
    "ORB-SLAM3 needs the optional GPL-3.0 extra: "
    "pip install 'plvo-bench[orbslam3]'  (or: pip install pyorbslam3==0.1.1)"
)
TRACKED_STATES = ("OK", "OK_KLT")
JOB, TRACK, DONE, LOG = "orbslam3_job.json", "orbslam3_track.npz", "orbslam3_done.json", "orbslam3.log"


class OrbSlamError(PlvoError):
    pass


@dataclass
class OrbSlamConfig:
    """ORB-SLAM3 settings (legacy settings-file keys in comments).

    Defaults start from ORB-SLAM3's own stereo examples (Examples/Stereo): 1200 features
    as in EuRoC.yaml, the example nearest our 640x480 images (752x480; KITTI's use 2000 at
    1241x376), 8 levels at scale 1.2, FAST thresholds 20 / 7. ThDepth stays 40 baselines
    rather than the examples' 35: on the default drive (3 runs each, ATE m) 1200/35 gave
    0.38-0.69 in clear and 0.07-0.19 in glare, 1200/40 0.029-0.037 and 0.07-0.23, 1000/40
    0.08-0.20 and 0.052-0.056, 2000/35 0.08-0.09 in clear. At 35 (17.5 m with our 0.5 m
    baseline) too few points count as close for stereo initialisation on these streets."""

    n_features: int = 1200  # ORBextractor.nFeatures
    scale_factor: float = 1.2  # ORBextractor.scaleFactor
    # ORBextractor.nLevels; None = ORB-SLAM3's usual 8, or as many as small images allow
    n_levels: int | None = None
    ini_th_fast: int = 20  # ORBextractor.iniThFAST
    min_th_fast: int = 7  # ORBextractor.minThFAST
    th_depth: float = 40.0  # ThDepth: close/far point threshold in baselines
    fps: float | None = None  # Camera.fps; None = from the timestamps
    extra_settings: dict | None = None  # raw legacy keys that override the generated ones


def require_pyorbslam3() -> None:
    if importlib.util.find_spec("pyorbslam3") is None:
        raise OrbSlamError(f"pyorbslam3 is not installed. {INSTALL_HINT}")


# ----------------------------------------------------------------------------- settings


def _yaml_value(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else str(v)
    return f'"{v}"'


def settings_dict(rig: StereoRig, fps: float, cfg: OrbSlamConfig) -> dict:
    """Legacy-format settings for a rectified pair (the v1.0 format aborts without Camera2.*)."""
    K = rig.intrinsics
    s = {
        "Camera.type": "PinHole",
        "Camera.fx": float(K.fx),
        "Camera.fy": float(K.fy),
        "Camera.cx": float(K.cx),
        "Camera.cy": float(K.cy),
        "Camera.k1": 0.0,
        "Camera.k2": 0.0,
        "Camera.p1": 0.0,
        "Camera.p2": 0.0,
        "Camera.width": int(K.width),
        "Camera.height": int(K.height),
        "Camera.fps": float(fps),
        "Camera.bf": float(rig.baseline * K.fx),  # baseline (m) x fx (px)
        "Camera.RGB": 0,
        "ThDepth": float(cfg.th_depth),
        "ORBextractor.nFeatures": int(cfg.n_features),
        "ORBextractor.scaleFactor": float(cfg.scale_factor),
        "ORBextractor.nLevels": pyramid_levels(K.width, K.height, cfg),
        "ORBextractor.iniThFAST": int(cfg.ini_th_fast),
        "ORBextractor.minThFAST": int(cfg.min_th_fast),
        # read by ORB-SLAM's map drawer even without a viewer
        "Viewer.KeyFrameSize": 0.05,
        "Viewer.KeyFrameLineWidth": 1.0,
        "Viewer.GraphLineWidth": 0.9,
        "Viewer.PointSize": 2.0,
        "Viewer.CameraSize": 0.08,
        "Viewer.CameraLineWidth": 3.0,
        "Viewer.ViewpointX": 0.0,
        "Viewer.ViewpointY": -0.7,
        "Viewer.ViewpointZ": -1.8,
        "Viewer.ViewpointF": 500.0,
    }
    s.update(cfg.extra_settings or {})
    return s


def settings_yaml(settings: dict) -> str:
    return "%YAML:1.0\n" + "".join(f"{k}: {_yaml_value(v)}\n" for k, v in settings.items())


# ORB-SLAM3's extractor keeps a 16 px border on each side of every pyramid level; a level
# smaller than that aborts the process (std::length_error; measured at 96x72: nLevels 5 ok, 6 aborts).
MIN_LEVEL_SIDE_PX = 32


def max_pyramid_levels(width: int, height: int, scale_factor: float) -> int:
    n = 1
    while min(width, height) / scale_factor**n > MIN_LEVEL_SIDE_PX:
        n += 1
    return n


DEFAULT_LEVELS = 8


def pyramid_levels(width: int, height: int, cfg: OrbSlamConfig) -> int:
    """The nLevels used: the configured value, else 8 capped to what the image size allows."""
    if cfg.n_levels is not None:
        return int(cfg.n_levels)
    return min(DEFAULT_LEVELS, max_pyramid_levels(width, height, cfg.scale_factor))


def _check_inputs(rig: StereoRig, timestamps: np.ndarray, poses: np.ndarray, where: str, cfg: OrbSlamConfig) -> None:
    K = rig.intrinsics
    n_max = max_pyramid_levels(K.width, K.height, cfg.scale_factor)
    if cfg.n_levels is not None and cfg.n_levels > n_max:
        raise OrbSlamError(
            f"{where}: ORB-SLAM3 setting ORBextractor.nLevels: expected <= {n_max} for "
            f"{K.width}x{K.height} images at scale {cfg.scale_factor} (the coarsest level "
            f"must exceed {MIN_LEVEL_SIDE_PX} px or ORB-SLAM3 aborts), got {cfg.n_levels}"
        )
    if not (K.fx > 0 and K.fy > 0 and rig.baseline > 0):
        raise OrbSlamError(
            f"{where}: rig: expected fx, fy, baseline > 0, got fx={K.fx}, fy={K.fy}, baseline={rig.baseline}"
        )
    if len(timestamps) < 2 or np.any(np.diff(timestamps) <= 0):
        raise OrbSlamError(f"{where}: timestamps: expected >= 2 strictly increasing values")
    if poses.shape != (len(timestamps), 4, 4):
        raise OrbSlamError(f"{where}: poses_left: expected shape ({len(timestamps)}, 4, 4), got {poses.shape}")


# ----------------------------------------------------------------------------- parent side


def _spill_frames(seq, n: int, folder: Path) -> dict:
    """Write an in-memory sequence's frames as .npy stacks the child can memory-map."""
    f0 = seq.frame(0)
    shape = (n,) + np.asarray(f0.left).shape[:2]
    paths = {"left": folder / "orbslam3_left.npy", "right": folder / "orbslam3_right.npy"}
    mm = {s: np.lib.format.open_memmap(p, mode="w+", dtype=np.uint8, shape=shape) for s, p in paths.items()}
    for i in range(n):
        fr = f0 if i == 0 else seq.frame(i)
        mm["left"][i], mm["right"][i] = _gray(fr.left), _gray(fr.right)
    for m in mm.values():
        m.flush()
    return {k: str(v) for k, v in paths.items()}


def _gray(img) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise OrbSlamError(f"stereo frame: expected uint8 gray images, got {img.dtype}")
    return np.ascontiguousarray(img)


def _tail(path: Path, n_chars: int = 3000) -> str:
    if not path.exists():
        return "(no log)"
    text = path.read_text(errors="replace")
    return text[-n_chars:]


_REASON_MARKERS = (
    "error",
    "doesn't exist",
    "does not exist",
    "not a real",
    "wrong path",
    "failure",
    "failed",
    "exception",
    "terminate",
)


def _reasons(path: Path) -> str:
    """ORB-SLAM3's own complaint lines from the log (it prints them, then exits)."""
    if not path.exists():
        return ""
    lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines()]
    hits = [ln for ln in lines if ln and any(m in ln.lower() for m in _REASON_MARKERS)]
    return "; ".join(dict.fromkeys(hits))[:1000]


def _sequence_dir(sequence) -> Path | None:
    """Directory the child can re-open with ``Sequence.open`` (None for in-memory objects)."""
    if isinstance(sequence, (str, os.PathLike)):
        return Path(sequence).resolve()
    for attr in ("path", "dir", "root"):
        p = getattr(sequence, attr, None)
        if isinstance(p, (str, os.PathLike)) and Path(p).is_dir():
            return Path(p).resolve()
    return None


def _open_sequence(sequence):
    if isinstance(sequence, (str, os.PathLike)):
        return Sequence.open(sequence), str(sequence)
    return sequence, getattr(sequence, "path", "<in-memory sequence>")


def run_orbslam3(
    sequence_dir, *, vocab_path, out_dir, timeout_s: float | None = None, config: OrbSlamConfig | dict | None = None
) -> VOResult:
    """Run ORB-SLAM3 stereo on one sequence in a fresh subprocess; returns our VOResult.

    ``sequence_dir``: a dataset sequence directory (opened with ``Sequence.open``) or an
    already-open sequence object with the same interface (rig, timestamps, poses_left,
    frame(i).left/.right); frames of the latter are spilled to ``out_dir`` for the child.
    ``timeout_s``: wall-clock limit of the child (default 60 s + 1 s per frame).
    """
    require_pyorbslam3()
    cfg = config if isinstance(config, OrbSlamConfig) else OrbSlamConfig(**(config or {}))
    vocab_path = Path(vocab_path)
    if not vocab_path.is_file():
        raise OrbSlamError(f"{vocab_path}: vocabulary file not found (train one with 'plvo-bench orb-vocab')")
    seq, where = _open_sequence(sequence_dir)
    ts = np.asarray(seq.timestamps, dtype=np.float64)
    poses = np.asarray(seq.poses_left, dtype=np.float64)
    _check_inputs(seq.rig, ts, poses, where, cfg)
    n = len(ts)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in (TRACK, DONE, LOG):
        (out / name).unlink(missing_ok=True)

    fps = cfg.fps or float(1.0 / np.median(np.diff(ts)))
    settings = settings_dict(seq.rig, fps, cfg)
    (out / "orbslam3_settings.yaml").write_text(settings_yaml(settings))
    job = {
        "vocab": str(vocab_path.resolve()),
        "settings": str((out / "orbslam3_settings.yaml").resolve()),
        "timestamps": ts.tolist(),
        "out_dir": str(out.resolve()),
    }
    seq_dir = _sequence_dir(sequence_dir)
    if seq_dir is not None:
        job["sequence_dir"] = str(seq_dir)
    else:
        job["frames"] = _spill_frames(seq, n, out)
    (out / JOB).write_text(json.dumps(job))

    timeout = float(timeout_s) if timeout_s is not None else 60.0 + 1.0 * n
    env = dict(os.environ)
    pkg_root = str(Path(__file__).resolve().parents[2])  # so the child imports this same checkout
    env["PYTHONPATH"] = pkg_root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t0 = time.perf_counter()
    with open(out / LOG, "w") as log:
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "plvo_bench.vo.orbslam3", str(out / JOB)],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                timeout=timeout,
            )
        except subprocess.TimeoutExpired:  # subprocess.run has killed the child
            raise OrbSlamError(
                f"{where}: ORB-SLAM3 timed out after {timeout:.0f} s (log: {out / LOG}):\n{_tail(out / LOG)}"
            ) from None
        finally:
            for name in ("orbslam3_left.npy", "orbslam3_right.npy"):  # spilled frames are scratch
                (out / name).unlink(missing_ok=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0 or not (out / DONE).exists():
        reason = _reasons(out / LOG)
        raise OrbSlamError(
            f"{where}: ORB-SLAM3 child process failed with exit code {proc.returncode}"
            f"{': ' + reason if reason else ''} (settings {out / 'orbslam3_settings.yaml'}, "
            f"vocabulary {vocab_path}; full log {out / LOG}). Last output:\n{_tail(out / LOG, 1500)}"
        )
    done = json.loads((out / DONE).read_text())
    with np.load(out / TRACK) as z:
        track = {k: z[k] for k in z.files}
    return assemble_result(
        track,
        ts,
        poses[0],
        config={
            "orbslam3": asdict(cfg),
            "settings": settings,
            "vocab": _vocab_record(vocab_path),
            "child": {**done, "wall_s": round(wall, 3)},
            # the peer's temporal matches are internal to it: no precision / recall can be measured
            "matches_exposed": False,
        },  # no paths: this goes into run.json, which must not say where the files lay
    )


def _vocab_record(path: Path) -> dict:
    info = vocab_info(path)
    rec = {"file": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "params": info}
    rec["vocabulary"] = (
        "trained by plvo-bench orb-vocab (NOT the stock ORBvoc.txt)"
        if info
        else "user-supplied file without a plvo-bench sidecar (origin unknown)"
    )
    return rec


# ----------------------------------------------------------------------------- poses


def _const_velocity(T: list[np.ndarray]) -> np.ndarray:
    """The lost-frame prediction, kept a rigid motion: ORB-SLAM3's float32 poses are ~1e-7
    off SO(3), and the chain ``T[-1] @ (T[-2]^-1 @ T[-1])`` multiplies that by ~2.4 per lost
    frame (every fog drive of suites/nightly.toml crashed: 'SVD did not converge',
    'Non-positive determinant' after ~30 lost frames), as in our VO (vo.geometry.nearest_pose)."""
    if len(T) < 2:
        return T[-1].copy()
    return nearest_pose(T[-1] @ (invert(T[-2]) @ T[-1]))


def assemble_result(
    track: dict, timestamps: np.ndarray, T_world_start: np.ndarray, config: dict | None = None
) -> VOResult:
    """Child output -> VOResult in our world frame (see module docstring for the rules)."""
    valid, pose_wc = track["pose_valid"].astype(bool), track["pose_wc"]
    states = [str(s) for s in track["state"]]
    offs, kp = track["kpt_offsets"], track["kpts"]
    poses, records = [], []
    anchor = np.asarray(T_world_start, dtype=np.float64)
    was_tracked, n_reinit = False, 0
    for i, t in enumerate(timestamps):
        ok = bool(valid[i]) and states[i] in TRACKED_STATES
        P = pose_wc[i].astype(np.float64)
        if not ok:
            T, status = (anchor.copy() if i == 0 else _const_velocity(poses)), "fallback"
        elif i > 0 and not was_tracked and np.allclose(P, np.eye(4), atol=1e-6):
            # a new ORB-SLAM3 map starts at identity: pin it to where we think we are
            T = _const_velocity(poses)
            anchor, status, n_reinit = T @ invert(P), "fallback", n_reinit + 1
        else:
            T, status = anchor @ P, ("init" if i == 0 else "ok")
        was_tracked = ok
        poses.append(T)
        records.append(
            FrameRecord(
                index=i,
                timestamp=float(t),
                status=status,
                kpts_prev=records[-1].kpts_cur if records else np.zeros((0, 2), np.float32),
                kpts_cur=kp[offs[i] : offs[i + 1]].astype(np.float32),
                n_point_inliers=int(track["num_tracked_points"][i]),
                timings={"track": float(track["t_track"][i])},
            )
        )
    cfg = dict(config or {})
    cfg.update(
        {
            "n_reinit": n_reinit,
            "states": states,
            "note": "n_point_inliers = ORB-SLAM3 num_tracked_points; kpts_cur = all ORB keypoints "
            "of the frame; no point_matches (ORB-SLAM3 does not expose them)",
        }
    )
    return VOResult(
        method="orbslam3",
        mode="points",
        mask="none",
        timestamps=np.asarray(timestamps, dtype=np.float64),
        T_world_left=np.stack(poses),
        records=records,
        config=cfg,
    )


# ----------------------------------------------------------------------------- child side


def _frame_source(job: dict):
    if "frames" in job:
        left = np.load(job["frames"]["left"], mmap_mode="r")
        right = np.load(job["frames"]["right"], mmap_mode="r")
        return lambda i: (np.ascontiguousarray(left[i]), np.ascontiguousarray(right[i]))
    seq = Sequence.open(job["sequence_dir"])

    def get(i):
        if hasattr(seq, "image"):  # images only: skips loading depth/instance/line GT
            return _gray(seq.image("left", i)), _gray(seq.image("right", i))
        fr = seq.frame(i)
        return _gray(fr.left), _gray(fr.right)

    return get


def _child_main(job_path: str) -> int:
    import pyorbslam3 as pos  # only ever imported here, in the child process

    job = json.loads(Path(job_path).read_text())
    out = Path(job["out_dir"])
    ts = job["timestamps"]
    get = _frame_source(job)
    t0 = time.perf_counter()
    slam = pos.Slam(job["vocab"], job["settings"], pos.Sensor.STEREO, use_viewer=False)
    load_s = time.perf_counter() - t0
    n = len(ts)
    valid = np.zeros(n, bool)
    pose_wc = np.tile(np.eye(4), (n, 1, 1))
    state, n_tracked, t_track, kpts, offs = [], np.zeros(n, np.int64), np.zeros(n), [], [0]
    for i in range(n):
        left, right = get(i)
        t = time.perf_counter()
        res = slam.track_stereo(left, right, float(ts[i]))
        t_track[i] = time.perf_counter() - t
        valid[i] = bool(res.pose_valid)
        if res.pose_valid:
            pose_wc[i] = np.asarray(res.pose_wc, dtype=np.float64)
        state.append(res.state.name)
        n_tracked[i] = int(res.num_tracked_points)
        k = np.asarray(slam.tracked_keypoints(), np.float32).reshape(-1, 2)
        kpts.append(k)
        offs.append(offs[-1] + len(k))
    t = time.perf_counter()
    slam.shutdown()
    shutdown_s = time.perf_counter() - t
    np.savez(
        out / TRACK,
        pose_valid=valid,
        pose_wc=pose_wc,
        state=np.array(state),
        num_tracked_points=n_tracked,
        t_track=t_track,
        kpts=np.concatenate(kpts),
        kpt_offsets=np.asarray(offs, np.int64),
    )
    (out / DONE).write_text(
        json.dumps(
            {
                "load_s": round(load_s, 3),
                "shutdown_s": round(shutdown_s, 3),
                "pyorbslam3": md.version("pyorbslam3"),
                "pid": os.getpid(),
            }
        )
    )
    return 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="internal: one ORB-SLAM3 run (child process)")
    ap.add_argument("job")
    sys.exit(_child_main(ap.parse_args().job))
