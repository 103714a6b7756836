"""The accuracy study's document: the Pareto front, the fastest method to each gap, the table of
methods, the plot and docs/ACCURACY_VS_TIME.md (pb4u.study.measure computes what it shows)."""
from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from pb4u import defaults
from pb4u.study.measure import *  # noqa: F401,F403  (the constants and measurements it reports)
from pb4u.study.measure import ROOT, peer_note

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
    names = ["gnn (formula", "gnn+vbd 2 sweeps", "gnn+vbd 10 sweeps", "gnn+vbd 20 sweeps", "vbd 1 sweeps", "vbd 2 sweeps", "vbd 10 sweeps",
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
            label = ("network alone (shipped weights, --refine 0)" if label.startswith("gnn (formula")
                     else "network + 20 sweeps (the shipped default)" if label == "gnn+vbd 20 sweeps"
                     else label.replace("gnn+vbd", "network +"))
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
    ablations = ablation_checkpoints()
    trained = (", ".join(f"{variant} {path}" for variant, path in ablations.items()) if ablations
               else "none found under runs/")
    return (f"assets/pb4u_default.h5 as of {day}: {training.get('steps', '?')} training "
            f"iterations, from {training.get('checkpoint', 'an unnamed checkpoint')}; the trained "
            f"ablations, each trained with the same recipe to the same iteration: {trained}")


def publish(result: dict, args, study_path: Path, conv_path: Path, docs: Path) -> dict | None:
    """Writes a study's JSON (and --json rows) and plot; returns the convergence run to show beside it."""
    write_json(result, study_path)
    if args.json:
        write_json(result["rows"], Path(args.json))
    plot(result["rows"], docs / "accuracy_vs_time.png")
    return json.loads(conv_path.read_text()) if conv_path.exists() else partial_convergence()
