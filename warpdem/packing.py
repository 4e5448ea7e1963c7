"""Initial placement of grains before gravity deposition, and grain size distributions."""
from __future__ import annotations

import numpy as np

from .types import Container


def lattice_positions(container: Container, count: int, spacing_m: float, rng: np.random.Generator, jitter: float = 0.1) -> np.ndarray:
    """``count`` centres on a cubic lattice of ``spacing_m`` filling the container from the
    bottom up, layer by layer, each displaced at random by up to ``jitter`` * spacing / 2.

    The lattice may rise above the container's height: the side walls are unbounded in z and the
    platen starts above the highest grain.
    """
    if count <= 0:
        return np.zeros((0, 3))
    extent_x, extent_y = container.half_widths_m
    margin = 0.5 * spacing_m
    nx = int(np.floor(2.0 * (extent_x - margin) / spacing_m)) + 1
    ny = int(np.floor(2.0 * (extent_y - margin) / spacing_m)) + 1
    xs = (np.arange(nx) - 0.5 * (nx - 1)) * spacing_m
    ys = (np.arange(ny) - 0.5 * (ny - 1)) * spacing_m
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    layer = np.stack([gx.ravel(), gy.ravel()], axis=1)
    layer = layer[container.contains_xy(layer, np.full(len(layer), margin))]
    if len(layer) == 0:
        raise ValueError(
            f"container too small for grains of bounding diameter {spacing_m * 1e3:.3g} mm"
        )
    layers = int(np.ceil(count / len(layer)))
    z = margin + spacing_m * np.arange(layers)
    pts = np.concatenate([np.column_stack([layer, np.full(len(layer), zk)]) for zk in z])[:count]
    pts += rng.uniform(-0.5, 0.5, pts.shape) * jitter * spacing_m
    return pts


def random_orientations(count: int, rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed unit quaternions (x, y, z, w)."""
    q = rng.normal(size=(count, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def draw_diameters(count: int, rng: np.random.Generator, d_min: float, d_max: float, distribution: str, mean: float | None = None, std: float | None = None) -> np.ndarray:
    """Equivalent diameters in [d_min, d_max]: 'uniform', or 'gaussian' (truncated normal of
    ``mean`` and ``std``, by default the range's centre and a sixth of its width)."""
    if distribution == "uniform":
        return rng.uniform(d_min, d_max, count)
    if distribution == "gaussian":
        from scipy.stats import truncnorm

        mu = 0.5 * (d_min + d_max) if mean is None else mean
        sigma = (d_max - d_min) / 6.0 if std is None else std
        a, b = (d_min - mu) / sigma, (d_max - mu) / sigma
        return truncnorm.rvs(a, b, loc=mu, scale=sigma, size=count, random_state=rng)
    raise ValueError(f"unknown size distribution {distribution!r}")
