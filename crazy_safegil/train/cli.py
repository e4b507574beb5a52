"""`safegil train DATA_DIR [DATA_DIR...] --out RUN_DIR`: the onboard BC policy from recorded datasets."""
from __future__ import annotations

import sys

from crazy_safegil import validate


def register(subparsers) -> None:
    from crazy_safegil.dataset.observation import DEFAULT_FEATURES
    from crazy_safegil.train.config import MAX_BATCH, MAX_EPOCHS, MAX_STEPS, TrainConfig

    d = TrainConfig()
    p = subparsers.add_parser(
        "train", help="train the onboard BC policy from recorded datasets",
        description="Behaviour cloning of the pilot's roll/pitch from the state estimate and the ToF row. "
                    "Writes RUN_DIR/model.pt (state dict), config.json and curves.png. Default inputs: "
                    f"{','.join(DEFAULT_FEATURES)} (no absolute x: see crazy_safegil/dataset/observation.py).")
    p.add_argument("data", nargs="+", metavar="DATA_DIR", help="dataset folder(s) recorded with `safegil fly`")
    p.add_argument("--out", required=True, metavar="RUN_DIR",
                   help="run folder to write (model.pt, config.json, curves.png); new, or one `safegil train` "
                        "made, with --overwrite")
    p.add_argument("--epochs", type=validate.arg_int(1, MAX_EPOCHS), default=d.epochs,
                   help=f"passes over the training frames (default {d.epochs})")
    p.add_argument("--steps", type=validate.arg_int(1, MAX_STEPS), help="gradient steps instead of --epochs")
    p.add_argument("--hidden", default=",".join(map(str, d.hidden)), help="hidden widths (default 32,32,32)")
    p.add_argument("--activation", default=d.activation, help="tanh (default) or relu (the C exporter takes both)")
    p.add_argument("--features", default=",".join(DEFAULT_FEATURES),
                   help="inputs: names x,y,z,vx,vy,vz,roll,pitch,yaw,d0..d7,seen_m,seen_ux,seen_uy or groups "
                        "tof,seen,state,pos,vel,att (default y,vx,vy,tof,seen)")
    p.add_argument("--lr", type=validate.arg_float(0.0, 1.0, lo_open=True), default=d.lr, help="Adam learning rate")
    p.add_argument("--batch-size", type=validate.arg_int(1, MAX_BATCH), default=d.batch_size,
                   help="frames per gradient step")
    p.add_argument("--weight-decay", type=validate.arg_float(0.0, 1.0), default=d.weight_decay,
                   help=f"L2 penalty on the weights (default {d.weight_decay:g})")
    p.add_argument("--val-frac", type=validate.arg_float(0.0, 1.0, hi_open=True), default=d.val_frac,
                   help="fraction of episodes held out")
    p.add_argument("--seed", type=validate.arg_seed(), default=d.seed,
                   help="seeds the validation split, the initial weights and the batches")
    p.add_argument("--include-crashed", action="store_true", help="also learn from episodes that crashed")
    p.add_argument("--skip-gappy", action="store_true",
                   help="leave out episodes whose telemetry gaps exceed the thresholds (`safegil data check` "
                        "lists them; episodes recorded before gaps were counted are kept)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing RUN_DIR")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar: the result and errors only")
    p.set_defaults(func=run)


def run(args) -> int:
    from crazy_safegil.dataset.observation import parse_features
    from crazy_safegil.train.policy import TrainConfig, TrainError, train_run

    try:
        hidden = tuple(int(h) for h in str(args.hidden).split(",") if h.strip())
    except ValueError:
        raise TrainError(f"--hidden must be comma-separated widths like 32,32,32, got {args.hidden!r}") from None
    cfg = TrainConfig(features=parse_features(args.features), hidden=hidden, activation=args.activation,
                      epochs=args.epochs, steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                      weight_decay=args.weight_decay,
                      val_frac=args.val_frac, seed=args.seed, include_crashed=args.include_crashed,
                      skip_gappy=args.skip_gappy)
    config = train_run(args.data, args.out, cfg, overwrite=args.overwrite, progress=None if args.quiet else sys.stderr)
    h = config["history"]
    d = config["data"]
    val = h["val_rmse_deg"]
    gappy = f", {d['dropped']['gappy_episodes']} with telemetry gaps" if args.skip_gappy else ""
    print(f"trained on {h['train_frames']} frames of {len(h['train_episodes'])} episodes "
          f"({len(h['val_episodes'])} held out; {d['dropped']['crashed_episodes']} crashed{gappy} episodes left out) "
          f"in {h['seconds']:.1f} s")
    print(f"roll/pitch RMSE train {h['train_rmse_deg'][0]:.2f}/{h['train_rmse_deg'][1]:.2f} deg"
          + (f", validation {val[0]:.2f}/{val[1]:.2f} deg" if val else ", no validation episodes"))
    print(f"wrote {args.out}/model.pt, config.json, curves.png")
    return 0
