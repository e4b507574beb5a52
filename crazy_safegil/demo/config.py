"""The demo's settings and its result: what `safegil demo` runs, and what it found."""
from __future__ import annotations

from dataclasses import dataclass, field

TRAIN_SCENES = ("w11", "w22")
EVAL_SCENES = ("w11", "w22", "w23", "w22c")
UNSEEN = ("w23", "w22c")


@dataclass(frozen=True)
class DemoConfig:
    demos: tuple[int, ...] = (2, 4, 8)        # demonstrations per training scene (the largest is collected)
    # Policy training seeds: one seed's collision rate in a cell has a standard deviation of up to
    # 33 points, so 3 seeds could not carry the table; 10 bring its standard error to <= 10 points.
    seeds: int = 10
    trials: int = 40                           # evaluation flights per scene and policy
    dmax: float = 0.3                          # the published flights: dbar ~ 0.3 U(0, 1)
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
    pilot_seed_base: int = 0
    guidance_cell_m: float = 0.2
    guidance_v_points: int = 17
    guidance_samples: int = 100_000
    guidance_epochs: int = 20                  # ~2k steps: value MAE ~1.7 cm, determined d* agreement >= 0.99
    guidance_batch: int = 1024
    guidance_compile: bool = True              # torch.compile pays off from medium grids on
    guidance_eval_samples: int = 50_000
    guidance_horizon_s: float | None = None    # None: solve to convergence; a number: stop there
    max_time_s: float = 20.0

    @staticmethod
    def full() -> "DemoConfig":
        """Paper-sized: up to 16 demonstrations per scene, 10 seeds, 100 flights per cell."""
        return DemoConfig(demos=(2, 4, 8, 16), seeds=10, trials=100, guidance_cell_m=0.15, guidance_v_points=17,
                          guidance_samples=200_000, guidance_epochs=30)

    @staticmethod
    def tiny() -> "DemoConfig":
        """For the end-to-end test: minutes become seconds."""
        return DemoConfig(demos=(1, 2), seeds=1, trials=4, epochs=5, guidance_cell_m=0.3, guidance_v_points=7,
                          guidance_samples=8_000, guidance_epochs=20, guidance_batch=512, guidance_compile=False,
                          max_time_s=12.0,
                          guidance_eval_samples=4_000, guidance_horizon_s=2.0)


@dataclass
class DemoResult:
    config: dict
    table: dict = field(default_factory=dict)          # method -> scene -> [collision rate per seed]
    curve: dict = field(default_factory=dict)          # method -> demos -> [unseen collision rate per seed]
    goal: dict = field(default_factory=dict)
    data_values: dict = field(default_factory=dict)    # "bc"/"safegil" -> V samples of the collected data
    trajectories: dict = field(default_factory=dict)   # scene -> method -> xy
    stage_times_s: dict = field(default_factory=dict)
    collected: dict = field(default_factory=dict)
    runs: list = field(default_factory=list)           # one dict per method, course, demos, seed (RUN_KEYS)
    diagnostics: dict = field(default_factory=dict)    # collected data: aim of d*, labels vs sticks, V
    guidance: dict = field(default_factory=dict)       # scene -> the guidance build's grid and agreement figures


# The keys of one entry of results.json's "runs" (the study's results.json uses them too).
RUN_KEYS = ("method", "course", "demos", "seed", "trials", "collision_rate", "goal_rate", "timeout_rate")
METHOD_IDS = {"BC": "bc", "SAFE-GIL": "safegil", "BC + filter": "bc+filter"}
