"""Regenerates the OpenCV reference outputs for hardware/tests/preprocess_golden.rs.

    python3 -m venv /tmp/cvenv && /tmp/cvenv/bin/pip install opencv-python-headless
    /tmp/cvenv/bin/python hardware/tests/data/make_golden.py

Writes, next to this file: frame.png (a synthetic 640x480 TacTip-like camera frame: a lit
gradient, dark pins on a jittered grid, seeded noise), frame_rgb.png (a colour version),
and OpenCV's outputs of the lab's pipeline on them: gray.png (cvtColor RGB2GRAY of
frame_rgb), area.png (crop [80, 0, 560, 480) then resize 128x128 INTER_AREA) and
thresh.png (adaptiveThreshold MEAN_C, THRESH_BINARY, block 61, C 5 on area.png).
"""
import os

import cv2
import numpy as np

here = os.path.dirname(os.path.abspath(__file__))
rng = np.random.default_rng(7)
h, w = 480, 640
yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
frame = 120 + 80 * np.exp(-((xx - 330) ** 2 + (yy - 250) ** 2) / (2 * 220.0**2))
for gy in range(12, h, 26):
    for gx in range(92, 560, 26):
        cx = gx + rng.uniform(-4, 4)
        cy = gy + rng.uniform(-4, 4)
        r = rng.uniform(4, 8)
        d2 = (xx - cx) ** 2 + (yy - cy) ** 2
        frame -= 90 * np.exp(-d2 / (2 * r * r))
frame += rng.normal(0, 4, size=frame.shape)
frame[:, :80] = 5
frame[:, 560:] = 5
frame = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
cv2.imwrite(os.path.join(here, "frame.png"), frame)

tint = np.stack(
    [
        np.clip(frame.astype(np.int32) + rng.integers(-30, 30, frame.shape), 0, 255),
        frame.astype(np.int32),
        np.clip(frame.astype(np.int32) // 2 + 60, 0, 255),
    ],
    axis=-1,
).astype(np.uint8)  # R, G, B
rgb_small = tint[::4, ::4].copy()
cv2.imwrite(os.path.join(here, "frame_rgb.png"), cv2.cvtColor(rgb_small, cv2.COLOR_RGB2BGR))
cv2.imwrite(os.path.join(here, "gray.png"), cv2.cvtColor(rgb_small, cv2.COLOR_RGB2GRAY))

crop = frame[0:480, 80:560]
area = cv2.resize(crop, (128, 128), interpolation=cv2.INTER_AREA)
cv2.imwrite(os.path.join(here, "area.png"), area)
thresh = cv2.adaptiveThreshold(area, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, 61, 5)
cv2.imwrite(os.path.join(here, "thresh.png"), thresh)
print("opencv", cv2.__version__)
