#!/usr/bin/env python3
"""Writes docs/TRAINING.md from the training runs' checkpoints: for each run, the command, seed,
iterations, wall time and the final loss terms (the mean of the last logged window).

    .venv/bin/python tools/training_report.py --run full=runs/full --run mgn=runs/mgn ... [--default full]
"""
from __future__ import annotations

import argparse
import json
import platform
from datetime import date
from pathlib import Path

import torch

from pb4u.physics import TERMS


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True,
                   help="VARIANT=FOLDER (its latest.pt) or VARIANT=CHECKPOINT (e.g. runs/full/step_5000.pt)")
    p.add_argument("--default", default="full", help="the run shipped as assets/pb4u_default.h5")
    p.add_argument("--out", default="docs/TRAINING.md")
    p.add_argument("--note", action="append", default=[], help="a paragraph to add at the end")
    args = p.parse_args()
    lines = ["# Training", "", f"Written {date.today().isoformat()} from the runs' checkpoints on {platform.machine()} "
             "(2 cores; four runs at a time, one torch thread each).", ""]
    for spec in args.run:
        variant, folder = spec.split("=", 1)
        checkpoint = Path(folder) if folder.endswith(".pt") else Path(folder) / "latest.pt"
        folder = str(checkpoint.parent)
        state = torch.load(checkpoint, weights_only=False)
        config = json.loads(state["train_config"])
        model = json.loads(state["model_config"])
        log = state["log"]
        wall = sum(r["seconds"] for i, r in enumerate(log) if i + 1 == len(log) or log[i + 1]["seconds"] < r["seconds"])
        last = log[-1]
        shipped = " (shipped as `assets/pb4u_default.h5`)" if variant == args.default else ""
        lines += [f"## {variant}{shipped}", "",
                  f"`.venv/bin/python -m pb4u.train --data {state['data']} --out {folder} --variant {variant} "
                  f"--steps {config['steps']} --lr-decay-steps {config['lr_decay_steps']} --rollout-period "
                  f"{config['rollout_period']} --collision-ramp {config['collision_ramp']} --keep-every "
                  f"{config.get('keep_every', 0)} --seed {config['seed']} --threads 1`",
                  "", f"- checkpoint: `{checkpoint}`",
                  f"- iterations done: {state['step']} of {config['steps']}; wall time {wall / 60:.0f} min",
                  f"- model: latent {model['latent']}, {model['hidden_layers']} hidden layer(s) per MLP, "
                  f"{model['mgn_layers']} MGN layers, propagation {model['propagation']}, scaling {model['scaling']}, "
                  f"K {'fixed ' + str(model['fixed_k']) if model['fixed_k'] else 'drawn from 1..' + str(model['k_max'])}, "
                  f"L_base {1000 * model['l_base']:.1f} mm",
                  f"- final loss terms (mean per frame over steps {last['step'] - 49}–{last['step']}, J): " +
                  ", ".join(f"{k} {last[k]:.3e}" for k in (*TERMS, "total")), ""]
    lines += args.note
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
