# The Dask side of deploy/k8s/values.yaml: the shared storage, a scheduler and its Service, and workers
# running the AffordGen image (the same image and tag as the code location). Not tested here.
#   kubectl -n affordgen apply -f deploy/k8s/dask.yaml
#   kubectl -n affordgen scale deployment affordgen-dask-worker --replicas 8
# Each worker is one process with one thread: Dagster steps are not thread-safe, and a step that dies
# takes only its own worker down (Dask reruns it on another; docs/deployment.md).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: affordgen-storage
spec:
  accessModes: [ReadWriteMany]  # every pod writes the same storage root (NFS, CephFS, EFS, Filestore, ...)
  resources:
    requests:
      storage: 200Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: affordgen-dask-scheduler
spec:
  replicas: 1
  selector:
    matchLabels: {app: affordgen-dask-scheduler}
  template:
    metadata:
      labels: {app: affordgen-dask-scheduler}
    spec:
      containers:
        - name: scheduler
          image: registry.example.com/affordgen:0.1.0
          command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
          env:  # one task per one-thread worker: queued steps start longest first (pipelines/executors.py)
            - {name: DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION, value: "1.0"}
          ports:
            - {containerPort: 8786, name: scheduler}
            - {containerPort: 8787, name: dashboard}
          resources:
            requests: {cpu: 250m, memory: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: affordgen-dask-scheduler
spec:
  selector: {app: affordgen-dask-scheduler}
  ports:
    - {name: scheduler, port: 8786, targetPort: 8786}
    - {name: dashboard, port: 8787, targetPort: 8787}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: affordgen-dask-worker
spec:
  replicas: 4
  selector:
    matchLabels: {app: affordgen-dask-worker}
  template:
    metadata:
      labels: {app: affordgen-dask-worker}
    spec:
      containers:
        - name: worker
          image: registry.example.com/affordgen:0.1.0
          command: ["dask", "worker", "tcp://affordgen-dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1",
                    "--memory-limit", "0"]
          env:
            # The same folders as the code location and the run pods (deploy/k8s/values.yaml).
            - {name: AFFORDGEN_STORAGE_ROOT, value: /mnt/affordgen/storage}
            - {name: AFFORDGEN_MESH_LIBRARY, value: /mnt/affordgen/meshes}
            - {name: OMP_NUM_THREADS, value: "1"}
            # A worker opens the run's instance itself: the chart's dagster.yaml reads the password from here.
            - name: DAGSTER_PG_PASSWORD
              valueFrom:
                secretKeyRef: {name: dagster-postgresql-secret, key: postgresql-password}
          volumeMounts:
            - {name: affordgen-storage, mountPath: /mnt/affordgen}
          resources:
            requests: {cpu: "1", memory: 4Gi}
            # GPU workers for training: a second Deployment with nvidia.com/gpu: 1 and
            # `--resources GPU=1`; steps tagged dagster-dask/resource_requirements '{"GPU": 1}' go there.
      volumes:
        - name: affordgen-storage
          persistentVolumeClaim: {claimName: affordgen-storage}
