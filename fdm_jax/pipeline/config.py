"""What `python -m fdm_jax reproduce --scale S` runs: one frozen config per scale, its protocol included.

The protocol is the list of seeds behind every set the pipeline builds, kept disjoint so that nothing
chosen on one set is reported on it:

- training: the training world's collections (one per round);
- validation: a training-world collection of its own seed, on which every choice about a model is made
  (learning rate, best checkpoint, failure threshold);
- kim_2d: the 2D world's training collection of the planning Kim et al. (the paper trains that baseline on
  the 2D world alone);
- curve: the random-command collection the learning curve's subsets are drawn from;
- tuning tiles: navigation tile sets on which every planner's settings are chosen;
- reality training and validation: per reality family, the small safe-only "real" collections a model is
  fine-tuned on and its learning rate chosen on;
- platform training and validation: the collections every platform's own model trains and is selected on
  (one seed each, shared by the platforms: the same worlds, spawns and commands for every robot);
- reporting: the test sets (one per test world), the predictability floor's worlds, the reporting tile
  sets, the reality families' "real" test sets and the platforms' test sets (one per test world, shared by
  the platforms), each scored once per method in the final stage.

A world, its spawns and its command schedule all derive from a collection's seed, so disjoint seeds mean
disjoint terrain and commands. The committed pretrained model (`experiments/results/medium/model_union_lr`)
was trained and selected on seeds below 10,000; every scale's seeds lie above.
"""

from __future__ import annotations

import dataclasses
import pathlib

TEST_WORLDS = ("plane", "2d", "2d3d", "3d")
NAV_WORLDS = ("nav2d", "nav3d")
ABLATIONS = ("no_state", "no_proprio", "no_height_scan")
NAV_PLANNERS = ("fdm", "pretrained", "kim", "kim_2d", "heuristic", "oracle")
# Seeds the committed pretrained model saw (its training rounds, validation and test sets, tile sets).
PRETRAINED_SEEDS_BELOW = 10_000
PRETRAINED_RUN = pathlib.Path(__file__).resolve().parents[2] / "experiments" / "results" / "medium" / "model_union_lr"


@dataclasses.dataclass(frozen=True)
class Protocol:
    """Seeds of every set (module docstring); `seeds()` lists them by role."""

    training: tuple[int, ...]
    validation: int
    kim_2d: int
    curve: int
    test: tuple[int, ...]  # one per TEST_WORLDS
    floor: tuple[int, ...]  # one per TEST_WORLDS
    tuning_tiles: tuple[int, ...]
    reporting_tiles: tuple[int, ...]
    reality_training: tuple[int, ...] = ()  # one per reality family (`RealityConfig.families`)
    reality_validation: tuple[int, ...] = ()
    reality_test: tuple[int, ...] = ()
    platform_training: tuple[int, ...] = ()  # one seed, or none without the platforms stage
    platform_validation: tuple[int, ...] = ()
    platform_test: tuple[int, ...] = ()  # one per TEST_WORLDS, or none

    def __post_init__(self):
        for name in ("test", "floor") + (("platform_test",) if self.platform_test else ()):
            if len(getattr(self, name)) != len(TEST_WORLDS):
                raise ValueError(f"Protocol.{name} holds {len(getattr(self, name))} seeds: give one per test world "
                                 f"{TEST_WORLDS}")
        for name in ("training", "tuning_tiles", "reporting_tiles"):
            if not getattr(self, name):
                raise ValueError(f"Protocol.{name} is empty: give at least one seed")
        seen: dict[int, str] = {}
        for role, seeds in self.seeds().items():
            for seed in seeds:
                if seed in seen:
                    raise ValueError(f"seed {seed} is both {seen[seed]} and {role}: every set of the protocol needs "
                                     "seeds of its own")
                if seed < PRETRAINED_SEEDS_BELOW:
                    raise ValueError(f"seed {seed} ({role}) lies below {PRETRAINED_SEEDS_BELOW:,}, among the seeds the "
                                     "committed pretrained model was trained and selected on: use larger seeds")
                seen[seed] = role

    def seeds(self) -> dict[str, tuple[int, ...]]:
        """role -> its seeds, training and tuning roles first, reporting ones last."""
        return {"training": self.training, "validation": (self.validation,), "kim_2d": (self.kim_2d,),
                "curve": (self.curve,), "reality training": self.reality_training,
                "reality validation": self.reality_validation, "platform training": self.platform_training,
                "platform validation": self.platform_validation,
                "tuning tiles": self.tuning_tiles, "test sets": self.test, "floor": self.floor,
                "reporting tiles": self.reporting_tiles, "reality test sets": self.reality_test,
                "platform test sets": self.platform_test}


def protocol_at(base: int, rounds: int, tuning_sets: int, reporting_sets: int, reality_families: int = 0,
                platforms: bool = False) -> Protocol:
    """The protocol laid out from `base`: training base, base + 1, ... (one per round), the learning curve's
    collection base + 50, validation base + 100, the 2D world base + 150, test sets base + 200 + i, floor
    worlds base + 300 + i, tuning tile sets base + 400 + k, reporting tile sets base + 500 + k, per reality
    family j its training, validation and test sets base + 600 + j, base + 700 + j, base + 800 + j, and with
    platforms their training, validation and test sets base + 900, base + 910, base + 920 + i."""
    n = len(TEST_WORLDS)
    return Protocol(training=tuple(base + r for r in range(max(rounds, 1))), validation=base + 100, kim_2d=base + 150,
                    curve=base + 50,
                    test=tuple(base + 200 + i for i in range(n)), floor=tuple(base + 300 + i for i in range(n)),
                    tuning_tiles=tuple(base + 400 + k for k in range(tuning_sets)),
                    reporting_tiles=tuple(base + 500 + k for k in range(reporting_sets)),
                    reality_training=tuple(base + 600 + j for j in range(reality_families)),
                    reality_validation=tuple(base + 700 + j for j in range(reality_families)),
                    reality_test=tuple(base + 800 + j for j in range(reality_families)),
                    platform_training=(base + 900,) if platforms else (),
                    platform_validation=(base + 910,) if platforms else (),
                    platform_test=tuple(base + 920 + i for i in range(n)) if platforms else ())


@dataclasses.dataclass(frozen=True)
class PlannerSettings:
    """One point of the navigation grid: the reward's per-step goal weight (0: the paper's terminal-only
    goal term), control ticks between planning events (5: 10 Hz, the paper's; 25: 2 Hz, the data's command
    rate) and the risk threshold (None: the paper's 0.5; "fitted": the run's validation-fitted one)."""

    path_weight: float = 0.0
    replan_ticks: int = 5
    threshold: str = "paper"

    def __post_init__(self):
        if self.threshold not in ("paper", "fitted"):
            raise ValueError(f"PlannerSettings.threshold = {self.threshold!r}: give 'paper' (0.5) or 'fitted'")
        if self.replan_ticks < 1 or self.path_weight < 0:
            raise ValueError(f"PlannerSettings({self}): replan_ticks must be >= 1 and path_weight >= 0")

    @property
    def name(self) -> str:
        return f"w{self.path_weight:g}_r{self.replan_ticks}_{self.threshold}"


PAPER_SETTINGS = PlannerSettings()


# The per-step goal term beside the terminal one, replanning at the data's 2 Hz command rate.
PATH_TERM_2HZ = PlannerSettings(path_weight=1.0, replan_ticks=25)
# The medium and paper grid: the paper's settings, the per-step goal term at 10 and 2 Hz, and the latter with
# the validation-fitted threshold.
WIDE_GRID = (PAPER_SETTINGS, PlannerSettings(1.0, 5), PATH_TERM_2HZ, PlannerSettings(1.0, 25, "fitted"))


@dataclasses.dataclass(frozen=True)
class NavigationConfig:
    """episodes: per tile set (one tile each). grid: the settings every planner is tuned over on the tuning
    tiles, the paper's first (a fitted threshold applies to learned planners only: the heuristic skips those
    points). timeout_s: episode length; kim_2d_timeout_s: the planning Kim et al.'s, longer as in the paper
    (which gives no value: twice ours)."""

    episodes: int = 6
    grid: tuple[PlannerSettings, ...] = (PAPER_SETTINGS, PATH_TERM_2HZ)
    timeout_s: float = 20.0
    kim_2d_timeout_s: float = 40.0

    def __post_init__(self):
        if not self.grid or self.grid[0] != PAPER_SETTINGS:
            raise ValueError(f"NavigationConfig.grid must start with the paper's settings {PAPER_SETTINGS}: every "
                             "planner is also reported with them")
        if self.episodes < 1:
            raise ValueError(f"NavigationConfig.episodes = {self.episodes}: give at least 1")

    def grid_for(self, fitted: bool) -> tuple[PlannerSettings, ...]:
        """The grid of a planner with (`fitted`) or without a validation-fitted failure threshold."""
        return tuple(s for s in self.grid if fitted or s.threshold == "paper")


@dataclasses.dataclass(frozen=True)
class CurveConfig:
    """The learning curve: ours trained on growing subsets (whole envs) of one random-command collection of
    envs x seconds, each point by the same rule (the same epochs and batch size, ours' selected learning
    rate, the best checkpoint on the validation set), scored on the reporting test sets. windows: the
    subsets' sizes (empty: no curve)."""

    windows: tuple[int, ...] = ()
    envs: int = 0
    seconds: float = 20.0
    epochs: int = 8
    batch_size: int = 2048

    def __post_init__(self):
        if list(self.windows) != sorted(set(self.windows)) or (self.windows and (self.windows[0] < 1 or self.envs < 1)):
            raise ValueError(f"CurveConfig: windows {self.windows} must rise and be positive, with envs >= 1 "
                             f"(got {self.envs})")


@dataclasses.dataclass(frozen=True)
class Study:
    """One change to ours' recipe, trained on the same data at ours' selected learning rate and judged against
    ours on the validation set only. changes: (TrainArgs field, value) pairs, e.g. ("augment", False),
    ("model_set", ("dropout=0.0",)), ("loss_set", ("failure_weight=1.0",))."""

    name: str
    changes: tuple[tuple[str, object], ...]


# What may limit ours at a scale: regularisation, the loss balance between failing and other windows, the
# width of the history encoder and of the forecast, and the number of optimiser steps.
STUDIES = (
    Study("no_augmentation", (("augment", False),)),
    Study("adamw_0.1", (("weight_decay", 0.1), ("decoupled_weight_decay", True))),
    Study("dropout_0", (("model_set", ("dropout=0.0",)),)),
    Study("dropout_0.4", (("model_set", ("dropout=0.4",)),)),
    Study("failure_weight_1", (("loss_set", ("failure_weight=1.0",)),)),
    Study("position_weight_3.4", (("loss_set", ("position_weight=3.4",)),)),
    Study("forecast_hidden_256", (("model_set", ("forecast_hidden=256",)),)),
    Study("history_hidden_128", (("model_set", ("history_hidden=128",)),)),
    Study("cosine_schedule", (("schedule", "cosine"),)),
    Study("epochs_16", (("epochs", 16),)),
)


@dataclasses.dataclass(frozen=True)
class RealityConfig:
    """The reality gap (the paper's real-world fine-tuning): per family (one or several composed reality
    families, `fdm_jax.sim.reality`), safe-only "real" collections of the training world (train, validation
    and test envs x seconds; seeds from the protocol), then

    - fine-tuned: ours from its best weights (`train --init`), its real training windows mixed with
      `mix_ratio` times as many of its own training windows (the authors mix simulated and real batches
      about 10:1), `finetune_epochs` epochs at each of `finetune_lrs` (constant: fewer epochs than the
      plateau schedule's patience), the rate chosen on the real validation set;
    - real only: ours' architecture trained from scratch on the real windows alone for `real_only_epochs`,
      at ours' default rate times each of `real_only_lr_factors` (as many candidates as the fine-tune has);

    scored once on the real test set against ours trained on simulation alone, and on the simulated test sets
    (what fine-tuning forgot). families: empty = no reality stage."""

    families: tuple[tuple[str, ...], ...] = ()
    envs: int = 512
    val_envs: int = 128
    test_envs: int = 256
    seconds: float = 20.0
    mix_ratio: float = 10.0
    finetune_lrs: tuple[float, ...] = (1e-4, 3e-5)
    finetune_epochs: int = 2
    real_only_lr_factors: tuple[float, ...] = (1.0, 0.3)
    real_only_epochs: int = 16
    batch_size: int = 256

    def __post_init__(self):
        from fdm_jax.sim.reality import check_realities
        from fdm_jax.train.optim import OptimConfig

        for family in self.families:
            if not family:
                raise ValueError("RealityConfig.families holds an empty family: give at least one reality name")
            check_realities(family)
        if len(set(self.families)) != len(self.families):
            raise ValueError(f"RealityConfig.families {self.families} repeat")
        if len(self.finetune_lrs) != len(self.real_only_lr_factors):
            raise ValueError(f"RealityConfig: {len(self.finetune_lrs)} fine-tuning rates against "
                             f"{len(self.real_only_lr_factors)} real-only ones: give both the same tuning budget")
        if not 1 <= self.finetune_epochs <= OptimConfig.plateau_patience:
            raise ValueError(f"RealityConfig.finetune_epochs = {self.finetune_epochs}: give 1 to "
                             f"{OptimConfig.plateau_patience} (the plateau schedule's patience), so the rate stays "
                             "constant as the paper's")

    @staticmethod
    def name(family: tuple[str, ...]) -> str:
        return "+".join(family)


@dataclasses.dataclass(frozen=True)
class PlatformsConfig:
    """Platform awareness (the paper's platform-aware predictions): one FDM per platform, each trained on the
    same collections (the protocol's platform seeds: the same worlds, spawns and command schedules for every
    robot) by the same rule (envs x seconds of the training world, `epochs` at `batch_size` and ours'
    selected learning rate, the best checkpoint on the platform's own validation set, the failure threshold
    fitted there); every model scored on every platform's test sets, and probed with the same commands on
    the same terrain (`probe_envs` robots each: a pure sideways command on flat ground, a walk at a
    `stair_rise` m stair flight). platforms: empty = no platforms stage."""

    platforms: tuple[str, ...] = ()
    envs: int = 1_000
    seconds: float = 20.0
    val_envs: int = 128
    test_envs: int = 128
    epochs: int = 16
    batch_size: int = 512
    probe_envs: int = 8
    stair_rise: float = 0.15

    def __post_init__(self):
        from fdm_jax.robots.platforms import PLATFORM_NAMES

        unknown = set(self.platforms) - set(PLATFORM_NAMES)
        if unknown or len(set(self.platforms)) != len(self.platforms) or len(self.platforms) == 1:
            raise ValueError(f"PlatformsConfig.platforms {self.platforms}: give two or more distinct platforms of "
                             f"{PLATFORM_NAMES} (or none)")


@dataclasses.dataclass(frozen=True)
class ScaleConfig:
    """Sizes of every stage at one scale, with its protocol.

    Collections are envs x seconds of random commands (rounds > 0: the FDM's collect-then-train rounds,
    with a planner share rising to `planner_share`; the other runs train on the rounds' union). Every learned
    method trains once per learning-rate factor (times its family's default rate), the same sweep for each
    (the same tuning budget), and keeps the run with the lowest validation loss.
    """

    name: str
    protocol: Protocol
    train_envs: int
    train_seconds: float
    val_envs: int
    val_seconds: float
    test_envs: int
    test_seconds: float
    kim_2d_envs: int
    kim_2d_seconds: float
    epochs: int
    batch_size: int
    rounds: int = 0
    planner_share: float = 0.4
    lr_factors: tuple[float, ...] = (1.0, 0.3)
    ablations: bool = True
    floor_envs: int = 32
    floor_starts_s: tuple[float, ...] = (6.0, 11.0, 16.0)
    floor_pushes_mps: tuple[float, ...] = (1e-3, 1e-2)
    navigation: NavigationConfig = NavigationConfig()
    curve: CurveConfig = CurveConfig()
    studies: tuple[Study, ...] = ()
    """Recipe changes judged on the validation set (`Study`)."""
    nav_planners: tuple[str, ...] = ("fdm", "pretrained", "heuristic")
    """Navigation planners: fdm (ours, trained here), pretrained (the committed model), kim (Kim et al. of the
    comparison), kim_2d (Kim et al. trained on the 2D world, as the paper plans with it), heuristic, oracle
    (the simulator as the model: the benchmark's upper bound, with the per-step goal term at 2 Hz)."""
    platform: str = "quadruped_scripted"
    """The robot every collection but the platforms stage's drives: the scripted trot, the platform of the
    committed pretrained model, until a scale's run with the learned `quadruped` replaces that model."""
    pretrained: bool = True
    """Score the committed pretrained model beside the ones this scale trains."""
    reality: RealityConfig = RealityConfig()
    """The reality-gap stage (`RealityConfig`; no families: none)."""
    platform_awareness: PlatformsConfig = PlatformsConfig()
    """The platforms stage (`PlatformsConfig`; no platforms: none)."""

    def __post_init__(self):
        if len(self.protocol.training) != max(self.rounds, 1):
            raise ValueError(f"ScaleConfig {self.name!r}: {len(self.protocol.training)} training seeds for "
                             f"{self.rounds} rounds: give one per round (one without rounds)")
        first = self.protocol.training[0]
        if self.rounds and self.protocol.training != tuple(range(first, first + self.rounds)):
            raise ValueError(f"ScaleConfig {self.name!r}: rounds collect with seeds {first}, {first} + 1, ...; "
                             f"Protocol.training {self.protocol.training} must list exactly those")
        unknown = set(self.nav_planners) - set(NAV_PLANNERS)
        if unknown or ("pretrained" in self.nav_planners and not self.pretrained):
            raise ValueError(f"ScaleConfig {self.name!r}: nav_planners {self.nav_planners}: choose among "
                             f"{NAV_PLANNERS} (pretrained only with pretrained=True)")
        names = [study.name for study in self.studies]
        if len(set(names)) != len(names):
            raise ValueError(f"ScaleConfig {self.name!r}: study names {names} repeat")
        families = len(self.reality.families)
        for role in ("reality_training", "reality_validation", "reality_test"):
            if len(getattr(self.protocol, role)) != families:
                raise ValueError(f"ScaleConfig {self.name!r}: Protocol.{role} holds {len(getattr(self.protocol, role))} "
                                 f"seeds for {families} reality families: give one per family")
        if bool(self.platform_awareness.platforms) != bool(self.protocol.platform_training):
            raise ValueError(f"ScaleConfig {self.name!r}: the platforms stage and Protocol.platform_* seeds go "
                             "together: lay the protocol out with protocol_at(..., platforms=True)")
        if not self.lr_factors or min(self.lr_factors) <= 0:
            raise ValueError(f"ScaleConfig {self.name!r}: lr_factors {self.lr_factors} must be positive and non-empty")


# Every reality family alone: physics the simulator lacks (slipping, sinking, entangling, weaker motors) and
# sensing it lacks (noisier proprioception, a biased elevation map).
REALITY_FAMILIES = (("ice",), ("soft",), ("grass",), ("weak_motors",), ("proprio_noise",), ("map_bias",))
# The perceptive quadruped, the blind one with low foot clearance (Barry's "quiet" policy) and the skid-steer,
# all scripted, as the scale's own robot.
PLATFORMS = ("quadruped_scripted", "quadruped_quiet", "wheeled")

SCALES = {
    # Under an hour on 2 CPU cores: about 8k training windows, test sets of about 500 windows per world, no
    # ablations; ours, the pretrained model and the heuristic navigate.
    "demo": ScaleConfig(
        name="demo", protocol=protocol_at(10_000, rounds=0, tuning_sets=1, reporting_sets=1, reality_families=1,
                                          platforms=True),
        train_envs=256, train_seconds=60.0, val_envs=64, val_seconds=20.0, test_envs=64, test_seconds=20.0,
        kim_2d_envs=128, kim_2d_seconds=20.0, epochs=16, batch_size=128, ablations=False,
        reality=RealityConfig(families=(("ice",),), envs=128, val_envs=32, test_envs=64, mix_ratio=3.0,
                              real_only_epochs=8, batch_size=128),
        platform_awareness=PlatformsConfig(platforms=PLATFORMS, envs=128, val_envs=32, test_envs=32, epochs=8,
                                           batch_size=128)),
    # About 100k training windows in 4 rounds; hours on 2 CPU cores.
    "medium": ScaleConfig(
        name="medium", protocol=protocol_at(20_000, rounds=4, tuning_sets=1, reporting_sets=2,
                                            reality_families=len(REALITY_FAMILIES), platforms=True),
        train_envs=2_500, train_seconds=20.0, val_envs=256, val_seconds=20.0, test_envs=256, test_seconds=20.0,
        kim_2d_envs=1_000, kim_2d_seconds=20.0, epochs=8, batch_size=2048, rounds=4, lr_factors=(1.0, 0.3, 0.1),
        floor_envs=128, navigation=NavigationConfig(episodes=32, grid=WIDE_GRID), nav_planners=NAV_PLANNERS,
        curve=CurveConfig(windows=(10_000, 30_000, 100_000, 300_000), envs=37_500), studies=STUDIES,
        reality=RealityConfig(families=REALITY_FAMILIES), platform_awareness=PlatformsConfig(platforms=PLATFORMS)),
    # docs/reference.md: 15 rounds of 80k windows (10k envs), 8 epochs per round; about 50k test windows per world.
    "paper": ScaleConfig(
        name="paper", protocol=protocol_at(30_000, rounds=15, tuning_sets=2, reporting_sets=4,
                                           reality_families=len(REALITY_FAMILIES), platforms=True),
        train_envs=10_000, train_seconds=20.0, val_envs=1_000, val_seconds=20.0, test_envs=6_000, test_seconds=20.0,
        kim_2d_envs=10_000, kim_2d_seconds=20.0, epochs=8, batch_size=2048, rounds=15, lr_factors=(1.0, 0.3, 0.1),
        floor_envs=256, navigation=NavigationConfig(episodes=80, grid=WIDE_GRID), nav_planners=NAV_PLANNERS,
        curve=CurveConfig(windows=(10_000, 30_000, 100_000, 300_000, 1_000_000, 1_200_000), envs=150_000),
        studies=STUDIES, reality=RealityConfig(families=REALITY_FAMILIES, envs=2_000, val_envs=256, test_envs=512),
        platform_awareness=PlatformsConfig(platforms=PLATFORMS, envs=10_000, val_envs=1_000, test_envs=1_000,
                                           epochs=8, batch_size=2048)),
}


def scale_config(name: str) -> ScaleConfig:
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}: choose one of {sorted(SCALES)}")
    return SCALES[name]
