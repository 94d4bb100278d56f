"""Ground colours of a world: a per-cell BGR texture plus a tiled sub-cell detail pattern.

Colours are chosen in OpenCV HSV (H 0..179, S and V 0..255) so that they meet the paper's HSV
thresholds the way real scenes do, before any per-episode camera jitter:

- healthy grass: H 38-64, S 100-170; worn patches (about a tenth of the lawn) are yellow-brown,
  H 18-27, S 50-85, which the grass detector misses, as it misses real worn grass;
- pavement (roads, paths, plazas): warm grey, S <= 28; parking lots: light concrete, V 165-200, with
  white stall lines (a dark asphalt lot would read as shade when sunlit, V < 100);
- every sunlit ground surface has V >= 120 and every shaded one V <= 80 (shade multiplies V by 0.48);
- fallen leaves (brown, H 10-18) near trees, on any surface.

The detail tile (2 cm texels, 10.24 m period) modulates brightness by up to about +-14% so that the
ground shows structure finer than a 0.25 m cell; the camera fades it out with distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from datatools.synth.world import GRASS, PARKING, PAVEMENT, World

SHADE_FACTOR = 0.48
SHADE_V_MAX = 80
SUN_V_MIN = 120
DETAIL_M_PER_TEXEL = 0.02
DETAIL_TEXELS = 512
DETAIL_AMPLITUDE = 0.14


@dataclass(frozen=True)
class WorldTexture:
    bgr: np.ndarray  # (rows, cols, 3) uint8, per world cell, shade included
    hsv_sunlit_v: np.ndarray  # (rows, cols) uint8: V the cell would have in sunlight
    worn: np.ndarray  # (rows, cols) bool: worn grass patches
    leaves: np.ndarray  # (rows, cols) bool
    detail: np.ndarray  # (DETAIL_TEXELS, DETAIL_TEXELS) float32 in [-1, 1]


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_cells: float) -> np.ndarray:
    """Gaussian-blurred white noise normalised to zero mean, unit std (made at reduced size if smooth)."""
    factor = max(1, int(sigma_cells // 4))
    small = (max(2, shape[0] // factor), max(2, shape[1] // factor))
    field = rng.standard_normal(small).astype(np.float32)
    s = sigma_cells / factor
    field = np.asarray(
        cv2.GaussianBlur(field, (0, 0), sigmaX=s, sigmaY=s, borderType=cv2.BORDER_REFLECT_101), np.float32
    )
    if factor > 1:
        field = np.asarray(cv2.resize(field, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR), np.float32)
    field -= field.mean()
    field /= max(float(field.std()), 1e-6)
    return field


def _tileable_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Smooth noise that wraps around (blurred in the Fourier domain), zero mean, unit std."""
    white = rng.standard_normal((n, n)).astype(np.float32)
    f = np.fft.fftfreq(n)
    g = np.exp(-2 * (np.pi * sigma) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * g)).astype(np.float32)
    out -= out.mean()
    out /= max(float(out.std()), 1e-6)
    return out


def build_texture(world: World) -> WorldTexture:
    rng = np.random.default_rng(np.random.SeedSequence([world.seed, 0x7E47]))
    shape = world.shape
    m = world.m_per_cell
    t = world.terrain
    n_fine = smooth_noise(rng, shape, 1.0)
    n_mid = smooth_noise(rng, shape, 1.0 / m)  # ~1 m blobs
    n_big = smooth_noise(rng, shape, 5.0 / m)  # ~5 m blobs
    n_patch = smooth_noise(rng, shape, 4.0 / m)

    h = np.zeros(shape, np.float32)
    s = np.zeros(shape, np.float32)
    v = np.zeros(shape, np.float32)

    grass = t == GRASS
    h[grass] = np.clip(51 + 7 * n_big + 3 * n_mid, 38, 64)[grass]
    s[grass] = np.clip(135 + 18 * n_big + 10 * n_fine, 100, 170)[grass]
    v[grass] = (138 + 13 * n_big + 6 * n_mid + 4 * n_fine)[grass]
    worn = grass & (n_patch + 0.35 * n_fine > 0.95)
    h[worn] = (22 + 2.5 * n_fine)[worn]
    s[worn] = (68 + 8 * n_fine)[worn]
    v[worn] = (138 + 6 * n_fine)[worn]

    pave = t == PAVEMENT
    h[pave] = 18 + 2 * n_big[pave]
    s[pave] = (18 + 4 * n_big + 3 * n_fine)[pave]
    v[pave] = (144 + 12 * n_big + 5 * n_mid + 4 * n_fine)[pave]
    park = t == PARKING
    h[park] = 20
    s[park] = (10 + 3 * n_fine)[park]
    v[park] = (182 + 7 * n_big + 4 * n_fine)[park]
    lines = park & world.markings
    s[lines] = 4
    v[lines] = 238

    near_tree = cv2.dilate((world.canopy_top > 0).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    leaves = near_tree & (rng.random(shape) < 0.06) & (world.solid_height <= 0)
    h[leaves] = 10 + 4 * rng.random(int(leaves.sum()))
    s[leaves] = 130 + 40 * rng.random(int(leaves.sum()))
    v[leaves] = 120 + 20 * rng.random(int(leaves.sum()))

    h = np.clip(h, 0, 179)
    s = np.clip(s, 0, 255)
    v_sun = np.clip(v, SUN_V_MIN, 255)
    v_lit = np.where(world.sunny, v_sun, np.minimum(v_sun * SHADE_FACTOR, SHADE_V_MAX))
    hsv = np.stack([h, s, v_lit], axis=-1).astype(np.uint8)
    bgr = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)

    detail = (
        0.5 * _tileable_noise(rng, DETAIL_TEXELS, 0.7)
        + 0.35 * _tileable_noise(rng, DETAIL_TEXELS, 2.0)
        + 0.25 * _tileable_noise(rng, DETAIL_TEXELS, 6.0)
    )
    detail = np.clip(detail / 2.0, -1.0, 1.0).astype(np.float32)
    return WorldTexture(bgr=bgr, hsv_sunlit_v=v_sun.astype(np.uint8), worn=worn, leaves=leaves, detail=detail)


__all__ = ["PARKING", "PAVEMENT", "WorldTexture", "build_texture", "smooth_noise"]
