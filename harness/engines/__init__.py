"""Where a sweep's runs (and a run's lanes) execute, beyond one after another on jax's
default device (the local engine, `harness/sweep.py`):

  devices      a run's lanes split over every local device of one host (GSPMD, one program)
  ray_cluster  a sweep's runs as Ray tasks, on this machine or a cluster

The package imports nothing itself: Ray is an optional extra.
"""
