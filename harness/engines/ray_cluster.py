"""`reboot sweep NAME --engine ray`: a sweep's runs as Ray tasks, on this machine or a cluster.

Ray schedules; nothing here does. Each run of the plan (a fused scratch twin included) is one
task asking for one GPU where the cluster has GPUs, else one CPU. A task receives the
ObjectRefs of the runs it reads (its prior runs, its fine-tuning source), so Ray starts it
only after they finished. Every task trains into its own RUN_DIR under the sweep directory,
which must be on a filesystem all nodes share; a task whose worker dies (a killed process, a
lost node) is retried by Ray and its run resumes from its last checkpoint, as any rerun
does. Rows are written to SWEEP_DIR/results.jsonl as runs finish, in plan order.
"""

from __future__ import annotations

from typing import Callable

RETRIES = 3  # a run's worker may die this many times (each retry resumes the run)


def _task(step, train_fn, *_reads):
    """One run in a Ray worker (the finished runs it reads arrive as `_reads`, unused:
    waiting for them is the point)."""
    from harness import sweep
    return sweep.run_step(step, train_fn, log=lambda s: print(f"[{step.name}] {s}",
                                                                flush=True))


def run_steps(steps: list, train_fn: Callable, finished: Callable, address: str | None = None,
              log=print, retries: int = RETRIES) -> None:
    """Run `steps` (sweep.plan's, in dependency order) as Ray tasks; `finished(step, rows)`
    is called in the driver as each run ends. `address`: a running cluster ("auto", or
    ray://HOST:PORT); None starts a local Ray for this call. A run that fails with an error
    (not a dead worker) stops the sweep with that error; runs already finished keep their
    rows and RUN_DIRs."""
    try:
        import ray
    except ImportError:
        raise ValueError("--engine ray: Ray is not installed (pip install 'reboot-harness[ray]'"
                         " or pip install ray)") from None
    from harness import sweep

    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=True,
                     configure_logging=False)
        except Exception as e:  # noqa: BLE001 - Ray raises several types for no cluster
            raise ValueError(f"--ray-address {address}: no Ray cluster there "
                             f"({type(e).__name__}: {' '.join(str(e).split())[:160]})"
                             ) from None
    try:
        have = ray.cluster_resources()
        gpus = have.get("GPU", 0)
        ask = {"num_gpus": 1} if gpus else {"num_cpus": 1}
        remote = ray.remote(max_retries=retries, retry_exceptions=False, **ask)(_task)
        log(f"ray: {len(steps)} run(s) on {have.get('CPU', 0):.0f} CPUs, {gpus:.0f} GPUs; "
            f"one {'GPU' if gpus else 'CPU'} a run")
        refs, by_ref = {}, {}
        for s in steps:
            reads = [refs[d.name] for d in sweep.depends_on(s, steps)]
            refs[s.name] = remote.remote(s, train_fn, *reads)
            by_ref[refs[s.name]] = s
        pending = list(refs.values())
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            s = by_ref[ready[0]]
            try:
                rows = ray.get(ready[0])
            except ray.exceptions.RayTaskError as e:
                cause = e.cause if isinstance(getattr(e, "cause", None), Exception) else e
                for ref in pending:
                    ray.cancel(ref)
                raise type(cause)(f"run {s.name!r}: {cause}") if isinstance(
                    cause, (ValueError, FileNotFoundError)) else cause from None
            log(f"ray: run {s.name} finished ({len(rows)} rows)")
            finished(s, rows)
    finally:
        if started:
            ray.shutdown()
