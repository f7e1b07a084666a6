# Run config: any finevla job with the dask executor on a local `distributed` cluster
# (one machine, for trying the executor out). dtw_distances asks for the worker resource
# `dtw`, so the workers must offer it:
#   dagster job execute -m finevla_pipeline.definitions_scale -j dedupe_dask \
#     -c workflows/dask_local.yaml --tags '{"dagster/partition": "g1"}'
execution:
  config:
    cluster:
      local:
        n_workers: 1
        threads_per_worker: 1
        resources: {dtw: 1}
