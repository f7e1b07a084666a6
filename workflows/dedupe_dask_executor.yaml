# Run config for a dedupe job whose executor is dagster-dask's `dask_executor`
# (see README.md, "Scale"). Each source partition is one run; within a run the three
# dedupe steps go to the Dask cluster, and dtw_distances uses all cores of the worker that
# runs it (threads inside the numba kernel, GIL released), so give each worker one node and
# one thread slot:  dask worker tcp://scheduler:8786 --nthreads 1 --nworkers 1 \
#                     --resources "dtw=1" --memory-limit 32GiB
# dtw_distances carries the op tag dagster-dask/resource_requirements = {dtw: 1}, so a worker
# runs one DTW step at a time. Launch one run per source partition (a backfill in the UI with
# this run config, or per partition:
#   dagster job execute -m finevla_pipeline.definitions_scale -j dedupe \
#     -c workflows/dedupe_dask_executor.yaml --tags '{"dagster/partition": "g1"}')
execution:
  config:
    cluster:
      existing:
        address: tcp://dask-scheduler:8786
