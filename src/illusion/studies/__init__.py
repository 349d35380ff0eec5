"""Studies of many runs of one scenario, on the sweep's executors (:mod:`illusion.sweeps`).

* :mod:`illusion.studies.roc`: ``illusion roc``, a scenario's detectors judged on honest runs
  against attacked runs (run ``i`` of each with the same seed), per stage and per run;
* :mod:`illusion.studies.perrun`: detection per run (caught within ``T`` stages, the honest
  runs' false alarms, the time to first alarm, the per-run ROC);
* :mod:`illusion.studies.curve`: the ROC curve of a statistic, both views' arithmetic;
* :mod:`illusion.studies.reach`: ``illusion reach``, what a producer can make a gated
  receiver believe within ``K`` stages.
"""
