# A skein Monte Carlo sweep as a Kubernetes Indexed Job, and the merge as a second Job.
#
#   kubectl apply -f deploy/k8s/sweep-job.yaml
#   kubectl wait --for=condition=complete job/skein-sweep --timeout=2h
#   kubectl patch job skein-sweep-merge -p '{"spec":{"suspend":false}}'   # the merge Job below
#
# Kubernetes sets JOB_COMPLETION_INDEX (0 … completions − 1) in every pod of an Indexed Job, but
# not the number of completions: SKEIN_SHARD_COUNT must equal `completions`. skein runs shard
# JOB_COMPLETION_INDEX of SKEIN_SHARD_COUNT (the runs i ≡ index mod count) and writes
# /sweep/out/shard-K-of-N/ on the shared volume; each shard has its own folder and every file is
# renamed into place when whole, so pods never clobber each other, and a retried pod rewrites its
# own shard. The merge writes /sweep/out/{runs.csv,summary.json,timing.csv,*.svg}; it fails, naming
# the shards and runs that are missing, until every shard is there.
apiVersion: batch/v1
kind: Job
metadata:
  name: skein-sweep
spec:
  completionMode: Indexed
  completions: 16          # = SKEIN_SHARD_COUNT below
  parallelism: 8
  backoffLimitPerIndex: 2  # retry a failed shard, not the whole sweep (Kubernetes ≥ 1.29)
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: skein
          image: ghcr.io/example/skein:latest   # an image with the skein binary on PATH
          command:
            - skein
            - sweep
            - paper
            - --runs=1000
            - --seed=1
            - --vary=safety.gamma=uniform(1,3)
            - --jitter=0.1
            - --threads=2
            - --out=/sweep/out
            - --quiet
          env:
            - name: SKEIN_SHARD_COUNT
              value: "16"      # must equal spec.completions
          resources:
            requests: { cpu: "2", memory: 512Mi }
            limits: { cpu: "2", memory: 1Gi }
          volumeMounts:
            - { name: sweep, mountPath: /sweep }
      volumes:
        - name: sweep
          persistentVolumeClaim:
            claimName: skein-sweep   # ReadWriteMany (NFS, CephFS, EFS …): every pod writes to it
---
# The merge: run it once `skein-sweep` is complete (kubectl wait above).
apiVersion: batch/v1
kind: Job
metadata:
  name: skein-sweep-merge
spec:
  suspend: true   # unsuspend after the sweep: kubectl patch job skein-sweep-merge -p '{"spec":{"suspend":false}}'
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: ghcr.io/example/skein:latest
          command: [skein, sweep-merge, /sweep/out]
          volumeMounts:
            - { name: sweep, mountPath: /sweep }
      volumes:
        - name: sweep
          persistentVolumeClaim:
            claimName: skein-sweep
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: skein-sweep
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 1Gi
