"""RLPD (Ball et al. 2023) as used by REBOOT: SAC + REDQ target + LayerNorm critics + high UTD.

Why each piece (paper section 4, appendix B):
  * REDQ target: min over 2 of 10 target critics drawn *without* replacement each critic step,
    which curbs overestimation at high UTD;
  * LayerNorm critics keep Q-values bounded when extrapolating off the prior data;
  * UTD: `utd` critic updates (a `lax.scan`, each on its own minibatch slice), a soft target
    update (tau) after every one, then one actor and one temperature update on the last
    slice; target entropy -|A|/2; entropy bonus in the backup.
With cameras, DrQ applies: shifts on obs/next_obs, the critic trains the shared encoder, the
actor reads its features through stop-gradient.

`make_rlpd(config, obs_spec, action_size) -> RLPD(init, update, act, losses, values,
hparams)`, all pure: init(key, hp=None) -> RLPDState;  update(state, batch, key, hp=None) ->
(state, metrics), batch leaves `[utd, batch_size, ...]`;  act(state, obs, key,
deterministic=False) -> action;  values(state, obs, key) -> the sampled action, its log-prob
and every critic's Q of it.

Configs that differ only in the scalars of `LANE_FIELDS` (learning rates, discount, tau,
initial temperature, target entropy) give the same shapes and the same program: `hp`, a
dict of those fields (`hparams(overrides)` builds and validates one), is an array argument,
so `jax.vmap(update)` over stacked `hp`s runs such configs side by side, one lane each.
Without `hp` the config's values are compile-time constants, as before.
"""

from algos.rlpd.config import LANE_FIELDS, RLPDConfig
from algos.rlpd.networks import redq_subset
from algos.rlpd.update import RLPD, Losses, RLPDState, make_rlpd

__all__ = ["LANE_FIELDS", "RLPD", "Losses", "RLPDConfig", "RLPDState", "make_rlpd",
           "redq_subset"]
