# khfarm generate as a Kubernetes Indexed Job: pod i runs work-unit share i of `completions`
# (khfarm reads JOB_COMPLETION_INDEX; --shard-count must equal `completions`). Every pod writes
# its own part folder on a shared volume; when all pods succeeded, gather them with
#   khfarm merge /data/ds /data/part-0 /data/part-1 /data/part-2
# A pod that is killed and retried (backoffLimitPerIndex) resumes its own part (--resume
# without a plan.json starts it afresh). tests/farm.rs runs this command line.
apiVersion: batch/v1
kind: Job
metadata:
  name: khfarm-generate
spec:
  completionMode: Indexed
  completions: 3
  parallelism: 3
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: generate
          image: khfarm:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              khfarm generate --job /jobs/job.toml --out /data/part-$JOB_COMPLETION_INDEX
              --shard-count 3 --cache /tmp/urdf_cache
              $( [ -f /data/part-$JOB_COMPLETION_INDEX/plan.json ] && echo --resume )
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
          volumeMounts:
            - { name: jobs, mountPath: /jobs, readOnly: true }
            - { name: data, mountPath: /data }
            - { name: objects, mountPath: /objects, readOnly: true }
      volumes:
        - name: jobs
          configMap: { name: khfarm-job }
        - name: data
          persistentVolumeClaim: { claimName: khfarm-data }
        - name: objects
          persistentVolumeClaim: { claimName: partnet-mobility }
