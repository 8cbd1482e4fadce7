"""Wiring: configs, rollouts, benchmarks, the REBOOT loop, checkpoints, export and the CLI."""
