"""The Brax-SAC comparison's pieces: the jax stand-in is scoped, curves and targets are
computed as documented, bad budgets are refused before anything runs."""

import jax
import numpy as np
import pytest

from harness.bench import sac as bench_sac


def test_brax_compat_is_scoped_and_replicates():
    assert not hasattr(jax, "device_put_replicated")  # removed from current jax
    with bench_sac._brax_compat():
        tree = jax.device_put_replicated({"w": np.arange(3.0)}, jax.local_devices())
        assert tree["w"].shape == (len(jax.local_devices()), 3)
        np.testing.assert_array_equal(np.asarray(tree["w"])[0], [0, 1, 2])
    assert not hasattr(jax, "device_put_replicated")


def test_mean_curve_and_first_reaching():
    a = [{"env_step": 100, "return": -5.0, "wall_s": 1.0},
         {"env_step": 200, "return": 1.0, "wall_s": 2.0}]
    b = [{"env_step": 100, "return": -1.0, "wall_s": 3.0},
         {"env_step": 200, "return": 3.0, "wall_s": 4.0}]
    curve = bench_sac.mean_curve([a, b])
    assert curve == [{"env_step": 100, "return": -3.0, "wall_s": 2.0},
                     {"env_step": 200, "return": 2.0, "wall_s": 3.0}]
    assert bench_sac.first_reaching(curve, 2.0) == {"steps_to_target": 200,
                                                    "wall_to_target_s": 3.0}
    assert bench_sac.first_reaching(curve, 2.5)["steps_to_target"] is None


@pytest.mark.parametrize("total,every", [(3000, 2000), (1000, 500), (6000, 150)])
def test_bad_budget_is_refused(total, every):
    with pytest.raises(ValueError, match="eval_every"):
        bench_sac.compare(total=total, eval_every=every)
