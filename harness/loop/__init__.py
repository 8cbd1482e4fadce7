"""Algorithm 1 of the paper, the training programs, one job a module:

  iteration    the jitted programs over a run's lanes: one episode loop (auto-reset a mode
               of it), the iteration's UTD updates and VICE step, evaluation, robot learning
  transitions  what a control step stores in the replay ring, and the non-finite guards
  relabel      rewards of prior rows under the new task (live classifier or ground truth)
  resets       the oracle and the learned pick-up-and-roll resets, and BC on the demos
  seed_groups  the seeds' agent updates run in groups, in turn, to bound device memory

Import the module you need (`from harness.loop.iteration import make_programs`): the
package itself imports nothing, so reading one piece does not build the others.
"""
