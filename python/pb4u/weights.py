"""The weight file (HDF5), written by `python -m pb4u.export` and read by the torch reference and
the C++ engine. docs/WEIGHTS.md describes it field by field.

    /                       attrs: format = "pb4u-weights", format_version, architecture,
                                   config (JSON of ModelConfig) and each of its fields,
                                   training (JSON: data, steps, level, seed, final losses)
    /normalizers/<name>/mean, /std   float32 (features,)   name: node, edge, world
    /tensors/<parameter name>        float32, the shape of the torch parameter

The first 512 bytes are an HDF5 user block holding a seal: a text line with the CRC-32 and the
length of the rest of the file. Both readers check it before HDF5 parses anything, so a damaged or
truncated file is refused with a sentence (libhdf5 itself can crash on damaged metadata), and both
refuse a file without a seal. `seal` (or `python -m pb4u.weights seal FILE`) seals a file that
was edited with h5py or written without one.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import zlib
from pathlib import Path

import h5py
import numpy as np
import torch

from pb4u.model import ARCHITECTURE, ModelConfig, Pb4uModel

FORMAT = "pb4u-weights"
FORMAT_VERSION = 2   # 2: parametrisation 2 (model.py); a parametrisation-1 model is written as version 1
NORMALIZERS = {"node": "node_normalizer", "edge": "edge_normalizer", "world": "world_normalizer"}


class WeightFileError(ValueError):
    """A weight file that pb4u cannot use; the message says why."""


SEAL_SIZE = 512
SEAL_MAGIC = b"pb4u-sealed-weights"


HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def seal(path: str | Path) -> None:
    """Seals a weight file: writes the CRC-32 and length of everything after the 512-byte user
    block into that block. A file without a user block gets one (HDF5 finds its superblock at
    offset 512 as well as at 0). The file is rewritten whole or not at all."""
    path = Path(path)
    data = path.read_bytes()
    if data[SEAL_SIZE:SEAL_SIZE + len(HDF5_SIGNATURE)] == HDF5_SIGNATURE:
        body = data[SEAL_SIZE:]
    elif data.startswith(HDF5_SIGNATURE):
        body = data
    else:
        raise WeightFileError(f"'{path}' is not an HDF5 file, so it cannot be sealed as a weight file.")
    line = SEAL_MAGIC + f" crc32 {zlib.crc32(body):08x} length {len(body)}\n".encode()
    tmp = path.with_name(path.name + ".sealing")
    tmp.write_bytes(line.ljust(SEAL_SIZE, b"\0") + body)
    os.replace(tmp, path)


def check_seal(path: Path) -> None:
    """Raises WeightFileError unless the file carries a seal that its bytes match."""
    with open(path, "rb") as f:
        head = f.read(SEAL_SIZE)
        if not head.startswith(SEAL_MAGIC):
            if not head.startswith(HDF5_SIGNATURE) and f.read(len(HDF5_SIGNATURE)) != HDF5_SIGNATURE:
                raise WeightFileError(f"'{path}' is not an HDF5 weight file.")
            raise WeightFileError(
                f"The weight file '{path}' has no pb4u seal, so pb4u does not let HDF5 read it (libhdf5 can crash "
                "on damaged files). Files written by `python -m pb4u.export` are sealed; seal an edited one with "
                "`python -m pb4u.weights seal FILE`.")
        words = head.split(b"\n", 1)[0].split()
        try:
            crc, length = int(words[2], 16), int(words[4])
        except (IndexError, ValueError):
            raise WeightFileError(f"The weight file '{path}' has a damaged seal.") from None
        body = f.read()
    if len(body) != length or zlib.crc32(body) != crc:
        raise WeightFileError(f"The weight file '{path}' is truncated or corrupt: its checksum does not match "
                              "its seal. Copy or export it again.")


#: ModelConfig fields that only the training runs (the C++ engine does not): what a model that uses
#: one does. save_weights refuses such a model, and no weight file carries these fields.
TRAINING_ONLY = {"spread_length": "spreads its output over the mesh",
                 "force_feature": "reads the garment's forces as a feature"}


def save_weights(model: Pb4uModel, path: str | Path, training: dict | None = None) -> None:
    """Writes the model's weights, normalisers and hyper-parameters, whole or not at all."""
    for key, what in TRAINING_ONLY.items():
        value = getattr(model.config, key)
        if value:   # 0 / False: not used
            raise WeightFileError(f"This model {what} ({key} {value}), which the C++ engine does not run; "
                                  "it cannot be exported as a weight file.")
    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    with h5py.File(tmp, "w", userblock_size=SEAL_SIZE) as h5:
        h5.attrs["format"] = FORMAT
        h5.attrs["format_version"] = model.config.parametrisation
        h5.attrs["architecture"] = ARCHITECTURE
        config = json.loads(model.config.to_json())
        for key in TRAINING_ONLY:
            config.pop(key)   # refused above: the engine's files never carry them
        h5.attrs["config"] = json.dumps(config, sort_keys=True)
        for key, value in config.items():   # flags as 0 / 1: HDF5 keeps a bool as an enum, not a number
            h5.attrs["config." + key] = int(value) if isinstance(value, bool) else value
        h5.attrs["training"] = json.dumps(training or {})
        for short, attr in NORMALIZERS.items():
            norm = getattr(model, attr)
            g = h5.create_group(f"normalizers/{short}")
            g.create_dataset("mean", data=norm.mean.numpy(), fletcher32=True)
            g.create_dataset("std", data=norm.std.numpy(), fletcher32=True)
            g.attrs["count"] = float(norm.count)
        tensors = h5.create_group("tensors")
        for name, p in model.named_parameters():
            # a Fletcher-32 checksum per tensor: readers refuse a file whose bytes were damaged
            tensors.create_dataset(name, data=p.detach().float().numpy(), fletcher32=True)
    seal(tmp)
    os.replace(tmp, target)


def _read(h5: h5py.File, key: str, path: Path) -> np.ndarray:
    """A dataset's values; a damaged one (checksum, truncation) is a WeightFileError."""
    try:
        return np.asarray(h5[key][()])
    except (OSError, KeyError, ValueError) as error:
        raise WeightFileError(f"Cannot read '{key}' in '{path}': the file may be truncated or corrupt ({error}).") from None


def load_weights(path: str | Path) -> tuple[Pb4uModel, dict]:
    """Reads a weight file into a torch model. Raises WeightFileError with a sentence for a file
    of another format, a newer version, another architecture, a missing tensor or a wrong shape."""
    path = Path(path)
    if not path.exists():
        raise WeightFileError(f"The weight file '{path}' does not exist.")
    check_seal(path)
    try:
        h5 = h5py.File(path, "r")
    except OSError as error:
        raise WeightFileError(f"'{path}' is not a readable HDF5 weight file ({error}).") from None
    try:
        return _load_open(h5, path)
    except (OSError, KeyError) as error:   # damaged metadata
        raise WeightFileError(f"Cannot read the weight file '{path}': it may be truncated or corrupt ({error}).") from None


def _load_open(h5: h5py.File, path: Path) -> tuple[Pb4uModel, dict]:
    with h5:
        if h5.attrs.get("format") != FORMAT:
            raise WeightFileError(f"'{path}' is not a pb4u weight file (its format is {h5.attrs.get('format')!r}).")
        version = int(h5.attrs["format_version"])
        if version > FORMAT_VERSION:
            raise WeightFileError(f"'{path}' has weight format version {version}; this pb4u reads versions up to "
                                  f"{FORMAT_VERSION}. Update pb4u.")
        if h5.attrs.get("architecture") != ARCHITECTURE:
            raise WeightFileError(f"'{path}' holds a '{h5.attrs.get('architecture')}' model, not {ARCHITECTURE}.")
        model = Pb4uModel(ModelConfig.from_json(h5.attrs["config"]))
        if model.config.parametrisation != version:
            raise WeightFileError(f"'{path}' is inconsistent: weight format version {version} holds a model of "
                                  f"parametrisation {model.config.parametrisation}.")
        state = model.state_dict()
        for name, p in model.named_parameters():
            key = f"tensors/{name}"
            if key not in h5:
                raise WeightFileError(f"'{path}' lacks the tensor '{name}' of shape {tuple(p.shape)}.")
            value = _read(h5, key, path)
            if not np.isfinite(value).all():
                raise WeightFileError(f"'{key}' in '{path}' holds a non-finite value.")
            if value.shape != tuple(p.shape):
                raise WeightFileError(f"The tensor '{name}' in '{path}' has shape {value.shape}; the model needs "
                                      f"{tuple(p.shape)}.")
            state[name] = torch.as_tensor(np.array(value, np.float32))
        model.load_state_dict(state)
        for short, attr in NORMALIZERS.items():
            norm = getattr(model, attr)
            for key in ("mean", "std"):
                if f"normalizers/{short}/{key}" not in h5:
                    raise WeightFileError(f"'{path}' lacks the {short} normaliser's {key}.")
            mean = np.array(_read(h5, f"normalizers/{short}/mean", path), np.float32)
            std = np.array(_read(h5, f"normalizers/{short}/std", path), np.float32)
            if mean.shape != tuple(norm.mask.shape) or std.shape != mean.shape:
                raise WeightFileError(f"The {short} normaliser in '{path}' has {mean.shape[0]} features; the model "
                                      f"has {norm.mask.shape[0]}.")
            if not (np.isfinite(mean).all() and np.isfinite(std).all() and (std > 0).all()):
                raise WeightFileError(f"The {short} normaliser in '{path}' holds non-finite or non-positive values.")
            norm.set_statistics(torch.as_tensor(mean), torch.as_tensor(std))
        training = json.loads(h5.attrs.get("training", "{}"))
    model.eval()
    return model, training


def model_from_checkpoint(path: str | Path) -> tuple[Pb4uModel, dict]:
    state = torch.load(path, weights_only=False)
    model = Pb4uModel(ModelConfig.from_json(state["model_config"]))
    model.load_state_dict(state["model"])
    model.eval()
    return model, state


def _as_dict(value) -> dict:
    return json.loads(value) if isinstance(value, str) else dict(value or {})


def same_recipe_checkpoints(weights: str | Path, variants, runs: str | Path) -> dict[str, Path]:
    """The ablations of a weight file: for each variant, the checkpoint under `runs` (one folder per
    run, `step_N.pt` inside) whose model is that variant of the file's model and that was trained
    with the same recipe (every training setting but the number of steps equal) to the same
    iteration. Variants with no such checkpoint are left out; where several runs qualify, the
    first folder by name is taken."""
    from pb4u.model import variant_config
    model, training = load_weights(weights)
    recipe = _as_dict(training.get("train_config"))
    recipe.pop("steps", None)
    step = training.get("steps")
    found: dict[str, Path] = {}
    if not recipe or step is None:
        return found
    candidates = sorted(Path(runs).glob(f"*/step_{step}.pt"))
    states = {}
    for variant in variants:
        wanted = variant_config(model.config, variant)
        for path in candidates:
            if path not in states:
                states[path] = torch.load(path, map_location="cpu", weights_only=False)
            state = states[path]
            config = _as_dict(state.get("train_config"))
            config.pop("steps", None)
            # refine is how many sweeps follow the network, an export setting, not the model
            trained = dataclasses.replace(ModelConfig.from_json(state["model_config"]), refine=wanted.refine)
            if config == recipe and trained == wanted:
                found[variant] = path
                break
    return found


def main(argv: list[str] | None = None) -> int:
    import argparse
    parser = argparse.ArgumentParser(prog="python -m pb4u.weights", description="Weight-file utilities.")
    commands = parser.add_subparsers(dest="command", required=True)
    sealing = commands.add_parser("seal", help="seal weight files after editing them with h5py")
    sealing.add_argument("files", nargs="+", type=Path)
    args = parser.parse_args(argv)
    for path in args.files:
        try:
            seal(path)
        except (OSError, WeightFileError) as error:
            print(f"pb4u.weights: {error}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
