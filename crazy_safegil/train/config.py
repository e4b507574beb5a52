"""TrainConfig, the settings of a training run, without torch: `safegil train --help` shows their
defaults without importing it (the training itself is crazy_safegil/train/policy.py)."""
from __future__ import annotations

from dataclasses import dataclass

from crazy_safegil import validate
from crazy_safegil.dataset.observation import DEFAULT_FEATURES
from crazy_safegil.errors import UserError

# The model's shape limits: what the C exporter and the STM32's RAM can hold is far smaller; these
# keep a config.json from asking for more memory than any machine has.
MAX_INPUTS, MAX_LAYERS, MAX_WIDTH = 64, 16, 4096
# The ranges of --epochs, --steps and --batch-size (train/cli.py refuses others while parsing).
MAX_EPOCHS, MAX_STEPS, MAX_BATCH = 1_000_000, 100_000_000, 1_000_000


class TrainError(UserError):
    """A training run that cannot go ahead as asked."""


@dataclass
class TrainConfig:
    features: tuple = DEFAULT_FEATURES
    hidden: tuple = (32, 32, 32)
    activation: str = "tanh"
    epochs: int = 30                 # passes over the training frames (converted to BC steps)
    steps: int | None = None         # or the number of gradient steps directly
    batch_size: int = 256
    lr: float = 3e-3
    # An L2 penalty (Adam's weight_decay) on the weights. On the demo's development pilots and starts
    # (pilot bases 900, 1300, 2100; eval base 30000), 1e-3 lowered SAFE-GIL's collisions on the
    # unseen w22c on all three (52/15/13 % -> 38/10/5 %), with 3e-4 in between; 1e-2 cost the seen
    # courses (w11 up to 8 %).
    weight_decay: float = 1e-3
    val_frac: float = 0.2
    seed: int = 0
    include_crashed: bool = False
    skip_gappy: bool = False         # leave out episodes whose telemetry gaps exceed dataset/gaps.py's thresholds
    input_margin: float = 0.25       # clamp range = training range widened by this fraction each side
    threads: int = 1                 # torch threads: small MLPs train fastest on one (and share the machine)

    def __post_init__(self):
        self.epochs = validate.integer(self.epochs, "--epochs", 1, MAX_EPOCHS)
        if self.steps is not None:
            self.steps = validate.integer(self.steps, "--steps", 1, MAX_STEPS)
        self.batch_size = validate.integer(self.batch_size, "--batch-size", 1, MAX_BATCH)
        self.lr = validate.number(self.lr, "--lr", 0.0, 1.0, lo_open=True)
        self.weight_decay = validate.number(self.weight_decay, "--weight-decay", 0.0, 1.0)
        self.val_frac = validate.number(self.val_frac, "--val-frac", 0.0, 1.0, hi_open=True)
        self.seed = validate.integer(self.seed, "--seed", 0, validate.SEED_MAX)
        self.input_margin = validate.number(self.input_margin, "input_margin", 0.0, 10.0)
        self.threads = validate.integer(self.threads, "threads", 1, 1024)
        if not self.hidden:
            raise TrainError("--hidden needs at least one layer width, e.g. 32,32,32")
        for h in self.hidden:
            validate.integer(h, "--hidden width", 1, MAX_WIDTH)
