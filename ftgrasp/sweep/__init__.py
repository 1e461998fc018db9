"""Sweeps: designs of experiments over the fixture's pose error and profile values, each trial a twin session,
run on Dask, written to a resumable table and summarized in figures (``ftgrasp sweep``).

From Python::

    from ftgrasp.sweep import load_spec, run_sweep, write_report
    spec = load_spec("corners.yaml")
    result = run_sweep(spec, "sweeps/corners")          # a local Dask cluster on every core
    summary = write_report(result.folder, spec)
"""

from ftgrasp.sweep.report import summarize, write_report
from ftgrasp.sweep.run import SweepResult, folder_spec, rerun, run_sweep
from ftgrasp.sweep.spec import SweepSpec, load_spec, spec_from_dict

__all__ = ["SweepResult", "SweepSpec", "folder_spec", "load_spec", "rerun", "run_sweep", "spec_from_dict",
           "summarize", "write_report"]
