# The sweep as a Kubernetes Indexed Job: pod i runs shard i of 8, paramix reading i from
# JOB_COMPLETION_INDEX (set by Kubernetes for `completionMode: Indexed`). Every pod writes
# into the same volume; once the Job has completed, merge:
#
#   kubectl apply -f examples/sweeps/k8s-indexed-job.yaml
#   kubectl wait --for=condition=complete job/paramix-sweep --timeout=2h
#   paramix sweep merge /sweeps/motor56 --shards 8      # on any machine that mounts it
#
# The image needs the paramix binary and, without a GPU, Mesa's software Vulkan adapter
# (mesa-vulkan-drivers). A failed pod is retried; a rerun shard skips its finished chunks.
apiVersion: batch/v1
kind: Job
metadata:
  name: paramix-sweep
spec:
  completions: 8
  parallelism: 8
  completionMode: Indexed
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: registry.example.org/paramix:latest
          command: ["paramix", "sweep", "run", "/sweeps/motor56_plane.toml",
                    "--out", "/sweeps/motor56", "--shards", "8"]
          resources:
            requests: { cpu: "2", memory: 4Gi }
          volumeMounts:
            - { name: sweeps, mountPath: /sweeps }
      volumes:
        - name: sweeps
          persistentVolumeClaim: { claimName: paramix-sweeps }   # ReadWriteMany
