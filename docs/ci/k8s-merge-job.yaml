# The merge of docs/ci/k8s-indexed-job.yaml's shards (run once that Job is complete).
apiVersion: batch/v1
kind: Job
metadata:
  name: osprey-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: your-registry/lab/osprey:latest
          command: ["/bin/sh", "-c"]
          args:
            - osprey sitl merge /campaign/shard-* --log-dir /campaign/suite --junit /campaign/suite/suite.xml
          volumeMounts:
            - {name: campaign, mountPath: /campaign}
      volumes:
        - name: campaign
          persistentVolumeClaim: {claimName: osprey-campaign}
