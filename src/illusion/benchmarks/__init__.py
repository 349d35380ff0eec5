"""The speed benchmark behind ``illusion bench``: the producer's C-OPT solve against the peers.

One process, one machine, interleaved (round-robin across solvers, repeated, so that drift
hits every solver alike):

* :mod:`~illusion.benchmarks.problem` -- C-OPT(k, N) condensed the textbook way from the
  scenario, independently of the producer's own code, and the reference closed loop whose
  states ``z_k`` every solver is then timed on;
* :mod:`~illusion.benchmarks.peers` -- this project's producer ("ours") and the
  general-purpose QP solvers a user would pick (cvxopt, OSQP, DAQP, ProxQP, PIQP, Clarabel,
  QPALM, quadprog through qpsolvers), each behind ``solve(z) -> U``;
* :mod:`~illusion.benchmarks.timing` -- the interleaved timer, statistics and machine facts;
* :mod:`~illusion.benchmarks.suites` -- per solve, whole closed loop, horizon scaling and
  throughput of many closed loops on 1 and 2 cores.

The command itself (options, ``bench.json``, the printed table) is :mod:`illusion.bench`.
"""
