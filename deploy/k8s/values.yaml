# Helm values for Dagster's official chart (dagster/dagster) running AffordGen on Kubernetes.
# Not tested in this repository (no cluster here); docs/deployment.md says what each part does.
#
#   helm repo add dagster https://dagster-io.github.io/helm && helm repo update
#   kubectl create namespace affordgen
#   kubectl -n affordgen apply -f deploy/k8s/dask.yaml          # shared storage, Dask scheduler and workers
#   kubectl -n affordgen create secret generic dagster-postgresql-secret \
#       --from-literal=postgresql-password='CHANGE-ME'
#   helm upgrade --install affordgen dagster/dagster --namespace affordgen --version 1.13.27 \
#       -f deploy/k8s/values.yaml
#
# Before that: build and push an image of this repository (docs/deployment.md, "Kubernetes") and put its
# name below and in deploy/k8s/dask.yaml; create the database (or set postgresql.enabled: true).
#
# What runs where: the webserver and the daemon use the chart's own images; the code location
# (`dagster api grpc -m pipelines.definitions`) runs in the AffordGen image; the K8sRunLauncher starts one
# pod per run from that image; with AFFORDGEN_EXECUTOR=dask the run pod sends each step to the Dask
# workers of deploy/k8s/dask.yaml (same image, same storage), with multiprocess it runs them itself.

global:
  postgresqlSecretName: dagster-postgresql-secret

# The instance: runs, the event log and schedules in PostgreSQL (an external server here).
postgresql:
  enabled: false  # true: the chart installs a PostgreSQL of its own (Bitnami), with the credentials below
  postgresqlHost: postgres.affordgen.svc.cluster.local
  postgresqlUsername: dagster
  postgresqlPassword: CHANGE-ME  # used only to generate the secret when generatePostgresqlPasswordSecret is true
  postgresqlDatabase: dagster
  postgresqlParams: {}
  # SQLAlchemy 2.1 reads a bare postgresql:// as psycopg 3; the images carry psycopg2.
  postgresqlScheme: postgresql+psycopg2
  service:
    port: 5432
generatePostgresqlPasswordSecret: false  # the secret is created by hand (above)

dagster-user-deployments:
  enabled: true
  deployments:
    - name: affordgen
      image:
        repository: registry.example.com/affordgen  # your image of this repository
        tag: "0.1.0"  # a unique tag per build: every pod of a run must run the same code
        pullPolicy: IfNotPresent
      dagsterApiGrpcArgs: ["-m", "pipelines.definitions"]
      port: 3030
      # Runs inherit this deployment's env, volumes and mounts (so the run pods see the same storage).
      includeConfigInLaunchedRuns:
        enabled: true
      env:
        - name: AFFORDGEN_STORAGE_ROOT  # large outputs; every pod mounts the same ReadWriteMany volume
          value: /mnt/affordgen/storage
        - name: AFFORDGEN_MESH_LIBRARY
          value: /mnt/affordgen/meshes
        - name: AFFORDGEN_EXECUTOR  # dask: steps on the Dask workers; multiprocess: inside the run pod
          value: dask
        - name: AFFORDGEN_DASK_SCHEDULER
          value: tcp://affordgen-dask-scheduler:8786
        - name: OMP_NUM_THREADS
          value: "1"
      volumes:
        - name: affordgen-storage
          persistentVolumeClaim:
            claimName: affordgen-storage
      volumeMounts:
        - name: affordgen-storage
          mountPath: /mnt/affordgen
      resources:
        requests: {cpu: 250m, memory: 2Gi}  # the code server imports the whole graph (torch, open3d)

runLauncher:
  type: K8sRunLauncher
  config:
    k8sRunLauncher:
      imagePullPolicy: IfNotPresent
      envConfigMaps: []
      envSecrets: []
      envVars: []
      volumes: []
      volumeMounts: []
      # The run pod orchestrates; with AFFORDGEN_EXECUTOR=dask the heavy work is on the workers. With
      # multiprocess, give it what its steps need instead (generation: a core per step; training: a GPU).
      resources:
        requests: {cpu: 500m, memory: 2Gi}
      failPodOnRunFailure: true

dagsterDaemon:
  enabled: true
  runCoordinator:
    enabled: true
    type: QueuedRunCoordinator
    config:
      queuedRunCoordinator:
        maxConcurrentRuns: 16  # a backfill is one run per partition: this bounds the pods at once

# Step logs: the default keeps them on each pod's disk. For logs that outlive the pods, point the
# chart's computeLogManager at object storage (S3ComputeLogManager, GCSComputeLogManager, ...).

dagsterWebserver:
  replicaCount: 1
  service:
    type: ClusterIP
    port: 80
