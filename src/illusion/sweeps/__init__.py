"""Studies at scale: a sweep is many closed loops of one base scenario with some fields varied.

The pipeline, one module per step::

    sweep file (TOML) --spec.load_sweep--> Sweep: base scenario + [grid] + [random] + seed
        | Sweep.case(i): the overrides of case i, computed from i alone (lazily, no list)
        v
    cases.run_batch(sweep, ids) --simulate--> one row of cells per case (a failure is a row)
        | executors: in-process, a local process pool, or Dask distributed
        v
    store.ResultsFile: rows appended to DIR/results.csv as batches finish (flushed, fsync'd);
        | a rerun skips the finished cases; DIR/sweep.json pins the definition
        v
    summary.summarise: DIR/summary.json        plots.write_plots: maps and distributions
    conditions.table: DIR/by.csv (and summary.json's "by"), one row per condition

``folder.read_folder`` reads a finished or partial folder back (``illusion summary``).
``illusion.sweeps.command`` holds the command (``illusion sweep``) and
:func:`illusion.sweeps.command.run_sweep`.
"""

from illusion.sweeps.spec import Field, Sweep, load_sweep, sweep_from_dict

__all__ = ["Field", "Sweep", "load_sweep", "sweep_from_dict"]
