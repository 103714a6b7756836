"""The stability suite: hard scenes through `pb4u_sim`, each judged pass, detected or fail.

    .venv/bin/python tools/stability.py            # the full suite, writes docs/STABILITY.md + docs/stability.json
    .venv/bin/python tools/stability.py --quick    # shorter runs, no 100K-triangle case (a few minutes)

Every case runs the shipped default weights (or --weights) with the divergence guard at its
defaults, and most also with the Newton solver (NEWTON_FRAMES frames, at most 20 iterations each; in --quick
only the small garments). A case:
- passes when the run finishes, every position is finite, the total energy of every frame stays
  within ENERGY_BOUND, and once the garment has settled (frames after SETTLE_SHARE of the run)
  the largest edge stretch stays under STRETCH_BOUND and the share of penetrating vertices under
  PENETRATION_BOUND;
- is detected when pb4u_sim stops with its one-line divergence error (exit code 1) and writes no
  output;
- fails otherwise: a run that finishes outside the bounds, a crash, any other error, or an
  output left behind by a failed run.
The fuzzing (tools/fuzz.sh) and sanitizer (tools/sanitize.sh) runs write docs/fuzz.json and
docs/sanitizers.json; their counts are copied into docs/STABILITY.md when present.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]   # the checkout: its build, assets and docs

import pb4u_cpp  # noqa: E402
from pb4u.assets.garments import make_garment  # noqa: E402
from pb4u.catalog import write_atomic  # noqa: E402
from pb4u.features import MATERIAL_RANGES  # noqa: E402

ENERGY_BOUND = 10.0         # J per frame, |total| (a garment on a person stays below 0.1 J)
STRETCH_BOUND = 1.5         # largest edge length over rest length once settled
PENETRATION_BOUND = 0.05    # share of garment vertices inside the body once settled
SETTLE_SHARE = 0.25         # the first quarter of a run (at least 10 frames) is settling
NEWTON_FRAMES = 10          # Newton runs: the first frames of each case, at most 20 iterations each
VBD_FRAMES = 90             # block descent alone: the first frames of each case


def solver_args(spec: str) -> tuple[list[str], bool]:
    """pb4u_sim flags of a solver spec, and whether its runs are capped like Newton's.

    gnn: the network; gnn+vbd:N: the network refined by N block descent sweeps; vbd:N: block descent
    alone, N sweeps a frame; newton: Newton's method (at most 20 iterations a frame). Without a
    suffix a run takes pb4u_sim's automatic substeps (as many as the body's motion near the garment
    needs); a suffix @S divides each frame into exactly S substeps instead (newton, vbd and gnn+vbd;
    @1: one solve a frame), /F runs Newton or block descent alone over the first F frames of the case
    instead of their usual share (newton/200), a trailing ! turns the step filter off, and +xS after
    the sweeps of vbd:N or gnn+vbd:N gives a solve left stretched past S its extra sweeps
    (--extra-sweeps-above S: gnn+vbd:20+x1.4).
    """
    body, nofilter = (spec[:-1], True) if spec.endswith("!") else (spec, False)
    body, _ = run_frames(spec)
    body, _, sub = body.partition("@")
    body, _, above = body.partition("+x")
    args: list[str] = []
    if above:
        try:
            stretch = float(above)
        except ValueError:
            stretch = 0.0
        if not stretch > 1.0 or not body.startswith(("vbd:", "gnn+vbd:")):
            raise ValueError(f"{spec!r}: +xS (extra sweeps past a stretch S above 1) follows vbd:N or gnn+vbd:N")
        args += ["--extra-sweeps-above", above]
    if body == "gnn":
        args += ["--refine", "0"]   # the network alone, whatever the weights were trained with
    elif body.startswith("gnn+vbd:"):
        args += ["--refine", str(int(body.split(":")[1]))]
    elif body.startswith("vbd:"):
        args += ["--solver", "vbd", "--vbd-iters", str(int(body.split(":")[1]))]
    elif body == "newton":
        args += ["--solver", "newton", "--newton-iters", "20"]
    else:
        raise ValueError(f"unknown solver spec {spec!r}: use gnn, gnn+vbd:N, vbd:N or newton, with @S and !")
    if sub:
        if body == "gnn":
            raise ValueError(f"{spec!r}: substeps apply to newton, vbd and gnn+vbd only (the network alone steps whole frames)")
        args += ["--substeps", str(int(sub)), "--substep-motion", "0"]
    if nofilter:
        args += ["--step-filter", "off"]
    return args, body == "newton"


def run_frames(spec: str) -> tuple[str, int]:
    """A spec without its ! and /F suffixes, and F (0 without /F)."""
    body, _, run = spec.removesuffix("!").partition("/")
    if run and (not run.isdigit() or int(run) < 1 or not body.startswith(("newton", "vbd"))):
        raise ValueError(f"{spec!r}: /F (a run of the first F frames) takes a positive whole number, after newton or vbd")
    return body, int(run) if run else 0


def frames_for(spec: str, case_frames: int, physics_frames: int = 0) -> int:
    """The frames a solver spec runs of a case: Newton and block descent alone take the first ones
    (`physics_frames` of them where the case says so, F of them with a /F suffix)."""
    run = run_frames(spec)[1]
    if run:
        return min(case_frames, run)
    if spec.startswith("newton"):
        return min(case_frames, physics_frames or NEWTON_FRAMES)
    if spec.startswith("vbd"):
        return min(case_frames, physics_frames or VBD_FRAMES)
    return case_frames


@dataclass
class Case:
    name: str
    what: str
    garment: Path
    body: Path | None = None
    args: list[str] = field(default_factory=list)
    frames: int = 200
    newton: bool = False      # also run the Newton solver (cheap cases only)
    physics_frames: int = 0   # frames of Newton's and block descent's runs when not their defaults


def write_obj(path: Path, v: np.ndarray, f: np.ndarray) -> Path:
    pb4u_cpp.save_obj(str(path), np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32))
    return path


def garment(work: Path, kind: str, triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A generated garment fitted to the shipped body, cached in `work`."""
    path = work / f"{kind}_{triangles}.obj"
    if not path.exists():
        v, f, _ = make_garment(kind, triangles)
        write_obj(path, v, f)
    mesh = pb4u_cpp.load_mesh(str(path))
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def body_cache(path: Path, frames: np.ndarray, samples_per_frame: int = 1) -> Path:
    """A PC2 cache of the body, `samples_per_frame` samples a frame (at 30 fps)."""
    pb4u_cpp.write_pc2(str(path), np.ascontiguousarray(frames, np.float32), 0.0, 1.0 / samples_per_frame)
    return path


LIMB_RAISE = 1.2      # rad, the arm raise's angle above the A-pose
LIMB_SPEED = 10.0     # m/s, the fastest body vertex (a hand) at the middle of each swing
LIMB_SAMPLES = 10     # body samples a frame: substeps see the arc, not its chord between frames


def arm_swing_cache(path: Path, frames: int, fps: float = 30.0) -> tuple[Path, float]:
    """The shipped body's own skeleton raising and lowering both arms (the procedural arm raise,
    looped) so fast that its fastest vertex moves at LIMB_SPEED: the body stays whole (linear-blend
    skinning), unlike a rigid shift of the arm's vertices. Returns the cache and the fastest speed
    measured on it (m/s, by differences of its samples)."""
    body = pb4u_cpp.load_skinned_body(str(ROOT / "assets" / "body.glb"))

    def positions(duration: float, times: np.ndarray) -> np.ndarray:
        anim = pb4u_cpp.procedural_motion(body, {"kind": "arm_raise", "duration": duration, "raise_angle": LIMB_RAISE,
                                                 "amplitude": 1.0})
        motion = pb4u_cpp.SkeletalMotion(body, anim, loop=True)
        return np.stack([np.asarray(motion.positions(float(t)), np.float64) for t in times])

    def fastest(p: np.ndarray, dt: float) -> float:
        return float(np.linalg.norm(np.diff(p, axis=0), axis=2).max() / dt)

    # the speed scales with 1 / duration: measure it over one raise of 1 s, then scale
    fine = 1.0 / 600.0
    duration = fastest(positions(1.0, np.arange(0.0, 1.0 + fine, fine)), fine) / LIMB_SPEED
    dt = 1.0 / (fps * LIMB_SAMPLES)
    cache = positions(duration, np.arange(frames * LIMB_SAMPLES + 1) * dt)
    body_cache(path, cache, LIMB_SAMPLES)
    return path, fastest(cache, dt)


def build_cases(work: Path, quick: bool, only: list[str] | None = None) -> list[Case]:
    """The suite's cases, their inputs generated into `work` (only those named in `only`, if given)."""
    work.mkdir(parents=True, exist_ok=True)

    def want(*names: str) -> bool:
        return only is None or any(n in only for n in names)

    body_obj = ROOT / "assets" / "body.obj"
    body_glb = ROOT / "assets" / "body.glb"
    shirt = ROOT / "assets" / "shirt.obj"
    bm = pb4u_cpp.load_mesh(str(body_obj))
    bv, bf = np.asarray(bm.vertices, np.float64), np.asarray(bm.faces)
    long_frames = 200 if quick else 1000
    n = 60 if quick else 200
    walk = ["--body-motion", "skeleton", "--loop-motion"]
    cases: list[Case] = []

    level = 1 if quick else 4
    if want(f"long_lv{level}"):
        lv_v, lv_f = garment(work, "tshirt", 11000 if quick else 38000)
        lv = write_obj(work / f"tshirt_lv{level}.obj", lv_v, lv_f)
        cases.append(Case(f"long_lv{level}", f"{long_frames} frames at Lv{level} ({len(lv_f)} triangles), walking",
                          lv, body_glb, walk, long_frames))
    if not quick and want("long_100k"):
        big_v, big_f = garment(work, "tshirt", 100000)
        big = write_obj(work / "tshirt_100k.obj", big_v, big_f)
        cases.append(Case("long_100k", f"1000 frames at {len(big_f)} triangles (beyond every level), walking",
                          big, body_glb, walk, 1000))

    # the shipped shirt starting 1 cm inside the body: each vertex 1 cm behind its nearest body point
    sm = pb4u_cpp.load_mesh(str(shirt))
    sv, sf = np.asarray(sm.vertices, np.float64), np.asarray(sm.faces)
    query = pb4u_cpp.BodyQuery(np.ascontiguousarray(bv, np.float32), np.asarray(bf, np.int32))
    near = query.closest(np.ascontiguousarray(sv, np.float32), 1.0)
    inside = np.asarray(near["point"], np.float64) - 0.01 * np.asarray(near["normal"], np.float64)
    cases.append(Case("start_inside", "the shirt starting 1 cm inside the body (pushed out before frame 1)",
                      write_obj(work / "shirt_inside.obj", inside, sf), body_obj, [], n, newton=not quick))
    cases.append(Case("fall_onto_body", "the shirt starting 0.5 m above the body, falling onto it (its hem starts "
                      "in the shoulders: 168 vertices up to 5.6 cm inside, pushed out with the garment kept whole "
                      "before frame 1)",
                      write_obj(work / "shirt_above.obj", sv + [0.0, 0.5, 0.0], sf), body_obj, [], max(n, 90), newton=not quick))
    clear = float(bv[:, 1].max() - sv[:, 1].min()) + 0.02   # the hem 2 cm above the head
    cases.append(Case("drop_onto_body", f"the shirt starting {clear:.2f} m up, clear of the body, falling onto the head "
                      "and shoulders (about 4 m/s at impact)",
                      write_obj(work / "shirt_clear.obj", sv + [0.0, clear, 0.0], sf), body_obj, [], max(n, 90),
                      newton=not quick))
    head_body = ROOT.parent / "shared" / "data" / "garmentcode" / "mean_all_A40.obj"
    if head_body.exists() and want("sheet_on_head"):
        hb = np.asarray(pb4u_cpp.load_mesh(str(head_body)).vertices, np.float64)
        top = hb[np.argmax(hb[:, 1])]
        g = np.linspace(-0.5, 0.5, 71)
        gx, gz = np.meshgrid(g, g)
        sheet_v = np.stack([gx.ravel() + top[0], np.full(gx.size, top[1] + 0.46), gz.ravel() + top[2]], 1)
        idx = np.arange(71 * 71).reshape(71, 71)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        sheet_f = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
        cases.append(Case("sheet_on_head", "a 1 m sheet (5,041 vertices) dropped 0.46 m onto the head of an unseen "
                          "body (GarmentCode's mean body): about 3 m/s at impact",
                          write_obj(work / "sheet.obj", sheet_v, sheet_f), head_body, [], n, newton=not quick,
                          physics_frames=40))   # the impact comes at frame 9

    # fast motion, as point caches of the body at 30 fps
    frames = np.arange(n + 1) / 30.0
    spin = np.stack([bv @ rotation_y(2 * np.pi * 3.0 * t).T for t in frames])
    cases.append(Case("spin_3_turns", "the body spinning at 3 turns per second",
                      shirt, body_obj, ["--body-motion", str(body_cache(work / "spin.pc2", spin))], n, newton=not quick))
    if want("limb_10_m_s"):   # a few seconds of skinning: only when asked for
        limb_path, limb_speed = arm_swing_cache(work / "limb.pc2", n)
        cases.append(Case("limb_10_m_s", f"both arms of the skinned body swinging up and down through {LIMB_RAISE:.1f} rad, "
                          f"the hands at up to {limb_speed:.1f} m/s ({LIMB_SAMPLES} body samples a frame)",
                          shirt, body_obj, ["--body-motion", str(limb_path)], n, newton=not quick))
    stop = [bv + [0.0, 0.0, min(t, 0.5) * 3.0] for t in frames]   # 3 m/s forwards, then a dead stop
    cases.append(Case("sudden_stop", "the body running forwards at 3 m/s and stopping dead at 0.5 s",
                      shirt, body_obj, ["--body-motion", str(body_cache(work / "stop.pc2", np.stack(stop)))], n, newton=not quick))

    cases.append(Case("fps_10", "10 frames per second (dt = 0.1 s), walking", shirt, body_glb, walk + ["--fps", "10"],
                      max(20, n // 3), newton=not quick))
    cases.append(Case("fps_120", "120 frames per second, walking", shirt, body_glb, walk + ["--fps", "120"], n * 2))

    lo = {k: v[0] for k, v in MATERIAL_RANGES.items()}
    hi = {k: v[1] for k, v in MATERIAL_RANGES.items()}
    soft = f"mu={lo['mu']},lambda={lo['lam']},bending={lo['bending']},density={lo['density']}"
    stiff = f"mu={hi['mu']},lambda={hi['lam']},bending={hi['bending']},density={hi['density']}"
    cases.append(Case("material_soft", "the softest, lightest material of the training ranges", shirt, body_glb,
                      walk + ["--material", soft], n, newton=not quick))
    cases.append(Case("material_stiff", "the stiffest, heaviest material of the training ranges", shirt, body_glb,
                      walk + ["--material", stiff], n, newton=not quick))
    cases.append(Case("density_light_stiff", "the lightest density with the stiffest membrane", shirt, body_glb,
                      walk + ["--material", f"mu={hi['mu']},lambda={hi['lam']},density={lo['density']}"], n))
    cases.append(Case("density_heavy_soft", "the heaviest density with the softest membrane", shirt, body_glb,
                      walk + ["--material", f"mu={lo['mu']},lambda={lo['lam']},density={hi['density']}"], n))

    tiny_v, tiny_f = garment(work, "tshirt", 100)
    tiny = write_obj(work / "tshirt_tiny.obj", tiny_v, tiny_f)
    cases.append(Case("pins_only", "the shirt hanging from its highest vertices, no body", shirt, None,
                      ["--pin", "highest"], n, newton=not quick))
    if want("waistband_pinned", "separate_pieces"):
        skirt_v, skirt_f = garment(work, "skirt", 4000)
        skirt = write_obj(work / "skirt.obj", skirt_v, skirt_f)
        cases.append(Case("waistband_pinned", "a skirt with its waistband pinned to a walking body", skirt, body_glb,
                          walk + ["--pin", "highest@body"], n))
        pieces_v = np.concatenate([sv, skirt_v])
        pieces_f = np.concatenate([sf, skirt_f + len(sv)])
        # the skirt's waistband pinned to the body, as in waistband_pinned: an unpinned skirt slides
        # off the hips within 10 frames and falls freely (past 50 m/s by frame 172), which tests no solver
        skirt_mesh = pb4u_cpp.load_mesh(str(work / "skirt_4000.obj"))
        band = pb4u_cpp.pins_on_loop(pb4u_cpp.build_topology(skirt_mesh), np.asarray(skirt_mesh.vertices), "highest")
        band_pin = "indices=" + ",".join(str(len(sv) + int(i)) for i in band) + "@body"
        cases.append(Case("separate_pieces", "a shirt and a skirt as one mesh of two pieces (the skirt's waistband "
                          "pinned to the body), walking",
                          write_obj(work / "pieces.obj", pieces_v, pieces_f), body_glb, walk + ["--pin", band_pin], n))
    cases.append(Case("tiny_garment", f"a {len(tiny_f)}-triangle shirt on the still body", tiny, body_obj, [], n,
                      newton=True))

    # degenerate garments: each defect added to the tiny shirt (so that Newton runs too)
    tv, tf = tiny_v.astype(np.float64), tiny_f.astype(np.int64)
    zero_v = np.concatenate([tv, tv[tf[:5, 0]]])                   # 5 zero-area triangles on a corner's copy
    zero_f = np.concatenate([tf, np.stack([tf[:5, 0], tf[:5, 1], len(tv) + np.arange(5)], 1)])
    cases.append(Case("zero_area", "five zero-area triangles (a corner, its neighbour and a copy of the corner)",
                      write_obj(work / "zero_area.obj", zero_v, zero_f), body_obj, [], n, newton=True))
    dup_f = tf.copy()
    dup_v = np.concatenate([tv, tv[tf[:10, 0]]])                   # 10 corners split into unwelded copies
    dup_f[:10, 0] = len(tv) + np.arange(10)
    cases.append(Case("duplicate_vertices", "ten corners duplicated (unwelded copies at the same place)",
                      write_obj(work / "duplicates.obj", dup_v, dup_f), body_obj, [], n, newton=True))
    a, b = tf[0, 0], tf[0, 1]
    sliver_v = np.concatenate([tv, [(tv[a] + tv[b]) / 2 + 1e-5]])
    sliver_f = np.concatenate([tf, [[a, b, len(tv)]]])
    cases.append(Case("sliver", "a sliver triangle (height 1e-5 m) on an edge",
                      write_obj(work / "sliver.obj", sliver_v, sliver_f), body_obj, [], n, newton=True))
    nm_v = np.concatenate([tv, [tv[a] + [0.0, 0.0, 0.02]]])
    nm_f = np.concatenate([tf, [[a, b, len(tv)]]])                 # a third triangle on one edge
    cases.append(Case("non_manifold", "a third triangle on an interior edge (non-manifold)",
                      write_obj(work / "non_manifold.obj", nm_v, nm_f), body_obj, [], n, newton=True))
    iso_v = np.concatenate([tv, [[0.0, 2.0, 0.0], [0.5, 1.0, 0.3]]])
    cases.append(Case("isolated_vertices", "two vertices that belong to no triangle",
                      write_obj(work / "isolated.obj", iso_v, tf), body_obj, [], n, newton=True))
    keep = np.ones(len(bf), bool)
    keep[np.random.default_rng(0).choice(len(bf), len(bf) // 20, replace=False)] = False
    holes = write_obj(work / "body_holes.obj", bv, bf[keep])
    cases.append(Case("body_with_holes", "a body with 5% of its triangles removed (not watertight)",
                      shirt, holes, [], n, newton=not quick))
    flipped = write_obj(work / "body_flipped.obj", bv, bf[:, ::-1])
    cases.append(Case("body_flipped", "a body with every normal flipped (inside out)", shirt, flipped, [], n, newton=not quick))
    return [c for c in cases if want(c.name)]


def judge(stats: dict) -> tuple[bool, dict]:
    frames = stats["frames"]
    per = stats["per_frame"]
    settle = min(max(10, int(SETTLE_SHARE * frames)), frames // 2)
    energy = np.asarray(per["energy_total"], float)
    stretch = np.asarray(per["stretch"], float)[settle:]
    pen = np.asarray(per["penetration"], float)[settle:]
    m = {
        "energy_abs_max": float(np.abs(energy).max()) if energy.size else 0.0,
        "stretch_settled_max": float(stretch.max()) if stretch.size else float("nan"),
        "penetration_settled_max": float(pen.max()) if pen.size else float("nan"),
    }
    ok = (np.isfinite(energy).all() and m["energy_abs_max"] <= ENERGY_BOUND
          and (not stretch.size or m["stretch_settled_max"] <= STRETCH_BOUND)
          and (not pen.size or m["penetration_settled_max"] <= PENETRATION_BOUND))
    return bool(ok), m


def weights_digest(weights: Path | None) -> str:
    """SHA-256 of the weight file a run used (None: the shipped default), as pb4u.gates names weights."""
    from pb4u._paths import asset_path
    from pb4u.gates.measure import sha256
    return sha256(Path(weights) if weights is not None else asset_path("pb4u_default.h5"))


def run_case(binary: Path, case: Case, solver: str, weights: Path | None, work: Path, threads: int,
             timeout: float) -> dict:
    tag = "".join(c if c.isalnum() else "_" for c in solver)
    out = work / f"{case.name}_{tag}.h5"
    stats = work / f"{case.name}_{tag}.json"
    for p in (out, stats):
        p.unlink(missing_ok=True)
    frames = frames_for(solver, case.frames, case.physics_frames)
    cmd = [str(binary), "--garment", str(case.garment), "--frames", str(frames), "--quiet",
           "--threads", str(threads), "--stats-json", str(stats), "--out", str(out), *case.args]
    if case.body is not None:
        cmd += ["--body", str(case.body)]
    if weights is not None:
        cmd += ["--weights", str(weights)]
    cmd += solver_args(solver)[0]
    started = time.time()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        rc, err = p.returncode, p.stderr.strip()
    except subprocess.TimeoutExpired:
        rc, err = None, f"timed out after {timeout:.0f} s"
    row = {"case": case.name, "what": case.what, "solver": solver, "frames": frames, "seconds": round(time.time() - started, 1),
           "rc": rc, "message": err.splitlines()[-1] if err else ""}
    row["weights_sha256"] = weights_digest(weights)   # which weights ran it (pb4u.gates reads the rows by it)
    leftovers = [p.name for p in work.glob(f"{case.name}_{tag}.*")] if rc != 0 else []
    if rc == 0:
        s = json.loads(stats.read_text())
        ok, m = judge(s)
        row.update(m, frames_done=s["frames"], ms_per_frame=s["ms_per_frame"]["median"],
                   triangles=s["triangles"], status="pass" if ok else "fail")
        for key in ("extra_sweep_solves", "extra_sweep_solves_after_filter"):   # --extra-sweeps-above was on
            if key in s:
                row[key] = s[key]
    elif rc == 1 and "diverged at frame" in err and len(err.splitlines()) == 1 and not leftovers:
        row.update(status="detected", frames_done=int(err.split("diverged at frame ")[1].split(":")[0]) - 1)
    else:
        row.update(status="fail", leftovers=leftovers)
    for p in (out, stats):
        p.unlink(missing_ok=True)
    return row


def fmt(v, spec=".3g"):
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def render(rows: list[dict], meta: dict) -> str:
    counts = {s: sum(r["status"] == s for r in rows) for s in ("pass", "detected", "fail")}
    lines = [
        "# Stability",
        "",
        (f"Measured on {meta['machine']} with "
         + ", then ".join(f"`{c['command']}` ({c['date']}, {c['threads']} thread{'s' if c['threads'] != 1 else ''})"
                          for c in meta["commands"])
         + f" (weights: {meta['weights']}; {meta['wall_minutes']:.1f} min in all)."
         if meta.get("commands") else
         f"Measured {meta['date']} on {meta['machine']} with `{meta['command']}` "
         f"(weights: {meta['weights']}; {meta['threads']} thread{'s' if meta['threads'] != 1 else ''}; "
         f"{meta['wall_minutes']:.1f} min)."),
        "",
        "Each case runs `pb4u_sim` with the divergence guard at its defaults (an edge past 4× its rest length, "
        "a vertex faster than 50 m/s, or the largest stretch above 1.5 for 10 frames in a row stops the run; "
        "non-finite positions always do). "
        f"**Pass**: the run finishes, every frame's total energy is finite and within ±{ENERGY_BOUND:g} J, and once "
        f"settled (after the first {int(SETTLE_SHARE * 100)}% of the frames, at least 10 but at most half) the largest edge stretch "
        f"stays ≤ {STRETCH_BOUND} and the share of vertices inside the body ≤ {PENETRATION_BOUND:.0%}. "
        "**Detected**: pb4u_sim stopped with its one-line divergence error and wrote nothing. "
        "**Fail**: anything else (a finished run outside the bounds, a crash, another error, an output left behind). "
        f"Newton runs take the first {NEWTON_FRAMES} frames, at most 20 iterations per frame; block descent alone "
        f"(`vbd:N`, N sweeps a frame) the first {VBD_FRAMES}; `/F` marks a Newton or block descent run over the first F "
        "frames instead. `gnn+vbd:N` is the network refined by N sweeps a frame; "
        "`@S` divides each frame into exactly S substeps; without it a run takes pb4u_sim's automatic substeps "
        "(one solve per 2.5 cm that the body, or the garment near it, moves within a frame, `--substep-motion`), "
        "pb4u_sim's default since 2026-12-21: the rows without @ of the commands dated earlier above took one solve "
        "a frame (where neither the body nor the garment near it moves 2.5 cm in a frame the two are the same); "
        "`!` marks a run without the step filter (continuous collision "
        "against the body's moving triangles, on by default for every solver but the network alone). The ms/frame column is "
        "the wall time of this run, which shared the machine with other jobs: a sanity figure, not a benchmark "
        "(docs/BENCHMARKS.md has those).",
        "",
        f"Result: {counts['pass']} pass, {counts['detected']} detected, {counts['fail']} fail, of {len(rows)} runs. "
        + " ".join(f"{solver}: " + ", ".join(f"{sum(r['status'] == st and r['solver'] == solver for r in rows)} {st}"
                                            for st in ("pass", "detected", "fail")) + "."
                   for solver in dict.fromkeys(r["solver"] for r in rows)),
        "",
        "| case | solver | status | frames done | energy max (J) | stretch settled | penetration settled | ms/frame | note |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        note = r["message"] if r["status"] != "pass" else ""
        if r["status"] == "detected":
            note = note.split(": ", 2)[-1].split(". Nothing")[0] if ": " in note else note
        lines.append(f"| {r['case']} | {r['solver']} | {r['status']} | {r.get('frames_done', '–')}/{r['frames']} | "
                     f"{fmt(r.get('energy_abs_max'))} | {fmt(r.get('stretch_settled_max'))} | "
                     f"{fmt(r.get('penetration_settled_max'), '.2%')} | "
                     f"{fmt(r.get('ms_per_frame'), '.1f')} | {note.replace('|', '/')} |")
    if meta.get("findings"):   # measured notes on cases outside the bounds, kept in the JSON beside the rows
        lines += ["", "## What the runs outside the bounds show", ""] + [f"- {x}" for x in meta["findings"]]
    lines += ["", "Cases:", ""]
    seen = set()
    for r in rows:
        if r["case"] not in seen:
            seen.add(r["case"])
            lines.append(f"- `{r['case']}`: {r['what']}")
    for name, title in (("fuzz.json", "Fuzzing (tools/fuzz.sh)"), ("sanitizers.json", "Sanitizers (tools/sanitize.sh)")):
        path = ROOT / "docs" / name
        if path.exists():
            lines += ["", f"## {title}", "", render_extra(json.loads(path.read_text()))]
    return "\n".join(lines) + "\n"


def render_extra(data: dict) -> str:
    lines = [f"Measured {data['date']} on {data['machine']} with `{data['command']}`.", ""]
    cols = list(data["rows"][0].keys()) if data["rows"] else []
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in data["rows"]:
        lines.append("| " + " | ".join(str(r[c]) for c in cols) + " |")
    if data.get("notes"):
        lines += ["", data["notes"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="shorter runs, no 100K-triangle case")
    p.add_argument("--binary", default=str(ROOT / "build" / "bin" / "pb4u_sim"))
    p.add_argument("--weights", default=None, help="weight file (default: the shipped one)")
    p.add_argument("--work", default=str(ROOT / "out" / "stability"), help="folder for the generated inputs")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    p.add_argument("--only", nargs="*", help="run only these cases")
    p.add_argument("--solvers", nargs="*", default=None,
                   help="solver specs to run on every case (gnn, gnn+vbd:N, vbd:N, newton, with @S substeps and a "
                        "trailing ! for no step filter); default: gnn on every case and newton on the cheap ones")
    p.add_argument("--append", action="store_true",
                   help="add these rows to the JSON file's (replacing rows of the same case and solver)")
    p.add_argument("--json", default=str(ROOT / "docs" / "stability.json"))
    p.add_argument("--md", default=str(ROOT / "docs" / "STABILITY.md"))
    p.add_argument("--render", action="store_true", help="only rewrite the document from the JSON files")
    args = p.parse_args(argv)
    if args.render:
        data = json.loads(Path(args.json).read_text())
        write_atomic(Path(args.md), render(data["rows"], data["meta"]))
        return 0
    work = Path(args.work)
    started = time.time()
    cases = build_cases(work, args.quick, args.only)
    if args.only:
        cases = [c for c in cases if c.name in args.only]
    rows = []
    for spec in args.solvers or []:
        solver_args(spec)   # refuse a bad spec before anything runs
    for case in cases:
        specs = args.solvers or (("gnn", "newton") if case.newton else ("gnn",))
        for solver in specs:
            row = run_case(Path(args.binary), case, solver, Path(args.weights) if args.weights else None, work,
                           args.threads, args.timeout)
            rows.append(row)
            print(f"{row['case']:22s} {solver:6s} {row['status']:8s} {row.get('frames_done', '-')}/{row['frames']} "
                  f"{row['seconds']:7.1f} s  {row['message'][:110]}", flush=True)
    if args.append and Path(args.json).exists():
        old = json.loads(Path(args.json).read_text())
        fresh = {(r["case"], r["solver"]) for r in rows}
        rows = [r for r in old["rows"] if (r["case"], r["solver"]) not in fresh] + rows
        commands = old["meta"].get("commands", [{k: old["meta"][k] for k in ("command", "date", "threads")}])
    else:
        commands = []
    command = "python tools/stability.py" + " ".join([""] + (argv if argv is not None else sys.argv[1:]))
    dated = {"command": command, "date": datetime.date.today().isoformat(), "threads": args.threads}
    meta = {"date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "command": command, "commands": commands + [dated],
            "weights": args.weights or "assets/pb4u_default.h5", "threads": args.threads,
            "wall_minutes": (time.time() - started) / 60 + (old["meta"]["wall_minutes"] if commands else 0.0)}
    if commands and old["meta"].get("findings"):   # an appended run keeps the notes written beside the rows
        meta["findings"] = old["meta"]["findings"]
    write_atomic(Path(args.json), json.dumps({"meta": meta, "rows": rows}, indent=1))
    write_atomic(Path(args.md), render(rows, meta))
    print(f"wrote {args.md} and {args.json}")
    return 0 if all(r["status"] != "fail" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
