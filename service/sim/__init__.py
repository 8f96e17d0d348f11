"""Physics simulation of grasp trials (PyBullet).

Only this package imports :mod:`pybullet` (engineering guide, guideline 9); it is imported
lazily, so ``import service.sim`` works without the ``sim`` extra and a missing PyBullet
raises :class:`~service.errors.DependencyMissing` on first use.

- :mod:`service.sim.pybullet_world`: a small wrapper owning one DIRECT client (hand, object,
  table, poses, stepping, contacts).
- :mod:`service.sim.trial`: the lift test, :func:`~service.sim.trial.run_trials`.
- the job messages, queue and worker modules around them.
"""
