"""The speed benchmark of the producer's C-OPT solve against its peers (``make bench``).

Not part of the installed package: it lives at the repository's root and is run from there,
``python -m benchmarks --out out/bench``. It reuses the package's own condensing and solvers
(:mod:`illusion.producers.mpc`, :mod:`illusion.solvers`); the package never imports it.

One process, one machine, interleaved (round-robin across solvers, repeated, so that drift
hits every solver alike):

* :mod:`~benchmarks.problem` -- C-OPT(k, N) as the package condenses it, and the reference
  closed loop whose states ``z_k`` every solver is then timed on, with KKT-certified answers;
* :mod:`~benchmarks.peers` -- this project's producer ("ours") and the general-purpose QP
  solvers a user would pick (cvxopt, OSQP, DAQP, ProxQP, PIQP, Clarabel, QPALM, quadprog
  through qpsolvers), each behind ``solve(z) -> U``;
* :mod:`~benchmarks.timing` -- the interleaved timer, statistics and machine facts;
* :mod:`~benchmarks.suites` -- per solve, whole closed loop, the closed loop against the
  obvious loops, horizon scaling, throughput of many closed loops on 1 and 2 cores, the whole
  ``illusion sweep`` command, the noisy loop;
* :mod:`~benchmarks.obvious` -- the closed loop of ``paper-mpc`` written the obvious way
  (numpy, ``daqp.solve`` or ``cvxopt.solvers.qp`` per stage), what the issue's targets are
  measured against; :mod:`~benchmarks.noisy` the same for the noisy loop;
* :mod:`~benchmarks.command` -- the options, ``bench.json``; :mod:`~benchmarks.table` the
  printed table.
"""
