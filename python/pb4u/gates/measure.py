"""The gates a weight file must pass before it ships as the default: single-frame gaps against
each frame's optimum, free fall, draping, the demo scene at every level, the stability suite, the
accuracy study, the ablations and the engine's speed. Each gate is measured on the weights given,
read from an existing study, or reported as not measured; a gate not measured never passes.

    .venv/bin/python tools/model_gates.py --weights assets/pb4u_default.h5 --json out/gates.json --threads 1 \\
        --study-json docs/accuracy_vs_time.json
    .venv/bin/python tools/model_gates.py --weights runs/full/step_7500.pt --json out/new.json \\
        --compare docs/model_gates_default.json          # measure, then side by side with the old
    .venv/bin/python tools/model_gates.py --json out/new.json --compare docs/model_gates_default.json
    .venv/bin/python tools/model_gates.py --weights W --json F --only free_fall_gap,shirt_fall_distance
    .venv/bin/python tools/model_gates.py --weights W --json F --skip-slow     # the gates of seconds only
    .venv/bin/python tools/model_gates.py --weights W --json F --slow          # also the stability suite (~12 min)

A checkpoint (.pt) is exported to a temporary weight file by `python -m pb4u.export` first. Prints
the table, writes the JSON and (re)writes docs/MODEL_GATES.md (--md). The Lv1–Lv4 t-shirts (from
data/eval.h5 when it is there, else generated like the eval data) and the training level's t-shirt
(from data/train.h5, else a t-shirt-only training set built by pb4u.data) are kept under --work.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[3]   # the checkout: its build, assets and docs
from pb4u import defaults  # noqa: E402
from pb4u.catalog import write_atomic  # noqa: E402

FPS = 30.0
DT = 1.0 / FPS
G = 9.81
LEVELS = (1, 2, 3, 4)
FALL_FRAMES = 30
DRAPE_FRAMES = 200
DEMO_FRAMES = 200
FALLING_AFTER = 10          # the "already falling" frame start: after this many frames of exact free fall
STRETCH_FACTOR = 1.1        # the uniformly stretched frame start
SPEED_FRAMES, SPEED_WARMUP = 10, 3
NOT_MEASURED = "not measured"
ABLATIONS = ("no_propagation_control", "no_update_scaling", "mgn")


class Gate:
    """One gate: its checks are (part of the measurement, "<=" or ">=", bound); it passes when it
    was measured and every check holds (a part that could not be measured fails its check)."""

    def __init__(self, name: str, title: str, target: str, checks: list[tuple[str, str, float]], cost: str):
        self.name, self.title, self.target, self.checks, self.cost = name, title, target, checks, cost


GATES = [
    Gate("free_fall_gap", "free fall from rest (lv0, no body), single-frame relative gap", "≤ 0.01",
         [("gap", "<=", 0.01)], "fast"),
    Gate("falling_gap", f"already falling (lv0, no body, after {FALLING_AFTER} frames of exact free fall), "
         "single-frame gap", "≤ 0.01", [("gap", "<=", 0.01)], "fast"),
    Gate("stretch_gap", "uniform 10% stretch (lv0 rest shape scaled 1.1 about its centroid, at rest, no body), "
         "single-frame gap", "≤ 0.3", [("gap", "<=", 0.3)], "fast"),
    Gate("shirt_fall_distance", f"assets/shirt.obj, no body, {FALL_FRAMES} frames: distance fallen",
         "within 2% of 5.07 m", [("error", "<=", 0.02)], "fast"),
    Gate("shirt_fall_stretch", "the same: p99 / max edge stretch over the run", "≤ 1.01 / 1.05",
         [("p99", "<=", 1.01), ("max", "<=", 1.05)], "fast"),
    Gate("drape_drop", f"assets/shirt.obj on the still assets/body.obj, {DRAPE_FRAMES} frames: mean height drop "
         f"from frame 30 to {DRAPE_FRAMES} (a rise counts as much as a drop: the shirt must hold its height)",
         "≤ 3 cm", [("moved_m", "<=", 0.03)], "minutes"),
    Gate("drape_shape", f"the same: p99 / max stretch at frame {DRAPE_FRAMES}; share of vertices inside the body",
         "≤ 1.15 / 1.3; ≤ 1%", [("p99", "<=", 1.15), ("max", "<=", 1.3), ("inside", "<=", 0.01)], "minutes"),
    Gate("demo_levels", f"the tools/demo.sh scene with the guard on, the t-shirt at Lv1–Lv4, {DEMO_FRAMES} frames "
         "walking", "no stop, p99 stretch ≤ 1.2", [("stopped", "<=", 0), ("p99", "<=", 1.2)], "minutes"),
    Gate("stability", "stability suite (tools/stability.py), GNN cases", "≥ 20 of 24 pass",
         [("passed", ">=", 20)], "slow"),
    Gate("accuracy", "accuracy-vs-time gap at Lv1–Lv4, project / MakeHuman t-shirt (worst level)", "≤ 0.1 / ≤ 0.5",
         [("project", "<=", 0.1), ("makehuman", "<=", 0.5)], "study"),
    Gate("ablations", "full beats every ablation at Lv3 and Lv4 (total loss, every garment set of the results)",
         "yes", [("lost", "<=", 0), ("compared", ">=", 1)], "results"),
    Gate("speed", "engine speed, ms per frame (tools/bench_engine.py's engine worker, still body)",
         "≤ 30 ms Lv1, ≤ 150 ms Lv4, or a measured trade stated", [("lv1_ms", "<=", 30.0), ("lv4_ms", "<=", 150.0)],
         "minutes"),
]
BY_NAME = {g.name: g for g in GATES}


# ---------------------------------------------------------------- judging (pure: the test uses it too)

def as_number(value) -> float | None:
    """A measured part as a float: JSON keeps non-finite values as the strings "inf" / "nan"."""
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def check_holds(value, op: str, bound: float) -> bool:
    v = as_number(value)
    if v is None or math.isnan(v):
        return False
    return v <= bound if op == "<=" else v >= bound


def judge(name: str, measured) -> bool | None:
    """True / False from the gate's checks on a measurement; None when it was not measured."""
    if measured == NOT_MEASURED or measured is None:
        return None
    return all(check_holds(measured.get(part), op, bound) for part, op, bound in BY_NAME[name].checks)


def jsonable(value):
    """Numbers as JSON numbers where finite, as "inf" / "-inf" / "nan" otherwise."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else str(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def fmt(value, spec: str = ".3g") -> str:
    v = as_number(value)
    if v is None:
        return "–"
    return format(v, spec) if math.isfinite(v) else str(v)


def describe(name: str, m) -> str:
    """The measured value of a gate in the table's words."""
    if m == NOT_MEASURED or m is None:
        return NOT_MEASURED
    if name in ("free_fall_gap", "falling_gap", "stretch_gap"):
        return fmt(m["gap"])
    if name == "shirt_fall_distance":
        return f"{fmt(m['fallen_m'], '.3f')} m of {fmt(m['exact_m'], '.3f')} ({100 * as_number(m['error']):.0f}% off)"
    if name == "shirt_fall_stretch":
        return f"{fmt(m['p99'])} / {fmt(m['max'])}"
    if name == "drape_drop":
        return f"{round(100 * as_number(m['drop_m']), 1) + 0.0:.1f} cm"   # + 0.0: no "-0.0"
    if name == "drape_shape":
        return f"{fmt(m['p99'])} / {fmt(m['max'])}; {100 * as_number(m['inside']):.2f}%"
    if name == "demo_levels":
        parts = [f"stopped at {r['stopped_at']}" if r["stopped_at"] else f"p99 {fmt(r['p99'])}" for r in m["levels"]]
        return f"Lv{m['levels'][0]['level']}–Lv{m['levels'][-1]['level']}: " + " / ".join(parts)
    if name == "stability":
        return f"{m['passed']} of {m['cases']} pass ({m['detected']} detected, {m['failed']} fail)"
    if name == "accuracy":
        return ("project " + "/".join(fmt(g) for g in m["project_levels"]) + "; MakeHuman " +
                "/".join(fmt(g) for g in m["makehuman_levels"]))
    if name == "ablations":
        return ("yes" if m["lost"] == 0 and m["compared"] else "no") + f" ({m['compared'] - m['lost']} of " \
               f"{m['compared']} comparisons won)"
    if name == "speed":
        text = f"{fmt(m['lv1_ms'], '.1f')} / {fmt(m['lv4_ms'], '.1f')} ms"
        if "lv1_network_ms" in m:
            text += f" (the network alone: {fmt(m['lv1_network_ms'], '.1f')} / {fmt(m['lv4_network_ms'], '.1f')} ms)"
        trade = m.get("trade")
        if trade:
            text += (f"; a measured trade: +{fmt(trade['extra_ms'][0], '.1f')} / +{fmt(trade['extra_ms'][1], '.1f')} ms "
                     f"a frame for the {len(trade['gained'])} gates this run passes and the network alone fails "
                     f"({', '.join(trade['gained'])}; {trade['against']}, {trade['date']})")
        return text
    return json.dumps(m)


def verdict(passed, entry: dict | None = None) -> str:
    """The table's word for a gate; a speed gate passed by a measured trade says so."""
    if passed is True and entry is not None and isinstance(entry.get("measured"), dict) and entry["measured"].get("trade"):
        return "pass (a measured trade)"
    return {True: "pass", False: "FAIL", None: NOT_MEASURED}[passed]


def speed_trade(gates: list[dict], alone: dict | None, alone_name: str, sha: str) -> str | None:
    """The speed gate's other way to pass: when the default (the network refined) misses the speed
    targets, the trade is stated if the same run timed the network alone and passes gates that the
    network alone fails in `alone` (a gate file of the same weights with --refine 0). Marks the
    speed entry passed with the trade in its measurement; returns why not, or None."""
    speed = next((g for g in gates if g["name"] == "speed"), None)
    if speed is None or speed["pass"] is not False:
        return "the speed gate is not measured, or within its targets"
    m = speed["measured"]
    if "lv1_network_ms" not in m:
        return "the network alone was not timed (the run measured the network alone itself)"
    if alone is None:
        return "no gate file of the network alone given (--alone)"
    if alone.get("refine") != 0 or alone.get("sha256") != sha:
        return f"{alone_name} is not a gate file of these weights with --refine 0"
    theirs = {g["name"]: g["pass"] for g in alone["gates"]}
    gained = [g["name"] for g in gates if g["name"] != "speed" and g["pass"] is True and theirs.get(g["name"]) is False]
    if not gained:
        return "the network alone fails no gate that this run passes"
    m["trade"] = {"against": alone_name, "date": alone["date"], "gained": gained,
                  "extra_ms": [m["lv1_ms"] - m["lv1_network_ms"], m["lv4_ms"] - m["lv4_network_ms"]]}
    speed["pass"] = True
    speed["value"] = describe("speed", m)
    return None


# ---------------------------------------------------------------- inputs

STABILITY_KEYS = ("case", "status", "frames", "frames_done", "message")   # what the gate keeps of a suite row


def stability_counts(rows: list[dict]) -> dict:
    """The stability gate's measurement from the suite's rows of every case."""
    return {"passed": sum(r["status"] == "pass" for r in rows), "detected": sum(r["status"] == "detected" for r in rows),
            "failed": sum(r["status"] == "fail" for r in rows), "cases": len(rows), "rows": rows}


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def machine() -> dict:
    from pb4u.machine import cpu_model, system
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "system": system()}


def weight_file(path: Path, folder: Path) -> tuple[str, str]:
    """The weight file to run: the .h5 itself, or a checkpoint exported into `folder` by the
    package's exporter. Returns (path, how it was obtained)."""
    if path.suffix == ".h5":
        return str(path), "the file itself"
    out = folder / (path.stem + ".h5")
    from pb4u.export import main as export
    if export(["--checkpoint", str(path), "--out", str(out)]) != 0:
        raise SystemExit(f"model_gates: could not export {path}")
    return str(out), f"exported by `python -m pb4u.export --checkpoint {path} --out <temporary>.h5`"


def source_version() -> str:
    """The checkout's commit (with -dirty when its files differ from it)."""
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def training_of(weights: str) -> dict:
    """What the weight file says of its training (steps, checkpoint), where it says it."""
    try:
        from pb4u.weights import load_weights
        training = load_weights(weights)[1]
        return {k: training[k] for k in ("steps", "checkpoint") if k in training}
    except Exception as error:   # the gates run on the engine; this is only the document's note
        return {"note": f"training record not read: {type(error).__name__}"}


class Inputs:
    """The garments the gates run on, built into `work` (git-ignored data/) when missing. `used`
    says where each input came from (kept beside them in work/inputs.json), `built` what was
    built in this run."""

    def __init__(self, work: Path, train_data: Path, eval_data: Path):
        self.work, self.train_data, self.eval_data = work, train_data, eval_data
        self.built: list[str] = []
        self.used: dict[str, str] = {}
        self._lv0 = None
        self._record = work / "inputs.json"
        self._how = json.loads(self._record.read_text()) if self._record.exists() else {}

    def _made(self, path: Path, how: str) -> None:
        self.built.append(rel(path))
        self._how[path.name] = how
        write_atomic(self._record, json.dumps(self._how, indent=1) + "\n")

    def _use(self, path: Path, default: str) -> None:
        self.used[rel(path)] = self._how.get(path.name, default) + (" (built in this run)" if rel(path) in self.built
                                                                  else "")

    def lv0(self) -> tuple[np.ndarray, np.ndarray, str]:
        """The training t-shirt at the training level (lv0) from the training data builder."""
        if self._lv0 is None:
            from pb4u.data import BuildConfig, Dataset, build
            source = self.train_data
            if not source.exists():
                source = self.work / "train_tshirt.h5"
                if not source.exists():
                    self.work.mkdir(parents=True, exist_ok=True)
                    print(f"model_gates: building the training t-shirt into {source} (pb4u.data)", file=sys.stderr)
                    build(BuildConfig(kind="train", garment_types=("tshirt",), motions_per_kind=1, max_frames=2),
                          source)
                    self._made(source, "`pb4u.data.build(BuildConfig(kind='train', garment_types=('tshirt',), "
                                       "motions_per_kind=1, max_frames=2))`: the training data's t-shirt at the "
                                       "training level")
            self._use(source, "the training data set")
            with Dataset(source) as data:
                v, f, attrs = data.garment("tshirt/lv0")
            self._lv0 = (np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32),
                         f"tshirt/lv0 of {rel(source)} ({len(v)} vertices, {len(f)} triangles)")
        return self._lv0

    def level(self, level: int) -> Path:
        """The t-shirt at Lv1–Lv4 as an OBJ: the eval data's when it is there, else made by the
        same generator (pb4u.assets.garments.make_garment at the level's triangle count)."""
        path = self.work / f"tshirt_lv{level}.obj"
        if path.exists():
            self._use(path, f"the t-shirt at Lv{level}")
            return path
        import pb4u_cpp
        self.work.mkdir(parents=True, exist_ok=True)
        if self.eval_data.exists():
            from pb4u.data import Dataset
            with Dataset(self.eval_data) as data:
                v, f, _ = data.garment(f"tshirt/lv{level}")
            how = f"tshirt/lv{level} of {rel(self.eval_data)}"
        else:
            from pb4u.assets.garments import LEVELS as TRIANGLES, make_garment
            print(f"model_gates: making the t-shirt at Lv{level} into {path}", file=sys.stderr)
            v, f, _ = make_garment("tshirt", TRIANGLES[level])
            how = f"`make_garment('tshirt', {TRIANGLES[level]})` (as `python -m pb4u.data build --kind eval`)"
        tmp = path.with_name(path.stem + ".tmp.obj")
        pb4u_cpp.save_obj(str(tmp), np.ascontiguousarray(v, np.float32), np.ascontiguousarray(f, np.int32))
        os.replace(tmp, path)
        self._made(path, how)
        self._use(path, how)
        return path


def rel(path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


# ---------------------------------------------------------------- measuring

def edge_stretch(rest: np.ndarray, faces: np.ndarray):
    """A function of positions (V×3, or T×V×3) giving each edge's length over its rest length, on
    the edges pb4u_sim's stretch measure uses (pb4u.simulate.guard_edges)."""
    from pb4u.graph import GarmentGraph
    from pb4u.simulate import guard_edges
    edges, rest_len = guard_edges(GarmentGraph.build(rest, faces))
    edges, rest_len = edges.numpy(), rest_len.numpy().astype(np.float64)

    def stretch(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float64)
        return np.linalg.norm(x[..., edges[:, 1], :] - x[..., edges[:, 0], :], axis=-1) / rest_len
    return stretch


class Sim:
    """pb4u_sim runs with the weights, one at a time, their command lines kept for the document."""

    def __init__(self, binary: Path, weights: str, threads: int, scratch: Path, shown_weights: str, refine: int = 0):
        self.binary, self.weights, self.threads, self.scratch = binary, weights, threads, scratch
        self.shown_weights, self.refine = shown_weights, refine

    def run(self, name: str, garment: Path, frames: int, extra: list[str], guard: bool) -> dict:
        out = self.scratch / f"{name}.h5"
        out.unlink(missing_ok=True)
        args = ["--garment", rel(garment), "--frames", str(frames), *extra, "--refine", str(self.refine)]
        if not guard:
            args += ["--max-stretch", "0", "--max-speed", "0", "--drift-frames", "0"]
        args += ["--threads", str(self.threads), "--quiet"]
        shown = " ".join(["build/bin/pb4u_sim", *args, "--weights", self.shown_weights, "--out", "RUN.h5"])
        for attempt in range(30):   # the binary may be rebuilt under us: wait for it
            if self.binary.exists():
                break
            time.sleep(10)
        env = dict(os.environ, OMP_NUM_THREADS=str(self.threads), PB4U_NUM_THREADS=str(self.threads),
                   OPENBLAS_NUM_THREADS="1")
        started = time.time()
        p = subprocess.run([str(self.binary), *args, "--weights", self.weights, "--out", str(out)], cwd=ROOT,
                           capture_output=True, text=True, env=env)
        result = {"command": shown, "rc": p.returncode, "seconds": time.time() - started,
                  "message": p.stderr.strip().splitlines()[-1] if p.stderr.strip() else ""}
        if p.returncode == 0:
            import h5py
            with h5py.File(out, "r") as h5:
                result["positions"] = h5["garment/positions"][:]
                result["faces"] = h5["garment/faces"][:]
                result["penetration"] = h5["penetration"][:]
            out.unlink()
        elif p.returncode == 1 and "diverged at frame " in result["message"]:
            result["stopped_at"] = int(result["message"].split("diverged at frame ")[1].split(":")[0])
        else:
            raise RuntimeError(f"pb4u_sim failed ({p.returncode}): {result['message'] or p.stdout[-500:]}")
        return result


def rest_of(garment: Path) -> np.ndarray:
    import pb4u_cpp
    return np.ascontiguousarray(pb4u_cpp.load_mesh(str(garment)).vertices, np.float32)


def discrete_fall(frames: int) -> float:
    """How far an exact free fall drops in `frames` frames from rest under the simulator's
    integration (the per-frame velocity grows by g·dt² each frame): n(n+1)/2 · g·dt²."""
    return frames * (frames + 1) / 2 * G * DT * DT


class Measure:
    def __init__(self, weights: str, inputs: Inputs, sim: Sim, args):
        self.weights, self.inputs, self.sim, self.args = weights, inputs, sim, args
        self.commands: dict[str, list[str]] = {}
        self._runs: dict[str, dict] = {}

    # -- single frames at the training level
    def _gap(self, name: str, x_t: np.ndarray, x_prev: np.ndarray) -> dict:
        from pb4u.gap import Frame, single_frame_gap
        v, f, what = self.inputs.lv0()
        r = single_frame_gap(self.weights, v, f, Frame(x_t, x_prev), DT, refine=self.sim.refine)
        self.commands[name] = [f"pb4u.gap.single_frame_gap on {what}: pb4u_cpp.Simulator (guard off, refine "
                               f"{self.sim.refine}) against "
                               "pb4u_cpp.Newton (converged, at most 1,000 iterations), priced by pb4u_cpp.Energy "
                               f"(collision weight {defaults.text(defaults.SOLVER_COLLISION_WEIGHT)}, ε = 2 mm, friction {defaults.text(defaults.FRICTION)}, cotton, 30 fps)"]
        return r

    def free_fall_gap(self):
        v, _, _ = self.inputs.lv0()
        return self._gap("free_fall_gap", v, v)

    def falling_gap(self):
        v, _, _ = self.inputs.lv0()
        down = np.float32([0.0, -1.0, 0.0])
        x_t = v + down * np.float32(discrete_fall(FALLING_AFTER))
        x_prev = v + down * np.float32(discrete_fall(FALLING_AFTER - 1))
        return self._gap("falling_gap", x_t, x_prev)

    def stretch_gap(self):
        v, _, _ = self.inputs.lv0()
        centroid = v.astype(np.float64).mean(axis=0)
        x = (centroid + STRETCH_FACTOR * (v - centroid)).astype(np.float32)
        return self._gap("stretch_gap", x, x)

    # -- the sample shirt falling freely
    def _shirt_fall(self) -> dict:
        if "fall" not in self._runs:
            garment = ROOT / "assets" / "shirt.obj"
            run = self.sim.run("shirt_fall", garment, FALL_FRAMES, [], guard=False)
            self._runs["fall"] = run | {"rest": rest_of(garment)}
        return self._runs["fall"]

    def shirt_fall_distance(self):
        run = self._shirt_fall()
        y = run["positions"][:, :, 1].astype(np.float64)
        fallen, exact = float(y[0].mean() - y[-1].mean()), discrete_fall(FALL_FRAMES)
        self.commands["shirt_fall_distance"] = [run["command"]]
        return {"fallen_m": fallen, "exact_m": exact, "error": abs(fallen - exact) / exact}

    def shirt_fall_stretch(self):
        run = self._shirt_fall()
        stretch = edge_stretch(run["rest"], run["faces"])(run["positions"][1:])
        self.commands["shirt_fall_stretch"] = [run["command"]]
        p99 = np.percentile(stretch, 99, axis=1)
        return {"p99": float(p99.max()), "max": float(stretch.max()), "p99_last": float(p99[-1])}

    # -- the sample shirt on the still body
    def _drape(self) -> dict:
        if "drape" not in self._runs:
            garment = ROOT / "assets" / "shirt.obj"
            run = self.sim.run("drape", garment, DRAPE_FRAMES, ["--body", "assets/body.obj", "--body-motion", "static"],
                               guard=False)
            self._runs["drape"] = run | {"rest": rest_of(garment)}
        return self._runs["drape"]

    def drape_drop(self):
        run = self._drape()
        y = run["positions"][:, :, 1].astype(np.float64)
        self.commands["drape_drop"] = [run["command"]]
        drop = float(y[30].mean() - y[DRAPE_FRAMES].mean())
        return {"drop_m": drop, "moved_m": abs(drop)}   # a shirt flung upwards does not hold either

    def drape_shape(self):
        run = self._drape()
        stretch = edge_stretch(run["rest"], run["faces"])(run["positions"][DRAPE_FRAMES])
        self.commands["drape_shape"] = [run["command"]]
        return {"p99": float(np.percentile(stretch, 99)), "max": float(stretch.max()),
                "inside": float(run["penetration"][DRAPE_FRAMES - 1])}

    # -- the demo scene at every level, guard on
    def demo_levels(self):
        levels, commands = [], []
        for level in LEVELS:
            garment = self.inputs.level(level)
            run = self.sim.run(f"demo_lv{level}", garment, DEMO_FRAMES,
                               ["--body", "assets/body.glb", "--body-motion", "skeleton", "--loop-motion"], guard=True)
            commands.append(run["command"])
            row = {"level": level, "stopped_at": run.get("stopped_at"), "message": run["message"] if run["rc"] else "",
                   "p99": None, "max": None}
            if run["rc"] == 0:
                stretch = edge_stretch(rest_of(garment), run["faces"])(run["positions"][1:])
                row["p99"] = float(np.percentile(stretch, 99, axis=1).max())
                row["max"] = float(stretch.max())
            levels.append(row)
            print(f"   demo Lv{level}: " + (f"stopped at frame {row['stopped_at']}" if row["stopped_at"]
                                           else f"p99 {row['p99']:.3g}"), file=sys.stderr, flush=True)
        self.commands["demo_levels"] = commands
        done = [r["p99"] for r in levels if r["p99"] is not None]
        return {"stopped": sum(r["stopped_at"] is not None for r in levels), "p99": max(done) if done else None,
                "levels": levels}

    # -- the stability suite's GNN cases
    def stability(self):
        from pb4u import stability as suite
        work = self.inputs.work / "stability"
        cases = suite.build_cases(work, quick=False)
        if self.args.stability_json:
            return self.stability_read(Path(self.args.stability_json), [c.name for c in cases])
        rows = []
        started = time.time()
        for case in cases:
            row = suite.run_case(self.sim.binary, case, self.solver(), Path(self.weights), work, self.sim.threads, 1800.0)
            rows.append({k: row.get(k) for k in STABILITY_KEYS})
            print(f"   stability {case.name}: {row['status']}", file=sys.stderr, flush=True)
        self.commands["stability"] = [
            f"tools/stability.py's cases (build_cases, quick off) run by its run_case with the solver {self.solver()} only, "
            f"--weights {self.sim.shown_weights}, {self.sim.threads} thread(s): guard at its defaults"]
        return stability_counts(rows) | {"minutes": (time.time() - started) / 60}

    def stability_read(self, path: Path, names: list[str]):
        """The stability gate from tools/stability.py's rows (--stability-json): every case of the
        suite run with the measured method on these very weights (the rows' weights_sha256)."""
        data = json.loads(path.read_text())
        digest = sha256(Path(self.args.weights))
        solver = self.solver()
        mine = {r["case"]: r for r in data["rows"] if r["solver"] == solver and r.get("weights_sha256") == digest}
        missing = [n for n in names if n not in mine]
        if missing:
            return NOT_MEASURED, (f"{rel(path)} has no {solver} rows of these weights (sha256 {digest[:12]}...) "
                                  f"for {', '.join(missing)}")
        rows = [{k: mine[n].get(k) for k in STABILITY_KEYS} for n in names]
        self.commands["stability"] = [f"read from {rel(path)} (tools/stability.py, the solver {solver}, rows of these "
                                      f"weights by their SHA-256; its commands are in docs/STABILITY.md)"]
        return stability_counts(rows) | {"source": rel(path)}

    def solver(self) -> str:
        """The measured method as tools/stability.py names it: gnn, or gnn+vbd:N with refinement."""
        return f"gnn+vbd:{self.sim.refine}" if self.sim.refine > 0 else "gnn"

    # -- read from the study and the results
    def accuracy(self):
        path = Path(self.args.study_json)
        study = json.loads(path.read_text())
        out = {"source": rel(path), "study_weights": study.get("meta", {}).get("weights", "not named")}
        # the study's row of the measured method: the formula-K network, or the network + N sweeps
        refine = self.sim.refine if self.sim is not None else 0   # a read gate needs no simulator
        method = f"gnn+vbd {refine} sweeps" if refine > 0 else "gnn (formula"
        for set_name in ("project", "makehuman"):
            gaps = []
            for level in LEVELS:
                row = next((r for r in study["rows"] if r["set"] == set_name and r["level"] == level
                            and r["method"].startswith(method)), None)
                gaps.append(None if row is None else row["relative_gap"])
            if any(g is None for g in gaps):
                missing = ", ".join(f"Lv{lv}" for lv, g in zip(LEVELS, gaps) if g is None)
                note = " (a study built without ../shared/data/makehuman has none)" if set_name == "makehuman" else ""
                return NOT_MEASURED, f"{rel(path)} has no {set_name} rows of '{method}' at {missing}{note}"
            out[f"{set_name}_levels"] = gaps
            out[set_name] = max(as_number(g) for g in gaps)
        self.commands["accuracy"] = [f"read from {rel(path)} (tools/accuracy_vs_time.py; its weights: "
                                     f"{out['study_weights']})"]
        return out

    def ablations(self):
        path = Path(self.args.results_json)
        rows = json.loads(path.read_text())
        compared, lost, details = 0, 0, []
        for gset in sorted({r["garments"] for r in rows}):
            for level in (3, 4):
                full = next((r for r in rows if r["garments"] == gset and r["level"] == level
                             and r["variant"] == "full"), None)
                if full is None:
                    continue
                for other in ABLATIONS:
                    o = next((r for r in rows if r["garments"] == gset and r["level"] == level
                              and r["variant"] == other), None)
                    if o is None:
                        continue
                    won = bool(not full["nonfinite"] and full["total_loss"] < o["total_loss"])
                    compared += 1
                    lost += not won
                    details.append({"garments": gset, "level": level, "ablation": other, "won": won,
                                    "full": full["total_loss"], "ablation_loss": o["total_loss"]})
        self.commands["ablations"] = [f"read from {rel(path)} (python -m pb4u.evaluate; docs/RESULTS.md names the "
                                      "models it compared)"]
        return {"compared": compared, "lost": lost, "comparisons": details, "source": rel(path)}

    # -- the engine's speed
    def speed(self):
        from pb4u.bench import run_worker   # the engine benchmark's own worker (tools/bench_engine.py)
        import pb4u_cpp
        body = pb4u_cpp.load_mesh(str(ROOT / "assets" / "body.obj"))
        out = {}
        options = SimpleNamespace(threads=self.sim.threads, frames=SPEED_FRAMES, warmup=SPEED_WARMUP)
        for level in (1, 4):
            mesh = pb4u_cpp.load_mesh(str(self.inputs.level(level)))
            scene = self.sim.scratch / f"speed_lv{level}.npz"
            np.savez(scene, rest=mesh.vertices, faces=mesh.faces, body=body.vertices, body_faces=body.faces)
            r = run_worker("cpp", options, scene=scene, weights=self.weights, refine=self.sim.refine)
            out[f"lv{level}_ms"] = r["cpp_ms"]
            out[f"lv{level}_K"] = r["K"]
            if self.sim.refine > 0:   # the network alone on the same scene: what the refinement costs
                alone = run_worker("cpp", options, scene=scene, weights=self.weights, refine=0)
                out[f"lv{level}_network_ms"] = alone["cpp_ms"]
        self.commands["speed"] = [f"python -m pb4u.bench --worker cpp --threads {self.sim.threads} --frames "
                                  f"{SPEED_FRAMES} --warmup {SPEED_WARMUP} --scene SCENE.npz --weights "
                                  f"{self.sim.shown_weights} --refine {self.sim.refine}",
                                  "SCENE: the t-shirt at Lv1, then at Lv4, on the still assets/body.obj; the gate "
                                  "takes the median ms per frame"
                                  + ("; each scene also with --refine 0 (the network alone)" if self.sim.refine > 0 else "")]
        return out


