"""Export a training checkpoint as a weight file.

    python -m pb4u.export --checkpoint runs/full/latest.pt --out assets/pb4u_default.h5
    python -m pb4u.export --checkpoint runs/refine5/step_7500.pt --refine 20 --out assets/pb4u_default.h5
    python -m pb4u.export --random --out paper.h5 --latent 128 --mgn-layers 15 --hidden-layers 2

--refine N sets the block descent sweeps that follow the network by default (pb4u_sim --refine,
pb4u_cpp.Simulator's refine); without it, the sweeps the network was trained with.
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

from pb4u.model import SCALINGS, ModelConfig, Pb4uModel
from pb4u.weights import model_from_checkpoint, save_weights


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pb4u.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="latest.pt of a training run")
    source.add_argument("--random", action="store_true", help="random weights of the given size (for timing)")
    p.add_argument("--out", required=True)
    p.add_argument("--latent", type=int, default=64)
    p.add_argument("--mgn-layers", type=int, default=4)
    p.add_argument("--hidden-layers", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--refine", type=int, default=None,
                   help="block descent sweeps after each network step by default (default: those it was trained with)")
    p.add_argument("--scaling", choices=SCALINGS, default=None,
                   help="the update scaling the file uses (default: the one it was trained with); 'observed' keeps "
                        "log S_i as a feature and leaves the update unscaled")
    args = p.parse_args(argv)
    if args.refine is not None and args.refine < 0:
        p.error(f"--refine must not be negative, not {args.refine}")
    try:
        if args.checkpoint:
            model, state = model_from_checkpoint(args.checkpoint)
            log = state.get("log") or [{}]
            training = {"checkpoint": args.checkpoint, "steps": state["step"], "data": state.get("data"),
                        "train_config": json.loads(state.get("train_config", "{}")), "final": log[-1]}
        else:
            torch.manual_seed(args.seed)
            model = Pb4uModel(ModelConfig(latent=args.latent, mgn_layers=args.mgn_layers,
                                          hidden_layers=args.hidden_layers))
            for parameter in model.decoder[-1].parameters():  # random but not zero, for timing
                torch.nn.init.normal_(parameter, std=0.01)
            training = {"random": True, "seed": args.seed}
        if args.refine is not None:
            training["trained_refine"] = model.config.refine
            model.config.refine = args.refine
        if args.scaling is not None:
            training["trained_scaling"] = model.config.scaling
            model.config.scaling = args.scaling
        save_weights(model, args.out, training)
    except (OSError, KeyError, ValueError) as error:
        print(f"pb4u.export: error: {error}", file=sys.stderr)
        return 1
    print(json.dumps({"out": args.out, "parameters": sum(q.numel() for q in model.parameters())}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
