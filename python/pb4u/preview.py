"""Shaded previews of garments on bodies: PNG pictures of chosen frames and animated GIFs of
rollouts, drawn with matplotlib (orthographic projection, triangles painted back to front).

    python -m pb4u.preview --garment shirt.obj --body body.obj --out picture.png
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

GARMENT_COLOUR = (0.25, 0.45, 0.80)
BODY_COLOUR = (0.86, 0.72, 0.58)


@dataclass
class Layer:
    vertices: np.ndarray   # (V×3) metres, y up
    faces: np.ndarray      # (F×3)
    colour: tuple[float, float, float]


def _view_rotation(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    yaw = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    pitch = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return pitch @ yaw


def draw(ax, layers: list[Layer], azimuth: float = 0.0, elevation: float = 5.0, bounds=None) -> None:
    """Paints the layers into a matplotlib axis, viewed from +z rotated by azimuth about y."""
    rot = _view_rotation(azimuth, elevation)
    light = np.array([0.35, 0.55, 0.75])
    light /= np.linalg.norm(light)
    polys, colours, depth = [], [], []
    for layer in layers:
        p = np.asarray(layer.vertices, np.float64) @ rot.T
        tri = p[layer.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        shade = 0.3 + 0.7 * np.abs(n @ light)  # two-sided: open garments show their inside
        polys.append(tri[:, :, :2])
        colours.append(np.clip(shade[:, None] * np.asarray(layer.colour), 0, 1))
        depth.append(tri[:, :, 2].mean(1))
    polys, colours, depth = np.concatenate(polys), np.concatenate(colours), np.concatenate(depth)
    order = np.argsort(depth)  # far (small z) first
    ax.add_collection(PolyCollection(polys[order], facecolors=colours[order], edgecolors="none", antialiased=False))
    lo, hi = bounds if bounds is not None else (polys.reshape(-1, 2).min(0), polys.reshape(-1, 2).max(0))
    pad = 0.05 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")


def render_png(path: str | Path, layers: list[Layer], views=(0.0, 45.0, 90.0), size: float = 3.0, dpi: int = 100,
               titles: list[str] | None = None) -> None:
    """Writes one PNG with a panel per view azimuth (degrees)."""
    fig, axes = plt.subplots(1, len(views), figsize=(size * len(views), size * 1.4), squeeze=False)
    for k, (ax, az) in enumerate(zip(axes[0], views)):
        draw(ax, layers, azimuth=az)
        if titles:
            ax.set_title(titles[k], fontsize=9)
    fig.tight_layout()
    _save(fig, path, dpi)


def render_gif(path: str | Path, frames: list[list[Layer]], fps: float = 30.0, azimuth: float = 20.0,
               size: float = 3.0, dpi: int = 80) -> None:
    """Writes an animated GIF of a rollout, one list of layers per frame."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    all_points = np.concatenate([(np.asarray(l.vertices) @ _view_rotation(azimuth, 5.0).T)[:, :2]
                                 for layers in frames for l in layers])
    bounds = (all_points.min(0), all_points.max(0))
    fig, ax = plt.subplots(figsize=(size, size * 1.4))

    def update(i):
        ax.clear()
        draw(ax, frames[i], azimuth=azimuth, bounds=bounds)

    animation = FuncAnimation(fig, update, frames=len(frames))
    target = Path(path)
    tmp = target.with_name(target.stem + ".tmp" + target.suffix)
    animation.save(str(tmp), writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    tmp.replace(target)


def _save(fig, path, dpi) -> None:
    target = Path(path)
    tmp = target.with_name(target.stem + ".tmp" + target.suffix)
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(target)


def main(argv: list[str] | None = None) -> int:
    import pb4u_cpp

    parser = argparse.ArgumentParser(prog="python -m pb4u.preview", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--garment", action="append", required=True, help="garment mesh (repeatable)")
    parser.add_argument("--body", help="body mesh")
    parser.add_argument("--views", default="0,45,90", help="azimuths in degrees, comma-separated")
    parser.add_argument("--out", required=True, help="PNG file")
    args = parser.parse_args(argv)
    try:
        layers = []
        if args.body:
            body = pb4u_cpp.load_mesh(args.body)
            layers.append(Layer(body.vertices, body.faces, BODY_COLOUR))
        for g in args.garment:
            mesh = pb4u_cpp.load_mesh(g)
            layers.append(Layer(mesh.vertices, mesh.faces, GARMENT_COLOUR))
        render_png(args.out, layers, views=[float(v) for v in args.views.split(",")])
    except (pb4u_cpp.Error, ValueError) as error:
        print(f"pb4u.preview: error: {error}", file=sys.stderr)
        return 1
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
