"""RLPD's hyperparameters (appendix B), validated on construction, and which of them a run
may give each vmapped lane as data (`LANE_FIELDS`)."""

from __future__ import annotations

import dataclasses

from algos.encoders import ENCODERS, check_encoder_kwargs
from algos.networks import ENSEMBLE_INPUTS
from algos.validate import checker


@dataclasses.dataclass(frozen=True)
class RLPDConfig:
    """Appendix B defaults. Validated on construction (ValueError names field and range)."""

    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    temp_lr: float = 3e-4
    discount: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    utd: int = 4
    num_critics: int = 10
    num_min: int = 2
    hidden: tuple[int, ...] = (256, 256)
    critic_layer_norm: bool = True
    actor_layer_norm: bool = False
    init_temperature: float = 1.0
    target_entropy: float | None = None  # None -> -|A| / 2
    backup_entropy: bool = True
    encoder: str = "conv"
    encoder_kwargs: tuple = ()  # ((name, value), ...) for the encoder factory
    augment: bool = True  # DrQ shifts when there are cameras
    # how the critic ensemble gets its input (networks.Ensemble): the same values either way
    ensemble_input: str = "shared"

    def __post_init__(self):
        need = checker(self)
        for f in ("actor_lr", "critic_lr", "temp_lr"):
            need(0.0 < getattr(self, f) < 1.0, f, "in (0, 1)")
        need(0.0 <= self.discount < 1.0, "discount", "in [0, 1)")
        need(0.0 < self.tau <= 1.0, "tau", "in (0, 1]")
        need(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
             "an int >= 1")
        need(isinstance(self.utd, int) and self.utd >= 1, "utd", "an int >= 1")
        need(isinstance(self.num_critics, int) and self.num_critics >= 1, "num_critics",
             "an int >= 1")
        need(isinstance(self.num_min, int) and 1 <= self.num_min <= self.num_critics,
             "num_min", f"an int in [1, num_critics={self.num_critics}]")
        need(len(self.hidden) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden),
             "hidden", "a non-empty tuple of ints >= 1")
        need(self.init_temperature > 0.0, "init_temperature", "> 0")
        need(self.encoder in ENCODERS, "encoder", f"one of {sorted(ENCODERS)}")
        need(self.ensemble_input in ENSEMBLE_INPUTS, "ensemble_input",
             f"one of {ENSEMBLE_INPUTS}")
        check_encoder_kwargs(self)


# RLPDConfig fields that are plain scalars in the update: no shape depends on them
LANE_FIELDS = ("actor_lr", "critic_lr", "temp_lr", "discount", "tau", "init_temperature",
               "target_entropy")
