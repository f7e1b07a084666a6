# Run config for a dedupe job whose executor is dagster-k8s's `k8s_job_executor`
# (see README.md, "Scale"): every step of every source-partition run is its own pod.
# dtw_distances is the only heavy step: it asks for a whole 16-core node; FINEVLA_DTW_THREADS
# tells the numba kernel how many threads to use (match the CPU request).
execution:
  config:
    job_namespace: finevla
    max_concurrent: 10            # at most one pod per source partition at a time
    env_vars:
      - FINEVLA_CONFIG=/config/finevla.yaml
      - FINEVLA_DTW_THREADS=16
      - FINEVLA_CACHE_DIR=/cache/finevla   # generated DTW kernels + numba cache, on a volume
    step_k8s_config:
      container_config:
        resources:
          requests: {cpu: "16", memory: "32Gi"}
          limits: {cpu: "16", memory: "64Gi"}
      pod_spec_config:
        node_selector: {finevla/pool: cpu-16}
    per_step_k8s_config:
      trajectory_clusters:
        container_config:
          resources: {requests: {cpu: "2", memory: "8Gi"}, limits: {cpu: "2", memory: "16Gi"}}
      representatives:
        container_config:
          resources: {requests: {cpu: "1", memory: "4Gi"}, limits: {cpu: "1", memory: "8Gi"}}
