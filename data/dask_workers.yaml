# Dask configuration for the workers of one's own cluster (`vslib sweep --scheduler`),
# read by Dask when DASK_CONFIG names this file:
#   DASK_CONFIG=data/dask_workers.yaml .venv/bin/dask worker tcp://HEAD:8786 --nthreads 1 --nworkers 2
# Dask's nanny starts each worker with MALLOC_TRIM_THRESHOLD_=65536 (glibc hands freed memory
# back to the system at once); the batched engine frees arrays of the whole chunk at every
# step and then spends about twice the CPU time per chunk (benchmarks/bench_sweeps.py).
# null removes the variable, as vslib's embedded cluster does (vslib.sweeps.MALLOC_TRIM_SETTING).
# Setting the variable itself to a large value in the shell is not the same: any explicit
# malloc threshold stops glibc from adapting its mmap threshold, and costs part of the gain.
distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
