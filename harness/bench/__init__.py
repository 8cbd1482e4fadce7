"""Measurement: the `reboot bench NAME` benchmarks (`suite`), their JSON records (`record`)
and the tools they use (FLOP counts, kernel census, device profile). Nothing in the
training path imports this package; results are data under analysis/benchmarks/."""
