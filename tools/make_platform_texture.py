"""Regenerate cnn_ibvs_ros/simulation/assets/platform_texture.png (deterministic).

The platform's surface: low-contrast (+-6 % brightness) grey blotches at ~2, 5 and 15 mm plus
streaks along x, like a sand-blasted / brushed steel plate. The block stays close in colour;
the texture gives the camera the kind of fine surface detail a real platform has.
"""
from pathlib import Path

import cv2
import numpy as np

OUT = Path(__file__).resolve().parents[1] / 'cnn_ibvs_ros' / 'assets' / 'platform_texture.png'


def main():
    rng = np.random.default_rng(20261214)
    height, width = 768, 960   # spans the 0.60 x 0.48 m top once: 0.625 mm per texel
    base = np.zeros((height, width), np.float32)
    for sigma, amp in ((24, 0.5), (8, 0.35), (3, 0.25)):
        noise = cv2.GaussianBlur(rng.standard_normal((height, width)).astype(np.float32), (0, 0), sigma)
        base += amp * noise / noise.std()
    streak = cv2.GaussianBlur(rng.standard_normal((height, width)).astype(np.float32), (0, 0),
                              sigmaX=40, sigmaY=1.2)
    base += 0.35 * streak / streak.std()
    base /= base.std()
    grey = np.array([0.50, 0.51, 0.53])
    rgb = np.clip(grey[None, None, :] * (1 + 0.06 * base[..., None]), 0, 1)
    cv2.imwrite(str(OUT), (rgb[..., ::-1] * 255).round().astype(np.uint8),
                [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f'wrote {OUT}')


if __name__ == '__main__':
    main()
