# A Monte Carlo campaign as a Kubernetes Indexed Job: `completions` pods, each told its
# index in JOB_COMPLETION_INDEX (0-based, hence the +1), all writing to one shared volume;
# then the merge Job. The image is the project's Dockerfile, pushed to your registry.
#
#   kubectl apply -f docs/ci/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete job/osprey-shards --timeout=2h
#   kubectl apply -f docs/ci/k8s-merge-job.yaml
#
# Shards report, the merge judges: a pod whose checks fail (exit 1) still completes.
apiVersion: batch/v1
kind: Job
metadata:
  name: osprey-shards
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: your-registry/lab/osprey:latest
          command: ["/bin/sh", "-c"]
          args:
            - >
              osprey sitl --fast --suite sitl/suites/monte-carlo.toml --seeds 1..1000 --jobs 2
              --shard $((JOB_COMPLETION_INDEX + 1))/8
              --log-dir /campaign/shard-$((JOB_COMPLETION_INDEX + 1))
              || test $? -eq 1
          resources:
            requests: {cpu: "2", memory: 1Gi}
          volumeMounts:
            - {name: campaign, mountPath: /campaign}
      volumes:
        - name: campaign
          persistentVolumeClaim: {claimName: osprey-campaign}
