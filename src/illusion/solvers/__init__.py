"""Numerical back-ends of the producers: the condensed/Riccati C-OPT solver and the QP peers."""
