"""The classifier's hyperparameters (appendix B), validated on construction, and which of
them a run may give each vmapped lane as data (`LANE_FIELDS`)."""

from __future__ import annotations

import dataclasses

from algos.encoders import check_encoder_kwargs
from algos.validate import checker
from algos.vice.networks import VICE_ENCODERS

# VICEConfig fields that are plain scalars in the update (mixup's alpha and the dropout
# rates pick code paths, so they are not among them)
LANE_FIELDS = ("lr", "label_smoothing", "grad_penalty")


@dataclasses.dataclass(frozen=True)
class VICEConfig:
    """Appendix B defaults. Validated on construction (ValueError names field and range)."""

    lr: float = 3e-4
    batch_size: int = 256  # per side: 256 goals + 256 replay = 512
    mixup_alpha: float = 1.0  # Beta(alpha, alpha); 0 turns mixup off
    label_smoothing: float = 0.2
    grad_penalty: float = 10.0
    hidden: tuple[int, ...] = (256, 256)
    feature_dropout: float = 0.5
    head_dropout: float = 0.1
    encoder: str = "conv"
    encoder_kwargs: tuple = ()  # ((name, value), ...) for the encoder
    cameras: tuple[str, ...] | None = None  # None -> every camera of the obs spec
    augment: bool = True  # DrQ shifts before mixup

    def __post_init__(self):
        need = checker(self)
        need(0.0 < self.lr < 1.0, "lr", "in (0, 1)")
        need(isinstance(self.batch_size, int) and self.batch_size >= 1, "batch_size",
             "an int >= 1")
        need(self.mixup_alpha >= 0.0, "mixup_alpha", ">= 0 (0 disables mixup)")
        need(0.0 <= self.label_smoothing < 1.0, "label_smoothing", "in [0, 1)")
        need(self.grad_penalty >= 0.0, "grad_penalty", ">= 0")
        need(isinstance(self.hidden, tuple) and len(self.hidden) >= 1
             and all(isinstance(h, int) and h >= 1 for h in self.hidden),
             "hidden", "a non-empty tuple of ints >= 1")
        for f in ("feature_dropout", "head_dropout"):
            need(0.0 <= getattr(self, f) < 1.0, f, "in [0, 1)")
        need(self.encoder in VICE_ENCODERS, "encoder", f"one of {sorted(VICE_ENCODERS)}")
        check_encoder_kwargs(self)
        need(self.cameras is None or (isinstance(self.cameras, tuple) and len(self.cameras) >= 1
                                      and all(isinstance(c, str) for c in self.cameras)),
             "cameras", "None or a non-empty tuple of camera names")
