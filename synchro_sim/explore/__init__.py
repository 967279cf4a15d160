"""Design exploration at scale: Sobol sensitivity, tolerance Monte Carlo and Pareto design on Dask.

``synchro-sim explore sobol|montecarlo|pareto`` (see :mod:`.command`). A
study (:mod:`.spec`) is a set of samples; :mod:`.engine` runs them in
batches on Dask (a LocalCluster or an existing scheduler), :mod:`.store`
streams the results to Parquet so that a study can be resumed, and the
study modules (:mod:`.sobol`, :mod:`.montecarlo`, :mod:`.pareto`) turn them
into indices, distributions or a front with SALib, scipy and pymoo.
"""
from .engine import Engine, local_engine
from .runs import OUTPUTS, RunBatch, run_batch
from .spec import KINDS, Factor, Study, build_study, parse_factor

__all__ = ["KINDS", "OUTPUTS", "Engine", "Factor", "RunBatch", "Study", "build_study", "local_engine",
           "parse_factor", "run_batch"]
