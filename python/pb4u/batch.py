"""Batch simulation of a catalogue on Ray: on this machine by default, on a cluster when given.

    python -m pb4u.batch --catalog catalog.toml --out DIR [--address auto|HOST:PORT] [--workers N]
                         [--format h5|usd] [--weights W.h5] [--retry-failed]

Each run of the catalogue (pb4u.catalog) is one Ray task with one thread that runs exactly what
pb4u_sim runs (pb4u_cpp.run_simulation over the run's pb4u_cpp.RunSettings) and writes
DIR/<run>.h5 whole or not at all, with DIR/<run>.toml (the scene it ran: `pb4u_sim --scene` reruns
it) and DIR/<run>.json (its settings hash, status and summary). DIR/summary.csv has a row per run:
its parameters, status, ms/frame, energy, stretch and penetration, or the error sentence of a
failed run; one bad run never stops the others.

A rerun skips every run whose record holds the same settings hash (the scene, the files it reads,
the weights, the engine's version), failed ones included unless --retry-failed, and redoes a run
whose output is missing or was left partial. Ctrl-C cancels the runs in flight and keeps what is
done. A task lost with its worker is retried (Ray's max_retries).

Without --address, Ray starts on this machine with --workers CPUs (default: all of them); with one,
it joins that cluster, whose nodes must read the catalogue's paths at the same places (a shared
file system, README "Catalogues").
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from pathlib import Path
from typing import Callable, Iterable

from pb4u.catalog import Catalog, CatalogError, Run, remove_partial, write_atomic

#: Retries of a task whose worker died (a crash or a lost node), not of a run that failed.
MAX_RETRIES = 3


def _default_weights() -> Path:
    import pb4u
    return pb4u.asset_path("pb4u_default.h5")


def start_ray(address: str | None = None, workers: int | None = None):
    """Ray, started here with `workers` CPUs or joined to the cluster at `address`; an already
    running session in this process is used as it is."""
    import ray
    if ray.is_initialized():
        return ray
    # the workers import pb4u and pb4u_cpp from where this process does
    import pb4u
    import pb4u_cpp
    here = [str(Path(pb4u.__file__).resolve().parents[1]), str(Path(pb4u_cpp.__file__).resolve().parent)]
    pythonpath = os.pathsep.join(dict.fromkeys(here + os.environ.get("PYTHONPATH", "").split(os.pathsep)))
    env = {"PYTHONPATH": pythonpath.strip(os.pathsep), "OMP_NUM_THREADS": "1", "PB4U_NUM_THREADS": "1"}
    kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR",
                  runtime_env={"env_vars": env})
    if address:
        ray.init(address=address, **kwargs)
    else:
        ray.init(num_cpus=workers or os.cpu_count(), **kwargs)
    return ray


def map_tasks(function: Callable, items: Iterable, *, address: str | None = None, workers: int | None = None,
              label: str = "tasks", quiet: bool = False, on_result: Callable | None = None) -> list:
    """Runs function(item) for each item as a Ray task with one CPU (retried when its worker is
    lost) and returns the results in the items' order, with a progress bar; the data-set builder
    and the batch share it. `on_result(index, result)` is called as each one arrives."""
    items = list(items)
    ray = start_ray(address, workers)
    remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(function)
    refs = [remote.remote(item) for item in items]
    index = {ref: i for i, ref in enumerate(refs)}
    results = [None] * len(items)
    pending = list(refs)
    with _progress(len(items), label, quiet) as bar:
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    i = index[ref]
                    results[i] = ray.get(ref)
                    if on_result is not None:
                        on_result(i, results[i])
                    bar.update(1)
        except KeyboardInterrupt:
            if address:   # a cluster's tasks are cancelled (their workers killed); a local Ray just ends
                for ref in pending:
                    ray.cancel(ref, force=True)
            else:
                ray.shutdown()
            raise
    return results


class _progress:
    """A tqdm bar on stderr (done, runs/s, ETA) with a failed count; nothing when quiet."""

    def __init__(self, total: int, label: str, quiet: bool):
        self.total, self.label, self.quiet, self.failed, self.bar = total, label, quiet, 0, None

    def __enter__(self):
        if not self.quiet:
            from tqdm import tqdm
            self.bar = tqdm(total=self.total, unit="run", desc=self.label, file=sys.stderr, dynamic_ncols=True)
        return self

    def update(self, n: int, failed: bool = False):
        self.failed += int(failed)
        if self.bar is not None:
            if self.failed:
                self.bar.set_postfix(failed=self.failed)
            self.bar.update(n)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


def _run_task(task: dict) -> dict:
    """One run, in a Ray worker (or in this process): its settings by libpb4u's scene reader, the
    run as pb4u_sim runs it, the .h5 (and .usdc) whole or not at all, and its record."""
    import pb4u_cpp
    pb4u_cpp.set_num_threads(1)
    out = Path(task["out"])
    h5 = out / f"{task['name']}.h5"
    record = {"name": task["name"], "hash": task["hash"], "status": "failed", "error": "", "stats": None}
    started = time.perf_counter()
    try:
        settings = pb4u_cpp.load_scene_text(task["scene"], out / f"{task['name']}.toml")
        settings.outputs = [h5]
        settings.stats_json = ""
        stats = pb4u_cpp.run_simulation(settings, task["default_weights"])
        if stats.get("interrupted"):
            raise RuntimeError("The run was interrupted.")
        if task["format"] == "usd":
            from pb4u.usd import h5_to_usd
            h5_to_usd(h5, out / f"{task['name']}.usdc")
        record.update(status="done", stats=_summary(stats))
    except BaseException as e:  # noqa: BLE001 - every failure of one run becomes its row
        for leftover in (h5, out / f"{task['name']}.usdc"):
            leftover.unlink(missing_ok=True)
        if not isinstance(e, Exception):   # stopped (Ctrl-C, cancelled): no record, the rerun redoes it
            raise
        record["error"] = str(e).strip() or type(e).__name__
    record["seconds"] = time.perf_counter() - started
    write_atomic(out / f"{task['name']}.json", json.dumps(record, indent=1) + "\n")
    return record


def _summary(stats: dict) -> dict:
    energy = stats.get("energy") or {}
    total = energy.get("total") if isinstance(energy, dict) else None
    return {"frames": stats.get("frames"), "vertices": stats.get("vertices"), "K": stats.get("K"),
            "ms_per_frame": (stats.get("ms_per_frame") or {}).get("median"),
            "energy_per_frame": total.get("per_frame") if isinstance(total, dict) else total,
            "stretch_max": stats.get("stretch_max"), "penetration_max": stats.get("penetration_max"),
            "solver": stats.get("solver"), "refine": stats.get("refine", 0)}


def _record(out: Path, name: str, hash_: str) -> dict | None:
    """The record a run with these settings left in `out`, else None."""
    try:
        record = json.loads((out / f"{name}.json").read_text())
    except (OSError, ValueError):
        return None
    return record if record.get("hash") == hash_ else None


def _done_record(out: Path, run: Run, hash_: str, fmt: str, retry_failed: bool) -> dict | None:
    """The record of a run already done with these settings (whose outputs are all there), else None."""
    record = _record(out, run.name, hash_)
    if record is None:
        return None
    if record.get("status") == "done":
        wanted = [out / f"{run.name}.h5"] + ([out / f"{run.name}.usdc"] if fmt == "usd" else [])
        return record if all(p.is_file() for p in wanted) else None
    return None if retry_failed else record


def _write_summary(out: Path, catalog: Catalog, records: dict) -> Path:
    keys = list(dict.fromkeys(k for run in catalog.runs for k in run.values))
    columns = ["run", *keys, "status", "frames", "vertices", "K", "ms_per_frame", "energy_per_frame",
               "stretch_max", "penetration_max", "seconds", "output", "error"]
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(columns)
    for run in catalog.runs:
        r = records.get(run.name) or {"status": "not run", "error": "", "stats": None}
        stats = r.get("stats") or {}
        values = [run.values.get(k, "") for k in keys]
        values = [v if isinstance(v, (str, int, float)) else json.dumps(v) for v in values]
        output = f"{run.name}.h5" if r.get("status") == "done" else ""
        writer.writerow([run.name, *values, r.get("status"), stats.get("frames", ""), stats.get("vertices", ""),
                         stats.get("K", ""), stats.get("ms_per_frame", ""), stats.get("energy_per_frame", ""),
                         stats.get("stretch_max", ""), stats.get("penetration_max", ""),
                         f"{r['seconds']:.3f}" if "seconds" in r else "", output, r.get("error", "")])
    path = out / "summary.csv"
    write_atomic(path, text.getvalue())
    return path


def run_batch(catalog_path: str | Path, out: str | Path, *, address: str | None = None, workers: int | None = None,
              fmt: str = "h5", weights: str | Path | None = None, retry_failed: bool = False,
              quiet: bool = False) -> dict:
    """Runs a catalogue into `out` and returns {"runs", "done", "failed", "skipped", "summary"}."""
    import pb4u_cpp
    if fmt not in ("h5", "usd"):
        raise ValueError(f"the format must be h5 or usd, not {fmt}")
    catalog = Catalog(catalog_path)
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    remove_partial(out)
    default_weights = Path(weights).resolve() if weights else _default_weights()
    records, tasks = {}, []
    for run in catalog.runs:
        scene_path = out / f"{run.name}.toml"
        catalog.check(run, scene_path)   # every run's settings are sound before any runs
        hash_ = run.settings_hash(default_weights, pb4u_cpp.__version__)
        record = _done_record(out, run, hash_, fmt, retry_failed)
        if record is not None:
            records[run.name] = record
            continue
        write_atomic(scene_path, f"# run '{run.name}' of {catalog.path}\n" + run.scene_text())
        tasks.append({"name": run.name, "scene": run.scene_text(), "hash": hash_, "out": str(out),
                      "default_weights": str(default_weights), "format": fmt})
    skipped = len(records)

    def arrived(i, record):
        records[tasks[i]["name"]] = record

    interrupted = False
    try:
        if tasks:
            map_tasks(_run_task, tasks, address=address, workers=workers, label="runs", quiet=quiet,
                      on_result=arrived)
    except KeyboardInterrupt:
        interrupted = True
        remove_partial(out)   # what the runs stopped in flight were writing
        # runs that finished while the batch was stopping have their records on disk
        for task in tasks:
            record = None if task["name"] in records else _record(out, task["name"], task["hash"])
            if record is not None:
                records[task["name"]] = record
    summary = _write_summary(out, catalog, records)
    failed = sum(1 for r in records.values() if r.get("status") != "done")
    result = {"runs": len(catalog.runs), "done": len(records) - failed, "failed": failed, "skipped": skipped,
              "summary": str(summary), "interrupted": interrupted}
    if interrupted:
        raise BatchInterrupted(result)
    return result


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C during a batch: what was done is kept and summarised (.result)."""

    def __init__(self, result: dict):
        super().__init__("interrupted")
        self.result = result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pb4u.batch", description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", required=True, help="the catalogue (TOML, see pb4u.catalog)")
    parser.add_argument("--out", required=True, help="the output folder")
    parser.add_argument("--address", help="a Ray cluster to join: auto or HOST:PORT (default: start Ray here)")
    parser.add_argument("--workers", type=int, help="CPUs of the local Ray (default: all of them)")
    parser.add_argument("--format", choices=("h5", "usd"), default="h5", help="also write RUN.usdc with usd")
    parser.add_argument("--weights", help="the weights of runs whose scene names none (default: the shipped ones)")
    parser.add_argument("--retry-failed", action="store_true", help="run again the runs that failed before")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be a positive whole number")
    try:
        r = run_batch(args.catalog, args.out, address=args.address, workers=args.workers, fmt=args.format,
                      weights=args.weights, retry_failed=args.retry_failed, quiet=args.quiet)
    except CatalogError as e:
        print(f"pb4u.batch: error: {e}", file=sys.stderr)
        return 2
    except BatchInterrupted as e:
        r = e.result
        print(f"pb4u.batch: interrupted: {r['done']} of {r['runs']} runs done ({r['failed']} failed); rerun the same "
              f"command to go on. Summary: {r['summary']}", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - one line for the user
        print(f"pb4u.batch: error: {e}", file=sys.stderr)
        return 1
    print(f"pb4u.batch: {r['runs']} runs: {r['done']} done, {r['failed']} failed, {r['skipped']} already done "
          f"before. Summary: {r['summary']}", file=sys.stderr)
    return 0 if r["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
