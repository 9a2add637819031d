"""BEV maps as colour images, the same in the report's figures and in predictions.mcap.

Moving is red, static blue (the paper's colours), moving drawn over static
where a cell is both; the ego is a white triangle at the bottom centre,
pointing forward (up, the far range being row 0).
"""

from __future__ import annotations

import cv2
import numpy as np

from bevmod_core.grid import BEVGrid

BACKGROUND = (24, 24, 24)
MOVING = (230, 40, 40)
STATIC = (40, 90, 230)
EGO = (255, 255, 255)


def bev_image(moving: np.ndarray, static: np.ndarray, grid: BEVGrid, scale: int = 2) -> np.ndarray:
    """RGB uint8 image of boolean moving/static layers, ``scale`` pixels per cell, with the ego marked."""
    image = np.empty((*grid.shape, 3), np.uint8)
    image[:] = BACKGROUND
    image[np.asarray(static, bool)] = STATIC
    image[np.asarray(moving, bool)] = MOVING
    image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
    col, row = grid.to_pixel(np.array([0.0]), np.array([grid.z_min]))
    tip_x, base_y = float(col[0]) * scale, float(row[0]) * scale
    size = max(4.0, 1.5 / grid.cell * scale)  # about 1.5 m tall, visible on any grid
    triangle = np.array([[tip_x, base_y - size], [tip_x - size / 2, base_y], [tip_x + size / 2, base_y]])
    cv2.fillPoly(image, [np.round(triangle).astype(np.int32)], EGO, lineType=cv2.LINE_AA)
    return image


def encode_png(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG")
    return data.tobytes()
