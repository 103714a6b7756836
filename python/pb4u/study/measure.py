"""What accuracy costs in time. Every method takes the same frame starts (x_t, v_t) and produces
x_{t+1}; each result is priced by the same incremental potential E (the six terms that training
minimises and that Newton minimises by iteration), so the converged Newton solution E* of each frame
is the optimum and every method's shortfall can be measured:

    relative gap = (E − E*) / (E₀ − E*),  E₀ = E(x_t + v_t), the inertial prediction
    total loss   = the six terms under HOOD's evaluation convention (collision weight 1, ε = 1e-3)

The frame starts come from a converged Newton trajectory on an eval motion, so no method's own
drift decides where the next frame starts. Methods: the GNN (shipped weights with the formula's K
and several fixed K, per-vertex / global / no update scaling, the trained ablations, the per-edge
message propagation and the paper-size model), vertex block descent with 1–50 sweeps from the
inertial prediction and from the default GNN's result (network + VBD), Newton with 1, 2, 5, 20
iterations and converged, and a physics-based peer (Newton-physics' VBD cloth solver on warp's CPU backend) where it installs.

    .venv/bin/python tools/accuracy_vs_time.py [--quick] [--json FILE] [--data data/eval.h5]
    .venv/bin/python tools/accuracy_vs_time.py --convergence 200    # Newton on 200 frames at Lv4

Writes docs/ACCURACY_VS_TIME.md, docs/accuracy_vs_time.json and docs/accuracy_vs_time.png (the
--convergence run: docs/newton_convergence.json, shown in the same document).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]   # the checkout: its build, assets and docs
from pb4u import defaults  # noqa: E402

import pb4u_cpp  # noqa: E402
from pb4u._paths import asset_path  # noqa: E402
from pb4u.data import Dataset  # noqa: E402
from pb4u.simulate import push_out_mesh  # noqa: E402
from pb4u.gap import (CONVERGED, FRICTION, GRAVITY, HOOD, RADIUS, TERMS, TRAINING, BlockDescentMethod,  # noqa: E402,F401
                      Frame, GnnMethod, energies, energy, energy_terms, newton_step, relative_gap)

#: garment set -> (garment in the eval data, motion)
SETS = {"project": ("tshirt", "mannequin_arm_raise_0"),
        "makehuman": ("makehuman/female_tshirt", "makehuman_female_arm_raise")}
NEWTON_ITERATIONS = (1, 2, 5, 20)
VBD_ITERATIONS = (1, 2, 5, 10, 20, 50)   # block descent sweeps, alone and after the default GNN
GAP_TARGETS = (0.3, 0.1, 0.03, 0.01)     # "the fastest way to reach this gap", per level
FIXED_K = (1, 5, 15)         # fixed propagation steps tried against the formula's K (and twice it)


ABLATIONS = ("no_propagation_control", "no_update_scaling", "mgn")


def ablation_checkpoints() -> dict[str, Path]:
    """The shipped default's ablations: checkpoints under runs/ whose model is the variant of the
    default's and whose training is the default's recipe to the same iteration (relative to the
    checkout)."""
    from pb4u.weights import same_recipe_checkpoints
    found = same_recipe_checkpoints(asset_path("pb4u_default.h5"), ABLATIONS, ROOT / "runs")
    return {variant: path.relative_to(ROOT) for variant, path in found.items()}


def make_weights(folder: Path) -> dict[str, tuple[str, bool]]:
    """Weight files of every GNN variant: name -> (path, trained). Trained: the shipped default and
    its ablations, the checkpoints under runs/ trained with the default's recipe to its iteration
    (ablation_checkpoints; exported here), so that every trained variant has had the same
    training; untrained, for their cost only: the per-edge message propagation and the paper's
    size (latent 128, 15 MeshGraphNet layers)."""
    import torch
    from pb4u.model import ModelConfig, Pb4uModel
    from pb4u.weights import load_weights, model_from_checkpoint, save_weights
    default = str(asset_path("pb4u_default.h5"))
    out = {"gnn": (default, True)}
    base, _ = load_weights(default)
    for variant, checkpoint in ablation_checkpoints().items():
        model, state = model_from_checkpoint(checkpoint)
        path = folder / f"{variant}.h5"
        save_weights(model, path, {"checkpoint": str(checkpoint), "steps": state["step"]})
        out[f"gnn {variant}"] = (str(path), True)
    for name, change in (("gnn edge_mlp propagation", {"propagation": "edge_mlp"}),
                         ("gnn paper size (128, 15 layers)", {"latent": 128, "mgn_layers": 15})):
        torch.manual_seed(0)
        config = ModelConfig.from_json(base.config.to_json())
        for key, value in change.items():
            setattr(config, key, value)
        model = Pb4uModel(config)
        for attr in ("node_normalizer", "edge_normalizer", "world_normalizer"):
            getattr(model, attr).load_state_dict(getattr(base, attr).state_dict())
        for parameter in model.decoder[-1].parameters():
            torch.nn.init.normal_(parameter, std=0.01)
        path = folder / (name.split()[1] + ".h5")
        save_weights(model, path, {"random": True, "seed": 0})
        out[name] = (str(path), False)
    return out


def scene_start(data: Dataset, garment: str, motion: str, level: int, frames: int):
    """The garment at a level, the body's faces and positions for `frames` frames (the motion
    looped), and the garment's start pushed out of the body."""
    v, f, _ = data.garment(f"{garment}/lv{level}")
    body = data.body(data.motion(motion)["body"])
    body_frames = data.body_frames(motion)
    if frames + 1 > len(body_frames):
        body_frames = np.concatenate([body_frames] * ((frames + 1) // len(body_frames) + 1))
    x0, _ = push_out_mesh(pb4u_cpp.BodyQuery(np.ascontiguousarray(body_frames[0], np.float32), body["faces"]), v, v, f)
    return v, f, body["faces"], body_frames, np.asarray(x0)


def reference_frames(data: Dataset, garment: str, motion: str, level: int, warmup: int, frames: int):
    """Frame starts along a converged Newton trajectory: `warmup` frames are simulated first, then
    `frames` starts are kept (each with the converged result, its time and the report)."""
    v, f, faces_b, body_frames, x0 = scene_start(data, garment, motion, level, warmup + frames)
    solver = pb4u_cpp.Newton(v, f)
    x, prev = x0, x0
    kept = []
    for t in range(warmup + frames):
        frame = Frame(x, prev, body_frames[t], body_frames[t + 1], faces_b)
        x_next, ms, report = newton_step(solver, frame, 1.0 / data.fps, CONVERGED)
        print(f"   {garment} Lv{level} Newton frame {t}{'' if t >= warmup else ' (warm-up)'}: "
              f"{report['iterations']} iterations, {'converged' if report['converged'] else 'NOT converged'}, "
              f"{ms / 1000:.1f} s", flush=True)
        if t >= warmup:
            kept.append((frame, np.asarray(x_next), ms, report))
        prev, x = x, np.asarray(x_next)
    return v, f, solver, kept


def probe(args) -> None:
    """Where the energy of the default GNN's result goes on the first frame start of one level: the
    vertices inside the body and within ε of it, and each term, beside E* and the inertial prediction."""
    set_name, level = args.probe[0], int(args.probe[1])
    data = Dataset(args.data)
    garment, motion = SETS[set_name]
    v, f, _, kept = reference_frames(data, garment, motion, level, args.warmup, 1)
    frame, x_star, _, _ = kept[0]
    dt, emodel = 1.0 / data.fps, pb4u_cpp.Energy(v, f)
    x_gnn, _ = GnnMethod("gnn", str(asset_path("pb4u_default.h5")), v, f).step(frame, dt)
    for name, x in (("E*", x_star), ("default GNN", x_gnn), ("inertia", frame.x_t + frame.v_t)):
        x = np.ascontiguousarray(x, np.float32)
        c = frame.query_next.closest(x, RADIUS)
        active = c["face"] >= 0
        depth = np.einsum("ij,ij->i", x - c["point"], c["normal"])
        terms = energy_terms(emodel, frame, x, dt, c, (TRAINING,))[0]
        print(f"{set_name} Lv{level} {name:<12} inside {int(np.sum(active & (depth < 0))):5d}  within ε "
              f"{int(np.sum(active & (depth < TRAINING['collision_epsilon']))):5d}  " +
              "  ".join(f"{k} {terms[k]:.3g}" for k in TERMS), flush=True)
    data.close()


def resume_point(path: Path, key: dict, resume: bool) -> tuple[list, list, list]:
    """The rows, checks and finished (set, level) pairs of an interrupted study with the same settings
    (`key`), or empty lists when there is none, it differs or `resume` is off."""
    if resume and path.exists():
        saved = json.loads(path.read_text())
        if saved.get("key") == key:
            return saved["rows"], saved["checks"], [tuple(d) for d in saved["done"]]
    return [], [], []


def selection(args) -> tuple[list[str], list[int]]:
    """The garment sets and levels a study runs (--quick: Lv1 and Lv2 of both sets)."""
    if args.quick:
        return list(SETS), [1, 2]
    sets = [s.strip() for s in str(getattr(args, "sets", ",".join(SETS))).split(",") if s.strip()]
    unknown = [s for s in sets if s not in SETS]
    if unknown or not sets:
        raise SystemExit(f"accuracy_vs_time: unknown garment set {', '.join(unknown) or '(none)'}; "
                         f"choose from {', '.join(SETS)}")
    try:
        levels = sorted({int(v) for v in str(getattr(args, "levels", "1,2,3,4")).split(",") if v.strip()})
    except ValueError:
        raise SystemExit(f"accuracy_vs_time: --levels takes levels 1 to 4, comma-separated, not {args.levels!r}")
    if not levels or any(lv not in (1, 2, 3, 4) for lv in levels):
        raise SystemExit(f"accuracy_vs_time: --levels takes levels 1 to 4, comma-separated, not {args.levels!r}")
    return sets, levels


def study(args) -> dict:
    """Every method at every level of both garment sets. After each level the rows so far are saved
    under runs/accuracy_vs_time/ (`--resume` goes on from there when the settings are the same)."""
    data = Dataset(args.data)
    dt = 1.0 / data.fps
    sets, levels = selection(args)
    warmup, frames = (2, 2) if args.quick else (args.warmup, args.frames)
    partial = Path(args.partial)
    key = {"data": str(Path(args.data).resolve()), "levels": list(levels), "sets": sets,
           "weights": hashlib.sha256(asset_path("pb4u_default.h5").read_bytes()).hexdigest(),
           "warmup": warmup, "frames": frames, "peer": not args.no_peer, "threads": args.threads}
    rows, checks, done = resume_point(partial, key, args.resume)
    if done:
        print(f"accuracy_vs_time: resuming after {', '.join(f'{s} Lv{l}' for s, l in done)}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        weights = make_weights(Path(tmp))
        peers = load_peers() if not args.no_peer else []
        for set_name, (garment, motion) in SETS.items():
            if set_name not in sets:
                continue
            for level in levels:
                if (set_name, level) in done:
                    continue
                started = time.time()
                v, f, solver, kept = reference_frames(data, garment, motion, level, warmup, frames)
                emodel = pb4u_cpp.Energy(v, f)
                results: dict[str, dict] = {}

                def record(name, frame, x, ms, extra=None):
                    r = results.setdefault(name, {"ms": [], "E": [], "hood": [], **(extra or {})})
                    r["ms"].append(ms)
                    e, hood = energies(emodel, frame, x, dt, (TRAINING, HOOD))
                    r["E"].append(e)
                    r["hood"].append(hood)

                gnns = []
                for name, (path, trained) in weights.items():
                    base = GnnMethod(name, path, v, f, trained=trained)
                    gnns.append(base)
                    if name == "gnn":
                        base.name = f"gnn (formula K={base.k})"
                        for k in sorted({*FIXED_K, 2 * base.k} - {base.k}):
                            gnns.append(GnnMethod(f"gnn K={k}", path, v, f, k=k))
                        gnns.append(GnnMethod("gnn global scaling", path, v, f, scaling="global"))
                        gnns.append(GnnMethod("gnn no scaling", path, v, f, scaling="off"))
                        # log S_i still a feature, the update not scaled by it
                        gnns.append(GnnMethod("gnn observed scaling", path, v, f, scaling="observed"))
                default_gnn = next(g for g in gnns if g.name.startswith("gnn (formula"))
                vbds = [BlockDescentMethod(f"vbd {n} sweeps", v, f, n) for n in VBD_ITERATIONS]
                refined = [BlockDescentMethod(f"gnn+vbd {n} sweeps", v, f, n, gnn=default_gnn) for n in VBD_ITERATIONS]
                star, zero = [], []
                for frame, x_star, ms_star, report in kept:
                    record("newton converged", frame, x_star, ms_star, {"iterations": [], "converged": []})
                    star.append(results["newton converged"]["E"][-1])
                    zero.append(energy(emodel, frame, frame.x_t + frame.v_t, dt, TRAINING))
                    results["newton converged"]["iterations"].append(report["iterations"])
                    results["newton converged"]["converged"].append(bool(report["converged"]))
                    for n in NEWTON_ITERATIONS:
                        x, ms, _ = newton_step(solver, frame, dt, n)
                        record(f"newton {n} it", frame, x, ms)
                    guess = None
                    for g in gnns:
                        x, ms = g.step(frame, dt)
                        record(g.name, frame, x, ms, {"trained": g.trained, "K": g.k})
                        if g is default_gnn:
                            guess = (x, ms)
                    for b in vbds + refined:
                        x, ms = b.step(frame, dt, guess if b.gnn is not None else None)
                        record(b.name, frame, x, ms, {"sweeps": b.iterations})
                    for peer in peers:
                        x, ms = peer.step(v, f, frame, dt)
                        record(peer.name, frame, x, ms)
                # E* is the optimum only where Newton is at least as low as every other method
                for name, r in results.items():
                    if name.startswith("gnn"):
                        above = [s > e + 1e-6 * max(1.0, abs(e)) for s, e in zip(star, r["E"]) if np.isfinite(e)]
                        checks.append({"set": set_name, "level": level, "method": name, "frames": len(above),
                                       "newton_above": int(sum(above))})
                for name, r in results.items():
                    gaps = [relative_gap(e, s, z) for e, s, z in zip(r["E"], star, zero)]
                    row = {"set": set_name, "level": level, "triangles": int(len(f)), "vertices": int(len(v)),
                           "method": name, "ms_per_frame": statistics.median(r["ms"]),
                           "total_loss": float(np.mean(r["hood"])), "energy": float(np.mean(r["E"])),
                           "relative_gap": float(np.mean(gaps)), "frames": len(gaps),
                           "trained": r.get("trained", True)}
                    if "K" in r:
                        row["K"] = r["K"]
                    if "sweeps" in r:
                        row["sweeps"] = r["sweeps"]
                    if "iterations" in r:
                        row["iterations_median"] = statistics.median(r["iterations"])
                        row["converged_frames"] = int(sum(r["converged"]))
                    rows.append(row)
                print(f"{set_name} Lv{level}: {len(f)} triangles, {len(kept)} frames, {time.time() - started:.0f} s",
                      flush=True)
                for row in rows[-len(results):]:
                    print(f"   {row['method']:<34} {row['ms_per_frame']:9.1f} ms  gap {row['relative_gap']:10.3e}  "
                          f"loss {row['total_loss']:10.3e}", flush=True)
                done.append((set_name, level))
                partial.parent.mkdir(parents=True, exist_ok=True)
                write_json({"key": key, "rows": rows, "checks": checks, "done": done}, partial)
    data.close()
    return {"rows": rows, "checks": checks, "warmup": warmup, "frames": frames, "levels": list(levels),
            "peer": None if args.no_peer else peer_note()}


# ---------------------------------------------------------------- the peer (Newton-physics VBD)

_PEER_NOTE = ""


def peer_note() -> str:
    return _PEER_NOTE


def load_peers() -> list:
    """Newton-physics' VBD cloth solver on warp's CPU backend at two settings (its examples' 10
    substeps of 10 iterations, and one substep of 10), or none (with the reason kept) when it does
    not install or run here."""
    global _PEER_NOTE
    try:
        from pb4u.study.peer_vbd import VbdPeer
        peers = [VbdPeer(10, 10), VbdPeer(1, 10)]
        _PEER_NOTE = peers[0].description + "; also 1 substep of 10 iterations"
        return peers
    except Exception as error:   # an optional peer: the study runs without it and says why
        _PEER_NOTE = f"not run: {type(error).__name__}: {error}"
        print(f"peer: {_PEER_NOTE}", file=sys.stderr)
        return []


# ---------------------------------------------------------------- the convergence run

def convergence(args) -> dict:
    """Converged Newton, frame after frame, on the project garment at Lv4. Resumable: the state
    and the per-frame records are saved every 5 frames under runs/newton_convergence/."""
    data = Dataset(args.data)
    garment, motion = SETS["project"]
    level = 4
    frames = args.convergence
    v, f, faces_b, body_frames, x0 = scene_start(data, garment, motion, level, frames)
    folder = ROOT / "runs" / "newton_convergence"
    folder.mkdir(parents=True, exist_ok=True)
    state_path, log_path = folder / "state.npz", folder / "frames.json"
    solver = pb4u_cpp.Newton(v, f)
    if state_path.exists() and log_path.exists():
        saved = np.load(state_path)
        x, prev = saved["x"], saved["prev"]
        log = json.loads(log_path.read_text())
        out, seconds = log["frames"], log["seconds"]
        print(f"resuming after frame {len(out)}", flush=True)
    else:
        x, prev = x0, x0
        out, seconds = [], 0.0

    def save():
        np.savez(folder / "state.tmp.npz", x=x, prev=prev)
        os.replace(folder / "state.tmp.npz", state_path)
        write_json({"frames": out, "seconds": seconds}, log_path)

    for t in range(len(out), frames):
        started = time.time()
        frame = Frame(x, prev, body_frames[t], body_frames[t + 1], faces_b)
        x_next, ms, report = newton_step(solver, frame, 1.0 / data.fps, CONVERGED)
        x_next = np.asarray(x_next)
        out.append({"frame": t + 1, "iterations": report["iterations"], "converged": bool(report["converged"]),
                    "gradient_norm": report["gradient_norm"], "tolerance": report["tolerance"],
                    "energy": report["energy"], "ms": ms, "finite": bool(np.isfinite(x_next).all()),
                    "threads": args.threads})
        prev, x = x, x_next
        seconds += time.time() - started
        if (t + 1) % 5 == 0 or t + 1 == frames:
            save()
            done = sum(o["converged"] for o in out)
            print(f"frame {t + 1}: {report['iterations']} iterations, |g| {report['gradient_norm']:.3e} "
                  f"(tolerance {report['tolerance']:.3e}), {ms / 1000:.1f} s; converged so far {done}/{len(out)}",
                  flush=True)
    data.close()
    return {"set": "project", "garment": garment, "motion": motion, "level": level, "triangles": int(len(f)),
            "frames": out, "seconds": seconds}


def write_json(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)
