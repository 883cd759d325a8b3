"""From the network's maps to image positions and LED probabilities (paper section IV-G and V-D).

Output cell `(i, j)` of a stride-8 map covers input pixels `8j .. 8j+7` horizontally, so its centre is at
`u = 8j + 3.5` in OpenCV pixel coordinates (pixel centres at integers).
"""

from __future__ import annotations

import numpy as np

from cfkit.learn.model import STRIDE


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Logistic function, stable for large |x|."""
    x = np.asarray(x, dtype=np.float64)
    return np.exp(-np.logaddexp(0.0, -x))


def cell_centres(height: int, width: int, stride: int = STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """Input-pixel coordinates `(u, v)` of the centres of a `height` x `width` output grid."""
    u = np.arange(width) * stride + (stride - 1) / 2
    v = np.arange(height) * stride + (stride - 1) / 2
    return u, v


def decode_argmax(position_map: np.ndarray, stride: int = STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """Centre of the highest cell of each map (logits or probabilities: the argmax is the same).

    Args:
        position_map: `(B, h, w)` or `(h, w)`.
        stride: input pixels per cell.

    Returns:
        `(u, v)` arrays of shape `(B,)` (or scalars for one map), input pixels.
    """
    maps = np.asarray(position_map)
    single = maps.ndim == 2
    maps = maps.reshape(-1, *maps.shape[-2:])
    h, w = maps.shape[-2:]
    flat = maps.reshape(len(maps), -1).argmax(axis=1)
    row, col = np.divmod(flat, w)
    u_centres, v_centres = cell_centres(h, w, stride)
    u, v = u_centres[col], v_centres[row]
    return (u[0], v[0]) if single else (u, v)


def decode_barycenter(position_prob: np.ndarray, stride: int = STRIDE) -> tuple[np.ndarray, np.ndarray]:
    """Expected position under each map normalised to sum 1 (`position_prob` are probabilities, not logits)."""
    maps = np.asarray(position_prob, dtype=np.float64)
    single = maps.ndim == 2
    maps = maps.reshape(-1, *maps.shape[-2:])
    h, w = maps.shape[-2:]
    u_centres, v_centres = cell_centres(h, w, stride)
    total = np.maximum(maps.sum(axis=(1, 2)), 1e-12)
    u = (maps.sum(axis=1) * u_centres).sum(axis=1) / total
    v = (maps.sum(axis=2) * v_centres).sum(axis=1) / total
    return (u[0], v[0]) if single else (u, v)


def decode_multi(
    position_prob: np.ndarray, percentile: float = 95.0, min_peak: float = 0.2, stride: int = STRIDE
) -> list[tuple[float, float]]:
    """Several drones in one map (paper V-D): threshold at a percentile, connected components, drop those
    whose maximum is below `min_peak`, return each component's centroid (input pixels)."""
    import cv2

    prob = np.asarray(position_prob, dtype=np.float64)
    # Strictly above: a flat background must not join every cell into one component.
    mask = (prob > np.percentile(prob, percentile)).astype(np.uint8)
    count, labels = cv2.connectedComponents(mask, connectivity=8)
    u_centres, v_centres = cell_centres(*prob.shape, stride)
    found = []
    for label in range(1, count):
        rows, cols = np.nonzero(labels == label)
        if prob[rows, cols].max() < min_peak:
            continue
        found.append((float(u_centres[cols].mean()), float(v_centres[rows].mean())))
    return found


def decode_peaks(position_map: np.ndarray, count: int = 4, stride: int = STRIDE) -> list[tuple[float, float, float]]:
    """The `count` highest local maxima of one map (a cell at least as high as its 8 neighbours; of a plateau the
    first cell in row-major order), highest first, each as `(u, v, value)`: its centre in input pixels and the
    map's value there. The first is `decode_argmax`'s cell. A tracker picks among them the peak that continues
    its track when another drone's peak is higher."""
    m = np.asarray(position_map, dtype=np.float64)
    padded = np.pad(m, 1, constant_values=-np.inf)
    h, w = m.shape
    neighbours = np.stack([padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w]
                           for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)])
    # Strictly above the neighbours before it in row-major order, at least as high as those after: a plateau
    # gives one peak.
    before, after = neighbours[:4], neighbours[4:]
    is_peak = np.all(m > before, axis=0) & np.all(m >= after, axis=0)
    rows, cols = np.nonzero(is_peak)
    order = np.argsort(-m[rows, cols], kind="stable")[:count]
    u_centres, v_centres = cell_centres(h, w, stride)
    return [(float(u_centres[cols[i]]), float(v_centres[rows[i]]), float(m[rows[i], cols[i]])) for i in order]


def led_probability(led_logits: np.ndarray) -> np.ndarray:
    """Scalar LED-on probability per map: the mean of the sigmoid LED map (as the pretext loss uses it)."""
    maps = sigmoid(led_logits)
    return maps.reshape(-1, *maps.shape[-2:]).mean(axis=(1, 2)) if maps.ndim > 2 else maps.mean()
