"""Studies of many runs of one scenario, on the sweep's executors (:mod:`illusion.sweeps`).

* :mod:`illusion.studies.roc`: ``illusion roc``, the per-stage ROC curves of a scenario's
  detectors (honest runs against attacked runs, run ``i`` of each with the same seed).
"""
