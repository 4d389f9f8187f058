"""File formats of the dataset: atomic writes, PNG/NPZ/EXR arrays, TUM/KITTI poses, calibration.

Every reader raises :class:`DatasetError` naming the file and what was wrong.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np

from ..atomic import atomic_path, write_json
from ..conventions import Intrinsics, StereoRig, quat_xyzw_to_rotmat, rotmat_to_quat_xyzw
from ..errors import DatasetError

# ----------------------------------------------------------------------------- atomic writes


def atomic_write_bytes(path, data: bytes) -> None:
    """Write via :func:`plvo_bench.atomic.atomic_path`: the final name only ever holds a
    complete file (atomic against the process being killed, not against power loss)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def read_json(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing file")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(path, f"invalid JSON ({e})") from None


# ----------------------------------------------------------------------------- arrays


def encode_png(img: np.ndarray) -> bytes:
    """uint8 gray (H, W), uint8 RGB (H, W, 3) or uint16 gray (H, W) -> PNG bytes."""
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG needs uint8 or uint16, got {img.dtype}")
    if img.ndim == 3:
        img = img[..., ::-1]  # OpenCV stores BGR
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def write_png(path, img: np.ndarray) -> None:
    atomic_write_bytes(path, encode_png(img))


def read_png(path, *, dtype, shape: tuple[int, ...] | None = None) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing file")
    buf = np.frombuffer(path.read_bytes(), np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise DatasetError(path, "cannot decode PNG (truncated or corrupt)")
    if img.ndim == 3:
        img = img[..., ::-1].copy()
    if img.dtype != dtype:
        raise DatasetError(path, f"dtype {img.dtype}, expected {np.dtype(dtype)}")
    if shape is not None and img.shape != tuple(shape):
        raise DatasetError(path, f"shape {img.shape}, expected {tuple(shape)}")
    return img


def write_npz(path, **arrays: np.ndarray) -> None:
    bio = io.BytesIO()
    np.savez_compressed(bio, **arrays)  # type: ignore[arg-type]  # numpy stub: **kwds typed as allow_pickle
    atomic_write_bytes(path, bio.getvalue())


def read_npz(path, keys=None) -> dict[str, np.ndarray]:
    """All arrays of an .npz (or the listed ``keys``, each required)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing file")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in (keys or ()) if k not in z.files]
            if missing:
                raise DatasetError(path, f"missing array(s) {missing}, has {sorted(z.files)}")
            return {k: z[k] for k in (keys or z.files)}
    except DatasetError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise DatasetError(path, f"cannot read npz (truncated or corrupt: {e})") from None


def write_exr(path, img: np.ndarray) -> None:
    """float32 (H, W, 3) linear RGB -> OpenEXR via Mitsuba's Bitmap (OpenCV pip builds lack EXR)."""
    import mitsuba as mi

    with atomic_path(path) as tmp:
        mi.Bitmap(np.ascontiguousarray(img, dtype=np.float32)).write(str(tmp), mi.Bitmap.FileFormat.OpenEXR)


def read_exr(path) -> np.ndarray:
    import mitsuba as mi

    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing file")
    try:
        return np.array(mi.Bitmap(str(path)), dtype=np.float32)
    except RuntimeError as e:
        raise DatasetError(path, f"cannot decode EXR ({e})") from None


# ----------------------------------------------------------------------------- poses


def _fmt(x: float) -> str:
    return repr(float(x))  # shortest string that round-trips the float exactly


def _check_poses(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (N, 4, 4), got {poses.shape}")
    return poses


def tum_text(timestamps: np.ndarray, poses: np.ndarray) -> str:
    poses = _check_poses(poses)
    lines = []
    for t, T in zip(np.asarray(timestamps, dtype=np.float64), poses):
        q = rotmat_to_quat_xyzw(T[:3, :3])
        lines.append(" ".join(_fmt(v) for v in (t, *T[:3, 3], *q)))
    return "\n".join(lines) + "\n"


def write_tum(path, timestamps: np.ndarray, poses: np.ndarray) -> None:
    atomic_write_text(path, tum_text(timestamps, poses))


def _read_utf8(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise DatasetError(path, f"not UTF-8 text (byte {e.start}: {e.reason})") from None


def _load_table(path, ncols: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing file")
    rows = []
    for k, line in enumerate(_read_utf8(path).splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != ncols:
            raise DatasetError(path, f"line {k}: {len(parts)} values, expected {ncols}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise DatasetError(path, f"line {k}: not a number") from None
    a = np.array(rows, dtype=np.float64).reshape(-1, ncols)
    if not np.all(np.isfinite(a)):
        raise DatasetError(path, "NaN or infinite value")
    return a


def read_tum(path) -> tuple[np.ndarray, np.ndarray]:
    """TUM file -> (timestamps (N,), T_world_cam (N, 4, 4))."""
    a = _load_table(path, 8)
    q = a[:, 4:8]
    norm = np.linalg.norm(q, axis=1)
    if np.any(np.abs(norm - 1.0) > 1e-6):
        raise DatasetError(path, "quaternion not of unit norm")
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    if len(a):
        poses[:, :3, :3] = quat_xyzw_to_rotmat(q / norm[:, None])
    poses[:, :3, 3] = a[:, 1:4]
    return a[:, 0], poses


def kitti_text(poses: np.ndarray) -> str:
    poses = _check_poses(poses)
    return "\n".join(" ".join(_fmt(v) for v in T[:3, :4].reshape(-1)) for T in poses) + "\n"


def write_kitti(path, poses: np.ndarray) -> None:
    atomic_write_text(path, kitti_text(poses))


def read_kitti(path) -> np.ndarray:
    a = _load_table(path, 12)
    poses = np.tile(np.eye(4), (len(a), 1, 1))
    poses[:, :3, :4] = a.reshape(-1, 3, 4)
    return poses


def write_times(path, timestamps: np.ndarray) -> None:
    atomic_write_text(path, "".join(_fmt(t) + "\n" for t in np.asarray(timestamps, np.float64)))


def read_times(path) -> np.ndarray:
    return _load_table(path, 1)[:, 0]


# ----------------------------------------------------------------------------- calibration


def projection_matrices(rig: StereoRig) -> tuple[np.ndarray, np.ndarray]:
    """KITTI P0 (left) and P1 (right) of a rectified rig, in the left camera frame."""
    P0 = np.hstack([rig.intrinsics.K, np.zeros((3, 1))])
    P1 = P0.copy()
    P1[0, 3] = -rig.intrinsics.fx * rig.baseline
    return P0, P1


def write_calib(calib_txt, calib_json, rig: StereoRig) -> None:
    P0, P1 = projection_matrices(rig)
    txt = "".join(
        f"{name}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)) + "\n" for name, P in (("P0", P0), ("P1", P1))
    )
    atomic_write_text(calib_txt, txt)
    write_json(
        calib_json,
        {"intrinsics": rig.intrinsics.to_dict(), "baseline": rig.baseline, "T_left_right": rig.T_left_right.tolist()},
        sort_keys=True,
    )


def read_calib_txt(path) -> dict[str, np.ndarray]:
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, "missing file")
    out = {}
    for line in _read_utf8(path).splitlines():
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(v) for v in vals.split()]).reshape(3, 4)
        except ValueError:
            raise DatasetError(path, f"key '{key.strip()}': expected 12 numbers") from None
    return out


def read_calib_json(path) -> StereoRig:
    d = read_json(path)
    try:
        intr = Intrinsics.from_dict(d["intrinsics"])
        baseline = float(d["baseline"])
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(
            path, f"expected 'intrinsics' {{width, height, fx, fy, cx, cy}} and 'baseline' ({e!r})"
        ) from None
    _check_calib(path, d["intrinsics"], intr, baseline)
    return StereoRig(intr, baseline)


def _check_calib(path, raw: dict, intr: Intrinsics, baseline: float) -> None:
    """Sizes are whole pixels, focal lengths and baseline finite and positive, the principal
    point inside the image: anything else is a corrupt file, not a camera."""
    for k in ("width", "height"):
        v = raw[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or not 1 <= v <= 65536:
            raise DatasetError(path, f"intrinsics.{k}: expected a whole number of pixels in [1, 65536], got {v!r}")
    vals = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "baseline": baseline}
    bad = [k for k, v in vals.items() if not np.isfinite(v)]
    if bad:
        raise DatasetError(path, f"{', '.join(bad)}: NaN or infinite")
    if intr.fx <= 0 or intr.fy <= 0 or baseline <= 0:
        raise DatasetError(path, "intrinsics and baseline must be positive")
    if not (-0.5 <= intr.cx <= intr.width - 0.5 and -0.5 <= intr.cy <= intr.height - 0.5):
        raise DatasetError(path, f"principal point ({intr.cx}, {intr.cy}) outside the {intr.width}x{intr.height} image")
