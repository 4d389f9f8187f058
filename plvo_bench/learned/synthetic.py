"""Synthetic training / test pairs with exact ground truth: a procedurally textured image
and a random homography warp of it (SuperPoint-style homographic adaptation)."""

from __future__ import annotations

import cv2
import numpy as np


def textured_image(
    rng: np.random.Generator, width: int = 160, height: int = 120, n_rects: int = 12, n_lines: int = 8
) -> np.ndarray:
    """uint8 (H, W): blurred noise background, random filled rectangles and line strokes
    (corners for the point detector, straight edges for the line detector)."""
    bg = cv2.GaussianBlur(rng.random((height, width)).astype(np.float32), (0, 0), 3.0)
    img = ((bg - bg.min()) / (np.ptp(bg) + 1e-9) * 120 + 60).astype(np.uint8)
    for _ in range(n_rects):
        x0, y0 = rng.integers(0, width - 8), rng.integers(0, height - 8)
        w, h = rng.integers(6, max(7, width // 3)), rng.integers(6, max(7, height // 3))
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + w), int(y0 + h)), int(rng.integers(0, 256)), -1)
    for _ in range(n_lines):
        p = rng.integers(0, [width, height, width, height])
        cv2.line(
            img, (int(p[0]), int(p[1])), (int(p[2]), int(p[3])), int(rng.integers(0, 256)), int(rng.integers(1, 4))
        )
    noise = rng.normal(0, 3, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def random_homography(rng: np.random.Generator, width: int, height: int, strength: float = 0.12) -> np.ndarray:
    """3x3 homography moving each image corner by up to ``strength`` x the image size."""
    src = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]], np.float32)
    jitter = rng.uniform(-strength, strength, (4, 2)) * np.array([width, height])
    return cv2.getPerspectiveTransform(src, (src + jitter).astype(np.float32)).astype(np.float64)


def warp_image(image: np.ndarray, H: np.ndarray) -> np.ndarray:
    # Pixel centres are integer coordinates in both OpenCV's warp and our convention.
    return cv2.warpPerspective(
        image, H, (image.shape[1], image.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )


def warp_points(pts: np.ndarray, H: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return pts
    return cv2.perspectiveTransform(pts[None], H)[0]


def warp_lines(lines: np.ndarray, H: np.ndarray) -> np.ndarray:
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 4)
    return warp_points(lines.reshape(-1, 2), H).reshape(-1, 4)


def homography_pair(
    rng: np.random.Generator, width: int = 160, height: int = 120, strength: float = 0.12
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> (image0, image1, H_1_from_0)."""
    img0 = textured_image(rng, width, height)
    H = random_homography(rng, width, height, strength)
    return img0, warp_image(img0, H), H
