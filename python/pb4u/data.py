"""Training and evaluation data sets, deterministic from a seed, stored as HDF5.

    python -m pb4u.data build --kind train --out data/train.h5 [--triangles 4000] [--motions-per-kind 4]
    python -m pb4u.data build --kind eval --out data/eval.h5 [--makehuman ../shared/data/makehuman]
    python -m pb4u.data build ... --workers 8 | --address auto    (on Ray, as pb4u.batch runs)
    python -m pb4u.data info data/train.h5

The layout is documented in docs/DATASETS.md. Bodies are stored once with their skin; each motion
is stored as per-frame skinning matrices, so a body frame is rebuilt exactly by `body_frames`.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

import pb4u_cpp
from pb4u import asset_path

FORMAT_VERSION = 1
MOTION_KINDS = ("walk", "arm_raise", "torso_twist", "squat", "jump", "spin")
EVAL_MAKEHUMAN_MOTIONS = ("walk", "arm_raise", "torso_twist")
MAKEHUMAN_GARMENTS = {
    "female": ("female_tshirt", "female_leggings", "female_shorts", "female_skirt", "female_croptop",
               "female_jacket_longsleeve"),
    "male": ("male_tshirt", "male_longsleeve_shirt", "male_jacket_open_front", "male_pants"),
}


@dataclass
class BuildConfig:
    kind: str                                  # "train" or "eval"
    seed: int = 0
    fps: float = 30.0
    train_triangles: int = 4000                # the one coarse training level ("Lv0")
    motions_per_kind: int = 4                  # training motions per motion kind
    garment_types: tuple[str, ...] = ()        # default: training types (train), all types (eval)
    levels: dict[int, int] = field(default_factory=dict)  # eval levels, default pb4u's Lv1–Lv4
    makehuman: Path | None = None              # folder of the MakeHuman meshes (eval only)
    max_frames: int | None = None              # cut motions short (tests)
    workers: int = 1                           # > 1: computed on a local Ray with this many CPUs
    address: str | None = None                 # a Ray cluster to compute on (auto or HOST:PORT)
    quiet: bool = True                         # no progress bar


def _write_body(group: h5py.Group, body) -> None:
    group["rest_vertices"] = np.asarray(body.mesh.vertices, np.float32)
    group["faces"] = np.asarray(body.mesh.faces, np.int32)
    group["bind_vertices"] = np.asarray(body.bind_vertices, np.float32)
    group["weight_joints"] = np.asarray(body.weight_joints, np.int32)
    group["weights"] = np.asarray(body.weights, np.float32)
    group.attrs["joint_names"] = json.dumps(list(body.joint_names))
    group.attrs["joint_parents"] = json.dumps(list(body.joint_parents))


def _motion(body, kind: str, seed: int, fps: float, max_frames: int | None):
    """(skinning matrices per frame, the motion's parameters, frames) of one procedural motion."""
    params = pb4u_cpp.random_motion_params(kind, seed)
    animation = pb4u_cpp.procedural_motion(body, params)
    frames = int(np.floor(animation.duration * fps)) + 1
    if max_frames is not None:
        frames = min(frames, max_frames)
    times = np.arange(frames) / fps
    return np.asarray(pb4u_cpp.skinning_matrices(body, animation, times.tolist())), params, frames


def _store_motion(group: h5py.Group, body_name: str, kind: str, seed: int, fps: float, skinning, params: dict,
                  frames: int) -> None:
    group["skinning"] = skinning
    group.attrs.update({"body": body_name, "kind": kind, "seed": seed, "fps": fps, "frames": frames,
                        "params": json.dumps(params)})


def _job(job: tuple):
    """One piece of a data set, computed alone (in this process or a Ray worker): a motion of a
    rigged body file ("glb", path, kind, seed, fps, max_frames), a generated garment ("make", type,
    triangles) or a resampled garment file ("resample", path, triangles)."""
    pb4u_cpp.set_num_threads(1)
    if job[0] == "glb":
        _, path, kind, seed, fps, max_frames = job
        return _motion(pb4u_cpp.load_skinned_body(path), kind, seed, fps, max_frames)
    if job[0] == "make":
        from pb4u.assets.garments import make_garment
        return make_garment(job[1], job[2])
    from pb4u.assets.resample import resample
    source = pb4u_cpp.load_mesh(job[1])
    return resample(source.vertices, source.faces, job[2])


def _compute(jobs: list, config: "BuildConfig") -> list:
    """The jobs' results in order: in this process, or as Ray tasks with config.workers > 1 or a
    cluster address (pb4u.batch.map_tasks, the batch runner's own)."""
    if config.workers <= 1 and not config.address:
        return [_job(j) for j in jobs]
    from pb4u.batch import map_tasks
    return map_tasks(_job, jobs, address=config.address, workers=config.workers, label="data", quiet=config.quiet)


def _write_garment(group: h5py.Group, vertices, faces, stats: dict, **attrs) -> None:
    group["vertices"] = np.asarray(vertices, np.float32)
    group["faces"] = np.asarray(faces, np.int32)
    group.attrs.update({k: v for k, v in stats.items()})
    group.attrs.update(attrs)


def _mannequin():
    return pb4u_cpp.load_skinned_body(asset_path("body.glb"))


def build(config: BuildConfig, out: str | Path) -> dict:
    """Builds a data set into `out` (written whole or not at all) and returns a summary."""
    from pb4u.assets.garments import HELD_OUT_TYPES, LEVELS, TRAINING_TYPES
    from pb4u.assets.rig import fit_skeleton, nearest_bone_weights, write_rigged_glb

    if config.kind not in ("train", "eval"):
        raise ValueError(f"the data set kind must be 'train' or 'eval', not '{config.kind}'")
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    rng_base = 1000 * config.seed + (0 if config.kind == "train" else 500)  # eval motions are unseen
    samples: list[tuple[str, str]] = []
    with h5py.File(tmp, "w") as h5:
        h5.attrs.update({"format_version": FORMAT_VERSION, "kind": config.kind, "seed": config.seed,
                         "fps": config.fps, "generator": "pb4u.data"})
        bodies, motions, garments = h5.create_group("bodies"), h5.create_group("motions"), h5.create_group("garments")
        mannequin = _mannequin()
        _write_body(bodies.create_group("mannequin"), mannequin)
        kinds_motions, motion_jobs = [], []
        per_kind = config.motions_per_kind if config.kind == "train" else 1
        for k, kind in enumerate(MOTION_KINDS):
            for i in range(per_kind):
                kinds_motions.append(f"mannequin_{kind}_{i}")
                motion_jobs.append(("glb", str(asset_path("body.glb")), kind, rng_base + 10 * k + i, config.fps,
                                    config.max_frames))
        types = config.garment_types or (TRAINING_TYPES if config.kind == "train" else TRAINING_TYPES + HELD_OUT_TYPES)
        levels = {0: config.train_triangles} if config.kind == "train" else (config.levels or LEVELS)
        garment_jobs = [("make", garment_type, triangles) for garment_type in types
                        for triangles in levels.values()]
        # the garments and motions are computed as tasks (pb4u.batch.map_tasks: here, or on Ray)
        results = _compute(motion_jobs + garment_jobs, config)
        motion_results, garment_results = results[:len(motion_jobs)], results[len(motion_jobs):]
        for name, job, (skinning, params, frames) in zip(kinds_motions, motion_jobs, motion_results):
            _store_motion(motions.create_group(name), "mannequin", job[2], job[3], config.fps, skinning, params, frames)
        g = iter(garment_results)
        for garment_type in types:
            for level, triangles in levels.items():
                v, f, stats = next(g)
                name = f"{garment_type}/lv{level}"
                _write_garment(garments.create_group(name), v, f, stats, type=garment_type, level=level,
                               requested_triangles=triangles, body="mannequin",
                               held_out=garment_type in HELD_OUT_TYPES)
                samples += [(name, m) for m in kinds_motions]
        if config.kind == "eval" and config.makehuman is not None:
            for sex, names in MAKEHUMAN_GARMENTS.items():
                body_mesh = pb4u_cpp.load_mesh(Path(config.makehuman) / f"{sex}_body_generic.obj")
                joints = fit_skeleton(body_mesh.vertices)
                glb = tmp.with_name(f"{tmp.stem}_{sex}.glb")
                write_rigged_glb(glb, body_mesh.vertices, body_mesh.faces, joints,
                                 nearest_bone_weights(body_mesh.vertices, joints))
                body = pb4u_cpp.load_skinned_body(glb)
                body_name = f"makehuman_{sex}"
                _write_body(bodies.create_group(body_name), body)
                jobs = [("glb", str(glb), kind, rng_base + 100 + k, config.fps, config.max_frames)
                        for k, kind in enumerate(EVAL_MAKEHUMAN_MOTIONS)]
                eval_levels = config.levels or LEVELS
                jobs += [("resample", str(Path(config.makehuman) / f"{garment_name}.obj"), triangles)
                         for garment_name in names for triangles in eval_levels.values()]
                results = _compute(jobs, config)
                glb.unlink()
                body_motions = []
                for k, kind in enumerate(EVAL_MAKEHUMAN_MOTIONS):
                    name = f"{body_name}_{kind}"
                    skinning, params, frames = results[k]
                    _store_motion(motions.create_group(name), body_name, kind, rng_base + 100 + k, config.fps,
                                  skinning, params, frames)
                    body_motions.append(name)
                g = iter(results[len(EVAL_MAKEHUMAN_MOTIONS):])
                for garment_name in names:
                    for level, triangles in eval_levels.items():
                        v, f, stats = next(g)
                        name = f"makehuman/{garment_name}/lv{level}"
                        _write_garment(garments.create_group(name), v, f, stats, type=garment_name, level=level,
                                       requested_triangles=triangles, body=body_name, held_out=True)
                        samples += [(name, m) for m in body_motions]
        h5["samples/garment"] = np.array([s[0] for s in samples], dtype=h5py.string_dtype())
        h5["samples/motion"] = np.array([s[1] for s in samples], dtype=h5py.string_dtype())
    tmp.replace(target)
    return summary(target)


def summary(path: str | Path) -> dict:
    """Counts of a data set: bodies, motions, garments, samples, and its attributes."""
    with h5py.File(path, "r") as h5:
        garments = []
        h5["garments"].visititems(lambda n, o: garments.append(n) if isinstance(o, h5py.Group) and "faces" in o else None)
        return {"kind": h5.attrs["kind"], "seed": int(h5.attrs["seed"]), "bodies": sorted(h5["bodies"]),
                "motions": len(h5["motions"]), "garments": len(garments), "samples": len(h5["samples/garment"])}


def skin(bind_vertices: np.ndarray, weight_joints: np.ndarray, weights: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """Linear-blend skinning of (V×3) bind vertices with (J×3×4) matrices: returns (V×3)."""
    homogeneous = np.concatenate([bind_vertices, np.ones((len(bind_vertices), 1), bind_vertices.dtype)], 1)
    out = np.zeros_like(bind_vertices)
    for k in range(weight_joints.shape[1]):
        m = matrices[weight_joints[:, k]]                      # (V×3×4)
        out += weights[:, k:k + 1] * np.einsum("vij,vj->vi", m, homogeneous)
    return out


class Dataset:
    """Read access to a data set built by `build`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._h5 = h5py.File(self.path, "r")
        version = int(self._h5.attrs.get("format_version", -1))
        if version > FORMAT_VERSION:
            raise ValueError(f"{self.path} has data set format {version}; this pb4u reads up to {FORMAT_VERSION}")
        self.samples = list(zip(self._h5["samples/garment"].asstr()[:], self._h5["samples/motion"].asstr()[:]))
        self.fps = float(self._h5.attrs["fps"])

    def garment(self, name: str) -> tuple[np.ndarray, np.ndarray, dict]:
        g = self._h5["garments"][name]
        return g["vertices"][:], g["faces"][:], dict(g.attrs)

    def body(self, name: str) -> dict:
        b = self._h5["bodies"][name]
        return {k: b[k][:] for k in b} | {"joint_names": json.loads(b.attrs["joint_names"])}

    def motion(self, name: str) -> dict:
        m = self._h5["motions"][name]
        return {"skinning": m["skinning"][:], **dict(m.attrs)}

    def body_frames(self, motion_name: str) -> np.ndarray:
        """(T×V×3) body positions of a motion."""
        m = self.motion(motion_name)
        b = self.body(m["body"])
        return np.stack([skin(b["bind_vertices"], b["weight_joints"], b["weights"], s) for s in m["skinning"]])

    def close(self) -> None:
        self._h5.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pb4u.data", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build a data set")
    b.add_argument("--kind", choices=["train", "eval"], required=True)
    b.add_argument("--out", required=True)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--fps", type=float, default=30.0)
    b.add_argument("--triangles", type=int, default=4000, help="training level, triangles per garment")
    b.add_argument("--motions-per-kind", type=int, default=4)
    b.add_argument("--garments", default="", help="comma-separated garment types (default: all for the kind)")
    b.add_argument("--levels", default="", help="eval levels as LEVEL=TRIANGLES,... (default 1=11000,...,4=38000)")
    b.add_argument("--makehuman", default="", help="folder of the MakeHuman meshes (eval); empty: none")
    b.add_argument("--max-frames", type=int, default=None)
    b.add_argument("--workers", type=int, default=1, help="> 1: compute on a local Ray with this many CPUs")
    b.add_argument("--address", default=None, help="compute on the Ray cluster at auto or HOST:PORT")
    i = sub.add_parser("info", help="print a data set's counts")
    i.add_argument("path")
    args = parser.parse_args(argv)
    try:
        if args.command == "info":
            print(json.dumps(summary(args.path)))
            return 0
        levels = {int(k): int(v) for k, v in (p.split("=") for p in args.levels.split(","))} if args.levels else {}
        config = BuildConfig(kind=args.kind, seed=args.seed, fps=args.fps, train_triangles=args.triangles,
                             motions_per_kind=args.motions_per_kind,
                             garment_types=tuple(g for g in args.garments.split(",") if g), levels=levels,
                             makehuman=Path(args.makehuman) if args.makehuman else None, max_frames=args.max_frames,
                             workers=args.workers, address=args.address, quiet=not sys.stderr.isatty())
        print(json.dumps(build(config, args.out)))
    except (ValueError, OSError, pb4u_cpp.Error) as error:
        print(f"pb4u.data: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
