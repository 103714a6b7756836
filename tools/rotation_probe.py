#!/usr/bin/env python3
"""How far a model's step departs when the whole scene is turned about the gravity axis.

Parametrisation 2's inputs are invariant to translation and uniform motion by construction, but
not to rotation: world-frame directions (edge directions, normals, offsets) are inputs. This turns
the garment, its previous positions and the body by θ about the vertical axis through the garment's
centre, takes one step of the model there, turns the result back and compares it with the step of
the unturned scene: the departure, relative to the size of the unturned update.

    .venv/bin/python tools/rotation_probe.py --weights runs/overfit_mixed/latest.pt [--angles 30,90,180]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "python"))

import pb4u_cpp  # noqa: E402
from pb4u import asset_path  # noqa: E402
from pb4u.features import WorldEdges  # noqa: E402
from pb4u.graph import GarmentGraph  # noqa: E402
from pb4u.model import integrate  # noqa: E402
from pb4u.physics import Material  # noqa: E402
from pb4u.simulate import push_out_start, SceneState, world_edges  # noqa: E402
from pb4u.weights import load_weights, model_from_checkpoint  # noqa: E402


def turn(points: np.ndarray, angle: float, centre: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], np.float32)
    return ((points - centre) @ r.T + centre).astype(np.float32)


def step(model, graph, x, prev, body, faces):
    g = torch.tensor([0.0, -9.81, 0.0])
    pinned = torch.zeros(graph.num_vertices, dtype=torch.bool)
    if body is None:
        world = WorldEdges.empty()
    else:
        query = pb4u_cpp.BodyQuery(body, faces)
        world, _ = world_edges(query, faces, body, body, x, model.config.contact_radius)
    with torch.no_grad():
        update = model(graph, x, prev, 1 / 30, g, Material(), 0.5, pinned, world)
        return integrate(x, prev, update).numpy(), update.numpy()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", required=True, help="a weight file (.h5) or a training checkpoint (.pt)")
    p.add_argument("--angles", default="30,90,180", help="degrees about the vertical axis")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    model = (model_from_checkpoint(args.weights) if args.weights.endswith(".pt") else load_weights(args.weights))[0]
    from pb4u.assets.garments import make_garment
    v, f, _ = make_garment("tshirt", 4000)
    graph = GarmentGraph.build(v, f)
    body_mesh = pb4u_cpp.load_mesh(asset_path("body.obj"))
    body = np.ascontiguousarray(body_mesh.vertices, np.float32)
    faces = np.asarray(body_mesh.faces, np.int32)
    scene = SceneState(graph=graph, body_frames=body[None], body_faces=faces)
    start, _ = push_out_start(scene, graph.rest.clone())
    x0 = start.numpy()
    # a moving state: the rest shape, pushed out of the body, one frame after a small drop
    prev0 = x0 + np.array([0.0, 0.003, 0.0], np.float32)
    centre = x0.mean(0) * np.array([1.0, 0.0, 1.0], np.float32)
    rows = []
    for label, b in (("on the still body", body), ("free space", None)):
        base, update = step(model, graph, torch.as_tensor(x0), torch.as_tensor(prev0), b, faces)
        size = float(np.linalg.norm(update, axis=1).max())
        for degrees in (float(a) for a in args.angles.split(",")):
            a = math.radians(degrees)
            turned, _ = step(model, graph, torch.as_tensor(turn(x0, a, centre)), torch.as_tensor(turn(prev0, a, centre)),
                             None if b is None else turn(b, a, centre), faces)
            back = turn(turned, -a, centre)
            departure = np.linalg.norm(back - base, axis=1)
            rows.append({"scene": label, "degrees": degrees, "largest_update_m": size,
                         "max_departure_m": float(departure.max()), "mean_departure_m": float(departure.mean()),
                         "relative_max": float(departure.max()) / max(size, 1e-30)})
    print(f"{'scene':<18} {'angle':>6} {'max |update|':>13} {'max departure':>14} {'mean departure':>15} {'relative':>9}")
    for r in rows:
        print(f"{r['scene']:<18} {r['degrees']:>6.0f} {r['largest_update_m']:>13.3e} {r['max_departure_m']:>14.3e} "
              f"{r['mean_departure_m']:>15.3e} {r['relative_max']:>9.3f}")
    print(json.dumps({"weights": args.weights, "rows": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
