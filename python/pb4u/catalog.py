"""Catalogues: many runs described in one TOML file, in the scene file's terms.

    base = "scene.toml"                   # optional: the scene every run starts from
    [grid]                                # the runs are the product of these lists
    "garment.mesh" = ["garments/*.obj"]   # a glob expands to the files it matches, sorted
    "body.motion" = ["walk", "squat"]
    "simulation.frames" = [120]
    [[run]]                               # single runs, added to the grid's
    name = "denim_jump"                   # optional
    "garment.mesh" = "garments/jeans.obj"
    "garment.material" = "denim"

Keys are the scene file's, dotted (`section.key`); relative paths are relative to the catalogue
file (the base scene's own paths to the base scene). Every run becomes one scene text, checked by
libpb4u's own scene reader before anything runs; an error names the key, the file and the line.
"""
from __future__ import annotations

import copy
import glob
import hashlib
import itertools
import json
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

#: Scene keys that name files: relative values are resolved against the catalogue's folder (or the
#: base scene's), and a glob expands to the files it matches.
PATH_KEYS = ("garment.mesh", "body.mesh", "body.motion_file", "simulation.weights")
#: Sections a catalogue may set; [output] is the batch's own (one .h5 per run in the output folder).
SECTIONS = ("garment", "body", "simulation", "environment")
_GLOB = re.compile(r"[*?\[]")
_CPP_KEY_ERROR = re.compile(r"^'(?P<key>[^']+)' (?:in (?P<file>.+?) \(line \d+\) |is missing in .+?: )(?P<rest>.*)$",
                            re.S)
_CPP_UNKNOWN = re.compile(r"^Unknown key '(?P<key>[^']+)' in (?P<file>.+?) \(line \d+\)(?P<rest>.*)$", re.S)


class CatalogError(ValueError):
    """A catalogue that cannot be run, with the key, the file and the line where that is known."""


@dataclass
class Run:
    """One run of a catalogue: its name, the scene keys it sets and where each was set."""
    name: str
    values: dict                      # dotted scene key -> value (paths absolute)
    origin: dict                      # dotted scene key -> (file, line, table)
    scene: dict = field(default_factory=dict)   # the whole scene (base and values), paths absolute

    def scene_text(self) -> str:
        text = tomli_w.dumps(self.scene)
        return text if text.endswith("\n") else text + "\n"

    def settings_hash(self, default_weights: Path | None, version: str) -> str:
        """What decides the run's result: its scene, the files it reads (by size and time of change),
        the weights and the engine's version."""
        files = {}
        for key in PATH_KEYS:
            path = _get(self.scene, key)
            if path is not None:
                files[key] = _file_stamp(Path(path))
        if _get(self.scene, "simulation.weights") is None and default_weights is not None:
            files["default_weights"] = _file_stamp(default_weights)
        text = json.dumps({"scene": self.scene, "files": files, "version": version}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def _file_stamp(path: Path) -> list:
    try:
        st = path.stat()
        return [str(path), st.st_size, st.st_mtime_ns]
    except OSError:
        return [str(path), None, None]


def _get(scene: dict, dotted: str):
    node = scene
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _set(scene: dict, dotted: str, value) -> None:
    parts = dotted.split(".")
    node = scene
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise KeyError(dotted)
        node = child
    node[parts[-1]] = value


def _flatten(table: dict) -> dict:
    """Scene keys of a [grid] or [[run]] table, dotted: a quoted "garment.mesh" and a bare
    garment.mesh (which TOML reads as a table) alike; values stay whole (inline tables too)."""
    out = {}
    for key, value in table.items():
        if "." not in key and key in SECTIONS and isinstance(value, dict):
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def _key_lines(text: str) -> dict:
    """(table, index, key) -> line of each `key = value` line of the catalogue; table is "" (the
    top), "grid" or "run" (index: which [[run]])."""
    lines = {}
    table, index = "", -1
    header = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\"' -]+?)\s*\]\]?\s*(#.*)?$")
    assign = re.compile(r"""^\s*("(?P<dq>[^"]+)"|'(?P<sq>[^']+)'|(?P<bare>[A-Za-z0-9_.-]+))\s*=""")
    for number, line in enumerate(text.splitlines(), start=1):
        m = header.match(line)
        if m:
            table = m.group(2).strip().strip("\"'")
            if m.group(1) == "[[":
                index = index + 1 if table == "run" else index
            continue
        m = assign.match(line)
        if m:
            key = m.group("dq") or m.group("sq") or m.group("bare")
            lines.setdefault((table, index if table == "run" else -1, key), number)
    return lines


def _absolute_paths(scene: dict, folder: Path) -> None:
    for key in PATH_KEYS:
        value = _get(scene, key)
        if isinstance(value, str) and not Path(value).is_absolute():
            _set(scene, key, str((folder / value).resolve()))


def _slug(value) -> str:
    if isinstance(value, str) and ("/" in value or "." in value):
        value = Path(value).stem
    text = re.sub(r"[^A-Za-z0-9]+", "-", str(value)).strip("-")
    return text[:40] or "x"


class Catalog:
    """A parsed catalogue: its file, the base scene and the runs."""

    def __init__(self, path: str | Path):
        self.path = Path(path).resolve()
        if not self.path.is_file():
            raise CatalogError(f"The catalogue '{path}' does not exist.")
        self.folder = self.path.parent
        text = self.path.read_text()
        try:
            root = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise CatalogError(f"The catalogue '{self.path}' is not valid TOML: {e}.") from None
        self._lines = _key_lines(text)
        unknown = sorted(set(root) - {"base", "grid", "run"})
        if unknown:
            raise self.error("", -1, unknown[0], "is not a catalogue key; the keys are base, [grid] and [[run]].")
        self.base_path: Path | None = None
        self.base: dict = {}
        if "base" in root:
            if not isinstance(root["base"], str):
                raise self.error("", -1, "base", "must name a scene file (a string).")
            self.base_path = (self.folder / root["base"]).resolve()
            if not self.base_path.is_file():
                raise self.error("", -1, "base", f"names '{self.base_path}', which does not exist.")
            try:
                self.base = tomllib.loads(self.base_path.read_text())
            except tomllib.TOMLDecodeError as e:
                raise CatalogError(f"The base scene '{self.base_path}' is not valid TOML: {e}.") from None
            self.base.pop("output", None)   # the batch writes its own outputs
            _absolute_paths(self.base, self.base_path.parent)
        grid = root.get("grid", {})
        runs = root.get("run", [])
        if not isinstance(grid, dict):
            raise self.error("", -1, "grid", "must be a table ([grid]).")
        if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
            raise self.error("", -1, "run", "must be tables ([[run]]).")
        self.runs = self._expand(grid, runs)
        if not self.runs:
            raise CatalogError(f"The catalogue '{self.path}' describes no run: add a [grid] or [[run]] tables.")

    def error(self, table: str, index: int, key: str, sentence: str) -> CatalogError:
        line = self._lines.get((table, index, key))
        where = f" (line {line})" if line else ""
        shown = f"{table}.{key}" if table == "grid" else (f"run[{index}].{key}" if table == "run" else key)
        return CatalogError(f"'{shown}' in {self.path}{where} {sentence}")

    def _values(self, table: str, index: int, key: str, value, listed: bool) -> list:
        """The values a key takes: a list's items (grid) or the value (run), globs expanded."""
        section = key.split(".")[0]
        if "." not in key or section not in SECTIONS:
            raise self.error(table, index, key, f"is not a scene key: use section.key with a section of "
                             f"{', '.join(SECTIONS)} (the batch writes the outputs).")
        items = value if listed else [value]
        if listed and (not isinstance(value, list) or not value):
            raise self.error(table, index, key, "must be a non-empty list of values in [grid].")
        out = []
        for item in items:
            if key in PATH_KEYS and isinstance(item, str):
                path = item if Path(item).is_absolute() else str(self.folder / item)
                if _GLOB.search(item):
                    matches = sorted(glob.glob(path, recursive=True))
                    if not matches:
                        raise self.error(table, index, key, f"'{item}' matches no file.")
                    out.extend(str(Path(m).resolve()) for m in matches)
                else:
                    out.append(str(Path(path).resolve()))
            else:
                out.append(item)
        return out

    def _expand(self, grid: dict, runs: list) -> list[Run]:
        described = []   # (given name, {key: value}, {key: origin})
        flat = _flatten(grid)
        if flat:
            keys = list(flat)
            choices = [self._values("grid", -1, k, flat[k], True) for k in keys]
            origin = {k: (self.path, self._lines.get(("grid", -1, k)), "grid") for k in keys}
            for combo in itertools.product(*choices):
                described.append((None, dict(zip(keys, combo)), origin))
        for i, table in enumerate(runs):
            table = dict(table)
            name = table.pop("name", None)
            if name is not None and (not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name)):
                raise self.error("run", i, "name", "must be letters, digits, '_', '-' or '.'.")
            flat = _flatten(table)
            keys = list(flat)
            choices = [self._values("run", i, k, flat[k], False) for k in keys]
            origin = {k: (self.path, self._lines.get(("run", i, k)), f"run[{i}]") for k in keys}
            combos = list(itertools.product(*choices))
            for j, combo in enumerate(combos):
                given = name if name is None or len(combos) == 1 else f"{name}-{j}"
                described.append((given, dict(zip(keys, combo)), origin))
        # names: the given ones, else the values that vary from run to run
        varying = [k for k in dict.fromkeys(k for _, v, _ in described for k in v)
                   if len({json.dumps(v[k], sort_keys=True) for _, v, _ in described if k in v}) > 1]
        runs_out, seen = [], {}
        for given, values, origin in described:
            name = given or "_".join(_slug(values[k]) for k in varying if k in values) or "run"
            if given and given in seen:
                raise CatalogError(f"Two runs of {self.path} are named '{given}'.")
            if name in seen:
                seen[name] += 1
                name = f"{name}-{seen[name]}"
            else:
                seen[name] = 1
            scene = copy.deepcopy(self.base)
            for key, value in values.items():
                try:
                    _set(scene, key, value)
                except KeyError:
                    raise CatalogError(f"'{key}' in {self.path} (line {origin[key][1]}) sets a key inside a "
                                       "value that is not a table.") from None
            runs_out.append(Run(name=name, values=values, origin=origin, scene=scene))
        return runs_out

    def check(self, run: Run, scene_path: Path):
        """The run's settings by libpb4u's scene reader (pb4u_cpp.RunSettings); an error in a key the
        catalogue set names the catalogue's file and line."""
        import pb4u_cpp
        try:
            return pb4u_cpp.load_scene_text(run.scene_text(), scene_path)
        except pb4u_cpp.Error as e:
            raise self._translate(run, str(e)) from None

    def _translate(self, run: Run, message: str) -> CatalogError:
        for pattern in (_CPP_KEY_ERROR, _CPP_UNKNOWN):
            m = pattern.match(message)
            if not m:
                continue
            key = m.group("key")
            parts = re.sub(r"\[\d+\]", "", key).split(".")
            candidates = [".".join(parts[:n]) for n in range(len(parts), 1, -1)]
            for candidate in candidates:
                if candidate in run.origin:
                    file, line, table = run.origin[candidate]
                    where = f" (line {line})" if line else ""
                    if pattern is _CPP_UNKNOWN:
                        return CatalogError(f"Unknown scene key '{key}' in {file}{where}, [{table}]{m.group('rest')}")
                    return CatalogError(f"'{candidate}' in {file}{where}, [{table}] of run '{run.name}': "
                                        f"{m.group('rest')}")
            if self.base_path is not None:
                return CatalogError(f"In the base scene {self.base_path}, run '{run.name}': {message}")
        return CatalogError(f"Run '{run.name}' of {self.path}: {message}")


def remove_partial(folder: Path) -> list[Path]:
    """Removes what interrupted runs left in `folder`: the temporary files of outputs written
    whole or not at all (name.tmp-PID-N, name.partial-PID.ext)."""
    removed = []
    for path in folder.iterdir():
        if ".tmp-" in path.name or ".partial-" in path.name:
            try:
                if path.is_dir():
                    continue
                path.unlink()
                removed.append(path)
            except OSError:
                pass
    return removed


def write_atomic(path: Path, text: str) -> None:
    """Writes text to path whole or not at all: under a temporary name beside it, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.partial-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
