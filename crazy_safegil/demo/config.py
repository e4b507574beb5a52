"""The demo's settings and its result: what `safegil demo` runs, and what it found."""
from __future__ import annotations

from dataclasses import dataclass, field

TRAIN_SCENES = ("w11", "w22")
EVAL_SCENES = ("w11", "w22", "w23", "w22c")
UNSEEN = ("w23", "w22c")


@dataclass(frozen=True)
class DemoConfig:
    # The paper's protocol, fixed before any result was seen (docs/results.md): the table at 5
    # demonstrations per training scene (Table III), the curve over 1, 2, 3, 5 and 8 (its
    # collision-vs-demonstrations figure); the largest count is collected.
    demos: tuple[int, ...] = (1, 2, 3, 5, 8)
    table_demos: int = 5
    # Pilots are a random factor: each flies its own demonstrations (teleop.scripted.PilotStyle.drawn
    # of its seed), and the headline pools over them (demo/pooled.py).
    pilots: int = 5
    # Policy training seeds per pilot: one seed's collision rate in a cell has a standard deviation
    # of up to 33 points, so 3 seeds could not carry a pilot's row; 10 bring its standard error to
    # <= 10 points.
    seeds: int = 10
    trials: int = 40                           # evaluation flights per scene and policy
    dmax: float = 0.3                          # the published flights: dbar ~ 0.3 U(0, 1)
    dmax_sweep: tuple[float, ...] = ()         # the paper's Table I question (--full): SAFE-GIL at each dmax
    epochs: int = 30
    # Train on every demonstration (the paper's BC): held out for validation, 3 of 16 episodes went
    # unseen, and which 3 decided a seed (the seeds that held out one long w11 demonstration
    # collided 2.8x more on the unseen courses).
    val_frac: float = 0.0
    hidden: tuple[int, ...] = (32, 32, 32)
    weight_decay: float = 1e-3                 # the trainer's default (train.policy.TrainConfig: why)
    features: tuple[str, ...] | None = None    # policy inputs (None: the trainer's default, ToF memory included)
    # BC + filter: collect.filter.AttitudeLagFilter on the scene's V(x; 0): the policy's command
    # unless, with the attitude lag modelled, the backup (V's safe control at this lean) could not
    # keep this clearance and V afterwards.
    filter_margin_m: float = 0.05
    filter_angle_deg: float = 25.0
    eval_seed_base: int = 10_000               # evaluation starts, disjoint from the pilot seeds
    pilot_seed_base: int = 0                   # pilot p flies seeds pilot_seed_base + PILOT_STRIDE * p + episode
    guidance_cell_m: float = 0.2
    guidance_v_points: int = 17
    guidance_samples: int = 100_000
    guidance_epochs: int = 20                  # ~2k steps: value MAE ~1.7 cm, determined d* agreement >= 0.99
    guidance_batch: int = 1024
    guidance_compile: bool = True              # torch.compile pays off from medium grids on
    guidance_eval_samples: int = 50_000
    guidance_horizon_s: float | None = None    # None: solve to convergence; a number: stop there
    max_time_s: float = 20.0
    # A crazyflie-firmware checkout: the demonstrations (sim://...&firmware=) and the evaluation
    # (sim.batch.FirmwareBatchSim) fly the firmware's controller and Kalman core (docs/simulator.md,
    # "Firmware in the loop"); None: $CRAZY_SAFEGIL_FIRMWARE where set, else the Python models.
    # Its commit is in the collect and evaluate stages' cache keys (stages.sim_loops).
    firmware: str | None = None

    def pilot_seeds(self) -> list[int]:
        """Each pilot's seed: its style (PilotStyle.drawn) and the first seed of its episodes."""
        return [self.pilot_seed_base + PILOT_STRIDE * p for p in range(self.pilots)]

    def __post_init__(self):
        if self.table_demos not in self.demos:
            raise ValueError(f"table_demos {self.table_demos} must be one of demos {self.demos}")

    @staticmethod
    def full() -> "DemoConfig":
        """Paper-sized: up to 16 demonstrations per scene, 100 flights per cell, and the dmax sweep."""
        return DemoConfig(demos=(1, 2, 3, 5, 8, 16), trials=100, dmax_sweep=(0.1, 0.2, 0.3, 0.5),
                          guidance_cell_m=0.15, guidance_v_points=17, guidance_samples=200_000, guidance_epochs=30)

    @staticmethod
    def tiny() -> "DemoConfig":
        """For the end-to-end test: tiny numbers that mean nothing, two pilots so the pooling runs."""
        return DemoConfig(demos=(1, 2), table_demos=2, pilots=2, seeds=2, trials=4, epochs=5, guidance_cell_m=0.3,
                          guidance_v_points=7, guidance_samples=8_000, guidance_epochs=20, guidance_batch=512,
                          guidance_compile=False, max_time_s=12.0, guidance_eval_samples=4_000,
                          guidance_horizon_s=2.0)


# Seeds between two pilots: a pilot's episodes use its seed + 0, 1, ... (at most MAX_DEMOS), so
# the pilots' episode seeds never overlap.
PILOT_STRIDE = 1000


@dataclass
class DemoResult:
    config: dict
    runs: list = field(default_factory=list)           # one dict per policy and course (RUN_KEYS)
    pooled: dict = field(default_factory=dict)         # pooled.summary of the runs: cells, reading, curve
    pilots: list = field(default_factory=list)         # per pilot: its seed and PilotStyle
    data_values: dict = field(default_factory=dict)    # "bc"/"safegil" -> V samples of the collected data
    trajectories: dict = field(default_factory=dict)   # scene -> method -> {"xy", "outcome"} (first pilot, seed 0)
    stage_times_s: dict = field(default_factory=dict)
    collected: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)    # collected data: aim of d*, labels vs sticks, V
    guidance: dict = field(default_factory=dict)       # scene -> the guidance build's grid and agreement figures


# The keys of one entry of results.json's "runs": the pilot (its seed), the method, the course,
# the demonstrations per training scene, the training seed, SAFE-GIL's dmax (0 for BC), the
# flights and their rates, and the median time to the goal of the flights that reached it (s).
RUN_KEYS = ("pilot", "method", "course", "demos", "seed", "dmax", "trials", "collision_rate", "goal_rate",
            "timeout_rate", "time_to_goal_s")
METHOD_IDS = {"BC": "bc", "SAFE-GIL": "safegil", "BC + filter": "bc+filter"}
METHOD_LABELS = {v: k for k, v in METHOD_IDS.items()}
