"""The plain numpy form of ``sensors.accuracy_and_gradient``: the oracle of its compiled kernel."""

import numpy as np


def _falloff(s, profile):
    """``g(s)`` and ``g'(s)`` on ``s`` in [0, 1)."""
    if profile == "quadratic":
        return 1.0 - s * s, -2.0 * s
    return (1.0 - s) ** 2, -2.0 * (1.0 - s)


def accuracy_and_gradient(positions, centers, radii, max_accuracy, min_accuracy, profile="quadratic"):
    """``q (n, n_w)`` and ``dq (n, n_w, 2)`` of the Sec. V-A sensor model, array by array."""
    offset = positions[:, None, :] - centers[None, :, :]  # (nr, nw, 2)
    dist = np.sqrt((offset * offset).sum(axis=-1))  # (nr, nw)
    r = np.asarray(radii, dtype=np.float64)[:, None]
    amp = (np.asarray(max_accuracy, dtype=np.float64) - min_accuracy)[:, None]
    s = dist / r
    inside = s < 1.0
    g, dg = _falloff(np.where(inside, s, 1.0), profile)
    q = np.where(inside, min_accuracy + amp * g, min_accuracy)
    # d q / d c = amp * g'(s) * (1 / r) * (c - center) / d ; d = 0 -> g'(0) * unit vector
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(dist[..., None] > 0, offset / dist[..., None], 0.0)
    dq = np.where(inside[..., None], (amp * dg / r)[..., None] * unit, 0.0)
    return q, dq
