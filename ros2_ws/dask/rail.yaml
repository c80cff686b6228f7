# Dask settings for workers that run rail sweeps: DASK_CONFIG=ros2_ws/dask dask worker ...
# A nanny starts its worker processes with MALLOC_TRIM_THRESHOLD_=65536 by default, which
# switches off glibc's adaptive mmap threshold: every large array of a run is then mapped
# and unmapped afresh, and a closed-loop run took 1.7x the CPU time it takes in a plain
# process. null unsets it (rail's own --workers clusters do the same).
distributed:
  nanny:
    pre-spawn-environ:
      MALLOC_TRIM_THRESHOLD_: null
