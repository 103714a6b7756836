"""Shaded previews of garments on bodies: PNG pictures of chosen frames and animated GIFs of
rollouts, drawn with matplotlib (orthographic projection, triangles painted back to front).

    python -m pb4u.preview --garment shirt.obj --body body.obj --out picture.png
    python -m pb4u.preview --run out/run.h5 --frames 0,100,199 --out frames.png   # pb4u_sim --out run.h5
    python -m pb4u.preview --run out/run.h5 --gif out/run.gif --every 2           # the whole rollout
    python -m pb4u.preview --run out/shirt.pc2 --garment out/shirt.obj --frames 50 --out f50.png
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


def load_run(path: str | Path, garment_obj: str | None = None):
    """(garment frames (T×V×3), garment faces, body frames or None, body faces or None, fps) of a
    pb4u_sim output: an .h5 file, or a .pc2 cache with its first-frame OBJ."""
    import pb4u_cpp
    path = Path(path)
    if path.suffix.lower() in (".h5", ".hdf5"):
        import h5py
        with h5py.File(path, "r") as h5:
            garment = np.asarray(h5["garment/positions"])
            faces = np.asarray(h5["garment/faces"])
            body = np.asarray(h5["body/positions"]) if "body" in h5 else None
            body_faces = np.asarray(h5["body/faces"]) if "body" in h5 else None
            fps = float(h5.attrs.get("fps", 30.0))
        return garment, faces, body, body_faces, fps
    if path.suffix.lower() == ".pc2":
        first = Path(garment_obj) if garment_obj else path.with_suffix(".obj")
        mesh = pb4u_cpp.load_mesh(str(first))
        data = path.read_bytes()
        points, samples = np.frombuffer(data[12:32], "<i4")[[1, 4]]
        frames = np.frombuffer(data[32:], np.float32).reshape(int(samples), int(points), 3)
        return frames, np.asarray(mesh.faces), None, None, 30.0
    raise ValueError(f"'{path}' is not a pb4u_sim output (.h5, or .pc2 with its .obj)")


def main(argv: list[str] | None = None) -> int:
    import pb4u_cpp

    parser = argparse.ArgumentParser(prog="python -m pb4u.preview", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--garment", action="append", help="garment mesh (repeatable); with --run .pc2: its OBJ")
    parser.add_argument("--body", help="body mesh")
    parser.add_argument("--run", help="a pb4u_sim output: .h5 (garment and body), or .pc2")
    parser.add_argument("--frames", default="", help="with --run: frames to draw side by side, e.g. 0,100,199")
    parser.add_argument("--view", type=float, default=20.0, help="with --run: azimuth in degrees")
    parser.add_argument("--gif", help="with --run: write the rollout as an animated GIF")
    parser.add_argument("--every", type=int, default=1, help="with --gif: keep every n-th frame")
    parser.add_argument("--views", default="0,45,90", help="azimuths in degrees, comma-separated")
    parser.add_argument("--out", help="PNG file")
    args = parser.parse_args(argv)
    try:
        if args.run:
            garment, faces, body, body_faces, fps = load_run(args.run, (args.garment or [None])[0])
            if args.body and body is None:
                mesh = pb4u_cpp.load_mesh(args.body)
                body, body_faces = np.asarray(mesh.vertices)[None], np.asarray(mesh.faces)

            def layers_at(t):
                out = []
                if body is not None:
                    out.append(Layer(body[min(t, len(body) - 1)], body_faces, BODY_COLOUR))
                out.append(Layer(garment[t], faces, GARMENT_COLOUR))
                return out

            if not args.out and not args.gif:
                raise ValueError("give --out FILE.png, --gif FILE.gif or both")
            if args.out:
                chosen = [int(f) for f in args.frames.split(",") if f] or [len(garment) - 1]
                for t in chosen:
                    if not 0 <= t < len(garment):
                        raise ValueError(f"frame {t} is not in the run (it has frames 0 to {len(garment) - 1})")
                fig, axes = plt.subplots(1, len(chosen), figsize=(3.0 * len(chosen), 4.2), squeeze=False)
                for ax, t in zip(axes[0], chosen):
                    draw(ax, layers_at(t), azimuth=args.view)
                    ax.set_title(f"frame {t}", fontsize=9)
                fig.tight_layout()
                _save(fig, args.out, 100)
                print(args.out)
            if args.gif:
                render_gif(args.gif, [layers_at(t) for t in range(0, len(garment), max(args.every, 1))],
                           fps=fps / max(args.every, 1), azimuth=args.view)
                print(args.gif)
            return 0
        if not args.garment or not args.out:
            raise ValueError("give --garment FILE and --out FILE.png (or --run FILE)")
        layers = []
        if args.body:
            body = pb4u_cpp.load_mesh(args.body)
            layers.append(Layer(body.vertices, body.faces, BODY_COLOUR))
        for g in args.garment:
            mesh = pb4u_cpp.load_mesh(g)
            layers.append(Layer(mesh.vertices, mesh.faces, GARMENT_COLOUR))
        render_png(args.out, layers, views=[float(v) for v in args.views.split(",")])
    except (pb4u_cpp.Error, ValueError, OSError) as error:
        print(f"pb4u.preview: error: {error}", file=sys.stderr)
        return 1
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
