#!/usr/bin/env python3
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "python"))
from pb4u import defaults  # noqa: E402

import pb4u_cpp  # noqa: E402
from pb4u._paths import asset_path  # noqa: E402
from pb4u.data import Dataset  # noqa: E402
from pb4u.gap import (CONVERGED, FRICTION, GRAVITY, HOOD, RADIUS, TERMS, TRAINING, BlockDescentMethod,  # noqa: E402,F401
                      Frame, GnnMethod, energies, energy, energy_terms, newton_step, relative_gap)

#: garment set -> (garment in the eval data, motion)
SETS = {"project": ("tshirt", "mannequin_arm_raise_0"),
        "makehuman": ("makehuman/female_tshirt", "makehuman_female_arm_raise")}
NEWTON_ITERATIONS = (1, 2, 5, 20)
VBD_ITERATIONS = (1, 2, 5, 10, 20, 50)   # block descent sweeps, alone and after the default GNN
GAP_TARGETS = (0.3, 0.1, 0.03, 0.01)     # "the fastest way to reach this gap", per level
FIXED_K = (1, 5, 15)         # fixed propagation steps tried against the formula's K (and twice it)


def make_weights(folder: Path) -> dict[str, tuple[str, bool]]:
    """Weight files of every GNN variant: name -> (path, trained). Trained: the shipped default and
    the ablation checkpoints under runs/ at the default's training iteration (exported here), so
    that every trained variant has had the same training; untrained, for their cost only: the
    per-edge message propagation and the paper's size (latent 128, 15 MeshGraphNet layers)."""
    import torch
    from pb4u.model import ModelConfig, Pb4uModel
    from pb4u.weights import load_weights, model_from_checkpoint, save_weights
    default = str(asset_path("pb4u_default.h5"))
    out = {"gnn": (default, True)}
    base, training = load_weights(default)
    for variant in ("no_propagation_control", "no_update_scaling", "mgn"):
        checkpoint = ROOT / "runs" / variant / f"step_{training.get('steps', 0)}.pt"
        if checkpoint.exists():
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
    x0, _ = pb4u_cpp.push_out(pb4u_cpp.BodyQuery(np.ascontiguousarray(body_frames[0], np.float32), body["faces"]),
                              np.ascontiguousarray(v, np.float32))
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


def study(args) -> dict:
    """Every method at every level of both garment sets. After each level the rows so far are saved
    under runs/accuracy_vs_time/ (`--resume` goes on from there when the settings are the same)."""
    data = Dataset(args.data)
    dt = 1.0 / data.fps
    levels = (1, 2) if args.quick else (1, 2, 3, 4)
    warmup, frames = (2, 2) if args.quick else (args.warmup, args.frames)
    partial = Path(args.partial)
    key = {"data": str(Path(args.data).resolve()), "levels": list(levels),
           "weights": hashlib.sha256(asset_path("pb4u_default.h5").read_bytes()).hexdigest(),
           "warmup": warmup, "frames": frames, "peer": not args.no_peer, "threads": args.threads}
    rows, checks, done = resume_point(partial, key, args.resume)
    if done:
        print(f"accuracy_vs_time: resuming after {', '.join(f'{s} Lv{l}' for s, l in done)}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        weights = make_weights(Path(tmp))
        peers = load_peers() if not args.no_peer else []
        for set_name, (garment, motion) in SETS.items():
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
        sys.path.insert(0, str(ROOT / "tools"))
        from peer_vbd import VbdPeer   # tools/peer_vbd.py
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


# ---------------------------------------------------------------- the document

def pareto(points: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """The points that no other point beats in both time and gap, sorted by time."""
    front, best = [], float("inf")
    for ms, gap, name in sorted(points):
        if gap < best:
            front.append((ms, gap, name))
            best = gap
    return front


def fastest(rows: list[dict], target: float, prefix: str = "") -> dict | None:
    """The trained method (of those whose name starts with `prefix`) with the smallest ms per frame
    among those whose mean relative gap is at most `target`."""
    ok = [r for r in rows if r["trained"] and r["method"].startswith(prefix) and np.isfinite(r["relative_gap"])
          and r["relative_gap"] <= target]
    return min(ok, key=lambda r: r["ms_per_frame"]) if ok else None


def gap_at_time(rows: list[dict], prefix: str, ms: float) -> float | None:
    """The gap of the `prefix` family (block descent sweeps) at `ms` per frame: its best gap among
    the settings that cost at most `ms`, or None when even its cheapest costs more."""
    within = [r["relative_gap"] for r in rows if r["method"].startswith(prefix) and r["ms_per_frame"] <= ms]
    return min(within) if within else None


def fastest_section(rows: list[dict], levels: list[int]) -> list[str]:
    """Per set and level: the fastest method to each gap target, its speed-up over Newton and the
    peer, and whether the network's warm start beats the inertial one at equal time."""
    if not any(r["method"].startswith("vbd ") for r in rows):
        return []
    lines = ["## The fastest way to each accuracy", "",
             "Per level, the method with the smallest median ms per frame among those whose mean relative gap "
             "reaches the target, among trained methods (network, network + block descent with N sweeps, block "
             "descent alone from the inertial prediction, Newton with an iteration cap or converged, the peer). "
             "*× Newton*: the time of the fastest Newton setting that reaches the target, over the winner's; "
             "*× peer*: the peer's (10 substeps × 10 iterations) time over the winner's, where the peer reaches the "
             "target (else its time, marked ›, as a lower bound of the speed-up).", "",
             "| set | level | gap ≤ | fastest | ms/frame | its gap | × Newton | × peer |", "|---|---|---|---|---|---|---|---|"]
    for set_name in SETS:
        for level in levels:
            here = [r for r in rows if r["set"] == set_name and r["level"] == level]
            if not here:
                continue
            peer = next((r for r in here if r["method"].startswith("peer") and "10 substeps" in r["method"]), None)
            for target in GAP_TARGETS:
                best = fastest(here, target)
                newton = fastest(here, target, "newton")
                if best is None:
                    lines.append(f"| {set_name} | Lv{level} | {target:g} | none reaches it | – | – | – | – |")
                    continue
                vs_newton = f"{newton['ms_per_frame'] / best['ms_per_frame']:.1f}" if newton else "–"
                if peer is None:
                    vs_peer = "–"
                else:
                    ratio = peer["ms_per_frame"] / best["ms_per_frame"]
                    vs_peer = f"{ratio:.1f}" if peer["relative_gap"] <= target else f"›{ratio:.1f}"
                lines.append(f"| {set_name} | Lv{level} | {target:g} | {best['method']} | {best['ms_per_frame']:.1f} | "
                             f"{best['relative_gap']:.3g} | {vs_newton} | {vs_peer} |")
    lines += ["", "Warm start against inertial start at equal time: the gap of network + N sweeps, beside the best "
              "gap block descent alone reaches in at most the same time (– where even its 1 sweep costs more).", "",
              "| set | level | N | network + N sweeps: ms, gap | block descent alone in that time: gap | warm start better |",
              "|---|---|---|---|---|---|"]
    for set_name in SETS:
        for level in levels:
            here = [r for r in rows if r["set"] == set_name and r["level"] == level]
            for r in sorted((r for r in here if r["method"].startswith("gnn+vbd ")), key=lambda r: r["sweeps"]):
                alone = gap_at_time(here, "vbd ", r["ms_per_frame"])
                better = "–" if alone is None else ("yes" if r["relative_gap"] < alone else "no")
                lines.append(f"| {set_name} | Lv{level} | {r['sweeps']} | {r['ms_per_frame']:.1f}, {r['relative_gap']:.3g} | "
                             f"{'–' if alone is None else format(alone, '.3g')} | {better} |")
    return lines + [""]


def methods_table(rows: list[dict], set_name: str = "project", levels: tuple[int, ...] = (1, 4)) -> str:
    """The README's table of methods: median ms per frame and mean relative gap at two levels."""
    names = ["gnn (formula", "gnn+vbd 2 sweeps", "gnn+vbd 10 sweeps", "vbd 1 sweeps", "vbd 2 sweeps", "vbd 10 sweeps",
             "newton 1 it", "newton 2 it", "newton 5 it", "newton converged", "peer VBD (10 substeps"]
    head = "| method | " + " | ".join(f"Lv{lv} ms | Lv{lv} gap" for lv in levels) + " |"
    lines = [head, "|---|" + "---|---|" * len(levels)]
    for name in names:
        cells = []
        label = None
        for lv in levels:
            r = next((r for r in rows if r["set"] == set_name and r["level"] == lv and r["method"].startswith(name)), None)
            if r is None:
                cells += ["–", "–"]
                continue
            label = label or r["method"]
            cells += [f"{r['ms_per_frame']:.0f}", f"{r['relative_gap']:.2g}"]
        if label is not None:
            label = "network (shipped weights)" if label.startswith("gnn (formula") else label.replace("gnn+vbd", "network +")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plain_words(rows: list[dict], set_name: str, level: int) -> str:
    here = [r for r in rows if r["set"] == set_name and r["level"] == level]
    gnn = next((r for r in here if r["method"].startswith("gnn (formula")), None)
    newtons = sorted((r for r in here if r["method"].startswith("newton ") and r["method"].endswith(" it")),
                     key=lambda r: r["ms_per_frame"])
    conv = next((r for r in here if r["method"] == "newton converged"), None)
    if gnn is None or not newtons or conv is None:
        return ""
    matched = next((r for r in newtons if r["relative_gap"] <= gnn["relative_gap"]), None)
    text = (f"Lv{level} ({here[0]['triangles']} triangles): the default GNN takes {gnn['ms_per_frame']:.0f} ms per "
            f"frame at a gap of {gnn['relative_gap']:.3g}; converged Newton takes {conv['ms_per_frame']:.0f} ms "
            f"({conv['ms_per_frame'] / gnn['ms_per_frame']:.1f}× the GNN's time). ")
    if matched is None:
        text += "No capped Newton run is as inaccurate as the GNN: even 1 iteration is more accurate."
    elif matched is newtons[0] and newtons[0]["relative_gap"] <= gnn["relative_gap"]:
        text += (f"Newton with {matched['method'].split()[1]} iteration reaches a smaller gap "
                 f"({matched['relative_gap']:.3g}) in {matched['ms_per_frame']:.0f} ms: the GNN is "
                 f"{matched['ms_per_frame'] / gnn['ms_per_frame']:.1f}× faster than that, but less accurate.")
    else:
        text += (f"Newton needs {matched['method'].split()[1]} iterations ({matched['ms_per_frame']:.0f} ms) to be as "
                 f"accurate: at equal accuracy the GNN is {matched['ms_per_frame'] / gnn['ms_per_frame']:.1f}× faster.")
    for peer in (r for r in here if r["method"].startswith("peer")):
        text += (f" The peer {peer['method'][5:]} takes {peer['ms_per_frame']:.0f} ms at a gap of "
                 f"{peer['relative_gap']:.3g} under this energy.")
    return text


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    levels = sorted({r["level"] for r in rows})
    cols = 2 if len(levels) > 2 else len(levels)
    rows_n = (len(levels) + cols - 1) // cols
    fig, axes = plt.subplots(rows_n, cols, figsize=(6.0 * cols, 5.0 * rows_n), squeeze=False)
    styles = {"project": ("o", "tab:blue"), "makehuman": ("s", "tab:orange")}
    for ax, level in zip(axes.ravel(), levels):
        for set_name, (marker, colour) in styles.items():
            here = [r for r in rows if r["level"] == level and r["set"] == set_name and r["trained"]
                    and np.isfinite(r["relative_gap"])]
            if not here:
                continue
            floor = 1e-6
            pts = [(r["ms_per_frame"], max(r["relative_gap"], floor), r["method"]) for r in here]
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], marker=marker, color=colour, alpha=0.6,
                       label=f"{set_name}")
            front = pareto(pts)
            ax.plot([p[0] for p in front], [p[1] for p in front], color=colour, lw=1)
            for ms, gap, name in front:
                ax.annotate(name.replace("gnn ", "").replace("newton ", "N "), (ms, gap), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"Lv{level}")
        ax.set_xlabel("ms per frame")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("relative gap (E − E*) / (E₀ − E*)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("Accuracy against time: the Pareto front per level (trained methods)")
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=130)
    os.replace(tmp, path)


def write_document(result: dict, conv: dict | None, meta: dict, path: Path) -> None:
    lines = ["# What accuracy costs in time", ""]
    if result:
        rows = result["rows"]
        lines += [
            f"Measured {meta['date']} on {meta['machine']} with `{meta['command']}`, nothing else running; "
            f"{meta['threads']} threads for the engine and CHOLMOD's BLAS.", "",
            *([f"GNN weights: {meta['weights']}.", ""] if meta.get("weights") else []),
            "Every method starts from the same frame starts (x_t, v_t), taken along a converged Newton trajectory "
            f"({result['warmup']} frames simulated first, then {result['frames']} frame starts per level), and is "
            "priced by the same incremental potential E: the six terms that training minimises and Newton "
            f"minimises by iteration (collision weight {defaults.text(defaults.SOLVER_COLLISION_WEIGHT)}, ε = 2 mm), contacts at t+1 found at each result. "
            "E* is the converged Newton energy of the frame, E₀ the energy of the inertial prediction x_t + v_t; "
            "the **relative gap** (E − E*)/(E₀ − E*) is 0 at the optimum and 1 for doing nothing but inertia. "
            "The **total loss** is the sum of the six terms under HOOD's evaluation convention (cotton, collision "
            "weight 1, ε = 1e-3). ms per frame is the median over the frame starts of one method's whole step "
            "(features, contacts and network for the GNN; Hessians, factorisations and line searches for Newton).",
            *([f"**Missing: {', '.join(f'{s} Lv{lv}' for s, lv in result['missing'])}** — "
               f"{result.get('missing_reason', '')}", ""] if result.get("missing") else []),
            "", "![Pareto front per level](accuracy_vs_time.png)", "",
            "The plot shows the trained methods (gaps under 1e-6 are drawn at 1e-6); the untrained variants are in "
            "the table for their cost.", "", "## What the front shows", ""]
        for set_name in SETS:
            for level in result["levels"]:
                words = plain_words(rows, set_name, level)
                if words:
                    lines.append(f"- {set_name}: {words}")
        lines += ["", "The trained variants side by side (relative gap at " +
                  ", ".join(f"Lv{level}" for level in result["levels"]) + "):", ""]
        for set_name in SETS:
            gaps: dict[str, list[str]] = {}
            for level in result["levels"]:
                for r in rows:
                    if (r["set"], r["level"]) == (set_name, level) and r["method"].startswith("gnn") and r["trained"]:
                        name = r["method"][4:]
                        if r["method"].startswith("gnn (formula"):
                            name = "default (formula K)"
                        elif name.startswith("K=") and r["K"] not in FIXED_K:
                            name = "K = 2× formula"
                        gaps.setdefault(name, []).append(f"{r['relative_gap']:.3g}")
            lines.append(f"- {set_name}: " + "; ".join(f"{name} {' / '.join(g)}" for name, g in gaps.items()))
        lines += ["", "Reading the gaps: a gap above 1 is worse than the inertial prediction alone. The energy's "
                  f"collision term (weight {defaults.text(defaults.SOLVER_COLLISION_WEIGHT)} on the depth inside a 2 mm band around the body) dominates such "
                  "results: the default GNN and the peer leave vertices inside or close to the body, which the "
                  "potential prices heavily. Probes on the first MakeHuman Lv1 frame start (the GNN's: "
                  "`--probe makehuman 1`): the default GNN's "
                  "result has 66 vertices inside the body, a collision term of 1.45 J and a stretching term of "
                  "0.041 J, against 0 vertices inside, 8e-5 J and 0.0096 J at E* (the inertial prediction: 0 "
                  "inside, 0.085 J); the 10×10 VBD result has 52 vertices inside the body and 2,797 within 2 mm, a "
                  "collision term of 0.91 J. The HOOD total loss weighs collisions by 1 instead and ranks the "
                  "same results differently. "
                  "The peer minimises its own potential (its contact model, bending and damping), not this one.",
                  "", "Garment sets: project = the `tshirt` of the eval data on the mannequin's arm-raise motion; "
                  "makehuman = the MakeHuman `female_tshirt` resampled to each level on the MakeHuman female's "
                  "arm raise. All GNN weights were trained at one coarse level only: every level here is unseen.", ""]
        lines += fastest_section(rows, result["levels"])
        checks = result["checks"]
        bad = [c for c in checks if c["newton_above"] > 0]
        total = sum(c["frames"] for c in checks)
        lines += ["## Is E* the optimum?", "",
                  f"On {total} (method, frame) pairs of the GNN methods, converged Newton's energy was above the GNN "
                  f"result's on {sum(c['newton_above'] for c in checks)}." +
                  ("" if not bad else " Where: " + "; ".join(f"{c['set']} Lv{c['level']} {c['method']} "
                                                           f"({c['newton_above']} of {c['frames']})" for c in bad)),
                  ""]
        lines += ["## Numbers", "",
                  "| set | level | method | ms/frame | relative gap | total loss (HOOD) | notes |",
                  "|---|---|---|---|---|---|---|"]
        for r in rows:
            notes = []
            if "K" in r:
                notes.append(f"K={r['K']}")
            if "iterations_median" in r:
                notes.append(f"median {r['iterations_median']:g} iterations, {r['converged_frames']}/{r['frames']} "
                             "converged")
            if not r["trained"]:
                notes.append("untrained: cost only, its accuracy means nothing")
            gap = f"{r['relative_gap']:.3e}" if np.isfinite(r["relative_gap"]) else "not finite"
            lines.append(f"| {r['set']} | Lv{r['level']} ({r['triangles']}) | {r['method']} | {r['ms_per_frame']:.1f} | "
                         f"{gap} | {r['total_loss']:.4e} | {', '.join(notes)} |")
        lines += ["", f"Peer simulator: {result.get('peer') or 'not run (--no-peer)'}", ""]
    if conv:
        fr = conv["frames"]
        done = sum(o["converged"] for o in fr)
        its = [o["iterations"] for o in fr]
        lines += ["## Newton on a 200-frame run at Lv4", ""]
        if conv.get("in_progress"):
            lines += [f"**Not finished yet: {len(fr)} of 200 frames so far** (the run resumes from "
                      "runs/newton_convergence/ with the same command).", ""]
        lines += [
                  f"`{conv.get('command', 'tools/accuracy_vs_time.py --convergence')}` ({conv['date']}, "
                  f"{conv['machine']}): the project `tshirt` at Lv4 ({conv['triangles'] or 38128} triangles) on "
                  f"`{conv['motion']}` (looped), {len(fr)} frames, iteration cap {CONVERGED}, "
                  f"{conv['seconds'] / 60:.0f} min on "
                  f"{'/'.join(str(t) for t in sorted({o.get('threads', 1) for o in fr}))} thread(s) (a convergence "
                  "check, not a timing: it was resumed and shared the machine).", "",
                  f"- converged (gradient norm below its tolerance): **{done} of {len(fr)} frames**",
                  f"- iterations per frame: median {statistics.median(its):g}, max {max(its)}",
                  f"- every frame finite: {all(o['finite'] for o in fr)}",
                  f"- ms per frame: median {statistics.median(o['ms'] for o in fr):.0f}", ""]
        worst = sorted(fr, key=lambda o: o["gradient_norm"] / max(o["tolerance"], 1e-30))[-3:]
        lines.append("Largest gradient norm against tolerance: " + ", ".join(
            f"frame {o['frame']}: {o['gradient_norm']:.3e} / {o['tolerance']:.3e}" for o in worst) + ".")
        lines.append("")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)


def partial_convergence() -> dict | None:
    """The records of a convergence run that has not finished yet (runs/newton_convergence/)."""
    log = ROOT / "runs" / "newton_convergence" / "frames.json"
    if not log.exists():
        return None
    saved = json.loads(log.read_text())
    return {"garment": SETS["project"][0], "motion": SETS["project"][1], "level": 4, "triangles": None,
            "frames": saved["frames"], "seconds": saved["seconds"], "in_progress": True, "threads": 1,
            "date": date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "command": "tools/accuracy_vs_time.py --convergence 200 --threads 1"}


def default_weights_note(day: str) -> str:
    """Which weights the study's GNN rows ran, for the document."""
    from pb4u.weights import load_weights
    training = load_weights(str(asset_path("pb4u_default.h5")))[1]
    return (f"assets/pb4u_default.h5 as of {day}: {training.get('steps', '?')} training "
            f"iterations, from {training.get('checkpoint', 'an unnamed checkpoint')}; the trained "
            f"ablations are their runs' checkpoints at the same iteration "
            f"(runs/<variant>/step_{training.get('steps', '?')}.pt, the same recipe)")


def publish(result: dict, args, study_path: Path, conv_path: Path, docs: Path) -> dict | None:
    """Writes a study's JSON (and --json rows) and plot; returns the convergence run to show beside it."""
    write_json(result, study_path)
    if args.json:
        write_json(result["rows"], Path(args.json))
    plot(result["rows"], docs / "accuracy_vs_time.png")
    return json.loads(conv_path.read_text()) if conv_path.exists() else partial_convergence()


def write_json(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=str(ROOT / "data" / "eval.h5"))
    p.add_argument("--quick", action="store_true", help="Lv1 and Lv2, 2 frame starts: a few minutes")
    p.add_argument("--json", help="also write one row per level and method here")
    p.add_argument("--warmup", type=int, default=4, help="Newton frames simulated before the first frame start")
    p.add_argument("--frames", type=int, default=4, help="frame starts per level")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--no-peer", action="store_true", help="leave out the peer simulator")
    p.add_argument("--resume", action="store_true",
                   help="go on from the levels an interrupted run with the same settings finished")
    p.add_argument("--partial", default=str(ROOT / "runs" / "accuracy_vs_time" / "partial.json"),
                   help="where the finished levels are kept while the study runs")
    p.add_argument("--convergence", type=int, default=0, metavar="FRAMES",
                   help="instead: Newton on FRAMES frames at Lv4, writing docs/newton_convergence.json")
    p.add_argument("--probe", nargs=2, metavar=("SET", "LEVEL"),
                   help="instead: the default GNN's vertices inside the body and energy terms on one frame start")
    p.add_argument("--render", action="store_true", help="only rebuild the document and the plot from the JSON")
    p.add_argument("--readme-table", action="store_true", help="print the README's table of methods from the JSON")
    p.add_argument("--from-partial", metavar="WHY",
                   help="write the JSON, plot and document from an interrupted study's saved levels (--partial), "
                        "stating WHY the others are missing")
    p.add_argument("--docs", default=str(ROOT / "docs"))
    args = p.parse_args(argv)
    if args.readme_table:
        print(methods_table(json.loads((Path(args.docs) / "accuracy_vs_time.json").read_text())["rows"]))
        return 0
    if not Path(args.data).exists() and not args.render:
        print(f"accuracy_vs_time: no eval data at {args.data}; build it with "
              "`python -m pb4u.data build --kind eval --out data/eval.h5`", file=sys.stderr)
        return 1
    pb4u_cpp.set_num_threads(args.threads)
    docs = Path(args.docs)
    meta = {"date": date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "threads": args.threads, "command": "tools/accuracy_vs_time.py " + " ".join(argv or sys.argv[1:])}
    conv_path, study_path = docs / "newton_convergence.json", docs / "accuracy_vs_time.json"
    if args.probe:
        probe(args)
        return 0
    if args.render:
        result = json.loads(study_path.read_text())
        plot(result["rows"], docs / "accuracy_vs_time.png")
        conv = json.loads(conv_path.read_text()) if conv_path.exists() else partial_convergence()
    elif args.from_partial:
        saved = json.loads(Path(args.partial).read_text())
        key = saved["key"]
        if key["peer"]:
            load_peers()   # the peer's description
        done = [tuple(d) for d in saved["done"]]
        meta["weights"] = default_weights_note(meta["date"])
        meta["command"] = (f"tools/accuracy_vs_time.py --threads {key['threads']} --json docs/accuracy_vs_time_rows.json, "
                           f"stopped after {', '.join(f'{s} Lv{lv}' for s, lv in done)} and written with --from-partial")
        result = {"rows": saved["rows"], "checks": saved["checks"], "warmup": key["warmup"], "frames": key["frames"],
                  "levels": key["levels"], "peer": peer_note() if key["peer"] else None,
                  "missing": [[s, lv] for s in SETS for lv in key["levels"] if (s, lv) not in done],
                  "missing_reason": args.from_partial, "meta": meta}
        conv = publish(result, args, study_path, conv_path, docs)
    elif args.convergence:
        conv = convergence(args) | meta
        write_json(conv, conv_path)
        result = json.loads(study_path.read_text()) if study_path.exists() else None
    else:
        meta["weights"] = default_weights_note(meta["date"])
        result = study(args) | {"meta": meta}
        Path(args.partial).unlink(missing_ok=True)
        conv = publish(result, args, study_path, conv_path, docs)
    write_document(result or {}, conv, (result or {}).get("meta", meta), docs / "ACCURACY_VS_TIME.md")
    print(f"accuracy_vs_time: wrote {docs / 'ACCURACY_VS_TIME.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
