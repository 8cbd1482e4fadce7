"""VICE success classifier (Singh et al. 2019) as REBOOT uses it: the learned reward for RL.

Why (paper section 4, eq. 2; appendix B): a task is given by goal images only. A classifier
D_theta is trained with goal images as positives (y = 1) and replay observations as negatives
(y = 0); the reward is log p_theta(goal | o) = log_sigmoid(logit). Because the negatives come
from the policy's own data the classifier is adversarial, and strong regularisation keeps it
stable and its reward smooth:

  * mixup (alpha = 1): the 2B images (B goals + B replay) are paired with a random permutation
    of the same batch and blended, x = lam x_i + (1 - lam) x_j, lam ~ Beta(1, 1) drawn per
    sample; the label is blended by the same lam. Eq. 2 writes the loss as
    lam BCE(D(x), y_i) + (1 - lam) BCE(D(x), y_j); BCE is affine in its target, so that is
    exactly BCE(D(x), lam y_i + (1 - lam) y_j), which is what we compute.
  * label smoothing (0.2), the standard (optax / Szegedy et al.) definition with the binary
    label as two classes: y_s = y (1 - a) + a / 2, so 1 -> 0.9 and 0 -> 0.1. It is affine with
    weights summing to one, so smoothing before or after mixup gives the same target.
  * gradient penalty (weight 10), the WGAN-GP form that eq. 2 writes and ref. [60] defines:
    10 * mean_i (||d logit_i / d x_i||_2 - 1)^2, taken at the mixed-up inputs (mixup of a goal
    with a replay image is precisely WGAN-GP's interpolate), on the logit, over all cameras of
    a sample jointly, with x the float image in [0, 1]. Not the zero-centred ||grad||^2 form:
    the paper's equation has the "- 1".
  * DrQ random shifts on the uint8 images before mixup (`augment`), as for the critic.

Inputs are images only: goal images are photos of the object placed in the hand, so they
have no matching proprioception (joint readings of a hand that never executed the task), and
a classifier that saw proprioception could separate goals from replay by it alone. Non-camera
keys of an observation (e.g. "state") are ignored.

Head (appendix B: "Learned Spatial Embedding Dropout(0.5) FC(256, 256) -> LeakyReLU() ->
Dropout(0.1) FC(1)"): we read FC(256, 256) as the appendix uses it for the actor and critic,
two hidden layers of width 256 (as `RLPDConfig.hidden`), each followed by LeakyReLU (slope
0.01, the PyTorch default the notation implies): features -> Dropout(0.5) -> Dense(256) ->
LeakyReLU -> Dense(256) -> LeakyReLU -> Dropout(0.1) -> Dense(1). `hidden` is configurable.

Encoder: mixup blends float images, but `conv.ConvEncoder` takes uint8 only (it divides
by 255 itself). Rather than loosen that contract, the classifier has its own tower
`FloatConvEncoder`, the same layers and parameter tree as ConvEncoder but taking float images
in [0, 1] (so FloatConvEncoder(x / 255) == ConvEncoder(x) for the same parameters; tested).
Likewise `FloatMobileNetEncoder` for "mobilenet" (the paper's classifier backbone). Encoders
are looked up by the same names as `encoders.ENCODERS`, in `VICE_ENCODERS`.

`make_vice(config, obs_spec) -> VICE(init, update, reward, logits, hparams)`, all pure and
vmappable: init(key) -> VICEState;  update(state, goal_obs, neg_obs, key, hp=None) ->
(state, metrics);  reward(state, obs) -> [n] log p(goal | obs);  logits(state, obs) -> [n].
As in `algos.rlpd`, `hp` (a dict of `LANE_FIELDS`, built by `hparams`) makes those scalars
array inputs, so classifiers of configs that differ only in them vmap as lanes.
"""

from algos.vice.config import LANE_FIELDS, VICEConfig
from algos.vice.losses import (bce_with_logits, gradient_penalty, mixup, sample_mixup_lambda,
                               smooth_labels)
from algos.vice.networks import (VICE_ENCODERS, FloatConvEncoder, FloatMobileNetEncoder,
                                 VICEClassifier)
from algos.vice.update import VICE, VICEState, make_vice, sample_goals

__all__ = ["LANE_FIELDS", "VICE", "VICEClassifier", "VICEConfig", "VICEState", "VICE_ENCODERS",
           "FloatConvEncoder", "FloatMobileNetEncoder", "bce_with_logits", "gradient_penalty",
           "make_vice", "mixup", "sample_goals", "sample_mixup_lambda", "smooth_labels"]
